//! The thesis experiment (DESIGN §5): SLAM leg, candidates, three cases, tables and figures.

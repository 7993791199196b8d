//! Seeded synthetic sequences: a drone-like 3-D landmark run that revisits its path.

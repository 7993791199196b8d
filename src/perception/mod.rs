//! Line-of-sight geometry and landmark re-identification (DESIGN §3). Pure.

//! sightline: a companion-computer planner for drones that fly without GPS.
//!
//! Layers, with dependencies pointing one way (core ← adapter ← wiring):
//! - [`estimation`]: variables, factors, the sparse smoother and marginals (pure).
//! - [`perception`]: line-of-sight geometry and landmark re-identification (pure).
//! - [`planning`]: viewpoint-aware belief space planning (pure).
//! - [`scenario`]: the thesis experiment, offline (pure, plus figure rendering to strings).
//! - [`io`]: graph files (g2o, GTSAM formats) and trajectories (TUM).
//! - [`mav`]: the MAVLink adapter: dialect, typed events and commands, protocol state machines.
//! - [`daemon`]: the companion-computer daemon: keyframes, map, planning, MAVLink session.
//! - [`sitl`]: the simulated vehicle and world, and its MAVLink wiring.

pub mod candidates;
pub mod daemon;
pub mod estimation;
pub mod evaluate;
pub mod io;
pub mod mav;
pub mod perception;
pub mod planning;
pub mod scenario;
pub mod sitl;

//! sightline's pure core: estimation, perception, planning and the offline experiments.
//!
//! No sockets, no clock reads, no global state, no printing: every function takes data and
//! returns results, so the smoother and the planner run the same in a unit test, in replay, in
//! the SITL loop and on the vehicle. `cargo tree -p sightline-core` shows no tokio, mavlink or
//! clap.
//! - [`estimation`]: variables, factors, the sparse smoother and marginals.
//! - [`perception`]: line-of-sight geometry and landmark re-identification.
//! - [`planning`]: viewpoint-aware belief space planning.
//! - [`candidates`]: candidate trajectory libraries.
//! - [`scenario`]: the thesis experiment, with figure rendering to strings.
//! - [`evaluate`]: the Monte Carlo evaluation of planners against a simulated reality.
//! - [`io`]: graph files (g2o, GTSAM formats) and trajectories (TUM).
//! - [`stats`]: the one percentile every report uses.

#![warn(missing_docs)]

pub mod candidates;
pub mod estimation;
pub mod evaluate;
pub mod io;
pub mod perception;
pub mod planning;
pub mod scenario;
pub mod stats;

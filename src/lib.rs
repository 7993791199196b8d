//! sightline: a companion-computer planner for drones that fly without GPS.
//!
//! The workspace's crates are its layers, with dependencies pointing one way
//! (core ← MAVLink kit ← SITL / daemon ← this binary):
//! - `sightline-core` ([`estimation`], [`perception`], [`planning`], [`candidates`],
//!   [`scenario`], [`evaluate`], [`io`]): the pure core.
//! - `sightline-mavlink` ([`mav`]): dialect, framing, transports, typed events and the mission
//!   state machines.
//! - `sightline-sitl` ([`sitl`]): the simulated vehicle and world and their MAVLink wiring.
//! - `sightline-daemon` ([`daemon`]): the companion-computer daemon.
//! - this crate: the command line and the [`rig`] that flies the daemon against the SITL
//!   (the demo and the soak).
//!
//! The re-exports below keep one path per item for the binary, the integration tests and the
//! fuzz harness.

pub use sightline_core::{
    candidates, estimation, evaluate, io, perception, planning, scenario, stats,
};
pub use sightline_daemon as daemon;
pub use sightline_mavlink as mav;
pub use sightline_sitl as sitl;

pub mod rig;

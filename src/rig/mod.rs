//! The test rig: the daemon and the SITL flown together in one process on a virtual clock.
//! It sits above both, so the daemon never depends on its test rig.
//! - [`demo`]: one flight of the whole loop on a built-in or given world.
//! - [`soak`]: demo flights cycle after cycle for hours under a bad link.

pub mod demo;
pub mod soak;

use crate::daemon::DaemonError;
use crate::sitl::SitlError;

/// Errors of a rig run: the daemon's or the SITL's, each kept as the source.
#[derive(Debug, thiserror::Error)]
pub enum RigError {
    /// The daemon side failed (configuration, link, planning).
    #[error(transparent)]
    Daemon(#[from] DaemonError),
    /// The SITL side failed (a world file, the simulated link).
    #[error(transparent)]
    Sitl(#[from] SitlError),
}

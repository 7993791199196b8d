//! The SITL emulator (docs/design.md §6): simulated world, vehicle and sensors, and its MAVLink
//! wiring.
//!
//! The simulation ([`world`], [`vehicle`], [`camera`], [`sim`]) is pure: a virtual clock in
//! microseconds, every random draw from a seed, no I/O. [`autopilot`] is the vehicle's MAVLink
//! personality (ArduCopter-like), a state machine fed frames and the clock; [`routing`] decides
//! where a received frame goes, [`impair`] misbehaves links for tests (both pure); [`link`] is the
//! thin tokio wiring (UDP and TCP endpoints, signing, pacing, the truth file).

pub mod autopilot;
pub mod bench;
pub mod camera;
pub mod geodetic;
pub mod impair;
pub mod link;
pub mod params;
pub mod routing;
pub mod sim;
pub mod vehicle;
pub mod world;

/// Errors of the SITL layer.
#[derive(Debug, thiserror::Error)]
pub enum SitlError {
    /// A world file could not be read.
    #[error("cannot read {path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// The operating system's message.
        message: String,
    },
    /// A link could not be opened or used.
    #[error("link: {0}")]
    Link(String),
    /// A world file or world value is invalid.
    #[error("invalid world: {field}: {message}")]
    InvalidWorld {
        /// The offending key (with the file when known).
        field: String,
        /// What is wrong with its value.
        message: String,
    },
}

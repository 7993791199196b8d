//! The SITL emulator (docs/design.md §6): simulated world, vehicle and sensors, and its MAVLink
//! wiring.
//!
//! The simulation ([`world`], [`vehicle`], [`camera`], [`sim`]) is pure: a virtual clock in
//! microseconds, every random draw from a seed, no I/O. [`autopilot`] is the vehicle's MAVLink
//! personality (ArduCopter-like), a state machine fed frames and the clock; [`routing`] decides
//! where a received frame goes, [`impair`] misbehaves links for tests (both pure); [`link`] is the
//! thin tokio wiring (UDP and TCP endpoints, signing, pacing, the truth file).

pub mod appearance;
pub mod autopilot;
pub mod bench;
#[cfg(feature = "vision")]
pub mod calibrate;
pub mod camera;
pub mod front_end;
pub mod geodetic;
pub mod impair;
pub mod link;
pub mod params;
pub mod routing;
#[cfg(feature = "vision")]
pub mod sift;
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
    /// The renderer refused a scene, a texture or a camera.
    #[error("camera: {0}")]
    Render(#[from] sightline_render::RenderError),
    /// The matcher failed (OpenCV's error is inside).
    #[cfg(feature = "vision")]
    #[error("matcher: {0}")]
    Vision(#[from] sightline_vision::VisionError),
    /// `--camera sift` from a build without the matcher.
    #[error(
        "--camera sift needs the OpenCV matcher: install libopencv-dev clang libclang-dev, then build with `cargo build --release --features vision`"
    )]
    VisionNotBuilt,
    /// A world file or world value is invalid.
    #[error("invalid world: {field}: {message}")]
    InvalidWorld {
        /// The offending key (with the file when known).
        field: String,
        /// What is wrong with its value.
        message: String,
    },
}

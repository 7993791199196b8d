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

/// Errors of the SITL layer; each keeps the error it came from as its source.
#[derive(Debug, thiserror::Error)]
pub enum SitlError {
    /// A file could not be read or written.
    #[error("{path}: cannot {op}: {source}")]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// What was attempted ("read", "create").
        op: &'static str,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A link could not be opened or used.
    #[error("link {endpoint}: {op}: {source}")]
    Link {
        /// The endpoint, as given.
        endpoint: String,
        /// What was attempted ("bind", "register", ...).
        op: &'static str,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// Nothing to serve.
    #[error("need at least one endpoint (--out, --gcs or --companion)")]
    NoEndpoint,
    /// A well-formed endpoint the SITL does not serve.
    #[error(
        "endpoint {endpoint}: the SITL serves udpin:, udpout: and tcpin: (a vehicle listens, it does not dial out)"
    )]
    UnsupportedEndpoint {
        /// The endpoint given.
        endpoint: sightline_mavlink::endpoint::Endpoint,
    },
    /// A world file is not TOML or does not fit the schema; the source names line, column and key.
    #[error("invalid world {file}: {source}")]
    WorldToml {
        /// The file, or `(text)` when parsed from a string.
        file: String,
        /// The TOML error.
        #[source]
        source: Box<toml::de::Error>,
    },
    /// A number in a `random:SEED:N` world specification does not parse.
    #[error("--world {spec:?}: {part} {value:?} is not a number: {source}")]
    WorldSpec {
        /// The specification given.
        spec: String,
        /// Which number ("SEED", "N").
        part: &'static str,
        /// Its text.
        value: String,
        /// The parse error.
        #[source]
        source: std::num::ParseIntError,
    },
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

//! The companion-computer daemon (docs/design.md §7): odometry and detections in → keyframes and
//! factors → online smoother → on a trigger, plan among the candidate library → upload the
//! winner → follow its flight and correct it.
//!
//! Layers, each one idea:
//! - [`keyframer`] and [`mapper`] (pure): keyframes from ODOMETRY, observation factors from
//!   LANDMARK_OBSERVATION, the smoother, the map → odometry correction `T_odom_map`.
//! - [`pipeline`] (pure): the mapper plus planning and the plan's waypoints in the odometry
//!   frame, fed [`pipeline::Input`]s in order and answering [`pipeline::Output`]s. Its answers
//!   depend only on the order and content of its inputs, so a live run, a replay and the demo
//!   reach the same decisions bit for bit.
//! - [`session`] (pure): the MAVLink side — heartbeats, stream requests, the origin, mission
//!   uploads, triggers, the survey autostart — as state machines fed frames and the clock,
//!   returning messages to send and inputs for the pipeline.
//! - [`engine`] (pure): the two wired together as one [`Daemon`] (`on_frame`, `on_tick` →
//!   messages to send and the pipeline's answers), the pipeline inline or on its own thread
//!   ([`pipeline_thread`]); every driver runs it.
//! - Drivers: [`runtime`] (tokio wiring for `sightline run`: the link, the tlog, the pipeline
//!   thread) and [`replay`] (a recorded flight on its recorded clock); above this crate, the
//!   `sightline` binary's rig flies it against the SITL (the demo, the soak).

pub mod config;
pub mod engine;
pub mod keyframer;
pub mod library;
pub mod mapper;
pub mod pipeline;
pub mod pipeline_thread;
pub mod qgc_wpl;
pub mod replay;
pub mod runtime;
pub mod session;
pub mod tlog;

pub use engine::{Daemon, Out, PipelineHost};

use sightline_core::estimation::EstimationError;
use sightline_core::planning::PlanError;

/// Errors of the daemon layer.
#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    /// A configuration file is missing, malformed or has a bad value.
    #[error("{file}: {message}")]
    Config {
        /// The file.
        file: String,
        /// What is wrong (naming the key and the value).
        message: String,
    },
    /// A mission file is malformed.
    #[error("{file}:{line}: {message}")]
    Mission {
        /// The file.
        file: String,
        /// The line (1-based; 0 = the file as a whole).
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A candidate library could not be read.
    #[error("{file}: {source}")]
    Library {
        /// The file.
        file: String,
        /// Why.
        #[source]
        source: PlanError,
    },
    /// Planning was asked for before any landmark was mapped.
    #[error("no map yet")]
    NoMap,
    /// A candidate starts implausibly far from the vehicle's estimate (the map frame and the
    /// library disagree, or the estimate is corrupt): planning would expand a lead-in of
    /// that length.
    #[error(
        "candidate {candidate} starts {distance_m:.0} m from the vehicle, more than {max_m:.0} m:          the map frame and the library disagree"
    )]
    FarFromLibrary {
        /// The candidate.
        candidate: String,
        /// Its first waypoint's distance from the current estimate (m).
        distance_m: f64,
        /// The limit (m).
        max_m: f64,
    },
    /// From the smoother.
    #[error(transparent)]
    Estimation(#[from] EstimationError),
    /// From the planner.
    #[error(transparent)]
    Planning(#[from] PlanError),
    /// From the MAVLink adapter (conversions).
    #[error(transparent)]
    Adapter(#[from] sightline_mavlink::adapter::AdapterError),
    /// A link could not be opened or used.
    #[error("link {endpoint}: {message}")]
    Link {
        /// The endpoint.
        endpoint: String,
        /// What went wrong.
        message: String,
    },
    /// A tlog could not be read or written.
    #[error("{path}: {source}")]
    Tlog {
        /// The file.
        path: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
}

//! Offline candidate generation (`sightline candidates`): a library of trajectories from a
//! planning point to a goal, in families that explain a decision — direct, detours, revisits of
//! mapped landmarks along the directions they were seen from, sampled smooth paths — each within
//! the vehicle's limits, none repeating another. Pure and deterministic per seed.
//!
//! - [`map`]: the map at the planning point (`--map MAP.json`).
//! - [`params`]: families, counts, vehicle limits, the sensor the revisits are shaped for.
//! - [`path`]: polyline geometry, turn splitting, the limit check, the repeat distance.
//! - [`generate()`]: the families; [`library`]: the TOML the daemon's library reads.

pub mod generate;
pub mod library;
pub mod map;
pub mod params;
pub mod path;

pub use generate::{Generated, Request, generate};
pub use library::{GeneratorRecord, Library};
pub use map::{MappedLandmark, PlanningMap, PlanningPose};
pub use params::{Family, GeneratorParams, SensorModel, VehicleLimits};

/// What can go wrong generating a library.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GenerateError {
    /// A setting or input is out of its domain.
    #[error("invalid {field} = {value}: {why}")]
    Invalid {
        /// The setting or input, dotted (`limits.max_turn_deg`, `landmarks[2].p_map`).
        field: String,
        /// The offending value.
        value: String,
        /// What it must satisfy.
        why: &'static str,
    },
    /// A map or library file is not valid JSON/TOML or does not match the schema.
    #[error("cannot parse: {0}")]
    Parse(String),
}

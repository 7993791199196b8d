//! The scenario layer's error type.

use crate::estimation::EstimationError;

/// Everything that can go wrong running a scenario.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// The scenario file is not valid TOML or does not match the schema (the message names the key).
    #[error("scenario file: {0}")]
    Parse(String),
    /// A value is out of its domain.
    #[error("scenario file: {key}: {message}")]
    Config {
        /// The offending key, dotted (`camera.range_max_m`, `candidates[1].name`).
        key: String,
        /// What is wrong with it.
        message: String,
    },
    /// The estimation core failed (a singular system, a non-finite value).
    #[error("estimation: {0}")]
    Estimation(#[from] EstimationError),
    /// The planner failed.
    #[error("planning: {0}")]
    Planning(String),
}

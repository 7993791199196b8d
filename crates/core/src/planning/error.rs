//! The planning layer's error type.

use crate::estimation::{EstimationError, Key};
use crate::perception::PerceptionError;

/// Everything that can go wrong while planning. Numerical failure is a value, never a panic.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// No candidate was given.
    #[error("no candidates to plan over")]
    NoCandidates,
    /// A candidate is malformed.
    #[error("candidate {name:?}: {why}")]
    InvalidCandidate {
        /// Its name.
        name: String,
        /// What is wrong.
        why: String,
    },
    /// A parameter is out of range.
    #[error("invalid {field} = {value}: {why}")]
    InvalidParam {
        /// The configuration key.
        field: &'static str,
        /// The offending value, printed.
        value: String,
        /// What it must satisfy.
        why: &'static str,
    },
    /// A configuration file could not be read, parsed or validated.
    #[error("{source_name}: {message}")]
    Config {
        /// The file (or built-in text) it came from.
        source_name: String,
        /// What is wrong, naming the key and the value.
        message: String,
    },
    /// A candidate file could not be parsed.
    #[error("cannot parse candidates: {0}")]
    Parse(String),
    /// The belief's marginal source cannot provide the covariance of a key.
    #[error("no marginal for {0}")]
    NoMarginal(Key),
    /// The predicted problem is not positive definite (a degenerate geometry).
    #[error(
        "predicted covariance is not positive definite in candidate {candidate:?} at step {step}"
    )]
    NotPositiveDefinite {
        /// Candidate name.
        candidate: String,
        /// Look-ahead step (1-based).
        step: usize,
    },
    /// From the estimation layer (missing keys, wrong types, factorisation failure).
    #[error(transparent)]
    Estimation(#[from] EstimationError),
    /// From the perception layer (camera or re-identification configuration).
    #[error(transparent)]
    Perception(#[from] PerceptionError),
}

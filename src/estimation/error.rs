//! The estimation layer's error type.

use super::key::Key;

/// Everything that can go wrong in the estimation core. Numerical failure is a value, never a panic.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum EstimationError {
    /// A factor or query names a key with no value.
    #[error("no value for key {0}")]
    MissingKey(Key),
    /// A key holds a value of another type than the factor expects.
    #[error("key {key} holds a {found}, expected a {expected}")]
    WrongType {
        /// The key.
        key: Key,
        /// Type the caller expected.
        expected: &'static str,
        /// Type stored.
        found: &'static str,
    },
    /// The linear system is singular or indefinite (an unconstrained gauge, a landmark seen once...).
    #[error("system is not positive definite{}", near.map(|k| format!(" near {k}")).unwrap_or_default())]
    NotPositiveDefinite {
        /// A variable whose elimination failed, when known.
        near: Option<Key>,
    },
    /// A residual, Jacobian or value is NaN or infinite.
    #[error("non-finite value in {what}{}", near.map(|k| format!(" near {k}")).unwrap_or_default())]
    NonFinite {
        /// What was being computed.
        what: &'static str,
        /// A key involved, when known.
        near: Option<Key>,
    },
    /// Invalid input that is not a numerical failure (bad dimensions, a bad noise model, ...).
    #[error("invalid input: {0}")]
    Invalid(String),
}

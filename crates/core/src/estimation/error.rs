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
    /// A parameter outside its range (`SolverParams.lambda_factor`, `SyntheticParams.keyframes`,
    /// a noise sigma, ...).
    #[error("{name} must be {requirement}, got {value}")]
    InvalidParameter {
        /// The parameter, as its owner spells it.
        name: &'static str,
        /// The value given.
        value: f64,
        /// What it must be ("finite and > 0", ...).
        requirement: &'static str,
    },
    /// A measurement no factor can be built from.
    #[error("{kind} measurement of {landmark} from {pose}: {problem}")]
    BadMeasurement {
        /// The measurement's kind ("bearing-range", ...).
        kind: &'static str,
        /// The observing pose.
        pose: Key,
        /// The observed landmark.
        landmark: Key,
        /// What is wrong with it ("not finite", "no direction").
        problem: &'static str,
    },
    /// A matrix that must be positive definite (an information or covariance matrix) is not,
    /// or is not square and finite.
    #[error("{what} is not a finite, symmetric positive definite matrix")]
    NotPositiveDefiniteInput {
        /// Which matrix.
        what: &'static str,
    },
    /// Sizes that do not agree.
    #[error("{what}: {found}, expected {expected}")]
    DimensionMismatch {
        /// What was measured (a noise model against its residual, a Jacobian block, ...).
        what: &'static str,
        /// The size needed.
        expected: usize,
        /// The size found.
        found: usize,
    },
    /// A key given twice where each must appear once.
    #[error("key {key} given twice in {context}")]
    DuplicateKey {
        /// The key.
        key: Key,
        /// Where ("a variable ordering", "a marginal query", ...).
        context: &'static str,
    },
    /// `Smoother::update` was given a value for a key that already has one.
    #[error("update: new value for {0}, which already has a value")]
    AlreadyHasValue(Key),
    /// A marginal of no keys.
    #[error("marginal of an empty set of keys")]
    EmptyQuery,
    /// A step of the sparse linear algebra failed for a reason other than the numbers (an
    /// ordering, a symbolic analysis, a workspace allocation).
    #[error("{stage} failed{}", detail.as_ref().map(|d| format!(": {d}")).unwrap_or_default())]
    LinearAlgebra {
        /// The step.
        stage: &'static str,
        /// The library's own account, when it gives one.
        detail: Option<String>,
    },
    /// A linear-algebra object used out of order or with the wrong pattern (a solve before a
    /// factorisation, equations assembled on another pattern): a bug of the caller.
    #[error("linear algebra used out of order: {0}")]
    Misuse(&'static str),
}

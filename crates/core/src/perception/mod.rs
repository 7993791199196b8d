//! Line-of-sight geometry and landmark re-identification (docs/design.md §3). Pure.
//!
//! - [`los`]: LOS angles `λ_H`, `λ_V` in the world frame (ENU) and the preserved-LOS store, which
//!   keeps (pose key, landmark key) pairs and evaluates their angles from the current estimate.
//! - [`camera`]: the forward camera's field of view and detection range.
//! - [`reid`]: the γ decision in the modes `ideal`, `viewpoint` (split or 3-D cone test) and
//!   `viewpoint-soft`, with a typed reason when γ = 0.

pub mod camera;
pub mod los;
pub mod reid;

pub use camera::{Camera, CameraFrame, CameraMeasurement, CameraMount, ViewTest};
pub use los::{Los, LosDirection, LosStore};
pub use reid::{
    Assessment, ConeMetric, IdentificationMode, NotAcquired, RangeRatio, ReidParams, SplitCone,
    assess, assess_in,
};

/// Errors of the perception layer: invalid configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PerceptionError {
    /// A configuration value is out of its valid range.
    #[error("invalid {field} = {value}: {why}")]
    Invalid {
        /// The configuration key.
        field: &'static str,
        /// The offending value.
        value: f64,
        /// What it must satisfy.
        why: &'static str,
    },
}

pub(crate) fn check(
    field: &'static str,
    value: f64,
    ok: bool,
    why: &'static str,
) -> Result<(), PerceptionError> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(PerceptionError::Invalid { field, value, why })
    }
}

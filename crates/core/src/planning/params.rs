//! Planner parameters: identification, camera, cost, noise, look-ahead and soft-mode sampling.

use super::error::PlanError;
use crate::perception::{Camera, ReidParams};

/// Which cost the candidates are ranked by.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Objective {
    /// `w_goal·‖p_L − goal‖ + w_unc·sqrt(tr Σ_pos(x_L)) + w_ctrl·Σ‖u‖²` (docs/design.md §4).
    Weighted,
    /// The thesis' `J = sqrt(tr Σ_pos(x_L))` at the end of the trajectory alone.
    FinalSqrtTrace,
}

/// Weights of the cost terms.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CostWeights {
    /// Weight of the distance from the final position to the goal (per metre).
    pub w_goal: f64,
    /// Weight of `sqrt(tr Σ_pos)` at the final pose (per metre).
    pub w_unc: f64,
    /// Weight of the control effort `Σ‖u‖²`, `u = (Δp_body, Δψ)` per step.
    pub w_ctrl: f64,
}

impl Default for CostWeights {
    fn default() -> Self {
        CostWeights {
            w_goal: 1.0,
            w_unc: 1.0,
            w_ctrl: 0.0,
        }
    }
}

/// Odometry noise of a predicted motion step, scaled with the distance `d` travelled:
/// σ_pos = `sigma_per_m`·max(d, `min_distance_m`) per axis, σ_ψ = `yaw_sigma_rad_per_m`·max(d, ...).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OdometryNoise {
    /// Position sigma per metre travelled, per axis (docs/design.md §5: 0.05).
    pub sigma_per_m: f64,
    /// Yaw sigma per metre travelled, radians.
    pub yaw_sigma_rad_per_m: f64,
    /// Floor on the distance used for scaling, so a step in place still has noise.
    pub min_distance_m: f64,
}

impl Default for OdometryNoise {
    fn default() -> Self {
        OdometryNoise {
            sigma_per_m: 0.05,
            yaw_sigma_rad_per_m: 0.001,
            min_distance_m: 0.1,
        }
    }
}

/// Noise of a predicted (range, azimuth, elevation) observation.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObservationNoise {
    /// Range sigma, metres.
    pub range_m: f64,
    /// Azimuth sigma, degrees.
    pub azimuth_deg: f64,
    /// Elevation sigma, degrees.
    pub elevation_deg: f64,
}

impl Default for ObservationNoise {
    fn default() -> Self {
        ObservationNoise {
            range_m: 0.5,
            azimuth_deg: 1.0,
            elevation_deg: 1.0,
        }
    }
}

/// How the soft mode takes the expectation over Γ.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SoftParams {
    /// Number of Γ samples (common random numbers across candidates) when enumeration is too big.
    pub samples: usize,
    /// Seed of the samples.
    pub seed: u64,
    /// Enumerate every Γ exactly when a candidate has at most this many outcomes (0 = never).
    pub max_enumerated_outcomes: usize,
}

impl Default for SoftParams {
    fn default() -> Self {
        SoftParams {
            samples: 32,
            seed: 0,
            max_enumerated_outcomes: 256,
        }
    }
}

/// Everything the planner needs besides the belief, the candidates and the goal.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlannerParams {
    /// Identification mode, cone metric, r_IMP, soft-model width.
    pub reid: ReidParams,
    /// Field of view and detection range.
    pub camera: Camera,
    /// The ranking cost.
    pub objective: Objective,
    /// Weights of the `weighted` objective.
    pub weights: CostWeights,
    /// Predicted odometry noise.
    pub odometry: OdometryNoise,
    /// Predicted observation noise.
    pub observation: ObservationNoise,
    /// Distance between look-ahead steps when expanding waypoints, metres.
    pub step_length_m: f64,
    /// Whether an in-view, in-range observation that is not re-identified spawns a new landmark
    /// instance in the prediction (docs/design.md §4, beyond the thesis). Off in thesis-faithful
    /// runs.
    pub model_new_instances: bool,
    /// Soft-mode expectation.
    pub soft: SoftParams,
}

impl Default for PlannerParams {
    fn default() -> Self {
        PlannerParams {
            reid: ReidParams::default(),
            camera: Camera::default(),
            objective: Objective::Weighted,
            weights: CostWeights::default(),
            odometry: OdometryNoise::default(),
            observation: ObservationNoise::default(),
            step_length_m: 2.0,
            model_new_instances: true,
            soft: SoftParams::default(),
        }
    }
}

fn positive(field: &'static str, v: f64) -> Result<(), PlanError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(PlanError::InvalidParam {
            field,
            value: v.to_string(),
            why: "must be finite and > 0",
        })
    }
}

fn non_negative(field: &'static str, v: f64) -> Result<(), PlanError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(PlanError::InvalidParam {
            field,
            value: v.to_string(),
            why: "must be finite and >= 0",
        })
    }
}

impl PlannerParams {
    /// Checks every field; the error names the field and the value.
    pub fn validate(&self) -> Result<(), PlanError> {
        self.reid.validate()?;
        self.camera.validate()?;
        non_negative("weights.w_goal", self.weights.w_goal)?;
        non_negative("weights.w_unc", self.weights.w_unc)?;
        non_negative("weights.w_ctrl", self.weights.w_ctrl)?;
        positive("odometry.sigma_per_m", self.odometry.sigma_per_m)?;
        positive(
            "odometry.yaw_sigma_rad_per_m",
            self.odometry.yaw_sigma_rad_per_m,
        )?;
        positive("odometry.min_distance_m", self.odometry.min_distance_m)?;
        positive("observation.range_m", self.observation.range_m)?;
        positive("observation.azimuth_deg", self.observation.azimuth_deg)?;
        positive("observation.elevation_deg", self.observation.elevation_deg)?;
        positive("step_length_m", self.step_length_m)?;
        if self.soft.samples == 0 {
            return Err(PlanError::InvalidParam {
                field: "soft.samples",
                value: "0".into(),
                why: "must be >= 1",
            });
        }
        Ok(())
    }
}

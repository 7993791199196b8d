//! What the planner returns: candidates ranked by cost, with every term, the predicted
//! uncertainty at every step and γ for every (step, landmark in reach).

use crate::estimation::Key;
use crate::perception::{IdentificationMode, NotAcquired};

/// The cost of one candidate and its terms (already weighted; `total` is their sum, or the
/// uncertainty term alone under the thesis' objective).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct CostTerms {
    /// The ranking cost.
    pub total: f64,
    /// `w_goal·‖p_L − goal‖`.
    pub goal: f64,
    /// `w_unc·sqrt(tr Σ_pos(x_L))` (expected over Γ in soft mode).
    pub uncertainty: f64,
    /// `w_ctrl·Σ‖u‖²`.
    pub control: f64,
}

/// An observation attributed to a new landmark instance (not a loop closure).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct InstanceObservation {
    /// Instance number within the candidate, in spawn order.
    pub id: usize,
    /// Whether this observation created the instance.
    pub spawned: bool,
}

/// γ of one map landmark at one step.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct ObservationReport {
    /// The map landmark.
    pub landmark: Key,
    /// Acquired as that landmark (a re-identification).
    pub gamma: bool,
    /// Why not, when γ = 0.
    pub reason: Option<NotAcquired>,
    /// Probability of re-identification given visibility (0 or 1 in the hard modes).
    pub p_reidentified: f64,
    /// When γ = 0 but the detection is modelled as a new instance: which one.
    pub instance: Option<InstanceObservation>,
}

/// One look-ahead step of a candidate.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct StepReport {
    /// Step number, 1-based (step 0 is the current pose).
    pub step: usize,
    /// Nominal position, metres, world frame (ENU).
    pub position: [f64; 3],
    /// Nominal yaw, radians.
    pub yaw_rad: f64,
    /// Predicted `sqrt(tr Σ_pos)` of this step's pose given everything up to this step, metres.
    pub sqrt_trace_pos: f64,
    /// Predicted position covariance of this step's pose, m² (expected over Γ in soft mode).
    pub covariance_pos: [[f64; 3]; 3],
    /// γ of every map landmark in reach of the candidate.
    pub observations: Vec<ObservationReport>,
}

/// One evaluated candidate.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct CandidateReport {
    /// The candidate's name.
    pub name: String,
    /// Its index in the input list.
    pub index: usize,
    /// Cost and terms.
    pub cost: CostTerms,
    /// Predicted `sqrt(tr Σ_pos)` at the last step, metres (the thesis' J).
    pub final_sqrt_trace: f64,
    /// Steps (1-based) at which a map landmark is re-identified (loop closures).
    pub reidentified_steps: Vec<usize>,
    /// New landmark instances spawned in the prediction.
    pub new_instances: usize,
    /// Number of Γ outcomes the expectation was taken over (1 in the hard modes).
    pub gamma_outcomes: usize,
    /// Every look-ahead step.
    pub steps: Vec<StepReport>,
}

/// The planner's answer.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct PlanReport {
    /// Identification mode used.
    pub mode: IdentificationMode,
    /// Candidates by increasing cost (ties by input order).
    pub ranked: Vec<CandidateReport>,
    /// The old variables whose joint marginal was recovered (current pose first).
    pub involved: Vec<Key>,
}

impl PlanReport {
    /// The least-cost candidate.
    pub fn winner(&self) -> &CandidateReport {
        &self.ranked[0]
    }

    /// The report of the candidate called `name`.
    pub fn candidate(&self, name: &str) -> Option<&CandidateReport> {
        self.ranked.iter().find(|c| c.name == name)
    }
}

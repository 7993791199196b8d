//! Viewpoint-aware belief space planning (docs/design.md §4). Pure.
//!
//! - [`Candidate`]: named waypoints or controls, parsed from TOML or JSON, expanded to look-ahead
//!   steps by the motion model.
//! - [`Belief`]: estimate, current keyframe, preserved LOS and a [`MarginalSource`].
//! - [`Planner::plan`]: the γ pass per candidate (ideal / viewpoint / viewpoint-soft, with the
//!   plan's own acquired LOS counted as preserved and optional new landmark instances), one joint
//!   marginal recovery for the union of involved old variables, then the exact fast path per
//!   candidate in parallel. [`Planner::plan_naive`] is the re-factorisation reference.

pub mod candidate;
pub mod config;
pub mod error;
mod fast;
pub mod marginal;
mod naive;
pub mod params;
pub mod planner;
mod predict;
pub mod report;
// Seeded maps and candidates of the tests and `bench planner`: a fixture, not the API.
#[cfg(any(test, feature = "bench-fixtures"))]
#[doc(hidden)]
pub mod synthetic;

pub use candidate::{Candidate, Control, parse_candidates_json, parse_candidates_toml};
pub use config::{default_planner_params, load_planner_params, planner_params_from_toml};
pub use error::PlanError;
pub use marginal::{
    FactoredInformation, JointCovariance, Layout, MarginalSource, SparseInformation,
};
pub use params::{
    CostWeights, Objective, ObservationNoise, OdometryNoise, PlannerParams, SoftParams,
};
pub use planner::{Belief, Planner};
pub use report::{
    CandidateReport, CostTerms, InstanceObservation, ObservationReport, PlanReport, StepReport,
};

//! Monte Carlo evaluation (`sightline evaluate`): does viewpoint-aware planning choose better
//! across many random worlds? Each world comes from its seed ([`world`]); its candidates from the
//! generator ([`crate::candidates`]); its realised outcomes from the `slam` case's reality
//! ([`crate::scenario::sim`]: re-identification decided from ground truth, never by
//! `perception`); every planner's predictions and choice from [`crate::planning`] ([`run`]).
//! [`summary`] turns worlds into accuracy, regret, prediction error and phantom closures;
//! [`output`] streams the JSON and merges shards; [`figures`] draws the charts.

pub mod figures;
pub mod output;
pub mod run;
pub mod summary;
pub mod world;

use std::ops::Range;

use rayon::prelude::*;

pub use output::{Header, ReadReport, Report, ShardInfo, plan_merge};
pub use run::{Settings, WorldRecord, evaluate_world, planner_name, prepare, world_seed};
pub use summary::{PlannerSummary, Summary, Tally};
pub use world::{Layout, World, WorldSettings};

/// What can go wrong evaluating.
#[derive(Debug, thiserror::Error)]
pub enum EvaluateError {
    /// A setting is out of its domain.
    #[error("{0}")]
    Invalid(String),
    /// The simulation or the smoother failed.
    #[error(transparent)]
    Scenario(#[from] crate::scenario::ScenarioError),
    /// The generator refused its input.
    #[error("candidate generation: {0}")]
    Generate(#[from] crate::candidates::GenerateError),
    /// The planner failed.
    #[error("planning: {0}")]
    Plan(#[from] crate::planning::PlanError),
    /// The estimation core failed.
    #[error("estimation: {0}")]
    Estimation(#[from] crate::estimation::EstimationError),
    /// Writing the report failed.
    #[error("writing the report: {0}")]
    Io(#[from] std::io::Error),
    /// A report is not valid JSON or does not match the schema.
    #[error("cannot parse the report: {0}")]
    Parse(String),
    /// Shards that do not make one run.
    #[error("cannot merge: {0}")]
    Merge(String),
    /// One world failed; its seed re-runs it alone.
    #[error("world {index} (--world-seed {seed}): {source}")]
    World {
        /// Index in the run.
        index: u64,
        /// Its seed.
        seed: u64,
        /// What failed.
        source: Box<EvaluateError>,
    },
}

/// Worlds evaluated in parallel at a time before they are handed on in order: bounds what is held.
const CHUNK: u64 = 32;

/// Evaluates worlds `range` of the run seeded `seed`, in parallel (rayon), handing each record to
/// `sink` in world order; `done` is called (from any thread) as each world completes.
pub fn run_range(
    settings: &Settings,
    seed: u64,
    range: Range<u64>,
    done: &(dyn Fn() + Sync),
    mut sink: impl FnMut(WorldRecord) -> Result<(), EvaluateError>,
) -> Result<(), EvaluateError> {
    let mut at = range.start;
    while at < range.end {
        let end = (at + CHUNK).min(range.end);
        let records: Vec<Result<WorldRecord, EvaluateError>> = (at..end)
            .into_par_iter()
            .map(|i| {
                let ws = world_seed(seed, i);
                let r = evaluate_world(i, ws, settings).map_err(|e| EvaluateError::World {
                    index: i,
                    seed: ws,
                    source: Box::new(e),
                });
                done();
                r
            })
            .collect();
        for r in records {
            sink(r?)?;
        }
        at = end;
    }
    Ok(())
}

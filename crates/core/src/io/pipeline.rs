//! Solving a dataset end to end, as `sightline solve` and `sightline bench smoother` do: the
//! gauge prior, batch or incremental smoothing, staged initialisation, the final-pose marginal.
//!
//! Pure: time comes from an injected [`Clock`], nothing is printed.
//!
//! **Incremental grouping** (as GTSAM's iSAM2 reference runs): step `i` adds pose `i` with every
//! factor whose largest pose index is `i` (its odometry, its landmark sightings, its loop
//! closures), the gauge prior with the first pose. Variables new in a step are initialised from
//! the current estimate through the step's measurements (odometry composed onto the estimated
//! neighbour, a landmark placed at its first sighting), falling back on the file's value.
//!
//! **Staged initialisation** (for dead-reckoned initial values, e.g. `victoria_park.txt`, where
//! GTSAM's batch LM stalls at chi2 ≈ 2.1e5): the same steps are fed in chunks of `stage_poses`
//! poses, new variables predicted from the current estimate as above. After a chunk, if the
//! factors added since the last solve disagree with the prediction (mean whitened chi2 per
//! residual component above `stage_chi2`, which happens at loop closures: odometry and first
//! sightings agree with the prediction by construction), the graph so far gets a short batch
//! solve (`stage_iterations` LM iterations) from the current estimate. Then the full graph gets
//! the final batch solve. The drift LM sees is never more than a chunk's worth. Defaults (25
//! poses, 16, 2 iterations) reach 4678.439 on Victoria Park with 21 stage solves; a threshold
//! of 128 (9 stages) already ends in a local minimum (6666.7).

use nalgebra::DMatrix;

use super::dataset::{Dataset, predict_from, predict_to};
use super::error::IoError;
use crate::estimation::marginals::Marginals;
use crate::estimation::smoother::{Smoother, SmootherParams};
use crate::estimation::solver::{Clock, Method, SolveReport, SolverParams, solve_with_clock};
use crate::estimation::{EstimationError, Factor, Graph, Key, Values};

/// How the solve is initialised.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InitMode {
    /// `Staged` when the file gives no initial value for some pose (dead reckoning), else `File`.
    Auto,
    /// The file's initial values (GTSAM's reference runs).
    File,
    /// Growing prefixes of the trajectory solved with warm starts, then a final batch solve.
    Staged,
}

/// What to do with a dataset.
#[derive(Clone, Debug, PartialEq)]
pub struct SolveOptions {
    /// Gauss-Newton or Levenberg-Marquardt (batch solves, including the stages).
    pub method: Method,
    /// Sigma of the gauge prior on the first pose (every tangent component), if any.
    pub prior_sigma: Option<f64>,
    /// Feed the graph pose by pose through `Smoother::update` instead of a batch solve.
    pub incremental: bool,
    /// Initialisation of a batch solve.
    pub init: InitMode,
    /// Poses per stage of the staged initialisation.
    pub stage_poses: usize,
    /// A stage is solved only when the factors added since the last solve have a mean whitened
    /// chi2 per residual component above this at the predicted values.
    pub stage_chi2: f64,
    /// Iteration limit of each stage's solve (a stage only has to reach the optimum's basin;
    /// the final batch solve converges).
    pub stage_iterations: usize,
    /// The variable whose marginal covariance to compute, if any.
    pub marginal: Option<Key>,
    /// Batch solver iteration limit.
    pub max_iterations: usize,
    /// Parameters of the incremental smoother.
    pub smoother: SmootherParams,
}

impl Default for SolveOptions {
    fn default() -> Self {
        SolveOptions {
            method: Method::LevenbergMarquardt,
            prior_sigma: None,
            incremental: false,
            init: InitMode::Auto,
            stage_poses: 25,
            stage_chi2: 16.0,
            stage_iterations: 2,
            marginal: None,
            max_iterations: 100,
            smoother: SmootherParams::default(),
        }
    }
}

/// What a solve did.
#[derive(Clone, Debug)]
pub struct SolveOutcome {
    /// The estimate.
    pub values: Values,
    /// Factors solved, the gauge prior included.
    pub factors: usize,
    /// Iterations of the final batch solve (incremental: Gauss-Newton iterations summed over steps).
    pub iterations: usize,
    /// chi2 at the file's initial values, prior included.
    pub chi2_initial: f64,
    /// chi2 at the estimate, prior included.
    pub chi2_final: f64,
    /// Wall time of the whole solve (stages, or every update, included), seconds.
    pub time_s: f64,
    /// The initialisation actually used (`Auto` resolved; `File` for incremental runs).
    pub init: InitMode,
    /// Number of stages of a staged initialisation (0 otherwise).
    pub stages: usize,
    /// The final batch solve's report (`None` for incremental runs).
    pub report: Option<SolveReport>,
    /// Time of each `Smoother::update`, seconds (incremental runs only).
    pub step_s: Vec<f64>,
    /// Time of each settle slice run between updates, seconds (incremental runs only; see
    /// [`IncrementalRun::slice_s`]).
    pub slice_s: Vec<f64>,
    /// Time of the closing [`Smoother::settle`] after the last update, seconds (incremental
    /// runs only): what bounded updates left to reach the batch optimum.
    pub settle_s: f64,
    /// The requested marginal covariance, in the variable's tangent order.
    pub marginal: Option<(Key, DMatrix<f64>)>,
    /// Time to compute the marginal, seconds.
    pub marginal_time_s: f64,
}

/// One incremental step: a pose and the edges whose largest pose index it is.
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// The step's pose.
    pub pose: Key,
    /// Indices into the dataset's edges, in file order.
    pub edges: Vec<usize>,
}

/// Groups the dataset's edges pose by pose (see the module docs).
pub fn incremental_steps(ds: &Dataset) -> Vec<Step> {
    let mut steps: Vec<Step> = ds
        .poses
        .iter()
        .map(|&pose| Step {
            pose,
            edges: Vec::new(),
        })
        .collect();
    let position: std::collections::BTreeMap<Key, usize> =
        ds.poses.iter().enumerate().map(|(i, k)| (*k, i)).collect();
    for (e, edge) in ds.file.edges.iter().enumerate() {
        let newest = [edge.from, edge.to]
            .into_iter()
            .filter_map(|k| position.get(&k).copied())
            .max();
        if let Some(i) = newest {
            steps[i].edges.push(e);
        }
    }
    steps
}

/// Initial values for the variables a step introduces: predicted through the step's edges from
/// the variables already estimated (in `known`, or predicted earlier in this step), else the
/// file's values.
fn step_values(ds: &Dataset, step: &Step, known: &Values) -> Values {
    let mut new = Values::new();
    let has = |k: Key, new: &Values| known.contains(k) || new.contains(k);
    let get = |k: Key, new: &Values| known.variable(k).or_else(|| new.variable(k)).cloned();
    // Two sweeps: the first can predict the pose from older poses, the second then places the
    // landmarks first seen from it.
    for _ in 0..2 {
        for &e in &step.edges {
            let edge = &ds.file.edges[e];
            let (from_known, to_known) = (has(edge.from, &new), has(edge.to, &new));
            let predicted = match (from_known, to_known) {
                (true, false) => get(edge.from, &new)
                    .and_then(|from| predict_to(edge, &from))
                    .map(|v| (edge.to, v)),
                (false, true) => get(edge.to, &new)
                    .and_then(|to| predict_from(edge, &to))
                    .map(|v| (edge.from, v)),
                _ => None,
            };
            if let Some((key, v)) = predicted {
                new.insert_variable(key, v);
            }
        }
    }
    let mut wanted = vec![step.pose];
    for &e in &step.edges {
        wanted.push(ds.file.edges[e].from);
        wanted.push(ds.file.edges[e].to);
    }
    for k in wanted {
        if !has(k, &new)
            && let Some(v) = ds.values.variable(k)
        {
            new.insert_variable(k, v.clone());
        }
    }
    new
}

fn estimation(context: &str) -> impl Fn(EstimationError) -> IoError + '_ {
    move |source| IoError::Estimation {
        context: context.to_string(),
        source,
    }
}

/// Solves `ds` as `options` say.
pub fn solve_dataset(
    ds: &Dataset,
    options: &SolveOptions,
    clock: &dyn Clock,
) -> Result<SolveOutcome, IoError> {
    let graph = ds.graph_with_prior(options.prior_sigma)?;
    let chi2_initial = graph
        .chi2(&ds.values)
        .map_err(estimation("chi2 at the initial values"))?;
    let params = SolverParams {
        method: options.method,
        max_iterations: options.max_iterations,
        ..SolverParams::default()
    };
    let t0 = clock.now_s();
    let mut outcome = SolveOutcome {
        values: Values::new(),
        factors: graph.len(),
        iterations: 0,
        chi2_initial,
        chi2_final: chi2_initial,
        time_s: 0.0,
        init: InitMode::File,
        stages: 0,
        report: None,
        step_s: Vec::new(),
        slice_s: Vec::new(),
        settle_s: 0.0,
        marginal: None,
        marginal_time_s: 0.0,
    };
    if options.incremental {
        let run = run_incremental(ds, options.prior_sigma, &options.smoother, clock)?;
        outcome.values = run.values;
        outcome.step_s = run.step_s;
        outcome.slice_s = run.slice_s;
        outcome.settle_s = run.settle_s;
        outcome.iterations = run.iterations;
    } else {
        let init = match options.init {
            InitMode::Auto if ds.file.derived_pose_count() > 0 => InitMode::Staged,
            InitMode::Auto => InitMode::File,
            other => other,
        };
        outcome.init = init;
        let start = if init == InitMode::Staged {
            let (values, stages) = staged_initial_values(ds, options, &params, clock)?;
            outcome.stages = stages;
            values
        } else {
            ds.values.clone()
        };
        let (values, report) =
            solve_with_clock(&graph, &start, &params, clock).map_err(estimation("batch solve"))?;
        outcome.iterations = report.iterations;
        outcome.report = Some(report);
        outcome.values = values;
    }
    outcome.time_s = clock.now_s() - t0;
    outcome.chi2_final = graph
        .chi2(&outcome.values)
        .map_err(estimation("chi2 at the estimate"))?;
    if let Some(key) = options.marginal {
        let t = clock.now_s();
        let cov = Marginals::new(&graph, &outcome.values)
            .and_then(|m| m.covariance(key))
            .map_err(estimation(&format!("marginal covariance of {key}")))?;
        outcome.marginal_time_s = clock.now_s() - t;
        outcome.marginal = Some((key, cov));
    }
    Ok(outcome)
}

/// Feeds the dataset pose by pose through a [`Smoother`], then settles it once (so the run ends
/// at the batch optimum however loose the updates were); returns the estimate and the timings.
pub fn run_incremental(
    ds: &Dataset,
    prior_sigma: Option<f64>,
    params: &SmootherParams,
    clock: &dyn Clock,
) -> Result<IncrementalRun, IoError> {
    let mut smoother = Smoother::new(params.clone());
    let mut step_s = Vec::with_capacity(ds.poses.len());
    let mut slice_s = Vec::new();
    let mut iterations = 0;
    for (i, step) in incremental_steps(ds).iter().enumerate() {
        let new_values = step_values(ds, step, smoother.estimate());
        let mut factors: Vec<Box<dyn Factor>> = Vec::with_capacity(step.edges.len() + 1);
        if i == 0
            && let Some(sigma) = prior_sigma
        {
            factors.push(ds.gauge_prior(sigma, &ds.values)?);
        }
        for &e in &step.edges {
            factors.push(super::dataset::edge_factor(
                &ds.file.name,
                &ds.file.edges[e],
            )?);
        }
        let t = clock.now_s();
        let report = smoother
            .update(factors, new_values)
            .map_err(estimation(&format!("incremental update at {}", step.pose)))?;
        step_s.push(clock.now_s() - t);
        iterations += report.iterations;
        // Work an update deferred past its budget, and what the bookkeeping does not see, is
        // finished by settle slices between the next updates when the smoother says one is
        // due (timed apart: off the update path).
        if smoother.slice_due() {
            let t = clock.now_s();
            let progress = smoother
                .settle_slice(1)
                .map_err(estimation(&format!("settle slice after {}", step.pose)))?;
            slice_s.push(clock.now_s() - t);
            iterations += progress.report.iterations;
        }
    }
    let t = clock.now_s();
    let report = smoother
        .settle()
        .map_err(estimation("settling after the last incremental update"))?;
    let settle_s = clock.now_s() - t;
    iterations += report.iterations;
    Ok(IncrementalRun {
        values: smoother.estimate().clone(),
        step_s,
        slice_s,
        settle_s,
        iterations,
    })
}

/// What [`run_incremental`] did.
#[derive(Clone, Debug)]
pub struct IncrementalRun {
    /// The estimate after the closing settle.
    pub values: Values,
    /// Time of each update, seconds.
    pub step_s: Vec<f64>,
    /// Time of each settle slice run between updates (whenever [`Smoother::slice_due`] said
    /// one was due), seconds.
    pub slice_s: Vec<f64>,
    /// Time of the closing [`Smoother::settle`], seconds.
    pub settle_s: f64,
    /// Gauss-Newton iterations, summed over updates and the settle.
    pub iterations: usize,
}

/// The staged initialisation of the module docs; returns the values to start the final batch
/// solve from and the number of stages solved.
pub fn staged_initial_values(
    ds: &Dataset,
    options: &SolveOptions,
    params: &SolverParams,
    clock: &dyn Clock,
) -> Result<(Values, usize), IoError> {
    let steps = incremental_steps(ds);
    let stage_poses = options.stage_poses.max(1);
    let mut graph = Graph::new();
    if let Some(sigma) = options.prior_sigma {
        graph.add_boxed(ds.gauge_prior(sigma, &ds.values)?);
    }
    let mut estimate = Values::new();
    let mut stages = 0;
    // Factors added since the last solve: the graph is re-solved only once they disagree with
    // the prediction (mean whitened chi2 per residual component above the threshold), i.e. at
    // loop closures; plain odometry and new landmarks agree with the prediction by construction.
    let mut pending_from = graph.len();
    let stage_params = SolverParams {
        max_iterations: options.stage_iterations.max(1),
        ..params.clone()
    };
    let n_chunks = steps.len().div_ceil(stage_poses);
    for (s, chunk) in steps.chunks(stage_poses).enumerate() {
        for step in chunk {
            let new_values = step_values(ds, step, &estimate);
            for (k, v) in new_values.iter() {
                estimate.insert_variable(k, v.clone());
            }
            for &e in &step.edges {
                graph.add_boxed(super::dataset::edge_factor(
                    &ds.file.name,
                    &ds.file.edges[e],
                )?);
            }
        }
        // The last stage's solve is the caller's final batch solve.
        if s + 1 == n_chunks {
            break;
        }
        let pending = &graph.factors()[pending_from..];
        let dims: usize = pending.iter().map(|f| f.dim()).sum();
        let chi2: f64 = pending
            .iter()
            .map(|f| f.chi2(&estimate))
            .sum::<Result<f64, _>>()
            .map_err(estimation("staged initialisation"))?;
        if chi2 <= options.stage_chi2 * dims as f64 {
            continue;
        }
        let (solved, _) = solve_with_clock(&graph, &estimate, &stage_params, clock).map_err(
            estimation(&format!("staged initialisation, stage {}", s + 1)),
        )?;
        estimate = solved;
        stages += 1;
        pending_from = graph.len();
    }
    // Variables no step reached keep the file's values.
    for (k, v) in ds.values.iter() {
        if !estimate.contains(k) {
            estimate.insert_variable(k, v.clone());
        }
    }
    Ok((estimate, stages))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::parse_graph;

    fn dataset(text: &str) -> Dataset {
        Dataset::from_graph_file(parse_graph(text, "t.graph").unwrap()).unwrap()
    }

    #[test]
    fn steps_group_edges_by_their_newest_pose_and_predict_new_variables() {
        let ds = dataset(
            "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 5 5 0\nVERTEX_SE2 2 9 9 0\n\
             EDGE_SE2 1 0 -1 0 0 1 0 0 1 0 1\nBR 1 5 0 2 0.1 0.1\n\
             EDGE_SE2 1 2 1 0 0 1 0 0 1 0 1\nEDGE_SE2 2 0 -2 0 0 1 0 0 1 0 1\n",
        );
        let steps = incremental_steps(&ds);
        let edges: Vec<Vec<usize>> = steps.iter().map(|s| s.edges.clone()).collect();
        assert_eq!(edges, vec![vec![], vec![0, 1], vec![2, 3]]);
        // Pose 1 is predicted from pose 0 through the inverse of edge 1→0, the landmark from
        // pose 1's prediction, not from the file's (5, 5).
        let mut known = Values::new();
        known.insert(Key::pose(0), crate::estimation::Pose2::new(0.0, 0.0, 0.0));
        let new = step_values(&ds, &steps[1], &known);
        let Some(crate::estimation::Variable::Pose2(p1)) = new.variable(Key::pose(1)) else {
            panic!()
        };
        assert!((p1.x - 1.0).abs() < 1e-15 && p1.y.abs() < 1e-15);
        let Some(crate::estimation::Variable::Point2(l)) = new.variable(Key::landmark(5)) else {
            panic!()
        };
        assert!((l.0 - nalgebra::Vector2::new(3.0, 0.0)).norm() < 1e-15);
        assert_eq!(new.len(), 2);
    }

    #[test]
    fn auto_init_stages_only_dead_reckoned_files() {
        let with_vertices =
            dataset("VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0 1\n");
        let options = SolveOptions {
            prior_sigma: Some(0.1),
            ..SolveOptions::default()
        };
        let out = solve_dataset(
            &with_vertices,
            &options,
            &crate::estimation::solver::NoClock,
        )
        .unwrap();
        assert_eq!(out.init, InitMode::File);
        assert!(out.chi2_final < 1e-20);
        let odometry = dataset(
            "ODOMETRY 0 1 1 0 0 0.01 0 0 0.01 0 0.01\nODOMETRY 1 2 1 0 0.1 0.01 0 0 0.01 0 0.01\n",
        );
        let out = solve_dataset(&odometry, &options, &crate::estimation::solver::NoClock).unwrap();
        assert_eq!(out.init, InitMode::Staged);
        assert_eq!(out.factors, 3);
        assert!(out.chi2_final < 1e-20);
    }
}

//! The online benchmark of issue #2: the synthetic landmark sequence fed step by step through
//! [`Smoother::update`], timed by a clock the caller injects (the core reads no clock).

use super::{Smoother, SmootherParams};
use crate::estimation::error::EstimationError;
use crate::estimation::factor::Graph;
use crate::estimation::solver::{Method, SolverParams, solve};
use crate::estimation::synthetic::{OnlineSequence, SyntheticParams};
use crate::estimation::values::Values;
use crate::stats::percentile;

/// Updates per statistics window: "at N keyframes" means the `WINDOW` updates ending with
/// keyframe N.
pub const WINDOW: usize = 200;

/// Per-step results of an online run.
#[derive(Clone, Debug, PartialEq)]
pub struct OnlineRun {
    /// Wall time of each `update`, seconds, as measured by the injected clock.
    pub step_s: Vec<f64>,
    /// chi2 after each update.
    pub chi2: Vec<f64>,
    /// Gauss-Newton iterations of each update.
    pub iterations: Vec<usize>,
    /// Variables re-eliminated in each update (summed over its iterations).
    pub reeliminated: Vec<usize>,
    /// Wall time of each [`Smoother::settle_slice`] run between updates (one after an update
    /// whenever [`Smoother::slice_due`] says so), seconds.
    pub slice_s: Vec<f64>,
    /// Updates that deferred work past their budget.
    pub deferred: usize,
    /// Number of variables at the end.
    pub variables: usize,
    /// Number of factors at the end.
    pub factors: usize,
    /// At each requested checkpoint: the chi2 of the online estimate and of the batch optimum,
    /// from a Gauss-Newton solve of the same graph started at the online estimate.
    pub checkpoints: Vec<Checkpoint>,
    /// After the last update (when checkpoints were asked for): one [`Smoother::settle`], its
    /// time (seconds, the injected clock) and the chi2 of the estimate it ends at.
    pub settle: Option<(f64, f64)>,
    /// The Gauss-Newton (and, if it stalled, Levenberg-Marquardt) iterations of that settle.
    pub settle_iterations: usize,
    /// From the first update that revisits the start of the loop (keyframe `lap_keyframes`,
    /// where the first loop closes), the updates it took until the estimate was within
    /// [`RECOVERY_GAP`] of the batch optimum of the graph so far (1 if the closing update
    /// itself got there), checked by a batch solve after each (untimed); `None` if not within
    /// [`RECOVERY_UPDATES`] updates, or not measured (the run is shorter, or no checkpoints).
    pub recovery_updates: Option<usize>,
    /// Settle slices run between those updates (after the closing update deferred work).
    pub recovery_slices: usize,
    /// The relative chi2 gap to the batch optimum of the graph so far after each update
    /// checked for recovery (from the closing update on, until recovered or
    /// [`RECOVERY_UPDATES`] updates).
    pub recovery_gaps: Vec<f64>,
}

/// A loop closure is recovered from once the estimate is this close to the batch optimum
/// (relative chi2).
pub const RECOVERY_GAP: f64 = 1e-4;

/// Updates after the first loop closure within which recovery is looked for.
pub const RECOVERY_UPDATES: usize = 100;

/// The online estimate against the batch optimum at one keyframe count.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Checkpoint {
    /// Keyframes in the graph.
    pub keyframes: usize,
    /// chi2 of the online estimate.
    pub chi2_online: f64,
    /// chi2 of the batch optimum.
    pub chi2_batch: f64,
}

impl Checkpoint {
    /// `values` (the online estimate of a graph of `keyframes` keyframes) against the batch
    /// optimum of `graph`, from a Gauss-Newton solve started there. The estimate's own chi2,
    /// not the smoother's bookkept one (with lazy relinearisation that is the linear models').
    pub fn against_batch(
        graph: &Graph,
        values: &Values,
        keyframes: usize,
    ) -> Result<Self, EstimationError> {
        let batch = SolverParams {
            relative_error_tol: 1e-14,
            absolute_error_tol: 1e-12,
            ..SolverParams::with_method(Method::GaussNewton)
        };
        let (_, r) = solve(graph, values, &batch)?;
        Ok(Checkpoint {
            keyframes,
            chi2_online: r.chi2_initial,
            chi2_batch: r.chi2_final,
        })
    }

    /// `(online − batch) / batch`: how far above the optimum the online estimate is.
    pub fn gap_rel(&self) -> f64 {
        (self.chi2_online - self.chi2_batch) / self.chi2_batch
    }
}

/// Median and 99th percentile of the step times, milliseconds, over one window.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WindowStats {
    /// Keyframe count at the end of the window.
    pub keyframes: usize,
    /// Median update time, ms.
    pub median_ms: f64,
    /// 99th-percentile update time, ms (linear interpolation between order statistics).
    pub p99_ms: f64,
    /// Largest update time, ms.
    pub max_ms: f64,
}

impl OnlineRun {
    /// Statistics over the [`WINDOW`] updates ending with keyframe `keyframes` (fewer if the run
    /// is shorter); `None` if the run has not reached `keyframes`.
    pub fn window(&self, keyframes: usize) -> Option<WindowStats> {
        if keyframes == 0 || keyframes > self.step_s.len() {
            return None;
        }
        let ms: Vec<f64> = self.step_s[keyframes.saturating_sub(WINDOW)..keyframes]
            .iter()
            .map(|s| s * 1e3)
            .collect();
        Some(WindowStats {
            keyframes,
            median_ms: percentile(&ms, 0.5),
            p99_ms: percentile(&ms, 0.99),
            max_ms: ms.iter().copied().fold(0.0, f64::max),
        })
    }
}

/// Generates the sequence of `params` and feeds it through a smoother, initialising each new
/// pose from the current estimate and the odometry (as an online system does). `clock` returns
/// seconds from any fixed origin; it is read just before and just after each `update`. After
/// the updates ending at each of `checkpoints` keyframes, a batch Gauss-Newton solve of the same
/// graph (not timed) gives the optimum the online estimate is compared with.
pub fn run_online(
    params: &SyntheticParams,
    smoother_params: SmootherParams,
    checkpoints: &[usize],
    clock: &mut dyn FnMut() -> f64,
) -> Result<OnlineRun, EstimationError> {
    let seq = OnlineSequence::generate(params)?;
    let mut smoother = Smoother::new(smoother_params);
    let mut run = OnlineRun {
        step_s: Vec::with_capacity(seq.steps.len()),
        chi2: Vec::with_capacity(seq.steps.len()),
        iterations: Vec::with_capacity(seq.steps.len()),
        reeliminated: Vec::with_capacity(seq.steps.len()),
        slice_s: Vec::new(),
        deferred: 0,
        variables: 0,
        factors: 0,
        checkpoints: Vec::new(),
        settle: None,
        settle_iterations: 0,
        recovery_updates: None,
        recovery_slices: 0,
        recovery_gaps: Vec::new(),
    };
    let closure = params.lap_keyframes;
    let mut recovering = !checkpoints.is_empty() && seq.steps.len() > closure;
    let mut graph = Graph::new();
    // Settle slices run when the smoother says one is due (`Smoother::slice_due`): one after
    // an update, off the update path, as a daemon would run them between messages.
    let mut slices_at_closure = 0;
    for step in &seq.steps {
        let init = step.initial_values_from(smoother.estimate(), &seq.camera);
        let factors = step.factors();
        let t0 = clock();
        let report = smoother.update(factors, init)?;
        let t1 = clock();
        run.step_s.push(t1 - t0);
        run.chi2.push(report.chi2_after);
        run.iterations.push(report.iterations);
        run.reeliminated.push(report.reeliminated_variables);
        run.deferred += usize::from(report.deferred);
        if smoother.slice_due() {
            let t0 = clock();
            smoother.settle_slice(1)?;
            run.slice_s.push(clock() - t0);
        }
        run.variables = report.variables;
        run.factors = report.factors;
        if checkpoints.is_empty() {
            continue;
        }
        for f in step.factors() {
            graph.add_boxed(f);
        }
        if step.index + 1 == closure {
            slices_at_closure = run.slice_s.len();
        }
        if recovering && step.index >= closure {
            let taken = step.index - closure + 1;
            let gap =
                Checkpoint::against_batch(&graph, smoother.estimate(), step.index + 1)?.gap_rel();
            run.recovery_gaps.push(gap);
            if gap <= RECOVERY_GAP {
                run.recovery_updates = Some(taken);
                run.recovery_slices = run.slice_s.len() - slices_at_closure;
                recovering = false;
            } else if taken >= RECOVERY_UPDATES {
                recovering = false;
            }
        }
        if checkpoints.contains(&(step.index + 1)) {
            run.checkpoints.push(Checkpoint::against_batch(
                &graph,
                smoother.estimate(),
                step.index + 1,
            )?);
        }
    }
    if !checkpoints.is_empty() {
        let t0 = clock();
        let report = smoother.settle()?;
        let t1 = clock();
        run.settle_iterations = report.iterations;
        run.settle = Some((t1 - t0, graph.chi2(smoother.estimate())?));
    }
    Ok(run)
}

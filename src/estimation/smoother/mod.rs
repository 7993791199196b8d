//! The online smoother: `Smoother::update`, warm-started, staying at the batch optimum.
//!
//! By default every update adds factors and values, then iterates until the step is below
//! tolerance, so after every update the estimate is the batch optimum of the graph so far (not an
//! approximation of it, as iSAM2 with its defaults is). What differs between the engines is
//! how much of the linear system each iteration rebuilds:
//! - [`Engine::Refactor`]: relinearise every factor and refactorise the whole system with faer's
//!   sparse Cholesky each iteration (the symbolic analysis is reused while the pattern holds).
//!   Simple and exact; linear in the graph per update. The reference the fast engine is tested
//!   against.
//! - [`Engine::Local`] (default): Gauss-Newton on the region the update disturbs, grown until
//!   the gradient outside it is negligible (see `local.rs`); per-update work follows the size of
//!   the disturbance, not of the graph.
//!
//! **Bounded updates.** With a looser `decrease_tolerance` or a `max_region_variables` budget the
//! local engine stops early and bookkeeps what it leaves (`UpdateReport::remainder_chi2`);
//! [`Smoother::settle`] then solves the whole graph to the batch optimum when the caller needs it
//! (the optimum of the estimate's basin: on a dead-reckoned graph with long loops, such as Victoria
//! Park, loose enough updates can leave the basin exact ones stay in). Faster per update, at a
//! measured distance from the optimum in between (`bench smoother`).
//! `lazy_relinearization` (with a threshold like iSAM2's 0.1) goes further the same way, and with
//! it landmarks keep summaries of their observations; `ring_factors` and `ring_window` keep a
//! revisit's region to this pass's observers. Together they keep an update's cost flat lap
//! after lap (the README's table).
//!
//! A failed update (singular system, bad input) returns the error and leaves the smoother exactly
//! as it was before the call.

pub mod bench;
mod local;
mod refactor;

use std::collections::BTreeMap;

use nalgebra::DMatrix;

use super::error::EstimationError;
use super::factor::Factor;
use super::key::Key;
use super::marginals::Marginals;
use super::values::Values;

/// [`Smoother::settle`] stops once a whole-graph Gauss-Newton step would lower chi2 by less than
/// this fraction of it (a true Newton decrease, not the bookkept estimate).
pub const SETTLE_TOLERANCE: f64 = 1e-10;

/// Which linear-algebra engine the smoother runs (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Engine {
    /// Relinearise and refactorise everything each Gauss-Newton iteration (faer sparse Cholesky).
    Refactor,
    /// Gauss-Newton on the disturbed region only, grown until the outside gradient is negligible.
    Local,
}

/// Smoother parameters.
#[derive(Clone, Debug, PartialEq)]
pub struct SmootherParams {
    /// Gauss-Newton iterations per update, at most.
    pub max_iterations: usize,
    /// Converged when the largest tangent-space step component is below this.
    pub step_tolerance: f64,
    /// Converged when chi2 decreases by less than this fraction in an iteration.
    pub relative_chi2_tolerance: f64,
    /// The linear-algebra engine.
    pub engine: Engine,
    /// [`Engine::Local`]: rings of neighbours added around the disturbed variables at first.
    pub local_hops: usize,
    /// [`Engine::Local`]: the region grows until the chi2 decrease still available outside it,
    /// summed over variables (`Σ gᵀ D⁻¹ g`, D each variable's diagonal Hessian block), is at
    /// most this fraction of chi2.
    pub decrease_tolerance: f64,
    /// [`Engine::Local`]: within a round, a factor is relinearised once one of its variables
    /// moves more than this (tangent ∞-norm) from its linearisation point; until then its linear
    /// model stands in for it.
    pub relinearize_threshold: f64,
    /// [`Engine::Local`]: relinearise only past `relinearize_threshold`, ever (iSAM2's rule).
    /// `false` (default): every update also ends by relinearising each variable that moved at
    /// all (more than 1e-6), so its chi2 and the gradients it bookkeeps are the factors' own.
    /// `true` leaves variables that moved less than the threshold on their linear models: an
    /// update then ends at the optimum of those models, which is cheaper on small graphs and at
    /// loop closures. [`Smoother::settle`] relinearises exactly either way.
    pub lazy_relinearization: bool,
    /// [`Engine::Local`]: a ring of neighbours follows at most this many of each variable's
    /// newest factors (for a landmark: its latest observers, not every pose that ever saw it).
    /// Variables left out are bookkept like any other remainder and join the region once it
    /// exceeds the tolerance; on revisits this keeps regions from growing with the number of
    /// laps. `None` (default): every factor.
    pub ring_factors: Option<usize>,
    /// [`Engine::Local`]: a ring of neighbours follows only factors added by the last `n`
    /// updates (a landmark's observers from the current pass, not from earlier laps). Older
    /// observers are bookkept like any remainder and join once it exceeds the tolerance, which
    /// keeps an update's region the same size lap after lap. `None` (default): any age.
    pub ring_window: Option<usize>,
    /// [`Engine::Local`] with `lazy_relinearization`: each landmark (a Point2 or Point3 with at
    /// least 16 factors) keeps its observations from poses outside the current region as one
    /// summary, `Σ JᵀJ` and `Σ Jᵀr` of their linear models, so an update that moves the
    /// landmark reads that summary instead of every observation of every earlier lap. The
    /// arithmetic differs, not the bookkeeping: the observers' gradients are still updated
    /// (`J_poseᵀ J_landmark Δ` each), and a settle dissolves every summary. `true` (default).
    pub landmark_summaries: bool,
    /// [`Engine::Local`]: bounded updates. `Some(n)`: an update re-solves at most about `n`
    /// variables (the new ones and their neighbours first, then the largest remainders), and
    /// whatever is left outside stays bookkept as pending until a later update reaches it or
    /// [`Smoother::settle`] solves the whole graph. `None` (default): every update grows its
    /// region until the remainder is within `decrease_tolerance`.
    pub max_region_variables: Option<usize>,
}

impl Default for SmootherParams {
    fn default() -> Self {
        SmootherParams {
            max_iterations: 30,
            step_tolerance: 1e-6,
            relative_chi2_tolerance: 1e-12,
            engine: Engine::Local,
            local_hops: 1,
            decrease_tolerance: 1e-9,
            relinearize_threshold: 1e-4,
            lazy_relinearization: false,
            ring_factors: None,
            ring_window: None,
            landmark_summaries: true,
            max_region_variables: None,
        }
    }
}

impl SmootherParams {
    /// Whether updates keep landmark summaries: asked for, and only with lazy relinearisation.
    pub fn landmark_summaries_active(&self) -> bool {
        self.lazy_relinearization && self.landmark_summaries
    }

    /// Settings for long flights that revisit their path: bounded updates (`decrease_tolerance`
    /// 1e-6), lazy relinearisation past 0.1 with landmark summaries, and rings through each
    /// variable's newest 20 factors from the last 20 updates. Updates then cost about what a
    /// first pass's do, lap after lap, and leave a bookkept remainder (about 1e-3 of chi2 at
    /// most on the benchmark flight) that [`Smoother::settle`] removes when the optimum itself
    /// is needed. The default is exact updates instead.
    pub fn online_flight() -> Self {
        SmootherParams {
            decrease_tolerance: 1e-6,
            relinearize_threshold: 0.1,
            lazy_relinearization: true,
            ring_factors: Some(20),
            ring_window: Some(20),
            landmark_summaries: true,
            ..SmootherParams::default()
        }
    }
}

/// What one `update` did. The smoother reads no clock: the caller times `update`.
#[derive(Clone, Debug, PartialEq)]
pub struct UpdateReport {
    /// Gauss-Newton iterations run.
    pub iterations: usize,
    /// chi2 of the whole graph (new factors included) at the warm start, before iterating.
    pub chi2_before: f64,
    /// chi2 after the update.
    pub chi2_after: f64,
    /// Variables in the smoother after the update.
    pub variables: usize,
    /// Factors in the smoother after the update.
    pub factors: usize,
    /// Factor linearisations computed, summed over iterations.
    pub relinearized_factors: usize,
    /// Variables whose elimination was recomputed, summed over iterations.
    pub reeliminated_variables: usize,
    /// The bookkept chi2 decrease still available after the update (`Σ gᵀ D⁻¹ g` over pending
    /// variables; 0 for [`Engine::Refactor`]). A block-diagonal estimate: it can underestimate a
    /// loop-wide mode, so [`Smoother::settle`] is the way to be sure.
    pub remainder_chi2: f64,
}

/// Position of each variable in the stacked tangent vector.
#[derive(Clone, Debug, Default)]
pub(crate) struct Layout {
    /// Key → (offset, dim), in key order.
    pub slots: BTreeMap<Key, (usize, usize)>,
    /// Total dimension.
    pub dim: usize,
}

impl Layout {
    pub(crate) fn of(values: &Values) -> Self {
        let mut slots = BTreeMap::new();
        let mut dim = 0;
        for (k, v) in values.iter() {
            slots.insert(k, (dim, v.dim()));
            dim += v.dim();
        }
        Layout { slots, dim }
    }

    /// The key whose slot holds scalar index `i`.
    pub(crate) fn key_at(&self, i: usize) -> Option<Key> {
        self.slots
            .iter()
            .find(|(_, (o, d))| (*o..*o + *d).contains(&i))
            .map(|(k, _)| *k)
    }
}

/// The incremental smoother.
#[derive(Debug)]
pub struct Smoother {
    params: SmootherParams,
    factors: Vec<Box<dyn Factor>>,
    values: Values,
    chi2: f64,
    engine: refactor::RefactorEngine,
    local: local::LocalEngine,
}

impl Smoother {
    /// An empty smoother.
    pub fn new(params: SmootherParams) -> Self {
        Smoother {
            params,
            factors: Vec::new(),
            values: Values::new(),
            chi2: 0.0,
            engine: refactor::RefactorEngine::default(),
            local: local::LocalEngine::default(),
        }
    }

    /// The parameters.
    pub fn params(&self) -> &SmootherParams {
        &self.params
    }

    /// Adds factors and the initial values of new variables, then iterates to the optimum of the
    /// whole graph. On error the smoother is left as it was before the call.
    pub fn update(
        &mut self,
        new_factors: Vec<Box<dyn Factor>>,
        new_values: Values,
    ) -> Result<UpdateReport, EstimationError> {
        for (k, _) in new_values.iter() {
            if self.values.contains(k) {
                return Err(EstimationError::Invalid(format!(
                    "update: new value for {k}, which already has a value"
                )));
            }
        }
        for f in &new_factors {
            for &k in f.keys() {
                if !self.values.contains(k) && !new_values.contains(k) {
                    return Err(EstimationError::MissingKey(k));
                }
            }
        }
        let n_old = self.factors.len();
        let new_keys: Vec<Key> = new_values.keys().collect();
        for (k, v) in new_values.iter() {
            self.values.insert_variable(k, v.clone());
        }
        self.factors.extend(new_factors);
        let result = match self.params.engine {
            Engine::Refactor => {
                let saved_values = self.values.clone();
                let r = self
                    .engine
                    .optimize(&self.params, &self.factors, &mut self.values);
                if r.is_err() {
                    self.values = saved_values;
                }
                r
            }
            Engine::Local => self.update_local(n_old, &new_keys),
        };
        match result {
            Ok(report) => {
                self.chi2 = report.chi2_after;
                Ok(report)
            }
            Err(e) => {
                for k in &new_keys {
                    self.values.remove(*k);
                }
                self.factors.truncate(n_old);
                self.engine.invalidate();
                self.local.truncate(n_old, &new_keys);
                Err(e)
            }
        }
    }

    fn update_local(
        &mut self,
        n_old: usize,
        new_keys: &[Key],
    ) -> Result<UpdateReport, EstimationError> {
        let chi2_before = self.chi2
            + self
                .local
                .add_factors(&self.factors, n_old, new_keys, &self.values)?;
        let mut undo = local::Undo::default();
        match self.local.optimize(
            &self.params,
            &self.factors,
            &mut self.values,
            n_old,
            new_keys,
            chi2_before,
            &mut undo,
        ) {
            Ok(r) => Ok(self.local_report(&r, chi2_before)),
            Err(e) => {
                for (k, v) in std::mem::take(&mut undo.values) {
                    self.values.insert_variable(k, v);
                }
                self.local.restore(undo);
                Err(e)
            }
        }
    }

    /// Gauss-Newton on the whole graph until the step's predicted chi2 decrease is at most
    /// [`SETTLE_TOLERANCE`] of chi2 (Levenberg-Marquardt if Gauss-Newton stalls): the batch
    /// optimum of the current estimate's basin, whatever bounded updates left pending. Updates
    /// loose enough to leave that basin (lazy relinearisation or short rings at a tolerance of
    /// 1e-4 on Victoria Park) end elsewhere than exact updates would. After exact updates there
    /// is little left to do. On error the smoother is left as it was.
    pub fn settle(&mut self) -> Result<UpdateReport, EstimationError> {
        let chi2_before = self.chi2;
        let report = match self.params.engine {
            Engine::Refactor => UpdateReport {
                iterations: 0,
                chi2_before,
                chi2_after: chi2_before,
                variables: self.values.len(),
                factors: self.factors.len(),
                relinearized_factors: 0,
                reeliminated_variables: 0,
                remainder_chi2: 0.0,
            },
            Engine::Local => {
                let mut undo = local::Undo::default();
                match self.settle_local(chi2_before, &mut undo) {
                    Ok(report) => report,
                    Err(e) => {
                        for (k, v) in std::mem::take(&mut undo.values) {
                            self.values.insert_variable(k, v);
                        }
                        self.local.restore(undo);
                        return Err(e);
                    }
                }
            }
        };
        self.chi2 = report.chi2_after;
        Ok(report)
    }

    /// The report of a local-engine run that started at `chi2_before`.
    fn local_report(&self, r: &local::LocalReport, chi2_before: f64) -> UpdateReport {
        UpdateReport {
            iterations: r.iterations,
            chi2_before,
            chi2_after: chi2_before + r.chi2_delta,
            variables: self.values.len(),
            factors: self.factors.len(),
            relinearized_factors: r.relinearized,
            reeliminated_variables: r.region_variables,
            remainder_chi2: self.local.pending_decrease(),
        }
    }

    /// [`Self::settle`] on the local engine: one whole-graph Gauss-Newton round, and if that
    /// stalls short of the tolerance (far from the optimum its line search can fail), a
    /// safeguard: Levenberg-Marquardt on the whole graph from there, after which every factor is
    /// relinearised at its result.
    fn settle_local(
        &mut self,
        chi2_before: f64,
        undo: &mut local::Undo,
    ) -> Result<UpdateReport, EstimationError> {
        let r = self.local.settle(
            &self.params,
            &self.factors,
            &mut self.values,
            chi2_before,
            SETTLE_TOLERANCE,
            undo,
        )?;
        let mut report = self.local_report(&r, chi2_before);
        if r.converged || self.factors.is_empty() {
            return Ok(report);
        }
        for (k, v) in self.values.iter() {
            undo.values.entry(k).or_insert_with(|| v.clone());
        }
        let graph = super::factor::Graph::from_factors(std::mem::take(&mut self.factors));
        let params = super::solver::SolverParams {
            max_iterations: 100,
            ..super::solver::SolverParams::with_method(super::solver::Method::LevenbergMarquardt)
        };
        let solved = super::solver::solve(&graph, &self.values, &params);
        self.factors = graph.into_factors();
        let (values, lm) = solved?;
        self.values = values;
        report.chi2_after = self.local.resync(&self.factors, &self.values, undo)?;
        report.iterations += lm.iterations;
        report.relinearized_factors += self.factors.len();
        Ok(report)
    }

    /// The current estimate.
    pub fn estimate(&self) -> &Values {
        &self.values
    }

    /// chi2 of the graph at the current estimate (`Σ‖r‖²_Σ`, twice GTSAM's `error()`).
    pub fn chi2(&self) -> f64 {
        self.chi2
    }

    /// Number of factors.
    pub fn num_factors(&self) -> usize {
        self.factors.len()
    }

    /// The factors, in insertion order.
    pub fn factors(&self) -> &[Box<dyn Factor>] {
        &self.factors
    }

    /// Marginal covariance of one variable at the current estimate (tangent order of its type).
    pub fn marginal_covariance(&mut self, key: Key) -> Result<DMatrix<f64>, EstimationError> {
        self.joint_marginal(&[key])
    }

    /// The marginals at the current estimate as a value of their own (every factor linearised
    /// once, one fill-reducing order), which answers joint-covariance queries from `&self` and
    /// from several threads: what a planner's belief needs while the smoother goes on.
    pub fn marginals(&self) -> Result<Marginals, EstimationError> {
        use rayon::prelude::*;
        let linear = self
            .factors
            .par_iter()
            .map(|f| f.linearize(&self.values))
            .collect::<Result<Vec<_>, _>>()?;
        Marginals::from_linear_factors(linear, &self.values)
    }

    /// Joint marginal covariance of `keys` at the current estimate, blocks in the order given.
    pub fn joint_marginal(&mut self, keys: &[Key]) -> Result<DMatrix<f64>, EstimationError> {
        for &k in keys {
            if !self.values.contains(k) {
                return Err(EstimationError::MissingKey(k));
            }
        }
        self.engine
            .joint_marginal(&self.factors, &self.values, keys)
    }
}

/// Total chi2 of `factors` at `values`.
pub(crate) fn total_chi2(
    factors: &[Box<dyn Factor>],
    values: &Values,
) -> Result<f64, EstimationError> {
    let mut s = 0.0;
    for f in factors {
        s += f.chi2(values)?;
    }
    Ok(s)
}

#[cfg(test)]
mod tests;

//! The online smoother: `Smoother::update`, warm-started, with `Smoother::settle` (whole, or
//! in slices) to reach the batch optimum.
//!
//! **Engines.** What differs between them is how much of the linear system each iteration
//! rebuilds:
//! - [`Engine::Refactor`]: relinearise every factor and refactorise the whole system with faer's
//!   sparse Cholesky each iteration (the symbolic analysis is reused while the pattern holds).
//!   Simple and exact; linear in the graph per update. The reference the fast engine is tested
//!   against.
//! - [`Engine::Local`] (default): Gauss-Newton on the region the update disturbs, grown until
//!   the chi2 decrease still available outside it (bookkept per variable) is below a tolerance
//!   (see `local.rs`); per-update work follows the size of the disturbance, not of the graph.
//!
//! **The default** ([`SmootherParams::default`]), what `solve --incremental`, `bench smoother`
//! and the daemon use without flags, is one set of settings for every input, which chooses per
//! update from what it sees:
//! - *Tolerance by what the update observes.* An update whose new factors re-observe a landmark
//!   that an earlier update added, with a surprising error (their chi2 at the warm start above
//!   `surprise_chi2_per_dim`, 9, per residual component: a loop closed after drift), solves
//!   until the remainder is 1e-6 of chi2. Every other update (odometry, pose-to-pose loop
//!   closures, routine re-observations) stops at `routine_decrease_tolerance`, 1e-3. Loose
//!   pose-graph corrections stay in the optimum's basin and the closing settle removes what they
//!   leave (every pose graph measured, generated ones of other seeds and sizes included); a
//!   dead-reckoned path that closes its loop through landmarks does not (Victoria Park with
//!   loose updates there ends in a local minimum near 13,000 against the optimum's 4,678), so
//!   those updates stay tight.
//! - *Rings cut only at much-observed variables.* An update's region grows by rings of
//!   neighbours; at a variable with 16 or more factors (a landmark seen on many passes) a ring
//!   follows only its newest 20 factors of the last 20 updates, so a revisit re-solves this
//!   pass, not every lap. A pose's rings are never cut, so a loop closure's region follows the
//!   loop.
//! - Lazy relinearisation past 0.1 (iSAM2's rule), with landmark summaries (`local.rs`).
//! - *A work budget per update* ([`SmootherParams::max_update_work`],
//!   [`DEFAULT_UPDATE_WORK`] Jacobian entries, which says how it was chosen): a region grows
//!   and a round iterates only as far as the budget affords. A disturbance that does not fit
//!   (the first loop closure of a flight) is left bookkept and the update reports
//!   [`UpdateReport::deferred`]. A round is priced at the factors it holds: a landmark's
//!   summarised history costs a revisit nothing.
//! - *Settle slices when due.* [`Smoother::slice_due`] tells an online caller when to run one
//!   [`Smoother::settle_slice`] between updates: after an update deferred work, while the last
//!   slice bought more than routine updates leave, and periodically, once the updates since the
//!   last slice have spent [`SLICE_WORK_RATIO`] times a slice's work (the bookkept remainder
//!   is block-diagonal and misses loop-wide drift; only a whole-graph step sees it).
//!   `solve --incremental` and `bench smoother` run them and time them apart from the updates.
//!   A slice is one whole-graph iteration, so it is not bounded by the update budget.
//!
//! [`SmootherParams::exact`] is the other end: the estimate is the batch optimum after every
//! update, at a cost that grows with every loop. [`SmootherParams::online_flight`] is the
//! default with the tight tolerance for every update.
//!
//! **Between settles** the estimate is within a bookkept remainder of the optimum
//! (`UpdateReport::remainder_chi2`, a block-diagonal estimate that can underestimate a
//! loop-wide mode). [`Smoother::settle`] runs whole-graph Gauss-Newton to the optimum of the
//! estimate's basin. **Anytime settle:** [`Smoother::settle_slice`]`(n)` runs at most `n`
//! whole-graph iterations and returns a [`SettleProgress`] whose `done` says whether the
//! optimum is reached; call it between other work (updates may come in between) until done,
//! and the slices together end where one `settle` ends. [`Smoother::settle_until`] takes a
//! caller's `keep_going` closure instead (for a deadline on the caller's clock: the smoother
//! reads none). A daemon that must plan on the optimum without stopping its link:
//!
//! ```
//! # use sightline::estimation::smoother::{Smoother, SmootherParams};
//! # let mut smoother = Smoother::new(SmootherParams::default());
//! # let mut link_has_work = || false;
//! loop {
//!     if smoother.settle_slice(1)?.done {
//!         break; // plan on smoother.estimate() and smoother.marginals()
//!     }
//!     if link_has_work() {
//!         // serve the link; a `smoother.update(..)` here is fine, the next slice goes on
//!     }
//! }
//! # Ok::<(), sightline::estimation::EstimationError>(())
//! ```
//!
//! A slice costs one whole-graph iteration (relinearisation, assembly, ordering and
//! factorisation of the whole graph: 60–200 ms at 5,000 keyframes of the online flight, up to
//! 1.1 s at 20,000): the budget is iterations, not a bound on one call's time.
//!
//! A failed update, settle or slice (singular system, bad input) returns the error and leaves
//! the smoother's graph and estimate exactly as they were before the call.

// The online benchmark's driver (`bench smoother`): a fixture, not the API.
#[cfg(any(test, feature = "bench-fixtures"))]
#[doc(hidden)]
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
    /// [`Engine::Local`]: the tolerance of a routine update, one that needs no tight solve to
    /// stay in the optimum's basin: it adds only poses and pose factors (odometry, pose loop
    /// closures), or its new factors are not surprising (chi2 at the warm start at most
    /// `surprise_chi2_per_dim` per residual component). An update that re-observes a landmark
    /// (a point variable an earlier update added) with a surprising error, as a dead-reckoned
    /// path closing its loop through the landmarks it mapped does, gets `decrease_tolerance`.
    /// `None`: `decrease_tolerance` for every update.
    pub routine_decrease_tolerance: Option<f64>,
    /// [`Engine::Local`] with `routine_decrease_tolerance`: the new factors' chi2 at the warm
    /// start, per residual component, above which a landmark re-observation is a surprise
    /// (a loop closed after drift) and solved to `decrease_tolerance`.
    pub surprise_chi2_per_dim: f64,
    /// [`Engine::Local`]: bounded updates. `Some(n)`: an update re-solves at most about `n`
    /// variables (the new ones and their neighbours first, then the largest remainders), and
    /// whatever is left outside stays bookkept as pending until a later update reaches it or
    /// [`Smoother::settle`] solves the whole graph. `None` (default): every update grows its
    /// region until the remainder is within `decrease_tolerance`.
    pub max_region_variables: Option<usize>,
    /// [`Engine::Local`]: the work budget of one update, in Jacobian entries per iteration:
    /// each Gauss-Newton iteration of a round, and its closing relinearisation, costs the
    /// entries of its factors' Jacobians (residual rows times the dimensions of the factor's
    /// variables: 27 for a range-bearing observation of a Pose3 and a Point3, 72 for a Pose3
    /// between, 18 for a Pose2 between), so a round on 3-D poses, whose blocks cost more to
    /// assemble and factorise, is charged more than one on 2-D poses. A region grows only while the budget leaves room for about three
    /// iterations on it, and a round stops at the iterations the budget affords; the first
    /// round always runs at least one, so the new variables are solved. What does not fit
    /// stays bookkept as pending and the update reports [`UpdateReport::deferred`]: the caller
    /// finishes it with [`Smoother::settle_slice`] between updates. Work, not time, so the
    /// core stays deterministic. `None`: unbounded.
    pub max_update_work: Option<usize>,
}

impl Default for SmootherParams {
    /// The one default, for flights and for graph files alike: updates bounded by a work budget
    /// ([`DEFAULT_UPDATE_WORK`]; what does not fit is deferred to settle slices) that choose
    /// their tolerance from what they see (1e-6 of chi2 when an update re-observes a landmark
    /// with a surprising error, 1e-3 otherwise; see the module documentation), lazy
    /// relinearisation past 0.1 (iSAM2's threshold) with landmark summaries, and rings that
    /// follow a much-observed landmark's newest 20 factors from the last 20 updates (a pose's
    /// rings are never cut). Between updates the estimate sits within a bookkept remainder of
    /// the optimum; [`Smoother::settle`] (or its slices, [`Smoother::settle_slice`]) ends at
    /// the optimum. [`SmootherParams::exact`] is the optimum after every update instead.
    fn default() -> Self {
        SmootherParams {
            decrease_tolerance: 1e-6,
            routine_decrease_tolerance: Some(1e-3),
            surprise_chi2_per_dim: 9.0,
            relinearize_threshold: 0.1,
            lazy_relinearization: true,
            ring_factors: Some(20),
            ring_window: Some(20),
            max_update_work: Some(DEFAULT_UPDATE_WORK),
            ..SmootherParams::exact()
        }
    }
}

impl SmootherParams {
    /// Exact updates: every update iterates until the remainder is below 1e-9 of chi2 and
    /// relinearises whatever moved, so after each update the estimate is the batch optimum of
    /// the graph so far. Costs most where loops close often (every update then bends them).
    pub fn exact() -> Self {
        SmootherParams {
            max_iterations: 30,
            step_tolerance: 1e-6,
            relative_chi2_tolerance: 1e-12,
            engine: Engine::Local,
            local_hops: 1,
            decrease_tolerance: 1e-9,
            routine_decrease_tolerance: None,
            surprise_chi2_per_dim: 9.0,
            relinearize_threshold: EXACT_RELINEARIZE_THRESHOLD,
            lazy_relinearization: false,
            ring_factors: None,
            ring_window: None,
            landmark_summaries: true,
            max_region_variables: None,
            max_update_work: None,
        }
    }

    /// Whether updates keep landmark summaries: asked for, and only with lazy relinearisation.
    pub fn landmark_summaries_active(&self) -> bool {
        self.lazy_relinearization && self.landmark_summaries
    }

    /// The settings of the online benchmark before the default chose its tolerance per
    /// update: the default's, with `decrease_tolerance` 1e-6 for every update (routine ones
    /// included).
    pub fn online_flight() -> Self {
        SmootherParams {
            routine_decrease_tolerance: None,
            ..SmootherParams::default()
        }
    }
}

/// The default's work budget per update, Jacobian entries ([`SmootherParams::max_update_work`],
/// `--max-work`), as measured (`solve --incremental` on generated 3-D and 2-D pose graphs and
/// sphere2500, `bench smoother` on the 5,000-keyframe flight; 150,000, 250,000 and 350,000
/// tried): the smallest tried, the only one that kept every 3-D pose graph's largest update
/// (7.8–11.6 ms) under iSAM2's (21–37 ms) while the flight's largest stayed 6.6 ms (one
/// update deferred, six settle slices). Larger budgets let 3-D loop closures run 19–39 ms.
pub const DEFAULT_UPDATE_WORK: usize = 150_000;

/// The relinearisation threshold of exact updates and of [`Smoother::settle`] (tangent ∞-norm):
/// a factor whose variables moved less keeps its linearisation within a Gauss-Newton round.
pub const EXACT_RELINEARIZE_THRESHOLD: f64 = 1e-4;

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
    /// Work spent, in Jacobian entries per iteration (see [`SmootherParams::max_update_work`]; 0 for
    /// [`Engine::Refactor`]).
    pub work: usize,
    /// The update stopped at its budget ([`SmootherParams::max_update_work`] or
    /// `max_region_variables`) with more than its tolerance still to do: run
    /// [`Smoother::settle_slice`] between the next updates until one reports `done`.
    pub deferred: bool,
}

impl UpdateReport {
    /// Adds `next`, a run that followed this one (a slice after a slice, a settle after
    /// slices), to it: the work summed, the end state `next`'s.
    pub fn absorb(&mut self, next: &UpdateReport) {
        self.iterations += next.iterations;
        self.relinearized_factors += next.relinearized_factors;
        self.reeliminated_variables += next.reeliminated_variables;
        self.work += next.work;
        self.chi2_after = next.chi2_after;
        self.remainder_chi2 = next.remainder_chi2;
        self.variables = next.variables;
        self.factors = next.factors;
    }
}

/// What a slice of an anytime settle ([`Smoother::settle_slice`], [`Smoother::settle_until`])
/// did, and whether the settle is finished.
#[derive(Clone, Debug, PartialEq)]
pub struct SettleProgress {
    /// The estimate is at the optimum to [`SETTLE_TOLERANCE`]: nothing is left to settle
    /// (until the next update).
    pub done: bool,
    /// Slices this progress covers (1 for `settle_slice`).
    pub slices: usize,
    /// The slices' work: iterations, chi2 before the first and after the last, and what is
    /// still bookkept as pending.
    pub report: UpdateReport,
}

/// A slice run between updates is followed right away by another ([`Smoother::slice_due`])
/// while it lowers chi2 by more than this fraction of it, or by more than the routine updates'
/// tolerance if that is larger: new updates keep adding routine remainders of their own, so
/// [`SettleProgress::done`], the optimum to [`SETTLE_TOLERANCE`], may not come while the flight
/// goes on, and past this a slice finds no more than they left.
pub const SLICE_CONTINUE_DECREASE: f64 = 1e-5;

/// A periodic settle slice ([`Smoother::slice_due`]) is due once the updates since the last
/// slice have spent this many times the work of one whole-graph iteration (two passes over
/// every factor's Jacobian: its linearisation and its share of the factorisation), so slices
/// take at most about half the updates' work and the period grows with the graph. Periodic
/// because the bookkept remainder is block-diagonal: a loop-wide mode (the drift a long loop
/// closes through many landmark re-observations, none surprising on its own) can hold 20–40×
/// what it says, and only a whole-graph step sees it. Seeds 1 and 7 of the online flight at
/// 1,100 and 20,000 keyframes left the estimate 0.2–3 % above the optimum without them.
pub const SLICE_WORK_RATIO: usize = 2;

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
    /// Work the updates spent since the last settle slice (for [`Smoother::slice_due`]).
    work_since_slice: usize,
    /// An update deferred work, or the last slice was worth another.
    slice_wanted: bool,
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
            work_since_slice: 0,
            slice_wanted: false,
        }
    }

    /// Whether an online caller should run one [`Smoother::settle_slice`]`(1)` before the next
    /// update (off the update path: between messages, or timed apart): an update deferred
    /// work past its budget, the last slice still lowered chi2 by more than the routine
    /// updates' tolerance (at least [`SLICE_CONTINUE_DECREASE`]) of it, or the updates since
    /// the last slice have spent [`SLICE_WORK_RATIO`] times the work of a slice (a failed
    /// slice counts as run). Bookkeeping of the smoother's own
    /// work: it reads no clock. Always `false` for [`Engine::Refactor`], whose updates end
    /// at the optimum.
    pub fn slice_due(&self) -> bool {
        if self.params.engine != Engine::Local || self.factors.is_empty() {
            return false;
        }
        self.slice_wanted || self.work_since_slice >= SLICE_WORK_RATIO * 2 * self.local.total_cost()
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
                return Err(EstimationError::AlreadyHasValue(k));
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
                self.work_since_slice = self.work_since_slice.saturating_add(report.work);
                self.slice_wanted |= report.deferred;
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
        let new_chi2 = self
            .local
            .add_factors(&self.factors, n_old, new_keys, &self.values)?;
        let chi2_before = self.chi2 + new_chi2;
        let mut undo = local::Undo::default();
        match self.local.optimize(
            &self.params,
            &self.factors,
            &mut self.values,
            n_old,
            new_keys,
            chi2_before,
            new_chi2,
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
    /// optimum of the current estimate's basin, whatever bounded updates left pending. After
    /// exact updates there is little left to do. On error the smoother is left as it was. To
    /// settle without stopping for the whole of it, see [`Smoother::settle_slice`].
    pub fn settle(&mut self) -> Result<UpdateReport, EstimationError> {
        Ok(self.settle_with(self.params.max_iterations, true)?.report)
    }

    /// One slice of an anytime settle: at most `max_iterations` whole-graph Gauss-Newton
    /// iterations (each one relinearisation of the factors whose variables moved and one
    /// factorisation of the whole graph), then back to the caller. Call it again (updates may
    /// come in between) until [`SettleProgress::done`]: the slices together end where one
    /// [`Smoother::settle`] ends, the optimum to [`SETTLE_TOLERANCE`]. Pure: the budget is
    /// work, not time; [`Smoother::settle_until`] takes a caller's clock instead.
    ///
    /// A slice learns that the settle is done from the step it computes first (one
    /// factorisation), so the last slice costs one iteration's factorisation. If Gauss-Newton
    /// stalls short of the tolerance (far from the optimum a line search can fail), that
    /// slice finishes with a whole-graph Levenberg-Marquardt solve, unsliced. On error the
    /// smoother is left as it was before the slice.
    ///
    /// ```
    /// # use sightline::estimation::smoother::{Smoother, SmootherParams};
    /// # let mut smoother = Smoother::new(SmootherParams::default());
    /// // Between two messages of the link, one iteration at a time:
    /// loop {
    ///     let progress = smoother.settle_slice(1)?;
    ///     if progress.done {
    ///         break;
    ///     }
    ///     // ... serve the link, or feed `smoother.update(..)` ...
    /// }
    /// # Ok::<(), sightline::estimation::EstimationError>(())
    /// ```
    pub fn settle_slice(
        &mut self,
        max_iterations: usize,
    ) -> Result<SettleProgress, EstimationError> {
        self.settle_with(max_iterations.max(1), false)
    }

    /// Settle slices of one iteration each while `keep_going()` says so (a deadline the caller
    /// checks against its own clock: `|| clock.now() < deadline`), at least one; returns the
    /// progress of all of them together. The smoother reads no clock itself.
    pub fn settle_until(
        &mut self,
        mut keep_going: impl FnMut() -> bool,
    ) -> Result<SettleProgress, EstimationError> {
        let mut total = self.settle_slice(1)?;
        while !total.done && keep_going() {
            let next = self.settle_slice(1)?;
            total.done = next.done;
            total.slices += 1;
            total.report.absorb(&next.report);
        }
        Ok(total)
    }

    /// A settle of at most `max_iterations` Gauss-Newton iterations; with `finish`, running
    /// out of them counts as a stall (Levenberg-Marquardt finishes the job).
    fn settle_with(
        &mut self,
        max_iterations: usize,
        finish: bool,
    ) -> Result<SettleProgress, EstimationError> {
        let chi2_before = self.chi2;
        let (report, done) = match self.params.engine {
            Engine::Refactor => (
                UpdateReport {
                    iterations: 0,
                    chi2_before,
                    chi2_after: chi2_before,
                    variables: self.values.len(),
                    factors: self.factors.len(),
                    relinearized_factors: 0,
                    reeliminated_variables: 0,
                    remainder_chi2: 0.0,
                    work: 0,
                    deferred: false,
                },
                true,
            ),
            Engine::Local => {
                let mut undo = local::Undo::default();
                match self.settle_local(chi2_before, max_iterations, finish, &mut undo) {
                    Ok(out) => out,
                    Err(e) => {
                        for (k, v) in std::mem::take(&mut undo.values) {
                            self.values.insert_variable(k, v);
                        }
                        self.local.restore(undo);
                        // The schedule counts a failed slice as run, so an online caller does
                        // not retry a whole-graph iteration that fails after every update.
                        self.work_since_slice = 0;
                        self.slice_wanted = false;
                        return Err(e);
                    }
                }
            }
        };
        self.chi2 = report.chi2_after;
        let progress = SettleProgress {
            done,
            slices: 1,
            report,
        };
        self.work_since_slice = 0;
        // Another slice right away only while one buys more than what routine updates leave
        // between two slices (their tolerance): less than that, the periodic slice keeps up.
        let r = &progress.report;
        let keep_up = self
            .params
            .routine_decrease_tolerance
            .unwrap_or(self.params.decrease_tolerance)
            .max(SLICE_CONTINUE_DECREASE);
        self.slice_wanted = !done && r.chi2_before - r.chi2_after > keep_up * r.chi2_after;
        Ok(progress)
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
            work: r.work,
            deferred: r.deferred,
        }
    }

    /// [`Self::settle_with`] on the local engine: one whole-graph Gauss-Newton round of at
    /// most `max_iterations`, and if that stalls short of the tolerance (far from the optimum
    /// its line search can fail), a safeguard: Levenberg-Marquardt on the whole graph from
    /// there, after which every factor is relinearised at its result. Returns the report and
    /// whether the settle is done (false only when the budget ran out and not `finish`).
    fn settle_local(
        &mut self,
        chi2_before: f64,
        max_iterations: usize,
        finish: bool,
        undo: &mut local::Undo,
    ) -> Result<(UpdateReport, bool), EstimationError> {
        let r = self.local.settle(
            &self.params,
            &self.factors,
            &mut self.values,
            chi2_before,
            SETTLE_TOLERANCE,
            max_iterations,
            undo,
        )?;
        let mut report = self.local_report(&r, chi2_before);
        if r.converged || self.factors.is_empty() {
            return Ok((report, true));
        }
        if r.exhausted && !finish {
            return Ok((report, false));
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
        Ok((report, true))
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

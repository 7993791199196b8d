//! The incremental engine: Gauss-Newton on the region of the graph an update disturbs, grown
//! until what is left outside it is worth less than a set fraction of chi2.
//!
//! **Bookkeeping.** Between updates the estimate is the optimum up to a bookkept remainder:
//! every variable whose gradient is not negligible is pending, with its gradient `g` and the
//! chi2 decrease `gᵀ D⁻¹ g` that moving it alone would buy (D its diagonal Hessian block). An
//! update disturbs only the new variables and the variables its factors touch. The engine runs
//! Gauss-Newton on a region `R` (those variables and `local_hops` rings of neighbours) with
//! everything outside held fixed. Only factors touching `R` change, so the gradient of a
//! boundary variable moves by the change of those factors' `J_kᵀ r` over the round; no extra
//! linearisation is needed to know it. While the pending decreases sum to more than
//! `decrease_tolerance · chi2`, the largest join `R` (with rings of neighbours, four times as
//! many each round) and the solve goes on from where it stopped; a region past half of the
//! variables becomes the whole graph. A routine step stays local; a loop closure grows `R` over
//! the loop in a few rounds. With `ring_factors` a ring follows only each variable's newest
//! factors, so a landmark seen on many laps brings its latest observers, not all of them. The
//! bookkeeping can underestimate what a loop-wide smooth mode still holds (by ~100× on the benchmark flight), hence the small default tolerance; `bench
//! smoother` measures the distance from a batch solve.
//!
//! **Linearisation.** Every variable has a linearisation point `θ` and every factor a cached
//! linearisation at the points of its variables; the factor's residual is its linear model
//! `b + Σ J_k (x_k ⊖ θ_k)`. A variable is relinearised (θ ← x, its factors recomputed) when it
//! has moved more than `relinearize_threshold` from θ, so a Gauss-Newton iteration costs the
//! factors of the variables that moved, not all of the region's. At the end of a round every
//! variable that moved more than [`EXACT_THRESHOLD`] is relinearised, so chi2 and the gradients
//! the next update starts from are those of the factors themselves, not of a model (unless
//! `lazy_relinearization` is set: then only past the threshold, as iSAM2 does).
//!
//! **Landmark summaries** (lazy relinearisation only). A landmark seen on many laps has many
//! observations, and a round that moves it would read every one, though the poses that made the
//! old ones sit outside the region. So each point variable with enough factors keeps its
//! observations that no round is using as one summary: `Σ JᵀJ`, `Σ Jᵀr₀` and `Σ‖r₀‖²` of their
//! linear models with the observing pose at its current offset, a quadratic in the point's own
//! offset. A round takes out of the summaries every factor it touches through a region variable
//! and puts them back at its end, so a summary always holds exactly the factors outside the
//! round. A region point with a summary is pinned (not relinearised in that round; if it moves
//! past the threshold one more round relinearises it with every factor explicit). When it
//! moves, its summarised observers' gradients change by `J_poseᵀ J_point Δ`, added to what is
//! pending on them: the bookkeeping is the same as without summaries, read at the cost of a
//! small product per observer instead of a factor's share of every pass. `settle` dissolves
//! them all.
//!
//! With `ring_window` a ring also stops at factors older than the last few updates, so on a
//! revisit a landmark's ring reaches this pass's observers, not the last lap's, and the region
//! stays the size it had on the first lap.
//!
//! Variables and factors are held in dense arrays (keys map to indices once), and regions are
//! marked in scratch arrays, so a round costs what its factors cost. The region's linear system
//! uses the batch solver's machinery (block AMD ordering, the CSC pattern with precomputed
//! scatter slots, faer's sparse Cholesky), analysed once per round. Linearisation runs on the
//! rayon pool with results in factor order, so the outcome does not depend on the thread count.

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use super::SmootherParams;
use crate::estimation::error::EstimationError;
use crate::estimation::factor::{Factor, LinearFactor};
use crate::estimation::key::Key;
use crate::estimation::linear::{LinearSystem, NormalEquations};
use crate::estimation::values::{Values, Variable};

/// What one local optimisation did.
#[derive(Default)]
pub(crate) struct LocalReport {
    pub iterations: usize,
    pub chi2_delta: f64,
    pub relinearized: usize,
    pub region_variables: usize,
    /// [`LocalEngine::settle`] only: whether Gauss-Newton converged (rather than stalled).
    pub converged: bool,
    /// [`LocalEngine::settle`] only: it stopped at its iteration budget, neither converged
    /// nor stalled (a slice of a settle: the next slice goes on from here).
    pub exhausted: bool,
    /// Work spent: for each Gauss-Newton iteration (and the closing relinearisation) of each
    /// round, the summed cost (Jacobian entries) of the factors that round holds.
    pub work: usize,
    /// [`LocalEngine::optimize`] only: the update stopped at its work budget with more than its
    /// tolerance still pending.
    pub deferred: bool,
}

/// The gradient left on a variable outside the regions solved so far.
#[derive(Clone, Debug, PartialEq)]
struct Pending {
    g: DVector<f64>,
    /// `gᵀ D⁻¹ g`: the chi2 decrease of moving this variable alone.
    decrease: f64,
}

/// A factor's linearisation at the linearisation points of its variables.
#[derive(Clone, Debug)]
struct Cached {
    linear: LinearFactor,
    /// The factor's own chi2 there (under its loss).
    chi2: f64,
    /// `‖b‖²` of `linear` (the model's chi2 change is taken against it).
    b_squared: f64,
}

/// A point variable's summarised factors (observations from poses outside the regions that
/// reach it), each a linear model with its other variable at that variable's offset, as one
/// quadratic in the point's own offset `o`: their model chi2 is `c + 2gᵀo + oᵀHo`.
#[derive(Clone, Debug, PartialEq)]
struct Summary {
    h: DMatrix<f64>,
    g: DVector<f64>,
    c: f64,
    count: u32,
}

impl Summary {
    fn chi2_at(&self, o: &DVector<f64>) -> f64 {
        self.c + 2.0 * self.g.dot(o) + (&self.h * o).dot(o)
    }
}

/// One variable's state.
#[derive(Clone, Debug)]
struct Var {
    key: Key,
    /// Factors touching it, in index order.
    factors: Vec<u32>,
    /// Linearisation point.
    theta: Variable,
    pending: Option<Pending>,
    /// Diagonal Hessian block at its last solve (for `gᵀ D⁻¹ g`).
    hessian_diagonal: Option<DMatrix<f64>>,
}

/// Pending gradients worth less than this fraction of the tolerance are forgotten, so the store
/// holds what matters and stays small (checked against batch solves: see the module tests and
/// `bench smoother`, which reports the distance from the batch optimum).
const FORGET: f64 = 1e-3;

/// When a region grows, the largest pending variables join it until what stays out is this
/// fraction of the tolerance (so the next round is likely the last).
const GROW_KEEP: f64 = 0.25;

/// Each growth multiplies the rings of neighbours added around the joining variables by this
/// (a loop closure reaches round the loop in two or three rounds instead of five or six).
const GROW_HOPS: usize = 4;

/// A point's factors are summarised once it has this many (fewer cost more to bookkeep than
/// they save).
const SUMMARY_MIN_FACTORS: usize = 16;

/// `ring_factors` and `ring_window` cut the rings only of variables with at least this many
/// factors (landmarks re-observed lap after lap; not poses, whose factors are their path).
const RING_LIMIT_MIN_FACTORS: usize = 16;

/// Extra rounds an update may spend relinearising pinned points that moved far.
const MAX_REPEATS: usize = 2;

/// A region grown past `1 / WHOLE_GRAPH_DIVISOR` of the variables becomes the whole graph.
const WHOLE_GRAPH_DIVISOR: usize = 2;

/// A settle may end on the Newton decrement its last factorisation measures after a
/// relinearisation (no new factorisation) when that is below this fraction of its convergence
/// test: the margin for the Hessian having moved with the Jacobians.
const STALE_MARGIN: f64 = 0.1;

/// Linearise in parallel above this many factors (below it the pool costs more than it saves).
const PARALLEL_FACTORS: usize = 1024;

/// At the end of a round, variables that moved more than this (tangent ∞-norm) from their
/// linearisation point are relinearised. Below it a linear model's residual is off by the
/// square of the move times the curvature (~1e-12 whitened), far below any tolerance.
pub(crate) const EXACT_THRESHOLD: f64 = 1e-6;

/// Variables, factor adjacency, linearisation cache and the bookkept remainder.
#[derive(Debug, Default)]
pub(crate) struct LocalEngine {
    index: BTreeMap<Key, u32>,
    vars: Vec<Var>,
    /// Per factor: its variables, in the factor's key order.
    factor_vars: Vec<Vec<u32>>,
    /// Per factor: its work per Gauss-Newton iteration, the entries of its Jacobian (residual
    /// rows times the dimensions of its variables; see `SmootherParams::max_update_work`).
    factor_cost: Vec<usize>,
    /// Per variable: the summed `factor_cost` of its factors.
    var_cost: Vec<usize>,
    /// The summed `factor_cost` of every factor.
    total_cost: usize,
    /// Per factor: its linearisation at the points of its variables.
    cache: Vec<Option<Cached>>,
    /// Per factor: its chi2 at the current estimate (for a summarised factor: when it joined
    /// its summary; the summary's own chi2 stands in for it until it leaves).
    chi2_now: Vec<f64>,
    /// Per factor: the point variable whose summary can hold it, and its position in the
    /// factor (factors between one point and one other variable: a landmark's observations).
    hub: Vec<Option<(u32, u8)>>,
    /// Per factor: whether its hub's summary holds it.
    in_summary: Vec<bool>,
    /// Per variable: the summary of its summarised factors, if any.
    summary: Vec<Option<Summary>>,
    /// Variables with a pending gradient.
    pending: BTreeSet<u32>,
    /// Every variable at its linearisation point (the `theta` of `vars`, as one container the
    /// factors can be linearised against).
    theta_values: Values,
    /// Scratch: per variable, the epoch it was last marked in (regions, boundaries).
    var_mark: Vec<u32>,
    /// Scratch: per variable, its position in the current round's touched list.
    var_slot: Vec<u32>,
    /// Scratch: per factor, the epoch it was last marked in.
    factor_mark: Vec<u32>,
    /// The first factor of each update, in order (for `ring_window`).
    update_starts: Vec<usize>,
    epoch: u32,
}

/// A variable's state before an update touched it: linearisation point and diagonal Hessian
/// block (pending gradients have a log of their own).
type SavedVar = (Variable, Option<DMatrix<f64>>);

/// What an update changed, to restore if it fails. The factor logs hold every overwritten
/// entry in order, so restoring them backwards leaves each at its oldest value (no lookups, and
/// a factor's cache entry is logged only when it is replaced, not whenever its chi2 changes).
#[derive(Debug, Default)]
pub(crate) struct Undo {
    pub values: BTreeMap<Key, Variable>,
    vars: BTreeMap<u32, SavedVar>,
    /// Every pending gradient replaced, moved here (a boundary variable's costs no clone).
    pending: Vec<(u32, Option<Pending>)>,
    cache: Vec<(usize, Option<Cached>)>,
    chi2: Vec<(usize, f64)>,
    /// Each summary before the update first changed it.
    summary: BTreeMap<u32, Option<Summary>>,
    /// Every `in_summary` flag overwritten, in order.
    in_summary: Vec<(usize, bool)>,
}

/// One round's working set: the region, its factors, every variable those factors touch with
/// its offset `x ⊖ θ`, and each factor's model residual. Per-factor lists are flat, indexed by
/// factor position through the `*_start` arrays; Jacobians are read from the cache in place.
struct Round {
    /// Region variables, in index order.
    region: Vec<u32>,
    /// Factors touching the region, in index order.
    fidx: Vec<usize>,
    /// Every variable of those factors (region first, then boundary), and their offsets.
    touched: Vec<u32>,
    offset: Vec<DVector<f64>>,
    /// Touched-slot of each variable of each factor (`slot_start[pos]..slot_start[pos + 1]`).
    slots: Vec<u32>,
    slot_start: Vec<usize>,
    /// The model residual `b + Σ J_k (x_k ⊖ θ_k)` of each factor (`b_start`).
    b: Vec<f64>,
    b_start: Vec<usize>,
    /// Per factor position: chi2 of the model at `x`.
    chi2: Vec<f64>,
    /// Region slots of the points whose summaries stand in for their other factors this round
    /// (summary in `LocalEngine::summary`), with their offsets at the start of the round.
    hubs: Vec<(usize, DVector<f64>)>,
    /// Per region slot: a point of `hubs`, left at its linearisation point for the round.
    pinned: Vec<bool>,
}

impl Round {
    fn slots_of(&self, pos: usize) -> &[u32] {
        &self.slots[self.slot_start[pos]..self.slot_start[pos + 1]]
    }

    fn b_of(&self, pos: usize) -> &[f64] {
        &self.b[self.b_start[pos]..self.b_start[pos + 1]]
    }
}

/// Factor `f`'s hub, linearisation, and its Jacobians for the hub and for the other variable
/// (`f` must be summarisable: two variables, one of them a point).
fn summarisable<'a>(
    hub: &[Option<(u32, u8)>],
    cache: &'a [Option<Cached>],
    f: usize,
) -> (u32, &'a Cached, &'a DMatrix<f64>, &'a DMatrix<f64>) {
    let (h, pos) = hub[f].expect("summarised factors have a hub");
    let c = cache[f]
        .as_ref()
        .expect("summarised factors are linearised");
    let pos = pos as usize;
    (h, c, &c.linear.jacobians[pos], &c.linear.jacobians[1 - pos])
}

/// `y += A x` for a column-major `A` (no allocation, any sizes that agree).
fn gemv_acc(y: &mut [f64], a: &DMatrix<f64>, x: &[f64]) {
    let m = a.nrows();
    for (c, &xc) in x.iter().enumerate().take(a.ncols()) {
        if xc != 0.0 {
            for (yr, ar) in y.iter_mut().zip(&a.as_slice()[c * m..(c + 1) * m]) {
                *yr += ar * xc;
            }
        }
    }
}

/// The Gauss-Newton model's decrease of chi2 for `step`, the solve of `H δ = rhs`: `rhsᵀ δ`.
fn model_decrease(rhs: &[f64], step: &[f64]) -> f64 {
    rhs.iter().zip(step).map(|(r, d)| r * d).sum()
}

/// `gᵀ D⁻¹ g` for a symmetric `D` (infinite if `D` is not positive definite), without
/// allocating for the small blocks of variables (up to 8×8): it runs once per boundary
/// variable per round.
fn inverse_quadratic_form(d: &DMatrix<f64>, g: &DVector<f64>) -> f64 {
    const MAX: usize = 8;
    let n = g.len();
    if n > MAX || d.nrows() != n || d.ncols() != n {
        return match d.clone().cholesky() {
            Some(c) => g.dot(&c.solve(g)),
            None => f64::INFINITY,
        };
    }
    // D = L Lᵀ in place (lower triangle), then gᵀ D⁻¹ g = ‖L⁻¹ g‖².
    let mut l = [0.0; MAX * MAX];
    for j in 0..n {
        for i in j..n {
            let mut sum = d[(i, j)];
            for k in 0..j {
                sum -= l[i * MAX + k] * l[j * MAX + k];
            }
            if i == j {
                // Also catches NaN.
                if sum.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) {
                    return f64::INFINITY;
                }
                l[j * MAX + j] = sum.sqrt();
            } else {
                l[i * MAX + j] = sum / l[j * MAX + j];
            }
        }
    }
    let mut y = [0.0; MAX];
    let mut total = 0.0;
    for i in 0..n {
        let mut sum = g[i];
        for k in 0..i {
            sum -= l[i * MAX + k] * y[k];
        }
        y[i] = sum / l[i * MAX + i];
        total += y[i] * y[i];
    }
    total
}

/// `g += Aᵀ r` for a column-major `A`.
fn gemv_tr_acc(g: &mut DVector<f64>, a: &DMatrix<f64>, r: &[f64]) {
    let m = a.nrows();
    for c in 0..a.ncols() {
        let col = &a.as_slice()[c * m..(c + 1) * m];
        g[c] += col.iter().zip(r).map(|(x, y)| x * y).sum::<f64>();
    }
}

/// What one region solve did.
struct RoundReport {
    iterations: usize,
    relinearized: usize,
    chi2_delta: f64,
    /// The last Gauss-Newton step's predicted decrease was within the tolerance (not a stall:
    /// a failed line search or the iteration limit).
    converged: bool,
    /// Gauss-Newton stopped at `max_iterations`, still making progress.
    exhausted: bool,
    /// A pinned point moved past the relinearisation threshold: the region wants another
    /// round, which relinearises it.
    pinned_past_threshold: bool,
    /// The summed cost of the factors the round held (its work per iteration).
    cost: usize,
}

impl LocalEngine {
    fn next_epoch(&mut self) -> u32 {
        self.epoch = self.epoch.wrapping_add(1);
        if self.epoch == 0 {
            self.var_mark.fill(0);
            self.factor_mark.fill(0);
            self.epoch = 1;
        }
        self.epoch
    }

    /// Registers factors `from..` of `factors` and the variables they or `new_keys` introduce
    /// (linearised first at their values in `values`). Returns the new factors' chi2 at
    /// `values`, which is also where the chi2 bookkeeping of each starts.
    pub(crate) fn add_factors(
        &mut self,
        factors: &[Box<dyn Factor>],
        from: usize,
        new_keys: &[Key],
        values: &Values,
    ) -> Result<f64, EstimationError> {
        for &k in new_keys {
            self.var_of(k, values)?;
        }
        self.cache.resize(factors.len(), None);
        self.chi2_now.resize(factors.len(), 0.0);
        self.factor_mark.resize(factors.len(), 0);
        self.in_summary.resize(factors.len(), false);
        self.factor_vars.truncate(from);
        self.hub.truncate(from);
        for &c in self.factor_cost.get(from..).unwrap_or(&[]) {
            self.total_cost -= c;
        }
        self.factor_cost.truncate(from);
        for (i, f) in factors.iter().enumerate().skip(from) {
            let mut ids = Vec::with_capacity(f.keys().len());
            for &k in f.keys() {
                ids.push(self.var_of(k, values)?);
            }
            let cost = f.dim()
                * ids
                    .iter()
                    .map(|&v| self.vars[v as usize].theta.dim())
                    .sum::<usize>();
            self.factor_cost.push(cost);
            self.total_cost += cost;
            for &v in &ids {
                let list = &mut self.vars[v as usize].factors;
                if list.last() != Some(&(i as u32)) {
                    list.push(i as u32);
                    self.var_cost[v as usize] += cost;
                }
            }
            let point = |v: u32| {
                matches!(
                    self.vars[v as usize].theta,
                    Variable::Point2(_) | Variable::Point3(_)
                )
            };
            self.hub.push(match ids[..] {
                [a, b] if point(a) && !point(b) => Some((a, 0)),
                [a, b] if point(b) && !point(a) => Some((b, 1)),
                _ => None,
            });
            self.factor_vars.push(ids);
        }
        let mut chi2 = 0.0;
        for (slot, f) in self.chi2_now[from..].iter_mut().zip(&factors[from..]) {
            *slot = f.chi2(values)?;
            chi2 += *slot;
        }
        Ok(chi2)
    }

    fn var_of(&mut self, key: Key, values: &Values) -> Result<u32, EstimationError> {
        if let Some(&v) = self.index.get(&key) {
            return Ok(v);
        }
        let theta = values
            .variable(key)
            .ok_or(EstimationError::MissingKey(key))?
            .clone();
        let v = self.vars.len() as u32;
        self.index.insert(key, v);
        self.theta_values.insert_variable(key, theta.clone());
        self.vars.push(Var {
            key,
            factors: Vec::new(),
            theta,
            pending: None,
            hessian_diagonal: None,
        });
        self.summary.push(None);
        self.var_cost.push(0);
        self.var_mark.push(0);
        self.var_slot.push(0);
        Ok(v)
    }

    /// Drops factors with index ≥ `n` and the listed keys (undo of a failed update; the keys
    /// were added by the failed update, so they are the last variables).
    pub(crate) fn truncate(&mut self, n: usize, removed_keys: &[Key]) {
        let mut first_removed = self.vars.len();
        for k in removed_keys {
            if let Some(v) = self.index.remove(k) {
                first_removed = first_removed.min(v as usize);
                self.pending.remove(&v);
            }
        }
        for v in &self.vars[first_removed..] {
            self.index.remove(&v.key);
            self.theta_values.remove(v.key);
        }
        self.pending.retain(|&v| (v as usize) < first_removed);
        self.vars.truncate(first_removed);
        self.var_cost.truncate(first_removed);
        self.summary.truncate(first_removed);
        self.var_mark.truncate(first_removed);
        self.var_slot.truncate(first_removed);
        for (v, cost) in self.vars.iter_mut().zip(&mut self.var_cost) {
            while let Some(&i) = v.factors.last().filter(|&&i| i as usize >= n) {
                *cost -= self.factor_cost[i as usize];
                v.factors.pop();
            }
        }
        for &c in self.factor_cost.get(n..).unwrap_or(&[]) {
            self.total_cost -= c;
        }
        self.factor_cost.truncate(n);
        self.factor_vars.truncate(n);
        self.hub.truncate(n);
        self.in_summary.truncate(n);
        self.cache.truncate(n);
        self.chi2_now.truncate(n);
        self.factor_mark.truncate(n);
        while self.update_starts.last().is_some_and(|&s| s >= n) {
            self.update_starts.pop();
        }
    }

    /// Restores the bookkeeping an update changed (values are restored by the caller).
    pub(crate) fn restore(&mut self, undo: Undo) {
        for (v, (theta, h)) in undo.vars {
            if let Some(var) = self.vars.get_mut(v as usize) {
                self.theta_values.insert_variable(var.key, theta.clone());
                var.theta = theta;
                var.hessian_diagonal = h;
            }
        }
        for (v, pending) in undo.pending.into_iter().rev() {
            if let Some(var) = self.vars.get_mut(v as usize) {
                if pending.is_some() {
                    self.pending.insert(v);
                } else {
                    self.pending.remove(&v);
                }
                var.pending = pending;
            }
        }
        for (i, c) in undo.cache.into_iter().rev() {
            if i < self.cache.len() {
                self.cache[i] = c;
            }
        }
        for (i, chi2) in undo.chi2.into_iter().rev() {
            if i < self.chi2_now.len() {
                self.chi2_now[i] = chi2;
            }
        }
        for (v, summary) in undo.summary {
            if let Some(slot) = self.summary.get_mut(v as usize) {
                *slot = summary;
            }
        }
        for (i, flag) in undo.in_summary.into_iter().rev() {
            if i < self.in_summary.len() {
                self.in_summary[i] = flag;
            }
        }
    }

    /// Adds factor `i`'s linear model to its hub's summary (`join`) or takes it out, with its
    /// other variable at offset `other`; returns the model's chi2 with the hub at `hub_offset`.
    fn summarize(
        &mut self,
        i: usize,
        other: &DVector<f64>,
        hub_offset: &DVector<f64>,
        join: bool,
        undo: &mut Undo,
    ) -> f64 {
        let (hub, c, jh, jo) = summarisable(&self.hub, &self.cache, i);
        let m = c.linear.b.len();
        let d = jh.ncols();
        // r0 = b + J_o o_other on the stack (observations have a few rows).
        let mut stack = [0.0; 8];
        let mut heap = Vec::new();
        let r0: &mut [f64] = if m <= stack.len() {
            &mut stack[..m]
        } else {
            heap.resize(m, 0.0);
            &mut heap
        };
        r0.copy_from_slice(c.linear.b.as_slice());
        gemv_acc(r0, jo, other.as_slice());
        let (ah, oh) = (jh.as_slice(), hub_offset.as_slice());
        let mut r_squared = 0.0;
        let mut r0_squared = 0.0;
        for (row, &r0v) in r0.iter().enumerate() {
            let mut r = r0v;
            for (col, &o) in oh.iter().enumerate() {
                r += ah[col * m + row] * o;
            }
            r_squared += r * r;
            r0_squared += r0v * r0v;
        }
        let base = c.chi2 - c.b_squared;
        let sign = if join { 1.0 } else { -1.0 };
        undo.summary
            .entry(hub)
            .or_insert_with(|| self.summary[hub as usize].clone());
        let slot = &mut self.summary[hub as usize];
        let s = slot.get_or_insert_with(|| Summary {
            h: DMatrix::zeros(d, d),
            g: DVector::zeros(d),
            c: 0.0,
            count: 0,
        });
        for a in 0..d {
            let ca = &ah[a * m..(a + 1) * m];
            s.g[a] += sign * ca.iter().zip(r0.iter()).map(|(x, y)| x * y).sum::<f64>();
            for b in 0..d {
                let cb = &ah[b * m..(b + 1) * m];
                s.h[(a, b)] += sign * ca.iter().zip(cb).map(|(x, y)| x * y).sum::<f64>();
            }
        }
        s.c += sign * (base + r0_squared);
        if join {
            s.count += 1;
        } else {
            s.count -= 1;
            if s.count == 0 {
                // Exactly empty again (no rounding left over).
                *slot = None;
            }
        }
        undo.in_summary.push((i, self.in_summary[i]));
        self.in_summary[i] = join;
        base + r_squared
    }

    /// The summed work of every factor (one pass over the whole graph's Jacobians).
    pub(crate) fn total_cost(&self) -> usize {
        self.total_cost
    }

    /// For a region around `key` (it and its neighbours through its newest `ring` factors): the
    /// price `region_cost` puts on a round on it, the cost of the factors such a round then
    /// holds, and the summed cost of every factor of its variables (the old price). The round
    /// is built and dropped, so the engine is left with changed summaries: tests only.
    #[cfg(test)]
    pub(crate) fn price_of_a_round_at(
        &mut self,
        factors: &[Box<dyn Factor>],
        values: &Values,
        key: Key,
        ring: usize,
        threshold: f64,
    ) -> Result<(usize, usize, usize), EstimationError> {
        let v = self.index[&key];
        let mut region = vec![v];
        for &f in self.vars[v as usize].factors.iter().rev().take(ring) {
            region.extend(self.factor_vars[f as usize].iter().copied());
        }
        region.sort_unstable();
        region.dedup();
        let epoch = self.next_epoch();
        for &r in &region {
            self.var_mark[r as usize] = epoch;
        }
        let price = self.region_cost(&region, values, Some(threshold))?;
        let all = region.iter().map(|&r| self.var_cost[r as usize]).sum();
        let mut undo = Undo::default();
        let round = self.round(factors, values, &region, epoch, Some(threshold), &mut undo)?;
        let held = round.fidx.iter().map(|&i| self.factor_cost[i]).sum();
        Ok((price, held, all))
    }

    /// Factors held in summaries now.
    #[cfg(test)]
    pub(crate) fn summarized_factors(&self) -> usize {
        self.in_summary.iter().filter(|&&s| s).count()
    }

    /// The summaries' chi2 at the round's offsets.
    fn summary_chi2(&self, round: &Round) -> f64 {
        round
            .hubs
            .iter()
            .filter_map(|(s, _)| {
                let sm = self.summary[round.region[*s] as usize].as_ref()?;
                Some(sm.chi2_at(&round.offset[*s]))
            })
            .sum()
    }

    /// The sum of the pending decreases (the bookkept distance from the optimum, in chi2).
    pub(crate) fn pending_decrease(&self) -> f64 {
        self.pending
            .iter()
            .filter_map(|&v| self.vars[v as usize].pending.as_ref())
            .map(|p| p.decrease)
            .sum()
    }

    fn save_var(&self, undo: &mut Undo, v: u32) {
        undo.vars.entry(v).or_insert_with(|| {
            let var = &self.vars[v as usize];
            (var.theta.clone(), var.hessian_diagonal.clone())
        });
    }

    fn set_pending(&mut self, undo: &mut Undo, v: u32, value: Option<Pending>) {
        if value.is_some() {
            self.pending.insert(v);
        } else {
            self.pending.remove(&v);
        }
        let old = std::mem::replace(&mut self.vars[v as usize].pending, value);
        undo.pending.push((v, old));
    }

    /// Adds `seeds` and `hops` rings of their neighbours to the region marked with `epoch`,
    /// rings only while the region holds fewer than `limit` variables and the joining
    /// variables' factors (counted once per variable: an upper bound of what they add to a
    /// round) fit in `factor_allowance`, which they use up (seeds always join). A variable's
    /// factors are walked newest first, at most `ring_factors` of them and none older than
    /// factor `oldest`, so a ring cut short keeps the recent part.
    #[allow(clippy::too_many_arguments)]
    fn expand(
        &mut self,
        seeds: &[u32],
        hops: usize,
        limit: usize,
        factor_allowance: &mut usize,
        ring_factors: usize,
        oldest: usize,
        epoch: u32,
        region: &mut Vec<u32>,
    ) {
        let mut frontier: Vec<u32> = Vec::new();
        for &v in seeds {
            if self.var_mark[v as usize] != epoch {
                self.var_mark[v as usize] = epoch;
                region.push(v);
                frontier.push(v);
                *factor_allowance = factor_allowance.saturating_sub(self.join_cost(v));
            }
        }
        'rings: for _ in 0..hops {
            let mut next = Vec::new();
            for &v in &frontier {
                let factors = &self.vars[v as usize].factors;
                // Only a variable with many factors (a landmark seen on many passes) has its
                // ring cut: a pose's few factors are its own path, and cutting them would stop
                // a loop closure's region from following the loop.
                let (take, from) = if factors.len() >= RING_LIMIT_MIN_FACTORS {
                    (ring_factors, oldest)
                } else {
                    (usize::MAX, 0)
                };
                for &f in factors
                    .iter()
                    .rev()
                    .take(take)
                    .take_while(|&&f| f as usize >= from)
                {
                    for &n in &self.factor_vars[f as usize] {
                        if region.len() >= limit {
                            break 'rings;
                        }
                        if self.var_mark[n as usize] != epoch {
                            let cost = self.join_cost(n);
                            if cost > *factor_allowance {
                                break 'rings;
                            }
                            *factor_allowance -= cost;
                            self.var_mark[n as usize] = epoch;
                            region.push(n);
                            next.push(n);
                        }
                    }
                }
            }
            if next.is_empty() {
                break;
            }
            frontier = next;
        }
    }

    /// Re-optimises after factors `first_new..` and the variables `new_keys` were added.
    /// `chi2_total` is the whole graph's chi2 at the warm start (it scales the tolerance),
    /// `new_chi2` the new factors' share of it (it tells a routine update from a surprise).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn optimize(
        &mut self,
        params: &SmootherParams,
        factors: &[Box<dyn Factor>],
        values: &mut Values,
        first_new: usize,
        new_keys: &[Key],
        chi2_total: f64,
        new_chi2: f64,
        undo: &mut Undo,
    ) -> Result<LocalReport, EstimationError> {
        let mut seeds: Vec<u32> = Vec::new();
        for k in new_keys {
            seeds.push(self.index[k]);
        }
        for f in first_new..factors.len() {
            seeds.extend_from_slice(&self.factor_vars[f]);
        }
        let region_epoch = self.next_epoch();
        let mut hops = params.local_hops;
        let mut region = Vec::new();
        // Bounded updates spend at most half their budget on the neighbourhood of the new
        // factors, so the rest can go to the largest remainders left by earlier updates.
        let cap = params.max_region_variables.unwrap_or(usize::MAX).max(1);
        // The work budget: a round costs its factors once per iteration and once more for the
        // closing relinearisation, so a region joins only what leaves room for about three of
        // those (the allowance counts a factor once per region variable, twice for most).
        let budget = params.max_update_work.unwrap_or(usize::MAX);
        let allowance_of = |work: usize| budget.saturating_sub(work) / 2;
        let ring = params.ring_factors.unwrap_or(usize::MAX);
        if self.update_starts.last().is_none_or(|&s| s < first_new) {
            self.update_starts.push(first_new);
        }
        let oldest = match params.ring_window {
            Some(n) => self.update_starts[self.update_starts.len().saturating_sub(n.max(1))],
            None => 0,
        };
        let mut allowance = allowance_of(0);
        self.expand(
            &seeds,
            hops,
            cap / 2,
            &mut allowance,
            ring,
            oldest,
            region_epoch,
            &mut region,
        );
        if cap < usize::MAX {
            let top: Vec<u32> = self
                .largest_pending(cap.saturating_sub(region.len()), region_epoch)
                .into_iter()
                .map(|(_, v)| v)
                .collect();
            self.expand(
                &top,
                0,
                usize::MAX,
                &mut allowance,
                ring,
                oldest,
                region_epoch,
                &mut region,
            );
        }
        let new_dim: usize = factors[first_new..].iter().map(|f| f.dim()).sum();
        let surprise = new_chi2 > params.surprise_chi2_per_dim * new_dim as f64
            && self.reobserves_landmark(first_new, factors.len(), new_keys);
        let decrease_tolerance = match params.routine_decrease_tolerance {
            Some(loose) if !surprise => loose,
            _ => params.decrease_tolerance,
        };
        let summaries = params
            .landmark_summaries_active()
            .then_some(params.relinearize_threshold);
        let mut report = LocalReport::default();
        let mut fresh_from = first_new;
        let mut repeats = 0;
        loop {
            let tolerance = decrease_tolerance * (chi2_total + report.chi2_delta).max(1e-12);
            region.sort_unstable();
            // Iterations this round can afford within the budget (the first round at least
            // one, so the new variables are always solved).
            let round_cost = self.region_cost(&region, values, summaries)?;
            let affordable = (budget.saturating_sub(report.work) / round_cost.max(1))
                .saturating_sub(1)
                .min(params.max_iterations);
            if affordable == 0 && report.iterations > 0 {
                report.deferred = true;
                return Ok(report);
            }
            let limited = affordable < params.max_iterations;
            let round_params;
            let round_params = if limited {
                round_params = SmootherParams {
                    max_iterations: affordable.max(1),
                    ..params.clone()
                };
                &round_params
            } else {
                params
            };
            let round = self.solve_region(
                round_params,
                factors,
                values,
                &region,
                region_epoch,
                fresh_from,
                tolerance,
                if params.lazy_relinearization {
                    params.relinearize_threshold
                } else {
                    EXACT_THRESHOLD
                },
                false,
                undo,
            )?;
            fresh_from = factors.len();
            report.iterations += round.iterations;
            report.relinearized += round.relinearized;
            report.chi2_delta += round.chi2_delta;
            report.region_variables += region.len();
            report.work += round.cost * (round.iterations + 1);
            let total = self.pending_decrease();
            if limited && round.exhausted {
                // Out of budget mid-solve: the region is not at its optimum either, and what the
                // round did not do is pending on no variable (its own are cleared), so the
                // caller is told to settle.
                report.deferred = true;
                return Ok(report);
            }
            // A landmark that moved far while its summary stood in is relinearised by one more
            // round on the same region (as the round would have done without a summary).
            if round.pinned_past_threshold && repeats < MAX_REPEATS {
                repeats += 1;
                continue;
            }
            if total <= tolerance || region.len() >= self.vars.len() {
                return Ok(report);
            }
            if region.len() >= cap {
                report.deferred = true;
                return Ok(report);
            }
            // The largest remainders join the region until what stays out is half the tolerance.
            // (Region variables have nothing pending after a round, so this is every remainder.)
            let mut left = total;
            let mut violators = Vec::new();
            for (d, v) in self.largest_pending(usize::MAX, region_epoch) {
                if left <= GROW_KEEP * tolerance {
                    break;
                }
                violators.push(v);
                left -= d;
            }
            hops = (hops * GROW_HOPS).max(1);
            // Region marks stay valid across rounds (same epoch), so growth only adds.
            violators.truncate(cap - region.len());
            let mut allowance = allowance_of(report.work);
            // Violators join as seeds do, whatever their rings cost, so the budget cuts them
            // first.
            let mut fit = 0;
            let mut spent = 0usize;
            for &v in &violators {
                spent = spent.saturating_add(self.join_cost(v));
                if spent > allowance {
                    break;
                }
                fit += 1;
            }
            violators.truncate(fit);
            let before = region.len();
            self.expand(
                &violators,
                hops,
                cap,
                &mut allowance,
                ring,
                oldest,
                region_epoch,
                &mut region,
            );
            if region.len() * WHOLE_GRAPH_DIVISOR >= self.vars.len()
                && self.vars.len() <= cap
                && 3 * self.total_cost <= budget.saturating_sub(report.work)
            {
                // A disturbance this wide (a loop closure) reaches the whole graph in a few more
                // rounds; one round on everything costs less than those.
                let all: Vec<u32> = (0..self.vars.len() as u32).collect();
                let mut unlimited = usize::MAX;
                self.expand(
                    &all,
                    0,
                    usize::MAX,
                    &mut unlimited,
                    ring,
                    oldest,
                    region_epoch,
                    &mut region,
                );
            }
            if region.len() == before {
                // The budget left admits no one: the rest waits for a settle.
                report.deferred = true;
                return Ok(report);
            }
        }
    }

    /// The summed cost of the factors a round on `region` holds: the distinct factors touching
    /// it, less those a pinned point's summary stands in for (with `summaries`, the round's
    /// relinearisation threshold; see [`Self::round`]). Counting a landmark's summarised
    /// observations, every pass of every lap, would price a revisit's round at the whole
    /// history of the landmarks it sees: at 9,000 keyframes of the online flight that made
    /// routine updates afford one iteration and defer.
    fn region_cost(
        &mut self,
        region: &[u32],
        values: &Values,
        summaries: Option<f64>,
    ) -> Result<usize, EstimationError> {
        let epoch = self.next_epoch();
        let mut n = 0;
        for &v in region {
            let pinned = match summaries {
                Some(threshold) => self.pinned_offset(v, values, threshold)?.is_some(),
                None => false,
            };
            for &f in &self.vars[v as usize].factors {
                if pinned && self.in_summary[f as usize] {
                    continue;
                }
                if self.factor_mark[f as usize] != epoch {
                    self.factor_mark[f as usize] = epoch;
                    n += self.factor_cost[f as usize];
                }
            }
        }
        Ok(n)
    }

    /// A round with summaries at `threshold` pins point `v` (its summary stands in for the
    /// factors it holds) when `v` has a summary and is within `threshold` of its linearisation
    /// point: then `v`'s offset there.
    fn pinned_offset(
        &self,
        v: u32,
        values: &Values,
        threshold: f64,
    ) -> Result<Option<DVector<f64>>, EstimationError> {
        if self.summary[v as usize].is_none() {
            return Ok(None);
        }
        let o = self.offset_of(v, values)?;
        Ok((o.amax() <= threshold).then_some(o))
    }

    /// The cost variable `v` adds to a round it joins: its factors' cost, less those its own
    /// summary holds (an upper bound that does not double-count a landmark's history).
    fn join_cost(&self, v: u32) -> usize {
        if self.summary[v as usize].is_none() {
            return self.var_cost[v as usize];
        }
        self.vars[v as usize]
            .factors
            .iter()
            .filter(|&&f| !(self.in_summary[f as usize] && self.hub_is(f, v)))
            .map(|&f| self.factor_cost[f as usize])
            .sum()
    }

    /// Whether factor `f`'s summary hub is variable `v`.
    fn hub_is(&self, f: u32, v: u32) -> bool {
        self.hub[f as usize].is_some_and(|(h, _)| h == v)
    }

    /// Whether factors `from..to` reach a point variable (a landmark) that is not among
    /// `new_keys`, i.e. that an earlier update added.
    fn reobserves_landmark(&self, from: usize, to: usize, new_keys: &[Key]) -> bool {
        (from..to).any(|f| {
            self.factor_vars[f].iter().any(|&v| {
                let var = &self.vars[v as usize];
                matches!(var.theta, Variable::Point2(_) | Variable::Point3(_))
                    && !new_keys.contains(&var.key)
            })
        })
    }

    /// Up to `n` pending variables outside the region marked `epoch` with their remainders,
    /// largest first (ties by index, so the order is deterministic).
    fn largest_pending(&self, n: usize, epoch: u32) -> Vec<(f64, u32)> {
        let mut by_size: Vec<(f64, u32)> = self
            .pending
            .iter()
            .filter(|&&v| self.var_mark[v as usize] != epoch)
            .filter_map(|&v| Some((self.vars[v as usize].pending.as_ref()?.decrease, v)))
            .collect();
        by_size.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        by_size.truncate(n);
        by_size
    }

    /// Gauss-Newton on every variable at once until a step would lower chi2 by less than
    /// `relative_tolerance · chi2_total`, at most `max_iterations` iterations; clears every
    /// pending remainder.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn settle(
        &mut self,
        params: &SmootherParams,
        factors: &[Box<dyn Factor>],
        values: &mut Values,
        chi2_total: f64,
        relative_tolerance: f64,
        max_iterations: usize,
        undo: &mut Undo,
    ) -> Result<LocalReport, EstimationError> {
        let epoch = self.next_epoch();
        let region: Vec<u32> = (0..self.vars.len() as u32).collect();
        for &v in &region {
            self.var_mark[v as usize] = epoch;
        }
        let mut report = LocalReport::default();
        if region.is_empty() {
            return Ok(report);
        }
        let tolerance = relative_tolerance * chi2_total.max(1e-12);
        // The batch optimum needs the factors themselves, not linear models of them.
        let strict = SmootherParams {
            relinearize_threshold: params
                .relinearize_threshold
                .min(super::EXACT_RELINEARIZE_THRESHOLD),
            lazy_relinearization: false,
            max_iterations: max_iterations.max(1),
            ..params.clone()
        };
        let round = self.solve_region(
            &strict,
            factors,
            values,
            &region,
            epoch,
            factors.len(),
            tolerance,
            EXACT_THRESHOLD,
            true,
            undo,
        )?;
        report.iterations = round.iterations;
        report.relinearized = round.relinearized;
        report.chi2_delta = round.chi2_delta;
        report.region_variables = region.len();
        report.converged = round.converged;
        report.exhausted = round.exhausted;
        report.work = round.cost * (round.iterations + 1);
        Ok(report)
    }

    /// Moves variable `v`'s linearisation point to its value in `values` (its factors' cache is
    /// then stale; the caller relinearises them).
    fn move_theta(
        &mut self,
        v: u32,
        values: &Values,
        undo: &mut Undo,
    ) -> Result<(), EstimationError> {
        self.save_var(undo, v);
        let key = self.vars[v as usize].key;
        let x = values
            .variable(key)
            .ok_or(EstimationError::MissingKey(key))?
            .clone();
        self.theta_values.insert_variable(key, x.clone());
        self.vars[v as usize].theta = x;
        Ok(())
    }

    /// Takes `values` as the new linearisation point of every variable: every factor is
    /// relinearised there and nothing is pending (after an outside solver moved everything).
    /// Returns the chi2 at `values`.
    pub(crate) fn resync(
        &mut self,
        factors: &[Box<dyn Factor>],
        values: &Values,
        undo: &mut Undo,
    ) -> Result<f64, EstimationError> {
        for v in 0..self.vars.len() as u32 {
            self.move_theta(v, values, undo)?;
            if self.vars[v as usize].pending.is_some() {
                self.set_pending(undo, v, None);
            }
            self.vars[v as usize].hessian_diagonal = None;
        }
        for v in 0..self.summary.len() as u32 {
            if self.summary[v as usize].is_some() {
                undo.summary
                    .entry(v)
                    .or_insert_with(|| self.summary[v as usize].take());
                self.summary[v as usize] = None;
            }
        }
        for i in 0..self.in_summary.len() {
            if self.in_summary[i] {
                undo.in_summary.push((i, true));
                self.in_summary[i] = false;
            }
        }
        let all: Vec<usize> = (0..factors.len()).collect();
        self.linearize(factors, &all, undo)?;
        let mut total = 0.0;
        for i in all {
            undo.chi2.push((i, self.chi2_now[i]));
            self.chi2_now[i] = self.cache[i].as_ref().map_or(0.0, |c| c.chi2);
            total += self.chi2_now[i];
        }
        Ok(total)
    }

    /// Linearises the factors `which` at the linearisation points of their variables.
    fn linearize(
        &mut self,
        factors: &[Box<dyn Factor>],
        which: &[usize],
        undo: &mut Undo,
    ) -> Result<(), EstimationError> {
        let at = &self.theta_values;
        let one = |&i: &usize| -> Result<Cached, EstimationError> {
            let (linear, chi2) = factors[i].linearize_with_chi2(at)?;
            let b_squared = linear.b.norm_squared();
            Ok(Cached {
                linear,
                chi2,
                b_squared,
            })
        };
        let fresh: Vec<Cached> = if which.len() > PARALLEL_FACTORS {
            which.par_iter().map(one).collect::<Result<_, _>>()?
        } else {
            which.iter().map(one).collect::<Result<_, _>>()?
        };
        for (&i, c) in which.iter().zip(fresh) {
            let old = self.cache[i].replace(c);
            undo.cache.push((i, old));
        }
        Ok(())
    }

    /// Moves the linearisation point of the region variables whose offset exceeds
    /// `threshold` to the current estimate and relinearises their factors. Returns the number
    /// of factors relinearised.
    fn relinearize_moved(
        &mut self,
        factors: &[Box<dyn Factor>],
        values: &Values,
        round: &mut Round,
        threshold: f64,
        undo: &mut Undo,
    ) -> Result<usize, EstimationError> {
        let epoch = self.next_epoch();
        let mut stale = Vec::new();
        for s in 0..round.region.len() {
            // A pinned point's summary is a model at its linearisation point: it stays there
            // for the round (and is relinearised, summary dissolved, by the next round it is in).
            if round.offset[s].amax() <= threshold || round.pinned[s] {
                continue;
            }
            let v = round.region[s];
            self.move_theta(v, values, undo)?;
            round.offset[s].fill(0.0);
            for &f in &self.vars[v as usize].factors {
                if self.factor_mark[f as usize] != epoch {
                    self.factor_mark[f as usize] = epoch;
                    stale.push(f as usize);
                }
            }
        }
        if stale.is_empty() {
            return Ok(0);
        }
        stale.sort_unstable();
        self.linearize(factors, &stale, undo)?;
        Ok(stale.len())
    }

    /// Recomputes every factor's model residual and chi2 from the offsets.
    fn update_model(&self, round: &mut Round) {
        // Which touched variables are off their linearisation point, once (a landmark's offset
        // is read by every one of its factors).
        let off: Vec<bool> = round.offset.iter().map(|d| d.amax() > 0.0).collect();
        for pos in 0..round.fidx.len() {
            let c = self.cache[round.fidx[pos]]
                .as_ref()
                .expect("region factors are linearised");
            let (b0, b1) = (round.b_start[pos], round.b_start[pos + 1]);
            let (s0, s1) = (round.slot_start[pos], round.slot_start[pos + 1]);
            let b = &mut round.b[b0..b1];
            b.copy_from_slice(c.linear.b.as_slice());
            let mut moved = false;
            for (&slot, j) in round.slots[s0..s1].iter().zip(&c.linear.jacobians) {
                if off[slot as usize] {
                    gemv_acc(b, j, round.offset[slot as usize].as_slice());
                    moved = true;
                }
            }
            // The factor's chi2 at θ plus the model's change (the same as ‖b‖² without a robust
            // kernel; the reweighted quadratic's change with one).
            round.chi2[pos] = if moved {
                c.chi2 + b.iter().map(|v| v * v).sum::<f64>() - c.b_squared
            } else {
                c.chi2
            };
        }
    }

    /// Per boundary slot (index into `touched` minus the region's length): Σ J_kᵀ r over the
    /// region's factors with index below `below`, and Σ J_kᵀ J_k where `with_hessian` says so
    /// (empty elsewhere: most boundary variables have a diagonal block from their last solve).
    fn boundary_terms(
        &self,
        round: &Round,
        below: usize,
        with_hessian: impl Fn(u32) -> bool,
    ) -> Vec<(DVector<f64>, DMatrix<f64>)> {
        let nr = round.region.len();
        let mut out: Vec<(DVector<f64>, DMatrix<f64>)> = round.touched[nr..]
            .iter()
            .map(|&v| {
                let d = self.vars[v as usize].theta.dim();
                let h = if with_hessian(v) { d } else { 0 };
                (DVector::zeros(d), DMatrix::zeros(h, h))
            })
            .collect();
        for (pos, &i) in round.fidx.iter().enumerate() {
            if i >= below {
                continue;
            }
            let c = self.cache[i]
                .as_ref()
                .expect("region factors are linearised");
            let r = round.b_of(pos);
            for (&slot, j) in round.slots_of(pos).iter().zip(&c.linear.jacobians) {
                let slot = slot as usize;
                if slot < nr {
                    continue;
                }
                let e = &mut out[slot - nr];
                gemv_tr_acc(&mut e.0, j, r);
                if e.1.nrows() > 0 {
                    e.1.gemm_tr(1.0, j, j, 1.0);
                }
            }
        }
        out
    }

    fn offset_of(&self, v: u32, values: &Values) -> Result<DVector<f64>, EstimationError> {
        let var = &self.vars[v as usize];
        let x = values
            .variable(var.key)
            .ok_or(EstimationError::MissingKey(var.key))?;
        var.theta
            .local(x)
            .ok_or(EstimationError::MissingKey(var.key))
    }

    /// The working set of a round over `region` (marked with `region_epoch`). With
    /// `summaries` (a relinearisation threshold), each region point with a summary within that
    /// threshold of its linearisation point is pinned: its summary stands in for the factors it
    /// holds. Every other summarised factor the round touches leaves its summary.
    fn round(
        &mut self,
        factors: &[Box<dyn Factor>],
        values: &Values,
        region: &[u32],
        region_epoch: u32,
        summaries: Option<f64>,
        undo: &mut Undo,
    ) -> Result<Round, EstimationError> {
        let mut pinned = vec![false; region.len()];
        let mut hubs = Vec::new();
        if let Some(threshold) = summaries {
            for (s, &v) in region.iter().enumerate() {
                if let Some(o) = self.pinned_offset(v, values, threshold)? {
                    pinned[s] = true;
                    hubs.push((s, o));
                }
            }
        }
        let fepoch = self.next_epoch();
        let mut fidx = Vec::new();
        for (s, &v) in region.iter().enumerate() {
            for &f in &self.vars[v as usize].factors {
                if pinned[s] && self.in_summary[f as usize] {
                    continue;
                }
                if self.factor_mark[f as usize] != fepoch {
                    self.factor_mark[f as usize] = fepoch;
                    fidx.push(f as usize);
                }
            }
        }
        fidx.sort_unstable();
        let missing: Vec<usize> = fidx
            .iter()
            .copied()
            .filter(|&i| self.cache[i].is_none())
            .collect();
        self.linearize(factors, &missing, undo)?;
        // Touched variables: the region first (slots 0..), then the boundary in first-seen order.
        let mut touched: Vec<u32> = region.to_vec();
        for (s, &v) in region.iter().enumerate() {
            self.var_slot[v as usize] = s as u32;
        }
        let bepoch = self.next_epoch();
        for &i in &fidx {
            for &v in &self.factor_vars[i] {
                let vu = v as usize;
                if self.var_mark[vu] != region_epoch && self.var_mark[vu] != bepoch {
                    self.var_mark[vu] = bepoch;
                    self.var_slot[vu] = touched.len() as u32;
                    touched.push(v);
                }
            }
        }
        let offset = touched
            .iter()
            .map(|&v| self.offset_of(v, values))
            .collect::<Result<Vec<_>, _>>()?;
        let n = fidx.len();
        let mut slots = Vec::new();
        let mut slot_start = Vec::with_capacity(n + 1);
        let mut b_start = Vec::with_capacity(n + 1);
        let mut b_len = 0;
        for &i in &fidx {
            slot_start.push(slots.len());
            b_start.push(b_len);
            let c = self.cache[i].as_ref().expect("linearised above");
            b_len += c.linear.b.len();
            slots.extend(
                self.factor_vars[i]
                    .iter()
                    .map(|&v| self.var_slot[v as usize]),
            );
        }
        slot_start.push(slots.len());
        b_start.push(b_len);
        // Summarised factors the round touches are its own now: out of their summaries, with
        // the chi2 of their models here.
        for pos in 0..n {
            let i = fidx[pos];
            if !self.in_summary[i] {
                continue;
            }
            let (_, hpos) = self.hub[i].expect("summarised factors have a hub");
            let ss = &slots[slot_start[pos]..slot_start[pos + 1]];
            let (hub_slot, other_slot) = (ss[hpos as usize], ss[1 - hpos as usize]);
            let chi2 = self.summarize(
                i,
                &offset[other_slot as usize],
                &offset[hub_slot as usize],
                false,
                undo,
            );
            undo.chi2.push((i, self.chi2_now[i]));
            self.chi2_now[i] = chi2;
        }
        // A point whose summarised factors all joined the round is an ordinary variable.
        hubs.retain(|(s, _)| {
            let keep = self.summary[region[*s] as usize].is_some();
            pinned[*s] = keep;
            keep
        });
        Ok(Round {
            region: region.to_vec(),
            fidx,
            touched,
            offset,
            slots,
            slot_start,
            b: vec![0.0; b_len],
            b_start,
            chi2: vec![0.0; n],
            hubs,
            pinned,
        })
    }

    /// Adds the pinned points' summaries to the region's normal equations (`slot_block`: the
    /// layout block of each region slot).
    fn assemble_summaries(
        &self,
        ne: &mut NormalEquations,
        system: &LinearSystem,
        round: &Round,
        slot_block: &[usize],
        rhs_only: bool,
    ) {
        for (s, _) in &round.hubs {
            if let Some(sm) = &self.summary[round.region[*s] as usize] {
                let g = &sm.g + &sm.h * &round.offset[*s];
                let h = (!rhs_only).then_some(&sm.h);
                ne.add_block_quadratic(&system.pattern, slot_block[*s], h, g.as_slice());
            }
        }
    }

    /// After a round: the gradients its pinned points' moves leave on the other variables of
    /// their summarised factors (`J_oᵀ J_p Δp` each, exact for the linear models, as
    /// `boundary_terms` gives for the round's own factors), added to what is pending on them.
    fn propagate_summaries(&mut self, round: &Round, tolerance: f64, undo: &mut Undo) {
        // Per variable reached, in first-seen order: its gradient change (flat, `start`) and,
        // where it has no diagonal block, `Σ J_oᵀ J_o` of the factors that reached it.
        let epoch = self.next_epoch();
        let mut reached: Vec<u32> = Vec::new();
        let mut start: Vec<usize> = Vec::new();
        let mut grad: Vec<f64> = Vec::new();
        let mut partial: Vec<Option<DMatrix<f64>>> = Vec::new();
        let mut jd = Vec::new();
        for (s, o0) in &round.hubs {
            let v = round.region[*s];
            if self.summary[v as usize].is_none() {
                continue;
            }
            let delta = &round.offset[*s] - o0;
            if delta.amax() == 0.0 {
                continue;
            }
            for &f in &self.vars[v as usize].factors {
                let f = f as usize;
                if !self.in_summary[f] {
                    continue;
                }
                let (hub, _, jh, jo) = summarisable(&self.hub, &self.cache, f);
                let fv = &self.factor_vars[f];
                let other = if fv[0] == hub { fv[1] } else { fv[0] };
                let ou = other as usize;
                if self.var_mark[ou] != epoch {
                    self.var_mark[ou] = epoch;
                    self.var_slot[ou] = reached.len() as u32;
                    reached.push(other);
                    start.push(grad.len());
                    grad.resize(grad.len() + jo.ncols(), 0.0);
                    let var = &self.vars[ou];
                    let missing = var
                        .hessian_diagonal
                        .as_ref()
                        .is_none_or(|h| h.nrows() != var.theta.dim());
                    partial.push(missing.then(|| DMatrix::zeros(jo.ncols(), jo.ncols())));
                }
                let k = self.var_slot[ou] as usize;
                jd.clear();
                jd.resize(jh.nrows(), 0.0);
                gemv_acc(&mut jd, jh, delta.as_slice());
                let m = jo.nrows();
                let g = &mut grad[start[k]..start[k] + jo.ncols()];
                for (col, gc) in g.iter_mut().enumerate() {
                    let a = &jo.as_slice()[col * m..(col + 1) * m];
                    *gc += a.iter().zip(&jd).map(|(x, y)| x * y).sum::<f64>();
                }
                if let Some(h) = &mut partial[k] {
                    h.gemm_tr(1.0, jo, jo, 1.0);
                }
            }
        }
        for (k, &v) in reached.iter().enumerate() {
            let var = &self.vars[v as usize];
            let dim = var.theta.dim();
            let change = &grad[start[k]..start[k] + dim];
            let had = var.pending.is_some();
            let mut g = var
                .pending
                .as_ref()
                .map(|p| p.g.clone())
                .unwrap_or_else(|| DVector::zeros(dim));
            for (x, dx) in g.iter_mut().zip(change) {
                *x += dx;
            }
            let d = var
                .hessian_diagonal
                .as_ref()
                .filter(|h| h.nrows() == dim)
                .or(partial[k].as_ref());
            let decrease = d.map_or(f64::INFINITY, |d| inverse_quadratic_form(d, &g));
            let value = (decrease > FORGET * tolerance).then_some(Pending { g, decrease });
            if value.is_some() || had {
                self.set_pending(undo, v, value);
            }
        }
    }

    /// The region's normal equations from the cached Jacobians of its variables and the model
    /// residuals of the round; with `rhs_only`, only the right-hand side (the Jacobians are
    /// those `H` was assembled from).
    fn assemble<'a>(
        &'a self,
        ne: &mut NormalEquations,
        system: &LinearSystem,
        round: &'a Round,
        rhs_only: bool,
    ) -> Result<(), EstimationError> {
        let nr = round.region.len();
        let factor = |pos: usize, jacobians: &mut Vec<&'a DMatrix<f64>>| -> &'a [f64] {
            let c = self.cache[round.fidx[pos]]
                .as_ref()
                .expect("region factors are linearised");
            for (&slot, j) in round.slots_of(pos).iter().zip(&c.linear.jacobians) {
                if (slot as usize) < nr {
                    jacobians.push(j);
                }
            }
            round.b_of(pos)
        };
        if rhs_only {
            ne.reassemble_rhs_from(&system.pattern, round.fidx.len(), factor)
        } else {
            ne.reassemble_from(&system.pattern, round.fidx.len(), factor)
        }
    }

    /// Gauss-Newton on `region` with every other variable fixed, then the boundary's pending
    /// gradients updated. Factors with index ≥ `fresh_from` did not exist before this round.
    /// Iteration stops once a step would lower chi2 by less than a tenth of `tolerance` (the
    /// absolute decrease tolerance), or once no variable needed relinearising (the linear
    /// model's optimum is then reached exactly). At the end, variables that moved more than
    /// `exact_threshold` from their linearisation point are relinearised.
    #[allow(clippy::too_many_arguments)]
    fn solve_region(
        &mut self,
        params: &SmootherParams,
        factors: &[Box<dyn Factor>],
        values: &mut Values,
        region: &[u32],
        region_epoch: u32,
        fresh_from: usize,
        tolerance: f64,
        exact_threshold: f64,
        confirm_with_stale: bool,
        undo: &mut Undo,
    ) -> Result<RoundReport, EstimationError> {
        let summaries = params
            .landmark_summaries_active()
            .then_some(params.relinearize_threshold);
        let mut round = self.round(factors, values, region, region_epoch, summaries, undo)?;
        let mut report = RoundReport {
            iterations: 0,
            relinearized: 0,
            chi2_delta: 0.0,
            converged: false,
            exhausted: false,
            pinned_past_threshold: false,
            cost: round.fidx.iter().map(|&i| self.factor_cost[i]).sum(),
        };
        // Variables that lazy rounds left further than this round's threshold from their
        // linearisation point start from fresh linearisations (else a strict round, `settle`,
        // would find the stale linear model already at its optimum and stop there).
        report.relinearized += self.relinearize_moved(
            factors,
            values,
            &mut round,
            params.relinearize_threshold,
            undo,
        )?;
        self.update_model(&mut round);
        // chi2 at the start, as bookkept (new factors: their own chi2 at x, from `add_factors`),
        // so the reported chi2 is the sum of what `chi2_now` holds, with no drift between them.
        let chi2_start: f64 =
            round.fidx.iter().map(|&i| self.chi2_now[i]).sum::<f64>() + self.summary_chi2(&round);
        let first = self.boundary_terms(&round, fresh_from, |_| false);

        // The region's blocks of each factor, in the order `assemble` pushes their Jacobians.
        let nr = region.len();
        let mut blocks = Vec::with_capacity(round.slots.len());
        let mut start = Vec::with_capacity(round.fidx.len() + 1);
        start.push(0);
        let mut constrained = vec![false; nr];
        for pos in 0..round.fidx.len() {
            for &slot in round.slots_of(pos) {
                if (slot as usize) < nr {
                    blocks.push(slot);
                    constrained[slot as usize] = true;
                }
            }
            start.push(blocks.len());
        }
        for (s, _) in &round.hubs {
            if self.summary[region[*s] as usize].is_some() {
                constrained[*s] = true;
            }
        }
        // A region variable no factor constrains makes the system singular at that variable.
        if let Some(s) = constrained.iter().position(|c| !c) {
            return Err(EstimationError::NotPositiveDefinite {
                near: Some(self.vars[region[s] as usize].key),
            });
        }
        let keys: Vec<Key> = region.iter().map(|&v| self.vars[v as usize].key).collect();
        let dims: Vec<usize> = region
            .iter()
            .map(|&v| self.vars[v as usize].theta.dim())
            .collect();
        // `block_slot`: the region slot of each layout block.
        let (mut system, block_slot) = LinearSystem::from_blocks(&keys, &dims, &blocks, start)?;
        let layout = system.pattern.layout().clone();
        let mut slot_block = vec![0; nr];
        for (b, &slot) in block_slot.iter().enumerate() {
            slot_block[slot] = b;
        }
        for &v in region {
            let k = self.vars[v as usize].key;
            if let Some(x) = values.variable(k) {
                undo.values.entry(k).or_insert_with(|| x.clone());
            }
        }
        let mut chi2: f64 = round.chi2.iter().sum::<f64>() + self.summary_chi2(&round);
        let mut ne = NormalEquations::empty();
        self.assemble(&mut ne, &system, &round, false)?;
        self.assemble_summaries(&mut ne, &system, &round, &slot_block, false);
        let mut factored = false;
        // The line search failed or chi2 stopped moving (as opposed to running out of
        // iterations while still descending).
        let mut stalled = false;
        while report.iterations < params.max_iterations {
            if !factored {
                // With `confirm_with_stale` (the settle), the last factorisation measures the
                // Newton decrement after a relinearisation: the step before moved the
                // Jacobians by a hair, so `rhsᵀ H⁻¹ rhs` with the old `H` is the new one to
                // first order (they agreed to six digits at 5,000 keyframes). Convergence seen
                // there with a 10× margin ends the round without the new whole-graph
                // factorisation that would only confirm it (270 ms at 20,000 keyframes).
                if confirm_with_stale && report.iterations > 0 {
                    let mut stale = ne.rhs.clone();
                    system.cholesky.solve_in_place(&mut stale)?;
                    let decrement = model_decrease(&ne.rhs, &stale);
                    if decrement.is_finite() && decrement <= STALE_MARGIN * 0.1 * tolerance {
                        report.converged = true;
                        break;
                    }
                }
                system.cholesky.factorize(&system.pattern, &ne.h, None)?;
                factored = true;
            }
            let mut step = ne.rhs.clone();
            system.cholesky.solve_in_place(&mut step)?;
            if step.iter().any(|v| !v.is_finite()) {
                return Err(EstimationError::NonFinite {
                    what: "Gauss-Newton step",
                    near: None,
                });
            }
            report.iterations += 1;
            let max_step = step.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            // The Gauss-Newton model's decrease of chi2 for this step: rhsᵀ δ.
            let predicted = model_decrease(&ne.rhs, &step);
            if predicted <= 0.1 * tolerance || max_step < params.step_tolerance {
                report.converged = true;
                break;
            }
            let saved: Vec<Variable> = layout
                .keys()
                .iter()
                .map(|k| {
                    values
                        .variable(*k)
                        .expect("region keys have values")
                        .clone()
                })
                .collect();
            let mut scale = 1.0;
            let mut accepted = None;
            for _ in 0..8 {
                for (b, x0) in saved.iter().enumerate() {
                    let o = layout.offset(b);
                    let s: Vec<f64> = step[o..o + layout.block_dim(b)]
                        .iter()
                        .map(|x| x * scale)
                        .collect();
                    values.insert_variable(layout.keys()[b], x0.retract(&s));
                    let slot = block_slot[b];
                    round.offset[slot] = self.offset_of(round.touched[slot], values)?;
                }
                let relinearized = self.relinearize_moved(
                    factors,
                    values,
                    &mut round,
                    params.relinearize_threshold,
                    undo,
                )?;
                report.relinearized += relinearized;
                self.update_model(&mut round);
                let c: f64 = round.chi2.iter().sum::<f64>() + self.summary_chi2(&round);
                if c <= chi2 * (1.0 + 1e-12) || max_step * scale < params.step_tolerance {
                    accepted = Some((c, relinearized));
                    break;
                }
                scale *= 0.5;
            }
            let Some((c, relinearized)) = accepted else {
                for (b, x0) in saved.into_iter().enumerate() {
                    values.insert_variable(layout.keys()[b], x0);
                    let slot = block_slot[b];
                    round.offset[slot] = self.offset_of(round.touched[slot], values)?;
                }
                self.update_model(&mut round);
                stalled = true;
                break;
            };
            let decrease = chi2 - c;
            chi2 = c;
            if decrease.abs() <= params.relative_chi2_tolerance * chi2.max(1e-300) {
                stalled = true;
                break;
            }
            if report.iterations >= params.max_iterations {
                // Nothing reads the normal equations again: a slice's one iteration, or a
                // round out of iterations, skips their assembly (85 ms at 20,000 keyframes).
                break;
            }
            // Nothing relinearised: the Jacobians, hence H and its factorisation, still hold.
            self.assemble(&mut ne, &system, &round, relinearized == 0)?;
            self.assemble_summaries(&mut ne, &system, &round, &slot_block, relinearized == 0);
            factored = factored && relinearized == 0;
        }
        report.exhausted = !report.converged && !stalled;
        // Exact at the end of the round: relinearise whatever moved more than a hair (if
        // nothing was, the model residuals of the last step are current).
        let at_end = self.relinearize_moved(factors, values, &mut round, exact_threshold, undo)?;
        report.relinearized += at_end;
        if at_end > 0 {
            self.update_model(&mut round);
        }
        for (pos, &i) in round.fidx.iter().enumerate() {
            undo.chi2.push((i, self.chi2_now[i]));
            self.chi2_now[i] = round.chi2[pos];
        }
        report.chi2_delta = round.chi2.iter().sum::<f64>() + self.summary_chi2(&round) - chi2_start;

        // Region variables are at their optimum given the outside: nothing pending on them.
        // Their diagonal blocks are complete (every factor of a region variable is a region
        // factor).
        let nr = region.len();
        let mut diag: Vec<Option<DMatrix<f64>>> = vec![None; nr];
        for (pos, &i) in round.fidx.iter().enumerate() {
            let c = self.cache[i]
                .as_ref()
                .expect("region factors are linearised");
            for (&slot, j) in round.slots_of(pos).iter().zip(&c.linear.jacobians) {
                let slot = slot as usize;
                if slot < nr {
                    let d = j.ncols();
                    diag[slot]
                        .get_or_insert_with(|| DMatrix::zeros(d, d))
                        .gemm_tr(1.0, j, j, 1.0);
                }
            }
        }
        for (s, _) in &round.hubs {
            if let Some(sm) = &self.summary[region[*s] as usize] {
                match &mut diag[*s] {
                    Some(d) => *d += &sm.h,
                    None => diag[*s] = Some(sm.h.clone()),
                }
            }
        }
        for (s, h) in diag.into_iter().enumerate() {
            let v = region[s];
            self.save_var(undo, v);
            if self.vars[v as usize].pending.is_some() {
                self.set_pending(undo, v, None);
            }
            self.vars[v as usize].hessian_diagonal = h;
        }
        // Boundary: gradient = what was pending + (last − first) contributions of region factors.
        let last = self.boundary_terms(&round, usize::MAX, |v| {
            let var = &self.vars[v as usize];
            var.hessian_diagonal
                .as_ref()
                .is_none_or(|h| h.nrows() != var.theta.dim())
        });
        for (b, (g_last, h_partial)) in last.into_iter().enumerate() {
            let v = round.touched[nr + b];
            let var = &self.vars[v as usize];
            let had = var.pending.is_some();
            let mut g = var
                .pending
                .as_ref()
                .map(|p| p.g.clone())
                .unwrap_or_else(|| DVector::zeros(g_last.len()));
            g += &g_last;
            g -= &first[b].0;
            let d = var
                .hessian_diagonal
                .as_ref()
                .filter(|h| h.nrows() == g.len())
                .unwrap_or(&h_partial);
            let decrease = inverse_quadratic_form(d, &g);
            let value = (decrease > FORGET * tolerance).then_some(Pending { g, decrease });
            if value.is_some() || had {
                self.set_pending(undo, v, value);
            }
        }
        report.pinned_past_threshold = round
            .hubs
            .iter()
            .any(|(s, _)| round.offset[*s].amax() > params.relinearize_threshold);
        self.propagate_summaries(&round, tolerance, undo);
        // The round's summarisable factors join their summaries, at the round's end.
        if summaries.is_some() {
            for pos in 0..round.fidx.len() {
                let i = round.fidx[pos];
                let Some((hub, hpos)) = self.hub[i] else {
                    continue;
                };
                // A young landmark has few factors and moves far: not worth a summary.
                if self.vars[hub as usize].factors.len() < SUMMARY_MIN_FACTORS {
                    continue;
                }
                let ss = round.slots_of(pos);
                let (hub_slot, other_slot) = (ss[hpos as usize], ss[1 - hpos as usize]);
                self.summarize(
                    i,
                    &round.offset[other_slot as usize],
                    &round.offset[hub_slot as usize],
                    true,
                    undo,
                );
            }
        }
        Ok(report)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The stack Cholesky agrees with nalgebra's and refuses what is not positive definite.
    #[test]
    fn inverse_quadratic_form_matches_a_dense_solve() {
        for n in [1, 3, 4, 6, 9] {
            let m = DMatrix::from_fn(n, n, |r, c| ((r * 7 + c * 3) % 5) as f64 - 1.5);
            let d = &m * m.transpose() + DMatrix::identity(n, n) * 0.5;
            let g = DVector::from_fn(n, |i, _| i as f64 - 1.2);
            let want = g.dot(&d.clone().cholesky().unwrap().solve(&g));
            let got = inverse_quadratic_form(&d, &g);
            assert!(
                (got - want).abs() <= 1e-12 * want.abs(),
                "n {n}: {got} vs {want}"
            );
        }
        let indefinite = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 2.0, 1.0]);
        let g = DVector::from_column_slice(&[1.0, 0.0]);
        assert_eq!(inverse_quadratic_form(&indefinite, &g), f64::INFINITY);
    }
}

//! The incremental engine: Gauss-Newton on the region of the graph an update disturbs, grown
//! until what is left outside it is worth less than a set fraction of chi2.
//!
//! **Bookkeeping.** Between updates the estimate is the optimum up to a bookkept remainder:
//! every variable whose gradient is not negligible is in `pending`, with its gradient `g` and
//! the chi2 decrease `gᵀ D⁻¹ g` that moving it alone would buy (D its diagonal Hessian block).
//! An update disturbs only the new variables and the variables its factors touch. The engine
//! runs Gauss-Newton on a region `R` (those variables and `local_hops` rings of neighbours)
//! with everything outside held fixed. Only factors touching `R` change, so the gradient of a
//! boundary variable moves by the change of those factors' `J_kᵀ r` over the round; no extra
//! linearisation is needed to know it. While the pending decreases sum to more than
//! `decrease_tolerance · chi2`, the largest join `R` (with rings of neighbours, twice as many
//! each round) and the solve goes on from where it stopped. A routine step stays local; a loop
//! closure grows `R` over the loop in a few rounds.
//!
//! **Linearisation.** Every variable has a linearisation point `θ` and every factor a cached
//! linearisation at the points of its variables; the factor's residual is its linear model
//! `b + Σ J_k (x_k ⊖ θ_k)`. A variable is relinearised (θ ← x, its factors recomputed) when it
//! has moved more than `relinearize_threshold` from θ, so a Gauss-Newton iteration costs the
//! factors of the variables that moved, not all of the region's: the observations of old poses
//! that a new observation barely nudges are not recomputed. At the end of a round every
//! variable that moved more than [`EXACT_THRESHOLD`] is relinearised, so chi2 and the gradients
//! the next update starts from are those of the factors themselves, not of a model.
//!
//! The region's linear system uses the batch solver's machinery (block AMD ordering, the CSC
//! pattern with precomputed scatter slots, faer's sparse Cholesky), analysed once per round.
//! Linearisation runs on the rayon pool with results in factor order, so the outcome does not
//! depend on the thread count.

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use super::SmootherParams;
use crate::estimation::error::EstimationError;
use crate::estimation::factor::{Factor, LinearFactor};
use crate::estimation::key::Key;
use crate::estimation::linear::{LinearSystem, NormalEquations, OrderingMethod};
use crate::estimation::values::{Values, Variable};

/// What one local optimisation did.
pub(crate) struct LocalReport {
    pub iterations: usize,
    pub chi2_delta: f64,
    pub relinearized: usize,
    pub region_variables: usize,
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
}

/// Pending gradients worth less than this fraction of the tolerance are forgotten, so the store
/// holds what matters and stays small (checked against batch solves: see the module tests and
/// `bench smoother`, which reports the distance from the batch optimum).
const FORGET: f64 = 1e-3;

/// Linearise in parallel above this many factors (below it the pool costs more than it saves).
const PARALLEL_FACTORS: usize = 64;

/// At the end of a round, variables that moved more than this (tangent ∞-norm) from their
/// linearisation point are relinearised. Below it a linear model's residual is off by the
/// square of the move times the curvature (~1e-12 whitened), far below any tolerance.
pub(crate) const EXACT_THRESHOLD: f64 = 1e-6;

/// Variable → factor adjacency, linearisation cache and the bookkept remainder.
#[derive(Debug, Default)]
pub(crate) struct LocalEngine {
    adjacency: BTreeMap<Key, Vec<usize>>,
    pending: BTreeMap<Key, Pending>,
    /// Diagonal Hessian block of each variable at its last solve (for `gᵀ D⁻¹ g`).
    hessian_diagonal: BTreeMap<Key, DMatrix<f64>>,
    /// Linearisation point of each variable.
    theta: BTreeMap<Key, Variable>,
    /// Per factor index: its linearisation at the points of its variables.
    cache: Vec<Option<Cached>>,
    /// Per factor index: its chi2 at the current estimate.
    chi2_now: Vec<f64>,
}

/// What an update changed, to restore if it fails.
#[derive(Debug, Default)]
pub(crate) struct Undo {
    pub values: BTreeMap<Key, Variable>,
    pending: BTreeMap<Key, Option<Pending>>,
    hessian_diagonal: BTreeMap<Key, Option<DMatrix<f64>>>,
    theta: BTreeMap<Key, Option<Variable>>,
    cache: BTreeMap<usize, (Option<Cached>, f64)>,
}

/// The linear system of one round: the region's factors restricted to the region's keys, with
/// the tangent offsets `x ⊖ θ` of every key they touch.
struct Round<'a> {
    fidx: Vec<usize>,
    region: &'a BTreeSet<Key>,
    /// `x ⊖ θ` of every key of the region's factors.
    offset: BTreeMap<Key, DVector<f64>>,
    /// Per factor position: the restricted linear factor, `b` the model residual at `x`.
    restricted: Vec<LinearFactor>,
    /// Per factor position: chi2 of the model at `x`.
    chi2: Vec<f64>,
}

/// What one region solve did.
struct RoundReport {
    iterations: usize,
    relinearized: usize,
    chi2_delta: f64,
}

impl LocalEngine {
    /// Registers factors `from..` of `factors` in the adjacency.
    pub(crate) fn add_factors(&mut self, factors: &[Box<dyn Factor>], from: usize) {
        self.cache.resize(factors.len(), None);
        self.chi2_now.resize(factors.len(), 0.0);
        for (i, f) in factors.iter().enumerate().skip(from) {
            for &k in f.keys() {
                let list = self.adjacency.entry(k).or_default();
                if list.last() != Some(&i) {
                    list.push(i);
                }
            }
        }
    }

    /// Drops factors with index ≥ `n` and the listed keys (undo of a failed update).
    pub(crate) fn truncate(&mut self, n: usize, removed_keys: &[Key]) {
        for list in self.adjacency.values_mut() {
            while list.last().is_some_and(|&i| i >= n) {
                list.pop();
            }
        }
        for k in removed_keys {
            self.adjacency.remove(k);
            self.theta.remove(k);
            self.pending.remove(k);
            self.hessian_diagonal.remove(k);
        }
        self.adjacency.retain(|_, l| !l.is_empty());
        self.cache.truncate(n);
        self.chi2_now.truncate(n);
    }

    /// Restores the bookkeeping an update changed (values are restored by the caller).
    pub(crate) fn restore(&mut self, undo: Undo) {
        fn put<K: Ord, V>(map: &mut BTreeMap<K, V>, k: K, v: Option<V>) {
            match v {
                Some(v) => map.insert(k, v),
                None => map.remove(&k),
            };
        }
        for (k, p) in undo.pending {
            put(&mut self.pending, k, p);
        }
        for (k, h) in undo.hessian_diagonal {
            put(&mut self.hessian_diagonal, k, h);
        }
        for (k, t) in undo.theta {
            put(&mut self.theta, k, t);
        }
        for (i, (c, chi2)) in undo.cache {
            if i < self.cache.len() {
                self.cache[i] = c;
                self.chi2_now[i] = chi2;
            }
        }
    }

    /// The sum of the pending decreases (the bookkept distance from the optimum, in chi2).
    pub(crate) fn pending_decrease(&self) -> f64 {
        self.pending.values().map(|p| p.decrease).sum()
    }

    fn set_pending(&mut self, undo: &mut Undo, key: Key, value: Option<Pending>) {
        let old = match &value {
            Some(p) => self.pending.insert(key, p.clone()),
            None => self.pending.remove(&key),
        };
        undo.pending.entry(key).or_insert(old);
    }

    fn set_theta(&mut self, undo: &mut Undo, key: Key, value: Variable) {
        let old = self.theta.insert(key, value);
        undo.theta.entry(key).or_insert(old);
    }

    fn neighbours(&self, factors: &[Box<dyn Factor>], set: &BTreeSet<Key>) -> BTreeSet<Key> {
        let mut out = BTreeSet::new();
        for k in set {
            for &fi in self.adjacency.get(k).map(Vec::as_slice).unwrap_or(&[]) {
                for &n in factors[fi].keys() {
                    if !set.contains(&n) {
                        out.insert(n);
                    }
                }
            }
        }
        out
    }

    fn expand(
        &self,
        factors: &[Box<dyn Factor>],
        seeds: &BTreeSet<Key>,
        hops: usize,
        into: &mut BTreeSet<Key>,
    ) {
        let mut frontier: BTreeSet<Key> =
            seeds.iter().filter(|k| into.insert(**k)).copied().collect();
        for _ in 0..hops {
            let next: BTreeSet<Key> = self
                .neighbours(factors, &frontier)
                .into_iter()
                .filter(|k| !into.contains(k))
                .collect();
            if next.is_empty() {
                break;
            }
            into.extend(next.iter().copied());
            frontier = next;
        }
    }

    /// Factors touching any key of `region`, in index order.
    fn factors_of(&self, region: &BTreeSet<Key>) -> Vec<usize> {
        let mut set = BTreeSet::new();
        for k in region {
            if let Some(l) = self.adjacency.get(k) {
                set.extend(l.iter().copied());
            }
        }
        set.into_iter().collect()
    }

    /// Re-optimises after factors `first_new..` and the variables `new_keys` were added.
    /// `chi2_total` is the whole graph's chi2 at the warm start (it scales the tolerance).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn optimize(
        &mut self,
        params: &SmootherParams,
        factors: &[Box<dyn Factor>],
        values: &mut Values,
        first_new: usize,
        new_keys: &[Key],
        chi2_total: f64,
        undo: &mut Undo,
    ) -> Result<LocalReport, EstimationError> {
        for &k in new_keys {
            let v = values.variable(k).ok_or(EstimationError::MissingKey(k))?;
            self.set_theta(undo, k, v.clone());
        }
        let mut seeds: BTreeSet<Key> = new_keys.iter().copied().collect();
        for f in &factors[first_new..] {
            seeds.extend(f.keys().iter().copied());
        }
        let mut hops = params.local_hops;
        let mut region = BTreeSet::new();
        self.expand(factors, &seeds, hops, &mut region);
        let mut report = LocalReport {
            iterations: 0,
            chi2_delta: 0.0,
            relinearized: 0,
            region_variables: 0,
        };
        let mut fresh_from = first_new;
        loop {
            let tolerance = params.decrease_tolerance * (chi2_total + report.chi2_delta).max(1e-12);
            let round = self.solve_region(
                params, factors, values, &region, fresh_from, tolerance, undo,
            )?;
            fresh_from = factors.len();
            report.iterations += round.iterations;
            report.relinearized += round.relinearized;
            report.chi2_delta += round.chi2_delta;
            report.region_variables += region.len();
            let total = self.pending_decrease();
            if total <= tolerance || region.len() >= values.len() {
                return Ok(report);
            }
            // The largest remainders join the region until what stays out is half the tolerance.
            let mut by_size: Vec<(Key, f64)> =
                self.pending.iter().map(|(k, p)| (*k, p.decrease)).collect();
            by_size.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
            let mut left = total;
            let mut violators = BTreeSet::new();
            for (k, d) in by_size {
                if left <= 0.5 * tolerance {
                    break;
                }
                violators.insert(k);
                left -= d;
            }
            hops = (hops * 2).max(1);
            self.expand(factors, &violators, hops, &mut region);
        }
    }

    /// Linearises the factors `which` at the linearisation points of their variables.
    fn linearize(
        &mut self,
        factors: &[Box<dyn Factor>],
        which: &[usize],
        undo: &mut Undo,
    ) -> Result<(), EstimationError> {
        let theta = &self.theta;
        let one = |&i: &usize| -> Result<Cached, EstimationError> {
            // The factor's keys at their linearisation points, as a small Values.
            let mut at = Values::new();
            for &k in factors[i].keys() {
                let v = theta.get(&k).ok_or(EstimationError::MissingKey(k))?;
                at.insert_variable(k, v.clone());
            }
            let (linear, chi2) = factors[i].linearize_with_chi2(&at)?;
            Ok(Cached { linear, chi2 })
        };
        let fresh: Vec<Cached> = if which.len() > PARALLEL_FACTORS {
            which.par_iter().map(one).collect::<Result<_, _>>()?
        } else {
            which.iter().map(one).collect::<Result<_, _>>()?
        };
        for (&i, c) in which.iter().zip(fresh) {
            let old = self.cache[i].replace(c);
            undo.cache.entry(i).or_insert((old, self.chi2_now[i]));
        }
        Ok(())
    }

    /// Moves the linearisation point of the region keys whose offset exceeds `threshold` to
    /// the current estimate and relinearises their factors. Returns the factors relinearised.
    fn relinearize_moved(
        &mut self,
        factors: &[Box<dyn Factor>],
        values: &Values,
        round: &mut Round<'_>,
        threshold: f64,
        undo: &mut Undo,
    ) -> Result<usize, EstimationError> {
        let moved: Vec<Key> = round
            .region
            .iter()
            .copied()
            .filter(|k| round.offset.get(k).is_some_and(|d| d.amax() > threshold))
            .collect();
        if moved.is_empty() {
            return Ok(0);
        }
        let mut stale = BTreeSet::new();
        for &k in &moved {
            let v = values.variable(k).ok_or(EstimationError::MissingKey(k))?;
            self.set_theta(undo, k, v.clone());
            let d = round.offset.get_mut(&k).expect("moved keys have offsets");
            d.fill(0.0);
            stale.extend(self.adjacency.get(&k).map(Vec::as_slice).unwrap_or(&[]));
        }
        let stale: Vec<usize> = stale.into_iter().collect();
        self.linearize(factors, &stale, undo)?;
        // Restricted Jacobians of the relinearised factors.
        for (pos, &i) in round.fidx.iter().enumerate() {
            if stale.binary_search(&i).is_ok() {
                let c = self.cache[i].as_ref().expect("just linearised");
                let r = &mut round.restricted[pos];
                let mut next = 0;
                for (k, j) in c.linear.keys.iter().zip(&c.linear.jacobians) {
                    if round.region.contains(k) {
                        r.jacobians[next].copy_from(j);
                        next += 1;
                    }
                }
            }
        }
        Ok(stale.len())
    }

    /// Recomputes every factor's model residual and chi2 from the offsets.
    fn update_model(&self, factors: &[Box<dyn Factor>], round: &mut Round<'_>) {
        for (pos, &i) in round.fidx.iter().enumerate() {
            let c = self.cache[i]
                .as_ref()
                .expect("region factors are linearised");
            let b = &mut round.restricted[pos].b;
            b.copy_from(&c.linear.b);
            let mut moved = false;
            for (k, j) in factors[i].keys().iter().zip(&c.linear.jacobians) {
                if let Some(d) = round.offset.get(k).filter(|d| d.amax() > 0.0) {
                    b.gemv(1.0, j, d, 1.0);
                    moved = true;
                }
            }
            // The factor's chi2 at θ plus the model's change (the same as ‖b‖² without a robust
            // kernel; the reweighted quadratic's change with one).
            round.chi2[pos] = if moved {
                c.chi2 + b.norm_squared() - c.linear.b.norm_squared()
            } else {
                c.chi2
            };
        }
    }

    /// Σ J_kᵀ r over the region's factors for each boundary key (optionally only factors with
    /// index below `below`), with Σ J_kᵀ J_k.
    fn boundary_terms(
        &self,
        round: &Round<'_>,
        below: usize,
    ) -> BTreeMap<Key, (DVector<f64>, DMatrix<f64>)> {
        let mut out: BTreeMap<Key, (DVector<f64>, DMatrix<f64>)> = BTreeMap::new();
        for (pos, &i) in round.fidx.iter().enumerate() {
            if i >= below {
                continue;
            }
            let c = self.cache[i]
                .as_ref()
                .expect("region factors are linearised");
            let r = &round.restricted[pos].b;
            for (k, j) in c.linear.keys.iter().zip(&c.linear.jacobians) {
                if round.region.contains(k) {
                    continue;
                }
                let d = j.ncols();
                let e = out
                    .entry(*k)
                    .or_insert_with(|| (DVector::zeros(d), DMatrix::zeros(d, d)));
                e.0.gemv_tr(1.0, j, r, 1.0);
                e.1.gemm_tr(1.0, j, j, 1.0);
            }
        }
        out
    }

    fn offsets(
        &self,
        keys: impl IntoIterator<Item = Key>,
        values: &Values,
    ) -> Result<BTreeMap<Key, DVector<f64>>, EstimationError> {
        keys.into_iter()
            .map(|k| {
                let x = values.variable(k).ok_or(EstimationError::MissingKey(k))?;
                let t = self.theta.get(&k).ok_or(EstimationError::MissingKey(k))?;
                Ok((k, t.local(x).ok_or(EstimationError::MissingKey(k))?))
            })
            .collect()
    }

    /// Gauss-Newton on `region` with every other variable fixed, then the boundary's pending
    /// gradients updated. Factors with index ≥ `fresh_from` did not exist before this round.
    /// Iteration stops once a step would lower chi2 by less than a tenth of `tolerance` (the
    /// absolute decrease tolerance), or once no variable needed relinearising (the linear
    /// model's optimum is then reached exactly).
    #[allow(clippy::too_many_arguments)]
    fn solve_region(
        &mut self,
        params: &SmootherParams,
        factors: &[Box<dyn Factor>],
        values: &mut Values,
        region: &BTreeSet<Key>,
        fresh_from: usize,
        tolerance: f64,
        undo: &mut Undo,
    ) -> Result<RoundReport, EstimationError> {
        let fidx = self.factors_of(region);
        let mut report = RoundReport {
            iterations: 0,
            relinearized: 0,
            chi2_delta: 0.0,
        };
        let missing: Vec<usize> = fidx
            .iter()
            .copied()
            .filter(|&i| self.cache[i].is_none())
            .collect();
        self.linearize(factors, &missing, undo)?;
        report.relinearized += missing.len();
        let mut touched = BTreeSet::new();
        for &i in &fidx {
            touched.extend(factors[i].keys().iter().copied());
        }
        let mut round = Round {
            offset: self.offsets(touched, values)?,
            region,
            restricted: Vec::with_capacity(fidx.len()),
            chi2: vec![0.0; fidx.len()],
            fidx,
        };
        for &i in &round.fidx {
            let c = self.cache[i].as_ref().expect("linearised above");
            let mut keys = Vec::with_capacity(c.linear.keys.len());
            let mut jacobians = Vec::with_capacity(c.linear.keys.len());
            for (k, j) in c.linear.keys.iter().zip(&c.linear.jacobians) {
                if region.contains(k) {
                    keys.push(*k);
                    jacobians.push(j.clone());
                }
            }
            round.restricted.push(LinearFactor {
                keys,
                b: c.linear.b.clone(),
                jacobians,
            });
        }
        self.update_model(factors, &mut round);
        // chi2 at the start: the stored values for existing factors, the model at x (not at θ:
        // the two differ to first order in x ⊖ θ) for new ones.
        let chi2_start: f64 = round
            .fidx
            .iter()
            .zip(&round.chi2)
            .map(|(&i, c)| if i < fresh_from { self.chi2_now[i] } else { *c })
            .sum();
        let first = self.boundary_terms(&round, fresh_from);

        let key_lists: Vec<&[Key]> = round.restricted.iter().map(|f| f.keys.as_slice()).collect();
        let mut system = LinearSystem::new(&key_lists, values, OrderingMethod::BlockAmd, &[])?;
        let layout = system.pattern.layout().clone();
        // A region variable no factor constrains makes the system singular at that variable.
        if let Some(&k) = region.iter().find(|k| layout.block_of(**k).is_none()) {
            return Err(EstimationError::NotPositiveDefinite { near: Some(k) });
        }
        for &k in region {
            if let Some(v) = values.variable(k) {
                undo.values.entry(k).or_insert_with(|| v.clone());
            }
        }
        let mut chi2: f64 = round.chi2.iter().sum();
        let mut ne = NormalEquations::assemble(&system.pattern, &round.restricted)?;
        let mut factored = false;
        while report.iterations < params.max_iterations {
            if !factored {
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
            let predicted: f64 = ne.rhs.iter().zip(&step).map(|(r, d)| r * d).sum();
            if predicted <= 0.1 * tolerance || max_step < params.step_tolerance {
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
                for (b, v) in saved.iter().enumerate() {
                    let k = layout.keys()[b];
                    let o = layout.offset(b);
                    let s: Vec<f64> = step[o..o + layout.block_dim(b)]
                        .iter()
                        .map(|x| x * scale)
                        .collect();
                    let x = v.retract(&s);
                    let t = self.theta.get(&k).ok_or(EstimationError::MissingKey(k))?;
                    round
                        .offset
                        .insert(k, t.local(&x).ok_or(EstimationError::MissingKey(k))?);
                    values.insert_variable(k, x);
                }
                let relinearized = self.relinearize_moved(
                    factors,
                    values,
                    &mut round,
                    params.relinearize_threshold,
                    undo,
                )?;
                report.relinearized += relinearized;
                self.update_model(factors, &mut round);
                let c: f64 = round.chi2.iter().sum();
                if c <= chi2 * (1.0 + 1e-12) || max_step * scale < params.step_tolerance {
                    accepted = Some((c, relinearized));
                    break;
                }
                scale *= 0.5;
            }
            let Some((c, relinearized)) = accepted else {
                for (b, v) in saved.into_iter().enumerate() {
                    let k = layout.keys()[b];
                    let t = self.theta.get(&k).ok_or(EstimationError::MissingKey(k))?;
                    round
                        .offset
                        .insert(k, t.local(&v).ok_or(EstimationError::MissingKey(k))?);
                    values.insert_variable(k, v);
                }
                self.update_model(factors, &mut round);
                break;
            };
            let decrease = chi2 - c;
            chi2 = c;
            ne.reassemble(&system.pattern, &round.restricted)?;
            factored = factored && relinearized == 0;
            if decrease.abs() <= params.relative_chi2_tolerance * chi2.max(1e-300) {
                break;
            }
        }
        // Exact at the end of the round: relinearise whatever moved more than a hair.
        report.relinearized +=
            self.relinearize_moved(factors, values, &mut round, EXACT_THRESHOLD, undo)?;
        self.update_model(factors, &mut round);
        for (pos, &i) in round.fidx.iter().enumerate() {
            undo.cache
                .entry(i)
                .or_insert_with(|| (self.cache[i].clone(), self.chi2_now[i]));
            self.chi2_now[i] = round.chi2[pos];
        }
        report.chi2_delta = round.chi2.iter().sum::<f64>() - chi2_start;

        // Region variables are at their optimum given the outside: nothing pending on them.
        // Their diagonal blocks are complete (every factor of a region key is a region factor).
        let mut diag: BTreeMap<Key, DMatrix<f64>> = BTreeMap::new();
        for f in &round.restricted {
            for (k, j) in f.keys.iter().zip(&f.jacobians) {
                let d = j.ncols();
                diag.entry(*k)
                    .or_insert_with(|| DMatrix::zeros(d, d))
                    .gemm_tr(1.0, j, j, 1.0);
            }
        }
        for (k, h) in diag {
            if self.pending.contains_key(&k) {
                self.set_pending(undo, k, None);
            }
            let old = self.hessian_diagonal.insert(k, h);
            undo.hessian_diagonal.entry(k).or_insert(old);
        }
        // Boundary: gradient = what was pending + (last − first) contributions of region factors.
        let last = self.boundary_terms(&round, usize::MAX);
        for (k, (g_last, h_partial)) in last {
            let mut g = self
                .pending
                .get(&k)
                .map(|p| p.g.clone())
                .unwrap_or_else(|| DVector::zeros(g_last.len()));
            g += &g_last;
            if let Some((g_first, _)) = first.get(&k) {
                g -= g_first;
            }
            let d = self
                .hessian_diagonal
                .get(&k)
                .filter(|h| h.nrows() == g.len())
                .unwrap_or(&h_partial);
            let decrease = match d.clone().cholesky() {
                Some(c) => g.dot(&c.solve(&g)),
                None => f64::INFINITY,
            };
            let value = (decrease > FORGET * tolerance).then_some(Pending { g, decrease });
            if value.is_some() || self.pending.contains_key(&k) {
                self.set_pending(undo, k, value);
            }
        }
        Ok(report)
    }
}

//! The incremental engine: Gauss-Newton on the region of the graph the update disturbs, grown
//! until the gradient outside it is negligible.
//!
//! Invariant between updates: every variable's gradient is below tolerance (the estimate is the
//! optimum). An update disturbs only the new variables and the variables its factors touch, so
//! only a neighbourhood of them can leave the optimum. The engine solves Gauss-Newton on a region
//! `R` (the disturbed variables and `hops` rings of neighbours) with everything outside held
//! fixed, then checks the gradient on the boundary of `R` — the only variables outside `R`
//! whose factors changed. Where the predicted chi2 decrease of moving a boundary variable alone
//! (`gᵀ D⁻¹ g`, D its diagonal Hessian block) exceeds the tolerance, `R` grows around it with
//! twice the ring count and the solve repeats. A loop closure that moves a whole loop thus
//! grows `R` to that loop in a few rounds; a routine step stays local, so the work per update
//! does not grow with the trajectory.

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::{DMatrix, DVector};

use super::refactor::{Factorization, RefactorEngine};
use super::{Layout, SmootherParams};
use crate::estimation::error::EstimationError;
use crate::estimation::factor::Factor;
use crate::estimation::key::Key;
use crate::estimation::values::{Values, Variable};

/// What one local optimisation did.
pub(crate) struct LocalReport {
    pub iterations: usize,
    pub chi2_delta: f64,
    pub relinearized: usize,
    pub region_variables: usize,
}

/// Variable → factor adjacency, maintained across updates.
#[derive(Debug, Default)]
pub(crate) struct LocalEngine {
    adjacency: BTreeMap<Key, Vec<usize>>,
    solver: RefactorEngine,
}

impl LocalEngine {
    /// Registers factors `from..` of `factors` in the adjacency.
    pub(crate) fn add_factors(&mut self, factors: &[Box<dyn Factor>], from: usize) {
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
        }
        self.adjacency.retain(|_, l| !l.is_empty());
        self.solver.invalidate();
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
        let mut frontier: BTreeSet<Key> = seeds.clone();
        into.extend(seeds.iter().copied());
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

    /// Gauss-Newton on `region` with every other variable fixed. Returns (iterations,
    /// linearisations, chi2 change of the region's factors).
    fn solve_region(
        &mut self,
        params: &SmootherParams,
        factors: &[Box<dyn Factor>],
        values: &mut Values,
        region: &BTreeSet<Key>,
        undo: &mut BTreeMap<Key, Variable>,
    ) -> Result<(usize, usize, f64), EstimationError> {
        let fidx = self.factors_of(region);
        let mut slots = BTreeMap::new();
        let mut dim = 0;
        for &k in region {
            let d = values
                .variable(k)
                .ok_or(EstimationError::MissingKey(k))?
                .dim();
            slots.insert(k, (dim, d));
            dim += d;
        }
        let layout = Layout { slots, dim };
        let sub: Vec<&dyn Factor> = fidx.iter().map(|&i| factors[i].as_ref()).collect();
        let chi2_of =
            |v: &Values| -> Result<f64, EstimationError> { sub.iter().map(|f| f.chi2(v)).sum() };
        let chi2_start = chi2_of(values)?;
        let mut chi2 = chi2_start;
        let mut iterations = 0;
        let mut relinearized = 0;
        while iterations < params.max_iterations {
            let normal = super::refactor::assemble_subset(&sub, values, &layout)?;
            relinearized += sub.len();
            let llt: Factorization = self.solver.factor_pub(&normal.h, &layout)?;
            let mut rhs = faer::Mat::<f64>::from_fn(layout.dim, 1, |i, _| -normal.g[i]);
            llt.solve_in_place(rhs.as_mut());
            iterations += 1;
            let delta: Vec<f64> = (0..layout.dim).map(|i| rhs[(i, 0)]).collect();
            if delta.iter().any(|v| !v.is_finite()) {
                return Err(EstimationError::NonFinite {
                    what: "Gauss-Newton step",
                    near: None,
                });
            }
            let max_step = delta.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            let saved: Vec<(Key, Variable)> = layout
                .slots
                .keys()
                .map(|&k| {
                    (
                        k,
                        values.variable(k).expect("region keys have values").clone(),
                    )
                })
                .collect();
            for (k, v) in &saved {
                undo.entry(*k).or_insert_with(|| v.clone());
            }
            let mut scale = 1.0;
            let mut accepted = None;
            for _ in 0..8 {
                retract_region(values, &saved, &layout, &delta, scale);
                let c = chi2_of(values)?;
                if c <= chi2 * (1.0 + 1e-12) || max_step * scale < params.step_tolerance {
                    accepted = Some(c);
                    break;
                }
                scale *= 0.5;
            }
            let Some(c) = accepted else {
                for (k, v) in saved {
                    values.insert_variable(k, v);
                }
                break;
            };
            let decrease = chi2 - c;
            chi2 = c;
            if max_step * scale < params.step_tolerance
                || decrease.abs() <= params.relative_chi2_tolerance * chi2.max(1e-300)
            {
                break;
            }
        }
        Ok((iterations, relinearized, chi2 - chi2_start))
    }

    /// Predicted chi2 decrease `gᵀ D⁻¹ g` of moving `key` alone.
    fn alone_decrease(
        &self,
        factors: &[Box<dyn Factor>],
        values: &Values,
        key: Key,
    ) -> Result<f64, EstimationError> {
        let d = values
            .variable(key)
            .ok_or(EstimationError::MissingKey(key))?
            .dim();
        let mut g = DVector::zeros(d);
        let mut h = DMatrix::zeros(d, d);
        for &fi in self.adjacency.get(&key).map(Vec::as_slice).unwrap_or(&[]) {
            let lf = factors[fi].linearize(values)?;
            for (j, k) in lf.jacobians.iter().zip(&lf.keys) {
                if *k == key {
                    g += j.transpose() * &lf.b;
                    h += j.transpose() * j;
                }
            }
        }
        match h.cholesky() {
            Some(c) => Ok(g.dot(&c.solve(&g))),
            None => Ok(f64::INFINITY),
        }
    }

    /// Re-optimises after factors `first_new..` and the variables `new_keys` were added.
    pub(crate) fn optimize(
        &mut self,
        params: &SmootherParams,
        factors: &[Box<dyn Factor>],
        values: &mut Values,
        first_new: usize,
        new_keys: &[Key],
        undo: &mut BTreeMap<Key, Variable>,
    ) -> Result<LocalReport, EstimationError> {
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
        loop {
            let (it, lin, dchi2) = self.solve_region(params, factors, values, &region, undo)?;
            report.iterations += it;
            report.relinearized += lin;
            report.chi2_delta += dchi2;
            report.region_variables += region.len();
            let boundary = self.neighbours(factors, &region);
            let mut violators = BTreeSet::new();
            for k in boundary {
                if self.alone_decrease(factors, values, k)? > params.gradient_tolerance {
                    violators.insert(k);
                }
            }
            if violators.is_empty() || region.len() >= values.len() {
                return Ok(report);
            }
            hops = (hops * 2).max(1);
            self.expand(factors, &violators, hops, &mut region);
        }
    }
}

/// Sets each region variable to its saved value `⊕ scale·delta`.
fn retract_region(
    values: &mut Values,
    saved: &[(Key, Variable)],
    layout: &Layout,
    delta: &[f64],
    scale: f64,
) {
    for (k, v) in saved {
        let (o, d) = layout.slots[k];
        let step: Vec<f64> = delta[o..o + d].iter().map(|x| x * scale).collect();
        values.insert_variable(*k, v.retract(&step));
    }
}

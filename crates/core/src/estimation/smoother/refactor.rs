//! The baseline engine: relinearise everything and refactorise with faer every iteration.

use std::sync::Arc;

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::solvers::LltError;
use faer::sparse::linalg::cholesky::{
    LltRef, SymbolicCholesky, SymmetricOrdering, factorize_symbolic_cholesky,
};
use faer::sparse::{SparseColMat, Triplet};
use faer::{Conj, Mat, Par, Side};
use nalgebra::DMatrix;

use super::{Layout, SmootherParams, UpdateReport, total_chi2};
use crate::estimation::error::EstimationError;
use crate::estimation::factor::Factor;
use crate::estimation::key::Key;
use crate::estimation::values::Values;

/// A symbolic analysis with the pattern (column pointers, row indices) it was made for.
type CachedSymbolic = (Vec<usize>, Vec<usize>, Arc<SymbolicCholesky<usize>>);

/// Cached symbolic analysis, reused while the sparsity pattern is unchanged.
#[derive(Debug, Default)]
pub(crate) struct RefactorEngine {
    symbolic: Option<CachedSymbolic>,
}

/// A numeric factorisation with its symbolic part.
pub(crate) struct Factorization {
    symbolic: Arc<SymbolicCholesky<usize>>,
    numeric: Vec<f64>,
}

impl Factorization {
    /// Solves `H X = B` in place.
    pub(crate) fn solve_in_place(&self, mut rhs: faer::MatMut<'_, f64>) {
        let mut mem = MemBuffer::new(
            self.symbolic
                .solve_in_place_scratch::<f64>(rhs.ncols(), Par::Seq),
        );
        LltRef::<'_, usize, f64>::new(&self.symbolic, &self.numeric).solve_in_place_with_conj(
            Conj::No,
            rhs.as_mut(),
            Par::Seq,
            MemStack::new(&mut mem),
        );
    }
}

/// The normal equations `H δ = −g` (lower triangle of H) in a layout.
pub(crate) struct Normal {
    pub h: SparseColMat<usize, f64>,
    pub g: Vec<f64>,
}

/// Linearises every factor at `values` and assembles the normal equations.
pub(crate) fn assemble(
    factors: &[Box<dyn Factor>],
    values: &Values,
    layout: &Layout,
) -> Result<Normal, EstimationError> {
    let refs: Vec<&dyn Factor> = factors.iter().map(|f| f.as_ref()).collect();
    assemble_subset(&refs, values, layout)
}

/// As [`assemble`] for some factors, keeping only the blocks of keys in `layout` (the others are
/// held fixed).
pub(crate) fn assemble_subset(
    factors: &[&dyn Factor],
    values: &Values,
    layout: &Layout,
) -> Result<Normal, EstimationError> {
    let mut trip = Vec::new();
    let mut g = vec![0.0; layout.dim];
    for f in factors {
        let lf = f.linearize(values)?;
        let slots: Vec<Option<(usize, usize)>> = lf
            .keys
            .iter()
            .map(|k| layout.slots.get(k).copied())
            .collect();
        for (a, ja) in lf.jacobians.iter().enumerate() {
            let Some((oa, da)) = slots[a] else { continue };
            let ga = ja.transpose() * &lf.b;
            for r in 0..da {
                g[oa + r] += ga[r];
            }
            for (b, jb) in lf.jacobians.iter().enumerate() {
                let Some((ob, db)) = slots[b] else { continue };
                if ob < oa {
                    continue;
                }
                // Block H[b, a] = J_bᵀ J_a, in the lower triangle (rows of b ≥ columns of a).
                let block = jb.transpose() * ja;
                for c in 0..da {
                    for r in 0..db {
                        if ob > oa || r >= c {
                            trip.push(Triplet::new(ob + r, oa + c, block[(r, c)]));
                        }
                    }
                }
            }
        }
    }
    let h = SparseColMat::try_new_from_triplets(layout.dim, layout.dim, &trip).map_err(|e| {
        EstimationError::LinearAlgebra {
            stage: "assembling the normal equations",
            detail: Some(format!("{e:?}")),
        }
    })?;
    Ok(Normal { h, g })
}

fn not_pd(layout: &Layout, perm_fwd: Option<&[usize]>, index: usize) -> EstimationError {
    let original = perm_fwd
        .and_then(|p| p.get(index).copied())
        .unwrap_or(index);
    EstimationError::NotPositiveDefinite {
        near: layout.key_at(original),
    }
}

impl RefactorEngine {
    /// Forgets the cached analysis (after a failed update).
    pub(crate) fn invalidate(&mut self) {
        self.symbolic = None;
    }

    pub(crate) fn factor_pub(
        &mut self,
        h: &SparseColMat<usize, f64>,
        layout: &Layout,
    ) -> Result<Factorization, EstimationError> {
        let sym = h.symbolic();
        let reuse = matches!(&self.symbolic, Some((cp, ri, _)) if cp.as_slice() == sym.col_ptr() && ri.as_slice() == sym.row_idx());
        if !reuse {
            let s = factorize_symbolic_cholesky(
                sym,
                Side::Lower,
                SymmetricOrdering::Amd,
                Default::default(),
            )
            .map_err(|e| EstimationError::LinearAlgebra {
                stage: "symbolic Cholesky",
                detail: Some(format!("{e:?}")),
            })?;
            self.symbolic = Some((sym.col_ptr().to_vec(), sym.row_idx().to_vec(), Arc::new(s)));
        }
        let symbolic = self
            .symbolic
            .as_ref()
            .map(|(_, _, s)| s.clone())
            .expect("symbolic analysis was just stored");
        let mut numeric = vec![0.0; symbolic.len_val()];
        let mut mem = MemBuffer::new(
            symbolic.factorize_numeric_llt_scratch::<f64>(Par::Seq, Default::default()),
        );
        let result = symbolic.factorize_numeric_llt::<f64>(
            &mut numeric,
            h.as_ref(),
            Side::Lower,
            Default::default(),
            Par::Seq,
            MemStack::new(&mut mem),
            Default::default(),
        );
        match result {
            Ok(_) => Ok(Factorization { symbolic, numeric }),
            Err(LltError::NonPositivePivot { index }) => {
                let fwd = symbolic.perm().map(|p| p.arrays().0.to_vec());
                Err(not_pd(layout, fwd.as_deref(), index))
            }
        }
    }

    /// Gauss-Newton on the whole graph until converged.
    pub(crate) fn optimize(
        &mut self,
        params: &SmootherParams,
        factors: &[Box<dyn Factor>],
        values: &mut Values,
    ) -> Result<UpdateReport, EstimationError> {
        let layout = Layout::of(values);
        let chi2_before = total_chi2(factors, values)?;
        let mut chi2 = chi2_before;
        let mut iterations = 0;
        let mut relinearized = 0;
        let mut reeliminated = 0;
        while iterations < params.max_iterations {
            let normal = assemble(factors, values, &layout)?;
            relinearized += factors.len();
            let llt = self.factor_pub(&normal.h, &layout)?;
            reeliminated += layout.slots.len();
            let mut rhs = Mat::<f64>::from_fn(layout.dim, 1, |i, _| -normal.g[i]);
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
            // Step halving keeps Gauss-Newton monotone from poor warm starts.
            let mut scale = 1.0;
            let mut accepted = None;
            for _ in 0..8 {
                let candidate = retract_all(values, &layout, &delta, scale);
                let c = total_chi2(factors, &candidate)?;
                if c <= chi2 * (1.0 + 1e-12) || max_step * scale < params.step_tolerance {
                    accepted = Some((candidate, c));
                    break;
                }
                scale *= 0.5;
            }
            let Some((candidate, c)) = accepted else {
                break;
            };
            let decrease = chi2 - c;
            *values = candidate;
            chi2 = c;
            if max_step * scale < params.step_tolerance
                || decrease.abs() <= params.relative_chi2_tolerance * chi2.max(1e-300)
            {
                break;
            }
        }
        Ok(UpdateReport {
            iterations,
            chi2_before,
            chi2_after: chi2,
            variables: values.len(),
            factors: factors.len(),
            relinearized_factors: relinearized,
            reeliminated_variables: reeliminated,
            remainder_chi2: 0.0,
            work: 0,
            deferred: false,
        })
    }

    /// Joint marginal of `keys` from a factorisation at `values`: solve `H X = E` for the wanted
    /// columns only (never the dense inverse of H).
    pub(crate) fn joint_marginal(
        &mut self,
        factors: &[Box<dyn Factor>],
        values: &Values,
        keys: &[Key],
    ) -> Result<DMatrix<f64>, EstimationError> {
        let layout = Layout::of(values);
        let normal = assemble(factors, values, &layout)?;
        let llt = self.factor_pub(&normal.h, &layout)?;
        let cols: Vec<usize> = keys
            .iter()
            .flat_map(|k| {
                let (o, d) = layout.slots[k];
                o..o + d
            })
            .collect();
        let mut rhs = Mat::<f64>::zeros(layout.dim, cols.len());
        for (j, &c) in cols.iter().enumerate() {
            rhs[(c, j)] = 1.0;
        }
        llt.solve_in_place(rhs.as_mut());
        Ok(DMatrix::from_fn(cols.len(), cols.len(), |r, c| {
            rhs[(cols[r], c)]
        }))
    }
}

/// `values ⊕ scale·delta` for every variable.
pub(crate) fn retract_all(values: &Values, layout: &Layout, delta: &[f64], scale: f64) -> Values {
    let mut out = Values::new();
    for (k, v) in values.iter() {
        let (o, d) = layout.slots[&k];
        let step: Vec<f64> = delta[o..o + d].iter().map(|x| x * scale).collect();
        out.insert_variable(k, v.retract(&step));
    }
    out
}

//! Where the planner gets the belief's joint marginal covariance from.
//!
//! [`MarginalSource`] is the one thing the planner asks of the back end. Implementations here:
//! [`JointCovariance`] (a given dense covariance, for tests and small scenarios),
//! [`SparseInformation`] (an information matrix over keys, factorised on each request with the
//! requested keys ordered last) and [`FactoredInformation`] (factorised once with a chosen set of
//! keys last, as a smoother holds it; each request then only inverts the factor's trailing block,
//! so its cost does not grow with the graph).

use std::collections::BTreeMap;

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::perm::PermRef;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, SymbolicCholesky, SymbolicCholeskyRaw, SymmetricOrdering,
    factorize_symbolic_cholesky,
};
use faer::sparse::{SparseColMat, Triplet};
use faer::{Mat, Par, Side};
use nalgebra::DMatrix;

use crate::estimation::{EstimationError, Graph, Key, LinearFactor, Values};

/// A belief's joint marginal covariance over any set of its variables.
pub trait MarginalSource: Sync {
    /// The joint marginal covariance of `keys`, blocks in the order given, each block of the
    /// key's tangent dimension (UavPose 4, Point3 3).
    fn joint_covariance(&self, keys: &[Key]) -> Result<DMatrix<f64>, EstimationError>;
}

/// A dense joint covariance over a fixed set of keys (sub-blocks are returned as asked).
#[derive(Clone, Debug, PartialEq)]
pub struct JointCovariance {
    layout: Layout,
    covariance: DMatrix<f64>,
}

impl JointCovariance {
    /// `covariance` over `keys` with block dimensions `dims`.
    pub fn new(
        keys_and_dims: &[(Key, usize)],
        covariance: DMatrix<f64>,
    ) -> Result<Self, EstimationError> {
        let layout = Layout::new(keys_and_dims);
        if covariance.nrows() != layout.dim || covariance.ncols() != layout.dim {
            return Err(EstimationError::DimensionMismatch {
                what: "joint covariance rows and columns against its keys",
                expected: layout.dim,
                found: covariance.nrows().max(covariance.ncols()),
            });
        }
        Ok(JointCovariance { layout, covariance })
    }
}

impl MarginalSource for JointCovariance {
    fn joint_covariance(&self, keys: &[Key]) -> Result<DMatrix<f64>, EstimationError> {
        self.layout.sub_matrix(&self.covariance, keys)
    }
}

/// Block layout of a vector of variables: key → (offset, dimension), in key order.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct Layout {
    blocks: BTreeMap<Key, (usize, usize)>,
    order: Vec<Key>,
    dim: usize,
}

impl Layout {
    /// Blocks in the order given.
    pub fn new(keys_and_dims: &[(Key, usize)]) -> Self {
        let mut l = Layout::default();
        for &(k, d) in keys_and_dims {
            l.blocks.insert(k, (l.dim, d));
            l.order.push(k);
            l.dim += d;
        }
        l
    }

    /// (offset, dimension) of `key`.
    pub fn block(&self, key: Key) -> Result<(usize, usize), EstimationError> {
        self.blocks
            .get(&key)
            .copied()
            .ok_or(EstimationError::MissingKey(key))
    }

    /// Total dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Keys in layout order.
    pub fn keys(&self) -> &[Key] {
        &self.order
    }

    /// Scalar indices of `keys`' blocks, concatenated.
    pub fn indices(&self, keys: &[Key]) -> Result<Vec<usize>, EstimationError> {
        let mut idx = Vec::new();
        for &k in keys {
            let (o, d) = self.block(k)?;
            idx.extend(o..o + d);
        }
        Ok(idx)
    }

    fn sub_matrix(&self, m: &DMatrix<f64>, keys: &[Key]) -> Result<DMatrix<f64>, EstimationError> {
        let idx = self.indices(keys)?;
        Ok(DMatrix::from_fn(idx.len(), idx.len(), |i, j| {
            m[(idx[i], idx[j])]
        }))
    }
}

/// A symmetric positive definite information matrix over keys, stored sparse (lower triangle).
#[derive(Clone, Debug)]
pub struct SparseInformation {
    layout: Layout,
    /// Lower-triangle entries (row ≥ col), summed, sorted by (col, row).
    lower: Vec<(usize, usize, f64)>,
}

impl SparseInformation {
    /// Accumulates `Σ AᵀA` of whitened linear factors over the variables of `layout`.
    ///
    /// Assembled by blocks: the factors' block pairs (a few per factor) are sorted, each block
    /// summed densely in factor order, and written out column by column already in the sorted
    /// (col, row) order, instead of sorting every scalar product (tens per factor).
    pub fn from_linear_factors(
        layout: Layout,
        factors: &[LinearFactor],
    ) -> Result<Self, EstimationError> {
        use rayon::prelude::*;
        // (column block offset, row block offset, factor, its row key, its column key), row
        // block at or below the column block: the lower triangle's blocks.
        let mut pairs: Vec<(usize, usize, u32, u8, u8)> = Vec::new();
        let mut offs: Vec<usize> = Vec::new();
        for (fi, f) in factors.iter().enumerate() {
            if f.keys.len() != f.jacobians.len() || f.keys.len() > usize::from(u8::MAX) {
                return Err(EstimationError::DimensionMismatch {
                    what: "linear factor keys against its Jacobian blocks",
                    expected: f.keys.len(),
                    found: f.jacobians.len(),
                });
            }
            offs.clear();
            for &k in &f.keys {
                let (o, d) = layout.block(k)?;
                let j = &f.jacobians[offs.len()];
                if j.ncols() != d {
                    return Err(EstimationError::DimensionMismatch {
                        what: "linear factor Jacobian columns against its variable",
                        expected: d,
                        found: j.ncols(),
                    });
                }
                offs.push(o);
            }
            for (a, &oa) in offs.iter().enumerate() {
                for (b, &ob) in offs.iter().enumerate() {
                    if oa >= ob {
                        pairs.push((ob, oa, fi as u32, a as u8, b as u8));
                    }
                }
            }
        }
        pairs.par_sort_unstable();
        // One group per column block; each written out independently.
        let mut groups: Vec<std::ops::Range<usize>> = Vec::new();
        let mut start = 0;
        for i in 1..=pairs.len() {
            if i == pairs.len() || pairs[i].0 != pairs[start].0 {
                groups.push(start..i);
                start = i;
            }
        }
        let columns: Vec<Vec<(usize, usize, f64)>> = groups
            .into_par_iter()
            .map(|g| {
                let group = &pairs[g];
                let col0 = group[0].0;
                let mut blocks: Vec<(usize, DMatrix<f64>)> = Vec::new();
                for &(_, row0, fi, a, b) in group {
                    let f = &factors[fi as usize];
                    let m = f.jacobians[usize::from(a)].transpose() * &f.jacobians[usize::from(b)];
                    match blocks.last_mut() {
                        Some((r, acc)) if *r == row0 => *acc += m,
                        _ => blocks.push((row0, m)),
                    }
                }
                let dc = blocks[0].1.ncols();
                let mut out = Vec::with_capacity(blocks.iter().map(|b| b.1.len()).sum());
                for j in 0..dc {
                    let c = col0 + j;
                    for (row0, m) in &blocks {
                        for i in 0..m.nrows() {
                            if row0 + i >= c {
                                out.push((row0 + i, c, m[(i, j)]));
                            }
                        }
                    }
                }
                out
            })
            .collect();
        Ok(SparseInformation {
            layout,
            lower: columns.concat(),
        })
    }

    /// Linearises every factor of `graph` at `values` (the MAP estimate) and accumulates the
    /// Gauss-Newton information `JᵀJ` over all variables of `values`.
    pub fn from_graph(graph: &Graph, values: &Values) -> Result<Self, EstimationError> {
        let dims: Vec<(Key, usize)> = values.iter().map(|(k, v)| (k, v.dim())).collect();
        let lin: Vec<LinearFactor> = graph
            .factors()
            .iter()
            .map(|f| f.linearize(values))
            .collect::<Result<_, _>>()?;
        Self::from_linear_factors(Layout::new(&dims), &lin)
    }

    /// The variable layout.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// Lower-triangle entries (row ≥ col), sorted by (col, row).
    pub fn lower_entries(&self) -> &[(usize, usize, f64)] {
        &self.lower
    }

    /// Factorises with `trailing` ordered last (after a fill-reducing order of the rest), keeping
    /// the factor's trailing block: what a smoother holds between updates.
    pub fn factor_with_trailing(
        &self,
        trailing: &[Key],
    ) -> Result<FactoredInformation, EstimationError> {
        let n = self.layout.dim;
        let tail = self.layout.indices(trailing)?;
        let mut is_tail = vec![false; n];
        for &i in &tail {
            is_tail[i] = true;
        }
        let rest: Vec<usize> = (0..n).filter(|&i| !is_tail[i]).collect();
        // Fill-reducing order of the leading part: AMD on its own sub-pattern.
        let mut rest_pos = vec![usize::MAX; n];
        for (p, &i) in rest.iter().enumerate() {
            rest_pos[i] = p;
        }
        let sub: Vec<Triplet<usize, usize, f64>> = self
            .lower
            .iter()
            .filter(|e| !is_tail[e.0] && !is_tail[e.1])
            .flat_map(|&(r, c, v)| {
                let (r, c) = (rest_pos[r], rest_pos[c]);
                [
                    Triplet {
                        row: r,
                        col: c,
                        val: v,
                    },
                    Triplet {
                        row: c,
                        col: r,
                        val: v,
                    },
                ]
            })
            .collect();
        let mut fwd: Vec<usize> = if rest.is_empty() {
            Vec::new()
        } else {
            let a = SparseColMat::<usize, f64>::try_new_from_triplets(rest.len(), rest.len(), &sub)
                .map_err(|e| EstimationError::LinearAlgebra {
                    stage: "sparse pattern",
                    detail: Some(format!("{e:?}")),
                })?;
            let sym = factorize_symbolic_cholesky(
                a.symbolic(),
                Side::Lower,
                SymmetricOrdering::Amd,
                CholeskySymbolicParams::default(),
            )
            .map_err(|e| EstimationError::LinearAlgebra {
                stage: "symbolic factorisation",
                detail: Some(format!("{e:?}")),
            })?;
            match sym.perm() {
                Some(p) => p.arrays().0.iter().map(|&i| rest[i]).collect(),
                None => rest.clone(),
            }
        };
        fwd.extend_from_slice(&tail);
        let mut inv = vec![0usize; n];
        for (p, &i) in fwd.iter().enumerate() {
            inv[i] = p;
        }
        let trips: Vec<Triplet<usize, usize, f64>> = self
            .lower
            .iter()
            .map(|&(r, c, v)| Triplet {
                row: r,
                col: c,
                val: v,
            })
            .collect();
        let a = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &trips).map_err(|e| {
            EstimationError::LinearAlgebra {
                stage: "sparse pattern",
                detail: Some(format!("{e:?}")),
            }
        })?;
        let perm = PermRef::new_checked(&fwd, &inv, n);
        let sym = factorize_symbolic_cholesky(
            a.symbolic(),
            Side::Lower,
            SymmetricOrdering::Custom(perm),
            CholeskySymbolicParams::default(),
        )
        .map_err(|e| EstimationError::LinearAlgebra {
            stage: "symbolic factorisation",
            detail: Some(format!("{e:?}")),
        })?;
        let mut values = vec![0.0; sym.len_val()];
        let par = Par::Seq;
        let mut mem =
            MemBuffer::new(sym.factorize_numeric_llt_scratch::<f64>(par, Default::default()));
        sym.factorize_numeric_llt(
            &mut values,
            a.as_ref(),
            Side::Lower,
            LltRegularization::default(),
            par,
            MemStack::new(&mut mem),
            Default::default(),
        )
        .map_err(|_| EstimationError::NotPositiveDefinite { near: None })?;
        let l_tail = trailing_block(&sym, &values, n - tail.len());
        let dims: Vec<(Key, usize)> = trailing
            .iter()
            .map(|&k| (k, self.layout.block(k).map(|b| b.1).unwrap_or(0)))
            .collect();
        Ok(FactoredInformation {
            trailing: Layout::new(&dims),
            l_tail,
        })
    }
}

/// Copies the lower-triangular trailing block `L[s.., s..]` out of a sparse Cholesky factor.
fn trailing_block(sym: &SymbolicCholesky<usize>, values: &[f64], s: usize) -> Mat<f64> {
    let n = sym.nrows();
    let m = n - s;
    let mut l = Mat::<f64>::zeros(m, m);
    match sym.raw() {
        SymbolicCholeskyRaw::Simplicial(ss) => {
            let (cp, ri) = (ss.col_ptr(), ss.row_idx());
            for j in s..n {
                for p in cp[j]..cp[j + 1] {
                    let i = ri[p];
                    if i >= s {
                        l[(i - s, j - s)] = values[p];
                    }
                }
            }
        }
        SymbolicCholeskyRaw::Supernodal(sn) => {
            let f = faer::sparse::linalg::cholesky::supernodal::SupernodalLltRef::new(sn, values);
            for k in 0..sn.n_supernodes() {
                let (b, e) = (sn.supernode_begin()[k], sn.supernode_end()[k]);
                if e <= s {
                    continue;
                }
                let node = f.supernode(k);
                let val = node.val();
                let pattern = node.pattern();
                let w = e - b;
                for c in 0..w {
                    let j = b + c;
                    if j < s {
                        continue;
                    }
                    for r in c..val.nrows() {
                        let i = if r < w { b + r } else { pattern[r - w] };
                        l[(i - s, j - s)] = val[(r, c)];
                    }
                }
            }
        }
    }
    l
}

impl MarginalSource for SparseInformation {
    /// Factorises with `keys` last and inverts the trailing block: exact, but the factorisation
    /// costs grow with the graph; use [`FactoredInformation`] to reuse one factorisation.
    fn joint_covariance(&self, keys: &[Key]) -> Result<DMatrix<f64>, EstimationError> {
        self.factor_with_trailing(keys)?.joint_covariance(keys)
    }
}

/// A sparse Cholesky factor of a belief's information with a chosen set of keys ordered last.
/// The marginal information of that set is `L_bb·L_bbᵀ` (its trailing block), so any joint
/// covariance within the set costs one dense inversion of that block, whatever the graph size.
#[derive(Clone, Debug)]
pub struct FactoredInformation {
    trailing: Layout,
    l_tail: Mat<f64>,
}

impl FactoredInformation {
    /// The keys ordered last.
    pub fn trailing_keys(&self) -> &[Key] {
        self.trailing.keys()
    }

    /// The marginal information of the trailing keys, `L_bb·L_bbᵀ`.
    pub fn trailing_information(&self) -> DMatrix<f64> {
        let l = &self.l_tail;
        let m = l.nrows();
        let lm = DMatrix::from_fn(m, m, |i, j| l[(i, j)]);
        &lm * lm.transpose()
    }
}

impl MarginalSource for FactoredInformation {
    /// Keys must be among the trailing keys. `Σ_SS = YᵀY` with `Y = L_bb⁻¹ E_S`: one forward
    /// substitution for the requested columns only.
    fn joint_covariance(&self, keys: &[Key]) -> Result<DMatrix<f64>, EstimationError> {
        let m = self.l_tail.nrows();
        let idx = self.trailing.indices(keys)?;
        let mut y = Mat::<f64>::zeros(m, idx.len());
        for (c, &i) in idx.iter().enumerate() {
            y[(i, c)] = 1.0;
        }
        let par = if m > 128 { Par::rayon(0) } else { Par::Seq };
        faer::linalg::triangular_solve::solve_lower_triangular_in_place(
            self.l_tail.as_ref(),
            y.as_mut(),
            par,
        );
        let mut out = Mat::<f64>::zeros(idx.len(), idx.len());
        faer::linalg::matmul::matmul(
            out.as_mut(),
            faer::Accum::Replace,
            y.transpose(),
            y.as_ref(),
            1.0,
            par,
        );
        let cov = DMatrix::from_fn(idx.len(), idx.len(), |i, j| {
            0.5 * (out[(i, j)] + out[(j, i)])
        });
        if cov.iter().any(|v| !v.is_finite()) {
            return Err(EstimationError::NonFinite {
                what: "marginal covariance",
                near: keys.first().copied(),
            });
        }
        Ok(cov)
    }
}

impl MarginalSource for crate::estimation::marginals::Marginals {
    /// GTSAM-style batch marginals: one factorisation with `keys` last per request.
    fn joint_covariance(&self, keys: &[Key]) -> Result<DMatrix<f64>, EstimationError> {
        crate::estimation::marginals::Marginals::joint_covariance(self, keys)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DVector;

    /// The block assembly against the plain sum of every scalar product `AᵀA`, over factors of
    /// one, two and three keys of mixed dimensions, repeated pairs included.
    #[test]
    fn block_assembly_equals_the_scalar_sum_of_products() {
        let keys: Vec<(Key, usize)> = (0..6)
            .map(|i| {
                if i % 2 == 0 {
                    (Key::pose(i), 4)
                } else {
                    (Key::landmark(i), 3)
                }
            })
            .collect();
        let layout = Layout::new(&keys);
        let mut seed = 7u64;
        let mut next = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
            ((seed >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let sets: [&[usize]; 6] = [&[0], &[0, 1], &[2, 1], &[1, 0], &[3, 4, 5], &[5, 2]];
        let factors: Vec<LinearFactor> = sets
            .iter()
            .map(|set| LinearFactor {
                keys: set.iter().map(|&i| keys[i].0).collect(),
                b: DVector::zeros(3),
                jacobians: set
                    .iter()
                    .map(|&i| DMatrix::from_fn(3, keys[i].1, |_, _| next()))
                    .collect(),
            })
            .collect();
        let n = layout.dim();
        let mut dense = DMatrix::<f64>::zeros(n, n);
        for f in &factors {
            let mut a = DMatrix::<f64>::zeros(3, n);
            for (k, j) in f.keys.iter().zip(&f.jacobians) {
                let (o, d) = layout.block(*k).unwrap();
                a.view_mut((0, o), (3, d)).copy_from(j);
            }
            dense += a.transpose() * a;
        }
        let info = SparseInformation::from_linear_factors(layout, &factors).unwrap();
        let entries = info.lower_entries();
        assert!(
            entries
                .windows(2)
                .all(|w| (w[0].1, w[0].0) < (w[1].1, w[1].0))
        );
        let mut rebuilt = DMatrix::<f64>::zeros(n, n);
        for &(r, c, v) in entries {
            assert!(r >= c);
            rebuilt[(r, c)] = v;
            rebuilt[(c, r)] = v;
        }
        assert!((rebuilt - dense).amax() < 1e-12);
    }

    #[test]
    fn a_jacobian_of_the_wrong_width_is_an_error_not_a_panic() {
        let k = Key::pose(0);
        let layout = Layout::new(&[(k, 4)]);
        let f = LinearFactor {
            keys: vec![k],
            b: DVector::zeros(3),
            jacobians: vec![DMatrix::zeros(3, 3)],
        };
        let e = SparseInformation::from_linear_factors(layout, &[f]).unwrap_err();
        assert!(
            matches!(
                e,
                EstimationError::DimensionMismatch {
                    expected: 4,
                    found: 3,
                    ..
                }
            ),
            "{e}"
        );
    }
}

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
    pub fn from_linear_factors(
        layout: Layout,
        factors: &[LinearFactor],
    ) -> Result<Self, EstimationError> {
        let mut t = Vec::new();
        for f in factors {
            let offs: Vec<(usize, usize)> = f
                .keys
                .iter()
                .map(|&k| layout.block(k))
                .collect::<Result<_, _>>()?;
            for (a, &(oa, da)) in offs.iter().enumerate() {
                for (b, &(ob, db)) in offs.iter().enumerate() {
                    let m = f.jacobians[a].transpose() * &f.jacobians[b];
                    for i in 0..da {
                        for j in 0..db {
                            let (r, c) = (oa + i, ob + j);
                            if r >= c {
                                t.push((r, c, m[(i, j)]));
                            }
                        }
                    }
                }
            }
        }
        Ok(Self::from_lower_triplets(layout, t))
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

    /// From lower-triangle triplets (row ≥ col; duplicates are summed, upper entries ignored).
    pub fn from_lower_triplets(layout: Layout, mut t: Vec<(usize, usize, f64)>) -> Self {
        t.retain(|e| e.0 >= e.1);
        t.sort_unstable_by_key(|e| (e.1, e.0));
        let mut lower: Vec<(usize, usize, f64)> = Vec::with_capacity(t.len());
        for (r, c, v) in t {
            match lower.last_mut() {
                Some(last) if last.0 == r && last.1 == c => last.2 += v,
                _ => lower.push((r, c, v)),
            }
        }
        SparseInformation { layout, lower }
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

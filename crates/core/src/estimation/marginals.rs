//! Marginal covariances from the factorisation (never the dense inverse of the whole system).
//!
//! For a set of wanted variables `B`, the variables are ordered with AMD on the rest and `B`
//! last (in the order asked), `H = L Lᵀ` is factored, and the marginal information of `B` is the
//! Schur complement `H_BB − H_BA H_AA⁻¹ H_AB = L_BB L_BBᵀ`, read off the trailing block of `L`.
//! Its covariance is `L_BB⁻ᵀ L_BB⁻¹`, a small dense triangular inverse. The cost is one sparse
//! factorisation per query set plus `O(dim(B)³)`, independent of how the rest of the graph is
//! shaped beyond its fill.

use std::collections::BTreeMap;

use nalgebra::DMatrix;

use super::error::EstimationError;
use super::factor::{Graph, LinearFactor};
use super::key::Key;
use super::linear::{
    BlockLayout, BlockPattern, FactorVariant, NormalEquations, ScalarOrdering, SparseCholesky,
    block_amd_order,
};
use super::solver::linearize_graph;
use super::values::Values;

/// A joint marginal over a set of variables, in the order they were asked for (each block in
/// its type's tangent order).
#[derive(Clone, Debug, PartialEq)]
pub struct JointMarginal {
    /// The variables, in block order.
    pub keys: Vec<Key>,
    /// First row/column of each variable's block.
    pub offsets: Vec<usize>,
    /// Marginal information `Λ_BB` (the Schur complement of the rest).
    pub information: DMatrix<f64>,
    /// Marginal covariance `Λ_BB⁻¹`.
    pub covariance: DMatrix<f64>,
}

impl JointMarginal {
    /// The `(i, j)` block of the covariance, by key.
    pub fn covariance_block(&self, i: Key, j: Key) -> Option<DMatrix<f64>> {
        let bi = self.keys.iter().position(|&k| k == i)?;
        let bj = self.keys.iter().position(|&k| k == j)?;
        let (ri, di) = (self.offsets[bi], self.offsets[bi + 1] - self.offsets[bi]);
        let (rj, dj) = (self.offsets[bj], self.offsets[bj + 1] - self.offsets[bj]);
        Some(self.covariance.view((ri, rj), (di, dj)).into_owned())
    }
}

/// Marginals of a graph linearised at a set of values (GTSAM's `Marginals`).
#[derive(Clone, Debug)]
pub struct Marginals {
    /// AMD order of the whole variable graph, computed once; each query moves its variables to
    /// the end of it (eliminating them last is what a constrained ordering does anyway).
    base_order: Vec<Key>,
    factor_keys: Vec<Vec<Key>>,
    linear: Vec<LinearFactor>,
    values: Values,
}

impl Marginals {
    /// Linearises `graph` at `values` (usually the optimum).
    pub fn new(graph: &Graph, values: &Values) -> Result<Self, EstimationError> {
        let linear = linearize_graph(graph, values, true)?;
        Self::from_linear_factors(linear, values)
    }

    /// From factors already linearised (by a smoother, or a planner adding predicted factors);
    /// `values` supplies the variables' dimensions.
    pub fn from_linear_factors(
        linear: Vec<LinearFactor>,
        values: &Values,
    ) -> Result<Self, EstimationError> {
        let factor_keys: Vec<Vec<Key>> = linear.iter().map(|f| f.keys.clone()).collect();
        let mut dims = BTreeMap::new();
        for ks in &factor_keys {
            for &k in ks {
                let v = values.variable(k).ok_or(EstimationError::MissingKey(k))?;
                dims.insert(k, v.dim());
            }
        }
        let keys: Vec<Key> = dims.keys().copied().collect();
        // Keep only the values the system covers (the layout needs their dimensions).
        let mut kept = Values::new();
        for &k in &keys {
            if let Some(v) = values.variable(k) {
                kept.insert_variable(k, v.clone());
            }
        }
        let base_order = block_amd_order(&keys, factor_keys.iter().map(|v| v.as_slice()), &[])?;
        Ok(Marginals {
            base_order,
            factor_keys,
            linear,
            values: kept,
        })
    }

    /// Marginal covariance of one variable, in its tangent order.
    pub fn covariance(&self, key: Key) -> Result<DMatrix<f64>, EstimationError> {
        Ok(self.joint(&[key])?.covariance)
    }

    /// Joint marginal covariance of `keys`, blocks in the order given.
    pub fn joint_covariance(&self, keys: &[Key]) -> Result<DMatrix<f64>, EstimationError> {
        Ok(self.joint(keys)?.covariance)
    }

    /// Joint marginal information (Schur complement) of `keys`, blocks in the order given: what
    /// a planner adds predicted factors to.
    pub fn joint_information(&self, keys: &[Key]) -> Result<DMatrix<f64>, EstimationError> {
        Ok(self.joint(keys)?.information)
    }

    /// Joint marginal information and covariance of `keys` from one factorisation.
    pub fn joint(&self, keys: &[Key]) -> Result<JointMarginal, EstimationError> {
        if keys.is_empty() {
            return Err(EstimationError::EmptyQuery);
        }
        let mut wanted = std::collections::BTreeSet::new();
        for &k in keys {
            if !self.values.contains(k) {
                return Err(EstimationError::MissingKey(k));
            }
            if !wanted.insert(k) {
                return Err(EstimationError::DuplicateKey {
                    key: k,
                    context: "a marginal query",
                });
            }
        }
        let mut order: Vec<Key> = self
            .base_order
            .iter()
            .copied()
            .filter(|k| !wanted.contains(k))
            .collect();
        order.extend_from_slice(keys);
        let layout = BlockLayout::new(&order, &self.values)?;
        let n_wanted = keys.len();
        let mut offsets = Vec::with_capacity(n_wanted + 1);
        let first_block = layout.n_blocks() - n_wanted;
        let first = layout.offset(first_block);
        for b in first_block..layout.n_blocks() {
            offsets.push(layout.offset(b) - first);
        }
        offsets.push(layout.dim() - first);
        let k = layout.dim() - first;
        let pattern = BlockPattern::new(layout, self.factor_keys.iter().map(|v| v.as_slice()))?;
        let ne = NormalEquations::assemble(&pattern, &self.linear)?;
        let mut chol = SparseCholesky::analyze_with(
            &pattern,
            ScalarOrdering::Identity,
            FactorVariant::Supernodal,
        )?;
        chol.factorize(&pattern, &ne.h, None)?;
        let l_bb = chol.trailing_factor(k)?;
        let information = &l_bb * l_bb.transpose();
        let near = keys.last().copied();
        let x = l_bb
            .solve_lower_triangular(&DMatrix::identity(k, k))
            .ok_or(EstimationError::NotPositiveDefinite { near })?;
        let covariance = x.transpose() * &x;
        if covariance.iter().any(|v| !v.is_finite()) {
            return Err(EstimationError::NotPositiveDefinite { near });
        }
        Ok(JointMarginal {
            keys: keys.to_vec(),
            offsets,
            information,
            covariance,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimation::{Point2, Point3, UavPose};
    use nalgebra::{DVector, Vector3};

    /// Deterministic pseudo-random numbers in [-0.5, 0.5).
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((self.0 >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        }
    }

    fn random_factor(keys: &[Key], values: &Values, rows: usize, rng: &mut Lcg) -> LinearFactor {
        LinearFactor {
            keys: keys.to_vec(),
            b: DVector::from_fn(rows, |_, _| rng.next()),
            jacobians: keys
                .iter()
                .map(|k| {
                    DMatrix::from_fn(rows, values.variable(*k).unwrap().dim(), |_, _| rng.next())
                })
                .collect(),
        }
    }

    /// A mixed problem: UAV poses on a chain, 3-D and 2-D landmarks, full-rank random factors.
    fn problem() -> (Vec<LinearFactor>, Values) {
        let mut v = Values::new();
        let mut rng = Lcg(7);
        for i in 0..12 {
            v.insert(
                Key::pose(i),
                UavPose::new(Vector3::new(i as f64, 0.0, 1.0), 0.0),
            );
        }
        for j in 0..4 {
            v.insert(Key::landmark(j), Point3::new(j as f64, 2.0, 0.0));
        }
        v.insert(Key::landmark(10), Point2::new(0.0, 0.0));
        let mut f = vec![random_factor(&[Key::pose(0)], &v, 4, &mut rng)];
        for i in 0..11 {
            f.push(random_factor(
                &[Key::pose(i), Key::pose(i + 1)],
                &v,
                4,
                &mut rng,
            ));
        }
        for j in 0..4u64 {
            for i in (j * 2..12).step_by(3) {
                f.push(random_factor(
                    &[Key::pose(i), Key::landmark(j)],
                    &v,
                    3,
                    &mut rng,
                ));
            }
        }
        f.push(random_factor(
            &[Key::landmark(10), Key::pose(5)],
            &v,
            2,
            &mut rng,
        ));
        f.push(random_factor(
            &[Key::landmark(10), Key::landmark(2)],
            &v,
            3,
            &mut rng,
        ));
        (f, v)
    }

    /// Dense information matrix in key order, and each key's offset.
    fn dense_information(
        f: &[LinearFactor],
        v: &Values,
    ) -> (DMatrix<f64>, BTreeMap<Key, (usize, usize)>) {
        let mut off = BTreeMap::new();
        let mut n = 0;
        for (k, x) in v.iter() {
            off.insert(k, (n, x.dim()));
            n += x.dim();
        }
        let mut h = DMatrix::zeros(n, n);
        for lf in f {
            let mut a = DMatrix::zeros(lf.b.len(), n);
            for (k, j) in lf.keys.iter().zip(&lf.jacobians) {
                a.view_mut((0, off[k].0), (j.nrows(), j.ncols()))
                    .copy_from(j);
            }
            h += a.transpose() * a;
        }
        (h, off)
    }

    fn dense_joint(
        h: &DMatrix<f64>,
        off: &BTreeMap<Key, (usize, usize)>,
        keys: &[Key],
    ) -> DMatrix<f64> {
        let cov = h.clone().try_inverse().unwrap();
        let idx: Vec<usize> = keys
            .iter()
            .flat_map(|k| off[k].0..off[k].0 + off[k].1)
            .collect();
        DMatrix::from_fn(idx.len(), idx.len(), |r, c| cov[(idx[r], idx[c])])
    }

    fn rel(a: &DMatrix<f64>, b: &DMatrix<f64>) -> f64 {
        (a - b).norm() / b.norm()
    }

    #[test]
    fn marginals_equal_the_dense_inverse() {
        let (f, v) = problem();
        let (h, off) = dense_information(&f, &v);
        let m = Marginals::from_linear_factors(f, &v).unwrap();
        for k in [
            Key::pose(0),
            Key::pose(7),
            Key::pose(11),
            Key::landmark(2),
            Key::landmark(10),
        ] {
            let got = m.covariance(k).unwrap();
            let want = dense_joint(&h, &off, &[k]);
            assert!(rel(&got, &want) < 1e-10, "{k}: {}", rel(&got, &want));
        }
        let keys = [
            Key::landmark(3),
            Key::pose(11),
            Key::landmark(10),
            Key::pose(2),
        ];
        let joint = m.joint(&keys).unwrap();
        let want = dense_joint(&h, &off, &keys);
        assert!(rel(&joint.covariance, &want) < 1e-10);
        assert!(rel(&joint.information, &want.clone().try_inverse().unwrap()) < 1e-9);
        assert_eq!(joint.offsets, vec![0, 3, 7, 9, 13]);
        let block = joint
            .covariance_block(Key::pose(11), Key::landmark(10))
            .unwrap();
        assert_eq!(block.shape(), (4, 2));
        assert!(
            rel(
                &block,
                &dense_joint(&h, &off, &[Key::pose(11), Key::landmark(10)])
                    .view((0, 4), (4, 2))
                    .into_owned()
            ) < 1e-10
        );
        assert!(rel(&m.joint_covariance(&keys).unwrap(), &want) < 1e-10);
        assert!(rel(&m.joint_information(&keys).unwrap(), &joint.information) < 1e-14);
    }

    #[test]
    fn trailing_block_agrees_between_simplicial_and_supernodal_factors() {
        let (f, v) = problem();
        let keys: Vec<Key> = v.keys().collect();
        let fk: Vec<&[Key]> = f.iter().map(|x| x.keys.as_slice()).collect();
        let want_last = [Key::pose(4), Key::landmark(1)];
        let order = block_amd_order(&keys, fk.iter().copied(), &want_last).unwrap();
        let layout = BlockLayout::new(&order, &v).unwrap();
        let pattern = BlockPattern::new(layout, fk.iter().copied()).unwrap();
        let ne = NormalEquations::assemble(&pattern, &f).unwrap();
        let mut blocks = Vec::new();
        for variant in [FactorVariant::Simplicial, FactorVariant::Supernodal] {
            let mut c =
                SparseCholesky::analyze_with(&pattern, ScalarOrdering::Identity, variant).unwrap();
            assert_eq!(c.is_supernodal(), variant == FactorVariant::Supernodal);
            c.factorize(&pattern, &ne.h, None).unwrap();
            blocks.push(c.trailing_factor(7).unwrap());
        }
        assert!(rel(&blocks[0], &blocks[1]) < 1e-12);
        let (h, off) = dense_information(&f, &v);
        let info = &blocks[0] * blocks[0].transpose();
        let want = dense_joint(&h, &off, &want_last).try_inverse().unwrap();
        assert!(rel(&info, &want) < 1e-9);
    }

    #[test]
    fn unconstrained_or_unknown_keys_are_errors_not_panics() {
        let (mut f, mut v) = problem();
        // A landmark whose only factor carries no information about it.
        let lost = Key::landmark(20);
        v.insert(lost, Point3::new(0.0, 0.0, 0.0));
        let mut rng = Lcg(3);
        let mut useless = random_factor(&[lost, Key::pose(3)], &v, 3, &mut rng);
        useless.jacobians[0].fill(0.0);
        f.push(useless);
        let m = Marginals::from_linear_factors(f, &v).unwrap();
        for asked in [lost, Key::pose(3)] {
            match m.covariance(asked) {
                Err(EstimationError::NotPositiveDefinite { near }) => assert_eq!(near, Some(lost)),
                other => panic!("expected NotPositiveDefinite, got {other:?}"),
            }
        }
        let (f, v) = problem();
        let m = Marginals::from_linear_factors(f, &v).unwrap();
        assert_eq!(
            m.covariance(Key::pose(99)).unwrap_err(),
            EstimationError::MissingKey(Key::pose(99))
        );
        assert!(m.joint(&[]).is_err());
        assert!(m.joint(&[Key::pose(1), Key::pose(1)]).is_err());
    }
}

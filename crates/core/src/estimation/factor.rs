//! The factor interface the solvers consume, noise models and robust kernels.

use std::fmt;

use nalgebra::{DMatrix, DVector};

use super::error::EstimationError;
use super::key::Key;
use super::values::Values;

/// A factor linearised at a point: whitened residual `b` and whitened Jacobians `A_k`, so that
/// the factor's cost near the point is `‖b + Σ_k A_k δ_k‖²` (δ_k in each key's tangent space).
#[derive(Clone, Debug, PartialEq)]
pub struct LinearFactor {
    /// Keys, in the factor's order.
    pub keys: Vec<Key>,
    /// Whitened (and robust-reweighted) residual.
    pub b: DVector<f64>,
    /// One `dim × dim(key)` block per key.
    pub jacobians: Vec<DMatrix<f64>>,
}

/// A nonlinear factor: a term `‖r(x)‖²_Σ` (or its robust version) of the negative log posterior.
pub trait Factor: Send + Sync + fmt::Debug {
    /// Keys of the variables this factor touches.
    fn keys(&self) -> &[Key];
    /// Residual dimension.
    fn dim(&self) -> usize;
    /// Linearise at `values`.
    fn linearize(&self, values: &Values) -> Result<LinearFactor, EstimationError>;
    /// This factor's chi2 contribution at `values`: `‖r‖²_Σ`, or `2ρ(‖r‖_Σ)` under a robust
    /// kernel (twice GTSAM's `error()`).
    fn chi2(&self, values: &Values) -> Result<f64, EstimationError>;
    /// [`Self::linearize`] and [`Self::chi2`] together; implementations evaluate the residual
    /// once (the online smoother needs both at every iterate).
    fn linearize_with_chi2(&self, values: &Values) -> Result<(LinearFactor, f64), EstimationError> {
        Ok((self.linearize(values)?, self.chi2(values)?))
    }
}

/// A residual function with analytic Jacobians, before whitening.
pub trait Residual: Send + Sync + fmt::Debug + 'static {
    /// Keys, in the order of the Jacobian blocks.
    fn keys(&self) -> &[Key];
    /// Residual dimension.
    fn dim(&self) -> usize;
    /// The unwhitened error `r(x)` and, when `jacobians` is given, `∂r/∂δ_k` for each key
    /// (the vector is cleared and filled with one `dim × dim(key)` matrix per key).
    fn evaluate(
        &self,
        values: &Values,
        jacobians: Option<&mut Vec<DMatrix<f64>>>,
    ) -> Result<DVector<f64>, EstimationError>;
}

/// Gaussian noise model, stored as the square-root information `R` (`RᵀR = Σ⁻¹`, upper
/// triangular), so whitening is `R·r`.
#[derive(Clone, Debug, PartialEq)]
pub struct NoiseModel {
    sqrt_information: DMatrix<f64>,
    /// The diagonal of `R` when `R` is diagonal (whitening is then a per-row scale).
    diagonal: Option<Vec<f64>>,
}

impl NoiseModel {
    /// Same sigma on every one of `dim` components.
    pub fn isotropic(dim: usize, sigma: f64) -> Result<Self, EstimationError> {
        Self::diagonal(&vec![sigma; dim])
    }

    /// Independent components with the given sigmas.
    pub fn diagonal(sigmas: &[f64]) -> Result<Self, EstimationError> {
        if let Some(s) = sigmas.iter().find(|s| !(s.is_finite() && **s > 0.0)) {
            return Err(EstimationError::InvalidParameter {
                name: "noise sigma",
                value: *s,
                requirement: "finite and > 0",
            });
        }
        let d = DVector::from_iterator(sigmas.len(), sigmas.iter().map(|s| 1.0 / s));
        Ok(Self::from_sqrt_information(DMatrix::from_diagonal(&d)))
    }

    /// From a full information matrix `Σ⁻¹` (symmetric positive definite).
    pub fn from_information(information: DMatrix<f64>) -> Result<Self, EstimationError> {
        if !information.is_square() || information.iter().any(|v| !v.is_finite()) {
            return Err(EstimationError::NotPositiveDefiniteInput {
                what: "information matrix",
            });
        }
        let chol = information
            .cholesky()
            .ok_or(EstimationError::NotPositiveDefiniteInput {
                what: "information matrix",
            })?;
        // Σ⁻¹ = L Lᵀ, so R = Lᵀ gives RᵀR = Σ⁻¹.
        Ok(Self::from_sqrt_information(chol.l().transpose()))
    }

    /// From an upper-triangular `R` (noticing when it is diagonal, the common case).
    fn from_sqrt_information(sqrt_information: DMatrix<f64>) -> Self {
        let n = sqrt_information.nrows();
        let is_diagonal = (0..n).all(|c| (0..n).all(|r| r == c || sqrt_information[(r, c)] == 0.0));
        NoiseModel {
            diagonal: is_diagonal.then(|| sqrt_information.diagonal().iter().copied().collect()),
            sqrt_information,
        }
    }

    /// From a full covariance matrix `Σ` (symmetric positive definite).
    pub fn from_covariance(covariance: DMatrix<f64>) -> Result<Self, EstimationError> {
        let inv = covariance
            .clone()
            .cholesky()
            .ok_or(EstimationError::NotPositiveDefiniteInput {
                what: "covariance matrix",
            })?
            .inverse();
        Self::from_information(inv)
    }

    /// Residual dimension.
    pub fn dim(&self) -> usize {
        self.sqrt_information.nrows()
    }

    /// The square-root information `R`.
    pub fn sqrt_information(&self) -> &DMatrix<f64> {
        &self.sqrt_information
    }

    /// `R · r`.
    pub fn whiten(&self, r: &DVector<f64>) -> DVector<f64> {
        &self.sqrt_information * r
    }

    /// `R · H` for a Jacobian block.
    pub fn whiten_matrix(&self, h: &DMatrix<f64>) -> DMatrix<f64> {
        &self.sqrt_information * h
    }

    /// `A ← R · A` in place for any `A` with `dim` rows (a residual or a Jacobian block), with
    /// no allocation: linearisation whitens every residual and Jacobian, so this is hot.
    pub fn whiten_in_place<C: nalgebra::Dim, S>(
        &self,
        a: &mut nalgebra::Matrix<f64, nalgebra::Dyn, C, S>,
    ) where
        S: nalgebra::StorageMut<f64, nalgebra::Dyn, C>,
    {
        if let Some(d) = &self.diagonal {
            for (mut row, &w) in a.row_iter_mut().zip(d) {
                row *= w;
            }
            return;
        }
        // R is upper triangular: row i of R·A reads rows i.. of A, so going down overwrites
        // only rows no later row needs.
        let r = &self.sqrt_information;
        let n = r.nrows();
        for c in 0..a.ncols() {
            for i in 0..n {
                let mut acc = 0.0;
                for j in i..n {
                    acc += r[(i, j)] * a[(j, c)];
                }
                a[(i, c)] = acc;
            }
        }
    }
}

/// An M-estimator applied to the whitened residual norm, as GTSAM's `noiseModel::mEstimator`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RobustKernel {
    /// Huber: quadratic inside `k`, linear outside.
    Huber {
        /// Threshold on the whitened residual norm.
        k: f64,
    },
    /// Cauchy: `ρ(x) = k²/2 · ln(1 + x²/k²)`.
    Cauchy {
        /// Scale on the whitened residual norm.
        k: f64,
    },
}

impl RobustKernel {
    /// The loss `ρ(x)` of a whitened residual norm `x` (GTSAM's `loss`; `ρ(x) = x²/2` near 0).
    pub fn loss(&self, x: f64) -> f64 {
        match *self {
            RobustKernel::Huber { k } => {
                let a = x.abs();
                if a <= k {
                    0.5 * x * x
                } else {
                    k * a - 0.5 * k * k
                }
            }
            RobustKernel::Cauchy { k } => 0.5 * k * k * (1.0 + x * x / (k * k)).ln(),
        }
    }

    /// The IRLS weight `w(x) = ρ'(x)/x`.
    pub fn weight(&self, x: f64) -> f64 {
        match *self {
            RobustKernel::Huber { k } => {
                let a = x.abs();
                if a <= k { 1.0 } else { k / a }
            }
            RobustKernel::Cauchy { k } => 1.0 / (1.0 + x * x / (k * k)),
        }
    }
}

/// A [`Residual`] with a Gaussian noise model and an optional robust kernel: the factor type
/// every measurement model is wrapped in.
#[derive(Clone, Debug)]
pub struct NoiseModelFactor<R: Residual> {
    /// The measurement model.
    pub residual: R,
    /// Its noise.
    pub noise: NoiseModel,
    /// Optional robust kernel on the whitened residual.
    pub robust: Option<RobustKernel>,
}

impl<R: Residual> NoiseModelFactor<R> {
    /// A Gaussian factor.
    pub fn new(residual: R, noise: NoiseModel) -> Result<Self, EstimationError> {
        if noise.dim() != residual.dim() {
            return Err(EstimationError::DimensionMismatch {
                what: "noise model's dimension against its residual's",
                expected: residual.dim(),
                found: noise.dim(),
            });
        }
        Ok(NoiseModelFactor {
            residual,
            noise,
            robust: None,
        })
    }

    /// The same factor under a robust kernel.
    pub fn with_robust(mut self, kernel: RobustKernel) -> Self {
        self.robust = Some(kernel);
        self
    }

    fn near(&self) -> Option<Key> {
        self.residual.keys().first().copied()
    }
}

impl<R: Residual> Factor for NoiseModelFactor<R> {
    fn keys(&self) -> &[Key] {
        self.residual.keys()
    }

    fn dim(&self) -> usize {
        self.residual.dim()
    }

    fn linearize(&self, values: &Values) -> Result<LinearFactor, EstimationError> {
        Ok(self.linearize_with_chi2(values)?.0)
    }

    fn linearize_with_chi2(&self, values: &Values) -> Result<(LinearFactor, f64), EstimationError> {
        let mut jacobians = Vec::with_capacity(self.residual.keys().len());
        let mut b = self.residual.evaluate(values, Some(&mut jacobians))?;
        self.noise.whiten_in_place(&mut b);
        let e = b.norm();
        let chi2 = match self.robust {
            Some(kernel) => 2.0 * kernel.loss(e),
            None => e * e,
        };
        for j in &mut jacobians {
            self.noise.whiten_in_place(j);
        }
        if let Some(kernel) = self.robust {
            // GTSAM's Robust::WhitenSystem: scale the whitened system by sqrt(w(‖b‖)).
            let s = kernel.weight(e).sqrt();
            b *= s;
            for j in &mut jacobians {
                *j *= s;
            }
        }
        if b.iter()
            .chain(jacobians.iter().flat_map(|j| j.iter()))
            .any(|v| !v.is_finite())
        {
            return Err(EstimationError::NonFinite {
                what: "factor linearisation",
                near: self.near(),
            });
        }
        if !chi2.is_finite() {
            return Err(EstimationError::NonFinite {
                what: "factor error",
                near: self.near(),
            });
        }
        Ok((
            LinearFactor {
                keys: self.residual.keys().to_vec(),
                b,
                jacobians,
            },
            chi2,
        ))
    }

    fn chi2(&self, values: &Values) -> Result<f64, EstimationError> {
        let mut r = self.residual.evaluate(values, None)?;
        self.noise.whiten_in_place(&mut r);
        let e = r.norm();
        let chi2 = match self.robust {
            Some(kernel) => 2.0 * kernel.loss(e),
            None => e * e,
        };
        if !chi2.is_finite() {
            return Err(EstimationError::NonFinite {
                what: "factor error",
                near: self.near(),
            });
        }
        Ok(chi2)
    }
}

/// A factor graph: an ordered list of factors.
#[derive(Debug, Default)]
pub struct Graph {
    factors: Vec<Box<dyn Factor>>,
}

impl Graph {
    /// An empty graph.
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends a factor.
    pub fn add(&mut self, factor: impl Factor + 'static) {
        self.factors.push(Box::new(factor));
    }

    /// Appends a boxed factor.
    pub fn add_boxed(&mut self, factor: Box<dyn Factor>) {
        self.factors.push(factor);
    }

    /// The factors, in insertion order.
    pub fn factors(&self) -> &[Box<dyn Factor>] {
        &self.factors
    }

    /// Number of factors.
    pub fn len(&self) -> usize {
        self.factors.len()
    }

    /// Whether the graph has no factors.
    pub fn is_empty(&self) -> bool {
        self.factors.is_empty()
    }

    /// Total chi2 `Σ‖r‖²_Σ` at `values` (twice GTSAM's `graph.error()`).
    pub fn chi2(&self, values: &Values) -> Result<f64, EstimationError> {
        self.factors.iter().map(|f| f.chi2(values)).sum()
    }

    /// A graph of these factors, in this order.
    pub fn from_factors(factors: Vec<Box<dyn Factor>>) -> Self {
        Graph { factors }
    }

    /// Moves the factors out (for handing a batch to an incremental smoother).
    pub fn into_factors(self) -> Vec<Box<dyn Factor>> {
        self.factors
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// In-place whitening is `R · A`, for diagonal and full (upper-triangular) `R`.
    #[test]
    fn whiten_in_place_is_the_product() {
        let info = DMatrix::from_row_slice(3, 3, &[4.0, 1.0, 0.5, 1.0, 3.0, -0.2, 0.5, -0.2, 2.0]);
        let models = [
            NoiseModel::diagonal(&[0.5, 2.0, 0.1]).unwrap(),
            NoiseModel::from_information(info).unwrap(),
        ];
        assert!(models[0].diagonal.is_some() && models[1].diagonal.is_none());
        let a = DMatrix::from_fn(3, 4, |r, c| (r as f64 + 1.0) * 0.7 - c as f64 * 1.3);
        let v = DVector::from_column_slice(&[0.3, -1.1, 2.5]);
        for m in &models {
            let mut a2 = a.clone();
            m.whiten_in_place(&mut a2);
            assert!((a2 - m.sqrt_information() * &a).amax() < 1e-14);
            let mut v2 = v.clone();
            m.whiten_in_place(&mut v2);
            assert!((v2 - m.whiten(&v)).amax() < 1e-14);
        }
    }
}

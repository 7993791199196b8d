//! GTSAM's `BetweenFactor<T>` over any pose group with closed-form chart Jacobians.

use nalgebra::{DMatrix, DVector, SMatrix, SVector};

use super::put_jacobian;
use crate::estimation::error::EstimationError;
use crate::estimation::factor::Residual;
use crate::estimation::geometry::{Group, Pose2, Pose3};
use crate::estimation::key::Key;
use crate::estimation::values::{Values, VariableType};

/// A group of tangent dimension `D` with the closed forms a between factor needs (GTSAM's
/// `traits<T>::Logmap`, `between` with its Jacobians, `localCoordinates` with its Jacobian).
pub trait BetweenGroup<const D: usize>: Group + VariableType {
    /// `Log(p)`.
    fn log(p: &Self) -> SVector<f64, D>;
    /// `self⁻¹ · other` and its Jacobians in `self` and in `other`.
    fn between_jacobians(&self, other: &Self) -> (Self, SMatrix<f64, D, D>, SMatrix<f64, D, D>);
    /// `Log(self⁻¹ · other)` and its Jacobian in `other`.
    fn local_jacobian_of(&self, other: &Self) -> (SVector<f64, D>, SMatrix<f64, D, D>);
}

impl BetweenGroup<3> for Pose2 {
    fn log(p: &Self) -> SVector<f64, 3> {
        Pose2::logmap(p)
    }
    fn between_jacobians(&self, other: &Self) -> (Self, SMatrix<f64, 3, 3>, SMatrix<f64, 3, 3>) {
        self.between_with_jacobians(other)
    }
    fn local_jacobian_of(&self, other: &Self) -> (SVector<f64, 3>, SMatrix<f64, 3, 3>) {
        self.local_with_jacobian(other)
    }
}

impl BetweenGroup<6> for Pose3 {
    fn log(p: &Self) -> SVector<f64, 6> {
        Pose3::logmap(p)
    }
    fn between_jacobians(&self, other: &Self) -> (Self, SMatrix<f64, 6, 6>, SMatrix<f64, 6, 6>) {
        self.between_with_jacobians(other)
    }
    fn local_jacobian_of(&self, other: &Self) -> (SVector<f64, 6>, SMatrix<f64, 6, 6>) {
        self.local_with_jacobian(other)
    }
}

/// `r = Log(z⁻¹ · x₁⁻¹ · x₂)` in `T`'s tangent order (GTSAM 4.3's `BetweenFactor<T>`), exact
/// Jacobians `H₁ = −J_r⁻¹(r)·Ad((x₁⁻¹x₂)⁻¹)`, `H₂ = J_r⁻¹(r)` (as GTSAM 4.3 computes them).
#[derive(Clone, Debug, PartialEq)]
pub struct Between<T: BetweenGroup<D>, const D: usize> {
    keys: [Key; 2],
    /// The measured relative pose `z = x₁⁻¹ x₂`.
    pub measured: T,
}

/// GTSAM's `BetweenFactor<Pose2>` (`[x, y, θ]`).
pub type BetweenPose2 = Between<Pose2, 3>;

/// GTSAM's `BetweenFactor<Pose3>` (`[rx, ry, rz, tx, ty, tz]`).
pub type BetweenPose3 = Between<Pose3, 6>;

impl<T: BetweenGroup<D>, const D: usize> Between<T, D> {
    /// A relative-pose measurement from `from` to `to`.
    pub fn new(from: Key, to: Key, measured: T) -> Self {
        Between {
            keys: [from, to],
            measured,
        }
    }
}

impl<T: BetweenGroup<D>, const D: usize> Residual for Between<T, D> {
    fn keys(&self) -> &[Key] {
        &self.keys
    }

    fn dim(&self) -> usize {
        D
    }

    fn evaluate(
        &self,
        values: &Values,
        jacobians: Option<&mut Vec<DMatrix<f64>>>,
    ) -> Result<DVector<f64>, EstimationError> {
        let x1: &T = values.get(self.keys[0])?;
        let x2: &T = values.get(self.keys[1])?;
        let Some(jac) = jacobians else {
            // chi2 evaluations (many per LM iteration) skip the Jacobian algebra.
            let e = T::log(&self.measured.between(&x1.between(x2)));
            return Ok(DVector::from_column_slice(e.as_slice()));
        };
        let (h, h1, _) = x1.between_jacobians(x2);
        let (e, jinv) = self.measured.local_jacobian_of(&h);
        put_jacobian(jac, 0, &(jinv * h1));
        put_jacobian(jac, 1, &jinv);
        jac.truncate(2);
        Ok(DVector::from_column_slice(e.as_slice()))
    }
}

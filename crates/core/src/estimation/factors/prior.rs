//! A prior on any variable type, as GTSAM's `PriorFactor<T>`.

use std::marker::PhantomData;

use nalgebra::{DMatrix, DVector};

use crate::estimation::error::EstimationError;
use crate::estimation::factor::Residual;
use crate::estimation::geometry::LocalJacobian;
use crate::estimation::key::Key;
use crate::estimation::values::{Values, VariableType};

/// `r(x) = prior ⊖ x = Local(prior, x)` in `T`'s chart (GTSAM's `PriorFactor` error, which GTSAM
/// writes as `−Local(x, prior)`: the same vector for every group chart used here).
///
/// The Jacobian is the exact derivative of that chart expression (`J_r⁻¹` of the error for the
/// pose types, the identity for points and the UAV pose), as GTSAM 4.3 computes it (checked
/// against the wheel's `PriorFactorPose2.linearize`).
#[derive(Clone, Debug, PartialEq)]
pub struct PriorFactor<T: VariableType + LocalJacobian> {
    keys: [Key; 1],
    /// The prior mean.
    pub prior: T,
    _t: PhantomData<T>,
}

impl<T: VariableType + LocalJacobian> PriorFactor<T> {
    /// A prior on `key` at `prior`.
    pub fn new(key: Key, prior: T) -> Self {
        PriorFactor {
            keys: [key],
            prior,
            _t: PhantomData,
        }
    }

    /// The constrained key.
    pub fn key(&self) -> Key {
        self.keys[0]
    }
}

impl<T: VariableType + LocalJacobian> Residual for PriorFactor<T> {
    fn keys(&self) -> &[Key] {
        &self.keys
    }

    fn dim(&self) -> usize {
        T::DIM
    }

    fn evaluate(
        &self,
        values: &Values,
        jacobians: Option<&mut Vec<DMatrix<f64>>>,
    ) -> Result<DVector<f64>, EstimationError> {
        let x: &T = values.get(self.keys[0])?;
        if let Some(jac) = jacobians {
            jac.clear();
            jac.push(self.prior.local_jacobian(x));
        }
        Ok(self.prior.local(x))
    }
}

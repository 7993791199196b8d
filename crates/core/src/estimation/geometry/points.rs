//! Points: vector spaces as manifolds.

use nalgebra::{DMatrix, DVector, Vector2, Vector3};

use super::{Group, LocalJacobian};
use crate::estimation::manifold::Manifold;

/// A 2-D point (a planar landmark), tangent `[dx, dy]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Point2(pub Vector2<f64>);

/// A 3-D point (a landmark in the world frame), tangent `[dx, dy, dz]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Point3(pub Vector3<f64>);

impl Point2 {
    /// The point (x, y).
    pub fn new(x: f64, y: f64) -> Self {
        Point2(Vector2::new(x, y))
    }
}

impl Point3 {
    /// The point (x, y, z).
    pub fn new(x: f64, y: f64, z: f64) -> Self {
        Point3(Vector3::new(x, y, z))
    }
}

impl Manifold for Point2 {
    const DIM: usize = 2;
    fn retract(&self, d: &[f64]) -> Self {
        Point2(self.0 + Vector2::new(d[0], d[1]))
    }
    fn local(&self, other: &Self) -> DVector<f64> {
        DVector::from_column_slice((other.0 - self.0).as_slice())
    }
}

impl Manifold for Point3 {
    const DIM: usize = 3;
    fn retract(&self, d: &[f64]) -> Self {
        Point3(self.0 + Vector3::new(d[0], d[1], d[2]))
    }
    fn local(&self, other: &Self) -> DVector<f64> {
        DVector::from_column_slice((other.0 - self.0).as_slice())
    }
}

impl LocalJacobian for Point2 {
    fn local_jacobian(&self, _other: &Self) -> DMatrix<f64> {
        DMatrix::identity(2, 2)
    }
}

impl LocalJacobian for Point3 {
    fn local_jacobian(&self, _other: &Self) -> DMatrix<f64> {
        DMatrix::identity(3, 3)
    }
}

impl Group for Point2 {
    fn identity() -> Self {
        Point2(Vector2::zeros())
    }
    fn compose(&self, other: &Self) -> Self {
        Point2(self.0 + other.0)
    }
    fn inverse(&self) -> Self {
        Point2(-self.0)
    }
}

impl Group for Point3 {
    fn identity() -> Self {
        Point3(Vector3::zeros())
    }
    fn compose(&self, other: &Self) -> Self {
        Point3(self.0 + other.0)
    }
    fn inverse(&self) -> Self {
        Point3(-self.0)
    }
}

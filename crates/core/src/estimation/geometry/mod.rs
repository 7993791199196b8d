//! Variable types: Pose2, Point2, Pose3 (SE(3)), the UAV keyframe pose, Point3.
//!
//! Tangent orders (GTSAM's where GTSAM has the type, right perturbation `x ⊕ ξ = x · Exp(ξ)`):
//! - `Pose2`: `[x, y, θ]`, GTSAM 4.3's Pose2 chart, the exponential map.
//! - `Pose3`: `[rx, ry, rz, tx, ty, tz]`, rotation first, true SE(3) Exp/Log.
//! - `UavPose`: `[dx, dy, dz, dψ]`, position increment in the world frame, yaw added and wrapped;
//!   roll and pitch are carried along unchanged (known from gravity).
//! - `Point2`, `Point3`: plain vector addition.

mod camera;
mod points;
mod pose2;
mod pose3;
pub mod so3;
mod uav;
mod unit3;

use nalgebra::DMatrix;

use super::manifold::Manifold;

pub use camera::CameraExtrinsic;
pub use points::{Point2, Point3};
pub use pose2::Pose2;
pub use pose3::{Pose3, Rot3};
pub use uav::{UavDelta, UavPose};
pub use unit3::Unit3;

/// Wraps an angle to (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::PI;
    let mut r = a.rem_euclid(2.0 * PI);
    if r > PI {
        r -= 2.0 * PI;
    }
    r
}

/// The derivative of a manifold's chart, which a prior factor needs for its Jacobian.
pub trait LocalJacobian: Manifold {
    /// `∂ self.local(other ⊕ δ) / ∂δ` at `δ = 0`, a `DIM × DIM` matrix.
    fn local_jacobian(&self, other: &Self) -> DMatrix<f64>;
}

/// A manifold that is also a group (all but [`UavPose`], whose roll and pitch are not part of
/// the estimate): identity, composition, inverse and `between(a, b) = a⁻¹ · b`.
pub trait Group: Manifold {
    /// The identity element.
    fn identity() -> Self;
    /// `self · other`.
    fn compose(&self, other: &Self) -> Self;
    /// `self⁻¹`.
    fn inverse(&self) -> Self;
    /// `self⁻¹ · other`.
    fn between(&self, other: &Self) -> Self {
        self.inverse().compose(other)
    }
}

#[cfg(test)]
mod tests;

//! Variable types: Pose2, Point2, Pose3 (SE(3)), the UAV keyframe pose, Point3.
//!
//! Tangent orders (GTSAM's where GTSAM has the type, right perturbation `x ⊕ ξ = x · Exp(ξ)`):
//! - `Pose2`: `[x, y, θ]`, GTSAM's Pose2 Expmap/Logmap chart.
//! - `Pose3`: `[rx, ry, rz, tx, ty, tz]`, rotation first, true SE(3) Exp/Log.
//! - `UavPose`: `[dx, dy, dz, dψ]`, position increment in the world frame, yaw added and wrapped;
//!   roll and pitch are carried along unchanged (known from gravity).
//! - `Point2`, `Point3`: plain vector addition.

mod points;
mod pose2;
mod pose3;
mod uav;

pub use points::{Point2, Point3};
pub use pose2::Pose2;
pub use pose3::{Pose3, Rot3};
pub use uav::UavPose;

/// Wraps an angle to (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::PI;
    let mut r = a.rem_euclid(2.0 * PI);
    if r > PI {
        r -= 2.0 * PI;
    }
    r
}

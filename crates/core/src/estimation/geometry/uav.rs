//! The UAV keyframe pose of docs/design.md §2: position and yaw estimated, roll and pitch known.

use nalgebra::{DMatrix, DVector, Matrix3, Rotation3, Vector3};

use super::{LocalJacobian, wrap_angle};
use crate::estimation::manifold::Manifold;

/// Keyframe pose `x_i`: world-frame (ENU) position, yaw about world up; roll and pitch are taken
/// from the odometry's attitude and are not estimated. Tangent `[dx, dy, dz, dψ]` (world frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UavPose {
    /// Body origin in the world frame, metres.
    pub p_world: Vector3<f64>,
    /// Heading: rotation about world z, radians, in (−π, π].
    pub yaw_rad: f64,
    /// Known roll, radians.
    pub roll_rad: f64,
    /// Known pitch, radians.
    pub pitch_rad: f64,
}

/// Relative motion between two keyframes as the odometry factor measures it: the position change
/// expressed in the heading (yaw-only) frame of the first pose, and the yaw change.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UavDelta {
    /// `Rz(ψ₁)ᵀ (p₂ − p₁)`, metres: x along the first pose's heading, y to its left, z up.
    pub dp_heading_m: Vector3<f64>,
    /// `wrap(ψ₂ − ψ₁)`, radians, in (−π, π].
    pub dyaw_rad: f64,
}

impl UavDelta {
    /// A relative motion from its heading-frame translation and yaw change (wrapped).
    pub fn new(dp_heading_m: Vector3<f64>, dyaw_rad: f64) -> Self {
        UavDelta {
            dp_heading_m,
            dyaw_rad: wrap_angle(dyaw_rad),
        }
    }
}

/// Rotation about z by `yaw_rad`, as a matrix.
pub(crate) fn rz(yaw_rad: f64) -> Matrix3<f64> {
    let (s, c) = yaw_rad.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

impl UavPose {
    /// A level pose at `p_world` with heading `yaw_rad`.
    pub fn new(p_world: Vector3<f64>, yaw_rad: f64) -> Self {
        UavPose {
            p_world,
            yaw_rad: wrap_angle(yaw_rad),
            roll_rad: 0.0,
            pitch_rad: 0.0,
        }
    }

    /// The same pose with the given known roll and pitch.
    pub fn with_attitude(mut self, roll_rad: f64, pitch_rad: f64) -> Self {
        self.roll_rad = roll_rad;
        self.pitch_rad = pitch_rad;
        self
    }

    /// Body-to-world rotation `R_world_body = Rz(ψ)·Ry(θ)·Rx(φ)`.
    pub fn r_world_body(&self) -> Rotation3<f64> {
        Rotation3::from_euler_angles(self.roll_rad, self.pitch_rad, self.yaw_rad)
    }

    /// The tilt part `Ry(θ)·Rx(φ)` of `R_world_body` (heading frame → body frame axes).
    pub fn r_heading_body(&self) -> Rotation3<f64> {
        Rotation3::from_euler_angles(self.roll_rad, self.pitch_rad, 0.0)
    }

    /// The relative motion from `self` to `other` (what an odometry factor measures).
    pub fn between(&self, other: &UavPose) -> UavDelta {
        UavDelta {
            dp_heading_m: rz(self.yaw_rad).transpose() * (other.p_world - self.p_world),
            dyaw_rad: wrap_angle(other.yaw_rad - self.yaw_rad),
        }
    }

    /// The pose reached by moving `delta` from `self`: `p + Rz(ψ)·Δp`, `wrap(ψ + Δψ)`. Roll and
    /// pitch are carried over from `self`; set the new pose's own with [`UavPose::with_attitude`].
    pub fn compose(&self, delta: &UavDelta) -> UavPose {
        UavPose {
            p_world: self.p_world + rz(self.yaw_rad) * delta.dp_heading_m,
            yaw_rad: wrap_angle(self.yaw_rad + delta.dyaw_rad),
            roll_rad: self.roll_rad,
            pitch_rad: self.pitch_rad,
        }
    }
}

impl Manifold for UavPose {
    const DIM: usize = 4;
    fn retract(&self, d: &[f64]) -> Self {
        UavPose {
            p_world: self.p_world + Vector3::new(d[0], d[1], d[2]),
            yaw_rad: wrap_angle(self.yaw_rad + d[3]),
            roll_rad: self.roll_rad,
            pitch_rad: self.pitch_rad,
        }
    }
    fn local(&self, other: &Self) -> DVector<f64> {
        let dp = other.p_world - self.p_world;
        DVector::from_column_slice(&[dp.x, dp.y, dp.z, wrap_angle(other.yaw_rad - self.yaw_rad)])
    }
}

impl LocalJacobian for UavPose {
    fn local_jacobian(&self, _other: &Self) -> DMatrix<f64> {
        // The chart is a translation in (p, ψ): its derivative is the identity (away from the
        // yaw wrap, where it is not differentiable at all).
        DMatrix::identity(4, 4)
    }
}

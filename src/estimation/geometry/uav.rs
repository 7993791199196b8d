//! The UAV keyframe pose of DESIGN §2: position and yaw estimated, roll and pitch known.

use nalgebra::{DVector, Rotation3, Vector3};

use super::wrap_angle;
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

    /// Body-to-world rotation `R_world_body = Rz(ψ)·Ry(θ)·Rx(φ)`.
    pub fn r_world_body(&self) -> Rotation3<f64> {
        Rotation3::from_euler_angles(self.roll_rad, self.pitch_rad, self.yaw_rad)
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

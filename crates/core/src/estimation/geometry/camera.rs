//! The camera's mounting on the vehicle body.

use nalgebra::Vector3;

use super::Rot3;

/// Where the camera sits on the body (both frames x forward, y left, z up): `r_body_cam` rotates
/// camera axes into body axes, `t_body_cam` is the camera centre in the body frame, metres.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraExtrinsic {
    /// Rotation camera → body.
    pub r_body_cam: Rot3,
    /// Camera centre in the body frame, metres.
    pub t_body_cam: Vector3<f64>,
}

impl CameraExtrinsic {
    /// A camera at the body origin looking along the body's x axis.
    pub fn identity() -> Self {
        CameraExtrinsic {
            r_body_cam: Rot3::identity(),
            t_body_cam: Vector3::zeros(),
        }
    }

    /// A camera at `t_body_cam` looking forward and tilted down by `pitch_down_rad` (a rotation
    /// about the body y axis; positive tilts the optical axis towards the ground).
    pub fn forward_pitched_down(t_body_cam: Vector3<f64>, pitch_down_rad: f64) -> Self {
        // In FLU a positive rotation about y turns x (forward) towards −z (down).
        CameraExtrinsic {
            r_body_cam: Rot3::from_euler_angles(0.0, pitch_down_rad, 0.0),
            t_body_cam,
        }
    }

    /// A landmark's position in the camera frame, given the body pose in the world.
    pub fn to_camera(
        &self,
        r_world_body: &Rot3,
        p_world_body: &Vector3<f64>,
        l_world: &Vector3<f64>,
    ) -> Vector3<f64> {
        self.r_body_cam.inverse()
            * (r_world_body.inverse() * (l_world - p_world_body) - self.t_body_cam)
    }
}

//! The forward camera plus range sensor: mount, field of view and detection range.

use nalgebra::{Matrix3, Rotation3, Vector3};

use super::{PerceptionError, check};
use crate::estimation::UavPose;
use crate::estimation::geometry::CameraExtrinsic;

/// Where the camera sits on the body (FLU): translation and the rotation body → camera, made of a
/// yaw offset (about body z, positive left) then a downward tilt (about body y).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraMount {
    /// Camera origin in the body frame, metres.
    pub t_body_cam_m: [f64; 3],
    /// Optical axis yaw relative to body x, radians (positive left).
    pub yaw_rad: f64,
    /// Optical axis tilt below the body's horizontal, radians (positive down).
    pub tilt_down_rad: f64,
}

impl Default for CameraMount {
    /// Forward-looking, at the body origin.
    fn default() -> Self {
        CameraMount {
            t_body_cam_m: [0.0; 3],
            yaw_rad: 0.0,
            tilt_down_rad: 0.0,
        }
    }
}

impl CameraMount {
    /// `R_body_cam` (camera axes x forward along the optical axis, y left, z up).
    pub fn r_body_cam(&self) -> Rotation3<f64> {
        Rotation3::from_axis_angle(&Vector3::z_axis(), self.yaw_rad)
            * Rotation3::from_axis_angle(&Vector3::y_axis(), self.tilt_down_rad)
    }

    /// Camera origin in the body frame.
    pub fn t_body_cam(&self) -> Vector3<f64> {
        Vector3::from(self.t_body_cam_m)
    }

    /// The estimation layer's extrinsic for the observation factor.
    pub fn extrinsic(&self) -> CameraExtrinsic {
        CameraExtrinsic {
            r_body_cam: self.r_body_cam(),
            t_body_cam: self.t_body_cam(),
        }
    }
}

/// A camera-frame measurement of a landmark: range, azimuth (positive left), elevation (positive up).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraMeasurement {
    /// Distance from the camera, metres.
    pub range_m: f64,
    /// `atan2(y, x)` in the camera frame, radians.
    pub azimuth_rad: f64,
    /// `atan2(z, hypot(x, y))` in the camera frame, radians.
    pub elevation_rad: f64,
}

/// A camera placed in the world: `q_cam = R_cam_world·(l − t_world_cam)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraFrame {
    /// Rotation world → camera.
    pub r_cam_world: Matrix3<f64>,
    /// Camera centre in the world, metres.
    pub t_world_cam: Vector3<f64>,
}

impl CameraFrame {
    /// A world point in the camera frame.
    pub fn to_camera(&self, l_world: &Vector3<f64>) -> Vector3<f64> {
        self.r_cam_world * (l_world - self.t_world_cam)
    }
}

/// The camera model used to decide conditions 1 and 2 of docs/design.md §3 (in view, in range).
/// Defaults (docs/design.md §5): forward, ±45° horizontal, no vertical limit, 60 m.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Camera {
    /// Half the horizontal field of view, degrees, in (0, 180].
    pub half_fov_horizontal_deg: f64,
    /// Half the vertical field of view, degrees, in (0, 90] (90 = no vertical limit).
    pub half_fov_vertical_deg: f64,
    /// Largest range at which a landmark is detected, metres.
    pub max_range_m: f64,
    /// Mounting on the body.
    pub mount: CameraMount,
}

impl Default for Camera {
    fn default() -> Self {
        Camera {
            half_fov_horizontal_deg: 45.0,
            half_fov_vertical_deg: 90.0,
            max_range_m: 60.0,
            mount: CameraMount::default(),
        }
    }
}

impl Camera {
    /// Checks every field; the error names the field and the value.
    pub fn validate(&self) -> Result<(), PerceptionError> {
        let h = self.half_fov_horizontal_deg;
        check(
            "camera.half_fov_horizontal_deg",
            h,
            h > 0.0 && h <= 180.0,
            "must be in (0, 180]",
        )?;
        let v = self.half_fov_vertical_deg;
        check(
            "camera.half_fov_vertical_deg",
            v,
            v > 0.0 && v <= 90.0,
            "must be in (0, 90]",
        )?;
        check(
            "camera.max_range_m",
            self.max_range_m,
            self.max_range_m > 0.0,
            "must be > 0",
        )?;
        for (i, t) in self.mount.t_body_cam_m.iter().enumerate() {
            let f = [
                "camera.mount.t_body_cam_m[0]",
                "camera.mount.t_body_cam_m[1]",
                "camera.mount.t_body_cam_m[2]",
            ][i];
            check(f, *t, true, "must be finite")?;
        }
        check(
            "camera.mount.yaw_rad",
            self.mount.yaw_rad,
            true,
            "must be finite",
        )?;
        check(
            "camera.mount.tilt_down_rad",
            self.mount.tilt_down_rad,
            true,
            "must be finite",
        )
    }

    /// `R_world_cam` at `pose` and the camera origin in the world frame.
    pub fn world_from_camera(&self, pose: &UavPose) -> (Matrix3<f64>, Vector3<f64>) {
        let r_wb = pose.r_world_body();
        let r_wc = (r_wb * self.mount.r_body_cam()).into_inner();
        (r_wc, pose.p_world + r_wb * self.mount.t_body_cam())
    }

    /// The camera's placement in the world at `pose` (compute once, test many landmarks).
    pub fn frame(&self, pose: &UavPose) -> CameraFrame {
        let (r_wc, t_wc) = self.world_from_camera(pose);
        CameraFrame {
            r_cam_world: r_wc.transpose(),
            t_world_cam: t_wc,
        }
    }

    /// [`Self::frame`] with the mount's rotation and translation given (computed once for many
    /// poses); the same numbers.
    pub fn frame_with(
        pose: &UavPose,
        r_body_cam: &Rotation3<f64>,
        t_body_cam: &Vector3<f64>,
    ) -> CameraFrame {
        let r_wb = pose.r_world_body();
        let r_wc = (r_wb * r_body_cam).into_inner();
        CameraFrame {
            r_cam_world: r_wc.transpose(),
            t_world_cam: pose.p_world + r_wb * t_body_cam,
        }
    }

    /// The landmark at `l_world` in the camera frame at `pose`.
    pub fn point_in_camera(&self, pose: &UavPose, l_world: &Vector3<f64>) -> Vector3<f64> {
        let (r_wc, t_wc) = self.world_from_camera(pose);
        r_wc.transpose() * (l_world - t_wc)
    }

    /// The (range, azimuth, elevation) of a camera-frame point.
    pub fn measure(q_cam: &Vector3<f64>) -> CameraMeasurement {
        CameraMeasurement {
            range_m: q_cam.norm(),
            azimuth_rad: q_cam.y.atan2(q_cam.x),
            elevation_rad: q_cam.z.atan2(q_cam.x.hypot(q_cam.y)),
        }
    }

    /// Whether a camera-frame measurement lies inside the field of view (both half-angles, edges
    /// included). A point behind the camera has |azimuth| > 90° and fails any FOV below 180°.
    pub fn in_view(&self, m: &CameraMeasurement) -> bool {
        m.azimuth_rad.abs() <= self.half_fov_horizontal_deg.to_radians()
            && m.elevation_rad.abs() <= self.half_fov_vertical_deg.to_radians()
    }

    /// The field of view with its cosines precomputed, for [`ViewTest::in_view`].
    pub fn view_test(&self) -> ViewTest {
        let h = self.half_fov_horizontal_deg.to_radians();
        let v = self.half_fov_vertical_deg.to_radians();
        ViewTest {
            cos_half_h: h.cos(),
            cos_half_v: v.cos(),
        }
    }

    /// Whether a measurement is within detection range (edge included).
    pub fn in_range(&self, m: &CameraMeasurement) -> bool {
        m.range_m <= self.max_range_m
    }
}

/// [`Camera::in_view`] on a camera-frame point without trigonometry: `|az| ≤ h ⟺ cos az ≥ cos h`
/// for az ∈ [−π, π] and h ∈ (0, π] (so a half-FOV of 90° or more needs no special case), and
/// `|el| ≤ v ⟺ cos el ≥ cos v` for el, v ∈ [0, π/2], with `cos az = x / hypot(x, y)` and
/// `cos el = hypot(x, y) / ‖q‖`. Within a rounding band of an edge, and for degenerate points,
/// it measures the angles and asks [`Camera::in_view`], so the answer is always that one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ViewTest {
    cos_half_h: f64,
    cos_half_v: f64,
}

/// Below this squared length the cosines are not formed (the squares could underflow).
const TINY_SQUARED: f64 = 1e-280;

impl ViewTest {
    /// Whether the camera-frame point `q_cam` is inside `camera`'s field of view (edges included).
    #[inline]
    pub fn in_view(&self, camera: &Camera, q_cam: &Vector3<f64>) -> bool {
        let rho2 = q_cam.x * q_cam.x + q_cam.y * q_cam.y;
        let n2 = rho2 + q_cam.z * q_cam.z;
        if rho2 >= TINY_SQUARED {
            let (rho, norm) = (rho2.sqrt(), n2.sqrt());
            // "≥" at an edge is decided by the exact path: the band excludes equality.
            let h = super::reid::decided(q_cam.x - self.cos_half_h * rho, rho);
            let v = super::reid::decided(rho - self.cos_half_v * norm, norm);
            match (h, v) {
                (Some(false), _) | (_, Some(false)) => return false,
                (Some(true), Some(true)) => return true,
                _ => {}
            }
        }
        camera.in_view(&Camera::measure(q_cam))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mount_rotates_the_optical_axis() {
        let cam = Camera {
            mount: CameraMount {
                yaw_rad: std::f64::consts::FRAC_PI_2,
                ..Default::default()
            },
            ..Default::default()
        };
        let pose = UavPose::new(Vector3::zeros(), 0.0);
        // Body-left is the camera's forward.
        let q = cam.point_in_camera(&pose, &Vector3::new(0.0, 5.0, 0.0));
        assert!((q - Vector3::new(5.0, 0.0, 0.0)).norm() < 1e-12);
        let down = Camera {
            mount: CameraMount {
                tilt_down_rad: 0.3,
                ..Default::default()
            },
            ..Default::default()
        };
        let q = down.point_in_camera(
            &pose,
            &Vector3::new(10.0 * 0.3f64.cos(), 0.0, -10.0 * 0.3f64.sin()),
        );
        assert!((q - Vector3::new(10.0, 0.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn frame_with_a_given_mount_is_the_same_frame() {
        let cam = Camera {
            mount: CameraMount {
                t_body_cam_m: [0.2, -0.1, 0.05],
                yaw_rad: 0.3,
                tilt_down_rad: 0.2,
            },
            ..Default::default()
        };
        let mut pose = UavPose::new(Vector3::new(3.0, -2.0, 10.0), 1.1);
        pose.roll_rad = 0.04;
        pose.pitch_rad = -0.02;
        let given = Camera::frame_with(&pose, &cam.mount.r_body_cam(), &cam.mount.t_body_cam());
        assert_eq!(given, cam.frame(&pose));
    }

    #[test]
    fn validation_names_the_field() {
        let bad = Camera {
            max_range_m: -1.0,
            ..Default::default()
        };
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains("camera.max_range_m") && e.contains("-1"), "{e}");
    }
}

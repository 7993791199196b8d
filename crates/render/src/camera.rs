//! The pinhole camera: intrinsics in pixels and the camera's pose in the world.
//!
//! Camera frame: x forward along the optical axis, y left, z up (as sightline's camera model).
//! Image: u right, v down, continuous; pixel `(i, j)` covers `[i, i+1) × [j, j+1)`, so its centre
//! is `(i + 0.5, j + 0.5)` and a centred principal point is `(width/2, height/2)`.

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::{RenderError, check};

/// Largest image side accepted, pixels (bounds the frame buffers).
pub const MAX_SIDE_PX: u32 = 16_384;

/// Pinhole intrinsics: `u = cx − fx·q.y/q.x`, `v = cy − fy·q.z/q.x` for a camera-frame point `q`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Image width, pixels.
    pub width_px: u32,
    /// Image height, pixels.
    pub height_px: u32,
    /// Horizontal focal length, pixels.
    pub fx_px: f64,
    /// Vertical focal length, pixels.
    pub fy_px: f64,
    /// Principal point u, pixels (continuous coordinates).
    pub cx_px: f64,
    /// Principal point v, pixels (continuous coordinates).
    pub cy_px: f64,
}

impl Default for Intrinsics {
    /// 640×480 with a 90° horizontal field of view (the SITL's default camera).
    fn default() -> Self {
        Intrinsics::from_fov(90f64.to_radians(), 640, 480)
    }
}

impl Intrinsics {
    /// Square pixels, principal point at the image centre, `hfov_rad` across the width. A field
    /// of view outside (0, π) has no focal length: it is NaN, which [`Self::validate`] rejects.
    pub fn from_fov(hfov_rad: f64, width_px: u32, height_px: u32) -> Self {
        let fx_px = if hfov_rad > 0.0 && hfov_rad < std::f64::consts::PI {
            f64::from(width_px) / 2.0 / (hfov_rad / 2.0).tan()
        } else {
            f64::NAN
        };
        Intrinsics {
            width_px,
            height_px,
            fx_px,
            fy_px: fx_px,
            cx_px: f64::from(width_px) / 2.0,
            cy_px: f64::from(height_px) / 2.0,
        }
    }

    /// Checks every field; the error names the field and its value.
    pub fn validate(&self) -> Result<(), RenderError> {
        let max = f64::from(MAX_SIDE_PX);
        let (w, h) = (f64::from(self.width_px), f64::from(self.height_px));
        check(|| "intrinsics.width_px".into(), w, w > 0.0, "must be > 0")?;
        check(|| "intrinsics.height_px".into(), h, h > 0.0, "must be > 0")?;
        check(
            || "intrinsics.width_px".into(),
            w,
            w <= max,
            "must be ≤ 16384",
        )?;
        check(
            || "intrinsics.height_px".into(),
            h,
            h <= max,
            "must be ≤ 16384",
        )?;
        for (name, f) in [("fx_px", self.fx_px), ("fy_px", self.fy_px)] {
            check(
                || format!("intrinsics.{name}"),
                f,
                f.is_finite() && f > 0.0,
                "must be finite and > 0",
            )?;
        }
        check(
            || "intrinsics.cx_px".into(),
            self.cx_px,
            (0.0..=w).contains(&self.cx_px),
            "principal point must lie in the image, [0, width_px]",
        )?;
        check(
            || "intrinsics.cy_px".into(),
            self.cy_px,
            (0.0..=h).contains(&self.cy_px),
            "principal point must lie in the image, [0, height_px]",
        )
    }

    /// The image point of a camera-frame point, or `None` when it is not in front (`q.x ≤ 0`).
    pub fn project(&self, q_cam: &Vector3<f64>) -> Option<[f64; 2]> {
        (q_cam.x > 0.0).then(|| {
            [
                self.cx_px - self.fx_px * q_cam.y / q_cam.x,
                self.cy_px - self.fy_px * q_cam.z / q_cam.x,
            ]
        })
    }

    /// The camera-frame ray through image point `(u, v)`, scaled to unit forward component.
    pub fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        Vector3::new(
            1.0,
            (self.cx_px - u) / self.fx_px,
            (self.cy_px - v) / self.fy_px,
        )
    }
}

/// Where the camera is: `q_cam = r_cam_world·(p_world − t_world_cam)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraPose {
    /// Rotation world → camera.
    pub r_cam_world: Matrix3<f64>,
    /// Camera centre in the world, metres.
    pub t_world_cam: Vector3<f64>,
}

impl CameraPose {
    /// A world point in the camera frame.
    pub fn to_camera(&self, p_world: &Vector3<f64>) -> Vector3<f64> {
        self.r_cam_world * (p_world - self.t_world_cam)
    }

    /// Optical axis at `yaw_rad` (from world x, positive left/counter-clockwise) and
    /// `tilt_down_rad` below the horizontal, no roll: sightline's `CameraMount` convention.
    pub fn from_yaw_tilt(t_world_cam: Vector3<f64>, yaw_rad: f64, tilt_down_rad: f64) -> Self {
        let r_world_cam = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw_rad)
            * Rotation3::from_axis_angle(&Vector3::y_axis(), tilt_down_rad);
        CameraPose {
            r_cam_world: r_world_cam.into_inner().transpose(),
            t_world_cam,
        }
    }

    /// Optical axis through `target_world`, no roll (camera y stays horizontal). Looking straight
    /// up or down, the camera's y is taken as world y.
    pub fn look_at(t_world_cam: Vector3<f64>, target_world: Vector3<f64>) -> Self {
        let forward = (target_world - t_world_cam).normalize();
        let left = Vector3::z().cross(&forward);
        let left = if left.norm() > 1e-9 {
            left.normalize()
        } else {
            Vector3::y()
        };
        let up = forward.cross(&left);
        CameraPose {
            r_cam_world: Matrix3::from_rows(&[
                forward.transpose(),
                left.transpose(),
                up.transpose(),
            ]),
            t_world_cam,
        }
    }

    /// Finite entries and a proper rotation (orthonormal to 1e-6, determinant +1).
    pub fn validate(&self) -> Result<(), RenderError> {
        for (i, t) in self.t_world_cam.iter().enumerate() {
            check(
                || format!("pose.t_world_cam[{i}]"),
                *t,
                t.is_finite(),
                "must be finite",
            )?;
        }
        let r = &self.r_cam_world;
        let off = (r * r.transpose() - Matrix3::identity()).abs().max();
        check(
            || "pose.r_cam_world (‖R·Rᵀ − I‖max)".into(),
            off,
            off.is_finite() && off < 1e-6,
            "must be a rotation",
        )?;
        let det = r.determinant();
        check(
            || "pose.r_cam_world (determinant)".into(),
            det,
            det > 0.0,
            "must be a rotation (determinant +1)",
        )
    }
}

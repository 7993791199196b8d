//! Factors on the UAV keyframe pose: odometry between keyframes and the camera's
//! range–azimuth–elevation observation of a landmark (docs/design.md §2).

use nalgebra::{DMatrix, DVector, Matrix3, Matrix3x4, Matrix4, Vector3};

use super::put_jacobian;
use crate::estimation::error::EstimationError;
use crate::estimation::factor::Residual;
use crate::estimation::geometry::{CameraExtrinsic, Point3, UavDelta, UavPose, wrap_angle};
use crate::estimation::key::Key;
use crate::estimation::values::Values;

/// The odometry factor between consecutive keyframes: `r = [Δp̂ − Δp, wrap(Δψ̂ − Δψ)]` with the
/// prediction `Δp̂ = Rz(ψ₁)ᵀ(p₂ − p₁)`, `Δψ̂ = wrap(ψ₂ − ψ₁)` (the motion in the yaw-only frame
/// of the first pose).
#[derive(Clone, Debug, PartialEq)]
pub struct BetweenUav {
    keys: [Key; 2],
    /// The measured relative motion.
    pub measured: UavDelta,
}

impl BetweenUav {
    /// Odometry from `from` to `to`.
    pub fn new(from: Key, to: Key, measured: UavDelta) -> Self {
        BetweenUav {
            keys: [from, to],
            measured,
        }
    }
}

/// The predicted relative motion `x₁ → x₂` and its Jacobians with respect to the two poses'
/// tangents `[dx, dy, dz, dψ]`.
pub fn predict_between_uav(x1: &UavPose, x2: &UavPose) -> (UavDelta, Matrix4<f64>, Matrix4<f64>) {
    let d = x1.between(x2);
    let (s, c) = x1.yaw_rad.sin_cos();
    let rzt = Matrix3::new(c, s, 0.0, -s, c, 0.0, 0.0, 0.0, 1.0);
    let mut h1 = Matrix4::zeros();
    let mut h2 = Matrix4::zeros();
    h1.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-rzt));
    h2.fixed_view_mut::<3, 3>(0, 0).copy_from(&rzt);
    // ∂(Rz(ψ)ᵀ v)/∂ψ = −e_z × (Rz(ψ)ᵀ v) = (Δp_y, −Δp_x, 0).
    h1[(0, 3)] = d.dp_heading_m.y;
    h1[(1, 3)] = -d.dp_heading_m.x;
    h1[(3, 3)] = -1.0;
    h2[(3, 3)] = 1.0;
    (d, h1, h2)
}

impl Residual for BetweenUav {
    fn keys(&self) -> &[Key] {
        &self.keys
    }

    fn dim(&self) -> usize {
        4
    }

    fn evaluate(
        &self,
        values: &Values,
        jacobians: Option<&mut Vec<DMatrix<f64>>>,
    ) -> Result<DVector<f64>, EstimationError> {
        let x1: &UavPose = values.get(self.keys[0])?;
        let x2: &UavPose = values.get(self.keys[1])?;
        let (d, h1, h2) = predict_between_uav(x1, x2);
        if let Some(jac) = jacobians {
            put_jacobian(jac, 0, &h1);
            put_jacobian(jac, 1, &h2);
            jac.truncate(2);
        }
        let e = d.dp_heading_m - self.measured.dp_heading_m;
        Ok(DVector::from_column_slice(&[
            e.x,
            e.y,
            e.z,
            wrap_angle(d.dyaw_rad - self.measured.dyaw_rad),
        ]))
    }
}

/// A range–azimuth–elevation measurement of a landmark in the camera frame (x along the optical
/// axis, y left, z up): azimuth `atan2(y, x)` positive left, elevation `atan2(z, hypot(x, y))`
/// positive up.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RangeAzEl {
    /// Distance from the camera centre, metres.
    pub range_m: f64,
    /// Azimuth, radians, in (−π, π].
    pub azimuth_rad: f64,
    /// Elevation, radians, in [−π/2, π/2].
    pub elevation_rad: f64,
}

impl RangeAzEl {
    /// The measurement of a point given in the camera frame, or `None` at the camera centre or
    /// on its vertical axis (where the azimuth is undefined).
    pub fn of_point(p_cam: &Vector3<f64>) -> Option<RangeAzEl> {
        let rho = p_cam.x.hypot(p_cam.y);
        if rho <= DEGENERATE_M {
            return None;
        }
        Some(RangeAzEl {
            range_m: p_cam.norm(),
            azimuth_rad: p_cam.y.atan2(p_cam.x),
            elevation_rad: p_cam.z.atan2(rho),
        })
    }

    /// As a vector `[range_m, azimuth_rad, elevation_rad]`.
    pub fn to_vector(&self) -> Vector3<f64> {
        Vector3::new(self.range_m, self.azimuth_rad, self.elevation_rad)
    }
}

/// Below this distance (metres) from the camera centre, or from its vertical axis, the azimuth
/// and its derivative are undefined.
const DEGENERATE_M: f64 = 1e-9;

/// The predicted observation of a landmark and its Jacobians.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RaePrediction {
    /// Predicted range, azimuth and elevation.
    pub z: RangeAzEl,
    /// The landmark in the camera frame, metres.
    pub p_cam: Vector3<f64>,
    /// `∂z/∂δ_pose`, pose tangent `[dx, dy, dz, dψ]`.
    pub h_pose: Matrix3x4<f64>,
    /// `∂z/∂δ_landmark`.
    pub h_landmark: Matrix3<f64>,
}

/// The part of the range–azimuth–elevation model that depends only on the pose and the camera:
/// computed once, it linearises the observation of many landmarks from that pose (the planner
/// does this for every landmark in reach of every look-ahead step).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RaeFrame {
    p_world: Vector3<f64>,
    /// `Rz(ψ)ᵀ`: world → heading frame.
    rzt: Matrix3<f64>,
    /// Camera axes ← heading-frame axes.
    r_cam_heading: Matrix3<f64>,
    /// `R_body_camᵀ t_body_cam`.
    t_cam: Vector3<f64>,
    /// `r_cam_heading · rzt`: camera ← world.
    m: Matrix3<f64>,
}

/// The linearised observation of one landmark from a [`RaeFrame`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RaeLinearization {
    /// The landmark in the camera frame, metres.
    pub p_cam: Vector3<f64>,
    /// Range, metres.
    pub range_m: f64,
    /// Distance from the camera's vertical axis, metres.
    pub rho_m: f64,
    /// `∂z/∂δ_pose`, pose tangent `[dx, dy, dz, dψ]`.
    pub h_pose: Matrix3x4<f64>,
    /// `∂z/∂δ_landmark`.
    pub h_landmark: Matrix3<f64>,
}

impl RaeFrame {
    /// The frame of the camera on `pose`: `p_cam = R_body_camᵀ(R_world_bodyᵀ(l − p) − t_body_cam)`,
    /// `R_world_body` from the pose's yaw and its known roll and pitch.
    pub fn new(pose: &UavPose, camera: &CameraExtrinsic) -> Self {
        let r_tilt = pose.r_heading_body();
        let (s, c) = pose.yaw_rad.sin_cos();
        let rzt = Matrix3::new(c, s, 0.0, -s, c, 0.0, 0.0, 0.0, 1.0);
        let r_cam_heading: Matrix3<f64> =
            camera.r_body_cam.matrix().transpose() * r_tilt.matrix().transpose();
        RaeFrame {
            p_world: pose.p_world,
            rzt,
            r_cam_heading,
            t_cam: camera.r_body_cam.matrix().transpose() * camera.t_body_cam,
            m: r_cam_heading * rzt,
        }
    }

    /// The landmark at `l_world` in the camera frame, with the Jacobians of its measurement.
    /// Fails (`NonFinite`, not NaN) when it is at the camera centre or exactly on the camera's
    /// vertical axis, where azimuth and its derivative are undefined.
    pub fn linearize(&self, l_world: &Vector3<f64>) -> Result<RaeLinearization, EstimationError> {
        let u = self.rzt * (l_world - self.p_world);
        let p_cam = self.r_cam_heading * u - self.t_cam;
        let (x, y, z) = (p_cam.x, p_cam.y, p_cam.z);
        let rho2 = x * x + y * y;
        let rho = rho2.sqrt();
        let r2 = rho2 + z * z;
        let r = r2.sqrt();
        if r <= DEGENERATE_M {
            return Err(EstimationError::NonFinite {
                what: "range-azimuth-elevation: landmark at the camera centre (range 0)",
                near: None,
            });
        }
        if rho <= DEGENERATE_M {
            return Err(EstimationError::NonFinite {
                what: "range-azimuth-elevation: landmark on the camera's vertical axis (azimuth undefined)",
                near: None,
            });
        }
        let dz_dpcam = Matrix3::new(
            x / r,
            y / r,
            z / r,
            -y / rho2,
            x / rho2,
            0.0,
            -x * z / (rho * r2),
            -y * z / (rho * r2),
            rho / r2,
        );
        let h_landmark = dz_dpcam * self.m;
        let mut h_pose = Matrix3x4::zeros();
        h_pose
            .fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(-h_landmark));
        // ∂u/∂ψ = −e_z × u = (u_y, −u_x, 0).
        let du_dpsi = Vector3::new(u.y, -u.x, 0.0);
        h_pose
            .fixed_view_mut::<3, 1>(0, 3)
            .copy_from(&(dz_dpcam * (self.r_cam_heading * du_dpsi)));
        Ok(RaeLinearization {
            p_cam,
            range_m: r,
            rho_m: rho,
            h_pose,
            h_landmark,
        })
    }
}

/// Predicts the range, azimuth and elevation of `l_world` from the camera on `pose`, with
/// Jacobians (see [`RaeFrame`]).
///
/// Fails (`NonFinite`, not NaN) when the landmark is at the camera centre or exactly on the
/// camera's vertical axis, where azimuth and its derivative are undefined.
pub fn predict_range_azimuth_elevation(
    pose: &UavPose,
    l_world: &Vector3<f64>,
    camera: &CameraExtrinsic,
) -> Result<RaePrediction, EstimationError> {
    let lin = RaeFrame::new(pose, camera).linearize(l_world)?;
    let p = lin.p_cam;
    Ok(RaePrediction {
        z: RangeAzEl {
            range_m: lin.range_m,
            azimuth_rad: p.y.atan2(p.x),
            elevation_rad: p.z.atan2(lin.rho_m),
        },
        p_cam: p,
        h_pose: lin.h_pose,
        h_landmark: lin.h_landmark,
    })
}

/// The camera's observation of a landmark: `r = [r̂ − r, wrap(â − a), wrap(ê − e)]`.
#[derive(Clone, Debug, PartialEq)]
pub struct RangeAzimuthElevation {
    keys: [Key; 2],
    /// The measurement.
    pub measured: RangeAzEl,
    /// The camera's mounting on the body.
    pub camera: CameraExtrinsic,
}

impl RangeAzimuthElevation {
    /// An observation of `landmark` (a Point3) from `pose` (a UavPose).
    pub fn new(pose: Key, landmark: Key, measured: RangeAzEl, camera: CameraExtrinsic) -> Self {
        RangeAzimuthElevation {
            keys: [pose, landmark],
            measured,
            camera,
        }
    }
}

impl Residual for RangeAzimuthElevation {
    fn keys(&self) -> &[Key] {
        &self.keys
    }

    fn dim(&self) -> usize {
        3
    }

    fn evaluate(
        &self,
        values: &Values,
        jacobians: Option<&mut Vec<DMatrix<f64>>>,
    ) -> Result<DVector<f64>, EstimationError> {
        let x: &UavPose = values.get(self.keys[0])?;
        let l: &Point3 = values.get(self.keys[1])?;
        let pred = predict_range_azimuth_elevation(x, &l.0, &self.camera).map_err(|e| match e {
            EstimationError::NonFinite { what, .. } => EstimationError::NonFinite {
                what,
                near: Some(self.keys[1]),
            },
            other => other,
        })?;
        if let Some(jac) = jacobians {
            put_jacobian(jac, 0, &pred.h_pose);
            put_jacobian(jac, 1, &pred.h_landmark);
            jac.truncate(2);
        }
        Ok(DVector::from_column_slice(&[
            pred.z.range_m - self.measured.range_m,
            wrap_angle(pred.z.azimuth_rad - self.measured.azimuth_rad),
            wrap_angle(pred.z.elevation_rad - self.measured.elevation_rad),
        ]))
    }
}

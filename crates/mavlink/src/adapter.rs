//! Typed adapter between MAVLink messages and the core's SI/ENU/FLU types.
//!
//! Frames: the core's world frame is ENU and its body and camera frames are FLU (HELPERS.md).
//! MAVLink speaks NED/FRD. ODOMETRY in `LOCAL_FRD` (ArduPilot) or `LOCAL_NED` (PX4) is taken as a
//! north-aligned local NED frame — the SITL sends LOCAL_NED (its numbers are north-aligned), and
//! aligning a real VIO's
//! heading is the flight controller's job — and converted with `p_enu = (y, x, −z)`; the body
//! frame `BODY_FRD` becomes FLU with `(x, −y, −z)`. LANDMARK_OBSERVATION's camera frame is
//! FRD-style on the wire (azimuth positive right) and FLU here (azimuth positive left).
//!
//! Geodesy: waypoints are local ENU metres around a [`GeodeticOrigin`], converted to lat/lon with
//! a local tangent-plane approximation (WGS-84 radii of curvature at the origin), good to a few
//! centimetres over the kilometre scale of a mission.

// MAV_FRAME_GLOBAL_RELATIVE_ALT_INT is deprecated in the XML but what missions carry in practice.
#![allow(deprecated)]

use super::dialect::{
    DialectMessage, GPS_GLOBAL_ORIGIN_DATA, LANDMARK_OBSERVATION_DATA, LandmarkObservationFrame,
    MISSION_ITEM_INT_DATA, MavCmd, MavEstimatorType, MavFrame, MavMessage, MavMissionType,
    ODOMETRY_DATA, SET_GPS_GLOBAL_ORIGIN_DATA,
};
use super::mission::{MissionUploader, UploaderConfig};
use super::ned_enu::{
    heading_deg_to_yaw_enu_rad, t_enu_ned, t_flu_frd, yaw_enu_rad_to_heading_deg,
};
use nalgebra::{Matrix3, Matrix6, Rotation3, UnitQuaternion, Vector3};
use std::f64::consts::{FRAC_PI_2, PI};

/// Errors converting between MAVLink messages and core types; each names the field and value.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum AdapterError {
    /// A value that must be finite is NaN or infinite.
    #[error("{field} = {value} is not a finite number")]
    NotFinite {
        /// The field, e.g. `ODOMETRY.x` or `LANDMARK_OBSERVATION.covariance[3]`.
        field: &'static str,
        /// The value received.
        value: f64,
    },
    /// A value outside its valid range.
    #[error("{field} = {value} is outside [{min}, {max}]")]
    OutOfRange {
        /// The field.
        field: &'static str,
        /// The value received.
        value: f64,
        /// Smallest valid value.
        min: f64,
        /// Largest valid value.
        max: f64,
    },
    /// A coordinate frame we do not convert.
    #[error("{field} = {frame} is not supported (expected {expected})")]
    UnsupportedFrame {
        /// The field.
        field: &'static str,
        /// The frame received.
        frame: String,
        /// What is accepted.
        expected: &'static str,
    },
    /// A mission command that is not a waypoint.
    #[error("MISSION_ITEM_INT.command = {command} is not a waypoint (MAV_CMD_NAV_WAYPOINT)")]
    NotAWaypoint {
        /// The command received.
        command: String,
    },
}

fn finite(field: &'static str, value: f64) -> Result<f64, AdapterError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(AdapterError::NotFinite { field, value })
    }
}

fn finite_vec(field: &'static str, v: &Vector3<f64>) -> Result<(), AdapterError> {
    for x in v.iter() {
        finite(field, *x)?;
    }
    Ok(())
}

fn in_range(field: &'static str, value: f64, min: f64, max: f64) -> Result<f64, AdapterError> {
    let value = finite(field, value)?;
    if (min..=max).contains(&value) {
        Ok(value)
    } else {
        Err(AdapterError::OutOfRange {
            field,
            value,
            min,
            max,
        })
    }
}

/// Quality of an odometry sample as ODOMETRY reports it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OdometryQuality {
    /// The estimator reports failure (−1).
    Failed,
    /// Not reported (0).
    Unknown,
    /// 1 (worst) to 100 (best).
    Percent(u8),
}

/// One odometry sample in the core's frames and SI units.
#[derive(Clone, Debug, PartialEq)]
pub struct OdometrySample {
    /// Timestamp (s), from `time_usec`.
    pub time_s: f64,
    /// Body position in the odometry's world frame (ENU, m).
    pub p_world_m: Vector3<f64>,
    /// Orientation body (FLU) → world (ENU).
    pub r_world_body: Rotation3<f64>,
    /// Linear velocity in the body frame (FLU, m/s).
    pub v_body_mps: Vector3<f64>,
    /// Angular velocity in the body frame (FLU, rad/s).
    pub omega_body_radps: Vector3<f64>,
    /// Pose covariance, or `None` if unknown: position (x, y, z (m), ENU) then attitude error
    /// as a small rotation about the world axes (east, north, up (rad)) — for a level vehicle
    /// the last entry is yaw. Converted from MAVLink's NED (x, y, z, roll, pitch, yaw).
    pub pose_covariance: Option<Matrix6<f64>>,
    /// Increments whenever the estimator's frame jumps (loop closure, reset).
    pub reset_counter: u8,
    /// Reported quality.
    pub quality: OdometryQuality,
}

impl OdometrySample {
    /// Yaw of the body x axis in the world frame (rad, counter-clockwise from east).
    pub fn yaw_rad(&self) -> f64 {
        let x = self.r_world_body * Vector3::x();
        x.y.atan2(x.x)
    }
}

/// Upper-triangle row-major (NaN first = unknown) → symmetric matrix.
fn upper_triangle<const N: usize>(
    field: &'static str,
    tri: &[f32],
) -> Result<Option<nalgebra::SMatrix<f64, N, N>>, AdapterError> {
    if tri.first().is_none_or(|v| v.is_nan()) {
        return Ok(None);
    }
    let mut m = nalgebra::SMatrix::<f64, N, N>::zeros();
    let mut k = 0;
    for r in 0..N {
        for c in r..N {
            let v = finite(field, f64::from(tri[k]))?;
            m[(r, c)] = v;
            m[(c, r)] = v;
            k += 1;
        }
    }
    for d in 0..N {
        if m[(d, d)] < 0.0 {
            return Err(AdapterError::OutOfRange {
                field,
                value: m[(d, d)],
                min: 0.0,
                max: f64::INFINITY,
            });
        }
    }
    Ok(Some(m))
}

/// Symmetric matrix → upper triangle row-major (None → NaN first).
fn to_upper_triangle<const N: usize, const L: usize>(
    m: &Option<nalgebra::SMatrix<f64, N, N>>,
) -> [f32; L] {
    let mut out = [0.0f32; L];
    match m {
        None => out[0] = f32::NAN,
        Some(m) => {
            let mut k = 0;
            for r in 0..N {
                for c in r..N {
                    out[k] = m[(r, c)] as f32;
                    k += 1;
                }
            }
        }
    }
    out
}

/// Converts ODOMETRY (parent LOCAL_FRD or LOCAL_NED, child BODY_FRD) into an [`OdometrySample`].
pub fn odometry_from_mavlink(m: &ODOMETRY_DATA) -> Result<OdometrySample, AdapterError> {
    if !matches!(
        m.frame_id,
        MavFrame::MAV_FRAME_LOCAL_FRD | MavFrame::MAV_FRAME_LOCAL_NED
    ) {
        return Err(AdapterError::UnsupportedFrame {
            field: "ODOMETRY.frame_id",
            frame: format!("{:?}", m.frame_id),
            expected: "MAV_FRAME_LOCAL_FRD or MAV_FRAME_LOCAL_NED",
        });
    }
    if m.child_frame_id != MavFrame::MAV_FRAME_BODY_FRD {
        return Err(AdapterError::UnsupportedFrame {
            field: "ODOMETRY.child_frame_id",
            frame: format!("{:?}", m.child_frame_id),
            expected: "MAV_FRAME_BODY_FRD",
        });
    }
    let p_ned = Vector3::new(
        finite("ODOMETRY.x", f64::from(m.x))?,
        finite("ODOMETRY.y", f64::from(m.y))?,
        finite("ODOMETRY.z", f64::from(m.z))?,
    );
    let q = [
        finite("ODOMETRY.q[0]", f64::from(m.q[0]))?,
        finite("ODOMETRY.q[1]", f64::from(m.q[1]))?,
        finite("ODOMETRY.q[2]", f64::from(m.q[2]))?,
        finite("ODOMETRY.q[3]", f64::from(m.q[3]))?,
    ];
    let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
    if (norm - 1.0).abs() > 1e-2 {
        return Err(AdapterError::OutOfRange {
            field: "ODOMETRY.q (norm)",
            value: norm,
            min: 0.99,
            max: 1.01,
        });
    }
    let q_ned_frd =
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3]));
    let r_ned_frd = q_ned_frd.to_rotation_matrix().into_inner();
    let r_enu_flu = t_enu_ned() * r_ned_frd * t_flu_frd();
    let v_frd = Vector3::new(
        finite("ODOMETRY.vx", f64::from(m.vx))?,
        finite("ODOMETRY.vy", f64::from(m.vy))?,
        finite("ODOMETRY.vz", f64::from(m.vz))?,
    );
    let w_frd = Vector3::new(
        finite("ODOMETRY.rollspeed", f64::from(m.rollspeed))?,
        finite("ODOMETRY.pitchspeed", f64::from(m.pitchspeed))?,
        finite("ODOMETRY.yawspeed", f64::from(m.yawspeed))?,
    );
    let cov_ned = upper_triangle::<6>("ODOMETRY.pose_covariance", &m.pose_covariance)?;
    let j = block_diag(&t_enu_ned());
    let pose_covariance = cov_ned.map(|c| j * c * j.transpose());
    let quality = match m.quality {
        -1 => OdometryQuality::Failed,
        0 => OdometryQuality::Unknown,
        q @ 1..=100 => OdometryQuality::Percent(q as u8),
        q => {
            return Err(AdapterError::OutOfRange {
                field: "ODOMETRY.quality",
                value: f64::from(q),
                min: -1.0,
                max: 100.0,
            });
        }
    };
    Ok(OdometrySample {
        time_s: m.time_usec as f64 * 1e-6,
        p_world_m: t_enu_ned() * p_ned,
        r_world_body: Rotation3::from_matrix_unchecked(r_enu_flu),
        v_body_mps: t_flu_frd() * v_frd,
        omega_body_radps: t_flu_frd() * w_frd,
        pose_covariance,
        reset_counter: m.reset_counter,
        quality,
    })
}

fn block_diag(t: &Matrix3<f64>) -> Matrix6<f64> {
    let mut j = Matrix6::zeros();
    j.fixed_view_mut::<3, 3>(0, 0).copy_from(t);
    j.fixed_view_mut::<3, 3>(3, 3).copy_from(t);
    j
}

/// Encodes an [`OdometrySample`] as ODOMETRY labelled with the frame its numbers are in:
/// LOCAL_NED (north-aligned, as the SITL's estimate is) with BODY_FRD, estimator VIO; velocity
/// covariance unknown. For the SITL. (A real VIO feeding ArduPilot labels it LOCAL_FRD;
/// [`odometry_from_mavlink`] reads both.)
pub fn odometry_to_mavlink(s: &OdometrySample) -> Result<DialectMessage, AdapterError> {
    let time_s = in_range("OdometrySample.time_s", s.time_s, 0.0, 1.8e13)?;
    let p_ned = t_enu_ned() * s.p_world_m;
    let r_ned_frd = t_enu_ned() * s.r_world_body.matrix() * t_flu_frd();
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r_ned_frd));
    let v_frd = t_flu_frd() * s.v_body_mps;
    let w_frd = t_flu_frd() * s.omega_body_radps;
    finite_vec("OdometrySample.p_world_m", &p_ned)?;
    finite_vec("OdometrySample.v_body_mps", &v_frd)?;
    finite_vec("OdometrySample.omega_body_radps", &w_frd)?;
    if let Some(c) = &s.pose_covariance {
        for v in c.iter() {
            finite("OdometrySample.pose_covariance", *v)?;
        }
    }
    let j = block_diag(&t_enu_ned());
    let cov_ned = s.pose_covariance.map(|c| j * c * j.transpose());
    let mut vel_cov = [0.0f32; 21];
    vel_cov[0] = f32::NAN;
    let quality = match s.quality {
        OdometryQuality::Failed => -1,
        OdometryQuality::Unknown => 0,
        OdometryQuality::Percent(p) => {
            in_range("OdometrySample.quality", f64::from(p), 1.0, 100.0)? as i8
        }
    };
    Ok(MavMessage::ODOMETRY(ODOMETRY_DATA {
        time_usec: (time_s * 1e6).round() as u64,
        x: p_ned.x as f32,
        y: p_ned.y as f32,
        z: p_ned.z as f32,
        q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
        vx: v_frd.x as f32,
        vy: v_frd.y as f32,
        vz: v_frd.z as f32,
        rollspeed: w_frd.x as f32,
        pitchspeed: w_frd.y as f32,
        yawspeed: w_frd.z as f32,
        pose_covariance: to_upper_triangle::<6, 21>(&cov_ned),
        velocity_covariance: vel_cov,
        frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
        child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        reset_counter: s.reset_counter,
        estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_VIO,
        quality,
    })
    .into())
}

/// The frame a [`Detection`] is expressed in (both FLU here).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DetectionFrame {
    /// The camera frame: x along the optical axis, y left, z up.
    Camera,
    /// The body frame (FLU).
    Body,
}

/// One landmark detection in the core's conventions (FLU; azimuth positive left, elevation up).
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    /// Timestamp of the image (s).
    pub time_s: f64,
    /// Tracker identity (a new one whenever the front end fails to re-identify).
    pub track_id: u32,
    /// Which camera.
    pub camera_id: u8,
    /// The frame of the bearing and the point.
    pub frame: DetectionFrame,
    /// Range (m), `None` for a bearing-only detection.
    pub range_m: Option<f64>,
    /// Azimuth atan2(y, x) in (−π, π], positive left (rad).
    pub azimuth_rad: f64,
    /// Elevation atan2(z, hypot(x, y)) in [−π/2, π/2], positive up (rad).
    pub elevation_rad: f64,
    /// Covariance of (range (m), azimuth (rad), elevation (rad)), `None` if unknown.
    pub covariance: Option<Matrix3<f64>>,
    /// The landmark as a 3-D point in `frame` (m), if the front end gives one.
    pub p_frame_m: Option<Vector3<f64>>,
    /// Confidence 1–100 (%), `None` if unknown.
    pub quality_percent: Option<u8>,
}

/// Sign flip of azimuth between FRD-style and FLU (range and elevation unchanged).
fn j_bearing() -> Matrix3<f64> {
    Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, 1.0))
}

const ANGLE_SLACK: f64 = 1e-6;

/// Converts LANDMARK_OBSERVATION into a [`Detection`].
pub fn detection_from_mavlink(m: &LANDMARK_OBSERVATION_DATA) -> Result<Detection, AdapterError> {
    let range_m = if m.range.is_nan() {
        None
    } else {
        Some(in_range(
            "LANDMARK_OBSERVATION.range",
            f64::from(m.range),
            0.0,
            f64::MAX,
        )?)
    };
    let az_frd = in_range(
        "LANDMARK_OBSERVATION.azimuth",
        f64::from(m.azimuth),
        -PI - ANGLE_SLACK,
        PI + ANGLE_SLACK,
    )?;
    let elevation_rad = in_range(
        "LANDMARK_OBSERVATION.elevation",
        f64::from(m.elevation),
        -FRAC_PI_2 - ANGLE_SLACK,
        FRAC_PI_2 + ANGLE_SLACK,
    )?;
    let cov = upper_triangle::<3>("LANDMARK_OBSERVATION.covariance", &m.covariance)?;
    let covariance = cov.map(|c| j_bearing() * c * j_bearing());
    let point = [m.x, m.y, m.z];
    let p_frame_m = if point.iter().all(|v| v.is_nan()) {
        None
    } else {
        let p = Vector3::new(
            finite("LANDMARK_OBSERVATION.x", f64::from(m.x))?,
            finite("LANDMARK_OBSERVATION.y", f64::from(m.y))?,
            finite("LANDMARK_OBSERVATION.z", f64::from(m.z))?,
        );
        Some(t_flu_frd() * p)
    };
    let quality_percent = match m.quality {
        0 => None,
        q @ 1..=100 => Some(q),
        q => {
            return Err(AdapterError::OutOfRange {
                field: "LANDMARK_OBSERVATION.quality",
                value: f64::from(q),
                min: 0.0,
                max: 100.0,
            });
        }
    };
    let az_flu = -az_frd;
    Ok(Detection {
        time_s: m.time_usec as f64 * 1e-6,
        track_id: m.track_id,
        camera_id: m.camera_id,
        frame: match m.frame {
            LandmarkObservationFrame::LANDMARK_OBSERVATION_FRAME_CAMERA_FRD => {
                DetectionFrame::Camera
            }
            LandmarkObservationFrame::LANDMARK_OBSERVATION_FRAME_BODY_FRD => DetectionFrame::Body,
        },
        range_m,
        // Keep azimuth in (−π, π] after the sign flip.
        azimuth_rad: if az_flu <= -PI {
            az_flu + 2.0 * PI
        } else {
            az_flu
        },
        elevation_rad,
        covariance,
        p_frame_m,
        quality_percent,
    })
}

/// Encodes a [`Detection`] as LANDMARK_OBSERVATION (FRD-style on the wire). For the SITL.
pub fn detection_to_mavlink(d: &Detection) -> Result<DialectMessage, AdapterError> {
    let time_s = in_range("Detection.time_s", d.time_s, 0.0, 1.8e13)?;
    let range = match d.range_m {
        None => f32::NAN,
        Some(r) => in_range("Detection.range_m", r, 0.0, f64::from(f32::MAX))? as f32,
    };
    let az = in_range(
        "Detection.azimuth_rad",
        d.azimuth_rad,
        -PI - ANGLE_SLACK,
        PI + ANGLE_SLACK,
    )?;
    let el = in_range(
        "Detection.elevation_rad",
        d.elevation_rad,
        -FRAC_PI_2 - ANGLE_SLACK,
        FRAC_PI_2 + ANGLE_SLACK,
    )?;
    let cov = match &d.covariance {
        None => None,
        Some(c) => {
            for v in c.iter() {
                finite("Detection.covariance", *v)?;
            }
            Some(j_bearing() * c * j_bearing())
        }
    };
    let p = match d.p_frame_m {
        None => Vector3::repeat(f64::NAN),
        Some(p) => {
            finite_vec("Detection.p_frame_m", &p)?;
            t_flu_frd() * p
        }
    };
    let quality = match d.quality_percent {
        None => 0,
        Some(q) => in_range("Detection.quality_percent", f64::from(q), 1.0, 100.0)? as u8,
    };
    Ok(LANDMARK_OBSERVATION_DATA {
        time_usec: (time_s * 1e6).round() as u64,
        track_id: d.track_id,
        camera_id: d.camera_id,
        frame: match d.frame {
            DetectionFrame::Camera => {
                LandmarkObservationFrame::LANDMARK_OBSERVATION_FRAME_CAMERA_FRD
            }
            DetectionFrame::Body => LandmarkObservationFrame::LANDMARK_OBSERVATION_FRAME_BODY_FRD,
        },
        range,
        azimuth: (-az) as f32,
        elevation: el as f32,
        covariance: to_upper_triangle::<3, 6>(&cov),
        x: p.x as f32,
        y: p.y as f32,
        z: p.z as f32,
        quality,
    }
    .into())
}

/// WGS-84 semi-major axis (m).
const WGS84_A_M: f64 = 6_378_137.0;
/// WGS-84 first eccentricity squared.
const WGS84_E2: f64 = 6.694_379_990_14e-3;

/// The geodetic point the local ENU world frame is anchored at (SET_GPS_GLOBAL_ORIGIN).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GeodeticOrigin {
    /// Latitude (degrees, WGS-84).
    pub lat_deg: f64,
    /// Longitude (degrees, WGS-84).
    pub lon_deg: f64,
    /// Altitude above mean sea level (m); mission altitudes are relative to it (home).
    pub alt_amsl_m: f64,
}

impl GeodeticOrigin {
    /// A validated origin.
    pub fn new(lat_deg: f64, lon_deg: f64, alt_amsl_m: f64) -> Result<Self, AdapterError> {
        Ok(Self {
            lat_deg: in_range("GeodeticOrigin.lat_deg", lat_deg, -89.0, 89.0)?,
            lon_deg: in_range("GeodeticOrigin.lon_deg", lon_deg, -180.0, 180.0)?,
            alt_amsl_m: in_range("GeodeticOrigin.alt_amsl_m", alt_amsl_m, -1.0e4, 1.0e5)?,
        })
    }

    /// From MAVLink's integer units (GPS_GLOBAL_ORIGIN: degE7, millimetres).
    pub fn from_deg_e7(
        lat_deg_e7: i32,
        lon_deg_e7: i32,
        alt_amsl_mm: i32,
    ) -> Result<Self, AdapterError> {
        Self::new(
            f64::from(lat_deg_e7) * 1e-7,
            f64::from(lon_deg_e7) * 1e-7,
            f64::from(alt_amsl_mm) * 1e-3,
        )
    }

    /// Metres per radian of latitude and of longitude at the origin (meridional and
    /// prime-vertical radii of curvature, the latter times cos(latitude)).
    fn metres_per_rad(&self) -> (f64, f64) {
        let phi = self.lat_deg.to_radians();
        let s = 1.0 - WGS84_E2 * phi.sin().powi(2);
        let r_meridian_m = WGS84_A_M * (1.0 - WGS84_E2) / s.powf(1.5);
        let r_normal_m = WGS84_A_M / s.sqrt();
        (r_meridian_m, r_normal_m * phi.cos())
    }

    /// Local east/north (m) → latitude/longitude (degE7).
    pub fn enu_to_lat_lon_deg_e7(
        &self,
        east_m: f64,
        north_m: f64,
    ) -> Result<(i32, i32), AdapterError> {
        finite("east_m", east_m)?;
        finite("north_m", north_m)?;
        let (m_lat, m_lon) = self.metres_per_rad();
        let lat_deg = self.lat_deg + (north_m / m_lat).to_degrees();
        let mut lon_deg = self.lon_deg + (east_m / m_lon).to_degrees();
        if lon_deg > 180.0 {
            lon_deg -= 360.0;
        } else if lon_deg <= -180.0 {
            lon_deg += 360.0;
        }
        let lat = in_range("latitude (deg)", lat_deg, -90.0, 90.0)?;
        Ok(((lat * 1e7).round() as i32, (lon_deg * 1e7).round() as i32))
    }

    /// Latitude/longitude (degE7) → local east/north (m).
    pub fn lat_lon_deg_e7_to_enu(
        &self,
        lat_deg_e7: i32,
        lon_deg_e7: i32,
    ) -> Result<(f64, f64), AdapterError> {
        let lat = in_range("lat_deg_e7", f64::from(lat_deg_e7), -9e8, 9e8)? * 1e-7;
        let lon = in_range("lon_deg_e7", f64::from(lon_deg_e7), -1.8e9, 1.8e9)? * 1e-7;
        let (m_lat, m_lon) = self.metres_per_rad();
        let mut dlon = lon - self.lon_deg;
        if dlon > 180.0 {
            dlon -= 360.0;
        } else if dlon < -180.0 {
            dlon += 360.0;
        }
        Ok((
            dlon.to_radians() * m_lon,
            (lat - self.lat_deg).to_radians() * m_lat,
        ))
    }
}

/// A mission waypoint in the local world frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Waypoint {
    /// Position in the world frame (ENU, m); `z` is height above the origin (home).
    pub p_world_m: Vector3<f64>,
    /// Heading to hold at the waypoint (rad, ENU: counter-clockwise from east), `None` = unchanged.
    pub yaw_rad: Option<f64>,
    /// Time to hold at the waypoint (s).
    pub hold_s: f64,
    /// Radius within which the waypoint counts as reached (m); 0 = the vehicle's default.
    pub acceptance_radius_m: f64,
}

impl Waypoint {
    /// A plain waypoint at `p_world_m`.
    pub fn at(p_world_m: Vector3<f64>) -> Self {
        Self {
            p_world_m,
            yaw_rad: None,
            hold_s: 0.0,
            acceptance_radius_m: 0.0,
        }
    }
}

/// A waypoint as MISSION_ITEM_INT (NAV_WAYPOINT in GLOBAL_RELATIVE_ALT_INT) with sequence `seq`.
pub fn waypoint_to_mission_item(
    wp: &Waypoint,
    seq: u16,
    origin: &GeodeticOrigin,
) -> Result<MISSION_ITEM_INT_DATA, AdapterError> {
    let (lat, lon) = origin.enu_to_lat_lon_deg_e7(wp.p_world_m.x, wp.p_world_m.y)?;
    let alt_m = in_range("Waypoint.p_world_m.z", wp.p_world_m.z, -1.0e4, 1.0e5)?;
    let heading = match wp.yaw_rad {
        None => f32::NAN,
        Some(y) => yaw_enu_rad_to_heading_deg(finite("Waypoint.yaw_rad", y)?) as f32,
    };
    Ok(MISSION_ITEM_INT_DATA {
        param1: in_range("Waypoint.hold_s", wp.hold_s, 0.0, 1.0e6)? as f32,
        param2: in_range(
            "Waypoint.acceptance_radius_m",
            wp.acceptance_radius_m,
            0.0,
            1.0e5,
        )? as f32,
        param3: 0.0,
        param4: heading,
        x: lat,
        y: lon,
        z: alt_m as f32,
        seq,
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        target_system: 0,
        target_component: 0,
        frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        current: 0,
        autocontinue: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    })
}

/// A NAV_WAYPOINT mission item (global frame) back as a local [`Waypoint`].
pub fn mission_item_to_waypoint(
    item: &MISSION_ITEM_INT_DATA,
    origin: &GeodeticOrigin,
) -> Result<Waypoint, AdapterError> {
    if item.command != MavCmd::MAV_CMD_NAV_WAYPOINT {
        return Err(AdapterError::NotAWaypoint {
            command: format!("{:?}", item.command),
        });
    }
    let alt_m = match item.frame {
        MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT => {
            f64::from(item.z)
        }
        MavFrame::MAV_FRAME_GLOBAL_INT | MavFrame::MAV_FRAME_GLOBAL => {
            f64::from(item.z) - origin.alt_amsl_m
        }
        other => {
            return Err(AdapterError::UnsupportedFrame {
                field: "MISSION_ITEM_INT.frame",
                frame: format!("{other:?}"),
                expected: "MAV_FRAME_GLOBAL_RELATIVE_ALT_INT or MAV_FRAME_GLOBAL_INT",
            });
        }
    };
    let (east_m, north_m) = origin.lat_lon_deg_e7_to_enu(item.x, item.y)?;
    let yaw_rad = if item.param4.is_nan() {
        None
    } else {
        Some(heading_deg_to_yaw_enu_rad(finite(
            "MISSION_ITEM_INT.param4",
            f64::from(item.param4),
        )?))
    };
    Ok(Waypoint {
        p_world_m: Vector3::new(east_m, north_m, finite("MISSION_ITEM_INT.z", alt_m)?),
        yaw_rad,
        hold_s: in_range(
            "MISSION_ITEM_INT.param1",
            f64::from(item.param1),
            0.0,
            1.0e6,
        )?,
        acceptance_radius_m: in_range(
            "MISSION_ITEM_INT.param2",
            f64::from(item.param2),
            0.0,
            1.0e5,
        )?,
    })
}

/// The items of a mission flying `waypoints`: item 0 is the home placeholder at the origin that
/// ArduPilot expects (it overwrites it with home), then one NAV_WAYPOINT per waypoint.
pub fn mission_items(
    waypoints: &[Waypoint],
    origin: &GeodeticOrigin,
) -> Result<Vec<MISSION_ITEM_INT_DATA>, AdapterError> {
    if waypoints.len() >= usize::from(u16::MAX) {
        return Err(AdapterError::OutOfRange {
            field: "waypoints.len()",
            value: waypoints.len() as f64,
            min: 0.0,
            max: f64::from(u16::MAX - 1),
        });
    }
    let mut items = Vec::with_capacity(waypoints.len() + 1);
    let mut home = waypoint_to_mission_item(&Waypoint::at(Vector3::zeros()), 0, origin)?;
    home.frame = MavFrame::MAV_FRAME_GLOBAL_INT;
    home.z = origin.alt_amsl_m as f32;
    home.param4 = 0.0;
    items.push(home);
    for (i, wp) in waypoints.iter().enumerate() {
        items.push(waypoint_to_mission_item(wp, i as u16 + 1, origin)?);
    }
    Ok(items)
}

/// An uploader for a mission flying `waypoints` (home placeholder first, see [`mission_items`]).
pub fn waypoint_uploader(
    config: UploaderConfig,
    waypoints: &[Waypoint],
    origin: &GeodeticOrigin,
) -> Result<MissionUploader, AdapterError> {
    let items = mission_items(waypoints, origin)?;
    let n = items.len();
    MissionUploader::new(config, MavMissionType::MAV_MISSION_TYPE_MISSION, items).map_err(|_| {
        AdapterError::OutOfRange {
            field: "waypoints.len()",
            value: n as f64,
            min: 0.0,
            max: f64::from(u16::MAX - 1),
        }
    })
}

/// The origin a SET_GPS_GLOBAL_ORIGIN sets (degE7, mm AMSL), validated.
pub fn origin_from_set_gps_global_origin(
    m: &SET_GPS_GLOBAL_ORIGIN_DATA,
) -> Result<GeodeticOrigin, AdapterError> {
    GeodeticOrigin::from_deg_e7(m.latitude, m.longitude, m.altitude)
}

/// The origin a GPS_GLOBAL_ORIGIN reports.
pub fn origin_from_gps_global_origin(
    m: &GPS_GLOBAL_ORIGIN_DATA,
) -> Result<GeodeticOrigin, AdapterError> {
    GeodeticOrigin::from_deg_e7(m.latitude, m.longitude, m.altitude)
}

/// GPS_GLOBAL_ORIGIN announcing `origin` (the vehicle's answer to SET_GPS_GLOBAL_ORIGIN).
pub fn gps_global_origin_message(origin: &GeodeticOrigin, time_usec: u64) -> DialectMessage {
    MavMessage::GPS_GLOBAL_ORIGIN(GPS_GLOBAL_ORIGIN_DATA {
        latitude: (origin.lat_deg * 1e7).round() as i32,
        longitude: (origin.lon_deg * 1e7).round() as i32,
        altitude: (origin.alt_amsl_m * 1e3).round() as i32,
        time_usec,
    })
    .into()
}

/// SET_GPS_GLOBAL_ORIGIN for `target_system` (what a companion sends before the first mission).
pub fn set_gps_global_origin_message(
    origin: &GeodeticOrigin,
    target_system: u8,
    time_usec: u64,
) -> DialectMessage {
    MavMessage::SET_GPS_GLOBAL_ORIGIN(SET_GPS_GLOBAL_ORIGIN_DATA {
        latitude: (origin.lat_deg * 1e7).round() as i32,
        longitude: (origin.lon_deg * 1e7).round() as i32,
        altitude: (origin.alt_amsl_m * 1e3).round() as i32,
        target_system,
        time_usec,
    })
    .into()
}

#[cfg(test)]
#[path = "adapter_tests.rs"]
mod tests;

/// Converts LOCAL_POSITION_NED with the latest ATTITUDE into the [`OdometrySample`] that
/// ODOMETRY would give for the same vehicle state: the fallback where a flight controller does
/// not stream ODOMETRY (ArduPilot's habit). The position goes NED → ENU as in
/// [`odometry_from_mavlink`]; the attitude's NED/FRD Euler angles become the ENU/FLU rotation
/// `Rz(π/2 − yaw) · Ry(−pitch) · Rx(roll)` (`T_enu_ned · R_ned_frd · T_frd_flu` written out).
/// Neither message carries a covariance, a reset counter or a quality (unknown, 0, unknown);
/// the velocities are left zero, as the keyframer does not use them.
pub fn odometry_from_local_position(
    lp: &super::dialect::LOCAL_POSITION_NED_DATA,
    att: &super::dialect::ATTITUDE_DATA,
) -> Result<OdometrySample, AdapterError> {
    let p_ned = Vector3::new(
        finite("LOCAL_POSITION_NED.x", f64::from(lp.x))?,
        finite("LOCAL_POSITION_NED.y", f64::from(lp.y))?,
        finite("LOCAL_POSITION_NED.z", f64::from(lp.z))?,
    );
    let roll = finite("ATTITUDE.roll", f64::from(att.roll))?;
    let pitch = finite("ATTITUDE.pitch", f64::from(att.pitch))?;
    let yaw = finite("ATTITUDE.yaw", f64::from(att.yaw))?;
    Ok(OdometrySample {
        time_s: f64::from(lp.time_boot_ms) * 1e-3,
        p_world_m: t_enu_ned() * p_ned,
        r_world_body: Rotation3::from_euler_angles(roll, -pitch, FRAC_PI_2 - yaw),
        v_body_mps: Vector3::zeros(),
        omega_body_radps: Vector3::zeros(),
        pose_covariance: None,
        reset_counter: 0,
        quality: OdometryQuality::Unknown,
    })
}

#[cfg(test)]
mod local_position_tests {
    use super::super::dialect::{ATTITUDE_DATA, LOCAL_POSITION_NED_DATA};
    use super::*;

    /// The same vehicle state as ODOMETRY (LOCAL_NED / BODY_FRD) and as LOCAL_POSITION_NED +
    /// ATTITUDE.
    fn both(
        p_ned: [f32; 3],
        rpy: [f32; 3],
        time_ms: u32,
    ) -> (ODOMETRY_DATA, LOCAL_POSITION_NED_DATA, ATTITUDE_DATA) {
        let q = UnitQuaternion::from_euler_angles(
            f64::from(rpy[0]),
            f64::from(rpy[1]),
            f64::from(rpy[2]),
        );
        let mut pose_covariance = [0.0f32; 21];
        pose_covariance[0] = f32::NAN;
        let mut velocity_covariance = [0.0f32; 21];
        velocity_covariance[0] = f32::NAN;
        let odometry = ODOMETRY_DATA {
            time_usec: u64::from(time_ms) * 1000,
            x: p_ned[0],
            y: p_ned[1],
            z: p_ned[2],
            q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
            vx: 0.0,
            vy: 0.0,
            vz: 0.0,
            rollspeed: 0.0,
            pitchspeed: 0.0,
            yawspeed: 0.0,
            pose_covariance,
            velocity_covariance,
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            reset_counter: 0,
            estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_VIO,
            quality: 0,
        };
        let lp = LOCAL_POSITION_NED_DATA {
            time_boot_ms: time_ms,
            x: p_ned[0],
            y: p_ned[1],
            z: p_ned[2],
            vx: 0.0,
            vy: 0.0,
            vz: 0.0,
        };
        let att = ATTITUDE_DATA {
            time_boot_ms: time_ms,
            roll: rpy[0],
            pitch: rpy[1],
            yaw: rpy[2],
            rollspeed: 0.0,
            pitchspeed: 0.0,
            yawspeed: 0.0,
        };
        (odometry, lp, att)
    }

    #[test]
    fn the_fallback_gives_the_sample_odometry_gives() {
        let states = [
            ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0], 0),
            ([12.5, -3.25, -10.0], [0.05, -0.1, 0.7], 12_345),
            ([-40.0, 25.0, -9.5], [-0.2, 0.15, 3.1], 987_654),
            ([3.0, 4.0, -12.0], [0.0, 0.3, -2.9], 1),
        ];
        for (p, rpy, t) in states {
            let (odometry, lp, att) = both(p, rpy, t);
            let a = odometry_from_mavlink(&odometry).unwrap();
            let b = odometry_from_local_position(&lp, &att).unwrap();
            assert!((a.time_s - b.time_s).abs() < 1e-9, "{a:?} vs {b:?}");
            assert_eq!(a.p_world_m, b.p_world_m);
            // ODOMETRY's quaternion is f32: agreement to its precision.
            let apart = (a.r_world_body.matrix() - b.r_world_body.matrix()).amax();
            assert!(apart < 1e-6, "rotations {apart} apart at {rpy:?}");
            assert!((a.yaw_rad() - b.yaw_rad()).abs() < 1e-6);
            assert_eq!(a.v_body_mps, b.v_body_mps);
            assert_eq!(a.omega_body_radps, b.omega_body_radps);
            assert_eq!(a.pose_covariance, b.pose_covariance);
            assert_eq!((a.reset_counter, a.quality), (b.reset_counter, b.quality));
        }
    }

    #[test]
    fn non_finite_values_name_their_field() {
        let (_, mut lp, att) = both([1.0, 2.0, 3.0], [0.0, 0.0, 0.0], 5);
        lp.y = f32::NAN;
        let e = odometry_from_local_position(&lp, &att).unwrap_err();
        assert!(
            matches!(
                e,
                AdapterError::NotFinite {
                    field: "LOCAL_POSITION_NED.y",
                    ..
                }
            ),
            "{e}"
        );
        let (_, lp, mut att) = both([1.0, 2.0, 3.0], [0.0, 0.0, 0.0], 5);
        att.yaw = f32::INFINITY;
        let e = odometry_from_local_position(&lp, &att).unwrap_err();
        assert!(
            matches!(
                e,
                AdapterError::NotFinite {
                    field: "ATTITUDE.yaw",
                    ..
                }
            ),
            "{e}"
        );
    }
}

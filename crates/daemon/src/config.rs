//! The daemon's configuration (`config/sightline.toml`): link, identities, rates, keyframes,
//! noise, camera, origin, goal, planner, candidate library, triggers, survey and uploads.
//! Every key is optional (a missing one takes the default written beside it in the shipped
//! file); an unknown key, a wrong type or an out-of-range value is an error naming the file, the
//! key and the value.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::DaemonError;
use sightline_core::perception::IdentificationMode;

/// The shipped default configuration.
pub const DEFAULT_TOML: &str = include_str!("../../../config/sightline.toml");

/// The link to the flight controller.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct LinkConfig {
    /// `udpin:HOST:PORT`, `udpout:HOST:PORT`, `tcp:HOST:PORT` or `serial:DEVICE:BAUD`.
    pub connect: String,
    /// Our component id (MAV_COMP_ID_PATHPLANNER = 195).
    pub compid: u8,
    /// The vehicle's system id to follow; 0 = the first autopilot heard.
    pub target_system: u8,
    /// Our heartbeat rate (Hz).
    pub heartbeat_hz: f64,
    /// The autopilot counts as lost after this long without its heartbeat (s).
    pub heartbeat_timeout_s: f64,
    /// ODOMETRY rate asked for with SET_MESSAGE_INTERVAL (Hz).
    pub odometry_hz: f64,
    /// LANDMARK_OBSERVATION rate asked for (Hz); 0 = every camera frame (the front end's rate).
    pub landmark_hz: f64,
    /// Wait this long for a COMMAND_ACK before asking again (s).
    pub command_timeout_s: f64,
    /// Ask this many times before giving up on a command.
    pub command_retries: u32,
}

impl Default for LinkConfig {
    fn default() -> Self {
        LinkConfig {
            connect: "udpout:127.0.0.1:14560".into(),
            compid: sightline_mavlink::dialect::MavComponent::MAV_COMP_ID_PATHPLANNER as u8,
            target_system: 0,
            heartbeat_hz: 1.0,
            heartbeat_timeout_s: 3.0,
            odometry_hz: 30.0,
            landmark_hz: 0.0,
            command_timeout_s: 1.0,
            command_retries: 5,
        }
    }
}

/// When an odometry sample becomes a keyframe.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct KeyframeConfig {
    /// Distance travelled since the last keyframe (m).
    pub distance_m: f64,
    /// Yaw change since the last keyframe (deg).
    pub yaw_deg: f64,
    /// Time since the last keyframe (s), once the vehicle has moved at all; 0 = off.
    pub interval_s: f64,
    /// A detection is attached to the nearest keyframe in time; older than this before the
    /// first keyframe or beyond the odometry buffer, it is dropped (s).
    pub detection_max_age_s: f64,
}

impl Default for KeyframeConfig {
    fn default() -> Self {
        KeyframeConfig {
            distance_m: 2.0,
            yaw_deg: 20.0,
            interval_s: 10.0,
            detection_max_age_s: 2.0,
        }
    }
}

/// Noise the smoother assumes where the messages do not carry it.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct NoiseConfig {
    /// Take the odometry factor's noise from the growth of ODOMETRY's pose covariance between
    /// keyframes when the message has one (the vehicle's own noise model).
    pub odometry_from_covariance: bool,
    /// Otherwise: horizontal sigma per axis, per square root of metre travelled (random walk).
    pub odometry_sigma_m_per_sqrt_m: f64,
    /// Vertical sigma per square root of metre travelled.
    pub odometry_sigma_z_m_per_sqrt_m: f64,
    /// Yaw sigma per square root of metre travelled (deg).
    pub odometry_sigma_yaw_deg_per_sqrt_m: f64,
    /// Smallest odometry sigma per position axis (m), so a standstill is not a hard constraint.
    pub odometry_floor_m: f64,
    /// Smallest odometry yaw sigma (deg).
    pub odometry_floor_yaw_deg: f64,
    /// Range sigma where a detection has no covariance (m).
    pub range_sigma_m: f64,
    /// Azimuth sigma where a detection has no covariance (deg).
    pub azimuth_sigma_deg: f64,
    /// Elevation sigma where a detection has no covariance (deg).
    pub elevation_sigma_deg: f64,
    /// Prior on the first keyframe's position, per axis (m).
    pub prior_sigma_m: f64,
    /// Prior on the first keyframe's yaw (deg).
    pub prior_sigma_yaw_deg: f64,
}

impl Default for NoiseConfig {
    fn default() -> Self {
        NoiseConfig {
            odometry_from_covariance: true,
            odometry_sigma_m_per_sqrt_m: 0.0707,
            odometry_sigma_z_m_per_sqrt_m: 0.005,
            odometry_sigma_yaw_deg_per_sqrt_m: 0.1,
            odometry_floor_m: 0.002,
            odometry_floor_yaw_deg: 0.005,
            range_sigma_m: 0.5,
            azimuth_sigma_deg: 1.0,
            elevation_sigma_deg: 1.0,
            prior_sigma_m: 0.01,
            prior_sigma_yaw_deg: 0.01,
        }
    }
}

/// The camera: its mount on the body and what the planner assumes it sees.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    /// Camera centre in the body frame (FLU, m).
    pub t_body_cam_m: [f64; 3],
    /// Optical axis tilted down from the body's x axis (deg).
    pub tilt_down_deg: f64,
    /// Roll and pitch are taken out by a gimbal (the camera is level at the body's yaw); false
    /// uses ODOMETRY's attitude for each keyframe.
    pub stabilised: bool,
    /// Half-angle of the horizontal field of view (deg).
    pub half_fov_horizontal_deg: f64,
    /// Half-angle of the vertical field of view (deg; 90 = no limit).
    pub half_fov_vertical_deg: f64,
    /// Detection range (m).
    pub max_range_m: f64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            t_body_cam_m: [0.0, 0.0, 0.0],
            tilt_down_deg: 0.0,
            stabilised: true,
            half_fov_horizontal_deg: 45.0,
            half_fov_vertical_deg: 45.0,
            max_range_m: 60.0,
        }
    }
}

/// The geodetic origin sent with SET_GPS_GLOBAL_ORIGIN when the vehicle has none.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct OriginConfig {
    /// Latitude (deg, WGS-84).
    pub lat_deg: f64,
    /// Longitude (deg).
    pub lon_deg: f64,
    /// Altitude above mean sea level (m).
    pub alt_m: f64,
    /// Send it when the vehicle reports no origin.
    pub set_if_missing: bool,
}

impl Default for OriginConfig {
    fn default() -> Self {
        OriginConfig {
            lat_deg: 32.7767,
            lon_deg: 35.0231,
            alt_m: 200.0,
            set_if_missing: true,
        }
    }
}

/// Planning: the goal, the planner and the candidate library.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct PlanningConfig {
    /// The goal in the map frame (ENU, m; z above home).
    pub goal_m: [f64; 3],
    /// `viewpoint` (default), `ideal` or `viewpoint-soft`.
    pub mode: IdentificationMode,
    /// The planner's file (relative paths from this file's folder).
    pub planner: PathBuf,
    /// The candidate library: a TOML file, or a folder whose `*.toml` are read in name order.
    pub library: PathBuf,
}

impl Default for PlanningConfig {
    fn default() -> Self {
        PlanningConfig {
            goal_m: [50.0, 40.0, 10.0],
            mode: IdentificationMode::Viewpoint,
            planner: PathBuf::from("planner.toml"),
            library: PathBuf::from("candidates/one-landmark.toml"),
        }
    }
}

/// What starts a planning cycle.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct TriggerConfig {
    /// Plan when the vehicle reaches the last item of the current mission (not of our own plan).
    pub mission_end: bool,
    /// Plan on MAV_CMD_USER_1 (31010) addressed to us.
    pub command: bool,
    /// Plan every this many seconds of vehicle time while flying; 0 = off.
    pub period_s: f64,
}

impl Default for TriggerConfig {
    fn default() -> Self {
        TriggerConfig {
            mission_end: true,
            command: true,
            period_s: 0.0,
        }
    }
}

/// A survey mission the daemon uploads and flies itself.
#[derive(Clone, Debug, Deserialize, PartialEq, Default)]
#[serde(default, deny_unknown_fields)]
pub struct SurveyConfig {
    /// A QGC WPL 110 file (relative paths from this file's folder); empty = none.
    pub mission: Option<PathBuf>,
    /// Upload it, arm, take off and fly it in AUTO as soon as the vehicle is ready.
    pub autostart: bool,
}

/// Uploads of the chosen plan and their corrections in flight.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(default, deny_unknown_fields)]
pub struct UploadConfig {
    /// Re-upload the remaining items when the map → odometry correction moves one of them by more
    /// than this (m).
    pub reupload_shift_m: f64,
    /// At most one re-upload per this much vehicle time (s).
    pub reupload_min_interval_s: f64,
    /// Mission protocol: time-out per step (s).
    pub timeout_s: f64,
    /// Mission protocol: retries per step.
    pub retries: u32,
    /// Acceptance radius of the uploaded waypoints (m); 0 = the vehicle's WPNAV_RADIUS.
    pub acceptance_radius_m: f64,
}

impl Default for UploadConfig {
    fn default() -> Self {
        UploadConfig {
            reupload_shift_m: 1.0,
            reupload_min_interval_s: 5.0,
            timeout_s: 1.5,
            retries: 5,
            acceptance_radius_m: 0.0,
        }
    }
}

/// The whole file.
#[derive(Clone, Debug, Deserialize, PartialEq, Default)]
#[serde(default, deny_unknown_fields)]
pub struct DaemonConfig {
    /// The link.
    pub link: LinkConfig,
    /// Keyframe selection.
    pub keyframes: KeyframeConfig,
    /// Noise.
    pub noise: NoiseConfig,
    /// Camera.
    pub camera: CameraConfig,
    /// Geodetic origin.
    pub origin: OriginConfig,
    /// Goal, planner, library.
    pub planning: PlanningConfig,
    /// Triggers.
    pub triggers: TriggerConfig,
    /// Survey.
    pub survey: SurveyConfig,
    /// Uploads.
    pub upload: UploadConfig,
    /// The folder relative paths are resolved from (the file's own; not a key).
    #[serde(skip)]
    pub base_dir: PathBuf,
}

fn bad(file: &str, key: &str, value: impl std::fmt::Display, why: &str) -> DaemonError {
    DaemonError::Config {
        file: file.to_string(),
        message: format!("{key} = {value}: {why}"),
    }
}

fn positive(file: &str, key: &str, v: f64) -> Result<(), DaemonError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(bad(file, key, v, "must be finite and > 0"))
    }
}

fn non_negative(file: &str, key: &str, v: f64) -> Result<(), DaemonError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(bad(file, key, v, "must be finite and >= 0"))
    }
}

impl DaemonConfig {
    /// Parses `text`; `file` names it in errors, `base_dir` resolves its relative paths.
    pub fn from_toml(file: &str, text: &str, base_dir: &Path) -> Result<Self, DaemonError> {
        let mut c: DaemonConfig = toml::from_str(text).map_err(|e| DaemonError::Config {
            file: file.to_string(),
            message: e.to_string().trim_end().to_string(),
        })?;
        c.base_dir = base_dir.to_path_buf();
        c.validate(file)?;
        Ok(c)
    }

    /// Reads and parses a file.
    pub fn load(path: &Path) -> Result<Self, DaemonError> {
        let text = std::fs::read_to_string(path).map_err(|e| DaemonError::Config {
            file: path.display().to_string(),
            message: format!("cannot read: {e}"),
        })?;
        let base = path.parent().unwrap_or(Path::new(".")).to_path_buf();
        Self::from_toml(&path.display().to_string(), &text, &base)
    }

    /// Resolves a configured path against the file's folder.
    pub fn resolve(&self, p: &Path) -> PathBuf {
        if p.is_absolute() {
            p.to_path_buf()
        } else {
            self.base_dir.join(p)
        }
    }

    /// Checks every numeric key; the error names the key and the value.
    pub fn validate(&self, file: &str) -> Result<(), DaemonError> {
        let l = &self.link;
        if l.compid == 0 {
            return Err(bad(file, "link.compid", 0, "must be 1..=255"));
        }
        positive(file, "link.heartbeat_hz", l.heartbeat_hz)?;
        positive(file, "link.heartbeat_timeout_s", l.heartbeat_timeout_s)?;
        positive(file, "link.odometry_hz", l.odometry_hz)?;
        non_negative(file, "link.landmark_hz", l.landmark_hz)?;
        positive(file, "link.command_timeout_s", l.command_timeout_s)?;
        let k = &self.keyframes;
        positive(file, "keyframes.distance_m", k.distance_m)?;
        positive(file, "keyframes.yaw_deg", k.yaw_deg)?;
        non_negative(file, "keyframes.interval_s", k.interval_s)?;
        positive(file, "keyframes.detection_max_age_s", k.detection_max_age_s)?;
        let n = &self.noise;
        for (key, v) in [
            (
                "noise.odometry_sigma_m_per_sqrt_m",
                n.odometry_sigma_m_per_sqrt_m,
            ),
            (
                "noise.odometry_sigma_z_m_per_sqrt_m",
                n.odometry_sigma_z_m_per_sqrt_m,
            ),
            (
                "noise.odometry_sigma_yaw_deg_per_sqrt_m",
                n.odometry_sigma_yaw_deg_per_sqrt_m,
            ),
            ("noise.odometry_floor_m", n.odometry_floor_m),
            ("noise.odometry_floor_yaw_deg", n.odometry_floor_yaw_deg),
            ("noise.range_sigma_m", n.range_sigma_m),
            ("noise.azimuth_sigma_deg", n.azimuth_sigma_deg),
            ("noise.elevation_sigma_deg", n.elevation_sigma_deg),
            ("noise.prior_sigma_m", n.prior_sigma_m),
            ("noise.prior_sigma_yaw_deg", n.prior_sigma_yaw_deg),
        ] {
            positive(file, key, v)?;
        }
        let c = &self.camera;
        for (i, v) in c.t_body_cam_m.iter().enumerate() {
            if !v.is_finite() {
                return Err(bad(
                    file,
                    &format!("camera.t_body_cam_m[{i}]"),
                    v,
                    "must be finite",
                ));
            }
        }
        if !(c.tilt_down_deg.is_finite() && c.tilt_down_deg.abs() <= 90.0) {
            return Err(bad(
                file,
                "camera.tilt_down_deg",
                c.tilt_down_deg,
                "must be in [-90, 90]",
            ));
        }
        positive(
            file,
            "camera.half_fov_horizontal_deg",
            c.half_fov_horizontal_deg,
        )?;
        positive(
            file,
            "camera.half_fov_vertical_deg",
            c.half_fov_vertical_deg,
        )?;
        positive(file, "camera.max_range_m", c.max_range_m)?;
        let o = &self.origin;
        if !(o.lat_deg.is_finite() && o.lat_deg.abs() <= 89.0) {
            return Err(bad(
                file,
                "origin.lat_deg",
                o.lat_deg,
                "must be in [-89, 89]",
            ));
        }
        if !(o.lon_deg.is_finite() && o.lon_deg.abs() <= 180.0) {
            return Err(bad(
                file,
                "origin.lon_deg",
                o.lon_deg,
                "must be in [-180, 180]",
            ));
        }
        if !(o.alt_m.is_finite() && (-1.0e4..=1.0e5).contains(&o.alt_m)) {
            return Err(bad(
                file,
                "origin.alt_m",
                o.alt_m,
                "must be in [-10000, 100000]",
            ));
        }
        for (i, v) in self.planning.goal_m.iter().enumerate() {
            if !v.is_finite() {
                return Err(bad(
                    file,
                    &format!("planning.goal_m[{i}]"),
                    v,
                    "must be finite",
                ));
            }
        }
        non_negative(file, "triggers.period_s", self.triggers.period_s)?;
        let u = &self.upload;
        positive(file, "upload.reupload_shift_m", u.reupload_shift_m)?;
        non_negative(
            file,
            "upload.reupload_min_interval_s",
            u.reupload_min_interval_s,
        )?;
        positive(file, "upload.timeout_s", u.timeout_s)?;
        non_negative(file, "upload.acceptance_radius_m", u.acceptance_radius_m)?;
        if self.survey.autostart && self.survey.mission.is_none() {
            return Err(bad(
                file,
                "survey.autostart",
                true,
                "needs survey.mission (a QGC WPL 110 file)",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<DaemonConfig, DaemonError> {
        DaemonConfig::from_toml("test.toml", text, Path::new("config"))
    }

    #[test]
    fn shipped_file_parses_and_equals_the_defaults_it_documents() {
        let c = parse(DEFAULT_TOML).unwrap();
        let d = DaemonConfig {
            base_dir: PathBuf::from("config"),
            ..DaemonConfig::default()
        };
        assert_eq!(
            c, d,
            "config/sightline.toml and the built-in defaults disagree"
        );
    }

    #[test]
    fn an_empty_file_takes_the_defaults() {
        assert_eq!(parse("").unwrap().link.compid, 195);
    }

    #[test]
    fn errors_name_the_file_key_and_value() {
        let e = parse("[link]\ncompid = \"x\"\n").unwrap_err().to_string();
        assert!(
            e.contains("test.toml") && e.contains("compid") && e.contains("x"),
            "{e}"
        );
        let e = parse("[keyframes]\ndistance_m = -1.0\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("keyframes.distance_m = -1"), "{e}");
        let e = parse("[upload]\nreupload_shift = 2.0\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("reupload_shift"), "{e}");
        let e = parse("[planning]\nmode = \"psychic\"\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("psychic"), "{e}");
        let e = parse("[origin]\nlat_deg = 95.0\n").unwrap_err().to_string();
        assert!(e.contains("origin.lat_deg = 95"), "{e}");
        let e = parse("[survey]\nautostart = true\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("survey.autostart"), "{e}");
        let e = DaemonConfig::load(Path::new("/nonexistent/s.toml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/s.toml"), "{e}");
    }
}

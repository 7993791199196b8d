//! Scenario files: the world, the SLAM leg, the candidates and the sensor/noise models, in TOML,
//! validated on load with errors that name the key.

use nalgebra::Vector3;
use serde::Deserialize;

use super::error::ScenarioError;

/// The built-in one-landmark scenario (docs/design.md §5).
pub const ONE_LANDMARK_TOML: &str = include_str!("../../../../config/scenarios/one-landmark.toml");
/// The built-in multiple-landmark scenario (docs/design.md §5).
pub const MULTI_LANDMARK_TOML: &str =
    include_str!("../../../../config/scenarios/multi-landmark.toml");

/// A landmark of the world.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LandmarkConfig {
    /// Position in the world frame (ENU), metres.
    pub p_world: [f64; 3],
}

/// The SLAM leg flown before the planning point.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct LegConfig {
    /// Waypoints `[x, y]` (ENU metres) at the flight altitude; the first is the start, the last the
    /// planning point.
    pub waypoints: Vec<[f64; 2]>,
}

/// A candidate trajectory from the planning point to the goal.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CandidateConfig {
    /// Name, used as the key in reports ("T1", "T2").
    pub name: String,
    /// Waypoints `[x, y]` (ENU metres) after the planning point, at the flight altitude.
    pub waypoints: Vec<[f64; 2]>,
}

/// The forward camera with its range sensor (level, at the body origin).
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Half-angle of the horizontal field of view, degrees.
    pub fov_horizontal_half_deg: f64,
    /// Half-angle of the vertical field of view, degrees.
    pub fov_vertical_half_deg: f64,
    /// Detection range, metres.
    pub range_max_m: f64,
}

/// Measurement and prior noise.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct NoiseConfig {
    /// Odometry sigma per position axis, per metre travelled between keyframes.
    pub odometry_sigma_m_per_m: f64,
    /// Odometry yaw sigma per metre travelled, degrees.
    pub odometry_sigma_yaw_deg_per_m: f64,
    /// Range sigma, metres.
    pub range_sigma_m: f64,
    /// Azimuth sigma, degrees.
    pub azimuth_sigma_deg: f64,
    /// Elevation sigma, degrees.
    pub elevation_sigma_deg: f64,
    /// Prior sigma on the first pose's position, per axis, metres.
    pub prior_sigma_m: f64,
    /// Prior sigma on the first pose's yaw, degrees.
    pub prior_sigma_yaw_deg: f64,
}

/// Reality's re-identification model (the simulated front end).
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct IdentificationConfig {
    /// Half-angle of the cone of identification, degrees (split horizontal/vertical test).
    pub r_imp_deg: f64,
}

/// A whole scenario file.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ScenarioConfig {
    /// Scenario name, reported in the table and the JSON.
    pub name: String,
    /// Seed of every random draw (measurement noise).
    pub seed: u64,
    /// Flight altitude, metres above the ground plane z = 0.
    pub altitude_m: f64,
    /// Distance between keyframes along the path, metres.
    pub keyframe_spacing_m: f64,
    /// Goal `[x, y]` (ENU metres) at the flight altitude.
    pub goal: [f64; 2],
    /// The landmarks.
    pub landmarks: Vec<LandmarkConfig>,
    /// The SLAM leg.
    pub slam_leg: LegConfig,
    /// The candidate trajectories.
    pub candidates: Vec<CandidateConfig>,
    /// The camera.
    pub camera: CameraConfig,
    /// Noise models.
    pub noise: NoiseConfig,
    /// Reality's identification model.
    pub identification: IdentificationConfig,
}

fn invalid(key: impl Into<String>, message: impl Into<String>) -> ScenarioError {
    ScenarioError::Config {
        key: key.into(),
        message: message.into(),
    }
}

fn positive(key: &str, v: f64) -> Result<(), ScenarioError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(key, format!("must be finite and > 0, got {v}")))
    }
}

fn finite_all(key: &str, vs: &[f64]) -> Result<(), ScenarioError> {
    match vs.iter().find(|v| !v.is_finite()) {
        Some(v) => Err(invalid(key, format!("must be finite, got {v}"))),
        None => Ok(()),
    }
}

fn check_path(
    key: &str,
    start: Option<[f64; 2]>,
    waypoints: &[[f64; 2]],
    min: usize,
) -> Result<(), ScenarioError> {
    if waypoints.len() < min {
        return Err(invalid(
            key,
            format!("needs at least {min} waypoint(s), got {}", waypoints.len()),
        ));
    }
    let mut prev = start;
    for (i, w) in waypoints.iter().enumerate() {
        finite_all(&format!("{key}[{i}]"), w)?;
        if let Some(p) = prev
            && (p[0] - w[0]).hypot(p[1] - w[1]) < 1e-9
        {
            return Err(invalid(
                format!("{key}[{i}]"),
                format!("repeats the previous point {w:?}"),
            ));
        }
        prev = Some(*w);
    }
    Ok(())
}

impl ScenarioConfig {
    /// Parses and validates a scenario from TOML text.
    pub fn from_toml(text: &str) -> Result<Self, ScenarioError> {
        let cfg: ScenarioConfig =
            toml::from_str(text).map_err(|e| ScenarioError::Parse(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// A built-in scenario by name (`one-landmark`, `multi-landmark`).
    pub fn builtin(name: &str) -> Option<Self> {
        let text = match name {
            "one-landmark" => ONE_LANDMARK_TOML,
            "multi-landmark" => MULTI_LANDMARK_TOML,
            _ => return None,
        };
        // The built-in files are tested to parse; a failure here is a build defect.
        Self::from_toml(text).ok()
    }

    /// Checks every value; the error names the offending key.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        if self.name.trim().is_empty() {
            return Err(invalid("name", "must not be empty"));
        }
        positive("altitude_m", self.altitude_m)?;
        positive("keyframe_spacing_m", self.keyframe_spacing_m)?;
        finite_all("goal", &self.goal)?;
        if self.landmarks.is_empty() {
            return Err(invalid("landmarks", "needs at least one landmark"));
        }
        for (i, l) in self.landmarks.iter().enumerate() {
            finite_all(&format!("landmarks[{i}].p_world"), &l.p_world)?;
        }
        check_path("slam_leg.waypoints", None, &self.slam_leg.waypoints, 2)?;
        let planning_point = *self
            .slam_leg
            .waypoints
            .last()
            .expect("checked: at least two waypoints");
        if self.candidates.is_empty() {
            return Err(invalid("candidates", "needs at least one candidate"));
        }
        for (i, c) in self.candidates.iter().enumerate() {
            let key = format!("candidates[{i}]");
            if c.name.trim().is_empty() {
                return Err(invalid(format!("{key}.name"), "must not be empty"));
            }
            if self.candidates[..i].iter().any(|o| o.name == c.name) {
                return Err(invalid(
                    format!("{key}.name"),
                    format!("duplicate candidate name {:?}", c.name),
                ));
            }
            check_path(
                &format!("{key}.waypoints"),
                Some(planning_point),
                &c.waypoints,
                1,
            )?;
        }
        let cam = &self.camera;
        for (key, v) in [
            (
                "camera.fov_horizontal_half_deg",
                cam.fov_horizontal_half_deg,
            ),
            ("camera.fov_vertical_half_deg", cam.fov_vertical_half_deg),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 180.0) {
                return Err(invalid(key, format!("must be in (0, 180], got {v}")));
            }
        }
        positive("camera.range_max_m", cam.range_max_m)?;
        let n = &self.noise;
        positive("noise.odometry_sigma_m_per_m", n.odometry_sigma_m_per_m)?;
        positive(
            "noise.odometry_sigma_yaw_deg_per_m",
            n.odometry_sigma_yaw_deg_per_m,
        )?;
        positive("noise.range_sigma_m", n.range_sigma_m)?;
        positive("noise.azimuth_sigma_deg", n.azimuth_sigma_deg)?;
        positive("noise.elevation_sigma_deg", n.elevation_sigma_deg)?;
        positive("noise.prior_sigma_m", n.prior_sigma_m)?;
        positive("noise.prior_sigma_yaw_deg", n.prior_sigma_yaw_deg)?;
        let r = self.identification.r_imp_deg;
        if !(r.is_finite() && r > 0.0 && r <= 180.0) {
            return Err(invalid(
                "identification.r_imp_deg",
                format!("must be in (0, 180], got {r}"),
            ));
        }
        Ok(())
    }

    /// A 2-D waypoint lifted to the flight altitude.
    pub fn at_altitude(&self, xy: [f64; 2]) -> Vector3<f64> {
        Vector3::new(xy[0], xy[1], self.altitude_m)
    }

    /// The planning point: the SLAM leg's last waypoint, at altitude.
    pub fn planning_point(&self) -> Vector3<f64> {
        self.at_altitude(
            *self
                .slam_leg
                .waypoints
                .last()
                .expect("validated: at least two waypoints"),
        )
    }

    /// The goal at altitude.
    pub fn goal_world(&self) -> Vector3<f64> {
        self.at_altitude(self.goal)
    }

    /// Landmark positions in the world frame.
    pub fn landmarks_world(&self) -> Vec<Vector3<f64>> {
        self.landmarks
            .iter()
            .map(|l| Vector3::from(l.p_world))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_scenarios_parse_with_the_design_geometry() {
        let one = ScenarioConfig::builtin("one-landmark").unwrap();
        assert_eq!(one.landmarks.len(), 1);
        assert_eq!(one.planning_point(), Vector3::new(200.0, -20.0, 10.0));
        let multi = ScenarioConfig::builtin("multi-landmark").unwrap();
        assert_eq!(multi.landmarks.len(), 4);
        assert_eq!(multi.slam_leg.waypoints[0], [-40.0, -20.0]);
        assert_eq!(one.candidates, multi.candidates);
        assert!(ScenarioConfig::builtin("nope").is_none());
    }

    #[test]
    fn validation_errors_name_the_key() {
        let bad = ONE_LANDMARK_TOML.replace("range_max_m = 60.0", "range_max_m = -3.0");
        let err = ScenarioConfig::from_toml(&bad).unwrap_err().to_string();
        assert!(
            err.contains("camera.range_max_m") && err.contains("-3"),
            "{err}"
        );

        let bad = ONE_LANDMARK_TOML.replace("name = \"T2\"", "name = \"T1\"");
        let err = ScenarioConfig::from_toml(&bad).unwrap_err().to_string();
        assert!(err.contains("candidates[1].name"), "{err}");

        let bad = ONE_LANDMARK_TOML.replace("r_imp_deg = 35.0", "r_imp_deg = 35.0\nextra = 1");
        let err = ScenarioConfig::from_toml(&bad).unwrap_err().to_string();
        assert!(err.contains("extra"), "{err}");

        let bad =
            ONE_LANDMARK_TOML.replace("waypoints = [[200.0, 20.0]", "waypoints = [[200.0, -20.0]");
        let err = ScenarioConfig::from_toml(&bad).unwrap_err().to_string();
        assert!(err.contains("candidates[0].waypoints[0]"), "{err}");
    }
}

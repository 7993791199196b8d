//! Candidate trajectories: named waypoint lists or control sequences, and their expansion into
//! look-ahead steps by the motion model.

use nalgebra::{Rotation3, Vector3};

use super::error::PlanError;
use crate::estimation::UavPose;

/// One look-ahead step as a control: the motion in the body frame of the previous pose (FLU)
/// and the yaw change.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Control {
    /// Forward, metres.
    pub forward_m: f64,
    /// Left, metres.
    pub left_m: f64,
    /// Up, metres.
    pub up_m: f64,
    /// Yaw change, radians (positive left).
    pub yaw_rad: f64,
}

impl Default for Control {
    fn default() -> Self {
        Control {
            forward_m: 0.0,
            left_m: 0.0,
            up_m: 0.0,
            yaw_rad: 0.0,
        }
    }
}

/// A named candidate: either world-frame (ENU) waypoints, flown in straight lines from the current
/// pose with the camera looking along the direction of flight, or one control per look-ahead step.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Candidate {
    /// Name used in reports ("T1").
    pub name: String,
    /// Waypoints `[x, y, z]`, metres, world frame.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub waypoints: Vec<[f64; 3]>,
    /// Controls, one per step.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub controls: Vec<Control>,
    /// The generator family that produced it (`direct`, `detour`, `revisit`, `sampled`), so a
    /// decision can be explained; absent in hand-written libraries.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub family: Option<String>,
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct CandidateFile {
    candidate: Vec<Candidate>,
    /// The generator's recorded settings (`sightline candidates generate`): kept for people,
    /// not used by the planner.
    #[serde(default)]
    #[allow(dead_code)]
    generator: Option<toml::Table>,
}

/// Parses a TOML candidate library: `[[candidate]]` tables with `name` and `waypoints` or `controls`.
pub fn parse_candidates_toml(text: &str) -> Result<Vec<Candidate>, PlanError> {
    let f: CandidateFile = toml::from_str(text).map_err(|e| PlanError::Parse(e.to_string()))?;
    validate_all(&f.candidate)?;
    Ok(f.candidate)
}

/// Parses a JSON candidate library: `{"candidate": [{"name": ..., "waypoints": [[x, y, z], ...]}]}`
/// or a bare array of candidates.
pub fn parse_candidates_json(text: &str) -> Result<Vec<Candidate>, PlanError> {
    let v: Vec<Candidate> = match serde_json::from_str::<CandidateFile>(text) {
        Ok(f) => f.candidate,
        Err(_) => serde_json::from_str(text).map_err(|e| PlanError::Parse(e.to_string()))?,
    };
    validate_all(&v)?;
    Ok(v)
}

fn validate_all(c: &[Candidate]) -> Result<(), PlanError> {
    c.iter().try_for_each(Candidate::validate)
}

/// Most look-ahead poses a waypoint candidate may expand to (2,000 km at 2 m steps; the
/// libraries' candidates are a few hundred metres, the benchmarks' surveys tens of kilometres).
pub const MAX_LOOKAHEAD_POSES: usize = 1_000_000;

impl Candidate {
    /// A waypoint candidate.
    pub fn from_waypoints(name: impl Into<String>, waypoints: Vec<[f64; 3]>) -> Self {
        Candidate {
            name: name.into(),
            waypoints,
            controls: Vec::new(),
            family: None,
        }
    }

    /// A control candidate.
    pub fn from_controls(name: impl Into<String>, controls: Vec<Control>) -> Self {
        Candidate {
            name: name.into(),
            waypoints: Vec::new(),
            controls,
            family: None,
        }
    }

    /// Exactly one of waypoints and controls, all finite.
    pub fn validate(&self) -> Result<(), PlanError> {
        let bad = |why: String| PlanError::InvalidCandidate {
            name: self.name.clone(),
            why,
        };
        match (self.waypoints.is_empty(), self.controls.is_empty()) {
            (true, true) => return Err(bad("has neither waypoints nor controls".into())),
            (false, false) => return Err(bad("has both waypoints and controls; give one".into())),
            _ => {}
        }
        for (i, w) in self.waypoints.iter().enumerate() {
            if w.iter().any(|v| !v.is_finite()) {
                return Err(bad(format!("waypoints[{i}] = {w:?} is not finite")));
            }
        }
        for (i, c) in self.controls.iter().enumerate() {
            if ![c.forward_m, c.left_m, c.up_m, c.yaw_rad]
                .iter()
                .all(|v| v.is_finite())
            {
                return Err(bad(format!("controls[{i}] = {c:?} is not finite")));
            }
        }
        Ok(())
    }

    /// Nominal look-ahead poses from `start` (noise-free motion model). Waypoints: poses every
    /// `step_length_m` of path length, plus the last waypoint itself; yaw along the horizontal
    /// direction of travel (kept through vertical segments). Controls: one pose per control.
    pub fn expand(&self, start: &UavPose, step_length_m: f64) -> Result<Vec<UavPose>, PlanError> {
        self.validate()?;
        if !(step_length_m.is_finite() && step_length_m > 0.0) {
            return Err(PlanError::InvalidParam {
                field: "step_length_m",
                value: step_length_m.to_string(),
                why: "must be finite and > 0",
            });
        }
        let level = |p: Vector3<f64>, yaw: f64| UavPose::new(p, yaw);
        let mut out = Vec::new();
        if !self.controls.is_empty() {
            let mut x = level(start.p_world, start.yaw_rad);
            for c in &self.controls {
                let r = Rotation3::from_axis_angle(&Vector3::z_axis(), x.yaw_rad);
                x = level(
                    x.p_world + r * Vector3::new(c.forward_m, c.left_m, c.up_m),
                    x.yaw_rad + c.yaw_rad,
                );
                out.push(x);
            }
            return Ok(out);
        }
        let mut from = start.p_world;
        let mut yaw = start.yaw_rad;
        // Arc length of the segment start and of the next pose along the whole polyline.
        let (mut s0, mut next_s) = (0.0, step_length_m);
        let eps = 1e-9 * step_length_m;
        for w in &self.waypoints {
            let to = Vector3::from(*w);
            let seg = to - from;
            let len = seg.norm();
            if seg.x.hypot(seg.y) > 1e-9 {
                yaw = seg.y.atan2(seg.x);
            }
            // A start far from the candidate (a corrupt estimate, a map frame far from the
            // library's) would otherwise expand without bound (found by fuzzing the daemon).
            let poses = ((s0 + len - next_s) / step_length_m).ceil();
            if poses > (MAX_LOOKAHEAD_POSES - out.len()) as f64 {
                return Err(PlanError::InvalidCandidate {
                    name: self.name.clone(),
                    why: format!(
                        "its path from the start ({:.1}, {:.1}, {:.1}) needs {poses:.3e} poses at \
                         {step_length_m} m, more than {MAX_LOOKAHEAD_POSES}",
                        start.p_world.x, start.p_world.y, start.p_world.z
                    ),
                });
            }
            while next_s < s0 + len - eps {
                out.push(level(from + seg * ((next_s - s0) / len), yaw));
                next_s += step_length_m;
            }
            s0 += len;
            from = to;
        }
        let last = Vector3::from(*self.waypoints.last().expect("validated non-empty"));
        if out
            .last()
            .is_none_or(|p| (p.p_world - last).norm() > 1e-9 * step_length_m)
        {
            out.push(level(last, yaw));
        }
        Ok(out)
    }
}

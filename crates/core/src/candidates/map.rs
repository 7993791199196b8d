//! The map the generator reads (`--map MAP.json`): what the daemon or `scenario` knows at the
//! planning point — landmark estimates and the positions they were identified from (their
//! preserved LOS), in the map frame (ENU metres).

use nalgebra::Vector3;

use super::GenerateError;

/// One mapped landmark.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MappedLandmark {
    /// The map's identity of the landmark (the smoother's landmark key number).
    pub id: u64,
    /// Estimated position, map frame, metres.
    pub p_map: [f64; 3],
    /// sqrt of the trace of its marginal position covariance, metres, when known: revisits go
    /// to the best-known landmarks first.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sqrt_trace_m: Option<f64>,
    /// Estimated positions of the keyframes at which it was identified. Each preserved LOS is
    /// `p_map − seen_from[i]`.
    pub seen_from: Vec<[f64; 3]>,
}

/// The planning point's pose, when known (its yaw is the heading the candidates start from).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanningPose {
    /// Estimated position, map frame, metres.
    pub p_map: [f64; 3],
    /// Estimated yaw, ENU radians (0 = east, counter-clockwise).
    pub yaw_rad: f64,
}

/// The whole map file.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanningMap {
    /// Where the map was taken, if known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub planning_pose: Option<PlanningPose>,
    /// The landmarks, in identity order.
    pub landmarks: Vec<MappedLandmark>,
}

fn finite(field: String, v: &[f64]) -> Result<(), GenerateError> {
    match v.iter().find(|x| !x.is_finite()) {
        Some(x) => Err(GenerateError::Invalid {
            field,
            value: x.to_string(),
            why: "must be finite",
        }),
        None => Ok(()),
    }
}

impl PlanningMap {
    /// Parses and validates a map from JSON text.
    pub fn from_json(text: &str) -> Result<Self, GenerateError> {
        let map: PlanningMap =
            serde_json::from_str(text).map_err(|e| GenerateError::Parse(e.to_string()))?;
        map.validate()?;
        Ok(map)
    }

    /// Every value finite; the error names the field.
    pub fn validate(&self) -> Result<(), GenerateError> {
        if let Some(p) = &self.planning_pose {
            finite("planning_pose.p_map".into(), &p.p_map)?;
            finite("planning_pose.yaw_rad".into(), &[p.yaw_rad])?;
        }
        for (i, l) in self.landmarks.iter().enumerate() {
            finite(format!("landmarks[{i}].p_map"), &l.p_map)?;
            if let Some(s) = l.sqrt_trace_m {
                finite(format!("landmarks[{i}].sqrt_trace_m"), &[s])?;
            }
            for (k, s) in l.seen_from.iter().enumerate() {
                finite(format!("landmarks[{i}].seen_from[{k}]"), s)?;
            }
        }
        Ok(())
    }
}

impl MappedLandmark {
    /// The estimated position as a vector.
    pub fn position(&self) -> Vector3<f64> {
        Vector3::from(self.p_map)
    }
}

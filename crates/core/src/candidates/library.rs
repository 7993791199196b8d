//! The generated library as the TOML the daemon reads (`[[candidate]]` with `name`, `family` and
//! `waypoints` in the map frame), with the generator's settings recorded in `[generator]`.

use std::collections::BTreeMap;

use super::GenerateError;
use super::params::GeneratorParams;
use crate::planning::{Candidate, parse_candidates_toml};

/// The inputs and settings a library was generated with, so that it can be generated again.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeneratorRecord {
    /// The planning point, map frame, metres.
    pub from: [f64; 3],
    /// The goal, map frame, metres.
    pub to: [f64; 3],
    /// The heading at the planning point, degrees, when it was known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_yaw_deg: Option<f64>,
    /// The map file the revisits came from, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub map: Option<String>,
    /// Proposals dropped, by reason.
    #[serde(default)]
    pub dropped: BTreeMap<String, usize>,
    /// Every setting.
    pub settings: GeneratorParams,
}

/// A library file.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Library {
    /// How it was generated.
    pub generator: GeneratorRecord,
    /// The candidates.
    pub candidate: Vec<Candidate>,
}

impl Library {
    /// The TOML text, with a comment saying what it is; the daemon's parser reads it back.
    pub fn to_toml(&self) -> Result<String, GenerateError> {
        let body = toml::to_string(self).map_err(|e| GenerateError::Parse(e.to_string()))?;
        let text = format!(
            "# Candidate library written by `sightline candidates generate`: waypoints [x, y, z] in the\n\
             # map frame (ENU metres), flown from the planning point; [generator] records the settings.\n{body}"
        );
        // What we write must be what the planner reads.
        parse_candidates_toml(&text).map_err(|e| GenerateError::Parse(e.to_string()))?;
        Ok(text)
    }

    /// Parses a library written by [`Library::to_toml`].
    pub fn from_toml(text: &str) -> Result<Self, GenerateError> {
        toml::from_str(text).map_err(|e| GenerateError::Parse(e.to_string()))
    }
}

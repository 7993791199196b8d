//! The generator's settings: which families, how many candidates, the vehicle's limits and the
//! sensor the revisits are shaped for. Recorded in every generated library.

use super::GenerateError;

/// A family of candidates, named in the output so that a decision can be explained.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum Family {
    /// The straight line to the goal.
    Direct,
    /// Left and right of the straight line through one via point at several offsets.
    Detour,
    /// Past mapped landmarks along directions they were already seen from.
    Revisit,
    /// Smooth paths through sampled via points, for the rest.
    Sampled,
}

impl Family {
    /// Every family, in the order the generator fills the library.
    pub const ALL: [Family; 4] = [
        Family::Direct,
        Family::Revisit,
        Family::Detour,
        Family::Sampled,
    ];

    /// The name used in files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Family::Direct => "direct",
            Family::Detour => "detour",
            Family::Revisit => "revisit",
            Family::Sampled => "sampled",
        }
    }
}

impl std::str::FromStr for Family {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Family::ALL
            .into_iter()
            .find(|f| f.name() == s)
            .ok_or_else(|| {
                format!("unknown family {s:?}: expected direct, detour, revisit or sampled")
            })
    }
}

/// What the vehicle can fly. Every generated candidate respects all of it.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VehicleLimits {
    /// Cruise speed the mission is flown at, m/s.
    pub speed_m_s: f64,
    /// Largest speed the vehicle may fly, m/s (the cruise speed must not exceed it).
    pub max_speed_m_s: f64,
    /// Flight time available for the candidate at cruise speed, s (a length budget).
    pub endurance_s: f64,
    /// Largest path length, metres (the other length budget).
    pub max_length_m: f64,
    /// Steepest climb or descent of a segment, degrees from the horizontal.
    pub max_climb_deg: f64,
    /// Largest heading change at a waypoint, degrees (the start counts, from the current yaw).
    pub max_turn_deg: f64,
    /// Lowest allowed altitude (map-frame z), metres.
    pub altitude_min_m: f64,
    /// Highest allowed altitude (map-frame z), metres.
    pub altitude_max_m: f64,
}

impl Default for VehicleLimits {
    fn default() -> Self {
        VehicleLimits {
            speed_m_s: 5.0,
            max_speed_m_s: 15.0,
            endurance_s: 240.0,
            max_length_m: 1500.0,
            max_climb_deg: 30.0,
            max_turn_deg: 120.0,
            altitude_min_m: 2.0,
            altitude_max_m: 120.0,
        }
    }
}

/// The sensor the revisits are shaped for (the planner's camera and cone).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorModel {
    /// Detection range, metres.
    pub range_m: f64,
    /// Vertical half field of view, degrees.
    pub half_fov_vertical_deg: f64,
    /// Half-angle of the cone of identification, degrees.
    pub r_imp_deg: f64,
}

impl Default for SensorModel {
    fn default() -> Self {
        SensorModel {
            range_m: 60.0,
            half_fov_vertical_deg: 45.0,
            r_imp_deg: 35.0,
        }
    }
}

/// Everything the generator needs besides the endpoints and the map.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GeneratorParams {
    /// How many candidates to write (fewer when the families cannot fill it).
    pub count: usize,
    /// Seed of the sampled family.
    pub seed: u64,
    /// The families to generate, in filling order.
    pub families: Vec<Family>,
    /// Lateral offsets of the detours, metres (each gives one left and one right).
    pub detour_offsets_m: Vec<f64>,
    /// Most single-landmark revisits (best-known landmarks first); a chain past all of them
    /// comes in addition when there are two or more.
    pub max_revisits: usize,
    /// A revisit flies towards the landmark along a preserved LOS from this fraction of the
    /// sensor range ...
    pub revisit_far_fraction: f64,
    /// ... to this fraction of it.
    pub revisit_near_fraction: f64,
    /// A candidate's length may be at most this multiple of the straight distance (besides the
    /// vehicle's own budget).
    pub length_factor: f64,
    /// Two candidates closer than this everywhere (at equal fractions of their length) are one,
    /// metres.
    pub dedup_tolerance_m: f64,
    /// Where a turn exceeds the limit it is split by a waypoint this far along the halfway
    /// heading, metres.
    pub turn_split_m: f64,
    /// Sampled paths take between one and this many via points.
    pub max_via_points: usize,
    /// Vehicle limits.
    pub limits: VehicleLimits,
    /// Sensor model.
    pub sensor: SensorModel,
}

impl Default for GeneratorParams {
    fn default() -> Self {
        GeneratorParams {
            count: 12,
            seed: 0,
            families: Family::ALL.to_vec(),
            detour_offsets_m: vec![30.0, 60.0],
            max_revisits: 3,
            revisit_far_fraction: 0.8,
            revisit_near_fraction: 0.3,
            length_factor: 3.0,
            dedup_tolerance_m: 5.0,
            turn_split_m: 15.0,
            max_via_points: 3,
            limits: VehicleLimits::default(),
            sensor: SensorModel::default(),
        }
    }
}

fn check(field: &str, v: f64, ok: bool, why: &'static str) -> Result<(), GenerateError> {
    if ok && v.is_finite() {
        Ok(())
    } else {
        Err(GenerateError::Invalid {
            field: field.to_string(),
            value: v.to_string(),
            why,
        })
    }
}

impl GeneratorParams {
    /// Checks every field; the error names the field and the value.
    pub fn validate(&self) -> Result<(), GenerateError> {
        if self.count == 0 {
            return Err(GenerateError::Invalid {
                field: "count".into(),
                value: "0".into(),
                why: "must be >= 1",
            });
        }
        if self.families.is_empty() {
            return Err(GenerateError::Invalid {
                field: "families".into(),
                value: "[]".into(),
                why: "needs at least one family",
            });
        }
        for (i, o) in self.detour_offsets_m.iter().enumerate() {
            check(
                &format!("detour_offsets_m[{i}]"),
                *o,
                *o > 0.0,
                "must be > 0",
            )?;
        }
        let (far, near) = (self.revisit_far_fraction, self.revisit_near_fraction);
        check(
            "revisit_far_fraction",
            far,
            far > 0.0 && far <= 1.0,
            "must be in (0, 1]",
        )?;
        check(
            "revisit_near_fraction",
            near,
            near > 0.0 && near < far,
            "must be in (0, revisit_far_fraction)",
        )?;
        let f = self.length_factor;
        check("length_factor", f, f >= 1.0, "must be >= 1")?;
        let d = self.dedup_tolerance_m;
        check("dedup_tolerance_m", d, d >= 0.0, "must be >= 0")?;
        check(
            "turn_split_m",
            self.turn_split_m,
            self.turn_split_m > 0.0,
            "must be > 0",
        )?;
        if self.max_via_points == 0 {
            return Err(GenerateError::Invalid {
                field: "max_via_points".into(),
                value: "0".into(),
                why: "must be >= 1",
            });
        }
        let l = &self.limits;
        check(
            "limits.speed_m_s",
            l.speed_m_s,
            l.speed_m_s > 0.0,
            "must be > 0",
        )?;
        check(
            "limits.max_speed_m_s",
            l.max_speed_m_s,
            l.max_speed_m_s >= l.speed_m_s,
            "must be >= limits.speed_m_s",
        )?;
        check(
            "limits.endurance_s",
            l.endurance_s,
            l.endurance_s > 0.0,
            "must be > 0",
        )?;
        check(
            "limits.max_length_m",
            l.max_length_m,
            l.max_length_m > 0.0,
            "must be > 0",
        )?;
        check(
            "limits.max_climb_deg",
            l.max_climb_deg,
            l.max_climb_deg > 0.0 && l.max_climb_deg <= 90.0,
            "must be in (0, 90]",
        )?;
        check(
            "limits.max_turn_deg",
            l.max_turn_deg,
            l.max_turn_deg >= 60.0 && l.max_turn_deg <= 180.0,
            "must be in [60, 180]",
        )?;
        check(
            "limits.altitude_max_m",
            l.altitude_max_m,
            l.altitude_max_m > l.altitude_min_m && l.altitude_min_m.is_finite(),
            "must be > limits.altitude_min_m",
        )?;
        let s = &self.sensor;
        check("sensor.range_m", s.range_m, s.range_m > 0.0, "must be > 0")?;
        check(
            "sensor.half_fov_vertical_deg",
            s.half_fov_vertical_deg,
            s.half_fov_vertical_deg > 0.0 && s.half_fov_vertical_deg <= 90.0,
            "must be in (0, 90]",
        )?;
        check(
            "sensor.r_imp_deg",
            s.r_imp_deg,
            s.r_imp_deg > 0.0 && s.r_imp_deg <= 180.0,
            "must be in (0, 180]",
        )?;
        Ok(())
    }

    /// The length budget for a straight distance `direct_m`, metres.
    pub fn length_budget_m(&self, direct_m: f64) -> f64 {
        let l = &self.limits;
        (l.speed_m_s * l.endurance_s)
            .min(l.max_length_m)
            .min(self.length_factor * direct_m.max(1.0))
    }
}

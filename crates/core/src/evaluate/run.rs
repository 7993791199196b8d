//! One world, end to end: its survey leg and map, the generated candidates, the realised outcome
//! of flying each (the `slam` case's reality: ground-truth re-identification by the scenario's
//! front end, a batch smoother at the goal), and every planner's predictions and choice.

use std::collections::{BTreeMap, BTreeSet};

use nalgebra::{Rotation3, Vector3};

use super::EvaluateError;
use super::world::{Layout, World, WorldSettings};
use crate::candidates::{GeneratorParams, PlanningMap, Request, SensorModel, generate};
use crate::estimation::{KeyKind, UavPose, wrap_angle};
use crate::perception::{IdentificationMode, LosStore};
use crate::planning::{Belief, Candidate, Planner, PlannerParams, SparseInformation};
use crate::scenario::experiment::{
    Options, Smoothed, case_planner_params, landmark_key, planning_map, pose_key, smooth,
};
use crate::scenario::sim::{Identification, Simulation};

/// What every world of a run shares.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    /// The worlds.
    pub world: WorldSettings,
    /// Candidates generated per world.
    pub candidates: usize,
    /// The planners compared, by identification mode.
    pub planners: Vec<IdentificationMode>,
    /// The planner's base parameters (the sensor model comes from the world).
    pub planner: PlannerParams,
}

impl Settings {
    /// The planner's parameters for `mode` in `world`.
    pub fn planner_params(&self, world: &World, mode: IdentificationMode) -> PlannerParams {
        let opts = Options {
            seed: world.seed,
            thesis_faithful: false,
            planner: self.planner,
        };
        case_planner_params(&world.config, &opts, mode)
    }
}

/// The name of a planner in reports (`ideal`, `viewpoint`, `viewpoint-soft`).
pub fn planner_name(mode: IdentificationMode) -> &'static str {
    match mode {
        IdentificationMode::Ideal => "ideal",
        IdentificationMode::Viewpoint => "viewpoint",
        IdentificationMode::ViewpointSoft => "viewpoint-soft",
    }
}

/// One planner's prediction for one candidate.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Prediction {
    /// Predicted sqrt(tr Σ_pos) at the goal, metres (expected over Γ in soft mode).
    pub sqrt_trace: f64,
    /// Map landmarks (identity numbers) the planner expects to re-identify.
    pub closures: Vec<u64>,
}

/// One candidate of one world: what happened and what each planner expected.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CandidateRecord {
    /// Name in the generated library.
    pub name: String,
    /// Generator family.
    pub family: String,
    /// Path length from the planning point, metres.
    pub length_m: f64,
    /// Realised sqrt(tr Σ_pos) at the goal, metres (the cost).
    pub realised: f64,
    /// Distance from the estimate at the goal to the truth, metres.
    pub true_error_m: f64,
    /// Map landmarks (identity numbers) reality re-identified: the loop closures that happened.
    pub closures: Vec<u64>,
    /// Identities reality created after the planning point (new instances and tracks).
    pub new_instances: usize,
    /// Each planner's prediction.
    pub predicted: BTreeMap<String, Prediction>,
}

/// One world's record: enough to recompute every figure and to re-run it alone.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldRecord {
    /// Index of the world in the run (0-based).
    pub index: u64,
    /// Its seed (`sightline evaluate --world-seed`).
    pub world_seed: u64,
    /// Landmark layout.
    pub layout: Layout,
    /// True landmarks.
    pub landmarks: usize,
    /// Landmark identities in the map at the planning point.
    pub mapped: usize,
    /// Index of the candidate of least realised cost (the first on a tie).
    pub best: usize,
    /// Whether the best and worst realised costs differ by more than 20 %.
    pub decisive: bool,
    /// Each planner's choice (candidate index).
    pub choices: BTreeMap<String, usize>,
    /// The candidates.
    pub candidates: Vec<CandidateRecord>,
}

/// A world is decisive when its worst realised cost exceeds its best by more than this fraction.
pub const DECISIVE: f64 = 0.2;

/// The seed of world `index` of a run seeded `seed`: SplitMix64 of both, so that neighbouring
/// indices and seeds give unrelated worlds and any world can be re-run from its seed alone.
pub fn world_seed(seed: u64, index: u64) -> u64 {
    let mut z = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(index)
        .wrapping_add(0x6A09_E667_F3BC_C909);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A world, its leg's solution, its map and its candidates: everything before the flights.
pub struct Prepared {
    /// The world.
    pub world: World,
    /// Reality along the survey leg.
    pub leg: Simulation,
    /// The batch solution at the planning point.
    pub at: Smoothed,
    /// The map the generator read.
    pub map: PlanningMap,
    /// The generated candidates.
    pub candidates: Vec<Candidate>,
}

fn waypoints(c: &Candidate) -> Vec<Vector3<f64>> {
    c.waypoints.iter().map(|w| Vector3::from(*w)).collect()
}

/// Builds world `world_seed` and generates its candidates from the map at the planning point.
pub fn prepare(world_seed: u64, settings: &Settings) -> Result<Prepared, EvaluateError> {
    let world = World::from_seed(world_seed, &settings.world);
    let cfg = &world.config;
    let leg = Simulation::slam_leg(cfg, world_seed)?;
    let at = smooth(
        cfg,
        &leg,
        leg.last_keyframe(),
        &crate::estimation::Values::new(),
    )?;
    let map = planning_map(&leg, &at)?;
    let pose = map.planning_pose.expect("planning_map records the pose");
    let params = GeneratorParams {
        count: settings.candidates,
        seed: world_seed,
        sensor: SensorModel {
            range_m: cfg.camera.range_max_m,
            half_fov_vertical_deg: cfg.camera.fov_vertical_half_deg.min(90.0),
            r_imp_deg: cfg.identification.r_imp_deg,
        },
        ..GeneratorParams::default()
    };
    let req = Request {
        from: Vector3::from(pose.p_map),
        to: cfg.goal_world(),
        start_yaw_rad: Some(pose.yaw_rad),
        map: &map,
    };
    let candidates = generate(&req, &params)?.candidates;
    Ok(Prepared {
        world,
        leg,
        at,
        map,
        candidates,
    })
}

/// Reality along candidate `i` of a prepared world. The vehicle flies where its estimate says:
/// the map-frame waypoints, seen from the true planning point through the estimate's error
/// there (position and yaw), are where it truly goes.
pub fn fly(p: &Prepared, i: usize) -> Result<Simulation, EvaluateError> {
    let n = p.leg.last_keyframe();
    let truth = p.leg.truth[n];
    let est = *p.at.values.get::<UavPose>(pose_key(n))?;
    let rot =
        Rotation3::from_axis_angle(&Vector3::z_axis(), wrap_angle(truth.yaw_rad - est.yaw_rad));
    let c = &p.candidates[i];
    let flown: Vec<Vector3<f64>> = waypoints(c)
        .iter()
        .map(|w| truth.p_world + rot * (w - est.p_world))
        .collect();
    Ok(p.leg
        .continued_along(&p.world.config, p.world.seed, i, &c.name, &flown)?)
}

fn realised_closures(sim: &Simulation, planning_index: usize) -> Vec<u64> {
    let set: BTreeSet<u64> = sim
        .detections
        .iter()
        .filter(|d| {
            d.keyframe > planning_index
                && d.identification == Identification::Matched
                && sim.identities[d.identity].created_at <= planning_index
        })
        .map(|d| d.identity as u64)
        .collect();
    set.into_iter().collect()
}

/// Evaluates world `index` of a run (seed `world_seed`).
pub fn evaluate_world(
    index: u64,
    world_seed: u64,
    settings: &Settings,
) -> Result<WorldRecord, EvaluateError> {
    let p = prepare(world_seed, settings)?;
    let cfg = &p.world.config;
    let n = p.leg.last_keyframe();
    let mut records = Vec::with_capacity(p.candidates.len());
    for (i, c) in p.candidates.iter().enumerate() {
        let sim = fly(&p, i)?;
        let end = sim.last_keyframe();
        let s = smooth(cfg, &sim, end, &p.at.values)?;
        let truth = sim.truth[end].p_world;
        records.push(CandidateRecord {
            name: c.name.clone(),
            family: c.family.clone().unwrap_or_default(),
            length_m: sim.truth[n..]
                .windows(2)
                .map(|w| (w[1].p_world - w[0].p_world).norm())
                .sum(),
            realised: s.cov_pos.trace().max(0.0).sqrt(),
            true_error_m: (s.p_world - truth).norm(),
            closures: realised_closures(&sim, n),
            new_instances: sim.identities.iter().filter(|d| d.created_at > n).count(),
            predicted: BTreeMap::new(),
        });
    }
    let mut choices = BTreeMap::new();
    if !p.candidates.is_empty() {
        let info = SparseInformation::from_graph(&p.at.graph, &p.at.values)?;
        let mut preserved = LosStore::new();
        for d in &p.leg.detections {
            preserved.add(pose_key(d.keyframe), landmark_key(d.identity));
        }
        let belief = Belief {
            estimate: &p.at.values,
            current_pose: pose_key(n),
            preserved: &preserved,
            marginals: &info,
        };
        for &mode in &settings.planners {
            let params = settings.planner_params(&p.world, mode);
            let report = Planner::plan(&belief, &p.candidates, cfg.goal_world(), &params)?;
            let name = planner_name(mode);
            choices.insert(name.to_string(), report.winner().index);
            for c in &report.ranked {
                let closures: BTreeSet<u64> = c
                    .steps
                    .iter()
                    .flat_map(|s| s.observations.iter())
                    .filter(|o| o.gamma && o.landmark.kind == KeyKind::Landmark)
                    .map(|o| o.landmark.index)
                    .collect();
                records[c.index].predicted.insert(
                    name.to_string(),
                    Prediction {
                        sqrt_trace: c.final_sqrt_trace,
                        closures: closures.into_iter().collect(),
                    },
                );
            }
        }
    }
    let best = records
        .iter()
        .enumerate()
        .fold(None::<(usize, f64)>, |b, (i, r)| match b {
            Some((_, v)) if v <= r.realised => b,
            _ => Some((i, r.realised)),
        })
        .map_or(0, |b| b.0);
    let worst = records.iter().map(|r| r.realised).fold(0.0, f64::max);
    let decisive = records
        .get(best)
        .is_some_and(|b| worst > (1.0 + DECISIVE) * b.realised);
    Ok(WorldRecord {
        index,
        world_seed,
        layout: p.world.layout,
        landmarks: cfg.landmarks.len(),
        mapped: p.map.landmarks.len(),
        best,
        decisive,
        choices,
        candidates: records,
    })
}

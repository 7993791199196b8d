//! The three cases of the thesis experiment on every candidate trajectory (docs/design.md §5):
//! (a) `slam`: SLAM along the whole trajectory in "reality", with the filtering marginal of the
//! current pose at every step; (b) `ideal` and (c) `viewpoint`: SLAM to the planning point, then
//! belief space planning with that identification mode.

use nalgebra::{Matrix3, Rotation3, Vector3};

use super::config::ScenarioConfig;
use super::error::ScenarioError;
use super::report::{CaseResult, IdentificationMark, LegResult, ScenarioReport, TrajectoryResult};
use super::sim::{Identification, Simulation};
use crate::estimation::factors::{RangeAzEl, between_uav, prior, range_azimuth_elevation};
use crate::estimation::geometry::{CameraExtrinsic, UavDelta};
use crate::estimation::marginals::Marginals;
use crate::estimation::solver::{Method, SolverParams, solve};
use crate::estimation::{Graph, Key, NoiseModel, Point3, UavPose, Values};
use crate::perception::{IdentificationMode, LosStore};
use crate::planning::{
    Belief, Candidate, CandidateReport, Objective, PlanReport, Planner, PlannerParams,
    SparseInformation,
};

pub use crate::planning::config::PLANNER_TOML;

/// Parses planner parameters from TOML (every key optional), validated.
pub fn planner_params_from_toml(text: &str) -> Result<PlannerParams, ScenarioError> {
    crate::planning::planner_params_from_toml(text).map_err(|e| ScenarioError::Parse(e.to_string()))
}

/// The planner defaults of `config/planner.toml`.
pub fn default_planner_params() -> PlannerParams {
    crate::planning::default_planner_params()
}

/// How to run a scenario.
#[derive(Clone, Debug, PartialEq)]
pub struct Options {
    /// Seed of the measurement noise (the scenario file's unless overridden).
    pub seed: u64,
    /// Turn off the planner's new-instance modelling (the thesis assumes no new landmarks).
    pub thesis_faithful: bool,
    /// Planner parameters; the sensor model and step length are taken from the scenario.
    pub planner: PlannerParams,
}

impl Options {
    /// The scenario's seed, new-instance modelling on, the shipped planner defaults.
    pub fn defaults_for(cfg: &ScenarioConfig) -> Self {
        Options {
            seed: cfg.seed,
            thesis_faithful: false,
            planner: default_planner_params(),
        }
    }
}

/// The planner parameters of one BSP case: the base parameters with the scenario's sensor model
/// (so that prediction and reality use the same sensor), the thesis' objective and `mode`.
pub fn case_planner_params(
    cfg: &ScenarioConfig,
    opts: &Options,
    mode: IdentificationMode,
) -> PlannerParams {
    let mut p = opts.planner;
    p.reid.mode = mode;
    p.reid.r_imp_deg = cfg.identification.r_imp_deg;
    p.camera.half_fov_horizontal_deg = cfg.camera.fov_horizontal_half_deg;
    p.camera.half_fov_vertical_deg = cfg.camera.fov_vertical_half_deg.min(90.0);
    p.camera.max_range_m = cfg.camera.range_max_m;
    p.odometry.sigma_per_m = cfg.noise.odometry_sigma_m_per_m;
    p.odometry.yaw_sigma_rad_per_m = cfg.noise.odometry_sigma_yaw_deg_per_m.to_radians();
    p.observation.range_m = cfg.noise.range_sigma_m;
    p.observation.azimuth_deg = cfg.noise.azimuth_sigma_deg;
    p.observation.elevation_deg = cfg.noise.elevation_sigma_deg;
    p.step_length_m = cfg.keyframe_spacing_m;
    p.objective = Objective::FinalSqrtTrace;
    p.model_new_instances = p.model_new_instances && !opts.thesis_faithful;
    p
}

/// The filtering estimate of the current pose at one keyframe.
#[derive(Clone, Debug, PartialEq)]
struct StepEstimate {
    p_world: Vector3<f64>,
    cov_pos: Matrix3<f64>,
}

impl StepEstimate {
    fn sqrt_trace(&self) -> f64 {
        self.cov_pos.trace().max(0.0).sqrt()
    }
    fn xy(&self) -> [f64; 2] {
        [self.p_world.x, self.p_world.y]
    }
    fn cov_xy(&self) -> [[f64; 2]; 2] {
        xy_block(&self.cov_pos)
    }
}

fn xy_block(c: &Matrix3<f64>) -> [[f64; 2]; 2] {
    [[c[(0, 0)], c[(0, 1)]], [c[(1, 0)], c[(1, 1)]]]
}

/// The key of keyframe `k`'s pose.
pub fn pose_key(k: usize) -> Key {
    Key::pose(k as u64)
}

/// The key of the front end's landmark identity `identity`.
pub fn landmark_key(identity: usize) -> Key {
    Key::landmark(identity as u64)
}

/// The SLAM graph with every measurement up to and including keyframe `k`.
fn graph_upto(cfg: &ScenarioConfig, sim: &Simulation, k: usize) -> Result<Graph, ScenarioError> {
    let n = &cfg.noise;
    let mut graph = Graph::new();
    let prior_noise = NoiseModel::diagonal(&[
        n.prior_sigma_m,
        n.prior_sigma_m,
        n.prior_sigma_m,
        n.prior_sigma_yaw_deg.to_radians(),
    ])?;
    graph.add(prior(pose_key(0), sim.truth[0], prior_noise)?);
    for o in sim.odometry.iter().take_while(|o| o.to <= k) {
        let noise = NoiseModel::diagonal(&[o.sigma_m, o.sigma_m, o.sigma_m, o.sigma_yaw_rad])?;
        graph.add(between_uav(
            pose_key(o.from),
            pose_key(o.to),
            UavDelta::new(o.dp_body_m, o.dyaw_rad),
            noise,
        )?);
    }
    let obs_noise = NoiseModel::diagonal(&[
        n.range_sigma_m,
        n.azimuth_sigma_deg.to_radians(),
        n.elevation_sigma_deg.to_radians(),
    ])?;
    for d in sim.detections.iter().take_while(|d| d.keyframe <= k) {
        let z = RangeAzEl {
            range_m: d.range_m,
            azimuth_rad: d.azimuth_rad,
            elevation_rad: d.elevation_rad,
        };
        graph.add(range_azimuth_elevation(
            pose_key(d.keyframe),
            landmark_key(d.identity),
            z,
            CameraExtrinsic::identity(),
            obs_noise.clone(),
        )?);
    }
    Ok(graph)
}

/// Adds initial values for keyframe `k` (dead reckoning from the estimate of `k − 1`) and for the
/// landmarks first detected at `k` (back-projected from that pose).
fn extend_initial(values: &mut Values, sim: &Simulation, k: usize) -> Result<(), ScenarioError> {
    if !values.contains(pose_key(k)) {
        let pose = if k == 0 {
            sim.truth[0]
        } else {
            let prev = *values.get::<UavPose>(pose_key(k - 1))?;
            let o = &sim.odometry[k - 1];
            let r = Rotation3::from_axis_angle(&Vector3::z_axis(), prev.yaw_rad);
            UavPose::new(prev.p_world + r * o.dp_body_m, prev.yaw_rad + o.dyaw_rad)
        };
        values.insert(pose_key(k), pose);
    }
    let pose = *values.get::<UavPose>(pose_key(k))?;
    for d in sim.detections.iter().filter(|d| d.keyframe == k) {
        let key = landmark_key(d.identity);
        if !values.contains(key) {
            let (ce, se) = (d.elevation_rad.cos(), d.elevation_rad.sin());
            let p_cam =
                Vector3::new(ce * d.azimuth_rad.cos(), ce * d.azimuth_rad.sin(), se) * d.range_m;
            values.insert(key, Point3(pose.p_world + pose.r_world_body() * p_cam));
        }
    }
    Ok(())
}

fn solver_params() -> SolverParams {
    let mut p = SolverParams::with_method(Method::GaussNewton);
    p.max_iterations = 30;
    p.relative_error_tol = 1e-6;
    p.absolute_error_tol = 1e-6;
    // The graphs are small; threads would cost more than they save.
    p.parallel_linearization = false;
    p
}

/// Batch SLAM with the measurements up to each keyframe of `from..=to` in turn (warm-started
/// from the previous solution), returning the filtering estimate of the current pose at each.
fn filter(
    cfg: &ScenarioConfig,
    sim: &Simulation,
    from: usize,
    to: usize,
    values: &mut Values,
) -> Result<(Vec<StepEstimate>, Graph), ScenarioError> {
    let params = solver_params();
    let mut out = Vec::with_capacity(to + 1 - from);
    let mut last_graph = Graph::new();
    for k in from..=to {
        extend_initial(values, sim, k)?;
        let graph = graph_upto(cfg, sim, k)?;
        let (solved, _report) = solve(&graph, values, &params)?;
        *values = solved;
        let cov = Marginals::new(&graph, values)?.covariance(pose_key(k))?;
        let cov_pos = Matrix3::from_fn(|i, j| cov[(i, j)]);
        out.push(StepEstimate {
            p_world: values.get::<UavPose>(pose_key(k))?.p_world,
            cov_pos,
        });
        last_graph = graph;
    }
    Ok((out, last_graph))
}

/// One batch SLAM solution with every measurement up to a keyframe: the filtering estimate of
/// that keyframe, the one thing the realised outcome of a flight needs.
#[derive(Debug)]
pub struct Smoothed {
    /// The graph of every measurement up to the keyframe.
    pub graph: Graph,
    /// The optimum.
    pub values: Values,
    /// The keyframe.
    pub keyframe: usize,
    /// Its estimated position, metres.
    pub p_world: Vector3<f64>,
    /// Its marginal position covariance, m².
    pub cov_pos: Matrix3<f64>,
}

/// Batch SLAM with the measurements up to keyframe `k`, from `initial` extended by dead
/// reckoning (the warm start the leg's solution gives a continuation).
pub fn smooth(
    cfg: &ScenarioConfig,
    sim: &Simulation,
    k: usize,
    initial: &Values,
) -> Result<Smoothed, ScenarioError> {
    let mut values = initial.clone();
    for i in 0..=k {
        extend_initial(&mut values, sim, i)?;
    }
    let graph = graph_upto(cfg, sim, k)?;
    let (values, _) = solve(&graph, &values, &solver_params())?;
    let cov = Marginals::new(&graph, &values)?.covariance(pose_key(k))?;
    Ok(Smoothed {
        p_world: values.get::<UavPose>(pose_key(k))?.p_world,
        cov_pos: Matrix3::from_fn(|i, j| cov[(i, j)]),
        graph,
        values,
        keyframe: k,
    })
}

/// The map at the planning point as the candidate generator reads it: every identity's estimate,
/// its marginal sqrt-trace and the estimated positions it was identified from.
pub fn planning_map(
    sim: &Simulation,
    at: &Smoothed,
) -> Result<crate::candidates::PlanningMap, ScenarioError> {
    use crate::candidates::{MappedLandmark, PlanningMap, PlanningPose};
    let keys: Vec<Key> = (0..sim.identities.len())
        .map(landmark_key)
        .filter(|k| at.values.contains(*k))
        .collect();
    let joint = Marginals::new(&at.graph, &at.values)?.joint_covariance(&keys)?;
    let mut landmarks = Vec::with_capacity(keys.len());
    for (i, key) in keys.iter().enumerate() {
        let identity = key.index as usize;
        let p = at.values.get::<Point3>(*key)?.0;
        let mut seen_from = Vec::new();
        for d in sim
            .detections
            .iter()
            .filter(|d| d.identity == identity && d.keyframe <= at.keyframe)
        {
            let x = at.values.get::<UavPose>(pose_key(d.keyframe))?.p_world;
            seen_from.push([x.x, x.y, x.z]);
        }
        let tr: f64 = (0..3).map(|a| joint[(3 * i + a, 3 * i + a)]).sum();
        landmarks.push(MappedLandmark {
            id: key.index,
            p_map: [p.x, p.y, p.z],
            sqrt_trace_m: Some(tr.max(0.0).sqrt()),
            seen_from,
        });
    }
    let pose = at.values.get::<UavPose>(pose_key(at.keyframe))?;
    Ok(PlanningMap {
        planning_pose: Some(PlanningPose {
            p_map: [pose.p_world.x, pose.p_world.y, pose.p_world.z],
            yaw_rad: pose.yaw_rad,
        }),
        landmarks,
    })
}

/// The map at the planning point of scenario `cfg` with measurement seed `seed`.
pub fn scenario_planning_map(
    cfg: &ScenarioConfig,
    seed: u64,
) -> Result<crate::candidates::PlanningMap, ScenarioError> {
    cfg.validate()?;
    let leg = Simulation::slam_leg(cfg, seed)?;
    let at = smooth(cfg, &leg, leg.last_keyframe(), &Values::new())?;
    planning_map(&leg, &at)
}

fn xy(p: &Vector3<f64>) -> [f64; 2] {
    [p.x, p.y]
}

/// Everything the run computes once and the cases share.
struct Shared {
    leg: Simulation,
    planning_index: usize,
    leg_estimates: Vec<StepEstimate>,
    leg_values: Values,
    leg_graph: Graph,
    /// Reality along each candidate (leg included).
    realities: Vec<Simulation>,
}

fn leg_result(shared: &Shared) -> LegResult {
    let est = &shared.leg_estimates;
    LegResult {
        true_xy: shared.leg.truth.iter().map(|p| xy(&p.p_world)).collect(),
        estimated_xy: est.iter().map(StepEstimate::xy).collect(),
        covariance_xy: est.iter().map(StepEstimate::cov_xy).collect(),
        sqrt_trace: est.iter().map(StepEstimate::sqrt_trace).collect(),
        identified: shared
            .leg
            .detections
            .iter()
            .map(|d| IdentificationMark {
                step: d.keyframe as i64 - shared.planning_index as i64,
                xy: est[d.keyframe].xy(),
                loop_closure: false,
            })
            .collect(),
    }
}

fn slam_case(cfg: &ScenarioConfig, shared: &Shared) -> Result<CaseResult, ScenarioError> {
    let n = shared.planning_index;
    let p_at = shared.leg_estimates[n].clone();
    let mut trajectories = Vec::new();
    for (ci, reality) in shared.realities.iter().enumerate() {
        let mut values = shared.leg_values.clone();
        let (est, _) = filter(cfg, reality, n + 1, reality.last_keyframe(), &mut values)?;
        let mut steps = vec![p_at.clone()];
        steps.extend(est);
        let identified = reality
            .detections
            .iter()
            .filter(|d| d.keyframe > n)
            .map(|d| IdentificationMark {
                step: (d.keyframe - n) as i64,
                xy: steps[d.keyframe - n].xy(),
                loop_closure: d.identification == Identification::Matched
                    && reality.identities[d.identity].created_at <= n,
            })
            .collect();
        trajectories.push(TrajectoryResult {
            name: cfg.candidates[ci].name.clone(),
            final_sqrt_trace: steps
                .last()
                .map(StepEstimate::sqrt_trace)
                .unwrap_or(f64::NAN),
            reidentified_steps: reality.reidentified_steps(n),
            sqrt_trace: steps.iter().map(StepEstimate::sqrt_trace).collect(),
            length_m: path_length(reality, n),
            true_xy: reality.truth[n..].iter().map(|p| xy(&p.p_world)).collect(),
            estimated_xy: steps.iter().map(StepEstimate::xy).collect(),
            covariance_xy: steps.iter().map(StepEstimate::cov_xy).collect(),
            identified,
            new_instances: reality
                .identities
                .iter()
                .filter(|i| i.created_at > n)
                .count(),
        });
    }
    Ok(CaseResult::new("slam", trajectories))
}

fn path_length(sim: &Simulation, from: usize) -> f64 {
    sim.truth[from..]
        .windows(2)
        .map(|w| (w[1].p_world - w[0].p_world).norm())
        .sum()
}

fn candidates(cfg: &ScenarioConfig) -> Vec<Candidate> {
    cfg.candidates
        .iter()
        .map(|c| {
            Candidate::from_waypoints(
                c.name.clone(),
                c.waypoints
                    .iter()
                    .map(|w| [w[0], w[1], cfg.altitude_m])
                    .collect(),
            )
        })
        .collect()
}

/// Runs the planner from the belief at the planning point.
fn plan(
    cfg: &ScenarioConfig,
    shared: &Shared,
    params: &PlannerParams,
) -> Result<PlanReport, ScenarioError> {
    let info = SparseInformation::from_graph(&shared.leg_graph, &shared.leg_values)?;
    let mut preserved = LosStore::new();
    for d in &shared.leg.detections {
        preserved.add(pose_key(d.keyframe), landmark_key(d.identity));
    }
    let belief = Belief {
        estimate: &shared.leg_values,
        current_pose: pose_key(shared.planning_index),
        preserved: &preserved,
        marginals: &info,
    };
    Planner::plan(&belief, &candidates(cfg), cfg.goal_world(), params)
        .map_err(|e| ScenarioError::Planning(e.to_string()))
}

fn bsp_trajectory(shared: &Shared, reality: &Simulation, c: &CandidateReport) -> TrajectoryResult {
    let n = shared.planning_index;
    let p_at = &shared.leg_estimates[n];
    let mut sqrt_trace = vec![p_at.sqrt_trace()];
    let mut estimated_xy = vec![p_at.xy()];
    let mut covariance_xy = vec![p_at.cov_xy()];
    let mut identified = Vec::new();
    for s in &c.steps {
        sqrt_trace.push(s.sqrt_trace_pos);
        estimated_xy.push([s.position[0], s.position[1]]);
        let cov = Matrix3::from_fn(|i, j| s.covariance_pos[i][j]);
        covariance_xy.push(xy_block(&cov));
        for o in &s.observations {
            if o.gamma || o.instance.is_some() {
                identified.push(IdentificationMark {
                    step: s.step as i64,
                    xy: [s.position[0], s.position[1]],
                    loop_closure: o.gamma,
                });
            }
        }
    }
    TrajectoryResult {
        name: c.name.clone(),
        final_sqrt_trace: c.final_sqrt_trace,
        reidentified_steps: c.reidentified_steps.clone(),
        sqrt_trace,
        length_m: path_length(reality, n),
        true_xy: reality.truth[n..].iter().map(|p| xy(&p.p_world)).collect(),
        estimated_xy,
        covariance_xy,
        identified,
        new_instances: c.new_instances,
    }
}

fn bsp_case(
    cfg: &ScenarioConfig,
    shared: &Shared,
    opts: &Options,
    name: &str,
    mode: IdentificationMode,
) -> Result<CaseResult, ScenarioError> {
    let report = plan(cfg, shared, &case_planner_params(cfg, opts, mode))?;
    let mut trajectories = Vec::new();
    for (ci, c) in cfg.candidates.iter().enumerate() {
        let cr = report.candidate(&c.name).ok_or_else(|| {
            ScenarioError::Planning(format!("the planner did not report candidate {:?}", c.name))
        })?;
        trajectories.push(bsp_trajectory(shared, &shared.realities[ci], cr));
    }
    Ok(CaseResult::new(name, trajectories))
}

/// Runs the whole experiment: the SLAM leg, reality along every candidate, and the three cases.
pub fn run(cfg: &ScenarioConfig, opts: &Options) -> Result<ScenarioReport, ScenarioError> {
    cfg.validate()?;
    opts.planner
        .validate()
        .map_err(|e| ScenarioError::Planning(e.to_string()))?;
    let leg = Simulation::slam_leg(cfg, opts.seed)?;
    let planning_index = leg.last_keyframe();
    let mut leg_values = Values::new();
    let (leg_estimates, leg_graph) = filter(cfg, &leg, 0, planning_index, &mut leg_values)?;
    let realities = (0..cfg.candidates.len())
        .map(|i| leg.continued(cfg, opts.seed, i))
        .collect::<Result<_, _>>()?;
    let shared = Shared {
        leg,
        planning_index,
        leg_estimates,
        leg_values,
        leg_graph,
        realities,
    };
    let cases = vec![
        slam_case(cfg, &shared)?,
        bsp_case(cfg, &shared, opts, "ideal", IdentificationMode::Ideal)?,
        bsp_case(
            cfg,
            &shared,
            opts,
            "viewpoint",
            IdentificationMode::Viewpoint,
        )?,
    ];
    Ok(ScenarioReport {
        scenario: cfg.name.clone(),
        seed: opts.seed,
        thesis_faithful: opts.thesis_faithful,
        landmarks: cfg.landmarks.iter().map(|l| l.p_world).collect(),
        goal: cfg.goal,
        leg: leg_result(&shared),
        cases,
    })
}

//! Offline candidate generation (issue 13): a generated library of the one-landmark world is read
//! by the planner's parser, keeps the vehicle's limits, repeats nothing, is deterministic per
//! seed, and makes the viewpoint-aware planner choose a revisit — which reality confirms.

use nalgebra::Vector3;
use sightline::candidates::path::{check_limits, distance};
use sightline::candidates::{
    Family, GeneratorParams, GeneratorRecord, Library, PlanningMap, PlanningPose, Request,
    SensorModel, generate,
};
use sightline::planning::{Candidate, parse_candidates_toml};
use sightline::scenario::config::CandidateConfig;
use sightline::scenario::experiment::scenario_planning_map;
use sightline::scenario::{Options, ScenarioConfig, run};

fn one() -> ScenarioConfig {
    ScenarioConfig::builtin("one-landmark").unwrap()
}

fn params(cfg: &ScenarioConfig, seed: u64) -> GeneratorParams {
    GeneratorParams {
        seed,
        sensor: SensorModel {
            range_m: cfg.camera.range_max_m,
            half_fov_vertical_deg: cfg.camera.fov_vertical_half_deg,
            r_imp_deg: cfg.identification.r_imp_deg,
        },
        ..GeneratorParams::default()
    }
}

fn library(cfg: &ScenarioConfig, map: &PlanningMap, seed: u64) -> Vec<Candidate> {
    library_from(cfg, map, map.planning_pose.unwrap(), seed)
}

fn library_from(
    cfg: &ScenarioConfig,
    map: &PlanningMap,
    pose: PlanningPose,
    seed: u64,
) -> Vec<Candidate> {
    let req = Request {
        from: Vector3::from(pose.p_map),
        to: cfg.goal_world(),
        start_yaw_rad: Some(pose.yaw_rad),
        map,
    };
    generate(&req, &params(cfg, seed)).unwrap().candidates
}

#[test]
fn a_generated_library_of_the_one_landmark_world_makes_viewpoint_choose_a_revisit() {
    let cfg = one();
    let map = scenario_planning_map(&cfg, cfg.seed).unwrap();
    assert_eq!(map.landmarks.len(), 1, "the leg maps one landmark");
    let cands = library(&cfg, &map, 3);
    let families: Vec<&str> = cands.iter().filter_map(|c| c.family.as_deref()).collect();
    for f in ["direct", "revisit", "detour", "sampled"] {
        assert!(families.contains(&f), "no {f} candidate in {families:?}");
    }
    // Through the file format the daemon reads.
    let pose = map.planning_pose.unwrap();
    let lib = Library {
        generator: GeneratorRecord {
            from: pose.p_map,
            to: [cfg.goal[0], cfg.goal[1], cfg.altitude_m],
            start_yaw_deg: Some(pose.yaw_rad.to_degrees()),
            map: None,
            dropped: Default::default(),
            settings: params(&cfg, 3),
        },
        candidate: cands.clone(),
    };
    let text = lib.to_toml().unwrap();
    let read = parse_candidates_toml(&text).unwrap();
    assert_eq!(read, cands);
    assert_eq!(Library::from_toml(&text).unwrap(), lib);

    // Plan on it (and fly every candidate in reality) with the scenario's three cases.
    let mut world = cfg.clone();
    world.candidates = read
        .iter()
        .map(|c| CandidateConfig {
            name: c.name.clone(),
            waypoints: c.waypoints.iter().map(|w| [w[0], w[1]]).collect(),
        })
        .collect();
    let report = run(&world, &Options::defaults_for(&world)).unwrap();
    let family = |name: &str| {
        read.iter()
            .find(|c| c.name == name)
            .and_then(|c| c.family.clone())
            .unwrap()
    };
    let viewpoint = report.case("viewpoint").unwrap();
    assert_eq!(
        family(&viewpoint.chosen),
        "revisit",
        "viewpoint chose {}",
        viewpoint.chosen
    );
    // Reality agrees that the revisit closes the loop and beats flying straight.
    let slam = report.case("slam").unwrap();
    let chosen = slam.trajectory(&viewpoint.chosen).unwrap();
    let direct = slam.trajectory("direct").unwrap();
    assert!(!chosen.reidentified_steps.is_empty());
    assert!(
        chosen.final_sqrt_trace < 0.8 * direct.final_sqrt_trace,
        "revisit {} vs direct {}",
        chosen.final_sqrt_trace,
        direct.final_sqrt_trace
    );
}

#[test]
fn candidates_keep_the_limits_end_at_the_goal_and_do_not_repeat() {
    let cfg = one();
    let map = scenario_planning_map(&cfg, cfg.seed).unwrap();
    let p = params(&cfg, 11);
    let pose = map.planning_pose.unwrap();
    let from = Vector3::from(pose.p_map);
    let goal = cfg.goal_world();
    let cands = library(&cfg, &map, 11);
    assert_eq!(cands.len(), p.count);
    let budget = p.length_budget_m((goal - from).norm());
    let pts: Vec<Vec<Vector3<f64>>> = cands
        .iter()
        .map(|c| c.waypoints.iter().map(|w| Vector3::from(*w)).collect())
        .collect();
    for (c, w) in cands.iter().zip(&pts) {
        check_limits(&from, Some(pose.yaw_rad), w, &goal, &p.limits, budget)
            .unwrap_or_else(|v| panic!("{} breaks {v:?}", c.name));
    }
    for i in 0..pts.len() {
        for j in 0..i {
            assert!(
                distance(&from, &pts[i], &pts[j]) >= p.dedup_tolerance_m,
                "{} repeats {}",
                cands[i].name,
                cands[j].name
            );
        }
    }
}

#[test]
fn generation_is_deterministic_per_seed_and_needs_a_map_for_revisits() {
    let cfg = one();
    let map = scenario_planning_map(&cfg, cfg.seed).unwrap();
    assert_eq!(library(&cfg, &map, 5), library(&cfg, &map, 5));
    let sampled = |c: Vec<Candidate>| -> Vec<Candidate> {
        c.into_iter()
            .filter(|c| c.family.as_deref() == Some("sampled"))
            .collect()
    };
    assert_ne!(
        sampled(library(&cfg, &map, 5)),
        sampled(library(&cfg, &map, 6))
    );
    let empty = PlanningMap::default();
    let none = library_from(&cfg, &empty, map.planning_pose.unwrap(), 5);
    assert!(!none.is_empty());
    assert!(none.iter().all(|c| c.family.as_deref() != Some("revisit")));
    // The map's JSON round-trips.
    let text = serde_json::to_string(&map).unwrap();
    assert_eq!(PlanningMap::from_json(&text).unwrap(), map);
    let bad = text.replacen("\"p_map\":[", "\"p_map\":[1e999,", 1);
    assert!(PlanningMap::from_json(&bad).is_err());
}

#[test]
fn bad_settings_are_refused_naming_the_field() {
    let cfg = one();
    let mut p = params(&cfg, 0);
    p.limits.max_turn_deg = 10.0;
    let err = p.validate().unwrap_err().to_string();
    assert!(
        err.contains("limits.max_turn_deg") && err.contains("10"),
        "{err}"
    );
    let mut p = params(&cfg, 0);
    p.families.clear();
    assert!(p.validate().unwrap_err().to_string().contains("families"));
    assert_eq!("revisit".parse::<Family>(), Ok(Family::Revisit));
    assert!("zigzag".parse::<Family>().is_err());
    let map = PlanningMap::default();
    let req = Request {
        from: Vector3::new(0.0, 0.0, 500.0),
        to: cfg.goal_world(),
        start_yaw_rad: None,
        map: &map,
    };
    let err = generate(&req, &params(&cfg, 0)).unwrap_err().to_string();
    assert!(err.contains("from") && err.contains("500"), "{err}");
}

#[test]
fn hand_written_libraries_without_families_still_load() {
    let text =
        "[[candidate]]\nname = \"T1\"\nwaypoints = [[200.0, 20.0, 10.0], [50.0, 40.0, 10.0]]\n";
    let c = parse_candidates_toml(text).unwrap();
    assert_eq!(c[0].family, None);
}

//! `sightline bench daemon`: demo flights on both thesis worlds, seed after seed, until the
//! requested simulated time is flown; the pipeline's time per odometry sample (frame received →
//! estimate updated, keyframe updates included), planning, CPU and memory; then one long survey
//! over a large world (5,000 keyframes) with a library of 1,000 candidates, for the trigger →
//! MISSION_COUNT time of a big map.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use sightline::estimation::smoother::SmootherParams;
use sightline::perception::IdentificationMode;
use sightline::rig::demo::{Flight, demo_config};
use sightline::sitl::world::World;
use sightline::stats::percentile;

use super::procfs::{cpu_s, peak_rss_mb};

/// Arguments.
#[derive(clap::Args, Debug)]
pub struct BenchDaemonArgs {
    /// Simulated minutes to fly (flights of both worlds, seeds 1, 2, …).
    #[arg(long, default_value = "10")]
    minutes: f64,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
    /// Keyframes of the large-map case (0 skips it).
    #[arg(long, default_value = "5000")]
    large_keyframes: usize,
    /// Candidates in the large-map case's library.
    #[arg(long, default_value = "1000")]
    large_candidates: usize,
    /// Seed of the large-map case (landmarks, candidates, the SITL).
    #[arg(long, default_value = "7")]
    large_seed: u64,
}

/// What the large-map case measured.
struct LargeMap {
    keyframes: usize,
    landmarks: usize,
    candidates: usize,
    trigger_to_mission_count_ms: f64,
    plan_ms: f64,
    chosen: String,
    settle_iterations: usize,
    /// chi2 the settle before planning left above the full settle's, relative.
    chi2_left_rel: f64,
    /// The two stages after the settle, run again on the same (settled) map.
    marginals_ms: f64,
    planner_ms: f64,
    simulated_s: f64,
    wall_s: f64,
}

/// The large world: `landmarks` seeded uniformly on the ground of a 420 m square, the thesis
/// camera and drift; the survey flies laps of five rows and five columns 40 m apart over the
/// central 160 m (1,920 m a lap), so every landmark there is seen again from every direction.
fn large_world(base: &World, landmarks: usize, seed: u64) -> World {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut w = base.clone();
    w.name = "large".into();
    w.start_world = nalgebra::Vector3::new(-80.0, -80.0, 10.0);
    w.start_yaw_rad = 0.0;
    w.goal_world = nalgebra::Vector3::new(150.0, 150.0, 10.0);
    w.landmarks = (0..landmarks)
        .map(|i| sightline::sitl::world::Landmark {
            id: i as u32 + 1,
            p_world: nalgebra::Vector3::new(
                rng.random_range(-210.0..210.0),
                rng.random_range(-210.0..210.0),
                0.0,
            ),
            facet: None,
        })
        .collect();
    w.odometry_reset_at_s = None;
    w.odometry_dropout_s = None;
    w
}

/// One lap's corners (world ENU, z = 10 m), starting and ending at (-80, -80).
fn lap() -> Vec<[f64; 2]> {
    let mut pts = Vec::new();
    for (i, y) in [-80.0, -40.0, 0.0, 40.0, 80.0].iter().enumerate() {
        let (a, b) = if i % 2 == 0 {
            (-80.0, 80.0)
        } else {
            (80.0, -80.0)
        };
        pts.push([a, *y]);
        pts.push([b, *y]);
    }
    // From (80, 80): columns south and north, west to east reversed, back to the start.
    for (i, x) in [80.0, 40.0, 0.0, -40.0, -80.0].iter().enumerate() {
        let (a, b) = if i % 2 == 0 {
            (80.0, -80.0)
        } else {
            (-80.0, 80.0)
        };
        pts.push([*x, a]);
        pts.push([*x, b]);
    }
    pts.push([-80.0, -80.0]);
    pts
}

fn survey_items(
    w: &World,
    keyframes: usize,
    spacing_m: f64,
) -> (
    Vec<sightline::mav::dialect::MISSION_ITEM_INT_DATA>,
    [f64; 2],
) {
    use sightline::mav::dialect::{MISSION_ITEM_INT_DATA, MavCmd, MavFrame, MavMissionType};
    let item = |seq: usize, frame, command, p: [f64; 3], params: [f32; 4]| {
        let (lat, lon, _) = w
            .origin
            .to_geodetic(&nalgebra::Vector3::new(p[0], p[1], 0.0));
        MISSION_ITEM_INT_DATA {
            param1: params[0],
            param2: params[1],
            param3: params[2],
            param4: params[3],
            x: (lat * 1e7).round() as i32,
            y: (lon * 1e7).round() as i32,
            z: p[2] as f32,
            seq: seq as u16,
            command,
            target_system: 0,
            target_component: 0,
            frame,
            current: 0,
            autocontinue: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        }
    };
    let s = w.start_world;
    let mut items = vec![
        item(
            0,
            MavFrame::MAV_FRAME_GLOBAL,
            MavCmd::MAV_CMD_NAV_WAYPOINT,
            [s.x, s.y, w.origin.alt_m],
            [0.0; 4],
        ),
        item(
            1,
            MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            MavCmd::MAV_CMD_NAV_TAKEOFF,
            [s.x, s.y, 10.0],
            [0.0; 4],
        ),
        // 10 m/s ground speed: the survey is long, the keyframes stay 2 m apart.
        item(
            2,
            MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
            MavCmd::MAV_CMD_DO_CHANGE_SPEED,
            [0.0, 0.0, 0.0],
            [1.0, 10.0, -1.0, 0.0],
        ),
    ];
    // Laps until `keyframes · spacing_m` metres are flown, the last one cut short there.
    let one = lap();
    // 5 % more than the keyframes need: corners are cut, so a few metres give no keyframe.
    let mut left_m = keyframes as f64 * spacing_m * 1.05;
    let mut at = one[0];
    'laps: loop {
        for p in &one[1..] {
            let d = (p[0] - at[0]).hypot(p[1] - at[1]);
            let q = if d >= left_m {
                let t = left_m / d;
                [at[0] + t * (p[0] - at[0]), at[1] + t * (p[1] - at[1])]
            } else {
                *p
            };
            left_m -= d;
            let n = items.len();
            items.push(item(
                n,
                MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT,
                MavCmd::MAV_CMD_NAV_WAYPOINT,
                [q[0], q[1], 10.0],
                [0.0; 4],
            ));
            at = q;
            if left_m <= 0.0 {
                break 'laps;
            }
        }
    }
    (items, at)
}

/// Flies the large survey with a library of `n_candidates` random 60 m candidates from its end,
/// until the daemon's end-of-mission trigger has sent the first MISSION_COUNT of the winner.
fn large_map(args: &BenchDaemonArgs, base: &World) -> anyhow::Result<LargeMap> {
    use sightline::estimation::UavPose;
    let world = large_world(base, 200, args.large_seed);
    let dir = std::env::temp_dir().join(format!("sightline-bench-daemon-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let mut cfg = demo_config(base, None)?;
    let (items, end_xy) = survey_items(&world, args.large_keyframes, cfg.keyframes.distance_m);
    let mission = dir.join("large-survey.waypoints");
    std::fs::write(&mission, sightline::daemon::qgc_wpl::format(&items))?;
    let end = UavPose::new(nalgebra::Vector3::new(end_xy[0], end_xy[1], 10.0), 0.0);
    let cands = sightline::planning::synthetic::random_candidates(
        &end,
        args.large_candidates,
        30,
        2.0,
        args.large_seed,
    );
    let mut lib = String::from("# bench daemon: random two-leg candidates from the survey's end\n");
    for c in &cands {
        let wps: Vec<String> = c
            .waypoints
            .iter()
            .map(|p| format!("[{:.3}, {:.3}, {:.3}]", p[0], p[1], p[2]))
            .collect();
        lib.push_str(&format!(
            "\n[[candidate]]\nname = {:?}\nwaypoints = [{}]\n",
            c.name,
            wps.join(", ")
        ));
    }
    let library = dir.join("large-library.toml");
    std::fs::write(&library, lib)?;
    cfg.planning.goal_m = [world.goal_world.x, world.goal_world.y, world.goal_world.z];
    cfg.planning.library = library;
    cfg.survey.mission = Some(mission);
    let (lat, lon, alt) = world.origin.to_geodetic(&nalgebra::Vector3::zeros());
    (cfg.origin.lat_deg, cfg.origin.lon_deg, cfg.origin.alt_m) = (lat, lon, alt);
    let mut f = Flight::new(
        &world,
        args.large_seed,
        &cfg,
        IdentificationMode::Viewpoint,
        SmootherParams::default(),
        None,
    )?;
    let wall = Instant::now();
    let limit_s = 4.0 * args.large_keyframes as f64 + 600.0;
    while f.daemon.trigger_to_count_ms.is_empty() && (f.now_us as f64) * 1e-6 < limit_s {
        f.step(&mut |_, _| true)?;
    }
    let Some(&count_ms) = f.daemon.trigger_to_count_ms.first() else {
        let _ = std::fs::remove_dir_all(&dir);
        anyhow::bail!("the large survey took no decision in {limit_s} s of flight");
    };
    let breakdown = stages(&mut f);
    let _ = std::fs::remove_dir_all(&dir);
    let (chi2_left_rel, marginals_ms, planner_ms) = breakdown?;
    Ok(LargeMap {
        keyframes: f.daemon.pipeline().mapper().num_keyframes(),
        landmarks: f.daemon.pipeline().mapper().num_landmarks(),
        candidates: cands.len(),
        trigger_to_mission_count_ms: count_ms,
        plan_ms: f.daemon.plan_ms.first().copied().unwrap_or(f64::NAN),
        chosen: f
            .daemon
            .decisions
            .first()
            .map(|d| d.chosen.clone())
            .unwrap_or_default(),
        settle_iterations: f
            .daemon
            .decisions
            .first()
            .map_or(0, |d| d.settle_iterations),
        chi2_left_rel,
        marginals_ms,
        planner_ms,
        simulated_s: f.now_us as f64 * 1e-6,
        wall_s: wall.elapsed().as_secs_f64(),
    })
}

/// Where the planning cycle's time goes, measured on the map as the flight left it (settled for
/// planning): the chi2 the settle before planning left above a full settle (relative), then the
/// joint marginals and the planner run again on it (ms).
fn stages(f: &mut Flight) -> anyhow::Result<(f64, f64, f64)> {
    use sightline::planning::{Belief, Planner};
    let pipeline = f.daemon.pipeline_mut();
    let (candidates, goal, params) = {
        let (c, g, p) = pipeline.planning_inputs();
        (c.to_vec(), g, *p)
    };
    let mapper = pipeline.mapper_mut();
    let chi2_planned = mapper.smoother().chi2();
    let full = mapper.settle()?;
    let chi2_left_rel = (chi2_planned - full.chi2_after) / full.chi2_after;
    let t = Instant::now();
    let marginals = mapper.smoother().marginals()?;
    let marginals_ms = t.elapsed().as_secs_f64() * 1e3;
    let current = mapper
        .current_pose_key()
        .ok_or_else(|| anyhow::anyhow!("no keyframe"))?;
    let belief = Belief {
        estimate: mapper.smoother().estimate(),
        current_pose: current,
        preserved: mapper.preserved(),
        marginals: &marginals,
    };
    let t = Instant::now();
    Planner::plan(&belief, &candidates, goal, &params)?;
    let planner_ms = t.elapsed().as_secs_f64() * 1e3;
    Ok((chi2_left_rel, marginals_ms, planner_ms))
}

/// Runs the benchmark.
pub fn run(args: BenchDaemonArgs) -> anyhow::Result<ExitCode> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let worlds: Vec<World> = ["one-landmark", "multi-landmark"]
        .iter()
        .map(|w| World::load(&root.join(format!("sitl/worlds/{w}.toml"))))
        .collect::<Result<_, _>>()?;
    let target_s = args.minutes * 60.0;
    let (cpu0, wall0) = (cpu_s(), Instant::now());
    let mut flown_s = 0.0;
    let mut odo = Vec::new();
    let mut plan_ms = Vec::new();
    let mut count_ms = Vec::new();
    let mut flights = 0;
    let mut seed = 1;
    while flown_s < target_s {
        for w in &worlds {
            let cfg = demo_config(w, None)?;
            let mut f = Flight::new(
                w,
                seed,
                &cfg,
                IdentificationMode::Viewpoint,
                SmootherParams::default(),
                None,
            )?;
            f.fly_to_goal(2_000.0, None, &mut |_, _| true)?;
            flown_s += f.now_us as f64 * 1e-6;
            odo.extend(f.daemon.odometry_ms.iter().copied());
            plan_ms.extend(f.daemon.plan_ms.iter().copied());
            count_ms.extend(f.daemon.trigger_to_count_ms.iter().copied());
            flights += 1;
        }
        seed += 1;
    }
    let cpu = cpu_s() - cpu0;
    let demo_rss_mb = peak_rss_mb().unwrap_or(f64::NAN);
    let large = if args.large_keyframes > 0 {
        Some(large_map(&args, &worlds[0])?)
    } else {
        None
    };
    odo.sort_by(f64::total_cmp);
    count_ms.sort_by(f64::total_cmp);
    let report = serde_json::json!({
        "simulated_s": flown_s,
        "flights": flights,
        "odometry_samples": odo.len(),
        "odometry_to_estimate_ms": {"median": percentile(&odo, 0.5), "p99": percentile(&odo, 0.99), "max": odo.last().copied().unwrap_or(f64::NAN)},
        "trigger_to_mission_count_ms": {"median": percentile(&count_ms, 0.5), "max": count_ms.last().copied().unwrap_or(f64::NAN)},
        "plan_ms_max": plan_ms.iter().copied().fold(f64::NAN, f64::max),
        "cpu_s_per_flight_min": cpu / (flown_s / 60.0),
        "peak_rss_mb": demo_rss_mb,
        "wall_s": wall0.elapsed().as_secs_f64(),
        "large_map": large.as_ref().map(|l| serde_json::json!({
            "keyframes": l.keyframes,
            "landmarks": l.landmarks,
            "candidates": l.candidates,
            "trigger_to_mission_count_ms": l.trigger_to_mission_count_ms,
            "plan_ms": l.plan_ms,
            "chosen": l.chosen,
            "settle_iterations": l.settle_iterations,
            "settle_chi2_left_rel": l.chi2_left_rel,
            "marginals_ms": l.marginals_ms,
            "planner_ms": l.planner_ms,
            "simulated_s": l.simulated_s,
            "wall_s": l.wall_s,
            "peak_rss_mb": peak_rss_mb().unwrap_or(f64::NAN),
        })),
        "not_measured": "frames_dropped (the in-process link drops none)",
    });
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "{flights} demo flights, {:.0} s simulated, {} odometry samples",
            flown_s,
            odo.len()
        );
        println!(
            "odometry -> estimate: median {:.3} ms, p99 {:.3} ms, max {:.2} ms",
            percentile(&odo, 0.5),
            percentile(&odo, 0.99),
            odo.last().copied().unwrap_or(f64::NAN)
        );
        println!(
            "trigger -> MISSION_COUNT: median {:.1} ms, max {:.1} ms",
            percentile(&count_ms, 0.5),
            count_ms.last().copied().unwrap_or(f64::NAN)
        );
        println!(
            "CPU {:.3} s per flight minute (SITL and daemon together), peak RSS {:.0} MB",
            cpu / (flown_s / 60.0),
            demo_rss_mb
        );
        if let Some(l) = &large {
            println!(
                "large map: {} keyframes, {} landmarks, {} candidates: trigger -> MISSION_COUNT {:.0} ms (settle + plan {:.0} ms: settle {} iterations leaving {:.1e} of chi2, then marginals {:.0} ms and planner {:.0} ms when run again), chose {}; {:.0} s flown in {:.0} s, peak RSS {:.0} MB",
                l.keyframes,
                l.landmarks,
                l.candidates,
                l.trigger_to_mission_count_ms,
                l.plan_ms,
                l.settle_iterations,
                l.chi2_left_rel,
                l.marginals_ms,
                l.planner_ms,
                l.chosen,
                l.simulated_s,
                l.wall_s,
                peak_rss_mb().unwrap_or(f64::NAN)
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

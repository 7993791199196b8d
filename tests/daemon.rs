//! The daemon against the SITL in one process, on a virtual clock, real frames both ways: the
//! whole loop on both thesis worlds, the choices, the flown outcome against the estimate, and
//! replay of the recorded flight.

use std::path::{Path, PathBuf};

use sightline::daemon::replay;
use sightline::estimation::smoother::SmootherParams;
use sightline::perception::IdentificationMode;
use sightline::rig::demo::{self, DemoOptions, DemoReport};
use sightline::sitl::world::World;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn world(name: &str) -> PathBuf {
    root().join(format!("sitl/worlds/{name}.toml"))
}

fn fly(
    name: &str,
    mode: IdentificationMode,
    seed: Option<u64>,
    tlog: Option<PathBuf>,
) -> DemoReport {
    demo::run(&DemoOptions {
        world: world(name),
        planner: mode,
        seed,
        speed: None,
        tlog,
        config: None,
        smoother: SmootherParams::default(),
        camera: None,
        save_frames: None,
    })
    .unwrap_or_else(|e| panic!("demo on {name} with {mode:?}: {e}"))
}

/// The 99 % bound of χ² with 3 degrees of freedom.
const CHI2_3_99: f64 = 11.345;

#[test]
fn viewpoint_chooses_t2_and_flies_it_to_the_goal_on_both_worlds() {
    for name in ["one-landmark", "multi-landmark"] {
        let r = fly(name, IdentificationMode::Viewpoint, None, None);
        assert_eq!(r.chosen, "T2", "{name}: {:?}", r.candidates);
        let t1 = &r.candidates["T1"];
        let t2 = &r.candidates["T2"];
        assert!(
            t1.reidentified_steps.is_empty(),
            "{name}: T1 sees the landmarks from behind"
        );
        assert!(
            !t2.reidentified_steps.is_empty(),
            "{name}: T2 closes the loop"
        );
        assert!(t2.predicted_sqrt_trace_m < t1.predicted_sqrt_trace_m);
        let o = &r.outcome;
        // The flown result agrees with the estimate's own uncertainty.
        assert!(
            o.nees < CHI2_3_99,
            "{name}: NEES {} (error {} m, sqrt-trace {} m)",
            o.nees,
            o.true_estimate_error_m,
            o.final_sqrt_trace_m
        );
        assert!(
            o.true_goal_error_m < 3.0 * o.final_sqrt_trace_m + 2.0,
            "{name}: {o:?}"
        );
        // The flown T2 re-identified on the way back, and the figure shows it with the
        // marginals' ellipses, which shrink after that closure at the survey's start.
        assert!(
            !r.reidentified_xy.is_empty(),
            "{name}: no re-identification flown"
        );
        assert!(
            r.ellipses_xy.len() >= 10,
            "{name}: {} ellipses",
            r.ellipses_xy.len()
        );
        let w = World::load(&world(name)).unwrap();
        let svg = demo::figure(&r, &w);
        assert!(
            svg.contains("re-identified") && svg.contains("3σ"),
            "{name}: figure legend"
        );
        // The prediction for the chosen path is close to what the flight ended with.
        let rel = (o.final_sqrt_trace_m - t2.predicted_sqrt_trace_m).abs() / o.final_sqrt_trace_m;
        assert!(
            rel < 0.35,
            "{name}: predicted {} vs flown {}",
            t2.predicted_sqrt_trace_m,
            o.final_sqrt_trace_m
        );
    }
}

#[test]
fn ideal_chooses_t1_on_both_worlds() {
    for name in ["one-landmark", "multi-landmark"] {
        let r = fly(name, IdentificationMode::Ideal, None, None);
        assert_eq!(r.chosen, "T1", "{name}: {:?}", r.candidates);
        assert!(
            !r.candidates["T1"].reidentified_steps.is_empty(),
            "ideal expects a closure on T1"
        );
    }
}

#[test]
fn replay_reaches_the_live_decisions_bit_for_bit() {
    let dir = std::env::temp_dir().join(format!("sightline-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let tlog = dir.join("flight.tlog");
    let live = fly(
        "one-landmark",
        IdentificationMode::Viewpoint,
        Some(5),
        Some(tlog.clone()),
    );
    let w = World::load(&world("one-landmark")).unwrap();
    let cfg = demo::demo_config(&w, None).unwrap();
    let r = replay::run(
        &tlog,
        &cfg,
        IdentificationMode::Viewpoint,
        SmootherParams::default(),
    )
    .unwrap();
    assert_eq!(
        r.decisions.len(),
        1,
        "{:#?}\nlive {:#?}",
        r.decisions
            .iter()
            .map(|d| (d.trigger, d.time_s, d.keyframes))
            .collect::<Vec<_>>(),
        (live.decision.trigger, live.decision.time_s)
    );
    assert_eq!(
        r.decisions[0], live.decision,
        "decision and predicted values identical"
    );
    for (a, b) in r.decisions[0]
        .candidates
        .iter()
        .zip(&live.decision.candidates)
    {
        assert_eq!(
            a.predicted_sqrt_trace_m.to_bits(),
            b.predicted_sqrt_trace_m.to_bits()
        );
    }
    assert!(!r.uploads.is_empty());
    assert_eq!(r.uploads, live.uploads, "uploaded waypoints identical");
    assert!(r.inbound > 1000, "{} inbound frames", r.inbound);
    std::fs::remove_dir_all(&dir).ok();
}

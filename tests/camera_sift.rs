//! The whole loop with the camera that looks: the SITL renders its landmarks and OpenCV's
//! SIFT + RANSAC decide their track ids; the daemon flies it unmodified (a build with
//! `--features vision`).

use std::path::{Path, PathBuf};

use sightline::estimation::smoother::SmootherParams;
use sightline::perception::IdentificationMode;
use sightline::rig::demo::{self, DemoOptions, DemoReport};
use sightline::sitl::appearance::FrontEndKind;

fn world(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("sitl/worlds")
        .join(name)
}

fn fly(name: &str, planner: IdentificationMode, save_frames: Option<PathBuf>) -> DemoReport {
    demo::run(&DemoOptions {
        world: world(name),
        planner,
        seed: None,
        speed: None,
        tlog: None,
        config: None,
        smoother: SmootherParams::default(),
        camera: Some(FrontEndKind::Sift),
        save_frames,
    })
    .unwrap_or_else(|e| panic!("demo --camera sift on {name}: {e}"))
}

#[test]
fn the_daemon_flies_the_sift_camera_and_the_loop_closes_on_t2() {
    let r = fly("one-landmark.toml", IdentificationMode::Viewpoint, None);
    assert_eq!(r.chosen, "T2");
    let c = &r.camera;
    assert_eq!(c.front_end, "sift");
    // First sight a new track; back on the SLAM leg's line along T2 the matcher knows it again.
    assert!(c.new_tracks >= 1 && c.reidentified >= 1, "{c:?}");
    assert_eq!(c.errors, 0, "{c:?}");
    assert!(c.max_stored_bytes <= 2_000_000, "{c:?}");
    assert!(r.outcome.true_goal_error_m < 3.0, "{:?}", r.outcome);
}

#[test]
fn under_sift_reality_viewpoint_planning_ends_nearer_the_goal_than_ideal() {
    // Ideal BSP takes T1, which sees the landmarks from their far side: SIFT does not know them
    // there, so no loop closes and the drift stays.
    let ideal = fly("multi-landmark.toml", IdentificationMode::Ideal, None);
    let viewpoint = fly("multi-landmark.toml", IdentificationMode::Viewpoint, None);
    assert_eq!(ideal.chosen, "T1");
    assert_eq!(viewpoint.chosen, "T2");
    assert!(
        viewpoint.outcome.true_goal_error_m < ideal.outcome.true_goal_error_m,
        "viewpoint {:?} ideal {:?}",
        viewpoint.outcome,
        ideal.outcome
    );
}

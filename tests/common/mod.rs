//! The fault tests' shared flight: the one-landmark demo, seed 1, the viewpoint planner.

use std::path::Path;

use sightline::estimation::smoother::SmootherParams;
use sightline::perception::IdentificationMode;
use sightline::rig::demo::{Flight, demo_config};
use sightline::sitl::world::World;

/// Virtual seconds a faulted flight may take to reach the goal.
pub const MAX_S: f64 = 600.0;

/// The one-landmark world.
pub fn world() -> World {
    World::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("sitl/worlds/one-landmark.toml"))
        .unwrap()
}

/// The demo's flight of that world, seed 1.
pub fn flight() -> Flight {
    let w = world();
    let cfg = demo_config(&w, None).unwrap();
    Flight::new(
        &w,
        1,
        &cfg,
        IdentificationMode::Viewpoint,
        SmootherParams::default(),
        None,
    )
    .unwrap()
}

/// True distance of the vehicle from the world's goal.
pub fn goal_error(f: &Flight, truth: &sightline::sitl::sim::TruthSample) -> f64 {
    (truth.p_world - f.ap.sim().world.goal_world).norm()
}

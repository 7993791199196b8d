//! One random world from its seed: landmarks (count and layout), a survey leg that maps them from
//! one side, the planning point at its end, and a goal, as a scenario the `slam` case's reality
//! can fly.

use nalgebra::{Rotation2, Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::estimation::UavPose;
use crate::planning::Candidate;
use crate::scenario::ScenarioConfig;
use crate::scenario::config::{
    CameraConfig, IdentificationConfig, LandmarkConfig, LegConfig, NoiseConfig,
};
use crate::scenario::sim::Envelope;

/// How the landmarks are laid out.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Layout {
    /// Evenly spaced on a line beside the leg (the thesis' multiple-landmark world).
    Line,
    /// A tight group beside the leg.
    Cluster,
    /// Anywhere beside the leg, on either side.
    Scatter,
}

/// The settings every world of a run shares.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldSettings {
    /// Fewest landmarks.
    pub landmarks_min: usize,
    /// Most landmarks.
    pub landmarks_max: usize,
    /// Flight altitude, metres.
    pub altitude_m: f64,
}

impl Default for WorldSettings {
    fn default() -> Self {
        WorldSettings {
            landmarks_min: 1,
            landmarks_max: 5,
            altitude_m: 10.0,
        }
    }
}

/// A generated world.
#[derive(Clone, Debug)]
pub struct World {
    /// Its seed.
    pub seed: u64,
    /// The layout drawn.
    pub layout: Layout,
    /// The scenario reality flies (its candidates are placeholders until generated).
    pub config: ScenarioConfig,
}

/// The sensor, noise and cone of the thesis geometry (docs/design.md §5), shared by every world.
fn thesis_sensors() -> (CameraConfig, NoiseConfig, IdentificationConfig) {
    (
        CameraConfig {
            fov_horizontal_half_deg: 45.0,
            fov_vertical_half_deg: 45.0,
            range_max_m: 60.0,
        },
        NoiseConfig {
            odometry_sigma_m_per_m: 0.05,
            odometry_sigma_yaw_deg_per_m: 0.005,
            range_sigma_m: 0.5,
            azimuth_sigma_deg: 1.0,
            elevation_sigma_deg: 1.0,
            prior_sigma_m: 0.01,
            prior_sigma_yaw_deg: 0.01,
        },
        IdentificationConfig { r_imp_deg: 35.0 },
    )
}

/// How many leg keyframes see `l` (truth and the reality's own envelope).
fn sightings(leg: &[UavPose], l: &Vector3<f64>, env: &Envelope) -> usize {
    leg.iter().filter(|x| env.visible(x, l)).count()
}

impl World {
    /// The world of `seed`. Every landmark is seen at least three times on the leg, so that
    /// all of them are mapped at the planning point.
    pub fn from_seed(seed: u64, settings: &WorldSettings) -> World {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (camera, noise, identification) = thesis_sensors();
        let h = settings.altitude_m;
        // The leg flies east from the origin in the world's own frame; the whole world is
        // rotated at the end so that nothing depends on the axes.
        let leg_len: f64 = rng.random_range(160.0..260.0);
        let layout = match rng.random_range(0..3) {
            0 => Layout::Line,
            1 => Layout::Cluster,
            _ => Layout::Scatter,
        };
        let lo = settings.landmarks_min.max(1);
        let n = rng.random_range(lo..=settings.landmarks_max.max(lo));
        let side: f64 = if rng.random::<bool>() { 1.0 } else { -1.0 };
        let mut cfg = ScenarioConfig {
            name: format!("world-{seed}"),
            seed,
            altitude_m: h,
            keyframe_spacing_m: 2.0,
            goal: [0.0, 0.0],
            landmarks: Vec::new(),
            slam_leg: LegConfig {
                waypoints: vec![[0.0, 0.0], [leg_len, 0.0]],
            },
            candidates: Vec::new(),
            camera,
            noise,
            identification,
        };
        let env = Envelope::from_config(&cfg);
        let start = UavPose::new(Vector3::new(0.0, 0.0, h), 0.0);
        let mut leg = vec![start];
        leg.extend(
            Candidate::from_waypoints("leg", vec![[leg_len, 0.0, h]])
                .expand(&start, cfg.keyframe_spacing_m)
                .expect("a straight leg expands"),
        );
        let line_y = side * rng.random_range(12.0..35.0);
        let line_x0 = rng.random_range(10.0..(0.4 * leg_len));
        let line_dx = rng.random_range(15.0..25.0);
        let cluster = Vector2::new(
            rng.random_range(20.0..(leg_len - 90.0)),
            side * rng.random_range(15.0..35.0),
        );
        let mut landmarks: Vec<Vector3<f64>> = Vec::new();
        let mut i = 0;
        let mut tries = 0;
        while landmarks.len() < n && tries < 50 * n {
            tries += 1;
            let xy = match layout {
                Layout::Line => Vector2::new(line_x0 + line_dx * f64::from(i), line_y),
                Layout::Cluster => Vector2::new(
                    cluster.x + rng.random_range(-12.0..12.0),
                    cluster.y + rng.random_range(-8.0..8.0),
                ),
                Layout::Scatter => {
                    let s = if rng.random::<bool>() { 1.0 } else { -1.0 };
                    Vector2::new(
                        rng.random_range(10.0..(leg_len - 50.0)),
                        s * rng.random_range(10.0..40.0),
                    )
                }
            };
            i += 1;
            let l = Vector3::new(xy.x, xy.y, 0.0);
            let apart = landmarks.iter().all(|o| (o - l).norm() > 6.0);
            if apart && sightings(&leg, &l, &env) >= 3 {
                landmarks.push(l);
            }
        }
        if landmarks.is_empty() {
            // Always mapped: ahead-left of the leg's start, as in the thesis.
            landmarks.push(Vector3::new(50.0, 20.0 * side, 0.0));
        }
        // The goal: mostly beyond the landmarks from the leg, so that the short way passes them
        // from directions they were never seen from; sometimes anywhere around.
        let centroid =
            landmarks.iter().fold(Vector2::zeros(), |a, l| a + l.xy()) / landmarks.len() as f64;
        let goal = if rng.random::<f64>() < 0.8 {
            Vector2::new(
                rng.random_range(-20.0..(0.6 * leg_len)),
                centroid.y + side * rng.random_range(25.0..70.0),
            )
        } else {
            let t = rng.random_range(0.0..std::f64::consts::TAU);
            let r = rng.random_range(120.0..220.0);
            Vector2::new(leg_len + r * t.cos(), r * t.sin())
        };
        let rot = Rotation2::new(rng.random_range(0.0..std::f64::consts::TAU));
        let shift = Vector2::new(
            rng.random_range(-500.0..500.0),
            rng.random_range(-500.0..500.0),
        );
        let place = |p: Vector2<f64>| {
            let q = rot * p + shift;
            [q.x, q.y]
        };
        cfg.slam_leg.waypoints = vec![place(Vector2::zeros()), place(Vector2::new(leg_len, 0.0))];
        cfg.goal = place(goal);
        cfg.landmarks = landmarks
            .iter()
            .map(|l| {
                let [x, y] = place(l.xy());
                LandmarkConfig {
                    p_world: [x, y, l.z],
                }
            })
            .collect();
        World {
            seed,
            layout,
            config: cfg,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::sim::Simulation;

    #[test]
    fn worlds_are_seeded_and_the_leg_maps_every_landmark() {
        let settings = WorldSettings {
            landmarks_min: 2,
            landmarks_max: 4,
            ..WorldSettings::default()
        };
        let mut layouts = std::collections::BTreeSet::new();
        for seed in 0..30 {
            let w = World::from_seed(seed, &settings);
            assert_eq!(w.config, World::from_seed(seed, &settings).config);
            let n = w.config.landmarks.len();
            assert!((1..=4).contains(&n), "seed {seed}: {n} landmarks");
            let leg = Simulation::slam_leg(&w.config, seed).unwrap();
            for j in 0..n {
                let seen = leg.detections.iter().filter(|d| d.truth == j).count();
                assert!(
                    seen >= 3,
                    "seed {seed}: landmark {j} seen {seen} times on the leg"
                );
            }
            layouts.insert(format!("{:?}", w.layout));
        }
        assert_eq!(layouts.len(), 3, "{layouts:?}");
        assert_ne!(
            World::from_seed(1, &settings).config.goal,
            World::from_seed(2, &settings).config.goal
        );
    }
}

//! Seeded synthetic maps and candidate sets for tests and `sightline bench planner`: a
//! linear-Gaussian SLAM graph (information from the factors linearised at ground truth) of a
//! lawnmower survey over landmarks on the ground, with the preserved LOS of every observation.

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::candidate::Candidate;
use super::error::PlanError;
use super::marginal::{Layout, SparseInformation};
use super::params::PlannerParams;
use super::predict::{observation_jacobians, odometry_jacobians};
use crate::estimation::{Key, LinearFactor, Point3, UavPose, Values};
use crate::perception::{IdentificationMode, LosStore, ReidParams, assess};

/// Shape of a synthetic map.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapSpec {
    /// Number of keyframes of the SLAM history.
    pub keyframes: usize,
    /// Number of landmarks, uniform on the ground over the square.
    pub landmarks: usize,
    /// Side of the square area, metres (centred on the origin).
    pub area_m: f64,
    /// Flight altitude, metres.
    pub altitude_m: f64,
    /// Spacing of the survey rows, metres.
    pub row_spacing_m: f64,
    /// Distance between keyframes, metres.
    pub keyframe_spacing_m: f64,
}

impl Default for MapSpec {
    /// The benchmark's map: 5,000 keyframes every 2 m over 200 landmarks on a 310 m square
    /// (about 20 landmarks within range of a 60 m candidate).
    fn default() -> Self {
        MapSpec {
            keyframes: 5000,
            landmarks: 200,
            area_m: 310.0,
            altitude_m: 10.0,
            row_spacing_m: 40.0,
            keyframe_spacing_m: 2.0,
        }
    }
}

/// A synthetic SLAM belief: estimate (= ground truth), preserved LOS, full information.
#[derive(Clone, Debug)]
pub struct SyntheticMap {
    /// Keyframes `x0..` and landmarks `l0..`.
    pub estimate: Values,
    /// Every observation's (pose, landmark) pair.
    pub preserved: LosStore,
    /// The SLAM graph's information at the estimate.
    pub information: SparseInformation,
    /// The last keyframe.
    pub current_pose: Key,
    /// Number of landmark observations in the graph.
    pub observations: usize,
}

/// Generates a map with `spec`, the camera and noise of `params`, from `seed`.
pub fn generate_map(
    spec: &MapSpec,
    params: &PlannerParams,
    seed: u64,
) -> Result<SyntheticMap, PlanError> {
    if spec.keyframes == 0 {
        return Err(PlanError::InvalidParam {
            field: "keyframes",
            value: "0".into(),
            why: "must be >= 1",
        });
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let half = spec.area_m / 2.0;
    let landmarks: Vec<Vector3<f64>> = (0..spec.landmarks)
        .map(|_| {
            Vector3::new(
                rng.random_range(-half..half),
                rng.random_range(-half..half),
                0.0,
            )
        })
        .collect();
    // Lawnmower: east-west rows, then north-south columns, repeated until long enough.
    let z = spec.altitude_m;
    let rows = ((spec.area_m / spec.row_spacing_m).floor() as usize).max(1);
    let mut wps: Vec<[f64; 3]> = Vec::new();
    let per_cycle = 2.0 * (rows as f64 + 1.0) * (spec.area_m + spec.row_spacing_m);
    let cycles =
        ((spec.keyframes as f64 * spec.keyframe_spacing_m) / per_cycle).ceil() as usize + 1;
    for _ in 0..cycles {
        for r in 0..=rows {
            let y = -half + r as f64 * spec.row_spacing_m;
            let (a, b) = if r % 2 == 0 {
                (-half, half)
            } else {
                (half, -half)
            };
            wps.push([a, y, z]);
            wps.push([b, y, z]);
        }
        for c in 0..=rows {
            let x = half - c as f64 * spec.row_spacing_m;
            let (a, b) = if c % 2 == 0 {
                (half, -half)
            } else {
                (-half, half)
            };
            wps.push([x, a, z]);
            wps.push([x, b, z]);
        }
    }
    let start = UavPose::new(
        Vector3::new(-half, -half - spec.row_spacing_m, z),
        std::f64::consts::FRAC_PI_2,
    );
    let mut poses = vec![start];
    poses.extend(Candidate::from_waypoints("survey", wps).expand(&start, spec.keyframe_spacing_m)?);
    poses.truncate(spec.keyframes);

    let mut estimate = Values::new();
    let mut dims = Vec::new();
    for (i, x) in poses.iter().enumerate() {
        estimate.insert(Key::pose(i as u64), *x);
        dims.push((Key::pose(i as u64), 4));
    }
    for (j, l) in landmarks.iter().enumerate() {
        estimate.insert(Key::landmark(j as u64), Point3(*l));
        dims.push((Key::landmark(j as u64), 3));
    }
    let dm = |m: &[f64], r: usize, c: usize| nalgebra::DMatrix::from_row_slice(r, c, m);
    let mut factors = Vec::new();
    let prior = nalgebra::DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![
        100.0, 100.0, 100.0, 1000.0,
    ]));
    factors.push(LinearFactor {
        keys: vec![Key::pose(0)],
        b: nalgebra::DVector::zeros(4),
        jacobians: vec![prior],
    });
    for i in 1..poses.len() {
        let (a, b) = odometry_jacobians(&poses[i - 1], &poses[i], &params.odometry);
        factors.push(LinearFactor {
            keys: vec![Key::pose(i as u64 - 1), Key::pose(i as u64)],
            b: nalgebra::DVector::zeros(4),
            jacobians: vec![
                dm(a.transpose().as_slice(), 4, 4),
                dm(b.transpose().as_slice(), 4, 4),
            ],
        });
    }
    let ideal = ReidParams {
        mode: IdentificationMode::Ideal,
        ..params.reid
    };
    let mut preserved = LosStore::new();
    let mut observations = 0;
    let r2 = params.camera.max_range_m.powi(2);
    for (i, x) in poses.iter().enumerate() {
        for (j, l) in landmarks.iter().enumerate() {
            if (l - x.p_world).norm_squared() > r2
                || assess(&ideal, &params.camera, x, l, &[]).visible.is_err()
            {
                continue;
            }
            let Some((hp, hl)) = observation_jacobians(x, l, &params.camera, &params.observation)
            else {
                continue;
            };
            factors.push(LinearFactor {
                keys: vec![Key::pose(i as u64), Key::landmark(j as u64)],
                b: nalgebra::DVector::zeros(3),
                jacobians: vec![
                    dm(hp.transpose().as_slice(), 3, 4),
                    dm(hl.transpose().as_slice(), 3, 3),
                ],
            });
            preserved.add(Key::pose(i as u64), Key::landmark(j as u64));
            observations += 1;
        }
    }
    // Landmarks never seen get a weak prior so the information stays positive definite.
    for j in 0..landmarks.len() {
        if preserved.poses(Key::landmark(j as u64)).is_empty() {
            let w = nalgebra::DMatrix::identity(3, 3) * 1e-2;
            factors.push(LinearFactor {
                keys: vec![Key::landmark(j as u64)],
                b: nalgebra::DVector::zeros(3),
                jacobians: vec![w],
            });
        }
    }
    let information = SparseInformation::from_linear_factors(Layout::new(&dims), &factors)?;
    Ok(SyntheticMap {
        estimate,
        preserved,
        information,
        current_pose: Key::pose(poses.len() as u64 - 1),
        observations,
    })
}

/// `n` seeded two-leg waypoint candidates of `steps` look-ahead steps from `start`: a first leg in
/// a random direction, a turn of up to ±90°, a second leg, `steps · step_length_m` in all.
pub fn random_candidates(
    start: &UavPose,
    n: usize,
    steps: usize,
    step_length_m: f64,
    seed: u64,
) -> Vec<Candidate> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let total = steps as f64 * step_length_m;
    (0..n)
        .map(|i| {
            let h1 = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            let h2 =
                h1 + rng.random_range(-std::f64::consts::FRAC_PI_2..std::f64::consts::FRAC_PI_2);
            // Whole steps on the first leg, so the candidate has exactly `steps` poses.
            let k1 = rng.random_range(1..steps.max(2)) as f64;
            let (d1, d2) = (k1 * step_length_m, total - k1 * step_length_m);
            let p0 = start.p_world;
            let p1 = p0 + Vector3::new(h1.cos(), h1.sin(), 0.0) * d1;
            let p2 = p1 + Vector3::new(h2.cos(), h2.sin(), 0.0) * d2;
            Candidate::from_waypoints(
                format!("c{i}"),
                vec![[p1.x, p1.y, p1.z], [p2.x, p2.y, p2.z]],
            )
        })
        .collect()
}

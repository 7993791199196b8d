//! Seeded synthetic maps and candidate sets for tests and `sightline bench planner`: a
//! linear-Gaussian SLAM graph (information from the factors linearised at ground truth) of a
//! survey over landmarks on the ground, with the preserved LOS of every observation.
//!
//! Two survey layouts ([`Survey`]): a lawnmower cut wherever the keyframes run out, and
//! identical laps that always end at the same planning point, so that maps of different sizes
//! differ only in how many earlier laps they hold (the benchmark's flatness sweep).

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
    /// Layout of the survey.
    pub survey: Survey,
}

/// How the survey flies over the area.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Survey {
    /// East-west rows then north-south columns from the south-west corner, repeated and cut
    /// after `keyframes`: the current pose is wherever the survey stopped.
    Lawnmower,
    /// Identical laps over the central square of side `side_m` (east-west rows then north-south
    /// columns, `row_spacing_m` apart, then back to the first row), and a last partial lap that
    /// stops in the middle of the middle row. The keyframes are the last `keyframes` of that
    /// flight, so every map ends at the same pose with the same recent history, and once a map
    /// holds one whole lap it has seen every landmark from every direction it will ever see it
    /// from: a bigger map only adds earlier, identical laps (more keyframes, more observations,
    /// more preserved LOS of the same directions).
    Laps {
        /// Side of the surveyed square, metres (centred on the origin).
        side_m: f64,
    },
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
            survey: Survey::Lawnmower,
        }
    }
}

impl MapSpec {
    /// The benchmark's map: landmarks over a 420 m square, [`Survey::Laps`] of five rows and five
    /// columns 40 m apart over the central 160 m (1,920 m, 960 keyframes a lap), ending at the
    /// centre heading east; a 60 m candidate from there has about 20 landmarks in reach.
    pub fn bench(keyframes: usize, landmarks: usize) -> Self {
        MapSpec {
            keyframes,
            landmarks,
            area_m: 420.0,
            row_spacing_m: 40.0,
            survey: Survey::Laps { side_m: 160.0 },
            ..MapSpec::default()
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

#[cfg(test)]
impl SyntheticMap {
    /// Landmarks `l0..l{n}` as the γ pass takes them, with their preserved directions and,
    /// when `with_los`, their preserved lines of sight too.
    pub(crate) fn map_landmarks(
        &self,
        n: usize,
        with_los: bool,
    ) -> Vec<super::predict::MapLandmark> {
        let est = &self.estimate;
        (0..n as u64)
            .map(|j| {
                let key = Key::landmark(j);
                super::predict::MapLandmark {
                    key,
                    p_world: est.get::<Point3>(key).unwrap().0,
                    preserved: if with_los {
                        self.preserved.preserved(key, est).unwrap()
                    } else {
                        Vec::new()
                    },
                    directions: self.preserved.preserved_directions(key, est).unwrap(),
                }
            })
            .collect()
    }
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
    let z = spec.altitude_m;
    let poses = match spec.survey {
        Survey::Lawnmower => lawnmower(spec, half, z)?,
        Survey::Laps { side_m } => laps(spec, 0.5 * side_m, z)?,
    };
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

fn lawnmower(spec: &MapSpec, half: f64, z: f64) -> Result<Vec<UavPose>, PlanError> {
    // East-west rows, then north-south columns, repeated until long enough.
    let rows = ((spec.area_m / spec.row_spacing_m).floor() as usize).max(1);
    let mut wps: Vec<[f64; 3]> = Vec::new();
    let per_cycle = 2.0 * (rows as f64 + 1.0) * (spec.area_m + spec.row_spacing_m);
    let cycles =
        ((spec.keyframes as f64 * spec.keyframe_spacing_m) / per_cycle).ceil() as usize + 1;
    for _ in 0..cycles {
        for r in 0..=rows {
            let y = -half + r as f64 * spec.row_spacing_m;
            let (a, b) = if r.is_multiple_of(2) {
                (-half, half)
            } else {
                (half, -half)
            };
            wps.push([a, y, z]);
            wps.push([b, y, z]);
        }
        for c in 0..=rows {
            let x = half - c as f64 * spec.row_spacing_m;
            let (a, b) = if c.is_multiple_of(2) {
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
    Ok(poses)
}

fn laps(spec: &MapSpec, half: f64, z: f64) -> Result<Vec<UavPose>, PlanError> {
    if !(half > 0.0 && half.is_finite()) {
        return Err(PlanError::InvalidParam {
            field: "survey.side_m",
            value: (2.0 * half).to_string(),
            why: "must be finite and > 0",
        });
    }
    let lines = ((2.0 * half / spec.row_spacing_m).floor() as usize).max(1);
    // Row r (east-west) and column c (north-south) as (from, to), alternating direction.
    let row = |r: usize| {
        let y = -half + r as f64 * spec.row_spacing_m;
        let (a, b) = if r.is_multiple_of(2) {
            (-half, half)
        } else {
            (half, -half)
        };
        ([a, y, z], [b, y, z])
    };
    let column = |c: usize| {
        let x = half - c as f64 * spec.row_spacing_m;
        let (a, b) = if c.is_multiple_of(2) {
            (half, -half)
        } else {
            (-half, half)
        };
        ([x, a, z], [x, b, z])
    };
    let lap_start = UavPose::new(Vector3::new(-half, -half, z), 0.0);
    // One lap from the start of the first row, back to where it began.
    let mut lap = vec![row(0).1];
    for r in 1..=lines {
        lap.extend([row(r).0, row(r).1]);
    }
    for c in 0..=lines {
        lap.extend([column(c).0, column(c).1]);
    }
    lap.push([-half, -half, z]);
    // The partial lap: up to the middle of the middle row.
    let middle = lines.div_ceil(2);
    let mut tail = vec![row(0).1];
    for r in 1..middle {
        tail.extend([row(r).0, row(r).1]);
    }
    let (a, b) = row(middle);
    tail.extend([a, [0.5 * (a[0] + b[0]), a[1], z]]);
    // Expanded once and repeated, so every lap's keyframes are the same numbers.
    let lap = Candidate::from_waypoints("lap", lap).expand(&lap_start, spec.keyframe_spacing_m)?;
    let tail =
        Candidate::from_waypoints("tail", tail).expand(&lap_start, spec.keyframe_spacing_m)?;
    let laps = spec
        .keyframes
        .saturating_sub(tail.len())
        .div_ceil(lap.len());
    let mut poses = Vec::with_capacity(laps * lap.len() + tail.len() + 1);
    poses.push(lap_start);
    for _ in 0..laps {
        poses.extend_from_slice(&lap);
    }
    poses.extend_from_slice(&tail);
    let cut = poses.len().saturating_sub(spec.keyframes);
    poses.drain(..cut);
    Ok(poses)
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

//! Seeded synthetic sequences: a drone-like 3-D landmark SLAM run that revisits its own path.
//!
//! The vehicle flies a closed, wiggly loop at about 10 m altitude, one keyframe every ~2 m, with
//! its heading following the path; the loop is flown again and again (one lap every
//! `lap_keyframes` keyframes), so from the second lap on it re-observes the landmarks it mapped
//! before and closes loops through them. Landmarks lie on the ground in a corridor around the path;
//! a forward camera, pitched down, with a range sensor measures range, azimuth and elevation of the
//! most salient ones in view (a fixed per-landmark saliency, so tracks are long and consistent as
//! a feature tracker's would be). Odometry is the true relative motion plus noise that scales with
//! distance travelled.
//!
//! The sequence is grouped as issue #2 and GTSAM's iSAM2 runs group data: step `i` adds pose `i`
//! and every factor whose largest pose index is `i` (the prior on pose 0, the odometry from pose
//! `i−1`, and pose `i`'s observations); landmarks get a value at their first observation.

use std::sync::Arc;

use nalgebra::{Rotation3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::error::EstimationError;
use super::factor::{Factor, LinearFactor, NoiseModel};
use super::factors::{RangeAzEl, between_uav, prior, range_azimuth_elevation};
pub use super::geometry::CameraExtrinsic;
use super::geometry::{Point3, UavDelta, UavPose, wrap_angle};
use super::key::Key;
use super::values::Values;

/// Parameters of a synthetic online sequence. Lengths in metres, angles in radians.
#[derive(Clone, Debug, PartialEq)]
pub struct SyntheticParams {
    /// Number of keyframes (poses).
    pub keyframes: usize,
    /// Observations per keyframe (the most salient landmarks in view; fewer if fewer are in view).
    pub obs_per_keyframe: usize,
    /// Seed of every random draw.
    pub seed: u64,
    /// Distance flown between keyframes.
    pub keyframe_spacing_m: f64,
    /// Keyframes per lap of the loop: the path revisits itself with this period.
    pub lap_keyframes: usize,
    /// Mean flight altitude above the ground.
    pub altitude_m: f64,
    /// Amplitude of the slow altitude variation.
    pub altitude_variation_m: f64,
    /// Landmarks lie within this lateral distance of the path.
    pub corridor_half_width_m: f64,
    /// Landmarks per square metre of corridor.
    pub landmark_density_per_m2: f64,
    /// Half of the camera's horizontal field of view.
    pub hfov_half_rad: f64,
    /// Half of the camera's vertical field of view.
    pub vfov_half_rad: f64,
    /// Camera pitch below the body's forward axis.
    pub camera_pitch_down_rad: f64,
    /// Maximum measured range.
    pub max_range_m: f64,
    /// Odometry translation sigma per metre travelled, per axis.
    pub odometry_sigma_per_m: f64,
    /// Odometry yaw sigma per keyframe.
    pub odometry_yaw_sigma_rad: f64,
    /// Range sigma.
    pub range_sigma_m: f64,
    /// Azimuth and elevation sigma.
    pub angle_sigma_rad: f64,
    /// Sigma of the prior on pose 0, every component.
    pub prior_sigma: f64,
}

impl Default for SyntheticParams {
    /// The benchmark sequence of issue #2: 5,000 keyframes, ~10 observations each, a lap every
    /// 1,000 keyframes (five laps of a ~2 km loop).
    fn default() -> Self {
        SyntheticParams {
            keyframes: 5000,
            obs_per_keyframe: 10,
            seed: 7,
            keyframe_spacing_m: 2.0,
            lap_keyframes: 1000,
            altitude_m: 10.0,
            altitude_variation_m: 1.0,
            corridor_half_width_m: 40.0,
            landmark_density_per_m2: 0.006,
            hfov_half_rad: 45f64.to_radians(),
            vfov_half_rad: 30f64.to_radians(),
            camera_pitch_down_rad: 25f64.to_radians(),
            max_range_m: 60.0,
            odometry_sigma_per_m: 0.05,
            odometry_yaw_sigma_rad: 0.2f64.to_radians(),
            range_sigma_m: 0.5,
            angle_sigma_rad: 1f64.to_radians(),
            prior_sigma: 0.01,
        }
    }
}

impl SyntheticParams {
    fn validate(&self) -> Result<(), EstimationError> {
        let positive = [
            (
                "SyntheticParams.keyframe_spacing_m",
                self.keyframe_spacing_m,
            ),
            ("SyntheticParams.altitude_m", self.altitude_m),
            (
                "SyntheticParams.corridor_half_width_m",
                self.corridor_half_width_m,
            ),
            ("landmark_density_per_m2", self.landmark_density_per_m2),
            ("SyntheticParams.hfov_half_rad", self.hfov_half_rad),
            ("SyntheticParams.vfov_half_rad", self.vfov_half_rad),
            ("SyntheticParams.max_range_m", self.max_range_m),
            (
                "SyntheticParams.odometry_sigma_per_m",
                self.odometry_sigma_per_m,
            ),
            (
                "SyntheticParams.odometry_yaw_sigma_rad",
                self.odometry_yaw_sigma_rad,
            ),
            ("SyntheticParams.range_sigma_m", self.range_sigma_m),
            ("SyntheticParams.angle_sigma_rad", self.angle_sigma_rad),
            ("SyntheticParams.prior_sigma", self.prior_sigma),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(EstimationError::InvalidParameter {
                    name,
                    value: v,
                    requirement: "finite and > 0",
                });
            }
        }
        if self.keyframes == 0 {
            return Err(EstimationError::InvalidParameter {
                name: "SyntheticParams.keyframes",
                value: 0.0,
                requirement: ">= 1",
            });
        }
        if self.lap_keyframes < 16 {
            return Err(EstimationError::InvalidParameter {
                name: "SyntheticParams.lap_keyframes",
                value: self.lap_keyframes as f64,
                requirement: ">= 16",
            });
        }
        if !(self.altitude_variation_m.is_finite() && self.altitude_variation_m >= 0.0) {
            return Err(EstimationError::InvalidParameter {
                name: "SyntheticParams.altitude_variation_m",
                value: self.altitude_variation_m,
                requirement: "finite and >= 0",
            });
        }
        Ok(())
    }
}

/// One step of the online sequence: pose `index`, the landmarks first seen at it, and every factor
/// whose largest pose index is `index`.
#[derive(Debug)]
pub struct OnlineStep {
    /// The keyframe index of this step's pose.
    pub index: usize,
    /// Initial values of the new variables, from dead reckoning (odometry composed from pose 0)
    /// and, for landmarks, the first observation from the dead-reckoned pose.
    pub new_values: Values,
    /// The new factors (shared, so several solvers can be fed the same sequence).
    pub new_factors: Vec<Arc<dyn Factor>>,
    /// The measured relative motion from pose `index − 1` (yaw-frame translation, yaw change);
    /// `None` for pose 0.
    pub odometry: Option<(Vector3<f64>, f64)>,
    /// First observations of the new landmarks: (landmark key, range, azimuth, elevation).
    pub first_observations: Vec<(Key, [f64; 3])>,
}

/// A factor shared between graphs: forwards to the factor behind the `Arc`.
#[derive(Clone, Debug)]
pub struct SharedFactor(pub Arc<dyn Factor>);

impl Factor for SharedFactor {
    fn keys(&self) -> &[Key] {
        self.0.keys()
    }
    fn dim(&self) -> usize {
        self.0.dim()
    }
    fn linearize(&self, values: &Values) -> Result<LinearFactor, EstimationError> {
        self.0.linearize(values)
    }
    fn chi2(&self, values: &Values) -> Result<f64, EstimationError> {
        self.0.chi2(values)
    }
    fn linearize_with_chi2(&self, values: &Values) -> Result<(LinearFactor, f64), EstimationError> {
        self.0.linearize_with_chi2(values)
    }
}

impl OnlineStep {
    /// This step's factors as boxes for `Smoother::update` (they share the step's factors).
    pub fn factors(&self) -> Vec<Box<dyn Factor>> {
        self.new_factors
            .iter()
            .map(|f| Box::new(SharedFactor(f.clone())) as Box<dyn Factor>)
            .collect()
    }

    /// Initial values for this step's new variables predicted from a current estimate: the new
    /// pose is the estimate of pose `index − 1` composed with the odometry, new landmarks are
    /// placed by their first observation from that pose. This is how an online system initialises
    /// (the estimate has absorbed earlier loop closures; dead reckoning has not). Variables the
    /// estimate lacks fall back to `new_values`.
    pub fn initial_values_from(&self, estimate: &Values, camera: &CameraExtrinsic) -> Values {
        let mut out = self.new_values.clone();
        let (Some((dp, dyaw)), Some(index)) = (self.odometry, self.index.checked_sub(1)) else {
            return out;
        };
        let Ok(prev) = estimate.get::<UavPose>(Key::pose(index as u64)) else {
            return out;
        };
        let Ok(this) = self.new_values.get::<UavPose>(Key::pose(self.index as u64)) else {
            return out;
        };
        let mut pose = *prev;
        pose.p_world =
            prev.p_world + Rotation3::from_axis_angle(&Vector3::z_axis(), prev.yaw_rad) * dp;
        pose.yaw_rad = wrap_angle(prev.yaw_rad + dyaw);
        pose.roll_rad = this.roll_rad;
        pose.pitch_rad = this.pitch_rad;
        out.insert(Key::pose(self.index as u64), pose);
        for (key, z) in &self.first_observations {
            out.insert(*key, landmark_from_observation(camera, &pose, *z));
        }
        out
    }
}

/// The sequence's camera: forward, 10 cm ahead of and 5 cm below the body origin, pitched down.
fn sequence_camera(pitch_down_rad: f64) -> CameraExtrinsic {
    CameraExtrinsic::forward_pitched_down(Vector3::new(0.1, 0.0, -0.05), pitch_down_rad)
}

/// The landmark's position in the camera frame seen from `pose`.
fn point_in_camera(
    camera: &CameraExtrinsic,
    pose: &UavPose,
    p_world: &Vector3<f64>,
) -> Vector3<f64> {
    camera.to_camera(&pose.r_world_body(), &pose.p_world, p_world)
}

/// The world point at (range, azimuth, elevation) from `pose`: the inverse of the observation
/// model the factors use.
pub fn landmark_from_observation(camera: &CameraExtrinsic, pose: &UavPose, z: [f64; 3]) -> Point3 {
    let [range_m, az, el] = z;
    let p_cam = Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin()) * range_m;
    let p_body = camera.r_body_cam * p_cam + camera.t_body_cam;
    Point3(pose.r_world_body() * p_body + pose.p_world)
}

/// A generated online sequence with its ground truth.
#[derive(Debug)]
pub struct OnlineSequence {
    /// The steps, in order.
    pub steps: Vec<OnlineStep>,
    /// True keyframe poses.
    pub truth: Values,
    /// True landmark positions (only those observed at least once).
    pub truth_landmarks: Values,
    /// The camera extrinsic the observation factors use.
    pub camera: CameraExtrinsic,
    /// The parameters it was generated from.
    pub params: SyntheticParams,
}

/// Range, azimuth and elevation of a camera-frame point (FLU: x along the optical axis).
fn rae(p_cam: &Vector3<f64>) -> [f64; 3] {
    [
        p_cam.norm(),
        p_cam.y.atan2(p_cam.x),
        p_cam.z.atan2(p_cam.x.hypot(p_cam.y)),
    ]
}

/// The closed loop flown every lap: a wiggly oval scaled so its length is one lap.
struct LoopPath {
    /// Cumulative arc length at each sample and the sample points (x, y).
    s: Vec<f64>,
    xy: Vec<[f64; 2]>,
    length_m: f64,
}

impl LoopPath {
    fn new(length_m: f64) -> Self {
        const N: usize = 20_000;
        let shape = |phi: f64| {
            let r = 1.0 + 0.18 * (2.0 * phi).sin() + 0.08 * (3.0 * phi + 0.7).cos();
            [1.3 * r * phi.cos(), r * phi.sin()]
        };
        let mut pts: Vec<[f64; 2]> = (0..=N)
            .map(|i| shape(i as f64 / N as f64 * std::f64::consts::TAU))
            .collect();
        let raw_len: f64 = pts
            .windows(2)
            .map(|w| (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]))
            .sum();
        let scale = length_m / raw_len;
        for p in &mut pts {
            p[0] *= scale;
            p[1] *= scale;
        }
        let mut s = Vec::with_capacity(pts.len());
        let mut acc = 0.0;
        s.push(0.0);
        for w in pts.windows(2) {
            acc += (w[1][0] - w[0][0]).hypot(w[1][1] - w[0][1]);
            s.push(acc);
        }
        LoopPath {
            s,
            xy: pts,
            length_m: acc,
        }
    }

    /// Point and unit tangent at arc length `s` (taken modulo the loop length).
    fn at(&self, s: f64) -> ([f64; 2], [f64; 2]) {
        let s = s.rem_euclid(self.length_m);
        let i = match self.s.binary_search_by(|v| v.total_cmp(&s)) {
            Ok(i) => i.min(self.s.len() - 2),
            Err(i) => i.saturating_sub(1).min(self.s.len() - 2),
        };
        let (a, b) = (self.xy[i], self.xy[i + 1]);
        let seg = (self.s[i + 1] - self.s[i]).max(1e-12);
        let t = (s - self.s[i]) / seg;
        let p = [a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])];
        let tangent = [(b[0] - a[0]) / seg, (b[1] - a[1]) / seg];
        (p, tangent)
    }
}

struct TrueLandmark {
    p_world: Vector3<f64>,
    saliency: f64,
}

impl OnlineSequence {
    /// Generates the sequence. Deterministic in `params` (every draw comes from `params.seed`).
    pub fn generate(params: &SyntheticParams) -> Result<Self, EstimationError> {
        params.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
        let lap_length_m = params.lap_keyframes as f64 * params.keyframe_spacing_m;
        let path = LoopPath::new(lap_length_m);
        let camera = sequence_camera(params.camera_pitch_down_rad);

        // Landmarks: uniform in the corridor, binned by arc length for the visibility search.
        let n_landmarks =
            (params.landmark_density_per_m2 * lap_length_m * 2.0 * params.corridor_half_width_m)
                .round() as usize;
        let bin_m = params.max_range_m;
        let n_bins = ((lap_length_m / bin_m).ceil() as usize).max(1);
        let mut bins: Vec<Vec<usize>> = vec![Vec::new(); n_bins];
        let mut landmarks = Vec::with_capacity(n_landmarks);
        for j in 0..n_landmarks {
            let s = rng.random::<f64>() * lap_length_m;
            let u = (rng.random::<f64>() * 2.0 - 1.0) * params.corridor_half_width_m;
            let (p, t) = path.at(s);
            // Normal to the left of the direction of travel.
            let p_world = Vector3::new(p[0] - u * t[1], p[1] + u * t[0], 0.0);
            landmarks.push(TrueLandmark {
                p_world,
                saliency: rng.random::<f64>(),
            });
            bins[((s / bin_m) as usize).min(n_bins - 1)].push(j);
        }

        // True trajectory: the loop with a small lateral offset and altitude change per lap.
        let n_laps = params.keyframes.div_ceil(params.lap_keyframes) + 1;
        let lap_offsets: Vec<(f64, f64)> = (0..n_laps)
            .map(|_| {
                (
                    (rng.random::<f64>() * 2.0 - 1.0) * 3.0,
                    (rng.random::<f64>() * 2.0 - 1.0) * 0.5,
                )
            })
            .collect();
        let mut true_poses = Vec::with_capacity(params.keyframes);
        for k in 0..params.keyframes {
            let s = k as f64 * params.keyframe_spacing_m;
            let lap = k / params.lap_keyframes;
            let frac = (k % params.lap_keyframes) as f64 / params.lap_keyframes as f64;
            // Blend the lap offsets so consecutive laps join smoothly.
            let (o0, o1) = (lap_offsets[lap], lap_offsets[lap + 1]);
            let w = 0.5 - 0.5 * (std::f64::consts::PI * frac).cos();
            let lateral = o0.0 + w * (o1.0 - o0.0);
            let dz = o0.1 + w * (o1.1 - o0.1);
            let (p, t) = path.at(s);
            let yaw = t[1].atan2(t[0]);
            let z = params.altitude_m
                + params.altitude_variation_m * (std::f64::consts::TAU * s / 400.0).sin()
                + dz;
            let mut pose = UavPose::new(
                Vector3::new(p[0] - lateral * t[1], p[1] + lateral * t[0], z),
                yaw,
            );
            // Small attitude from wind and manoeuvring, known to the estimator.
            pose.roll_rad = 0.02 * (k as f64 * 0.05).sin();
            pose.pitch_rad = 0.015 * (k as f64 * 0.031).cos();
            true_poses.push(pose);
        }

        let gauss = |rng: &mut ChaCha8Rng| -> f64 { StandardNormal.sample(rng) };
        let odo_sigma = params.odometry_sigma_per_m * params.keyframe_spacing_m;
        let odo_noise = NoiseModel::diagonal(&[
            odo_sigma,
            odo_sigma,
            odo_sigma,
            params.odometry_yaw_sigma_rad,
        ])?;
        let obs_noise = NoiseModel::diagonal(&[
            params.range_sigma_m,
            params.angle_sigma_rad,
            params.angle_sigma_rad,
        ])?;
        let prior_noise = NoiseModel::isotropic(4, params.prior_sigma)?;

        let mut truth = Values::new();
        let mut truth_landmarks = Values::new();
        let mut steps = Vec::with_capacity(params.keyframes);
        let mut dead_reckoned: Option<UavPose> = None;
        let mut seen = vec![false; landmarks.len()];
        for (k, true_pose) in true_poses.iter().enumerate() {
            let key = Key::pose(k as u64);
            truth.insert(key, *true_pose);
            let mut new_values = Values::new();
            let mut new_factors: Vec<Arc<dyn Factor>> = Vec::new();
            let mut odometry = None;
            let estimate = match dead_reckoned {
                None => {
                    new_factors.push(Arc::new(prior(key, *true_pose, prior_noise.clone())?));
                    *true_pose
                }
                Some(prev_est) => {
                    let prev_true = &true_poses[k - 1];
                    let rel = prev_true.between(true_pose);
                    let noisy_dp = rel.dp_heading_m
                        + Vector3::new(gauss(&mut rng), gauss(&mut rng), gauss(&mut rng))
                            * odo_sigma;
                    let noisy_dyaw =
                        wrap_angle(rel.dyaw_rad + gauss(&mut rng) * params.odometry_yaw_sigma_rad);
                    odometry = Some((noisy_dp, noisy_dyaw));
                    new_factors.push(Arc::new(between_uav(
                        Key::pose(k as u64 - 1),
                        key,
                        UavDelta::new(noisy_dp, noisy_dyaw),
                        odo_noise.clone(),
                    )?));
                    let mut est = prev_est;
                    est.p_world = prev_est.p_world
                        + Rotation3::from_axis_angle(&Vector3::z_axis(), prev_est.yaw_rad)
                            * noisy_dp;
                    est.yaw_rad = wrap_angle(prev_est.yaw_rad + noisy_dyaw);
                    est.roll_rad = true_pose.roll_rad;
                    est.pitch_rad = true_pose.pitch_rad;
                    est
                }
            };
            new_values.insert(key, estimate);
            dead_reckoned = Some(estimate);

            // Visible landmarks: near the current arc position, in range and field of view.
            let s = (k as f64 * params.keyframe_spacing_m).rem_euclid(lap_length_m);
            let bin = (s / bin_m) as usize;
            let mut visible: Vec<(f64, usize)> = Vec::new();
            for db in [n_bins - 1, 0, 1, 2] {
                for &j in &bins[(bin + db) % n_bins] {
                    let p_cam = point_in_camera(&camera, true_pose, &landmarks[j].p_world);
                    let [range_m, az, el] = rae(&p_cam);
                    if p_cam.x > 0.0
                        && range_m <= params.max_range_m
                        && az.abs() <= params.hfov_half_rad
                        && el.abs() <= params.vfov_half_rad
                    {
                        visible.push((landmarks[j].saliency, j));
                    }
                }
            }
            visible.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            visible.dedup_by_key(|v| v.1);
            let mut first_observations = Vec::new();
            for &(_, j) in visible.iter().take(params.obs_per_keyframe) {
                let lkey = Key::landmark(j as u64);
                let [r, az, el] = rae(&point_in_camera(&camera, true_pose, &landmarks[j].p_world));
                let z = [
                    r + gauss(&mut rng) * params.range_sigma_m,
                    wrap_angle(az + gauss(&mut rng) * params.angle_sigma_rad),
                    el + gauss(&mut rng) * params.angle_sigma_rad,
                ];
                if !seen[j] {
                    seen[j] = true;
                    truth_landmarks.insert(lkey, Point3(landmarks[j].p_world));
                    new_values.insert(lkey, landmark_from_observation(&camera, &estimate, z));
                    first_observations.push((lkey, z));
                }
                let measured = RangeAzEl {
                    range_m: z[0],
                    azimuth_rad: z[1],
                    elevation_rad: z[2],
                };
                new_factors.push(Arc::new(range_azimuth_elevation(
                    key,
                    lkey,
                    measured,
                    camera,
                    obs_noise.clone(),
                )?));
            }
            steps.push(OnlineStep {
                index: k,
                new_values,
                new_factors,
                odometry,
                first_observations,
            });
        }
        Ok(OnlineSequence {
            steps,
            truth,
            truth_landmarks,
            camera,
            params: params.clone(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small() -> SyntheticParams {
        SyntheticParams {
            keyframes: 300,
            lap_keyframes: 100,
            ..SyntheticParams::default()
        }
    }

    #[test]
    fn landmark_placement_inverts_the_factor_model() {
        // New landmarks are placed by inverting the observation; the factor library's model
        // must map them back to the measurement, or initial values would start off biased.
        let cam = sequence_camera(0.4);
        let mut x = UavPose::new(Vector3::new(1.0, 2.0, 10.0), 0.7);
        x.roll_rad = 0.03;
        x.pitch_rad = -0.02;
        for z in [[30.0, 0.1, -0.3], [12.0, -0.6, -0.1], [55.0, 0.4, 0.2]] {
            let l = landmark_from_observation(&cam, &x, z);
            let pred = crate::estimation::factors::predict_range_azimuth_elevation(&x, &l.0, &cam)
                .unwrap();
            let back = [pred.z.range_m, pred.z.azimuth_rad, pred.z.elevation_rad];
            for (a, b) in back.iter().zip(z) {
                assert!((a - b).abs() < 1e-12, "{back:?} vs {z:?}");
            }
            let p = point_in_camera(&cam, &x, &l.0);
            assert!((p - pred.p_cam).norm() < 1e-12);
        }
    }

    #[test]
    fn sequence_is_grouped_by_largest_pose_index_and_revisits_landmarks() {
        let seq = OnlineSequence::generate(&small()).unwrap();
        assert_eq!(seq.steps.len(), 300);
        let mut known: Vec<Key> = Vec::new();
        let mut obs = 0usize;
        let mut first_seen = std::collections::BTreeMap::new();
        let mut revisits = 0usize;
        for step in &seq.steps {
            known.extend(step.new_values.keys());
            assert!(step.new_values.contains(Key::pose(step.index as u64)));
            for f in &step.new_factors {
                let max_pose = f
                    .keys()
                    .iter()
                    .filter(|k| k.is_pose())
                    .map(|k| k.index)
                    .max()
                    .unwrap();
                assert_eq!(max_pose, step.index as u64);
                for k in f.keys() {
                    assert!(
                        known.contains(k),
                        "factor at step {} uses unknown {k}",
                        step.index
                    );
                    if !k.is_pose() {
                        obs += 1;
                        let first = *first_seen.entry(*k).or_insert(step.index);
                        if step.index - first >= 50 {
                            revisits += 1;
                        }
                    }
                }
            }
        }
        let per_kf = obs as f64 / 300.0;
        assert!(
            (8.0..=10.0).contains(&per_kf),
            "observations per keyframe {per_kf}"
        );
        assert!(revisits > 500, "only {revisits} observations close a loop");
    }

    #[test]
    fn observations_are_consistent_with_truth() {
        let seq = OnlineSequence::generate(&SyntheticParams {
            keyframes: 40,
            ..small()
        })
        .unwrap();
        let mut truth = seq.truth.clone();
        for (k, v) in seq.truth_landmarks.iter() {
            truth.insert_variable(k, v.clone());
        }
        let chi2: f64 = seq
            .steps
            .iter()
            .flat_map(|s| s.new_factors.iter())
            .map(|f| f.chi2(&truth).unwrap())
            .sum();
        let dof: usize = seq
            .steps
            .iter()
            .flat_map(|s| s.new_factors.iter())
            .map(|f| f.dim())
            .sum();
        // χ² of the true values is χ²(dof): mean dof, sd sqrt(2 dof).
        assert!(
            (chi2 - dof as f64).abs() < 5.0 * (2.0 * dof as f64).sqrt(),
            "chi2 {chi2} dof {dof}"
        );
    }

    #[test]
    fn generation_is_deterministic_and_validates_input() {
        let p = SyntheticParams {
            keyframes: 50,
            ..small()
        };
        let a = OnlineSequence::generate(&p).unwrap();
        let b = OnlineSequence::generate(&p).unwrap();
        for (sa, sb) in a.steps.iter().zip(&b.steps) {
            assert_eq!(sa.new_values, sb.new_values);
            assert_eq!(
                format!("{:?}", sa.new_factors),
                format!("{:?}", sb.new_factors)
            );
        }
        let err = OnlineSequence::generate(&SyntheticParams {
            max_range_m: -1.0,
            ..p
        })
        .unwrap_err();
        assert!(err.to_string().contains("max_range_m"), "{err}");
    }
}

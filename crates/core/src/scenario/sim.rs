//! "Reality": seeded odometry and range–azimuth–elevation detections along the ground truth, and a
//! simulated front end that decides re-identification from ground truth with the hard cone.
//!
//! The front end is deliberately independent of the planner's γ prediction (`perception`): the
//! experiment asks whether the prediction matches what happens, so "what happens" must not be
//! computed by the code under test.

use nalgebra::Vector3;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use rand_distr::StandardNormal;

use super::config::ScenarioConfig;
use super::error::ScenarioError;
use crate::estimation::{UavPose, wrap_angle};
use crate::planning::Candidate;

/// Relative motion between consecutive keyframes, measured in the frame of the earlier one.
#[derive(Clone, Debug, PartialEq)]
pub struct OdometryMeasurement {
    /// Index of the earlier keyframe.
    pub from: usize,
    /// Index of the later keyframe (`from + 1`).
    pub to: usize,
    /// Measured displacement in the body frame (FLU, yaw only) of `from`, metres.
    pub dp_body_m: Vector3<f64>,
    /// Measured yaw change, radians, wrapped.
    pub dyaw_rad: f64,
    /// Sigma per position axis, metres (scaled with the distance travelled).
    pub sigma_m: f64,
    /// Sigma of the yaw change, radians (scaled with the distance travelled).
    pub sigma_yaw_rad: f64,
}

/// How the front end identified a detection.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Identification {
    /// Not matched to any existing identity: the front end gave it a new one.
    New,
    /// Matched an existing identity through its cone of identification.
    Matched,
}

/// One detection of a landmark from a keyframe, with the identity the front end gave it.
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    /// Keyframe index.
    pub keyframe: usize,
    /// Index of the true landmark (hidden from the estimator; used for reporting).
    pub truth: usize,
    /// Identity index (the estimator's landmark variable).
    pub identity: usize,
    /// How the identity was decided.
    pub identification: Identification,
    /// Measured range, metres.
    pub range_m: f64,
    /// Measured azimuth in the camera frame, radians (positive left).
    pub azimuth_rad: f64,
    /// Measured elevation in the camera frame, radians (positive up).
    pub elevation_rad: f64,
}

/// A landmark identity of the front end: one true landmark may get several (new instances).
#[derive(Clone, Debug, PartialEq)]
pub struct Identity {
    /// The true landmark behind it.
    pub truth: usize,
    /// Keyframe at which it was created.
    pub created_at: usize,
    /// World-frame LOS `(λ_H, λ_V)` of every observation at which it was identified (from truth).
    pub preserved_los: Vec<(f64, f64)>,
}

/// World-frame line-of-sight angles `(λ_H, λ_V)` from `p` to `l` (docs/design.md §3).
pub fn los_angles(p_world: &Vector3<f64>, l_world: &Vector3<f64>) -> (f64, f64) {
    let r = l_world - p_world;
    (r.y.atan2(r.x), r.z.atan2(r.x.hypot(r.y)))
}

/// The exact `(range, azimuth, elevation)` of `l_world` seen from `pose` by the level forward
/// camera at the body origin.
pub fn range_azimuth_elevation(pose: &UavPose, l_world: &Vector3<f64>) -> (f64, f64, f64) {
    let r_body = pose.r_world_body().inverse() * (l_world - pose.p_world);
    (
        r_body.norm(),
        r_body.y.atan2(r_body.x),
        r_body.z.atan2(r_body.x.hypot(r_body.y)),
    )
}

/// The sensor envelope and identification cone reality uses.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Envelope {
    /// Horizontal field-of-view half-angle, radians.
    pub fov_h_rad: f64,
    /// Vertical field-of-view half-angle, radians.
    pub fov_v_rad: f64,
    /// Detection range, metres.
    pub range_max_m: f64,
    /// Cone of identification half-angle, radians.
    pub r_imp_rad: f64,
}

impl Envelope {
    /// From a scenario.
    pub fn from_config(cfg: &ScenarioConfig) -> Self {
        Envelope {
            fov_h_rad: cfg.camera.fov_horizontal_half_deg.to_radians(),
            fov_v_rad: cfg.camera.fov_vertical_half_deg.to_radians(),
            range_max_m: cfg.camera.range_max_m,
            r_imp_rad: cfg.identification.r_imp_deg.to_radians(),
        }
    }

    /// Whether `l_world` is in the field of view and within range of `pose`.
    pub fn visible(&self, pose: &UavPose, l_world: &Vector3<f64>) -> bool {
        let (range, az, el) = range_azimuth_elevation(pose, l_world);
        range <= self.range_max_m && az.abs() <= self.fov_h_rad && el.abs() <= self.fov_v_rad
    }

    /// The hard split cone: some preserved LOS within `r_imp` horizontally (wrapped) and vertically.
    pub fn in_cone(&self, los: (f64, f64), preserved: &[(f64, f64)]) -> bool {
        preserved.iter().any(|s| {
            wrap_angle(los.0 - s.0).abs() < self.r_imp_rad && (los.1 - s.1).abs() < self.r_imp_rad
        })
    }
}

/// Reality along one flight: ground truth, measurements and the front end's identities.
#[derive(Clone, Debug)]
pub struct Simulation {
    /// True keyframe poses, index = keyframe.
    pub truth: Vec<UavPose>,
    /// Odometry between consecutive keyframes (`odometry[i]` goes from `i` to `i + 1`).
    pub odometry: Vec<OdometryMeasurement>,
    /// Detections, in keyframe order, then true-landmark order.
    pub detections: Vec<Detection>,
    /// The front end's identities.
    pub identities: Vec<Identity>,
    /// True landmark positions.
    pub landmarks: Vec<Vector3<f64>>,
}

struct Noise {
    odometry_sigma_m_per_m: f64,
    odometry_sigma_yaw_rad_per_m: f64,
    range_sigma_m: f64,
    azimuth_sigma_rad: f64,
    elevation_sigma_rad: f64,
}

impl Noise {
    fn from_config(cfg: &ScenarioConfig) -> Self {
        let n = &cfg.noise;
        Noise {
            odometry_sigma_m_per_m: n.odometry_sigma_m_per_m,
            odometry_sigma_yaw_rad_per_m: n.odometry_sigma_yaw_deg_per_m.to_radians(),
            range_sigma_m: n.range_sigma_m,
            azimuth_sigma_rad: n.azimuth_sigma_deg.to_radians(),
            elevation_sigma_rad: n.elevation_sigma_deg.to_radians(),
        }
    }
}

/// Keyframes every `spacing_m` along straight lines through `waypoints`, heading along the path.
fn expand(
    name: &str,
    start: &UavPose,
    waypoints: &[Vector3<f64>],
    spacing_m: f64,
) -> Result<Vec<UavPose>, ScenarioError> {
    let c = Candidate::from_waypoints(name, waypoints.iter().map(|w| [w.x, w.y, w.z]).collect());
    c.expand(start, spacing_m)
        .map_err(|e| ScenarioError::Planning(e.to_string()))
}

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    rng.sample::<f64, _>(StandardNormal)
}

/// The random stream of the SLAM leg; candidate `i` draws from stream `i + 1`, so the leg's
/// measurements are the same whichever candidate follows.
fn stream(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

impl Simulation {
    /// Reality along the SLAM leg, up to and including the planning point.
    ///
    /// Ground-truth keyframes come from the same motion model the planner expands candidates
    /// with, so a predicted step and a real keyframe are the same place along the path.
    pub fn slam_leg(cfg: &ScenarioConfig, seed: u64) -> Result<Self, ScenarioError> {
        let waypoints: Vec<Vector3<f64>> = cfg
            .slam_leg
            .waypoints
            .iter()
            .map(|w| cfg.at_altitude(*w))
            .collect();
        let first = waypoints[0];
        let yaw = (waypoints[1].y - first.y).atan2(waypoints[1].x - first.x);
        let start = UavPose::new(first, yaw);
        let mut truth = vec![start];
        truth.extend(expand(
            "slam_leg",
            &start,
            &waypoints[1..],
            cfg.keyframe_spacing_m,
        )?);
        let mut sim = Simulation {
            truth: Vec::new(),
            odometry: Vec::new(),
            detections: Vec::new(),
            identities: Vec::new(),
            landmarks: cfg.landmarks_world(),
        };
        let mut rng = stream(seed, 0);
        sim.advance(cfg, &truth, &mut rng);
        Ok(sim)
    }

    /// Reality continued from the end of `self` (the planning point) along candidate `index`.
    pub fn continued(
        &self,
        cfg: &ScenarioConfig,
        seed: u64,
        index: usize,
    ) -> Result<Self, ScenarioError> {
        let c = &cfg.candidates[index];
        let waypoints: Vec<Vector3<f64>> =
            c.waypoints.iter().map(|w| cfg.at_altitude(*w)).collect();
        self.continued_along(cfg, seed, index, &c.name, &waypoints)
    }

    /// Reality continued from the end of `self` through world-frame `waypoints` (any altitude),
    /// drawing from the random stream of candidate `index`.
    pub fn continued_along(
        &self,
        cfg: &ScenarioConfig,
        seed: u64,
        index: usize,
        name: &str,
        waypoints: &[Vector3<f64>],
    ) -> Result<Self, ScenarioError> {
        let start = *self
            .truth
            .last()
            .ok_or_else(|| ScenarioError::Planning("empty SLAM leg".into()))?;
        let truth = expand(name, &start, waypoints, cfg.keyframe_spacing_m)?;
        let mut sim = self.clone();
        let mut rng = stream(seed, index as u64 + 1);
        sim.advance(cfg, &truth, &mut rng);
        Ok(sim)
    }

    /// Index of the last keyframe.
    pub fn last_keyframe(&self) -> usize {
        self.truth.len().saturating_sub(1)
    }

    fn advance(&mut self, cfg: &ScenarioConfig, new_truth: &[UavPose], rng: &mut ChaCha8Rng) {
        let noise = Noise::from_config(cfg);
        let envelope = Envelope::from_config(cfg);
        for pose in new_truth {
            let k = self.truth.len();
            if let Some(prev) = self.truth.last() {
                let dp_world = pose.p_world - prev.p_world;
                let distance_m = dp_world.norm();
                let sigma_m = noise.odometry_sigma_m_per_m * distance_m;
                let sigma_yaw_rad = noise.odometry_sigma_yaw_rad_per_m * distance_m;
                let dp_true = prev.r_world_body().inverse() * dp_world;
                let n = Vector3::new(gauss(rng), gauss(rng), gauss(rng)) * sigma_m;
                let dyaw = wrap_angle(pose.yaw_rad - prev.yaw_rad + sigma_yaw_rad * gauss(rng));
                self.odometry.push(OdometryMeasurement {
                    from: k - 1,
                    to: k,
                    dp_body_m: dp_true + n,
                    dyaw_rad: dyaw,
                    sigma_m,
                    sigma_yaw_rad,
                });
            }
            self.truth.push(*pose);
            for (j, l) in self.landmarks.clone().iter().enumerate() {
                if !envelope.visible(pose, l) {
                    continue;
                }
                let los = los_angles(&pose.p_world, l);
                // Oldest identity first: matching the mapped landmark (a loop closure) wins over
                // tracking a newer instance of it.
                let matched = self
                    .identities
                    .iter()
                    .position(|id| id.truth == j && envelope.in_cone(los, &id.preserved_los));
                let (identity, identification) = match matched {
                    Some(i) => (i, Identification::Matched),
                    None => {
                        self.identities.push(Identity {
                            truth: j,
                            created_at: k,
                            preserved_los: Vec::new(),
                        });
                        (self.identities.len() - 1, Identification::New)
                    }
                };
                self.identities[identity].preserved_los.push(los);
                let (range, az, el) = range_azimuth_elevation(pose, l);
                self.detections.push(Detection {
                    keyframe: k,
                    truth: j,
                    identity,
                    identification,
                    range_m: range + noise.range_sigma_m * gauss(rng),
                    azimuth_rad: wrap_angle(az + noise.azimuth_sigma_rad * gauss(rng)),
                    elevation_rad: el + noise.elevation_sigma_rad * gauss(rng),
                });
            }
        }
    }

    /// Keyframes after `planning_index` at which an identity created at or before it is matched
    /// again — loop closures, not the tracking of a new instance. As steps: 1 = the first keyframe
    /// after the planning point. Sorted, without repeats.
    pub fn reidentified_steps(&self, planning_index: usize) -> Vec<usize> {
        let mut steps: Vec<usize> = self
            .detections
            .iter()
            .filter(|d| {
                d.keyframe > planning_index
                    && d.identification == Identification::Matched
                    && self.identities[d.identity].created_at <= planning_index
            })
            .map(|d| d.keyframe - planning_index)
            .collect();
        steps.dedup();
        steps
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one() -> ScenarioConfig {
        ScenarioConfig::builtin("one-landmark").unwrap()
    }

    #[test]
    fn measurements_are_exact_up_to_noise_and_seeded() {
        let cfg = one();
        let a = Simulation::slam_leg(&cfg, 7).unwrap();
        let b = Simulation::slam_leg(&cfg, 7).unwrap();
        let c = Simulation::slam_leg(&cfg, 8).unwrap();
        assert_eq!(a.detections, b.detections);
        assert_eq!(a.odometry, b.odometry);
        assert_ne!(a.odometry, c.odometry);
        assert_eq!(a.odometry.len(), 100);
        for o in &a.odometry {
            assert!((o.sigma_m - 0.1).abs() < 1e-12, "0.05 m per metre over 2 m");
            assert!((o.dp_body_m - Vector3::new(2.0, 0.0, 0.0)).norm() < 6.0 * 0.1 * 3f64.sqrt());
        }
        for d in &a.detections {
            let (r, az, el) = range_azimuth_elevation(&a.truth[d.keyframe], &a.landmarks[d.truth]);
            assert!(
                (d.range_m - r).abs() < 3.0
                    && (d.azimuth_rad - az).abs() < 0.1
                    && (d.elevation_rad - el).abs() < 0.1
            );
        }
    }

    #[test]
    fn the_slam_leg_maps_the_landmark_ahead_left_as_one_identity() {
        let leg = Simulation::slam_leg(&one(), 1).unwrap();
        assert_eq!(leg.identities.len(), 1);
        let first = &leg.detections[0];
        assert_eq!(
            (first.keyframe, first.identification),
            (0, Identification::New)
        );
        assert!(
            leg.detections[1..]
                .iter()
                .all(|d| d.identification == Identification::Matched)
        );
        // Seen from x = 0 until it leaves the 45° field of view at x = 30 (exactly on the edge).
        let last = leg.detections.last().unwrap();
        let x = leg.truth[last.keyframe].p_world.x;
        assert!((28.0..=30.0).contains(&x), "{x}");
        for (h, _) in &leg.identities[0].preserved_los {
            assert!(
                h.to_degrees() > 21.0 && h.to_degrees() <= 45.0 + 1e-9,
                "{}",
                h.to_degrees()
            );
        }
    }

    #[test]
    fn reality_gives_t1_a_new_instance_and_t2_a_loop_closure() {
        let cfg = one();
        let leg = Simulation::slam_leg(&cfg, 1).unwrap();
        let p = leg.last_keyframe();
        let t1 = leg.continued(&cfg, 1, 0).unwrap();
        let t2 = leg.continued(&cfg, 1, 1).unwrap();
        assert!(t1.reidentified_steps(p).is_empty());
        assert_eq!(
            t1.identities.len(),
            2,
            "a new instance, tracked (not re-created) over its frames"
        );
        let tracked: Vec<_> = t1.detections.iter().filter(|d| d.keyframe > p).collect();
        assert!(tracked.len() > 5);
        assert!(tracked.iter().all(|d| d.identity == 1));
        let steps = t2.reidentified_steps(p);
        assert!(!steps.is_empty());
        assert_eq!(t2.identities.len(), 1);
        // The loop closes on the leg along y = -20 after the detour (past 40 + 220 + 40 m).
        assert!(steps.iter().all(|s| *s > 150));
    }

    #[test]
    fn the_cone_wraps_across_pi() {
        let env = Envelope::from_config(&one());
        let a = (179f64.to_radians(), 0.0);
        assert!(env.in_cone(a, &[(-179f64.to_radians(), 0.0)]));
        assert!(!env.in_cone(a, &[(0.0, 0.0)]));
        assert!(
            !env.in_cone((0.0, 0.0), &[(35f64.to_radians(), 0.0)]),
            "strict at r_IMP"
        );
    }
}

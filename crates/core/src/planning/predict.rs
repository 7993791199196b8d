//! The predicted factors of one candidate: nominal poses, the γ pass (which landmark is
//! acquired at which step, against which preserved LOS), and the whitened Jacobians of the
//! predicted odometry and observation factors linearised at the nominal poses.

use nalgebra::{Matrix3, Matrix4, SMatrix, Vector3};

use super::params::{ObservationNoise, OdometryNoise, PlannerParams};
use super::report::{InstanceObservation, ObservationReport};
use crate::estimation::factors::{RaeFrame, predict_between_uav};
use crate::estimation::geometry::CameraExtrinsic;
use crate::estimation::{Key, UavPose};
use crate::perception::{
    Camera, ConeMetric, IdentificationMode, Los, LosDirection, NotAcquired, ReidParams, SplitCone,
};

/// 3×4 block (observation rows × pose tangent).
pub(crate) type M34 = SMatrix<f64, 3, 4>;

/// Whitened Jacobians of the predicted odometry factor between nominal poses `a` → `b`: the
/// estimation layer's `BetweenUav` model (relative motion in the yaw frame of `a`, docs/design.md
/// §2), with noise scaled with the distance travelled.
pub(crate) fn odometry_jacobians(
    a: &UavPose,
    b: &UavPose,
    noise: &OdometryNoise,
) -> (Matrix4<f64>, Matrix4<f64>) {
    let d = (b.p_world - a.p_world).norm().max(noise.min_distance_m);
    let w = Matrix4::from_diagonal(&nalgebra::Vector4::new(
        1.0 / (noise.sigma_per_m * d),
        1.0 / (noise.sigma_per_m * d),
        1.0 / (noise.sigma_per_m * d),
        1.0 / (noise.yaw_sigma_rad_per_m * d),
    ));
    let (_, ja, jb) = predict_between_uav(a, b);
    (w * ja, w * jb)
}

/// Whitened Jacobians (w.r.t. the pose `[dp, dψ]` and the landmark) of the predicted
/// (range, azimuth, elevation) observation of `l` from `x` through `camera`: the estimation
/// layer's `RangeAzimuthElevation` model. `None` where the azimuth is undefined (the landmark on
/// the camera's vertical axis or at its centre). Only the fixtures build maps one observation
/// at a time.
#[cfg(any(test, feature = "bench-fixtures"))]
pub(crate) fn observation_jacobians(
    x: &UavPose,
    l: &Vector3<f64>,
    camera: &Camera,
    noise: &ObservationNoise,
) -> Option<(M34, Matrix3<f64>)> {
    ObservationModel::new(camera, noise).jacobians(x, l)
}

/// The observation model with its extrinsic and whitening computed once (not per observation).
struct ObservationModel {
    extrinsic: CameraExtrinsic,
    whiten: Matrix3<f64>,
}

impl ObservationModel {
    fn new(camera: &Camera, noise: &ObservationNoise) -> Self {
        ObservationModel {
            extrinsic: camera.mount.extrinsic(),
            whiten: Matrix3::from_diagonal(&Vector3::new(
                1.0 / noise.range_m,
                1.0 / noise.azimuth_deg.to_radians(),
                1.0 / noise.elevation_deg.to_radians(),
            )),
        }
    }

    #[cfg(any(test, feature = "bench-fixtures"))]
    fn jacobians(&self, x: &UavPose, l: &Vector3<f64>) -> Option<(M34, Matrix3<f64>)> {
        let pred =
            crate::estimation::factors::predict_range_azimuth_elevation(x, l, &self.extrinsic)
                .ok()?;
        Some((self.whiten * pred.h_pose, self.whiten * pred.h_landmark))
    }

    /// The model at one pose, for many landmarks.
    fn at(&self, x: &UavPose) -> ObservationAtPose<'_> {
        ObservationAtPose {
            model: self,
            frame: RaeFrame::new(x, &self.extrinsic),
        }
    }
}

/// [`ObservationModel`] at one pose: the estimation layer's model with its per-pose part
/// computed once (its trigonometry and the unused angles were most of its cost per landmark).
struct ObservationAtPose<'a> {
    model: &'a ObservationModel,
    frame: RaeFrame,
}

impl ObservationAtPose<'_> {
    fn jacobians(&self, l_world: &Vector3<f64>) -> Option<(M34, Matrix3<f64>)> {
        let lin = self.frame.linearize(l_world).ok()?;
        let w = &self.model.whiten;
        Some((w * lin.h_pose, w * lin.h_landmark))
    }
}

/// What a predicted observation constrains.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Target {
    /// A landmark of the map (index into the prediction's `old` list).
    Old(usize),
    /// A new landmark instance spawned during the plan (index in spawn order).
    Instance(usize),
}

/// A predicted observation factor: whitened Jacobians on the step's pose and the target.
#[derive(Clone, Debug)]
pub(crate) struct PredictedObservation {
    pub target: Target,
    /// The first observation of a new instance (which has no prior).
    pub spawn: bool,
    pub h_pose: M34,
    pub h_l: Matrix3<f64>,
}

impl PredictedObservation {
    /// `[h_pose | h_l]` as three rows of seven, the layout the forward pass's kernels read.
    pub fn stacked_rows(&self) -> [[f64; 7]; 3] {
        std::array::from_fn(|a| {
            [
                self.h_pose[(a, 0)],
                self.h_pose[(a, 1)],
                self.h_pose[(a, 2)],
                self.h_pose[(a, 3)],
                self.h_l[(a, 0)],
                self.h_l[(a, 1)],
                self.h_l[(a, 2)],
            ]
        })
    }
}

/// One look-ahead step: odometry from the previous pose, then observations from this pose.
#[derive(Clone, Debug)]
pub(crate) struct PredictedStep {
    pub odo_prev: Matrix4<f64>,
    pub odo_next: Matrix4<f64>,
    pub observations: Vec<PredictedObservation>,
}

/// The predicted factors of one candidate under one Γ.
#[derive(Clone, Debug)]
pub(crate) struct Prediction {
    /// Map landmarks observed, in key order.
    pub old: Vec<Key>,
    pub n_instances: usize,
    pub steps: Vec<PredictedStep>,
    /// γ per step and landmark in reach.
    pub gammas: Vec<Vec<ObservationReport>>,
}

/// A map landmark as the planner sees it.
#[derive(Clone, Debug)]
pub(crate) struct MapLandmark {
    pub key: Key,
    pub p_world: Vector3<f64>,
    /// Preserved LOS of the SLAM history, from the current estimate, as angles (filled when the
    /// γ pass uses [`Angles`]).
    pub preserved: Vec<Los>,
    /// The same as directions (filled when the γ pass uses [`Directions`]).
    pub directions: Vec<LosDirection>,
}

/// How the γ pass represents a LOS and decides re-identification against preserved ones.
pub(crate) trait LosModel {
    /// The representation of one LOS.
    type Los: Copy;
    /// The LOS from `p` to `l`.
    fn between(&self, p: &Vector3<f64>, l: &Vector3<f64>) -> Self::Los;
    /// A map landmark's preserved LOS in this representation.
    fn preserved<'m>(&self, lm: &'m MapLandmark) -> &'m [Self::Los];
    /// The probability of re-identification of an in-view, in-range observation along `los`.
    fn p_reidentified(&self, los: &Self::Los, preserved: &[&[Self::Los]]) -> f64;
}

/// LOS as angles: every mode and metric, by [`ReidParams::p_reidentified_in`].
pub(crate) struct Angles<'a>(pub &'a ReidParams);

impl LosModel for Angles<'_> {
    type Los = Los;
    fn between(&self, p: &Vector3<f64>, l: &Vector3<f64>) -> Los {
        Los::between(p, l)
    }
    fn preserved<'m>(&self, lm: &'m MapLandmark) -> &'m [Los] {
        &lm.preserved
    }
    fn p_reidentified(&self, los: &Los, preserved: &[&[Los]]) -> f64 {
        self.0.p_reidentified_in(los, preserved)
    }
}

/// LOS as directions, without trigonometry: `ideal` (no cone), and `viewpoint` with the split
/// metric ([`SplitCone`], the same decisions as the angles').
pub(crate) struct Directions(Option<SplitCone>);

impl Directions {
    /// The direction model for `reid`, if it covers that mode and metric.
    pub(crate) fn for_params(reid: &ReidParams) -> Option<Directions> {
        match (reid.mode, reid.metric) {
            (IdentificationMode::Ideal, _) => Some(Directions(None)),
            (IdentificationMode::Viewpoint, ConeMetric::Split) => {
                Some(Directions(Some(reid.split_cone())))
            }
            _ => None,
        }
    }
}

impl LosModel for Directions {
    type Los = LosDirection;
    fn between(&self, p: &Vector3<f64>, l: &Vector3<f64>) -> LosDirection {
        LosDirection::between(p, l)
    }
    fn preserved<'m>(&self, lm: &'m MapLandmark) -> &'m [LosDirection] {
        &lm.directions
    }
    fn p_reidentified(&self, los: &LosDirection, preserved: &[&[LosDirection]]) -> f64 {
        match &self.0 {
            None => 1.0,
            Some(cone) if cone.contains_any(los, preserved) => 1.0,
            Some(_) => 0.0,
        }
    }
}

/// Decides γ where the probability is strictly between 0 and 1 (the soft mode).
pub(crate) trait GammaOracle {
    /// `landmark` is the index into the plan's landmark list; `instance` whether the decision
    /// is the match against a new instance rather than the map landmark.
    fn decide(&mut self, step: usize, landmark: usize, instance: bool, p: f64) -> bool;
}

/// Most likely outcome (`p ≥ 0.5`), used for the reported γ in soft mode.
pub(crate) struct MostLikely;

impl GammaOracle for MostLikely {
    fn decide(&mut self, _: usize, _: usize, _: bool, p: f64) -> bool {
        p >= 0.5
    }
}

struct Instance<L> {
    landmark: usize,
    los: Vec<L>,
}

/// Landmarks within detection range of at least one nominal position (indices into `map`).
pub(crate) fn in_reach(map: &[MapLandmark], poses: &[UavPose], max_range_m: f64) -> Vec<usize> {
    let (mut lo, mut hi) = (
        Vector3::repeat(f64::INFINITY),
        Vector3::repeat(f64::NEG_INFINITY),
    );
    for x in poses {
        lo = lo.inf(&x.p_world);
        hi = hi.sup(&x.p_world);
    }
    let r2 = max_range_m * max_range_m;
    (0..map.len())
        .filter(|&j| {
            let p = &map[j].p_world;
            let out = (0..3).any(|a| p[a] < lo[a] - max_range_m || p[a] > hi[a] + max_range_m);
            !out && poses.iter().any(|x| (x.p_world - p).norm_squared() <= r2)
        })
        .collect()
}

/// The γ pass and the predicted factors of one candidate.
pub(crate) fn predict(
    start: &UavPose,
    poses: &[UavPose],
    map: &[MapLandmark],
    reach: &[usize],
    params: &PlannerParams,
    oracle: &mut dyn GammaOracle,
) -> Prediction {
    match Directions::for_params(&params.reid) {
        Some(d) => predict_with(&d, start, poses, map, reach, params, oracle),
        None => predict_with(
            &Angles(&params.reid),
            start,
            poses,
            map,
            reach,
            params,
            oracle,
        ),
    }
}

fn predict_with<M: LosModel>(
    model: &M,
    start: &UavPose,
    poses: &[UavPose],
    map: &[MapLandmark],
    reach: &[usize],
    params: &PlannerParams,
    oracle: &mut dyn GammaOracle,
) -> Prediction {
    let hard_or_soft = params.reid.mode != IdentificationMode::Ideal;
    let camera = &params.camera;
    let view = camera.view_test();
    let observe = ObservationModel::new(camera, &params.observation);
    let r2 = camera.max_range_m * camera.max_range_m;
    let (r_body_cam, t_body_cam) = (camera.mount.r_body_cam(), camera.mount.t_body_cam());
    let mut planned: Vec<Vec<M::Los>> = vec![Vec::new(); reach.len()];
    let mut instances: Vec<Instance<M::Los>> = Vec::new();
    let mut old_slot: Vec<Option<usize>> = vec![None; reach.len()];
    let mut old_order: Vec<usize> = Vec::new();
    let mut steps = Vec::with_capacity(poses.len());
    let mut gammas = Vec::with_capacity(poses.len());
    let mut prev = *start;
    for (t, x) in poses.iter().enumerate() {
        let (odo_prev, odo_next) = odometry_jacobians(&prev, x, &params.odometry);
        let mut observations = Vec::new();
        let mut reports = Vec::with_capacity(reach.len());
        let frame = Camera::frame_with(x, &r_body_cam, &t_body_cam);
        let observe_here = observe.at(x);
        for (r, &j) in reach.iter().enumerate() {
            let lm = &map[j];
            let mut report = ObservationReport {
                landmark: lm.key,
                gamma: false,
                reason: None,
                p_reidentified: 0.0,
                instance: None,
            };
            // Range first (docs/design.md §3 condition 2): the squared distance, then the
            // camera-frame range as `Camera::in_range` measures it; then the field of view.
            let visible = if (lm.p_world - frame.t_world_cam).norm_squared() > r2 {
                Err(NotAcquired::OutOfRange)
            } else {
                let q = frame.to_camera(&lm.p_world);
                // As `Camera::in_range`: a NaN range is out of range.
                let in_range = q.norm() <= camera.max_range_m;
                if !in_range {
                    Err(NotAcquired::OutOfRange)
                } else if !view.in_view(camera, &q) {
                    Err(NotAcquired::OutOfView)
                } else {
                    // Straight above or below the camera the azimuth is undefined: no usable
                    // measurement.
                    observe_here
                        .jacobians(&lm.p_world)
                        .ok_or(NotAcquired::OutOfView)
                }
            };
            let (h_pose, h_l) = match visible {
                Ok(j) => j,
                Err(reason) => {
                    report.reason = Some(reason);
                    reports.push(report);
                    continue;
                }
            };
            let los = model.between(&x.p_world, &lm.p_world);
            let p = model.p_reidentified(&los, &[model.preserved(lm), &planned[r]]);
            report.p_reidentified = p;
            let hit = p >= 1.0 || (p > 0.0 && oracle.decide(t, j, false, p));
            if hit {
                let slot = *old_slot[r].get_or_insert_with(|| {
                    old_order.push(r);
                    old_order.len() - 1
                });
                observations.push(PredictedObservation {
                    target: Target::Old(slot),
                    spawn: false,
                    h_pose,
                    h_l,
                });
                if planned[r].capacity() == 0 {
                    // At most one a step: one allocation instead of a growing one.
                    planned[r].reserve_exact(poses.len() - t);
                }
                planned[r].push(los);
                report.gamma = true;
            } else {
                report.reason = Some(NotAcquired::NotReidentified);
                if params.model_new_instances && hard_or_soft {
                    let mut matched = None;
                    for (i, inst) in instances
                        .iter()
                        .enumerate()
                        .filter(|(_, i)| i.landmark == j)
                    {
                        let pi = model.p_reidentified(&los, &[&inst.los]);
                        if pi >= 1.0 || (pi > 0.0 && oracle.decide(t, j, true, pi)) {
                            matched = Some(i);
                            break;
                        }
                    }
                    let (id, spawn) = match matched {
                        Some(i) => (i, false),
                        None => {
                            instances.push(Instance {
                                landmark: j,
                                los: Vec::new(),
                            });
                            (instances.len() - 1, true)
                        }
                    };
                    instances[id].los.push(los);
                    observations.push(PredictedObservation {
                        target: Target::Instance(id),
                        spawn,
                        h_pose,
                        h_l,
                    });
                    report.instance = Some(InstanceObservation { id, spawned: spawn });
                }
            }
            reports.push(report);
        }
        steps.push(PredictedStep {
            odo_prev,
            odo_next,
            observations,
        });
        gammas.push(reports);
        prev = *x;
    }
    // Old slots are in first-observation order; renumber to key order (reach is in key order).
    let mut by_key: Vec<usize> = (0..old_order.len()).collect();
    by_key.sort_by_key(|&s| old_order[s]);
    let mut renumber = vec![0; old_order.len()];
    for (new, &s) in by_key.iter().enumerate() {
        renumber[s] = new;
    }
    for st in &mut steps {
        for o in &mut st.observations {
            if let Target::Old(s) = o.target {
                o.target = Target::Old(renumber[s]);
            }
        }
    }
    let old = by_key
        .iter()
        .map(|&s| map[reach[old_order[s]]].key)
        .collect();
    Prediction {
        old,
        n_instances: instances.len(),
        steps,
        gammas,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fd<const R: usize>(
        f: impl Fn(&[f64]) -> SMatrix<f64, R, 1>,
        x0: &[f64],
    ) -> nalgebra::DMatrix<f64> {
        let h = 1e-6;
        let mut out = nalgebra::DMatrix::zeros(R, x0.len());
        for k in 0..x0.len() {
            let (mut a, mut b) = (x0.to_vec(), x0.to_vec());
            a[k] += h;
            b[k] -= h;
            let d = (f(&a) - f(&b)) / (2.0 * h);
            for i in 0..R {
                out[(i, k)] = d[i];
            }
        }
        out
    }

    #[test]
    fn directions_and_angles_give_the_same_gamma_pass() {
        use crate::planning::synthetic::{MapSpec, generate_map, random_candidates};
        let params = PlannerParams::default();
        let spec = MapSpec {
            keyframes: 600,
            landmarks: 80,
            area_m: 200.0,
            ..MapSpec::default()
        };
        let map = generate_map(&spec, &params, 3).unwrap();
        let est = &map.estimate;
        let landmarks = map.map_landmarks(spec.landmarks, true);
        let start = *est.get::<UavPose>(map.current_pose).unwrap();
        let mut reidentified = 0;
        for mode in [IdentificationMode::Viewpoint, IdentificationMode::Ideal] {
            let p = PlannerParams {
                reid: ReidParams {
                    mode,
                    ..params.reid
                },
                ..params
            };
            let d = Directions::for_params(&p.reid).unwrap();
            for c in random_candidates(&start, 40, 30, p.step_length_m, 4) {
                let poses = c.expand(&start, p.step_length_m).unwrap();
                let reach = in_reach(&landmarks, &poses, p.camera.max_range_m);
                let a = predict_with(
                    &Angles(&p.reid),
                    &start,
                    &poses,
                    &landmarks,
                    &reach,
                    &p,
                    &mut MostLikely,
                );
                let b = predict_with(&d, &start, &poses, &landmarks, &reach, &p, &mut MostLikely);
                assert_eq!(a.gammas, b.gammas, "{}", c.name);
                assert_eq!((a.old, a.n_instances), (b.old, b.n_instances), "{}", c.name);
                reidentified += a.gammas.iter().flatten().filter(|o| o.gamma).count();
            }
        }
        assert!(reidentified > 1000, "{reidentified}");
    }

    #[test]
    fn odometry_jacobians_match_finite_differences() {
        let noise = OdometryNoise::default();
        let a = UavPose::new(Vector3::new(1.0, 2.0, 10.0), 0.7);
        let b = UavPose::new(Vector3::new(2.5, 3.1, 10.5), 1.1);
        let (ja, jb) = odometry_jacobians(&a, &b, &noise);
        let d = (b.p_world - a.p_world).norm();
        let w = Vector3::repeat(1.0 / (noise.sigma_per_m * d));
        let res = |x: &[f64]| {
            let (pa, pb) = (
                Vector3::new(x[0], x[1], x[2]),
                Vector3::new(x[4], x[5], x[6]),
            );
            let rt = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), x[3]).inverse();
            let rp = (rt * (pb - pa)).component_mul(&w);
            nalgebra::Vector4::new(
                rp.x,
                rp.y,
                rp.z,
                (x[7] - x[3]) / (noise.yaw_sigma_rad_per_m * d),
            )
        };
        let x0 = [
            a.p_world.x,
            a.p_world.y,
            a.p_world.z,
            a.yaw_rad,
            b.p_world.x,
            b.p_world.y,
            b.p_world.z,
            b.yaw_rad,
        ];
        let num = fd(res, &x0);
        for i in 0..4 {
            for k in 0..4 {
                assert!((num[(i, k)] - ja[(i, k)]).abs() < 1e-5, "ja {i} {k}");
                assert!((num[(i, k + 4)] - jb[(i, k)]).abs() < 1e-5, "jb {i} {k}");
            }
        }
    }

    /// A camera off the body origin, yawed and tilted, on a pose with roll and pitch: every term
    /// of the observation model's chain is exercised.
    fn offset_camera_and_tilted_pose() -> (Camera, UavPose) {
        let cam = Camera {
            mount: crate::perception::CameraMount {
                t_body_cam_m: [0.2, -0.1, 0.05],
                yaw_rad: 0.1,
                tilt_down_rad: 0.2,
            },
            ..Default::default()
        };
        let mut x = UavPose::new(Vector3::new(1.0, 2.0, 10.0), 0.4);
        x.roll_rad = 0.05;
        x.pitch_rad = -0.03;
        (cam, x)
    }

    #[test]
    fn observation_jacobians_at_a_pose_are_the_estimation_layers() {
        let noise = ObservationNoise::default();
        let (cam, x) = offset_camera_and_tilted_pose();
        let model = ObservationModel::new(&cam, &noise);
        let at = model.at(&x);
        for l in [
            Vector3::new(20.0, 9.0, 0.5),
            Vector3::new(-3.0, 40.0, -2.0),
            Vector3::new(1.0, 2.0, -30.0),
        ] {
            assert_eq!(at.jacobians(&l), model.jacobians(&x, &l), "{l:?}");
        }
        // At the camera centre both refuse.
        let centre = x.p_world + x.r_world_body() * cam.mount.t_body_cam();
        assert_eq!(at.jacobians(&centre), None);
        assert_eq!(model.jacobians(&x, &centre), None);
    }

    #[test]
    fn observation_jacobians_match_finite_differences() {
        let noise = ObservationNoise::default();
        let (cam, x) = offset_camera_and_tilted_pose();
        let l = Vector3::new(20.0, 9.0, 0.5);
        let (hp, hl) = observation_jacobians(&x, &l, &cam, &noise).unwrap();
        let w = Vector3::new(
            1.0 / noise.range_m,
            1.0 / noise.azimuth_deg.to_radians(),
            1.0 / noise.elevation_deg.to_radians(),
        );
        let res = |v: &[f64]| {
            let mut p = x;
            p.p_world = Vector3::new(v[0], v[1], v[2]);
            p.yaw_rad = v[3];
            let q = cam.point_in_camera(&p, &Vector3::new(v[4], v[5], v[6]));
            let m = Camera::measure(&q);
            Vector3::new(m.range_m, m.azimuth_rad, m.elevation_rad).component_mul(&w)
        };
        let num = fd(
            res,
            &[
                x.p_world.x,
                x.p_world.y,
                x.p_world.z,
                x.yaw_rad,
                l.x,
                l.y,
                l.z,
            ],
        );
        for i in 0..3 {
            for k in 0..4 {
                assert!(
                    (num[(i, k)] - hp[(i, k)]).abs() < 1e-4,
                    "hp {i} {k}: {} vs {}",
                    num[(i, k)],
                    hp[(i, k)]
                );
            }
            for k in 0..3 {
                assert!((num[(i, k + 4)] - hl[(i, k)]).abs() < 1e-4, "hl {i} {k}");
            }
        }
    }
}

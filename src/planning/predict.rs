//! The predicted factors of one candidate: nominal poses, the γ pass (which landmark is
//! acquired at which step, against which preserved LOS), and the whitened Jacobians of the
//! predicted odometry and observation factors linearised at the nominal poses.

use nalgebra::{Matrix3, Matrix4, SMatrix, Vector3};

use super::params::{ObservationNoise, OdometryNoise, PlannerParams};
use super::report::{InstanceObservation, ObservationReport};
use crate::estimation::factors::{predict_between_uav, predict_range_azimuth_elevation};
use crate::estimation::{Key, UavPose};
use crate::perception::{Camera, IdentificationMode, Los, NotAcquired, assess_in};

/// 3×4 block (observation rows × pose tangent).
pub(crate) type M34 = SMatrix<f64, 3, 4>;

/// Whitened Jacobians of the predicted odometry factor between nominal poses `a` → `b`: the
/// estimation layer's `BetweenUav` model (relative motion in the yaw frame of `a`, DESIGN §2),
/// with noise scaled with the distance travelled.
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
/// the camera's vertical axis or at its centre).
pub(crate) fn observation_jacobians(
    x: &UavPose,
    l: &Vector3<f64>,
    camera: &Camera,
    noise: &ObservationNoise,
) -> Option<(M34, Matrix3<f64>)> {
    let pred = predict_range_azimuth_elevation(x, l, &camera.mount.extrinsic()).ok()?;
    let w = Matrix3::from_diagonal(&Vector3::new(
        1.0 / noise.range_m,
        1.0 / noise.azimuth_deg.to_radians(),
        1.0 / noise.elevation_deg.to_radians(),
    ));
    Some((w * pred.h_pose, w * pred.h_landmark))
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
    /// Preserved LOS of the SLAM history, from the current estimate.
    pub preserved: Vec<Los>,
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

struct Instance {
    landmark: usize,
    los: Vec<Los>,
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
    let hard_or_soft = params.reid.mode != IdentificationMode::Ideal;
    let mut planned: Vec<Vec<Los>> = vec![Vec::new(); reach.len()];
    let mut instances: Vec<Instance> = Vec::new();
    let mut old_slot: Vec<Option<usize>> = vec![None; reach.len()];
    let mut old_order: Vec<usize> = Vec::new();
    let mut steps = Vec::with_capacity(poses.len());
    let mut gammas = Vec::with_capacity(poses.len());
    let mut prev = *start;
    for (t, x) in poses.iter().enumerate() {
        let (odo_prev, odo_next) = odometry_jacobians(&prev, x, &params.odometry);
        let mut observations = Vec::new();
        let mut reports = Vec::with_capacity(reach.len());
        let frame = params.camera.frame(x);
        let r2 = params.camera.max_range_m * params.camera.max_range_m;
        for (r, &j) in reach.iter().enumerate() {
            let lm = &map[j];
            // Range first (DESIGN §3 condition 2), without any trigonometry.
            if (lm.p_world - frame.t_world_cam).norm_squared() > r2 {
                reports.push(ObservationReport {
                    landmark: lm.key,
                    gamma: false,
                    reason: Some(NotAcquired::OutOfRange),
                    p_reidentified: 0.0,
                    instance: None,
                });
                continue;
            }
            let a = assess_in(
                &params.reid,
                &params.camera,
                &frame,
                &x.p_world,
                &lm.p_world,
                &[&lm.preserved, &planned[r]],
            );
            let mut report = ObservationReport {
                landmark: lm.key,
                gamma: false,
                reason: None,
                p_reidentified: a.p_reidentified,
                instance: None,
            };
            // Straight above or below the camera the azimuth is undefined: no usable measurement.
            let visible = a.visible.and_then(|_| {
                observation_jacobians(x, &lm.p_world, &params.camera, &params.observation)
                    .ok_or(NotAcquired::OutOfView)
            });
            let (h_pose, h_l) = match visible {
                Ok(j) => j,
                Err(reason) => {
                    report.reason = Some(reason);
                    report.p_reidentified = 0.0;
                    reports.push(report);
                    continue;
                }
            };
            let p = a.p_reidentified;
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
                planned[r].push(a.los);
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
                        let pi = params.reid.p_reidentified(&a.los, &inst.los);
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
                    instances[id].los.push(a.los);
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

    #[test]
    fn observation_jacobians_match_finite_differences() {
        let noise = ObservationNoise::default();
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

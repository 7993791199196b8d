//! Every factor's Jacobians against central differences, at seeded random points and near the
//! angle wraps, plus the measurement models' geometry.

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::estimation::factor::{Factor, Residual};
use crate::estimation::geometry::{
    Group, Point2, Point3, Pose2, Pose3, Rot3, UavPose, Unit3, wrap_angle,
};
use crate::estimation::testing::*;
use crate::estimation::values::Values;
use crate::estimation::{EstimationError, Manifold};

const STEP: f64 = 1e-6;
const TOL: f64 = 1e-6;

fn rng() -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(2)
}

fn camera() -> CameraExtrinsic {
    CameraExtrinsic {
        r_body_cam: Rot3::from_euler_angles(0.05, 0.3, -0.1),
        t_body_cam: Vector3::new(0.2, -0.05, -0.1),
    }
}

#[test]
fn prior_jacobians_are_exact_for_every_chart() {
    let mut rng = rng();
    let k = Key::pose(0);
    for _ in 0..50 {
        let mut v = Values::new();
        v.insert(k, random_uav_pose(&mut rng, 20.0));
        check_residual_jacobians(
            &PriorFactor::new(k, random_uav_pose(&mut rng, 20.0)),
            &v,
            STEP,
            TOL,
        )
        .unwrap();
        let mut v = Values::new();
        v.insert(k, random_pose2(&mut rng, 20.0));
        check_residual_jacobians(
            &PriorFactor::new(k, random_pose2(&mut rng, 20.0)),
            &v,
            STEP,
            TOL,
        )
        .unwrap();
        let mut v = Values::new();
        v.insert(k, random_point2(&mut rng, 20.0));
        check_residual_jacobians(
            &PriorFactor::new(k, random_point2(&mut rng, 20.0)),
            &v,
            STEP,
            TOL,
        )
        .unwrap();
        let mut v = Values::new();
        v.insert(k, random_point3(&mut rng, 20.0));
        check_residual_jacobians(
            &PriorFactor::new(k, random_point3(&mut rng, 20.0)),
            &v,
            STEP,
            TOL,
        )
        .unwrap();
    }
}

#[test]
fn prior_error_is_local_of_prior_and_zero_at_the_prior() {
    let k = Key::pose(3);
    let prior = Pose2::new(1.0, 2.0, FRAC_PI_2);
    let x = Pose2::new(1.015, 2.01, FRAC_PI_2 + 0.18);
    let mut v = Values::new();
    v.insert(k, x);
    let r = PriorFactor::new(k, prior).evaluate(&v, None).unwrap();
    assert!((r - prior.local(&x)).norm() < 1e-15);
    v.insert(k, prior);
    assert!(
        PriorFactor::new(k, prior)
            .evaluate(&v, None)
            .unwrap()
            .norm()
            < 1e-15
    );
    // A value of the wrong type is an error naming the key, not a panic.
    v.insert(k, Point2::new(0.0, 0.0));
    assert!(matches!(
        PriorFactor::new(k, prior).evaluate(&v, None),
        Err(EstimationError::WrongType { .. })
    ));
}

fn uav_values(a: UavPose, b: UavPose) -> Values {
    let mut v = Values::new();
    v.insert(Key::pose(0), a);
    v.insert(Key::pose(1), b);
    v
}

#[test]
fn between_uav_jacobians_random_and_near_the_yaw_wrap() {
    let mut rng = rng();
    for i in 0..100 {
        let mut a = random_uav_pose(&mut rng, 50.0);
        let mut b = random_uav_pose(&mut rng, 50.0);
        if i % 4 == 0 {
            // Headings either side of ±π: the predicted yaw change wraps.
            a.yaw_rad = PI - 1e-3;
            b.yaw_rad = -PI + 2e-3;
        }
        let noisy = UavDelta::new(
            a.between(&b).dp_heading_m + random_vector3(&mut rng, 0.1),
            a.between(&b).dyaw_rad + 0.05,
        );
        let f = BetweenUav::new(Key::pose(0), Key::pose(1), noisy);
        check_residual_jacobians(&f, &uav_values(a, b), STEP, TOL).unwrap();
    }
    // Exactly at ±π on both sides.
    let a = UavPose::new(Vector3::new(1.0, 2.0, 3.0), PI - 1e-4);
    let b = UavPose::new(Vector3::new(2.0, 1.0, 3.5), -PI + 1e-4);
    let f = BetweenUav::new(Key::pose(0), Key::pose(1), a.between(&b));
    check_residual_jacobians(&f, &uav_values(a, b), STEP, TOL).unwrap();
    assert!(f.evaluate(&uav_values(a, b), None).unwrap().norm() < 1e-12);
}

#[test]
fn between_uav_residual_is_the_yaw_frame_motion_with_wrapped_yaw() {
    // Heading north (ψ = π/2), moving 1 m north and 2 m west is (1 forward, 2 left).
    let a = UavPose::new(Vector3::new(5.0, 5.0, 10.0), FRAC_PI_2);
    let b = UavPose::new(Vector3::new(3.0, 6.0, 10.5), FRAC_PI_2 + 0.1);
    let d = a.between(&b);
    assert!((d.dp_heading_m - Vector3::new(1.0, 2.0, 0.5)).norm() < 1e-12);
    assert!((d.dyaw_rad - 0.1).abs() < 1e-12);
    // The measured yaw change −π + 0.05 against a predicted π − 0.05 is a 0.1 rad error, not 2π.
    let a = UavPose::new(Vector3::zeros(), 0.0);
    let b = UavPose::new(Vector3::zeros(), PI - 0.05);
    let f = BetweenUav::new(
        Key::pose(0),
        Key::pose(1),
        UavDelta::new(Vector3::zeros(), -PI + 0.05),
    );
    let r = f.evaluate(&uav_values(a, b), None).unwrap();
    assert!((r[3] - (-0.1)).abs() < 1e-12, "{r}");
    // Roll and pitch do not change the odometry prediction: it lives in the yaw-only frame.
    let tilted = a.with_attitude(0.2, -0.1);
    assert_eq!(tilted.between(&b), a.between(&b));
}

#[test]
fn uav_compose_inverts_between_and_rolls_poses_forward() {
    let mut rng = rng();
    for _ in 0..100 {
        let a = random_uav_pose(&mut rng, 100.0);
        let b = random_uav_pose(&mut rng, 100.0);
        let c = a.compose(&a.between(&b));
        assert!((c.p_world - b.p_world).norm() < 1e-9);
        assert!(wrap_angle(c.yaw_rad - b.yaw_rad).abs() < 1e-12);
        assert_eq!((c.roll_rad, c.pitch_rad), (a.roll_rad, a.pitch_rad));
        let d = UavDelta::new(random_vector3(&mut rng, 5.0), random_angle(&mut rng));
        let back = a.between(&a.compose(&d));
        assert!((back.dp_heading_m - d.dp_heading_m).norm() < 1e-9);
        assert!(wrap_angle(back.dyaw_rad - d.dyaw_rad).abs() < 1e-12);
    }
    // Rolling forward: 2 m ahead, then a quarter turn left, then 2 m ahead.
    let step = UavDelta::new(Vector3::new(2.0, 0.0, 0.0), 0.0);
    let turn = UavDelta::new(Vector3::zeros(), FRAC_PI_2);
    let p = UavPose::new(Vector3::zeros(), 0.0)
        .compose(&step)
        .compose(&turn)
        .compose(&step);
    assert!((p.p_world - Vector3::new(2.0, 2.0, 0.0)).norm() < 1e-12);
    assert!((p.yaw_rad - FRAC_PI_2).abs() < 1e-12);
}

fn rae_values(x: UavPose, l: Vector3<f64>) -> Values {
    let mut v = Values::new();
    v.insert(Key::pose(0), x);
    v.insert(Key::landmark(0), Point3(l));
    v
}

#[test]
fn range_azimuth_elevation_jacobians_random_and_near_wraps() {
    let mut rng = rng();
    let cam = camera();
    let mut checked = 0;
    while checked < 200 {
        let x = random_uav_pose(&mut rng, 50.0);
        let l = x.p_world + random_vector3(&mut rng, 30.0);
        let Ok(pred) = predict_range_azimuth_elevation(&x, &l, &cam) else {
            continue;
        };
        // Stay away from the azimuth wrap of the residual itself (checked separately below).
        if pred.z.azimuth_rad.abs() > PI - 0.01 {
            continue;
        }
        let meas = RangeAzEl {
            range_m: pred.z.range_m + 0.3,
            azimuth_rad: wrap_angle(pred.z.azimuth_rad + 0.005),
            elevation_rad: pred.z.elevation_rad - 0.004,
        };
        let f = RangeAzimuthElevation::new(Key::pose(0), Key::landmark(0), meas, cam);
        check_residual_jacobians(&f, &rae_values(x, l), STEP, TOL).unwrap();
        checked += 1;
    }
    // Poses either side of the yaw wrap, landmark behind the camera (azimuth near ±π).
    for yaw in [PI - 1e-4, -PI + 1e-4] {
        let x = UavPose::new(Vector3::new(0.0, 0.0, 10.0), yaw);
        let l = Vector3::new(20.0, 0.5, 0.0);
        let pred = predict_range_azimuth_elevation(&x, &l, &CameraExtrinsic::identity()).unwrap();
        assert!(pred.z.azimuth_rad.abs() > PI - 0.1);
        let meas = RangeAzEl {
            azimuth_rad: wrap_angle(pred.z.azimuth_rad + 0.01),
            ..pred.z
        };
        let f = RangeAzimuthElevation::new(
            Key::pose(0),
            Key::landmark(0),
            meas,
            CameraExtrinsic::identity(),
        );
        let r = f.evaluate(&rae_values(x, l), None).unwrap();
        assert!(
            (r[1] + 0.01).abs() < 1e-9,
            "azimuth residual must wrap: {r}"
        );
        check_residual_jacobians(&f, &rae_values(x, l), STEP, TOL).unwrap();
    }
}

#[test]
fn range_azimuth_elevation_follows_the_flu_conventions() {
    let id = CameraExtrinsic::identity();
    let z = |x: UavPose, l: Vector3<f64>, c: &CameraExtrinsic| {
        predict_range_azimuth_elevation(&x, &l, c).unwrap().z
    };
    let level = UavPose::new(Vector3::zeros(), 0.0);
    // Ahead-left is positive azimuth; above is positive elevation.
    let m = z(level, Vector3::new(10.0, 10.0, 0.0), &id);
    assert!((m.range_m - 200f64.sqrt()).abs() < 1e-12 && (m.azimuth_rad - FRAC_PI_4).abs() < 1e-12);
    assert!(m.elevation_rad.abs() < 1e-12);
    let m = z(level, Vector3::new(10.0, 0.0, 10.0), &id);
    assert!(m.azimuth_rad.abs() < 1e-12 && (m.elevation_rad - FRAC_PI_4).abs() < 1e-12);
    // Heading north, a landmark to the north is dead ahead.
    let north = UavPose::new(Vector3::new(1.0, 1.0, 0.0), FRAC_PI_2);
    let m = z(north, Vector3::new(1.0, 11.0, 0.0), &id);
    assert!(m.azimuth_rad.abs() < 1e-12 && (m.range_m - 10.0).abs() < 1e-12);
    // A camera pitched down by 0.5 rad sees a point 0.5 rad below the horizon on its axis.
    let down = CameraExtrinsic::forward_pitched_down(Vector3::zeros(), 0.5);
    let m = z(
        level,
        Vector3::new(0.5f64.cos(), 0.0, -0.5f64.sin()) * 30.0,
        &down,
    );
    assert!(
        m.azimuth_rad.abs() < 1e-12 && m.elevation_rad.abs() < 1e-12,
        "{m:?}"
    );
    // Pitching the body nose-down by 0.5 rad has the same effect (roll and pitch are applied).
    let nose_down = level.with_attitude(0.0, 0.5);
    let m = z(
        nose_down,
        Vector3::new(0.5f64.cos(), 0.0, -0.5f64.sin()) * 30.0,
        &id,
    );
    assert!(
        m.azimuth_rad.abs() < 1e-12 && m.elevation_rad.abs() < 1e-12,
        "{m:?}"
    );
    // The camera's offset on the body is subtracted: a camera 1 m forward sees 9 m.
    let offset = CameraExtrinsic {
        r_body_cam: Rot3::identity(),
        t_body_cam: Vector3::new(1.0, 0.0, 0.0),
    };
    assert!((z(level, Vector3::new(10.0, 0.0, 0.0), &offset).range_m - 9.0).abs() < 1e-12);
    // And the measurement model agrees with RangeAzEl::of_point on the camera-frame point.
    let p =
        predict_range_azimuth_elevation(&north, &Vector3::new(4.0, 7.0, -2.0), &camera()).unwrap();
    assert_eq!(RangeAzEl::of_point(&p.p_cam).unwrap(), p.z);
}

#[test]
fn range_azimuth_elevation_at_the_camera_centre_is_an_error_not_nan() {
    let cam = camera();
    let x = UavPose::new(Vector3::new(3.0, 4.0, 5.0), 1.0).with_attitude(0.1, 0.2);
    // The camera centre in the world: p + R_world_body · t_body_cam.
    let centre = x.p_world + x.r_world_body() * cam.t_body_cam;
    let meas = RangeAzEl {
        range_m: 1.0,
        azimuth_rad: 0.0,
        elevation_rad: 0.0,
    };
    let f = range_azimuth_elevation(
        Key::pose(0),
        Key::landmark(0),
        meas,
        cam,
        crate::estimation::NoiseModel::isotropic(3, 0.1).unwrap(),
    )
    .unwrap();
    let v = rae_values(x, centre);
    let err = f.chi2(&v).unwrap_err();
    assert!(
        matches!(err, EstimationError::NonFinite { near: Some(k), .. } if k == Key::landmark(0)),
        "{err}"
    );
    assert!(err.to_string().contains("camera centre"), "{err}");
    assert!(f.linearize(&v).is_err());
    // Straight above the camera the azimuth is undefined: also an error.
    let above = centre + x.r_world_body() * (cam.r_body_cam * Vector3::new(0.0, 0.0, 5.0));
    assert!(f.chi2(&rae_values(x, above)).is_err());
    // A non-finite measurement is refused when the factor is built.
    let bad = RangeAzEl {
        range_m: f64::NAN,
        azimuth_rad: 0.0,
        elevation_rad: 0.0,
    };
    assert!(
        range_azimuth_elevation(
            Key::pose(0),
            Key::landmark(0),
            bad,
            cam,
            crate::estimation::NoiseModel::isotropic(3, 0.1).unwrap()
        )
        .is_err()
    );
}

#[test]
fn convenience_constructors_check_noise_dimensions() {
    use crate::estimation::NoiseModel;
    let n3 = NoiseModel::isotropic(3, 0.1).unwrap();
    let n4 = NoiseModel::isotropic(4, 0.1).unwrap();
    assert!(
        prior(
            Key::pose(0),
            UavPose::new(Vector3::zeros(), 0.0),
            n3.clone()
        )
        .is_err()
    );
    assert!(
        prior(
            Key::pose(0),
            UavPose::new(Vector3::zeros(), 0.0),
            n4.clone()
        )
        .is_ok()
    );
    assert!(
        between_uav(
            Key::pose(0),
            Key::pose(1),
            UavDelta::new(Vector3::zeros(), 0.0),
            n3
        )
        .is_err()
    );
    assert!(
        between_uav(
            Key::pose(0),
            Key::pose(1),
            UavDelta::new(Vector3::zeros(), 0.0),
            n4
        )
        .is_ok()
    );
}

fn pair<A: crate::estimation::VariableType, B: crate::estimation::VariableType>(
    ka: Key,
    a: A,
    kb: Key,
    b: B,
) -> Values {
    let mut v = Values::new();
    v.insert(ka, a);
    v.insert(kb, b);
    v
}

fn assert_matrix_close(a: &nalgebra::DMatrix<f64>, want: &[f64], cols: usize, tol: f64) {
    let w = nalgebra::DMatrix::from_row_slice(want.len() / cols, cols, want);
    assert!((a - &w).amax() < tol, "got {a}, want {w}");
}

#[test]
fn pose2_factors_match_gtsam_4_3_values_and_jacobians() {
    // Printed by the gtsam 4.3.0 wheel (BetweenFactorPose2 / PriorFactorPose2 / BearingRangeFactor2D
    // with unit noise: unwhitenedError and linearize().jacobian()).
    let (k1, k2) = (Key::pose(1), Key::pose(2));
    let m = Pose2::new(0.5, 0.1, 0.4);
    let v = pair(
        k1,
        Pose2::new(0.2, 0.3, 2.9),
        k2,
        Pose2::new(1.5, 1.0, -2.5),
    );
    let mut jac = Vec::new();
    let r = BetweenPose2::new(k1, k2, m)
        .evaluate(&v, Some(&mut jac))
        .unwrap();
    assert!(
        (r - nalgebra::DVector::from_row_slice(&[-1.949298345, 0.081412519, 0.483185307])).amax()
            < 1e-8
    );
    assert_matrix_close(
        &jac[0],
        &[
            -0.808990406,
            -0.604333872,
            -0.101765155,
            0.604333872,
            -0.808990406,
            0.506429644,
            0.0,
            0.0,
            -1.0,
        ],
        3,
        1e-8,
    );
    assert_matrix_close(
        &jac[1],
        &[
            0.980468202,
            -0.241592654,
            -0.038090221,
            0.241592654,
            0.980468202,
            0.97794011,
            0.0,
            0.0,
            1.0,
        ],
        3,
        1e-8,
    );

    let r = PriorFactor::new(k1, m)
        .evaluate(&v, Some(&mut jac))
        .unwrap();
    assert!(
        (r - nalgebra::DVector::from_row_slice(&[0.293878936, 0.373076819, 2.5])).amax() < 1e-8
    );
    assert_matrix_close(
        &jac[0],
        &[
            0.415341772,
            -1.25,
            0.255265905,
            1.25,
            0.415341772,
            -0.059690495,
            0.0,
            0.0,
            1.0,
        ],
        3,
        1e-8,
    );

    let l = Key::landmark(1);
    let v = pair(k1, Pose2::new(1.0, 2.0, 0.3), l, Point2::new(4.0, 6.0));
    let r = BearingRange2D::new(k1, l, 1.0, 5.5)
        .evaluate(&v, Some(&mut jac))
        .unwrap();
    assert!((r - nalgebra::DVector::from_row_slice(&[-0.372704782, -0.5])).amax() < 1e-8);
    assert_matrix_close(
        &jac[0],
        &[
            0.1173914135,
            -0.1619236118,
            -1.0,
            -0.8096180588,
            -0.5869570673,
            0.0,
        ],
        3,
        1e-9,
    );
    assert_matrix_close(&jac[1], &[-0.16, 0.12, 0.6, 0.8], 2, 1e-12);
}

#[test]
fn pose2_factor_jacobians_random_and_near_pi() {
    let mut rng = rng();
    let (k1, k2, l) = (Key::pose(1), Key::pose(2), Key::landmark(0));
    for i in 0..100 {
        let mut a = random_pose2(&mut rng, 30.0);
        let mut b = random_pose2(&mut rng, 30.0);
        if i % 5 == 0 {
            a.theta = PI - 1e-4;
            b.theta = -PI + 1e-4;
        }
        // A measurement near the truth keeps the error away from the chart's edge at |θ| = π.
        let m = a
            .between(&b)
            .compose(&Pose2::new(0.1, -0.05, 0.02 * (f64::from(i) - 50.0) / 50.0));
        check_residual_jacobians(
            &BetweenPose2::new(k1, k2, m),
            &pair(k1, a, k2, b),
            STEP,
            TOL,
        )
        .unwrap();
        let p = random_point2(&mut rng, 30.0);
        let f = BearingRange2D::new(k1, l, random_angle(&mut rng), 10.0);
        let v = pair(k1, a, l, p);
        // Skip the rare draws where the bearing residual itself sits at its ±π wrap.
        if f.evaluate(&v, None).unwrap()[0].abs() < PI - 0.01 {
            check_residual_jacobians(&f, &v, STEP, TOL).unwrap();
        }
    }
    // Bearing residual across the wrap: predicted −π + 0.01, measured π − 0.01 → +0.02 (gtsam).
    let v = pair(
        k1,
        Pose2::new(0.0, 0.0, 0.0),
        l,
        Point2::new(-5.0, -5.0 * 0.01f64.tan()),
    );
    let r = BearingRange2D::new(k1, l, PI - 0.01, 5.5)
        .evaluate(&v, None)
        .unwrap();
    assert!((r[0] - 0.02).abs() < 1e-9, "{r}");
    // At the pose's origin: an error, not NaN.
    let v = pair(k1, Pose2::new(1.0, 1.0, 0.0), l, Point2::new(1.0, 1.0));
    assert!(matches!(
        BearingRange2D::new(k1, l, 0.0, 1.0).evaluate(&v, None),
        Err(EstimationError::NonFinite { .. })
    ));
}

#[test]
fn pose3_factors_match_gtsam_4_3_values_and_jacobians() {
    let (k1, k2, l) = (Key::pose(1), Key::pose(2), Key::landmark(1));
    let q1 = Pose3::new(
        Rot3::from_euler_angles(0.3, -0.2, 1.0),
        Vector3::new(1.0, 2.0, 3.0),
    );
    let q2 = Pose3::new(
        Rot3::from_euler_angles(-0.5, 0.4, 2.5),
        Vector3::new(-1.0, 0.5, 2.0),
    );
    let mz = Pose3::new(
        Rot3::from_euler_angles(0.1, 0.2, -0.3),
        Vector3::new(0.3, -0.2, 0.5),
    );
    let mut jac = Vec::new();
    let r = BetweenPose3::new(k1, k2, mz)
        .evaluate(&pair(k1, q1, k2, q2), Some(&mut jac))
        .unwrap();
    let want = [
        -1.103301872,
        0.198402408,
        1.792939388,
        -1.49710798,
        3.240270772,
        -1.482769515,
    ];
    assert!(
        (&r - nalgebra::DVector::from_row_slice(&want)).amax() < 1e-8,
        "{r}"
    );
    assert_matrix_close(
        &jac[0].rows(0, 1).into_owned(),
        &[-0.891348878, -0.666412909, 0.325427791, 0.0, 0.0, 0.0],
        6,
        1e-8,
    );
    assert_matrix_close(
        &jac[0].rows(3, 1).into_owned(),
        &[
            0.537692631,
            0.330367542,
            1.471413487,
            -0.891348878,
            -0.666412909,
            0.325427791,
        ],
        6,
        1e-8,
    );
    assert_matrix_close(
        &jac[1].rows(4, 1).into_owned(),
        &[
            -1.090704113,
            0.187416658,
            1.246078635,
            0.876705884,
            0.599852628,
            0.583768449,
        ],
        6,
        1e-8,
    );

    // BearingRangeFactor3D error, and the exact derivative of it (central differences through the wheel).
    let meas = Unit3::from_point(&Vector3::new(0.2, 0.5, 0.9)).unwrap();
    let v = pair(k1, q1, l, Point3::new(4.0, -1.0, 7.0));
    let r = BearingRange3D::new(k1, l, meas, 6.0)
        .evaluate(&v, Some(&mut jac))
        .unwrap();
    assert!(
        (&r - nalgebra::DVector::from_row_slice(&[-0.9851474739, 0.2375827508, -0.1690481052]))
            .amax()
            < 1e-9,
        "{r}"
    );
    let want_x = [
        0.9833377939,
        -0.0812493916,
        -0.0260649256,
        -0.014394142,
        -0.148636535,
        -0.0797115556, //
        -0.0685875954,
        0.575441104,
        0.3064046884,
        0.1117918301,
        0.0095537722,
        0.0070818093, //
        0.0,
        0.0,
        0.0,
        0.0155752868,
        0.4713830446,
        -0.881791038,
    ];
    assert_matrix_close(&jac[0], &want_x, 6, 1e-8);
}

#[test]
fn pose3_factor_jacobians_random_small_and_near_pi() {
    let mut rng = rng();
    let (k1, k2, l) = (Key::pose(1), Key::pose(2), Key::landmark(0));
    for i in 0..100 {
        let a = random_pose3(&mut rng, 30.0);
        let b = match i % 4 {
            // Relative rotation close to π.
            0 => a.compose(&Pose3::new(
                Rot3::from_scaled_axis(Vector3::new(0.6, -0.8, 0.0) * (PI - 1e-3)),
                random_vector3(&mut rng, 5.0),
            )),
            // Almost identical poses: the series branches.
            1 => a.retract(&[1e-8, -2e-8, 3e-9, 1e-3, 0.0, -2e-3]),
            _ => random_pose3(&mut rng, 30.0),
        };
        let noise = Pose3::expmap(&nalgebra::Vector6::new(0.01, -0.02, 0.015, 0.1, 0.05, -0.1));
        let m = a.between(&b).compose(&noise);
        check_residual_jacobians(
            &BetweenPose3::new(k1, k2, m),
            &pair(k1, a, k2, b),
            STEP,
            TOL,
        )
        .unwrap();
        check_residual_jacobians(&PriorFactor::new(k1, b), &pair(k1, a, k2, b), STEP, TOL).unwrap();
        // A landmark with a measured direction up to ~60° away from the predicted one.
        let p = random_point3(&mut rng, 30.0);
        let body = a.transform_to(&p.0);
        let meas_dir = body + random_vector3(&mut rng, 0.5 * body.norm());
        let Some(meas) = Unit3::from_point(&meas_dir) else {
            continue;
        };
        let f = BearingRange3D::new(k1, l, meas, body.norm() + 0.2);
        check_residual_jacobians(&f, &pair(k1, a, l, p), STEP, 1e-5).unwrap();
        // And exactly at the measurement (θ = 0, the series branch of θ/sin θ).
        let f = BearingRange3D::from_point(k1, l, &body).unwrap();
        check_residual_jacobians(&f, &pair(k1, a, l, p), STEP, 1e-5).unwrap();
        assert!(f.evaluate(&pair(k1, a, l, p), None).unwrap().norm() < 1e-9);
    }
    // Landmark at the pose's origin, or seen exactly opposite to the measurement: errors, not NaN.
    let a = Pose3::new(Rot3::identity(), Vector3::new(1.0, 2.0, 3.0));
    let f = BearingRange3D::from_point(k1, l, &Vector3::new(0.0, 0.0, 5.0)).unwrap();
    assert!(
        f.evaluate(&pair(k1, a, l, Point3::new(1.0, 2.0, 3.0)), None)
            .is_err()
    );
    assert!(
        f.evaluate(&pair(k1, a, l, Point3::new(1.0, 2.0, -2.0)), None)
            .is_err()
    );
}

#[test]
fn trackxyz_covariance_propagation_matches_gtsam() {
    // edge_se3_trackxyz_example.g2o: measured point (2, 1, 3) with the upper-triangular information
    // below; gtsam 4.3.0's readG2o builds a bearing-range factor with sigmas
    // [0.0267261242, 0.0267261242, 0.5] from it.
    let m = Vector3::new(2.0, 1.0, 3.0);
    let u = [
        72.57142857142857,
        -13.71428571428571,
        -41.14285714285714,
        93.14285714285714,
        -20.57142857142857,
        38.28571428571429,
    ];
    let info = nalgebra::Matrix3::new(u[0], u[1], u[2], u[1], u[3], u[4], u[2], u[4], u[5]);
    let sigma_p = info.try_inverse().unwrap();
    let s = bearing_range_covariance_from_point(&m, &sigma_p).unwrap();
    let want = nalgebra::Matrix3::from_diagonal(&Vector3::new(
        0.0267261242f64.powi(2),
        0.0267261242f64.powi(2),
        0.25,
    ));
    assert!((s - want).amax() < 1e-9, "{s}");
    let noise = bearing_range_noise_from_point_information(&m, &info).unwrap();
    let r = noise.sqrt_information();
    assert!(
        (r[(0, 0)] - 1.0 / 0.0267261242).abs() < 1e-5
            && (r[(2, 2)] - 2.0).abs() < 1e-9
            && r[(0, 1)].abs() < 1e-9
    );
    let f = BearingRange3D::from_point(Key::pose(7), Key::landmark(9), &m).unwrap();
    assert!((f.range_m - 14f64.sqrt()).abs() < 1e-12);
    assert!((f.bearing.unit_vector() - m / 14f64.sqrt()).norm() < 1e-15);
    assert!(bearing_range_covariance_from_point(&Vector3::zeros(), &sigma_p).is_err());
    assert!(bearing_range_noise_from_point_information(&m, &(-info)).is_err());
}

#[test]
fn robust_kernel_losses_and_weights() {
    use crate::estimation::RobustKernel;
    let huber = RobustKernel::Huber { k: 1.345 };
    assert!((huber.loss(0.5) - 0.125).abs() < 1e-15);
    assert!((huber.loss(-3.0) - (1.345 * 3.0 - 0.5 * 1.345 * 1.345)).abs() < 1e-12);
    assert_eq!(huber.weight(0.5), 1.0);
    assert!((huber.weight(3.0) - 1.345 / 3.0).abs() < 1e-15);
    // Continuous at the threshold, with ρ'(x) = w(x)·x on both sides.
    assert!((huber.loss(1.345 - 1e-12) - huber.loss(1.345 + 1e-12)).abs() < 1e-11);
    let cauchy = RobustKernel::Cauchy { k: 0.1 };
    assert!((cauchy.loss(1.0) - 0.005 * 101f64.ln()).abs() < 1e-15);
    assert!((cauchy.weight(1.0) - 1.0 / 101.0).abs() < 1e-15);
    for kernel in [huber, cauchy] {
        for x in [0.01, 0.5, 1.0, 1.345, 2.0, 10.0] {
            // Near 0 both are x²/2; the weight is ρ'(x)/x.
            let h = 1e-6;
            let d = (kernel.loss(x + h) - kernel.loss(x - h)) / (2.0 * h);
            assert!((d - kernel.weight(x) * x).abs() < 1e-6, "{kernel:?} at {x}");
        }
        assert!((kernel.loss(1e-4) - 0.5e-8).abs() < 1e-14);
    }
}

#[test]
fn robust_factor_linearisation_is_gtsams_reweighted_system() {
    use crate::estimation::{NoiseModel, RobustKernel};
    let mut rng = rng();
    let (k1, k2) = (Key::pose(1), Key::pose(2));
    let noise = NoiseModel::from_covariance(nalgebra::DMatrix::from_row_slice(
        3,
        3,
        &[0.04, 0.01, 0.0, 0.01, 0.09, 0.002, 0.0, 0.002, 0.01],
    ))
    .unwrap();
    for kernel in [
        RobustKernel::Huber { k: 1.345 },
        RobustKernel::Cauchy { k: 0.5 },
    ] {
        for outlier in [0.0, 0.3, 3.0] {
            let a = random_pose2(&mut rng, 10.0);
            let b = random_pose2(&mut rng, 10.0);
            let m = a
                .between(&b)
                .compose(&Pose2::new(0.05 + outlier, -0.1, 0.03 + 0.1 * outlier));
            let f = between_pose2(k1, k2, m, noise.clone())
                .unwrap()
                .with_robust(kernel);
            let v = pair(k1, a, k2, b);
            let lin = f.linearize(&v).unwrap();
            // GTSAM's Robust::WhitenSystem: b = √w·R·r, A = √w·R·H with w = w(‖R·r‖).
            let mut jac = Vec::new();
            let r = f.residual.evaluate(&v, Some(&mut jac)).unwrap();
            let e = noise.whiten(&r);
            let s = kernel.weight(e.norm()).sqrt();
            assert!((&lin.b - &e * s).amax() < 1e-12);
            for (aj, hj) in lin.jacobians.iter().zip(&jac) {
                assert!((aj - noise.whiten_matrix(hj) * s).amax() < 1e-12);
            }
            // chi2 is 2ρ(‖R·r‖), not the reweighted ‖b‖².
            assert!((f.chi2(&v).unwrap() - 2.0 * kernel.loss(e.norm())).abs() < 1e-12);
            // And the reweighted system has the robust cost's gradient: Aᵀb = ∇ρ (central
            // differences of chi2/2 through retract).
            for (kidx, key) in [k1, k2].into_iter().enumerate() {
                for j in 0..3 {
                    let mut d = [0.0; 3];
                    d[j] = 1e-6;
                    let mut plus = v.clone();
                    plus.insert(key, v.get::<Pose2>(key).unwrap().retract(&d));
                    d[j] = -1e-6;
                    let mut minus = v.clone();
                    minus.insert(key, v.get::<Pose2>(key).unwrap().retract(&d));
                    let g = (f.chi2(&plus).unwrap() - f.chi2(&minus).unwrap()) / 4e-6;
                    let atb = lin.jacobians[kidx].column(j).dot(&lin.b);
                    assert!(
                        (g - atb).abs() < 1e-5 * g.abs().max(1.0),
                        "{kernel:?} outlier {outlier}: {g} vs {atb}"
                    );
                }
            }
        }
    }
}

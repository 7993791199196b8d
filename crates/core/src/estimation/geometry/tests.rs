//! Manifold and group laws for every variable type, at seeded random points and near ±π.

use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::estimation::manifold::Manifold;
use crate::estimation::testing::*;

const TOL: f64 = 1e-9;

fn rng() -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(1)
}

#[test]
fn wrap_angle_maps_into_minus_pi_exclusive_to_pi_inclusive() {
    assert_eq!(wrap_angle(PI), PI);
    assert_eq!(wrap_angle(-PI), PI);
    assert!((wrap_angle(1.5 * PI) + FRAC_PI_2).abs() < 1e-12);
    assert!((wrap_angle(-7.0 * PI + 0.1) - (-PI + 0.1)).abs() < 1e-12);
    assert_eq!(wrap_angle(0.3), 0.3);
}

#[test]
fn point_laws() {
    let mut rng = rng();
    for _ in 0..50 {
        let (p, q) = (
            random_point2(&mut rng, 100.0),
            random_point2(&mut rng, 100.0),
        );
        check_manifold_laws(&p, &q, TOL).unwrap();
        check_group_laws(&p, &q, TOL).unwrap();
        let (p, q) = (
            random_point3(&mut rng, 100.0),
            random_point3(&mut rng, 100.0),
        );
        check_manifold_laws(&p, &q, TOL).unwrap();
        check_group_laws(&p, &q, TOL).unwrap();
    }
}

#[test]
fn uav_pose_laws_random_and_across_the_yaw_wrap() {
    let mut rng = rng();
    for _ in 0..100 {
        let (p, q) = (
            random_uav_pose(&mut rng, 100.0),
            random_uav_pose(&mut rng, 100.0),
        );
        check_manifold_laws(&p, &q, TOL).unwrap();
    }
    let p = UavPose::new(Vector3::new(1.0, 2.0, 3.0), PI - 1e-3);
    let q = UavPose::new(Vector3::new(-1.0, 0.0, 2.0), -PI + 1e-3);
    check_manifold_laws(&p, &q, TOL).unwrap();
    // The yaw tangent goes the short way across ±π.
    assert!((p.local(&q)[3] - 2e-3).abs() < 1e-12);
    assert!((p.retract(&[0.0, 0.0, 0.0, 2e-3]).yaw_rad - q.yaw_rad).abs() < 1e-12);
}

#[test]
fn pose2_laws_random_and_near_pi() {
    let mut rng = rng();
    for _ in 0..100 {
        let (p, q) = (random_pose2(&mut rng, 100.0), random_pose2(&mut rng, 100.0));
        check_manifold_laws(&p, &q, TOL).unwrap();
        check_group_laws(&p, &q, TOL).unwrap();
    }
    let p = Pose2::new(1.0, 2.0, PI - 1e-3);
    let q = Pose2::new(3.0, -1.0, -PI + 1e-3);
    check_manifold_laws(&p, &q, TOL).unwrap();
    check_group_laws(&p, &q, TOL).unwrap();
    // Relative rotation of almost π (the edge of the chart).
    let q = Pose2::new(3.0, -1.0, 0.0).compose(&Pose2::new(0.0, 0.0, PI - 1e-6));
    check_manifold_laws(&Pose2::new(3.0, -1.0, 0.0), &q, 1e-8).unwrap();
}

#[test]
fn pose2_chart_is_gtsam_4_3_expmap() {
    // Value printed by the gtsam 4.3.0 wheel for Pose2(1, 2, π/2).localCoordinates(...).
    let p = Pose2::new(1.0, 2.0, FRAC_PI_2);
    let q = Pose2::new(1.015, 2.01, FRAC_PI_2 + 0.18);
    let v = p.local(&q);
    assert!(
        (v[0] - 0.00862299).abs() < 1e-8
            && (v[1] + 0.01585948).abs() < 1e-8
            && (v[2] - 0.18).abs() < 1e-12,
        "{v}"
    );
    // And gtsam's Pose2(1, 2, 0.3).retract([0.1, −0.2, 0.7]) = (1.19657, 1.9033, 1).
    let r = Pose2::new(1.0, 2.0, 0.3).retract(&[0.1, -0.2, 0.7]);
    assert!(
        (r.x - 1.19657).abs() < 1e-5
            && (r.y - 1.9033).abs() < 1e-4
            && (r.theta - 1.0).abs() < 1e-12,
        "{r:?}"
    );
    // Exp and Log invert each other, including in the small-angle series branch.
    for xi in [
        Vector3::new(0.3, -2.0, 1.2),
        Vector3::new(1.0, 2.0, 1e-7),
        Vector3::new(-1.0, 0.5, PI - 1e-9),
    ] {
        assert!((Pose2::logmap(&Pose2::expmap(&xi)) - xi).norm() < 1e-9);
    }
}

#[test]
fn pose2_right_jacobian_matches_finite_differences() {
    for xi in [
        Vector3::new(0.3, -2.0, 1.2),
        Vector3::new(1.0, 2.0, 1e-6),
        Vector3::new(-1.0, 0.5, 3.0),
        Vector3::zeros(),
    ] {
        let jr = Pose2::right_jacobian(&xi);
        let e = Pose2::expmap(&xi);
        let h = 1e-6;
        for j in 0..3 {
            let mut d = Vector3::zeros();
            d[j] = h;
            // Exp(ξ ± h e_j) = Exp(ξ) · Exp(±h J_r e_j + O(h²)).
            let col = (e.local(&Pose2::expmap(&(xi + d))) - e.local(&Pose2::expmap(&(xi - d))))
                / (2.0 * h);
            for i in 0..3 {
                assert!(
                    (col[i] - jr[(i, j)]).abs() < 1e-7,
                    "ξ = {xi}, ({i}, {j}): {} vs {}",
                    col[i],
                    jr[(i, j)]
                );
            }
        }
        assert!(
            (Pose2::right_jacobian_inverse(&xi) * jr - nalgebra::Matrix3::identity()).norm()
                < 1e-12
        );
    }
}

fn assert_close(a: f64, b: f64, tol: f64, what: &str) {
    assert!((a - b).abs() <= tol, "{what}: {a} vs {b}");
}

#[test]
fn so3_log_is_accurate_near_zero_and_near_pi() {
    let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
    for angle in [0.0, 1e-12, 1e-7, 0.04, 0.06, 1.0, PI - 1e-3, PI - 1e-7, PI] {
        let w = axis * angle;
        let back = so3::log(&so3::exp(&w));
        // At exactly π the axis sign is ambiguous.
        let err = (back - w).norm().min(if angle > 3.0 {
            (back + w).norm()
        } else {
            f64::INFINITY
        });
        assert!(err < 1e-9, "angle {angle}: {back} vs {w}");
        assert!((so3::exp(&back).matrix() - so3::exp(&w).matrix()).norm() < 1e-12);
    }
}

#[test]
fn so3_right_jacobian_and_inverse_match_finite_differences() {
    let axis = Vector3::new(-0.2, 0.9, 0.4).normalize();
    for angle in [0.0, 1e-6, 0.03, 0.07, 1.3, 2.9, PI - 1e-4] {
        let w = axis * angle;
        let jr = so3::right_jacobian(&w);
        let r = so3::exp(&w);
        let h = 1e-6;
        for j in 0..3 {
            let mut d = Vector3::zeros();
            d[j] = h;
            let col = (so3::log(&(r.inverse() * so3::exp(&(w + d))))
                - so3::log(&(r.inverse() * so3::exp(&(w - d)))))
                / (2.0 * h);
            for i in 0..3 {
                assert_close(col[i], jr[(i, j)], 1e-7, &format!("J_r({angle}) ({i},{j})"));
            }
        }
        assert!(
            (so3::right_jacobian_inverse(&w) * jr - nalgebra::Matrix3::identity()).norm() < 1e-9,
            "angle {angle}"
        );
        assert!(
            (so3::left_jacobian_inverse(&w) * so3::left_jacobian(&w)
                - nalgebra::Matrix3::identity())
            .norm()
                < 1e-9
        );
    }
}

#[test]
fn pose3_laws_random_small_and_near_pi() {
    let mut rng = rng();
    for _ in 0..100 {
        let (p, q) = (random_pose3(&mut rng, 100.0), random_pose3(&mut rng, 100.0));
        check_manifold_laws(&p, &q, 1e-8).unwrap();
        check_group_laws(&p, &q, 1e-8).unwrap();
    }
    let p = random_pose3(&mut rng, 10.0);
    let axis = Vector3::new(1.0, 2.0, -0.5).normalize();
    for angle in [1e-10, 1e-5, 0.049, 0.051, PI - 1e-3, PI - 1e-6] {
        let d = Pose3::new(so3::exp(&(axis * angle)), Vector3::new(0.5, -2.0, 1.0));
        let q = p.compose(&d);
        check_manifold_laws(&p, &q, 1e-7).unwrap();
        assert!(
            (p.local(&q).fixed_rows::<3>(0) - axis * angle).norm() < 1e-8,
            "angle {angle}"
        );
    }
}

#[test]
fn pose3_right_jacobian_matches_finite_differences() {
    use nalgebra::Vector6;
    let dirs = [
        Vector6::new(0.3, -0.2, 0.5, 1.0, 2.0, -3.0),
        Vector6::new(1e-7, 2e-7, -1e-7, 1.0, -1.0, 0.5),
    ];
    for base in dirs {
        for scale in [1.0, 0.1, 4.0] {
            let xi = Vector6::from_fn(|i, _| if i < 3 { base[i] * scale } else { base[i] });
            if xi.fixed_rows::<3>(0).norm() >= PI {
                continue;
            }
            let jr = Pose3::right_jacobian(&xi);
            let e = Pose3::expmap(&xi);
            let h = 1e-6;
            for j in 0..6 {
                let mut d = Vector6::zeros();
                d[j] = h;
                let col = (e.local(&Pose3::expmap(&(xi + d))) - e.local(&Pose3::expmap(&(xi - d))))
                    / (2.0 * h);
                for i in 0..6 {
                    assert_close(col[i], jr[(i, j)], 1e-6, &format!("J_r({xi}) ({i},{j})"));
                }
            }
            assert!(
                (Pose3::right_jacobian_inverse(&xi) * jr - nalgebra::Matrix6::identity()).norm()
                    < 1e-9
            );
            assert!((Pose3::logmap(&Pose3::expmap(&xi)) - xi).norm() < 1e-9);
        }
    }
}

#[test]
fn pose3_chart_matches_gtsam_4_3() {
    // gtsam 4.3.0: Pose3(Rot3.RzRyRx(0.3, −0.2, 1.0), [1, 2, 3]).retract([0.1, 0.2, −0.3, 1, 2, 3]).
    let p = Pose3::new(
        Rot3::from_euler_angles(0.3, -0.2, 1.0),
        Vector3::new(1.0, 2.0, 3.0),
    );
    let r = p.retract(&[0.1, 0.2, -0.3, 1.0, 2.0, 3.0]);
    assert!(
        (r.translation - Vector3::new(0.885245, 3.11424, 6.54908)).norm() < 1e-5,
        "{r:?}"
    );
    let want = nalgebra::Matrix3::new(
        0.701414, -0.623961, 0.344518, 0.706673, 0.6718, -0.222031, -0.0929082, 0.399197, 0.912146,
    );
    assert!((r.rotation.matrix() - want).norm() < 1e-5);
    // Quaternion round trip (g2o and TUM store x y z w).
    let q = p.quaternion();
    let back = Pose3::from_translation_quaternion(p.translation, q.i, q.j, q.k, q.w);
    assert!(p.local(&back).norm() < 1e-12);
}

#[test]
fn unit3_basis_and_local_coordinates_match_gtsam() {
    // gtsam 4.3.0, Unit3 of the body-frame point below: basis() printed by the wheel.
    let pose = Pose3::new(
        Rot3::from_euler_angles(0.3, -0.2, 1.0),
        Vector3::new(1.0, 2.0, 3.0),
    );
    let u = Unit3::from_point(&pose.transform_to(&Vector3::new(4.0, -1.0, 7.0))).unwrap();
    let want = nalgebra::Matrix3x2::new(
        0.0,
        -0.9998786979,
        0.8818980146,
        0.0073428167,
        0.4714402316,
        -0.0137358142,
    );
    assert!((u.basis() - want).norm() < 1e-9, "{}", u.basis());
    let meas = Unit3::from_point(&Vector3::new(0.2, 0.5, 0.9)).unwrap();
    // −pred.localCoordinates(meas) printed by the wheel.
    let v = u.local_coordinates(&meas).unwrap();
    assert!(
        (v + nalgebra::Vector2::new(-0.9851474739, 0.2375827508)).norm() < 1e-9,
        "{v}"
    );
    // Its norm is the angle between the directions.
    let angle = u.unit_vector().angle(meas.unit_vector());
    assert_close(v.norm(), angle, 1e-12, "norm is the angle");
    // Basis is orthonormal and orthogonal to n, for every choice of axis.
    for p in [
        Vector3::new(1.0, 2.0, 3.0),
        Vector3::new(3.0, 1.0, 2.0),
        Vector3::new(2.0, 3.0, 1.0),
        Vector3::new(1.0, 1.0, 1.0),
    ] {
        let u = Unit3::from_point(&p).unwrap();
        let b = u.basis();
        assert!((b.transpose() * b - nalgebra::Matrix2::identity()).norm() < 1e-12);
        assert!((b.transpose() * u.unit_vector()).norm() < 1e-12);
        assert!(u.local_coordinates(&u).unwrap().norm() < 1e-15);
    }
    // Opposite directions have no unique local coordinates: None, not NaN.
    let a = Unit3::from_point(&Vector3::new(0.0, 0.0, 1.0)).unwrap();
    let b = Unit3::from_point(&Vector3::new(0.0, 0.0, -1.0)).unwrap();
    assert!(a.local_coordinates(&b).is_none());
    assert!(Unit3::from_point(&Vector3::zeros()).is_none());
}

fn orthonormality_error(r: &nalgebra::Rotation3<f64>) -> f64 {
    let m = r.matrix();
    (m.transpose() * m - nalgebra::Matrix3::identity()).amax()
}

/// A long chain of retractions stays on SO(3) (before the projection in `retract`, rounding
/// compounded through the quaternion conversions into rotations that were no rotations).
#[test]
fn pose3_retract_keeps_rotations_orthonormal_over_long_chains() {
    use rand::Rng;
    let mut rng = rng();
    let mut p = Pose3::identity();
    for _ in 0..100_000 {
        let d: Vec<f64> = (0..6).map(|_| rng.random_range(-2.0..2.0)).collect();
        p = p.retract(&d);
    }
    assert!(orthonormality_error(&p.rotation) < 1e-14);
}

/// A rotation matrix a little off SO(3) converts to a unit quaternion, and back to the nearest
/// rotation, instead of to a quaternion whose norm carries the error on.
#[test]
fn quaternion_of_a_drifted_matrix_is_unit() {
    let r = so3::exp(&Vector3::new(0.3, -1.2, 2.0));
    let drifted = nalgebra::Rotation3::from_matrix_unchecked(r.matrix() * 1.001);
    assert!(orthonormality_error(&drifted) > 1e-3);
    let q = so3::quaternion_of(&drifted);
    assert!((q.quaternion().norm() - 1.0).abs() < 1e-15);
    let back = so3::orthonormalized(&drifted);
    assert!(orthonormality_error(&back) < 1e-14);
    assert!((back.matrix() - r.matrix()).amax() < 5e-3);
    // nalgebra's own conversion keeps the error in the norm (why quaternion_of exists).
    let raw = nalgebra::UnitQuaternion::from_rotation_matrix(&drifted);
    assert!((raw.quaternion().norm() - 1.0).abs() > 1e-4);
}

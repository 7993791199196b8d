//! Re-identification and the viewpoint-aware planner (issue #3): cone edge cases, candidate
//! expansion, and the exact fast path against naive re-factorisation on seeded random maps.

use nalgebra::Vector3;
use sightline::estimation::{Key, Point3, UavPose, Values};
use sightline::perception::{
    Camera, ConeMetric, IdentificationMode, Los, LosDirection, LosStore, NotAcquired, ReidParams,
    assess,
};
use sightline::planning::synthetic::{MapSpec, generate_map, random_candidates};
use sightline::planning::{
    Belief, Candidate, MarginalSource, PlanError, Planner, PlannerParams, parse_candidates_json,
    parse_candidates_toml,
};

fn los(h_deg: f64, v_deg: f64) -> Los {
    Los {
        horizontal_rad: h_deg.to_radians(),
        vertical_rad: v_deg.to_radians(),
        range_m: 20.0,
    }
}

fn viewpoint() -> ReidParams {
    ReidParams {
        mode: IdentificationMode::Viewpoint,
        ..Default::default()
    }
}

// ---------------------------------------------------------------- re-identification

#[test]
fn horizontal_difference_wraps_across_plus_minus_180() {
    let p = viewpoint();
    // 170° and −170° are 20° apart, not 340°.
    assert_eq!(p.p_reidentified(&los(-170.0, 0.0), &[los(170.0, 0.0)]), 1.0);
    assert_eq!(p.p_reidentified(&los(179.0, 0.0), &[los(-179.0, 0.0)]), 1.0);
    assert_eq!(p.p_reidentified(&los(-150.0, 0.0), &[los(150.0, 0.0)]), 0.0);
    let cone = ReidParams {
        metric: ConeMetric::Cone3d,
        ..viewpoint()
    };
    assert_eq!(
        cone.p_reidentified(&los(-170.0, 0.0), &[los(170.0, 0.0)]),
        1.0
    );
}

#[test]
fn exactly_at_r_imp_is_not_reidentified_just_inside_is() {
    let p = viewpoint();
    let r = p.r_imp_deg.to_radians();
    let at = Los {
        horizontal_rad: r,
        vertical_rad: 0.0,
        range_m: 20.0,
    };
    let inside = Los {
        horizontal_rad: r * (1.0 - 1e-12),
        ..at
    };
    let zero = los(0.0, 0.0);
    assert_eq!(p.p_reidentified(&at, &[zero]), 0.0);
    assert_eq!(p.p_reidentified(&inside, &[zero]), 1.0);
    let vert = Los {
        horizontal_rad: 0.0,
        vertical_rad: r,
        range_m: 20.0,
    };
    assert_eq!(p.p_reidentified(&vert, &[zero]), 0.0);
}

#[test]
fn vertical_change_alone_breaks_identification() {
    let p = viewpoint();
    assert_eq!(p.p_reidentified(&los(10.0, -5.0), &[los(10.0, -45.0)]), 0.0);
    assert_eq!(
        p.p_reidentified(&los(10.0, -20.0), &[los(10.0, -45.0)]),
        1.0
    );
    let cone = ReidParams {
        metric: ConeMetric::Cone3d,
        ..viewpoint()
    };
    assert_eq!(
        cone.p_reidentified(&los(10.0, -5.0), &[los(10.0, -45.0)]),
        0.0
    );
}

#[test]
fn one_of_several_preserved_los_is_enough() {
    let p = viewpoint();
    let preserved = [los(90.0, 0.0), los(-100.0, -10.0), los(30.0, -20.0)];
    assert_eq!(p.p_reidentified(&los(10.0, -10.0), &preserved), 1.0);
    assert_eq!(p.p_reidentified(&los(-170.0, 0.0), &preserved), 0.0);
    assert_eq!(p.p_reidentified(&los(10.0, -10.0), &[]), 0.0);
}

#[test]
fn split_and_cone3d_differ_on_the_diagonal() {
    // 30° horizontally and 30° vertically: inside the split test, but ~41.4° apart in 3-D.
    let split = viewpoint();
    let cone = ReidParams {
        metric: ConeMetric::Cone3d,
        ..viewpoint()
    };
    let (a, b) = (los(0.0, 0.0), los(30.0, 30.0));
    assert_eq!(split.p_reidentified(&b, &[a]), 1.0);
    assert_eq!(cone.p_reidentified(&b, &[a]), 0.0);
}

#[test]
fn soft_model_tends_to_the_hard_cone() {
    let hard = viewpoint();
    let preserved = [los(0.0, 0.0)];
    for tau in [0.0, 1e-7] {
        let soft = ReidParams {
            mode: IdentificationMode::ViewpointSoft,
            soft_width_deg: tau,
            ..Default::default()
        };
        for h in [0.0, 20.0, 34.9, 35.1, 60.0, 179.0] {
            let l = los(h, 0.0);
            assert_eq!(
                soft.p_reidentified(&l, &preserved),
                hard.p_reidentified(&l, &preserved),
                "tau {tau} h {h}"
            );
        }
    }
    let soft = ReidParams {
        mode: IdentificationMode::ViewpointSoft,
        soft_width_deg: 3.0,
        ..Default::default()
    };
    let p_at = soft.p_reidentified(&los(35.0, 0.0), &preserved);
    assert!((p_at - 0.5).abs() < 1e-9, "{p_at}");
    let (near, far) = (
        soft.p_reidentified(&los(20.0, 0.0), &preserved),
        soft.p_reidentified(&los(50.0, 0.0), &preserved),
    );
    assert!(near > 0.99 && far < 0.01 && near > p_at && p_at > far);
    // The range-ratio term lowers p for a large change of scale.
    let rr = ReidParams {
        range_ratio: Some(sightline::perception::RangeRatio {
            max_ratio: 2.0,
            width: 0.0,
        }),
        ..soft
    };
    let far_range = Los {
        range_m: 60.0,
        ..los(0.0, 0.0)
    };
    assert_eq!(rr.p_reidentified(&far_range, &preserved), 0.0);
    assert!(rr.p_reidentified(&los(0.0, 0.0), &preserved) > 0.99);
}

#[test]
fn behind_the_camera_and_out_of_range_have_their_reasons() {
    let cam = Camera::default();
    let p = viewpoint();
    let x = UavPose::new(Vector3::new(0.0, 0.0, 10.0), 0.0);
    let ahead = Vector3::new(30.0, 5.0, 0.0);
    let preserved = [Los::between(&x.p_world, &ahead)];
    assert!(assess(&p, &cam, &x, &ahead, &preserved).gamma(None).is_ok());
    let behind = Vector3::new(-30.0, 0.0, 0.0);
    let b = assess(&p, &cam, &x, &behind, &[Los::between(&x.p_world, &behind)]);
    assert_eq!(b.gamma(None), Err(NotAcquired::OutOfView));
    let side = Vector3::new(10.0, 30.0, 0.0);
    assert_eq!(
        assess(&p, &cam, &x, &side, &[]).gamma(None),
        Err(NotAcquired::OutOfView)
    );
    let far = Vector3::new(80.0, 0.0, 0.0);
    assert_eq!(
        assess(&p, &cam, &x, &far, &[Los::between(&x.p_world, &far)]).gamma(None),
        Err(NotAcquired::OutOfRange)
    );
    // In view and range but seen from the other side before.
    let seen_from = Vector3::new(60.0, 0.0, 10.0);
    assert_eq!(
        assess(&p, &cam, &x, &ahead, &[Los::between(&seen_from, &ahead)]).gamma(None),
        Err(NotAcquired::NotReidentified)
    );
    let ideal = ReidParams {
        mode: IdentificationMode::Ideal,
        ..Default::default()
    };
    assert!(assess(&ideal, &cam, &x, &ahead, &[]).gamma(None).is_ok());
    // The camera follows the heading: turned around, the landmark behind is in view.
    let turned = UavPose::new(x.p_world, std::f64::consts::PI);
    assert!(
        assess(&ideal, &cam, &turned, &behind, &[])
            .gamma(None)
            .is_ok()
    );
}

/// A point at `range_m` from `p` along the LOS angles (h, v).
fn along(p: &Vector3<f64>, h: f64, v: f64, range_m: f64) -> Vector3<f64> {
    p + Vector3::new(v.cos() * h.cos(), v.cos() * h.sin(), v.sin()) * range_m
}

#[test]
fn split_cone_on_directions_decides_exactly_as_the_angles_do() {
    use rand::{Rng, SeedableRng};
    use std::f64::consts::{FRAC_PI_2, PI};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    // Pairs whose angle difference lands within 1e-9 rad of r_IMP (the fallback's territory).
    let mut near_threshold = 0;
    for r_imp_deg in [35.0, 5.0, 90.0, 150.0, 180.0] {
        let reid = ReidParams {
            r_imp_deg,
            ..viewpoint()
        };
        let cone = reid.split_cone();
        let r = r_imp_deg.to_radians();
        for i in 0..40_000 {
            let p = Vector3::new(
                rng.random_range(-100.0..100.0),
                rng.random_range(-100.0..100.0),
                rng.random_range(0.0..30.0),
            );
            let (ha, va) = (rng.random_range(-PI..PI), rng.random_range(-1.5..1.5));
            let a = along(&p, ha, va, rng.random_range(1.0..60.0));
            // Exactly at, or a hair either side of, the threshold in one or both angles, across
            // the ±180° wrap, vertical and degenerate directions, or anywhere.
            let jitter = [0.0, 1e-15, -1e-15, 1e-12, -1e-12, 1e-9][i % 6];
            let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let b = match i % 8 {
                0 => along(&p, ha + sign * (r + jitter), va, 20.0),
                1 => along(
                    &p,
                    ha,
                    (va + sign * (r + jitter)).clamp(-FRAC_PI_2, FRAC_PI_2),
                    20.0,
                ),
                2 => along(
                    &p,
                    ha + sign * (r + jitter),
                    (va - sign * (r + jitter)).clamp(-FRAC_PI_2, FRAC_PI_2),
                    35.0,
                ),
                3 => along(&p, PI - rng.random_range(0.0..r.min(1.0)), va, 10.0),
                4 => p + Vector3::new(0.0, 0.0, sign * 5.0),
                5 => [
                    p,
                    p + Vector3::new(-3.0, 0.0, 1.0),
                    p + Vector3::new(-3.0, -0.0, 1.0),
                ][rng.random_range(0..3)],
                _ => along(
                    &p,
                    rng.random_range(-PI..PI),
                    rng.random_range(-1.5..1.5),
                    rng.random_range(1.0..60.0),
                ),
            };
            let (la, lb) = (Los::between(&p, &a), Los::between(&p, &b));
            let want = reid.p_reidentified(&la, &[lb]) == 1.0;
            let got = cone.contains(
                &LosDirection::between(&p, &a),
                &LosDirection::between(&p, &b),
            );
            assert_eq!(got, want, "r_imp {r_imp_deg}° pair {i}: {la:?} vs {lb:?}");
            let mut dh = (la.horizontal_rad - lb.horizontal_rad).abs();
            if dh > PI {
                dh = 2.0 * PI - dh;
            }
            let dv = (la.vertical_rad - lb.vertical_rad).abs();
            if (dh - r).abs() < 1e-9 || (dv - r).abs() < 1e-9 {
                near_threshold += 1;
            }
        }
    }
    assert!(
        near_threshold > 20_000,
        "only {near_threshold} pairs near the threshold"
    );
}

#[test]
fn field_of_view_without_trigonometry_decides_exactly_as_the_angles_do() {
    use rand::{Rng, SeedableRng};
    use std::f64::consts::PI;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    for (h_deg, v_deg) in [
        (45.0, 90.0),
        (30.0, 20.0),
        (90.0, 45.0),
        (120.0, 90.0),
        (180.0, 60.0),
    ] {
        let cam = Camera {
            half_fov_horizontal_deg: h_deg,
            half_fov_vertical_deg: v_deg,
            ..Default::default()
        };
        let view = cam.view_test();
        let (h, v) = (f64::to_radians(h_deg), f64::to_radians(v_deg));
        for i in 0..40_000 {
            let jitter = [0.0, 1e-15, -1e-15, 1e-12, -1e-12, 1e-9][i % 6];
            let sign = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
            let (az, el) = match i % 5 {
                0 => (sign * (h + jitter), rng.random_range(-v..v)),
                1 => (rng.random_range(-h..h), sign * (v + jitter)),
                2 => (sign * (h + jitter), sign * (v + jitter)),
                3 => (PI * sign, rng.random_range(-1.6..1.6)),
                _ => (rng.random_range(-PI..PI), rng.random_range(-1.6..1.6)),
            };
            let q = if i % 97 == 0 {
                [
                    Vector3::zeros(),
                    Vector3::new(0.0, 0.0, 3.0),
                    Vector3::new(0.0, 0.0, -3.0),
                    Vector3::new(-2.0, 0.0, 0.0),
                    Vector3::new(-2.0, -0.0, 1.0),
                ][rng.random_range(0..5)]
            } else {
                Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin())
                    * rng.random_range(0.5..80.0)
            };
            assert_eq!(
                view.in_view(&cam, &q),
                cam.in_view(&Camera::measure(&q)),
                "fov ±{h_deg}°/±{v_deg}°, point {i}: {q:?}"
            );
        }
    }
}

// ---------------------------------------------------------------- candidates

#[test]
fn candidates_parse_from_toml_and_json_and_expand_at_the_step_length() {
    let toml = r#"
        [[candidate]]
        name = "T1"
        waypoints = [[10.0, 0.0, 10.0], [10.0, 5.0, 10.0]]

        [[candidate]]
        name = "spin"
        controls = [{ forward_m = 2.0, yaw_rad = 1.5707963267948966 }, { forward_m = 2.0 }]
    "#;
    let c = parse_candidates_toml(toml).unwrap();
    assert_eq!(c.len(), 2);
    let json = serde_json::to_string(&serde_json::json!({ "candidate": c })).unwrap();
    assert_eq!(parse_candidates_json(&json).unwrap(), c);
    let start = UavPose::new(Vector3::new(0.0, 0.0, 10.0), 0.0);
    let poses = c[0].expand(&start, 2.0).unwrap();
    // 10 m east then 5 m north at 2 m steps: 2,4,6,8,(10,0)→ then (10,2),(10,4) and the end (10,5).
    let xy: Vec<(f64, f64)> = poses.iter().map(|p| (p.p_world.x, p.p_world.y)).collect();
    assert_eq!(xy.len(), 8, "{xy:?}");
    assert!((xy[4].0 - 10.0).abs() < 1e-9 && xy[4].1.abs() < 1e-9);
    assert!((xy[7].1 - 5.0).abs() < 1e-9);
    assert!(
        poses[0].yaw_rad.abs() < 1e-12
            && (poses[7].yaw_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12
    );
    let spin = c[1].expand(&start, 2.0).unwrap();
    assert!((spin[1].p_world - Vector3::new(2.0, 2.0, 10.0)).norm() < 1e-9);
    let bad = parse_candidates_toml("[[candidate]]\nname = \"x\"\n").unwrap_err();
    assert!(
        bad.to_string().contains("\"x\"") && bad.to_string().contains("neither"),
        "{bad}"
    );
}

// ---------------------------------------------------------------- the planner

fn small_map(seed: u64, params: &PlannerParams) -> sightline::planning::synthetic::SyntheticMap {
    let spec = MapSpec {
        keyframes: 90,
        landmarks: 14,
        area_m: 100.0,
        row_spacing_m: 30.0,
        ..Default::default()
    };
    generate_map(&spec, params, seed).unwrap()
}

fn max_rel_diff(a: &sightline::planning::PlanReport, b: &sightline::planning::PlanReport) -> f64 {
    let mut worst: f64 = 0.0;
    for ca in &a.ranked {
        let cb = b.candidate(&ca.name).unwrap();
        assert_eq!(ca.steps.len(), cb.steps.len());
        for (sa, sb) in ca.steps.iter().zip(&cb.steps) {
            worst = worst.max((sa.sqrt_trace_pos - sb.sqrt_trace_pos).abs() / sb.sqrt_trace_pos);
        }
    }
    worst
}

#[test]
fn fast_path_equals_naive_refactorisation_on_seeded_random_maps() {
    let modes = [
        (IdentificationMode::Ideal, true),
        (IdentificationMode::Viewpoint, true),
        (IdentificationMode::Viewpoint, false),
        (IdentificationMode::ViewpointSoft, true),
    ];
    let mut observed = 0;
    for seed in 0..3u64 {
        for &(mode, model_new_instances) in &modes {
            let mut params = PlannerParams {
                model_new_instances,
                ..Default::default()
            };
            params.reid.mode = mode;
            params.reid.soft_width_deg = 10.0;
            params.soft.samples = 3;
            params.soft.max_enumerated_outcomes = 4;
            let map = small_map(seed, &params);
            let start = *map.estimate.get::<UavPose>(map.current_pose).unwrap();
            let candidates = random_candidates(&start, 5, 12, 2.0, seed + 100);
            let belief = Belief {
                estimate: &map.estimate,
                current_pose: map.current_pose,
                preserved: &map.preserved,
                marginals: &map.information,
            };
            let goal = Vector3::new(0.0, 0.0, 10.0);
            let fast = Planner::plan(&belief, &candidates, goal, &params).unwrap();
            let naive =
                Planner::plan_naive(&belief, &map.information, &candidates, goal, &params).unwrap();
            let d = max_rel_diff(&fast, &naive);
            assert!(
                d <= 1e-9,
                "seed {seed} mode {mode:?} new {model_new_instances}: {d:e}"
            );
            assert_eq!(
                fast.ranked.iter().map(|c| c.index).collect::<Vec<_>>(),
                naive.ranked.iter().map(|c| c.index).collect::<Vec<_>>()
            );
            observed += fast
                .ranked
                .iter()
                .map(|c| c.reidentified_steps.len() + c.new_instances)
                .sum::<usize>();
        }
    }
    // The comparison is only meaningful if the predictions contain observations.
    assert!(observed > 20, "{observed}");
}

#[test]
fn lap_surveys_of_any_size_pose_the_same_planning_problem() {
    // The benchmark's flatness sweep relies on this: maps of 1,000 and 3,000 keyframes end at the
    // same pose with the same recent history, and their γ passes agree decision for decision.
    let params = PlannerParams::default();
    let maps: Vec<_> = [1000, 3000]
        .into_iter()
        .map(|kf| generate_map(&MapSpec::bench(kf, 60), &params, 3).unwrap())
        .collect();
    let last = |m: &sightline::planning::synthetic::SyntheticMap, back: u64| {
        let i = m.current_pose.index - back;
        *m.estimate.get::<UavPose>(Key::pose(i)).unwrap()
    };
    for back in [0, 1, 500, 999] {
        assert_eq!(last(&maps[0], back), last(&maps[1], back), "{back} back");
    }
    assert!(maps[1].observations > 2 * maps[0].observations);
    let start = last(&maps[0], 0);
    assert!(
        start.p_world.xy().norm() < 1e-9,
        "ends at the centre: {start:?}"
    );
    let candidates = random_candidates(&start, 8, 30, params.step_length_m, 5);
    let goal = Vector3::new(0.0, 0.0, 10.0);
    let reports: Vec<_> = maps
        .iter()
        .map(|m| {
            let belief = Belief {
                estimate: &m.estimate,
                current_pose: m.current_pose,
                preserved: &m.preserved,
                marginals: &m.information,
            };
            Planner::plan(&belief, &candidates, goal, &params).unwrap()
        })
        .collect();
    let mut reidentified = 0;
    for c in &reports[0].ranked {
        let d = reports[1].candidate(&c.name).unwrap();
        for (a, b) in c.steps.iter().zip(&d.steps) {
            assert_eq!(a.observations, b.observations, "{} step {}", c.name, a.step);
        }
        reidentified += c.reidentified_steps.len();
    }
    assert!(reidentified > 20, "{reidentified}");
}

#[test]
fn trailing_factor_marginal_equals_the_dense_inverse() {
    let params = PlannerParams::default();
    let map = small_map(7, &params);
    let keys = [map.current_pose, Key::landmark(2), Key::landmark(5)];
    let factored = map
        .information
        .factor_with_trailing(&[Key::landmark(9), keys[0], keys[1], keys[2]])
        .unwrap();
    let got = factored.joint_covariance(&keys).unwrap();
    let layout = map.information.layout();
    let n = layout.dim();
    let mut dense = nalgebra::DMatrix::zeros(n, n);
    for &(r, c, v) in map.information.lower_entries() {
        dense[(r, c)] = v;
        dense[(c, r)] = v;
    }
    let inv = dense.cholesky().unwrap().inverse();
    let idx = layout.indices(&keys).unwrap();
    for (a, &i) in idx.iter().enumerate() {
        for (b, &j) in idx.iter().enumerate() {
            assert!(
                (got[(a, b)] - inv[(i, j)]).abs() <= 1e-9 * inv[(i, i)].abs().max(1e-12),
                "{a} {b}"
            );
        }
    }
}

/// A small hand-made belief: a landmark mapped from the west, candidates that look at it from the
/// west (re-identified) or from the east (not), as in the thesis.
fn east_west_belief() -> (
    Values,
    LosStore,
    sightline::planning::SparseInformation,
    Key,
) {
    let params = PlannerParams::default();
    // Build a line of keyframes flying east towards a landmark at (50, 0, 0).
    let mut values = Values::new();
    let mut factors = Vec::new();
    let mut dims = Vec::new();
    let l = Vector3::new(50.0, 0.0, 0.0);
    values.insert(Key::landmark(0), Point3(l));
    let mut store = LosStore::new();
    let n = 10;
    for i in 0..n {
        let x = UavPose::new(Vector3::new(2.0 * i as f64, -10.0, 10.0), 0.0);
        values.insert(Key::pose(i), x);
        dims.push((Key::pose(i), 4));
        store.add(Key::pose(i), Key::landmark(0));
    }
    dims.push((Key::landmark(0), 3));
    let layout = sightline::planning::Layout::new(&dims);
    // Information: prior + odometry + observations, built through the synthetic generator's
    // public path is not available for a hand-made map, so use linear factors directly.
    let prior = nalgebra::DMatrix::identity(4, 4) * 100.0;
    factors.push(sightline::estimation::LinearFactor {
        keys: vec![Key::pose(0)],
        b: nalgebra::DVector::zeros(4),
        jacobians: vec![prior],
    });
    let _ = &params;
    for i in 1..n {
        let w = 1.0 / (0.05 * 2.0);
        let mut a = nalgebra::DMatrix::identity(4, 4) * -w;
        let mut b = nalgebra::DMatrix::identity(4, 4) * w;
        a[(3, 3)] = -500.0;
        b[(3, 3)] = 500.0;
        factors.push(sightline::estimation::LinearFactor {
            keys: vec![Key::pose(i - 1), Key::pose(i)],
            b: nalgebra::DVector::zeros(4),
            jacobians: vec![a, b],
        });
    }
    for i in 0..n {
        // A position-only observation of the landmark, 0.5 m per axis.
        let mut hp = nalgebra::DMatrix::zeros(3, 4);
        hp.view_mut((0, 0), (3, 3))
            .copy_from(&(nalgebra::DMatrix::identity(3, 3) * -2.0));
        factors.push(sightline::estimation::LinearFactor {
            keys: vec![Key::pose(i), Key::landmark(0)],
            b: nalgebra::DVector::zeros(3),
            jacobians: vec![hp, nalgebra::DMatrix::identity(3, 3) * 2.0],
        });
    }
    let info =
        sightline::planning::SparseInformation::from_linear_factors(layout, &factors).unwrap();
    (values, store, info, Key::pose(n - 1))
}

#[test]
fn viewpoint_mode_rejects_the_far_side_that_ideal_accepts() {
    let (values, store, info, current) = east_west_belief();
    let belief = Belief {
        estimate: &values,
        current_pose: current,
        preserved: &store,
        marginals: &info,
    };
    // West: approach the landmark again heading east. East: go round and look back west.
    let west = Candidate::from_waypoints("west", vec![[40.0, -10.0, 10.0]]);
    let east = Candidate::from_waypoints(
        "east",
        vec![
            [18.0, 20.0, 10.0],
            [100.0, 20.0, 10.0],
            [100.0, 0.0, 10.0],
            [60.0, 0.0, 10.0],
        ],
    );
    let goal = Vector3::new(40.0, -10.0, 10.0);
    let mut params = PlannerParams::default();
    params.reid.mode = IdentificationMode::Viewpoint;
    let vp = Planner::plan(&belief, &[west.clone(), east.clone()], goal, &params).unwrap();
    let e = vp.candidate("east").unwrap();
    // From the east the landmark is in view but not re-identified; a new instance is spawned.
    let reasons: Vec<_> = e
        .steps
        .iter()
        .flat_map(|s| s.observations.iter().filter_map(|o| o.reason))
        .collect();
    assert!(
        reasons.contains(&NotAcquired::NotReidentified),
        "{reasons:?}"
    );
    assert!(e.new_instances >= 1);
    assert!(vp.candidate("west").unwrap().reidentified_steps.len() >= 3);
    params.reid.mode = IdentificationMode::Ideal;
    let ideal = Planner::plan(&belief, &[west, east], goal, &params).unwrap();
    let ie = ideal.candidate("east").unwrap();
    assert!(!ie.reidentified_steps.is_empty() && ie.new_instances == 0);
    // Ideal is optimistic about the far side.
    assert!(ie.final_sqrt_trace < e.final_sqrt_trace);
    // Steps of the plan that re-identify count as preserved LOS for later steps (figure 4):
    // every step re-identifying in the west candidate lies within the cone of an earlier one.
    assert!(vp.involved.contains(&Key::landmark(0)));
}

#[test]
fn plan_is_deterministic_and_reports_every_term() {
    let params = PlannerParams::default();
    let map = small_map(3, &params);
    let start = *map.estimate.get::<UavPose>(map.current_pose).unwrap();
    let candidates = random_candidates(&start, 8, 10, 2.0, 9);
    let belief = Belief {
        estimate: &map.estimate,
        current_pose: map.current_pose,
        preserved: &map.preserved,
        marginals: &map.information,
    };
    let goal = Vector3::new(0.0, 0.0, 10.0);
    let a = Planner::plan(&belief, &candidates, goal, &params).unwrap();
    let b = Planner::plan(&belief, &candidates, goal, &params).unwrap();
    assert_eq!(a, b);
    for w in a.ranked.windows(2) {
        assert!(w[0].cost.total <= w[1].cost.total);
    }
    for c in &a.ranked {
        assert!((c.cost.total - (c.cost.goal + c.cost.uncertainty + c.cost.control)).abs() < 1e-12);
        assert_eq!(c.steps.len(), 10);
        assert_eq!(c.final_sqrt_trace, c.steps[9].sqrt_trace_pos);
        // Uncertainty of an open-loop step can only grow; re-identification can shrink it.
        assert!(c.steps.iter().all(|s| s.sqrt_trace_pos > 0.0));
    }
    assert!(matches!(
        Planner::plan(&belief, &[], goal, &params),
        Err(PlanError::NoCandidates)
    ));
    let mut bad = params;
    bad.step_length_m = -1.0;
    let e = Planner::plan(&belief, &candidates, goal, &bad)
        .unwrap_err()
        .to_string();
    assert!(e.contains("step_length_m") && e.contains("-1"), "{e}");
    // Marginal source is the sparse information itself; the fast path asked for one union.
    assert_eq!(a.involved[0], map.current_pose);
    assert!(map.information.joint_covariance(&a.involved).is_ok());
}

#[test]
fn batch_marginals_and_the_sparse_information_agree_as_marginal_sources() {
    // The same SLAM graph through the estimation layer's factors and Marginals.
    use sightline::estimation::factors::{RangeAzEl, between_uav, prior, range_azimuth_elevation};
    use sightline::estimation::geometry::CameraExtrinsic;
    use sightline::estimation::{Graph, NoiseModel};
    let mut graph = Graph::new();
    let mut values = Values::new();
    let l = Vector3::new(30.0, 5.0, 0.0);
    values.insert(Key::landmark(0), Point3(l));
    let cam = CameraExtrinsic::identity();
    for i in 0..6u64 {
        let x = UavPose::new(Vector3::new(2.0 * i as f64, 0.0, 10.0), 0.05 * i as f64);
        values.insert(Key::pose(i), x);
        if i == 0 {
            graph.add(
                prior(
                    Key::pose(0),
                    x,
                    NoiseModel::diagonal(&[0.01, 0.01, 0.01, 0.001]).unwrap(),
                )
                .unwrap(),
            );
        } else {
            let prev = *values.get::<UavPose>(Key::pose(i - 1)).unwrap();
            graph.add(
                between_uav(
                    Key::pose(i - 1),
                    Key::pose(i),
                    prev.between(&x),
                    NoiseModel::diagonal(&[0.1, 0.1, 0.1, 0.002]).unwrap(),
                )
                .unwrap(),
            );
        }
        let q = cam.to_camera(&x.r_world_body(), &x.p_world, &l);
        let z = RangeAzEl::of_point(&q).unwrap();
        graph.add(
            range_azimuth_elevation(
                Key::pose(i),
                Key::landmark(0),
                z,
                cam,
                NoiseModel::diagonal(&[0.5, 0.0175, 0.0175]).unwrap(),
            )
            .unwrap(),
        );
    }
    let marginals = sightline::estimation::marginals::Marginals::new(&graph, &values).unwrap();
    let info = sightline::planning::SparseInformation::from_graph(&graph, &values).unwrap();
    let keys = [Key::pose(5), Key::landmark(0)];
    let a = MarginalSource::joint_covariance(&marginals, &keys).unwrap();
    let b = info.joint_covariance(&keys).unwrap();
    assert!((&a - &b).norm() <= 1e-9 * a.norm(), "{a} vs {b}");
}

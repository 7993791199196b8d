//! Agreement with GTSAM 4.3.0 on the standard datasets in `tests/data`, the graph-file reader and
//! writer, and the `sightline solve` command line.
//!
//! Reference values: `tests/data/reference/*.json` (GTSAM's LM and GN with a 0.01 gauge prior on
//! the first pose, see `tests/data/reference/README.md`); for the files without a JSON, figures
//! printed by the gtsam 4.3.0 wheel with the same set-up (`gtsam.readG2o(path, True)`, the same
//! prior, LM with tolerances 1e-10), quoted next to each test.

use std::path::{Path, PathBuf};

use nalgebra::DMatrix;
use sightline::estimation::smoother::SmootherParams;
use sightline::estimation::solver::{Method, NoClock};
use sightline::estimation::{Key, Variable};
use sightline::io::pipeline::{InitMode, SolveOptions, SolveOutcome, solve_dataset};
use sightline::io::{
    Dataset, IoError, Measurement, parse_graph, read_graph_file, with_values, write_g2o,
};

fn data(file: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(file)
}

fn reference(stem: &str) -> serde_json::Value {
    let text = std::fs::read_to_string(data(&format!("reference/{stem}.json"))).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn relative(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-300)
}

fn matrix(json: &serde_json::Value) -> DMatrix<f64> {
    let rows: Vec<Vec<f64>> = json
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            r.as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect()
        })
        .collect();
    DMatrix::from_fn(rows.len(), rows[0].len(), |r, c| rows[r][c])
}

fn solve(ds: &Dataset, method: Method, incremental: bool, marginal: Option<Key>) -> SolveOutcome {
    let options = SolveOptions {
        method,
        prior_sigma: Some(0.01),
        incremental,
        init: InitMode::File,
        marginal,
        ..SolveOptions::default()
    };
    solve_dataset(ds, &options, &NoClock).unwrap()
}

/// LM and GN from the file's initial values reach GTSAM's chi2 (1e-6 relative), start from the
/// same chi2, and give the final pose the same marginal (1e-4 relative, Frobenius).
fn check_against_reference(file: &str, stem: &str) {
    let r = reference(stem);
    let ds = Dataset::load(&data(file)).unwrap();
    assert_eq!(
        ds.poses.len() as u64,
        r["counts"]["poses"].as_u64().unwrap(),
        "{file}: poses"
    );
    assert_eq!(
        ds.landmarks.len() as u64,
        r["counts"]["landmarks"].as_u64().unwrap(),
        "{file}: landmarks"
    );
    let last = ds.last_pose().unwrap();
    assert_eq!(
        last.index.to_string(),
        r["lm"]["final_pose_key"].as_str().unwrap()
    );

    let lm = solve(&ds, Method::LevenbergMarquardt, false, Some(last));
    assert_eq!(
        lm.factors as u64,
        r["counts"]["factors"].as_u64().unwrap(),
        "{file}: factors"
    );
    let chi2_initial = r["lm"]["chi2_initial"].as_f64().unwrap();
    let chi2_final = r["lm"]["chi2_final"].as_f64().unwrap();
    assert!(
        relative(lm.chi2_initial, chi2_initial) < 1e-9,
        "{file}: chi2_initial {} vs GTSAM {chi2_initial}",
        lm.chi2_initial
    );
    assert!(
        relative(lm.chi2_final, chi2_final) < 1e-6,
        "{file}: LM chi2_final {} vs GTSAM {chi2_final}",
        lm.chi2_final
    );
    let (key, cov) = lm.marginal.as_ref().unwrap();
    assert_eq!(*key, last);
    let expected = matrix(&r["lm"]["final_pose_cov"]);
    let err = (cov - &expected).norm() / expected.norm();
    assert!(
        err < 1e-4,
        "{file}: final-pose marginal differs by {err:.3e} (Frobenius, relative)\n{cov}\nvs\n{expected}"
    );

    let gn = solve(&ds, Method::GaussNewton, false, None);
    let gn_final = r["gn"]["chi2_final"].as_f64().unwrap();
    assert!(
        relative(gn.chi2_final, gn_final) < 1e-6,
        "{file}: GN chi2_final {} vs GTSAM {gn_final}",
        gn.chi2_final
    );
}

#[test]
fn w100_matches_gtsam() {
    check_against_reference("w100.graph", "w100");
}

#[test]
fn example_graph_matches_gtsam() {
    check_against_reference("example.graph", "example");
}

#[test]
fn known_landmark_localization_20_matches_gtsam() {
    check_against_reference(
        "known_landmark_localization_20.g2o",
        "known_landmark_localization_20",
    );
}

#[test]
fn m3500_matches_gtsam() {
    check_against_reference("M3500.g2o", "M3500");
}

#[test]
fn sphere2500_matches_gtsam() {
    check_against_reference("sphere2500.g2o", "sphere2500");
}

/// `--incremental` ends at the batch optimum.
fn incremental_reaches_batch_optimum(file: &str) {
    let ds = Dataset::load(&data(file)).unwrap();
    let batch = solve(&ds, Method::LevenbergMarquardt, false, None);
    let inc = solve(&ds, Method::LevenbergMarquardt, true, None);
    assert_eq!(
        inc.step_s.len(),
        ds.poses.len(),
        "{file}: one update per pose"
    );
    assert!(
        relative(inc.chi2_final, batch.chi2_final) < 1e-6,
        "{file}: incremental chi2 {} vs batch {}",
        inc.chi2_final,
        batch.chi2_final
    );
}

/// Bounded updates (loose tolerance, a small region budget) leave the optimum behind during the
/// run; the closing settle of `--incremental` still ends at GTSAM's optimum.
fn bounded_incremental_reaches_reference(file: &str, stem: &str) {
    let ds = Dataset::load(&data(file)).unwrap();
    let options = SolveOptions {
        method: Method::LevenbergMarquardt,
        prior_sigma: Some(0.01),
        incremental: true,
        init: InitMode::File,
        smoother: SmootherParams {
            decrease_tolerance: 1e-4,
            max_region_variables: Some(8),
            ..SmootherParams::exact()
        },
        ..SolveOptions::default()
    };
    let inc = solve_dataset(&ds, &options, &NoClock).unwrap();
    let want = reference(stem)["lm"]["chi2_final"].as_f64().unwrap();
    assert!(
        relative(inc.chi2_final, want) < 1e-6,
        "{file}: bounded incremental chi2 {} vs GTSAM {want}",
        inc.chi2_final
    );
}

#[test]
fn bounded_incremental_w100_settles_at_the_reference() {
    bounded_incremental_reaches_reference("w100.graph", "w100");
}

#[test]
fn bounded_incremental_example_settles_at_the_reference() {
    bounded_incremental_reaches_reference("example.graph", "example");
}

#[test]
fn incremental_w100_ends_at_batch_optimum() {
    incremental_reaches_batch_optimum("w100.graph");
}

#[test]
fn incremental_example_ends_at_batch_optimum() {
    incremental_reaches_batch_optimum("example.graph");
}

/// Small files without a reference JSON; GTSAM 4.3.0's figures with the same set-up:
/// toyExample 4180.649295507 → 2.388e-11 (7 LM iterations), known_landmark_localization_3
/// 37.34888292157 → 25.29062118871, pose3example 129882.6457760 → 37706.04146571.
#[test]
fn small_3d_files_parse_and_solve_as_gtsam_does() {
    for (file, poses, landmarks, factors, chi2_initial, chi2_final) in [
        ("toyExample.g2o", 5, 0, 7, 4180.649295507, None),
        (
            "known_landmark_localization_3.g2o",
            3,
            4,
            15,
            37.34888292157,
            Some(25.29062118871),
        ),
        (
            "pose3example.txt",
            5,
            0,
            7,
            129882.6457760,
            Some(37706.04146571),
        ),
    ] {
        let ds = Dataset::load(&data(file)).unwrap();
        assert_eq!(
            (ds.poses.len(), ds.landmarks.len()),
            (poses, landmarks),
            "{file}"
        );
        let out = solve(&ds, Method::LevenbergMarquardt, false, None);
        assert_eq!(out.factors, factors, "{file}");
        assert!(
            relative(out.chi2_initial, chi2_initial) < 1e-9,
            "{file}: chi2_initial {}",
            out.chi2_initial
        );
        match chi2_final {
            Some(c) => assert!(
                relative(out.chi2_final, c) < 1e-6,
                "{file}: chi2_final {} vs {c}",
                out.chi2_final
            ),
            None => assert!(
                out.chi2_final < 1e-8,
                "{file}: chi2_final {}",
                out.chi2_final
            ),
        }
    }
}

/// GTSAM prints the one factor of edge_se3_trackxyz_example.g2o as a bearing-range factor on
/// {7, l9} with measured bearing (0.534522484, 0.267261242, 0.801783726), range 3.74165739 and
/// diagonal sigmas [0.0267261242; 0.0267261242; 0.5].
#[test]
fn edge_se3_trackxyz_example_becomes_gtsams_bearing_range_factor() {
    let file = read_graph_file(&data("edge_se3_trackxyz_example.g2o")).unwrap();
    assert_eq!(file.edges.len(), 1);
    let edge = &file.edges[0];
    assert_eq!((edge.from, edge.to), (Key::pose(7), Key::landmark(9)));
    let Measurement::PointInBody3 {
        p_body,
        information,
    } = edge.measurement
    else {
        panic!("expected a point measurement, got {:?}", edge.measurement)
    };
    let bearing = p_body / p_body.norm();
    assert!(
        (bearing - nalgebra::Vector3::new(0.534522484, 0.267261242, 0.801783726)).norm() < 1e-8
    );
    assert!((p_body.norm() - 3.74165739).abs() < 1e-8);
    let noise = sightline::estimation::factors::bearing_range_noise_from_point_information(
        &p_body,
        &information,
    )
    .unwrap();
    let sigmas: Vec<f64> = (0..3)
        .map(|i| 1.0 / noise.sqrt_information()[(i, i)])
        .collect();
    for (s, g) in sigmas.iter().zip([0.0267261242, 0.0267261242, 0.5]) {
        assert!((s - g).abs() < 1e-8, "sigmas {sigmas:?}");
    }
    let ds = Dataset::from_graph_file(file).unwrap();
    // The file's point lies exactly on the measurement.
    assert!(ds.graph.chi2(&ds.values).unwrap() < 1e-20);
}

#[test]
fn malformed_files_are_errors_naming_file_line_and_expectation() {
    let dir = std::env::temp_dir().join(format!("sightline-io-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.g2o");
    std::fs::write(
        &path,
        "VERTEX_SE2 0 0 0 0\nVERTEX_SE2 1 1 0 0\nEDGE_SE2 0 1 1 0 0 1 0 0 1 0\n",
    )
    .unwrap();
    let err = Dataset::load(&path).unwrap_err();
    assert!(matches!(err, IoError::Parse { line: 3, .. }), "{err:?}");
    let text = err.to_string();
    assert!(
        text.starts_with(&format!(
            "{}:3: EDGE_SE2: expected 11 fields",
            path.display()
        )),
        "{text}"
    );
    let missing = Dataset::load(&dir.join("absent.g2o")).unwrap_err();
    assert!(matches!(missing, IoError::Read { .. }) && missing.to_string().contains("absent.g2o"));
    assert_eq!(
        parse_graph("ODOMETRY 0 1 1 0 0 0.1 0 0 x 0 0.1\n", "v.txt")
            .unwrap_err()
            .to_string(),
        "v.txt:1: ODOMETRY: expected a finite number for v4, found \"x\""
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Writing the optimised graph and reading it back gives the same values and the same chi2.
#[test]
fn g2o_write_read_round_trip_keeps_values_and_chi2() {
    for file in ["known_landmark_localization_20.g2o", "example.graph"] {
        let ds = Dataset::load(&data(file)).unwrap();
        let solved = solve(&ds, Method::LevenbergMarquardt, false, None);
        let mut buf = Vec::new();
        write_g2o(&mut buf, &with_values(&ds.file, &solved.values).unwrap()).unwrap();
        let back = Dataset::from_graph_file(
            parse_graph(std::str::from_utf8(&buf).unwrap(), "back.g2o").unwrap(),
        )
        .unwrap();
        assert_eq!(back.poses, ds.poses, "{file}");
        assert_eq!(back.landmarks, ds.landmarks, "{file}");
        assert_eq!(back.graph.len(), ds.graph.len(), "{file}");
        for (k, v) in solved.values.iter() {
            let w = back.values.variable(k).unwrap();
            let d = v.local(w).unwrap().norm();
            assert!(d < 1e-12, "{file}: {k} moved by {d:e}");
        }
        let chi2_back = back.graph.chi2(&back.values).unwrap();
        let chi2_orig = ds.graph.chi2(&solved.values).unwrap();
        assert!(
            relative(chi2_back, chi2_orig) < 1e-10,
            "{file}: {chi2_back} vs {chi2_orig}"
        );
    }
}

/// The binary itself: `--json` prints the documented keys, `--out`/`--tum` write files.
#[test]
fn cli_solve_prints_the_documented_json_keys() {
    let dir = std::env::temp_dir().join(format!("sightline-cli-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out_g2o = dir.join("out.g2o");
    let out_tum = dir.join("out.tum");
    let output = std::process::Command::new(env!("CARGO_BIN_EXE_sightline"))
        .arg("solve")
        .arg(data("w100.graph"))
        .args([
            "--prior-sigma",
            "0.01",
            "--marginal",
            "99",
            "--json",
            "--incremental",
        ])
        .arg("--out")
        .arg(&out_g2o)
        .arg("--tum")
        .arg(&out_tum)
        .output()
        .unwrap();
    assert!(
        output.status.success(),
        "{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    for key in [
        "poses",
        "landmarks",
        "factors",
        "iterations",
        "chi2_initial",
        "chi2_final",
        "time_s",
        "marginal",
        "step_ms_median",
        "step_ms_p99",
        "step_ms_max",
    ] {
        assert!(json.get(key).is_some(), "missing {key} in {json}");
    }
    assert_eq!(json["poses"], 100);
    assert_eq!(json["factors"], 301);
    let reference = reference("w100");
    let chi2 = json["chi2_final"].as_f64().unwrap();
    assert!(
        relative(chi2, reference["lm"]["chi2_final"].as_f64().unwrap()) < 1e-6,
        "{chi2}"
    );
    assert_eq!(json["marginal"].as_array().unwrap().len(), 3);
    let tum = std::fs::read_to_string(&out_tum).unwrap();
    assert_eq!(tum.lines().count(), 100);
    assert_eq!(tum.lines().next().unwrap().split(' ').count(), 8);
    let back = Dataset::load(&out_g2o).unwrap();
    assert_eq!(back.graph.len(), 300);

    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_sightline"))
        .args(["solve", "/nonexistent/graph.g2o"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("/nonexistent/graph.g2o"));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `victoria_park.txt` from the file in one command: the staged initialisation reaches the
/// converged optimum that REFERENCE.md gives (chi2 4678.439), where GTSAM's LM stalls at 2.1e5.
#[test]
fn victoria_park_reaches_the_converged_optimum() {
    let ds = Dataset::load(&data("victoria_park.txt")).unwrap();
    assert_eq!(
        (ds.poses.len(), ds.landmarks.len(), ds.graph.len()),
        (6969, 151, 10608)
    );
    let options = SolveOptions {
        prior_sigma: Some(0.01),
        ..SolveOptions::default()
    };
    let out = solve_dataset(&ds, &options, &NoClock).unwrap();
    assert_eq!(out.init, InitMode::Staged);
    assert!(
        relative(out.chi2_final, 4678.439) < 1e-6,
        "chi2_final {}",
        out.chi2_final
    );
    let Some(Variable::Pose2(_)) = out.values.variable(Key::pose(6968)) else {
        panic!("no final pose")
    };
}

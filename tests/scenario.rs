//! The thesis experiment (docs/design.md §5, issue #3): both built-in scenarios, with the defaults,
//! must reproduce the thesis' decisions — and the prediction of the viewpoint-aware planner must
//! agree with reality.

use std::sync::OnceLock;

use sightline::scenario::report::{CaseResult, TrajectoryResult};
use sightline::scenario::{Options, ScenarioConfig, ScenarioReport, figures, run};

fn run_builtin(name: &str, thesis_faithful: bool) -> ScenarioReport {
    let cfg = ScenarioConfig::builtin(name).expect("built-in scenario");
    let mut opts = Options::defaults_for(&cfg);
    opts.thesis_faithful = thesis_faithful;
    run(&cfg, &opts).expect("scenario runs")
}

/// Each scenario is run once per test binary and shared by the tests below.
fn one_landmark() -> &'static ScenarioReport {
    static R: OnceLock<ScenarioReport> = OnceLock::new();
    R.get_or_init(|| run_builtin("one-landmark", false))
}

fn multi_landmark() -> &'static ScenarioReport {
    static R: OnceLock<ScenarioReport> = OnceLock::new();
    R.get_or_init(|| run_builtin("multi-landmark", false))
}

fn both() -> [&'static ScenarioReport; 2] {
    [one_landmark(), multi_landmark()]
}

fn case<'a>(r: &'a ScenarioReport, name: &str) -> &'a CaseResult {
    r.case(name)
        .unwrap_or_else(|| panic!("{}: no case {name}", r.scenario))
}

fn traj<'a>(r: &'a ScenarioReport, case_name: &str, t: &str) -> &'a TrajectoryResult {
    case(r, case_name)
        .trajectory(t)
        .unwrap_or_else(|| panic!("{}: {case_name} has no {t}", r.scenario))
}

#[test]
fn reality_reidentifies_only_on_t2_and_t2_ends_more_certain() {
    for r in both() {
        let t1 = traj(r, "slam", "T1");
        let t2 = traj(r, "slam", "T2");
        assert!(
            t1.reidentified_steps.is_empty(),
            "{}: T1 re-identified at {:?}",
            r.scenario,
            t1.reidentified_steps
        );
        assert!(
            !t2.reidentified_steps.is_empty(),
            "{}: T2 never re-identified",
            r.scenario
        );
        assert!(
            t1.new_instances > 0,
            "{}: T1 sees the landmarks from the far side, as new instances",
            r.scenario
        );
        assert!(
            t2.final_sqrt_trace < t1.final_sqrt_trace,
            "{}: T2 {} vs T1 {}",
            r.scenario,
            t2.final_sqrt_trace,
            t1.final_sqrt_trace
        );
        assert_eq!(case(r, "slam").chosen, "T2", "{}", r.scenario);
    }
}

#[test]
fn ideal_bsp_chooses_the_short_path_and_is_overconfident_on_it() {
    for r in both() {
        assert_eq!(case(r, "ideal").chosen, "T1", "{}", r.scenario);
        let predicted = traj(r, "ideal", "T1");
        let real = traj(r, "slam", "T1");
        assert!(
            !predicted.reidentified_steps.is_empty(),
            "{}: ideal predicts loop closures on T1",
            r.scenario
        );
        assert!(
            2.0 * predicted.final_sqrt_trace <= real.final_sqrt_trace,
            "{}: ideal predicts {} on T1, reality {}",
            r.scenario,
            predicted.final_sqrt_trace,
            real.final_sqrt_trace
        );
    }
}

#[test]
fn viewpoint_bsp_chooses_the_long_path_and_agrees_with_reality() {
    for r in both() {
        assert_eq!(case(r, "viewpoint").chosen, "T2", "{}", r.scenario);
        for t in ["T1", "T2"] {
            let predicted = traj(r, "viewpoint", t).final_sqrt_trace;
            let real = traj(r, "slam", t).final_sqrt_trace;
            let rel = (predicted - real).abs() / real;
            assert!(
                rel <= 0.10,
                "{} {t}: viewpoint predicts {predicted}, reality {real} ({:.1}%)",
                r.scenario,
                100.0 * rel
            );
        }
        assert!(
            traj(r, "viewpoint", "T1").reidentified_steps.is_empty(),
            "{}",
            r.scenario
        );
        assert!(
            !traj(r, "viewpoint", "T2").reidentified_steps.is_empty(),
            "{}",
            r.scenario
        );
    }
}

#[test]
fn every_case_reports_every_step_and_starts_from_the_common_belief() {
    for r in both() {
        let p = *r.leg.sqrt_trace.last().unwrap();
        // The SLAM leg drifts: uncertainty grows from the 1 cm prior.
        assert!(
            r.leg.sqrt_trace[0] < 0.05 && p > 1.0,
            "{}: leg from {} to {p}",
            r.scenario,
            r.leg.sqrt_trace[0]
        );
        for c in &r.cases {
            for t in &c.trajectories {
                assert_eq!(t.sqrt_trace[0], p, "{} {} {}", r.scenario, c.name, t.name);
                assert_eq!(t.sqrt_trace.len(), t.estimated_xy.len());
                assert_eq!(t.sqrt_trace.len(), t.covariance_xy.len());
                // Reality's keyframes follow the true path; the plan expands from the estimated
                // planning point, whose remainder at the first corner may add a step.
                let (planned, real) = (t.sqrt_trace.len() as i64, t.true_xy.len() as i64);
                assert!(
                    (planned - real).abs() <= 1,
                    "{} {} {}: {planned} vs {real}",
                    r.scenario,
                    c.name,
                    t.name
                );
                if c.name == "slam" {
                    assert_eq!(planned, real);
                }
                assert_eq!(*t.sqrt_trace.last().unwrap(), t.final_sqrt_trace);
                assert!(t.sqrt_trace.iter().all(|v| v.is_finite() && *v > 0.0));
            }
        }
        // T1 is the short path, T2 the long one.
        let l1 = traj(r, "slam", "T1").length_m;
        let l2 = traj(r, "slam", "T2").length_m;
        assert!(
            (l1 - 210.0).abs() < 1e-6 && (l2 - 430.0).abs() < 1e-6,
            "{l1} {l2}"
        );
    }
}

#[test]
fn same_seed_same_json_and_the_keys_are_stable() {
    let again = run_builtin("one-landmark", false);
    let a = serde_json::to_string(&one_landmark().to_json()).unwrap();
    let b = serde_json::to_string(&again.to_json()).unwrap();
    assert_eq!(a, b);
    let j = again.to_json();
    assert_eq!(j["scenario"], "one-landmark");
    for c in ["slam", "ideal", "viewpoint"] {
        for t in ["T1", "T2"] {
            assert!(j["cases"][c][t]["final_sqrt_trace"].is_f64(), "{c} {t}");
            assert!(j["cases"][c][t]["reidentified_steps"].is_array(), "{c} {t}");
        }
        assert!(j["cases"][c]["chosen"] == "T1" || j["cases"][c]["chosen"] == "T2");
    }
}

#[test]
fn another_seed_gives_other_noise_but_the_same_decisions() {
    let cfg = ScenarioConfig::builtin("one-landmark").unwrap();
    let mut opts = Options::defaults_for(&cfg);
    opts.seed = cfg.seed + 41;
    let r = run(&cfg, &opts).unwrap();
    assert_ne!(r.leg.estimated_xy, one_landmark().leg.estimated_xy);
    let chosen: Vec<&str> = r.cases.iter().map(|c| c.chosen.as_str()).collect();
    assert_eq!(chosen, vec!["T2", "T1", "T2"]);
}

#[test]
fn thesis_faithful_turns_off_new_instances_in_the_prediction_only() {
    let faithful = run_builtin("one-landmark", true);
    let default = one_landmark();
    assert!(traj(default, "viewpoint", "T1").new_instances > 0);
    assert_eq!(traj(&faithful, "viewpoint", "T1").new_instances, 0);
    // Without new instances the prediction loses their (small) information.
    assert!(
        traj(&faithful, "viewpoint", "T1").final_sqrt_trace
            >= traj(default, "viewpoint", "T1").final_sqrt_trace
    );
    assert_eq!(
        traj(&faithful, "slam", "T1"),
        traj(default, "slam", "T1"),
        "reality does not depend on the planner"
    );
    assert_eq!(case(&faithful, "viewpoint").chosen, "T2");
    assert_eq!(case(&faithful, "ideal").chosen, "T1");
}

#[test]
fn figures_are_written_for_every_case() {
    let r = one_landmark();
    let figs = figures::render_all(r);
    let names: Vec<&str> = figs.iter().map(|f| f.0.as_str()).collect();
    for c in ["slam", "ideal", "viewpoint"] {
        assert!(
            names.contains(&format!("one-landmark-{c}-map.svg").as_str()),
            "{names:?}"
        );
        assert!(
            names.contains(&format!("one-landmark-{c}-sqrt-trace.svg").as_str()),
            "{names:?}"
        );
    }
    for (name, svg) in &figs {
        assert!(
            svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"),
            "{name}"
        );
        assert!(svg.contains("[m]"), "{name}: axes carry units");
        assert!(
            svg.contains("T1") && svg.contains("T2"),
            "{name}: legend names the trajectories"
        );
    }
    let map = &figs
        .iter()
        .find(|f| f.0 == "one-landmark-slam-map.svg")
        .unwrap()
        .1;
    assert!(map.contains("<polygon"), "covariance ellipses");
    assert!(map.contains("re-identified (loop closure)"));
}

#[test]
fn a_scenario_file_with_a_bad_value_names_the_key() {
    let text = sightline::scenario::config::ONE_LANDMARK_TOML
        .replace("keyframe_spacing_m = 2.0", "keyframe_spacing_m = 0.0");
    let err = ScenarioConfig::from_toml(&text).unwrap_err().to_string();
    assert!(err.contains("keyframe_spacing_m"), "{err}");
}

#[test]
fn the_shipped_planner_defaults_parse_and_bad_keys_are_named() {
    let p = sightline::scenario::experiment::planner_params_from_toml(
        sightline::scenario::experiment::PLANNER_TOML,
    )
    .unwrap();
    assert!(
        p.model_new_instances,
        "new-instance modelling is on by default"
    );
    let bad = sightline::scenario::experiment::PLANNER_TOML
        .replace("[weights]", "[weights]\nw_typo = 1.0");
    let err = sightline::scenario::experiment::planner_params_from_toml(&bad)
        .unwrap_err()
        .to_string();
    assert!(err.contains("w_typo"), "{err}");
}

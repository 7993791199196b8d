//! The thesis' figures 9–20 for one scenario run: per case, the 2-D trajectories with covariance
//! ellipses and identification markers, and sqrt(tr Σ_pos) against time for every trajectory.
//! Pure: returns `(file name, SVG text)` pairs; the CLI writes them.

use super::report::{CaseResult, ScenarioReport, TrajectoryResult};
use super::svg::{Ellipse, Line, Markers, Plot, Shape, VLine};

/// Colours per trajectory (T1, T2, …), colour-blind safe (Okabe–Ito).
const TRAJECTORY_COLORS: [&str; 4] = ["#D55E00", "#0072B2", "#009E73", "#CC79A7"];
const LEG_COLOR: &str = "#555555";
const TRUTH_COLOR: &str = "#999999";

/// Draw an ellipse every this many keyframes.
const ELLIPSE_EVERY: usize = 10;
/// Ellipses show this many sigmas.
const ELLIPSE_SIGMAS: f64 = 3.0;

fn color(i: usize) -> String {
    TRAJECTORY_COLORS[i % TRAJECTORY_COLORS.len()].to_string()
}

fn pts(v: &[[f64; 2]]) -> Vec<(f64, f64)> {
    v.iter().map(|p| (p[0], p[1])).collect()
}

fn case_title(case: &CaseResult) -> &'static str {
    match case.name.as_str() {
        "slam" => "SLAM along each trajectory (reality)",
        "ideal" => "SLAM, then BSP with ideal identification",
        "viewpoint" => "SLAM, then BSP with viewpoint-aware identification",
        _ => "case",
    }
}

fn estimate_label(case: &CaseResult, t: &TrajectoryResult) -> String {
    let what = if case.name == "slam" {
        "estimate"
    } else {
        "plan"
    };
    format!(
        "{} {what} (final √tr Σ {:.2} m)",
        t.name, t.final_sqrt_trace
    )
}

/// The map figure of one case.
pub fn map_figure(report: &ScenarioReport, case: &CaseResult) -> Plot {
    let mut p = Plot::new(
        format!("{} — {}", report.scenario, case_title(case)),
        "x (east) [m]",
        "y (north) [m]",
    );
    p.equal_aspect = true;
    p.height = 700.0;
    p.subtitle = Some(format!(
        "{ELLIPSE_SIGMAS:.0}σ position ellipses every {ELLIPSE_EVERY} keyframes; chosen: {}{}",
        case.chosen,
        if report.thesis_faithful {
            "; new-instance modelling off"
        } else {
            ""
        }
    ));
    let leg = &report.leg;
    p.lines.push(Line {
        label: Some("ground truth".into()),
        points: pts(&leg.true_xy),
        color: TRUTH_COLOR.into(),
        width: 1.5,
        dash: Some("5 4".into()),
    });
    for t in &case.trajectories {
        p.lines.push(Line {
            label: None,
            points: pts(&t.true_xy),
            color: TRUTH_COLOR.into(),
            width: 1.5,
            dash: Some("5 4".into()),
        });
    }
    p.lines.push(Line {
        label: Some("SLAM leg estimate".into()),
        points: pts(&leg.estimated_xy),
        color: LEG_COLOR.into(),
        width: 2.0,
        dash: None,
    });
    let mut ellipse_color = LEG_COLOR.to_string();
    for (i, (xy, cov)) in leg.estimated_xy.iter().zip(&leg.covariance_xy).enumerate() {
        if i % ELLIPSE_EVERY == 0 {
            p.ellipses.push(Ellipse {
                center: (xy[0], xy[1]),
                covariance: *cov,
                sigmas: ELLIPSE_SIGMAS,
                color: ellipse_color.clone(),
            });
        }
    }
    for (ti, t) in case.trajectories.iter().enumerate() {
        ellipse_color = color(ti);
        p.lines.push(Line {
            label: Some(estimate_label(case, t)),
            points: pts(&t.estimated_xy),
            color: color(ti),
            width: 2.0,
            dash: None,
        });
        let last = t.estimated_xy.len().saturating_sub(1);
        for (i, (xy, cov)) in t.estimated_xy.iter().zip(&t.covariance_xy).enumerate() {
            if (i % ELLIPSE_EVERY == 0 && i > 0) || i == last {
                p.ellipses.push(Ellipse {
                    center: (xy[0], xy[1]),
                    covariance: *cov,
                    sigmas: ELLIPSE_SIGMAS,
                    color: ellipse_color.clone(),
                });
            }
        }
    }
    p.ellipse_label = Some(format!("{ELLIPSE_SIGMAS:.0}σ position covariance"));
    p.markers.push(Markers {
        label: Some("landmark (true)".into()),
        points: report.landmarks.iter().map(|l| (l[0], l[1])).collect(),
        shape: Shape::Square,
        color: "#000000".into(),
        size: 5.0,
    });
    let mut mapped = Vec::new();
    mapped.extend(leg.identified.iter().map(|m| (m.xy[0], m.xy[1])));
    p.markers.push(Markers {
        label: Some("identified on the SLAM leg".into()),
        points: mapped,
        shape: Shape::Circle,
        color: LEG_COLOR.into(),
        size: 2.5,
    });
    let (closures, others): (Vec<_>, Vec<_>) = case
        .trajectories
        .iter()
        .flat_map(|t| t.identified.iter())
        .partition(|m| m.loop_closure);
    let closure_label = if case.name == "slam" {
        "re-identified (loop closure)"
    } else {
        "predicted re-identification"
    };
    p.markers.push(Markers {
        label: Some(closure_label.into()),
        points: closures.iter().map(|m| (m.xy[0], m.xy[1])).collect(),
        shape: Shape::Triangle,
        color: "#009E73".into(),
        size: 5.0,
    });
    let other_label = if case.name == "slam" {
        "new instance (not re-identified)"
    } else {
        "predicted new instance"
    };
    if !others.is_empty() || case.name == "slam" {
        p.markers.push(Markers {
            label: Some(other_label.into()),
            points: others.iter().map(|m| (m.xy[0], m.xy[1])).collect(),
            shape: Shape::Cross,
            color: "#E69F00".into(),
            size: 4.0,
        });
    }
    if let Some(pp) = leg.estimated_xy.last() {
        p.markers.push(Markers {
            label: Some("planning point P".into()),
            points: vec![(pp[0], pp[1])],
            shape: Shape::Diamond,
            color: "#7B3294".into(),
            size: 6.0,
        });
    }
    p.markers.push(Markers {
        label: Some("goal G".into()),
        points: vec![(report.goal[0], report.goal[1])],
        shape: Shape::Diamond,
        color: "#000000".into(),
        size: 6.0,
    });
    p
}

/// sqrt(tr Σ_pos) against time (keyframe number since take-off) for every trajectory of a case.
pub fn sqrt_trace_figure(report: &ScenarioReport, case: &CaseResult) -> Plot {
    let mut p = Plot::new(
        format!("{} — {}", report.scenario, case_title(case)),
        "time [keyframes, one every 2 m of flight]",
        "√tr Σ_pos [m]",
    );
    p.y_from_zero = true;
    p.height = 520.0;
    let what = if case.name == "slam" {
        "realised (filtering marginal)"
    } else {
        "predicted by the planner after P"
    };
    p.subtitle = Some(format!(
        "sqrt of the trace of the current pose's position covariance; {what}"
    ));
    let n_leg = report.leg.sqrt_trace.len();
    p.lines.push(Line {
        label: Some("SLAM leg (realised)".into()),
        points: report
            .leg
            .sqrt_trace
            .iter()
            .enumerate()
            .map(|(i, v)| (i as f64, *v))
            .collect(),
        color: LEG_COLOR.into(),
        width: 2.0,
        dash: None,
    });
    for (ti, t) in case.trajectories.iter().enumerate() {
        let start = n_leg.saturating_sub(1);
        p.lines.push(Line {
            label: Some(format!(
                "{} ({:.0} m), final {:.2} m",
                t.name, t.length_m, t.final_sqrt_trace
            )),
            points: t
                .sqrt_trace
                .iter()
                .enumerate()
                .map(|(i, v)| ((start + i) as f64, *v))
                .collect(),
            color: color(ti),
            width: 2.0,
            dash: None,
        });
        let closures: Vec<(f64, f64)> = t
            .identified
            .iter()
            .filter(|m| m.loop_closure && m.step >= 0)
            .filter_map(|m| {
                t.sqrt_trace
                    .get(m.step as usize)
                    .map(|v| ((start as i64 + m.step) as f64, *v))
            })
            .collect();
        p.markers.push(Markers {
            label: (ti == 0).then(|| "re-identification".to_string()),
            points: closures,
            shape: Shape::Triangle,
            color: "#009E73".into(),
            size: 4.0,
        });
    }
    p.vlines.push(VLine {
        x: n_leg.saturating_sub(1) as f64,
        caption: "planning point P".into(),
        color: "#7B3294".into(),
    });
    p
}

/// Every figure of a run: `<scenario>-<case>-map.svg` and `<scenario>-<case>-sqrt-trace.svg`.
pub fn render_all(report: &ScenarioReport) -> Vec<(String, String)> {
    let stem: String = report
        .scenario
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect();
    let mut out = Vec::new();
    for case in &report.cases {
        out.push((
            format!("{stem}-{}-map.svg", case.name),
            map_figure(report, case).render(),
        ));
        out.push((
            format!("{stem}-{}-sqrt-trace.svg", case.name),
            sqrt_trace_figure(report, case).render(),
        ));
    }
    out
}

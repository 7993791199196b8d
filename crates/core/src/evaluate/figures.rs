//! The evaluation's figures, drawn with the scenario's SVG plotter (lines and markers are all a
//! CDF and a scatter need; a chart crate would add a dependency and a second style): regret per
//! planner as a CDF, predicted against realised per planner, and the map of the world where
//! `ideal` lost most, with its choice and the right one. Pure: `(file name, SVG)` pairs.

use super::run::{Prepared, WorldRecord};
use super::summary::Tally;
use crate::scenario::svg::{Line, Markers, Plot, Shape};

/// Okabe–Ito colours per planner, in name order (ideal, viewpoint, viewpoint-soft).
fn color(name: &str) -> String {
    match name {
        "ideal" => "#D55E00",
        "viewpoint" => "#0072B2",
        "viewpoint-soft" => "#009E73",
        _ => "#CC79A7",
    }
    .to_string()
}

/// At most this many scatter points per planner (every k-th, deterministic): enough to see
/// the cloud, small enough to open.
const SCATTER_MAX: usize = 3000;

/// Regret per planner: the fraction of worlds with regret at most x.
pub fn regret_cdf(tally: &Tally) -> Plot {
    let mut p = Plot::new(
        "Regret per planner",
        "regret: realised √tr Σ of the choice − best realised [m]",
        "fraction of worlds",
    );
    p.y_from_zero = true;
    p.subtitle = Some("empirical CDF over the worlds; a curve at 1 from x = 0 never loses".into());
    for name in tally.planner_names() {
        let mut r = tally.regrets(&name).to_vec();
        r.sort_by(f64::total_cmp);
        let n = r.len().max(1) as f64;
        let mut pts = vec![(0.0, 0.0)];
        for (i, v) in r.iter().enumerate() {
            pts.push((*v, i as f64 / n));
            pts.push((*v, (i + 1) as f64 / n));
        }
        p.lines.push(Line {
            label: Some(name.clone()),
            points: pts,
            color: color(&name),
            width: 2.0,
            dash: None,
        });
    }
    p
}

/// Predicted against realised sqrt-trace at the goal, every candidate of every world.
pub fn predicted_vs_realised(tally: &Tally) -> Plot {
    let mut p = Plot::new(
        "Predicted against realised uncertainty at the goal",
        "realised √tr Σ_pos [m]",
        "predicted √tr Σ_pos [m]",
    );
    p.y_from_zero = true;
    let mut hi: f64 = 0.0;
    for name in tally.planner_names() {
        let pts = tally.points(&name);
        let step = pts.len().div_ceil(SCATTER_MAX).max(1);
        let shown: Vec<(f64, f64)> = pts
            .iter()
            .step_by(step)
            .map(|(pred, real)| (*real, *pred))
            .collect();
        hi = shown.iter().fold(hi, |h, q| h.max(q.0).max(q.1));
        p.markers.push(Markers {
            label: Some(if step > 1 {
                format!("{name} (every {step}th)")
            } else {
                name.clone()
            }),
            points: shown,
            shape: Shape::Circle,
            color: color(&name),
            size: 2.0,
        });
    }
    p.lines.push(Line {
        label: Some("predicted = realised".into()),
        points: vec![(0.0, 0.0), (hi, hi)],
        color: "#555555".into(),
        width: 1.0,
        dash: Some("5 4".into()),
    });
    p
}

/// The map of one world: the leg, every candidate, and `planner`'s choice against the best.
pub fn world_map(prepared: &Prepared, record: &WorldRecord, planner: &str) -> Plot {
    let cfg = &prepared.world.config;
    let choice = record.choices.get(planner).copied().unwrap_or(record.best);
    let regret = record.candidates.get(choice).map_or(0.0, |c| c.realised)
        - record
            .candidates
            .get(record.best)
            .map_or(0.0, |c| c.realised);
    let mut p = Plot::new(
        format!(
            "World {} (seed {}): {planner}'s choice against the best realised",
            record.index, record.world_seed
        ),
        "x (east) [m]",
        "y (north) [m]",
    );
    p.equal_aspect = true;
    p.height = 760.0;
    p.subtitle = Some(format!(
        "{:?} layout; regret {regret:.2} m; realised √tr Σ at the goal in the legend",
        record.layout
    ));
    p.lines.push(Line {
        label: Some("survey leg (truth)".into()),
        points: prepared
            .leg
            .truth
            .iter()
            .map(|x| (x.p_world.x, x.p_world.y))
            .collect(),
        color: "#999999".into(),
        width: 2.0,
        dash: Some("5 4".into()),
    });
    let from = prepared
        .leg
        .truth
        .last()
        .map(|x| x.p_world)
        .unwrap_or_default();
    let path = |i: usize| -> Vec<(f64, f64)> {
        std::iter::once((from.x, from.y))
            .chain(
                prepared.candidates[i]
                    .waypoints
                    .iter()
                    .map(|w| (w[0], w[1])),
            )
            .collect()
    };
    for i in 0..prepared.candidates.len() {
        if i != choice && i != record.best {
            p.lines.push(Line {
                label: (i == 0).then(|| "other candidates".to_string()),
                points: path(i),
                color: "#CCCCCC".into(),
                width: 1.0,
                dash: None,
            });
        }
    }
    let label = |i: usize, what: &str| {
        let c = &record.candidates[i];
        format!(
            "{what}: {} ({}, {:.0} m), realised {:.2} m",
            c.name, c.family, c.length_m, c.realised
        )
    };
    if choice < prepared.candidates.len() {
        p.lines.push(Line {
            label: Some(label(choice, &format!("{planner}'s choice"))),
            points: path(choice),
            color: color(planner),
            width: 2.5,
            dash: None,
        });
    }
    if record.best < prepared.candidates.len() && record.best != choice {
        p.lines.push(Line {
            label: Some(label(record.best, "best realised")),
            points: path(record.best),
            color: "#0072B2".into(),
            width: 2.5,
            dash: Some("8 4".into()),
        });
    }
    p.markers.push(Markers {
        label: Some("landmark (true)".into()),
        points: cfg
            .landmarks
            .iter()
            .map(|l| (l.p_world[0], l.p_world[1]))
            .collect(),
        shape: Shape::Square,
        color: "#000000".into(),
        size: 5.0,
    });
    p.markers.push(Markers {
        label: Some("planning point P".into()),
        points: vec![(from.x, from.y)],
        shape: Shape::Diamond,
        color: "#7B3294".into(),
        size: 6.0,
    });
    p.markers.push(Markers {
        label: Some("goal G".into()),
        points: vec![(cfg.goal[0], cfg.goal[1])],
        shape: Shape::Diamond,
        color: "#000000".into(),
        size: 6.0,
    });
    p
}

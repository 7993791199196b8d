//! Per-planner figures over many worlds — decision accuracy, regret, prediction error, phantom
//! closures — accumulated world by world (records are not held) and printed for a person.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use crate::stats::percentile;

use super::run::WorldRecord;

/// A choice within this fraction of the best realised cost counts as right.
pub const ACCURACY_TOLERANCE: f64 = 0.05;

/// One planner's figures. Rates and errors are fractions in [0, 1]; regrets are metres.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlannerSummary {
    /// Worlds where the choice's realised cost is within 5 % of the best realised.
    pub accuracy: f64,
    /// The same over the decisive worlds only.
    pub accuracy_decisive: f64,
    /// Mean of (realised cost of the choice − best realised cost), metres.
    pub regret_mean: f64,
    /// Its 95th percentile, metres.
    pub regret_p95: f64,
    /// Median of |predicted − realised| / realised over every candidate of every world.
    pub prediction_error_median: f64,
    /// Its 95th percentile.
    pub prediction_error_p95: f64,
    /// Worlds where the choice was expected to re-identify a landmark that reality never did.
    pub phantom_closure_rate: f64,
    /// The soft model's logistic width τ, degrees (soft planner only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tau_deg: Option<f64>,
}

/// Everything the run reports besides the worlds themselves.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Summary {
    /// Worlds evaluated.
    pub worlds: usize,
    /// Fraction of decisive worlds.
    pub decisive_fraction: f64,
    /// Per planner.
    pub planners: BTreeMap<String, PlannerSummary>,
}

#[derive(Clone, Debug, Default)]
struct PlannerTally {
    right: usize,
    right_decisive: usize,
    phantoms: usize,
    regrets: Vec<f64>,
    errors: Vec<f64>,
    /// (predicted, realised) of every candidate, for the scatter figure.
    points: Vec<(f64, f64)>,
}

/// The running totals, one world at a time.
#[derive(Clone, Debug, Default)]
pub struct Tally {
    worlds: usize,
    decisive: usize,
    planners: BTreeMap<String, PlannerTally>,
    /// Per planner, the world where it lost most: (regret, index, world seed).
    worst: BTreeMap<String, (f64, u64, u64)>,
}

fn sorted(v: &[f64]) -> Vec<f64> {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s
}

fn fraction(k: usize, n: usize) -> f64 {
    if n == 0 {
        f64::NAN
    } else {
        k as f64 / n as f64
    }
}

impl Tally {
    /// Adds one world.
    pub fn add(&mut self, w: &WorldRecord) {
        self.worlds += 1;
        self.decisive += usize::from(w.decisive);
        let Some(best) = w.candidates.get(w.best) else {
            return;
        };
        for (name, &choice) in &w.choices {
            let t = self.planners.entry(name.clone()).or_default();
            let chosen = &w.candidates[choice];
            let regret = chosen.realised - best.realised;
            if chosen.realised <= (1.0 + ACCURACY_TOLERANCE) * best.realised {
                t.right += 1;
                t.right_decisive += usize::from(w.decisive);
            }
            t.regrets.push(regret);
            if chosen
                .predicted
                .get(name)
                .is_some_and(|p| p.closures.iter().any(|c| !chosen.closures.contains(c)))
            {
                t.phantoms += 1;
            }
            for c in &w.candidates {
                if let Some(p) = c.predicted.get(name) {
                    t.errors
                        .push((p.sqrt_trace - c.realised).abs() / c.realised);
                    t.points.push((p.sqrt_trace, c.realised));
                }
            }
            let worst = self
                .worst
                .entry(name.clone())
                .or_insert((f64::NEG_INFINITY, 0, 0));
            if regret > worst.0 {
                *worst = (regret, w.index, w.world_seed);
            }
        }
    }

    /// The figures so far; `tau_deg` is reported with the soft planner.
    pub fn summary(&self, tau_deg: f64) -> Summary {
        let planners = self
            .planners
            .iter()
            .map(|(name, t)| {
                let regrets = sorted(&t.regrets);
                let errors = sorted(&t.errors);
                let n = t.regrets.len();
                let mean = if n == 0 {
                    f64::NAN
                } else {
                    regrets.iter().sum::<f64>() / n as f64
                };
                (
                    name.clone(),
                    PlannerSummary {
                        accuracy: fraction(t.right, n),
                        accuracy_decisive: fraction(t.right_decisive, self.decisive),
                        regret_mean: mean,
                        regret_p95: percentile(&regrets, 0.95),
                        prediction_error_median: percentile(&errors, 0.5),
                        prediction_error_p95: percentile(&errors, 0.95),
                        phantom_closure_rate: fraction(t.phantoms, n),
                        tau_deg: (name == "viewpoint-soft").then_some(tau_deg),
                    },
                )
            })
            .collect();
        Summary {
            worlds: self.worlds,
            decisive_fraction: fraction(self.decisive, self.worlds),
            planners,
        }
    }

    /// Regrets of `planner`, in world order.
    pub fn regrets(&self, planner: &str) -> &[f64] {
        self.planners.get(planner).map_or(&[], |t| &t.regrets)
    }

    /// (predicted, realised) of every candidate for `planner`.
    pub fn points(&self, planner: &str) -> &[(f64, f64)] {
        self.planners.get(planner).map_or(&[], |t| &t.points)
    }

    /// The planners seen, by name.
    pub fn planner_names(&self) -> Vec<String> {
        self.planners.keys().cloned().collect()
    }

    /// The world where `planner` lost most: (regret, index, world seed).
    pub fn worst_world(&self, planner: &str) -> Option<(f64, u64, u64)> {
        self.worst.get(planner).copied()
    }
}

impl Summary {
    /// The table a person reads, in per cent.
    pub fn table(&self, seed: u64, wall_s: f64) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{} worlds (seed {seed}), {:.1} % decisive (best and worst realised differ by > 20 %), {wall_s:.1} s",
            self.worlds,
            100.0 * self.decisive_fraction
        );
        let _ = writeln!(
            s,
            "{:<21}{:>9}{:>10}{:>13}{:>12}{:>14}{:>14}{:>9}",
            "planner",
            "accuracy",
            "decisive",
            "regret mean",
            "regret p95",
            "pred err med",
            "pred err p95",
            "phantom"
        );
        let _ = writeln!(s, "{}", "-".repeat(102));
        for (name, p) in &self.planners {
            let label = match p.tau_deg {
                Some(t) => format!("{name} τ={t}°"),
                None => name.clone(),
            };
            let _ = writeln!(
                s,
                "{:<21}{:>8.1}%{:>9.1}%{:>11.3} m{:>10.3} m{:>13.1}%{:>13.1}%{:>8.1}%",
                label,
                100.0 * p.accuracy,
                100.0 * p.accuracy_decisive,
                p.regret_mean,
                p.regret_p95,
                100.0 * p.prediction_error_median,
                100.0 * p.prediction_error_p95,
                100.0 * p.phantom_closure_rate
            );
        }
        s
    }
}

//! Results of the experiment: per case and trajectory, the table a person reads and the JSON a
//! machine reads (keys kept stable: `scenario`, `cases`, `slam|ideal|viewpoint`, `T1|T2`,
//! `final_sqrt_trace`, `reidentified_steps`, `chosen`).

use std::fmt::Write as _;

use serde_json::{Map, Value, json};

/// Where a landmark was identified along a trajectory (for the figures).
#[derive(Clone, Debug, PartialEq)]
pub struct IdentificationMark {
    /// Step (keyframe after the planning point; 0 = the planning point, negative = SLAM leg).
    pub step: i64,
    /// Position of the vehicle, `[x, y]` metres (estimated or nominal).
    pub xy: [f64; 2],
    /// A loop closure on a landmark mapped before the planning point (else tracking / new instance).
    pub loop_closure: bool,
}

/// One trajectory's outcome in one case.
#[derive(Clone, Debug, PartialEq)]
pub struct TrajectoryResult {
    /// Candidate name ("T1", "T2").
    pub name: String,
    /// sqrt(tr Σ_pos) of the final pose, metres (realised for `slam`, predicted for BSP).
    pub final_sqrt_trace: f64,
    /// Steps (1 = first keyframe after the planning point) at which a landmark mapped before the
    /// planning point is re-identified (realised for `slam`, predicted γ = 1 for BSP).
    pub reidentified_steps: Vec<usize>,
    /// sqrt(tr Σ_pos) at every step 0..=L (0 = the planning point), metres.
    pub sqrt_trace: Vec<f64>,
    /// Path length from the planning point, metres.
    pub length_m: f64,
    /// True positions `[x, y]` at steps 0..=L.
    pub true_xy: Vec<[f64; 2]>,
    /// Estimated (slam: filtering estimate; BSP: nominal) positions at steps 0..=L.
    pub estimated_xy: Vec<[f64; 2]>,
    /// Position covariance (x, y block) at steps 0..=L, m².
    pub covariance_xy: Vec<[[f64; 2]; 2]>,
    /// Where landmarks were identified.
    pub identified: Vec<IdentificationMark>,
    /// Landmark identities created after the planning point (reality's new instances; for BSP
    /// the predicted new instances).
    pub new_instances: usize,
}

/// One case: the same trajectories, evaluated one way.
#[derive(Clone, Debug, PartialEq)]
pub struct CaseResult {
    /// "slam", "ideal" or "viewpoint".
    pub name: String,
    /// One result per candidate, in the scenario's order.
    pub trajectories: Vec<TrajectoryResult>,
    /// Name of the trajectory with the lowest final sqrt-trace.
    pub chosen: String,
}

impl CaseResult {
    /// The result of trajectory `name`.
    pub fn trajectory(&self, name: &str) -> Option<&TrajectoryResult> {
        self.trajectories.iter().find(|t| t.name == name)
    }

    /// Builds a case, choosing the trajectory of least final sqrt-trace (the first on a tie).
    pub fn new(name: &str, trajectories: Vec<TrajectoryResult>) -> Self {
        let chosen = trajectories
            .iter()
            .fold(None::<&TrajectoryResult>, |best, t| match best {
                Some(b) if b.final_sqrt_trace <= t.final_sqrt_trace => Some(b),
                _ => Some(t),
            })
            .map(|t| t.name.clone())
            .unwrap_or_default();
        CaseResult {
            name: name.to_string(),
            trajectories,
            chosen,
        }
    }
}

/// The SLAM leg shared by every case (for the figures).
#[derive(Clone, Debug, PartialEq)]
pub struct LegResult {
    /// True positions at every leg keyframe.
    pub true_xy: Vec<[f64; 2]>,
    /// Filtering estimates at every leg keyframe.
    pub estimated_xy: Vec<[f64; 2]>,
    /// Filtering position covariance (x, y) at every leg keyframe.
    pub covariance_xy: Vec<[[f64; 2]; 2]>,
    /// Realised sqrt(tr Σ_pos) at every leg keyframe.
    pub sqrt_trace: Vec<f64>,
    /// Where the landmarks were identified on the leg.
    pub identified: Vec<IdentificationMark>,
}

/// Everything a scenario run produces.
#[derive(Clone, Debug, PartialEq)]
pub struct ScenarioReport {
    /// Scenario name.
    pub scenario: String,
    /// Seed used.
    pub seed: u64,
    /// Whether the planner ran without new-instance modelling.
    pub thesis_faithful: bool,
    /// True landmark positions `[x, y, z]`.
    pub landmarks: Vec<[f64; 3]>,
    /// Goal `[x, y]`.
    pub goal: [f64; 2],
    /// The SLAM leg.
    pub leg: LegResult,
    /// The cases, in the order slam, ideal, viewpoint.
    pub cases: Vec<CaseResult>,
}

/// Rounds for the JSON so that the output is short and stable across platforms' last bits.
fn r6(v: f64) -> f64 {
    (v * 1e6).round() / 1e6
}

impl ScenarioReport {
    /// The case called `name`.
    pub fn case(&self, name: &str) -> Option<&CaseResult> {
        self.cases.iter().find(|c| c.name == name)
    }

    /// The machine-readable report: `{"scenario": ..., "cases": {"slam": {"T1": {...}, "T2":
    /// {...}, "chosen": "T2"}, ...}}`.
    pub fn to_json(&self) -> Value {
        let mut cases = Map::new();
        for c in &self.cases {
            let mut m = Map::new();
            for t in &c.trajectories {
                m.insert(
                    t.name.clone(),
                    json!({
                        "final_sqrt_trace": r6(t.final_sqrt_trace),
                        "reidentified_steps": t.reidentified_steps,
                        "steps": t.sqrt_trace.len().saturating_sub(1),
                        "length_m": r6(t.length_m),
                        "new_instances": t.new_instances,
                        "sqrt_trace": t.sqrt_trace.iter().map(|v| r6(*v)).collect::<Vec<_>>(),
                    }),
                );
            }
            m.insert("chosen".into(), Value::String(c.chosen.clone()));
            cases.insert(c.name.clone(), Value::Object(m));
        }
        json!({ "scenario": self.scenario, "cases": cases })
    }

    /// The table a person reads, shaped like the thesis' table 1.
    pub fn table(&self) -> String {
        let names: Vec<&str> = self
            .cases
            .first()
            .map(|c| c.trajectories.iter().map(|t| t.name.as_str()).collect())
            .unwrap_or_default();
        let mut s = String::new();
        let _ = writeln!(
            s,
            "scenario {} (seed {}, new-instance modelling {})",
            self.scenario,
            self.seed,
            if self.thesis_faithful {
                "off: --thesis-faithful"
            } else {
                "on"
            }
        );
        let _ = writeln!(
            s,
            "sqrt(tr Σ_pos) of the final pose, metres (slam: realised; ideal, viewpoint: predicted)"
        );
        let mut header = format!("{:<11}", "case");
        for n in &names {
            let _ = write!(header, "{n:>9}");
        }
        let _ = write!(header, "  {:<7}", "chosen");
        for n in &names {
            let _ = write!(header, "  {:>12}", format!("re-id {n}"));
        }
        let _ = writeln!(s, "{header}");
        let _ = writeln!(s, "{}", "-".repeat(header.chars().count()));
        for c in &self.cases {
            let mut row = format!("{:<11}", c.name);
            for t in &c.trajectories {
                let _ = write!(row, "{:>9.2}", t.final_sqrt_trace);
            }
            let _ = write!(row, "  {:<7}", c.chosen);
            for t in &c.trajectories {
                let _ = write!(
                    row,
                    "  {:>12}",
                    format!("{} steps", t.reidentified_steps.len())
                );
            }
            let _ = writeln!(s, "{}", row.trim_end());
        }
        let lengths: Vec<String> = self
            .cases
            .first()
            .map(|c| {
                c.trajectories
                    .iter()
                    .map(|t| format!("{} {:.0} m", t.name, t.length_m))
                    .collect()
            })
            .unwrap_or_default();
        let _ = writeln!(
            s,
            "trajectory lengths from the planning point: {}",
            lengths.join(", ")
        );
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn traj(name: &str, v: f64, re: Vec<usize>) -> TrajectoryResult {
        TrajectoryResult {
            name: name.into(),
            final_sqrt_trace: v,
            reidentified_steps: re,
            sqrt_trace: vec![1.0, v],
            length_m: 10.0,
            true_xy: vec![],
            estimated_xy: vec![],
            covariance_xy: vec![],
            identified: vec![],
            new_instances: 0,
        }
    }

    #[test]
    fn the_case_chooses_the_lowest_and_the_json_keeps_its_keys() {
        let case = CaseResult::new(
            "slam",
            vec![traj("T1", 2.4, vec![]), traj("T2", 1.3, vec![5, 6])],
        );
        assert_eq!(case.chosen, "T2");
        let report = ScenarioReport {
            scenario: "one-landmark".into(),
            seed: 1,
            thesis_faithful: false,
            landmarks: vec![],
            goal: [0.0, 0.0],
            leg: LegResult {
                true_xy: vec![],
                estimated_xy: vec![],
                covariance_xy: vec![],
                sqrt_trace: vec![],
                identified: vec![],
            },
            cases: vec![case],
        };
        let j = report.to_json();
        let top: Vec<&String> = j.as_object().unwrap().keys().collect();
        assert_eq!(top, vec!["cases", "scenario"]);
        assert_eq!(j["cases"]["slam"]["chosen"], "T2");
        assert_eq!(
            j["cases"]["slam"]["T2"]["reidentified_steps"],
            json!([5, 6])
        );
        assert_eq!(j["cases"]["slam"]["T1"]["final_sqrt_trace"], json!(2.4));
        let table = report.table();
        assert!(
            table.contains("slam") && table.contains("2.40") && table.contains("1.30"),
            "{table}"
        );
    }
}

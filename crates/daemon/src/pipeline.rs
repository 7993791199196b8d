//! The daemon's estimation and planning side as one ordered state machine: odometry, detections,
//! triggers and mission progress in; keyframe reports, decisions and uploads (waypoints in the
//! odometry frame) out. Pure: its outputs depend only on its inputs and their order, which is
//! what makes `sightline replay` reach the live run's decisions bit for bit.

use nalgebra::Vector3;

use super::DaemonError;
use super::config::DaemonConfig;
use super::mapper::{Correction, KeyframeUpdate, Mapper};
use sightline_core::estimation::smoother::SmootherParams;
use sightline_core::perception::IdentificationMode;
use sightline_core::planning::{Candidate, PlanReport, PlannerParams};
use sightline_mavlink::adapter::{Detection, OdometrySample, Waypoint};

/// What starts a planning cycle.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Trigger {
    /// The current (survey) mission ended.
    MissionEnd,
    /// MAV_CMD_USER_1 addressed to the daemon.
    Command,
    /// The configured period elapsed.
    Period,
}

/// An input, in the order it happened.
#[derive(Clone, Debug, PartialEq)]
pub enum Input {
    /// An odometry sample.
    Odometry(Box<OdometrySample>),
    /// A landmark detection.
    Detection(Detection),
    /// Plan now (`request` identifies the answer).
    Plan {
        /// Why.
        trigger: Trigger,
        /// Identifies the answer.
        request: u64,
    },
    /// The vehicle flies towards item `seq` of plan upload `revision`.
    MissionCurrent {
        /// The upload it refers to.
        revision: u64,
        /// Its current item.
        seq: u16,
    },
    /// Upload `revision` ended (`ok`: accepted).
    UploadDone {
        /// Which upload.
        revision: u64,
        /// Accepted by the vehicle.
        ok: bool,
    },
}

/// One candidate of a decision, as reported.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct CandidateSummary {
    /// Its name.
    pub name: String,
    /// Predicted `sqrt(tr Σ_pos)` at its end (m).
    pub predicted_sqrt_trace_m: f64,
    /// Its ranking cost.
    pub cost: f64,
    /// Look-ahead steps with a re-identification (a loop closure).
    pub reidentified_steps: Vec<usize>,
    /// New landmark instances it predicts.
    pub new_instances: usize,
}

/// A planning decision.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Decision {
    /// The request it answers.
    pub request: u64,
    /// What triggered it.
    pub trigger: Trigger,
    /// The identification mode.
    pub mode: IdentificationMode,
    /// The winner's name.
    pub chosen: String,
    /// Every candidate, in library order.
    pub candidates: Vec<CandidateSummary>,
    /// Keyframes and landmarks in the map.
    pub keyframes: usize,
    /// See `keyframes`.
    pub landmarks: usize,
    /// Vehicle time of the latest keyframe (s).
    pub time_s: f64,
    /// Settle iterations before planning.
    pub settle_iterations: usize,
    /// The text for the ground station.
    pub status_text: String,
}

/// Why an upload is asked for.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum UploadReason {
    /// A new decision.
    Decision,
    /// The correction moved the remaining items by `shift_m`.
    Correction {
        /// The largest move (m).
        shift_m: f64,
    },
}

/// A mission to upload: the waypoints (odometry frame) from plan waypoint `first` on.
#[derive(Clone, Debug, PartialEq)]
pub struct Upload {
    /// Identifies it in [`Input::UploadDone`] and [`Input::MissionCurrent`].
    pub revision: u64,
    /// The waypoints, odometry frame (what the vehicle flies in).
    pub waypoints: Vec<Waypoint>,
    /// Index in the plan of the first waypoint (0 for a decision).
    pub first: usize,
    /// Why.
    pub reason: UploadReason,
}

/// An output.
#[derive(Clone, Debug, PartialEq)]
pub enum Output {
    /// A keyframe went into the map.
    Keyframe(KeyframeUpdate),
    /// A decision (followed by its [`Output::Upload`]).
    Decision(Box<Decision>),
    /// A planning request refused.
    Denied {
        /// The request.
        request: u64,
        /// Why, for a STATUSTEXT.
        reason: String,
    },
    /// A mission to upload.
    Upload(Upload),
    /// Something went wrong that the daemon survives (logged).
    Warning(String),
}

/// The plan being flown.
#[derive(Clone, Debug)]
struct ActivePlan {
    /// Waypoints in the map frame.
    map: Vec<Vector3<f64>>,
    /// What the vehicle holds now (odometry frame, all plan waypoints), and its revision.
    uploaded: Option<(u64, usize, Vec<Vector3<f64>>)>,
    /// An upload in flight: revision, first index, odometry waypoints.
    in_flight: Option<(u64, usize, Vec<Vector3<f64>>)>,
    /// The plan waypoint the vehicle flies towards.
    current: usize,
    /// Vehicle time of the last upload.
    last_upload_s: f64,
}

/// The pipeline.
#[derive(Debug)]
pub struct Pipeline {
    mapper: Mapper,
    candidates: Vec<Candidate>,
    params: PlannerParams,
    goal_map: Vector3<f64>,
    acceptance_radius_m: f64,
    reupload_shift_m: f64,
    reupload_min_interval_s: f64,
    plan: Option<ActivePlan>,
    next_revision: u64,
    last_report: Option<PlanReport>,
    last_time_s: f64,
}

impl Pipeline {
    /// A pipeline for `config` with the given library, planner parameters and smoother.
    pub fn new(
        config: &DaemonConfig,
        candidates: Vec<Candidate>,
        params: PlannerParams,
        smoother: SmootherParams,
    ) -> Self {
        Pipeline {
            mapper: Mapper::new(
                config.keyframes.clone(),
                config.noise.clone(),
                &config.camera,
                smoother,
            ),
            candidates,
            params,
            goal_map: Vector3::from(config.planning.goal_m),
            acceptance_radius_m: config.upload.acceptance_radius_m,
            reupload_shift_m: config.upload.reupload_shift_m,
            reupload_min_interval_s: config.upload.reupload_min_interval_s,
            plan: None,
            next_revision: 1,
            last_report: None,
            last_time_s: 0.0,
        }
    }

    /// The map.
    pub fn mapper(&self) -> &Mapper {
        &self.mapper
    }

    /// The map, mutably (marginals for reports).
    pub fn mapper_mut(&mut self) -> &mut Mapper {
        &mut self.mapper
    }

    /// What a planning cycle plans with: the library, the goal (map frame), the parameters.
    pub fn planning_inputs(&self) -> (&[Candidate], Vector3<f64>, &PlannerParams) {
        (&self.candidates, self.goal_map, &self.params)
    }

    /// The last plan report (for figures and reports).
    pub fn last_report(&self) -> Option<&PlanReport> {
        self.last_report.as_ref()
    }

    /// Forgets the plan being flown (it was flown to its end and another mission follows), so
    /// that no correction re-uploads it over the next one.
    pub fn end_plan(&mut self) {
        self.plan = None;
    }

    /// The correction `T_odom_map` now.
    pub fn correction(&self) -> Correction {
        self.mapper.correction()
    }

    /// Handles one input.
    pub fn handle(&mut self, input: Input) -> Vec<Output> {
        let mut out = Vec::new();
        match input {
            Input::Odometry(s) => match self.mapper.on_odometry(&s) {
                Ok(updates) => {
                    let any = !updates.is_empty();
                    for u in updates {
                        self.last_time_s = u.time_s;
                        out.push(Output::Keyframe(u));
                    }
                    if any {
                        out.extend(self.check_correction());
                    }
                }
                Err(e) => out.push(Output::Warning(format!(
                    "odometry at {:.3} s: {e}",
                    s.time_s
                ))),
            },
            Input::Detection(d) => match self.mapper.on_detection(d) {
                Ok(Some(u)) => out.push(Output::Keyframe(u)),
                Ok(None) => {}
                Err(e) => out.push(Output::Warning(format!("detection: {e}"))),
            },
            Input::Plan { trigger, request } => out.extend(self.plan(trigger, request)),
            Input::MissionCurrent { revision, seq } => {
                if let Some(p) = &mut self.plan
                    && let Some((rev, first, _)) = &p.uploaded
                    && *rev == revision
                    && seq >= 1
                {
                    p.current = (*first + usize::from(seq) - 1).min(p.map.len().saturating_sub(1));
                }
            }
            Input::UploadDone { revision, ok } => {
                if let Some(p) = &mut self.plan
                    && p.in_flight.as_ref().is_some_and(|f| f.0 == revision)
                {
                    let f = p.in_flight.take();
                    if ok {
                        p.uploaded = f;
                    } else if p.uploaded.is_none() {
                        // The first upload of this plan failed: the previous plan stands.
                        self.plan = None;
                    }
                }
            }
        }
        out
    }

    fn plan(&mut self, trigger: Trigger, request: u64) -> Vec<Output> {
        let result = self
            .mapper
            .plan(&self.candidates, self.goal_map, &self.params);
        let (settle, report) = match result {
            Ok(r) => r,
            Err(DaemonError::NoMap) => {
                return vec![Output::Denied {
                    request,
                    reason: "no map yet".into(),
                }];
            }
            Err(e) => {
                return vec![Output::Denied {
                    request,
                    reason: format!("planning failed: {e}"),
                }];
            }
        };
        let winner = report.winner().clone();
        let mut candidates: Vec<CandidateSummary> = report
            .ranked
            .iter()
            .map(|c| CandidateSummary {
                name: c.name.clone(),
                predicted_sqrt_trace_m: c.final_sqrt_trace,
                cost: c.cost.total,
                reidentified_steps: c.reidentified_steps.clone(),
                new_instances: c.new_instances,
            })
            .collect();
        let order = |n: &str| report.ranked.iter().find(|c| c.name == n).map(|c| c.index);
        candidates.sort_by_key(|c| order(&c.name));
        let runner_up = report.ranked.get(1);
        let status_text = match runner_up {
            Some(r) => format!(
                "sightline: {} chosen {:.2} m vs {} {:.2} m",
                winner.name, winner.final_sqrt_trace, r.name, r.final_sqrt_trace
            ),
            None => format!(
                "sightline: {} chosen {:.2} m",
                winner.name, winner.final_sqrt_trace
            ),
        };
        let decision = Decision {
            request,
            trigger,
            mode: report.mode,
            chosen: winner.name.clone(),
            candidates,
            keyframes: self.mapper.num_keyframes(),
            landmarks: self.mapper.num_landmarks(),
            time_s: self.last_time_s,
            settle_iterations: settle.iterations,
            status_text,
        };
        let cand = &self.candidates[winner.index];
        let map: Vec<Vector3<f64>> = cand.waypoints.iter().map(|w| Vector3::from(*w)).collect();
        self.last_report = Some(report);
        let mut out = vec![Output::Decision(Box::new(decision))];
        if map.is_empty() {
            out.push(Output::Warning(format!(
                "candidate {} has no waypoints (controls only): nothing to upload",
                cand.name
            )));
            return out;
        }
        let revision = self.next_revision;
        self.next_revision += 1;
        let odom = self.to_odom(&map);
        self.plan = Some(ActivePlan {
            map,
            uploaded: None,
            in_flight: Some((revision, 0, odom.clone())),
            current: 0,
            last_upload_s: self.last_time_s,
        });
        out.push(Output::Upload(Upload {
            revision,
            waypoints: self.waypoints(&odom),
            first: 0,
            reason: UploadReason::Decision,
        }));
        out
    }

    fn to_odom(&self, map: &[Vector3<f64>]) -> Vec<Vector3<f64>> {
        let c = self.mapper.correction();
        map.iter().map(|p| c.map_to_odom(p)).collect()
    }

    fn waypoints(&self, odom: &[Vector3<f64>]) -> Vec<Waypoint> {
        odom.iter()
            .map(|p| Waypoint {
                acceptance_radius_m: self.acceptance_radius_m,
                ..Waypoint::at(*p)
            })
            .collect()
    }

    /// After a keyframe: re-upload the remaining items when the correction moved them enough.
    fn check_correction(&mut self) -> Option<Output> {
        let plan = self.plan.as_ref()?;
        if plan.in_flight.is_some() {
            return None;
        }
        let (_, _, uploaded) = plan.uploaded.as_ref()?;
        if self.last_time_s - plan.last_upload_s < self.reupload_min_interval_s {
            return None;
        }
        let first = plan.current;
        let now = self.to_odom(&plan.map);
        let shift_m = (first..plan.map.len())
            .map(|i| (now[i] - uploaded[i]).norm())
            .fold(0.0, f64::max);
        if shift_m <= self.reupload_shift_m {
            return None;
        }
        let revision = self.next_revision;
        self.next_revision += 1;
        let waypoints = self.waypoints(&now[first..]);
        let plan = self.plan.as_mut()?;
        plan.in_flight = Some((revision, first, now));
        plan.last_upload_s = self.last_time_s;
        Some(Output::Upload(Upload {
            revision,
            waypoints,
            first,
            reason: UploadReason::Correction { shift_m },
        }))
    }
}

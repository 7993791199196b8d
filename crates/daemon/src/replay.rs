//! `sightline replay`: a recorded flight's inbound frames through the same session and pipeline,
//! on the recorded clock. The pipeline's answers depend only on its inputs, so the decisions,
//! their predicted values and the uploaded waypoints equal the live run's bit for bit.

use std::path::Path;

use super::DaemonError;
use super::config::DaemonConfig;
use super::library::{load_library, planner_params};
use super::pipeline::{Decision, Output, Pipeline, Upload};
use super::qgc_wpl;
use super::session::Session;
use super::tlog;
use sightline_core::estimation::smoother::SmootherParams;
use sightline_core::perception::IdentificationMode;

/// What a replay reached.
#[derive(Clone, Debug, PartialEq)]
pub struct ReplayReport {
    /// Records read.
    pub records: usize,
    /// Inbound frames fed.
    pub inbound: usize,
    /// Decisions, in order.
    pub decisions: Vec<Decision>,
    /// Uploads the pipeline asked for, in order.
    pub uploads: Vec<Upload>,
}

/// Replays `path` with `cfg` (the configuration the flight ran with).
pub fn run(
    path: &Path,
    cfg: &DaemonConfig,
    mode: IdentificationMode,
    smoother: SmootherParams,
) -> Result<ReplayReport, DaemonError> {
    let (records, _) = tlog::load(path)?;
    let candidates = load_library(&cfg.resolve(&cfg.planning.library))?;
    let params = planner_params(cfg, mode)?;
    let survey = match &cfg.survey.mission {
        Some(p) => Some(qgc_wpl::load(&cfg.resolve(p))?),
        None => None,
    };
    let mut session = Session::new(cfg.clone(), survey);
    let mut pipeline = Pipeline::new(cfg, candidates, params, smoother);
    let t0 = records.first().map(|r| r.time_us).unwrap_or(0);
    let mut report = ReplayReport {
        records: records.len(),
        inbound: 0,
        decisions: Vec::new(),
        uploads: Vec::new(),
    };
    let mut last_tick = None;
    let mut feed =
        |a: super::session::Actions, now: u64, session: &mut Session, report: &mut ReplayReport| {
            let mut pending: std::collections::VecDeque<_> = a.inputs.into();
            while let Some(i) = pending.pop_front() {
                for o in pipeline.handle(i) {
                    match &o {
                        Output::Decision(d) => report.decisions.push((**d).clone()),
                        Output::Upload(u) => report.uploads.push(u.clone()),
                        _ => {}
                    }
                    pending.extend(session.on_output(&o, now).inputs);
                }
            }
        };
    for r in &records {
        let now = r.time_us.saturating_sub(t0);
        // Our own frames are in the log too; only what the vehicle sent is input.
        if r.frame.sender() == session.own() {
            continue;
        }
        if last_tick != Some(now) {
            let a = session.on_tick(now);
            feed(a, now, &mut session, &mut report);
            last_tick = Some(now);
        }
        report.inbound += 1;
        let a = session.on_frame(&r.frame, now);
        feed(a, now, &mut session, &mut report);
    }
    Ok(report)
}

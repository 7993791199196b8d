//! `sightline replay`: a recorded flight's inbound frames through the daemon, on the recorded
//! clock. The pipeline's answers depend only on its inputs, so the decisions, their predicted
//! values and the uploaded waypoints equal the live run's bit for bit.

use std::path::Path;

use super::DaemonError;
use super::config::DaemonConfig;
use super::engine::{Daemon, Out};
use super::pipeline::{Decision, Output, Upload};
use super::tlog;
use sightline_core::estimation::smoother::SmootherParams;
use sightline_core::perception::IdentificationMode;
use sightline_mavlink::dialect::MavMessage;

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
    /// The STATUSTEXTs the daemon would have sent, in order.
    pub status_texts: Vec<String>,
}

impl ReplayReport {
    fn take(&mut self, outs: Vec<Out>) {
        for o in outs {
            match o {
                Out::Answer(Output::Decision(d)) => self.decisions.push(*d),
                Out::Answer(Output::Upload(u)) => self.uploads.push(u),
                Out::Send(m) => {
                    if let Some(MavMessage::STATUSTEXT(t)) = m.as_standard() {
                        self.status_texts
                            .push(t.text.to_str().unwrap_or_default().to_string());
                    }
                }
                Out::Answer(_) => {}
            }
        }
    }
}

/// Replays `path` with `cfg` (the configuration the flight ran with).
pub fn run(
    path: &Path,
    cfg: &DaemonConfig,
    mode: IdentificationMode,
    smoother: SmootherParams,
) -> Result<ReplayReport, DaemonError> {
    let (records, _) = tlog::load(path)?;
    let mut daemon = Daemon::from_config(cfg, mode, smoother)?;
    let t0 = records.first().map(|r| r.time_us).unwrap_or(0);
    let mut report = ReplayReport {
        records: records.len(),
        inbound: 0,
        decisions: Vec::new(),
        uploads: Vec::new(),
        status_texts: Vec::new(),
    };
    let mut last_tick = None;
    for r in &records {
        let now = r.time_us.saturating_sub(t0);
        // Our own frames are in the log too; only what the vehicle sent is input.
        if r.frame.sender() == daemon.own() {
            continue;
        }
        if last_tick != Some(now) {
            report.take(daemon.on_tick(now));
            last_tick = Some(now);
        }
        report.inbound += 1;
        report.take(daemon.on_frame(now, &r.frame));
    }
    Ok(report)
}

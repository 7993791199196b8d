//! The daemon's MAVLink side (docs/design.md §7's wire table) as state machines fed frames and
//! the clock, returning messages to send and inputs for the
//! [`Pipeline`](super::pipeline::Pipeline); no I/O, no clock. [`Session`] routes each frame,
//! tick and pipeline output to the machine that owns it:
//! - `link`: the autopilot's and the camera's heartbeats (liveness), and our own;
//! - `commands`: the COMMAND_LONGs we send, one in flight, retried until acknowledged;
//! - `streams`: SET_MESSAGE_INTERVAL for odometry (or its fallback) and landmarks; the origin;
//! - `inputs`: ODOMETRY, LOCAL_POSITION_NED + ATTITUDE, LANDMARK_OBSERVATION → pipeline inputs;
//! - `planning`: the triggers (mission end, MAV_CMD_USER_1, period) and who asked;
//! - `upload`: mission uploads, whole retries, the upload held while the link is down;
//! - `progress`: whose mission the vehicle holds and when it ends;
//! - `survey`: the survey autostart.

mod commands;
mod inputs;
mod link;
mod messages;
mod planning;
mod progress;
mod streams;
mod survey;
mod upload;

pub use progress::MissionKind;
pub use survey::Autostart;

use std::collections::BTreeMap;
use std::fmt::Display;

use mavlink::MessageData;
use sightline_mavlink::adapter::GeodeticOrigin;
use sightline_mavlink::dialect::{
    CopterMode, DialectMessage, HEARTBEAT_DATA, LANDMARK_OBSERVATION_DATA, MISSION_ITEM_INT_DATA,
    MavCmd, MavMessage, MavSeverity,
};
use sightline_mavlink::frame::Frame;
use sightline_mavlink::mission::Sender;

use super::config::DaemonConfig;
use super::pipeline::{Input, Output};
use commands::{Commands, Done, Purpose};
use inputs::SensorInputs;
use link::{Heard, Link, Liveness};
use messages::{AUTOPILOT_COMPID, command, heartbeat, status};
use planning::{CommandContext, Planning};
use progress::Progress;
use streams::Streams;
use survey::Survey;
use upload::{Finished, Peers, Uploads};

/// Warnings about bad values are logged at most this often (µs).
const WARN_EVERY_US: u64 = 5_000_000;
/// ArduCopter's custom modes (DO_SET_MODE's param2).
const MODE_AUTO: f32 = CopterMode::COPTER_MODE_AUTO as u32 as f32;
const MODE_GUIDED: f32 = CopterMode::COPTER_MODE_GUIDED as u32 as f32;

/// Counters of the session (reports, soak).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct SessionStats {
    /// Mission uploads started.
    pub uploads_attempted: u64,
    /// Accepted by the vehicle.
    pub uploads_completed: u64,
    /// Failed (error ACK or time-out).
    pub uploads_failed: u64,
    /// Items or counts sent again on a time-out, or because the vehicle asked again for an
    /// item already sent.
    pub upload_resends: u64,
    /// Uploads that needed at least one such resend.
    pub uploads_retried: u64,
    /// Re-uploads of the remaining plan after a correction.
    pub reuploads: u64,
    /// Planning requests sent to the pipeline.
    pub plan_requests: u64,
    /// Times the autopilot's heartbeat was lost.
    pub link_losses: u64,
    /// Times the camera's heartbeat was lost (its LANDMARK_OBSERVATION feed stopped).
    pub camera_losses: u64,
    /// Frames with values the adapter refused (NaN, infinite, out of range), by message.
    pub bad_values: BTreeMap<String, u64>,
    /// Frames we could not decode (the dialect does not know a value).
    pub undecodable: u64,
    /// The last item of our plan was reached.
    pub plan_complete: bool,
}

/// What a call returns: messages to send (addressed inside), inputs for the pipeline in order.
#[derive(Debug, Default)]
pub struct Actions {
    /// Messages to send.
    pub send: Vec<DialectMessage>,
    /// Inputs for the pipeline.
    pub inputs: Vec<Input>,
}

/// The session.
pub struct Session {
    cfg: DaemonConfig,
    link: Link,
    commands: Commands,
    streams: Streams,
    inputs: SensorInputs,
    planning: Planning,
    uploads: Uploads,
    progress: Progress,
    survey: Survey,
    last_warn_us: BTreeMap<&'static str, u64>,
    stats: SessionStats,
}

impl Session {
    /// A session for `cfg`; `survey` holds the survey mission's items when one is configured.
    pub fn new(cfg: DaemonConfig, survey: Option<Vec<MISSION_ITEM_INT_DATA>>) -> Self {
        Session {
            survey: Survey::new(survey, cfg.survey.autostart),
            uploads: Uploads::new(&cfg.upload),
            cfg,
            link: Link::default(),
            commands: Commands::default(),
            streams: Streams::default(),
            inputs: SensorInputs::default(),
            planning: Planning::default(),
            progress: Progress::default(),
            last_warn_us: BTreeMap::new(),
            stats: SessionStats::default(),
        }
    }

    /// Our (sysid, compid): the autopilot's sysid once heard (before that the configured
    /// target system, or 1, so that our heartbeat opens a UDP or TCP link to a vehicle that
    /// waits for its peer to speak first, as ArduPilot's and our SITL's udpin ports do).
    pub fn own(&self) -> (u8, u8) {
        let sys = self
            .link
            .sysid()
            .unwrap_or(match self.cfg.link.target_system {
                0 => 1,
                s => s,
            });
        (sys, self.cfg.link.compid)
    }

    /// Whether the autopilot's heartbeat is current.
    pub fn link_up(&self) -> bool {
        self.link.up()
    }

    /// The vehicle's origin, once it reported one.
    pub fn origin(&self) -> Option<GeodeticOrigin> {
        self.streams.origin()
    }

    /// Counters.
    pub fn stats(&self) -> &SessionStats {
        &self.stats
    }

    /// The survey autostart's state.
    pub fn autostart(&self) -> Autostart {
        self.survey.autostart()
    }

    /// Flies the survey again (a new survey, plan and fly cycle): with `items`, a new survey
    /// replaces the configured one. The plan flown so far counts as done; the upload waits for
    /// a running one to end. False (and nothing changes) when no survey is configured.
    pub fn restart_survey(&mut self, items: Option<Vec<MISSION_ITEM_INT_DATA>>) -> bool {
        if !self.survey.restart(items) {
            return false;
        }
        self.stats.plan_complete = false;
        true
    }

    /// Whose mission the vehicle holds.
    pub fn mission(&self) -> Option<MissionKind> {
        self.progress.kind()
    }

    /// Whether a mission upload is running.
    pub fn uploading(&self) -> bool {
        self.uploads.busy()
    }

    /// Who an upload goes between, while the link is up.
    fn peers(&self) -> Option<Peers> {
        match self.link.sysid() {
            Some(sys) if self.link.up() => Some(Peers::new(sys, self.cfg.link.compid)),
            _ => None,
        }
    }

    fn warn(&mut self, what: &'static str, now_us: u64, msg: &str) {
        let last = self.last_warn_us.get(what).copied();
        if last.is_none_or(|l| now_us >= l + WARN_EVERY_US) {
            self.last_warn_us.insert(what, now_us);
            tracing::warn!("{msg}");
        }
    }

    fn bad_value(&mut self, what: &'static str, now_us: u64, why: &dyn Display) {
        *self.stats.bad_values.entry(what.to_string()).or_insert(0) += 1;
        self.warn(what, now_us, &format!("dropped {what}: {why}"));
    }

    /// Handles one received frame.
    pub fn on_frame(&mut self, frame: &Frame, now_us: u64) -> Actions {
        let mut a = Actions::default();
        let (src_sys, src_comp) = frame.sender();
        let msg = match &frame.message {
            Ok(DialectMessage::Standard(m)) => m,
            Ok(m @ DialectMessage::Sightline(_)) => {
                if self.link.is_vehicle(src_sys)
                    && let Some(obs) = m.as_landmark_observation()
                {
                    match SensorInputs::landmark(obs) {
                        Ok(i) => a.inputs.push(i),
                        Err(e) => self.bad_value("LANDMARK_OBSERVATION", now_us, &e),
                    }
                }
                return a;
            }
            Err(_) => {
                self.stats.undecodable += 1;
                return a;
            }
        };
        match msg {
            MavMessage::HEARTBEAT(hb) => {
                self.on_heartbeat(src_sys, src_comp, hb, now_us, &mut a);
                return a;
            }
            // Commands to us may come from any system (a ground station through the routing).
            MavMessage::COMMAND_LONG(c) => {
                let ctx = CommandContext {
                    own: self.own(),
                    origin_known: self.streams.origin().is_some(),
                };
                self.planning.on_command(
                    (src_sys, src_comp),
                    c,
                    ctx,
                    &self.cfg,
                    &mut self.stats,
                    &mut a,
                );
                return a;
            }
            _ => {}
        }
        if !self.link.is_vehicle(src_sys) {
            return a;
        }
        match msg {
            MavMessage::ODOMETRY(o) => match SensorInputs::odometry(o) {
                Ok(i) => {
                    self.streams.on_odometry();
                    a.inputs.push(i);
                }
                Err(e) => self.bad_value("ODOMETRY", now_us, &e),
            },
            MavMessage::ATTITUDE(att) if self.streams.fallback() => {
                if let Err(e) = self.inputs.on_attitude(att) {
                    self.bad_value("ATTITUDE", now_us, &e);
                }
            }
            MavMessage::LOCAL_POSITION_NED(lp) if self.streams.fallback() => {
                match self.inputs.local_position(lp) {
                    Some(Ok(i)) => a.inputs.push(i),
                    Some(Err(e)) => self.bad_value("LOCAL_POSITION_NED", now_us, &e),
                    None => {}
                }
            }
            MavMessage::GPS_GLOBAL_ORIGIN(g) => {
                if let Err(e) = self.streams.on_origin(g) {
                    self.bad_value("GPS_GLOBAL_ORIGIN", now_us, &e);
                }
            }
            MavMessage::COMMAND_ACK(ack) => {
                if let Some(done) = self.commands.on_ack(src_comp, ack) {
                    self.on_command_done(done, now_us, &mut a);
                }
            }
            MavMessage::MISSION_CURRENT(mc) => {
                let current = self.progress.on_current(mc, self.uploads.busy());
                if current.ended {
                    self.on_mission_end(&mut a);
                }
                if let Some(revision) = current.plan {
                    a.inputs.push(Input::MissionCurrent {
                        revision,
                        seq: mc.seq,
                    });
                }
            }
            MavMessage::MISSION_ITEM_REACHED(r) => {
                let last = self.progress.on_item_reached(r);
                if last {
                    self.on_mission_end(&mut a);
                }
            }
            _ => {}
        }
        let from = Sender::new(src_sys, src_comp);
        if let Some(f) = self
            .uploads
            .on_message(from, msg, now_us, &mut self.stats, &mut a)
        {
            self.on_upload_finished(f);
        }
        a
    }

    fn on_heartbeat(
        &mut self,
        sys: u8,
        comp: u8,
        hb: &HEARTBEAT_DATA,
        now_us: u64,
        a: &mut Actions,
    ) {
        let target = self.cfg.link.target_system;
        match self
            .link
            .on_heartbeat(sys, comp, hb, now_us, target, &self.stats)
        {
            Heard::Other | Heard::Autopilot { came_up: false } => {}
            Heard::Camera { back, moved } => {
                if back {
                    // It may have rebooted and forgotten the interval.
                    tracing::info!("camera back: asking for LANDMARK_OBSERVATION again");
                    a.send.push(status(
                        MavSeverity::MAV_SEVERITY_INFO,
                        "sightline: camera back",
                    ));
                    if self.link.up() {
                        self.streams
                            .queue_landmarks(&mut self.commands, &self.link, &self.cfg);
                    }
                }
                if moved {
                    // Ask the camera itself for its stream.
                    self.commands
                        .remove(Purpose::Stream(LANDMARK_OBSERVATION_DATA::ID));
                    if self.link.up() {
                        self.streams
                            .queue_all(&mut self.commands, &self.link, &self.cfg);
                    }
                }
            }
            Heard::Autopilot { came_up: true } => {
                if self.stats.link_losses > 0 {
                    tracing::info!(
                        "autopilot back: asking for the streams again, resuming uploads"
                    );
                }
                self.streams
                    .on_link_up(&mut self.commands, &self.link, &self.cfg);
                if let Some(peers) = self.peers() {
                    self.uploads.on_link_up(peers, now_us, &mut self.stats, a);
                }
                self.planning.on_link_up(now_us, &self.cfg);
            }
        }
    }

    fn on_command_done(&mut self, done: Done, now_us: u64, a: &mut Actions) {
        match done.purpose {
            Purpose::Stream(_) | Purpose::RequestOrigin => self.streams.on_done(
                done,
                now_us,
                &mut self.commands,
                &self.link,
                &self.cfg,
                &mut a.send,
            ),
            Purpose::Guided | Purpose::Arm | Purpose::Auto | Purpose::MissionStart => {
                if !done.ok {
                    let text = format!("sightline: {:?} refused ({:?})", done.purpose, done.result);
                    tracing::warn!("{text}");
                    a.send
                        .push(status(MavSeverity::MAV_SEVERITY_WARNING, &text));
                    if self.survey.on_start_refused() {
                        self.commands.clear();
                    }
                } else if done.purpose == Purpose::MissionStart {
                    self.survey.on_started();
                }
            }
        }
    }

    /// An upload ended: on acceptance the vehicle is told to fly it.
    fn on_upload_finished(&mut self, finished: Finished) {
        let (kind, count, id) = match finished {
            Finished::Failed { kind } => {
                if kind == MissionKind::Survey {
                    self.survey.on_upload_failed();
                }
                return;
            }
            Finished::Accepted { kind, count, id } => (kind, count, id),
        };
        self.progress.on_accepted(kind, count, id);
        let sys = self.link.target_system();
        let cmd = |c: MavCmd, p1: f32, p2: f32| {
            command(sys, AUTOPILOT_COMPID, c, [p1, p2, 0.0, 0.0, 0.0, 0.0, 0.0])
        };
        match kind {
            MissionKind::Survey => {
                self.survey.on_accepted();
                self.commands.queue(
                    Purpose::Guided,
                    cmd(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, MODE_GUIDED),
                );
                self.commands.queue(
                    Purpose::Arm,
                    cmd(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0),
                );
            }
            MissionKind::Plan(_) => {
                self.stats.plan_complete = false;
                self.commands.queue(
                    Purpose::Auto,
                    cmd(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, MODE_AUTO),
                );
            }
            MissionKind::External => {}
        }
        // A re-upload in flight resumes at its first item; a survey starts after arming.
        self.commands.replace(
            Purpose::MissionStart,
            cmd(MavCmd::MAV_CMD_MISSION_START, 1.0, 0.0),
        );
    }

    fn on_mission_end(&mut self, a: &mut Actions) {
        if !self.progress.take_end() {
            return;
        }
        match self.progress.kind() {
            Some(MissionKind::Plan(_)) => {
                if !self.stats.plan_complete {
                    tracing::info!("plan flown to its last item");
                    a.send.push(status(
                        MavSeverity::MAV_SEVERITY_INFO,
                        "sightline: goal reached",
                    ));
                }
                self.stats.plan_complete = true;
            }
            _ => {
                self.survey.on_mission_end();
                self.planning.on_mission_end(&self.cfg, &mut self.stats, a);
            }
        }
    }

    /// Handles one pipeline output (decisions, refusals, uploads).
    pub fn on_output(&mut self, out: &Output, now_us: u64) -> Actions {
        let mut a = Actions::default();
        match out {
            Output::Decision(d) => self.planning.on_decision(d, &mut a),
            Output::Denied { request, reason } => {
                self.planning.on_denied(*request, reason, &mut a);
            }
            Output::Upload(u) => {
                let (origin, peers) = (self.streams.origin(), self.peers());
                self.uploads
                    .on_plan(u, origin, peers, now_us, &mut self.stats, &mut a);
            }
            Output::Warning(w) => self.warn("pipeline", now_us, w),
            Output::Keyframe(_) => {}
        }
        a
    }

    /// Advances timers: heartbeat, link loss, origin, command retries, upload time-outs and
    /// whole retries, survey autostart, the periodic trigger.
    pub fn on_tick(&mut self, now_us: u64) -> Actions {
        let mut a = Actions::default();
        if self.link.heartbeat_due(now_us, self.cfg.link.heartbeat_hz) {
            a.send.push(heartbeat());
        }
        match self
            .link
            .on_tick(now_us, self.cfg.link.heartbeat_timeout_s, &mut self.stats)
        {
            Liveness::Unheard | Liveness::Down => return a,
            Liveness::Lost => {
                self.commands.clear();
                self.uploads.on_link_lost();
                return a;
            }
            Liveness::Up { camera_lost } => {
                if camera_lost {
                    a.send.push(status(
                        MavSeverity::MAV_SEVERITY_WARNING,
                        "sightline: camera feed lost",
                    ));
                }
            }
        }
        self.streams
            .on_tick(now_us, &self.link, &self.cfg, &mut a.send);
        let timeout_us = (self.cfg.link.command_timeout_s * 1e6) as u64;
        let retries = self.cfg.link.command_retries;
        if let Some(done) = self
            .commands
            .on_tick(now_us, timeout_us, retries, &mut a.send)
        {
            self.on_command_done(done, now_us, &mut a);
        }
        let Some(peers) = self.peers() else {
            return a;
        };
        if let Some(f) = self.uploads.on_tick(peers, now_us, &mut self.stats, &mut a) {
            self.on_upload_finished(f);
        }
        let origin_known = self.streams.origin().is_some();
        if let Some(items) = self.survey.due(origin_known, self.uploads.busy()) {
            self.uploads.start_new(
                items,
                MissionKind::Survey,
                Some(peers),
                now_us,
                &mut self.stats,
                &mut a,
            );
        }
        let ready = self.link.armed() && origin_known;
        self.planning
            .on_tick(now_us, ready, &self.cfg, &mut self.stats, &mut a);
        a
    }
}

//! The daemon's MAVLink side as a state machine (docs/design.md §7's wire table): follow the
//! autopilot's heartbeat, heartbeat as compid 195, ask for ODOMETRY and LANDMARK_OBSERVATION
//! (falling back to LOCAL_POSITION_NED + ATTITUDE), set the origin, run mission uploads, turn
//! mission ends and MAV_CMD_USER_1 into planning requests, fly the survey when told to. Fed frames
//! and the clock, it returns messages to send and inputs for the
//! [`Pipeline`](super::pipeline::Pipeline); it does no I/O and reads no clock.

use std::collections::{BTreeMap, VecDeque};

use mavlink::types::CharArray;
use nalgebra::{Rotation3, Vector3};

use super::config::DaemonConfig;
use super::pipeline::{Input, Output, Trigger, Upload};
use sightline_mavlink::adapter::{
    GeodeticOrigin, OdometryQuality, OdometrySample, detection_from_mavlink, mission_items,
    odometry_from_mavlink, origin_from_gps_global_origin, set_gps_global_origin_message,
};
use sightline_mavlink::dialect::{
    COMMAND_ACK_DATA, COMMAND_LONG_DATA, DialectMessage, HEARTBEAT_DATA, MISSION_ITEM_INT_DATA,
    MavAutopilot, MavCmd, MavMessage, MavMissionType, MavModeFlag, MavResult, MavSeverity,
    MavState, MavType, STATUSTEXT_DATA,
};
use sightline_mavlink::frame::Frame;
use sightline_mavlink::mission::{MissionUploader, Sender, UploadResult, UploaderConfig};

/// Message ids we ask for by number (SET_MESSAGE_INTERVAL's param1).
const ODOMETRY_ID: u32 = 331;
const LOCAL_POSITION_NED_ID: u32 = 32;
const ATTITUDE_ID: u32 = 30;
const GPS_GLOBAL_ORIGIN_ID: u32 = 49;
const LANDMARK_OBSERVATION_ID: u32 = 43210;
/// ArduCopter's custom modes.
const MODE_AUTO: f32 = 3.0;
const MODE_GUIDED: f32 = 4.0;
/// The autopilot's component id.
const AUTOPILOT_COMPID: u8 = 1;
/// Re-send SET_GPS_GLOBAL_ORIGIN this often until GPS_GLOBAL_ORIGIN comes (µs).
const ORIGIN_RETRY_US: u64 = 2_000_000;
/// Warnings about bad values are logged at most this often (µs).
const WARN_EVERY_US: u64 = 5_000_000;

/// Whose mission the vehicle holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MissionKind {
    /// Someone else's (a ground station's survey).
    External,
    /// Our survey.
    Survey,
    /// Our plan, upload `revision`.
    Plan(u64),
}

/// Why a command was sent.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Purpose {
    Stream(u32),
    RequestOrigin,
    Guided,
    Arm,
    Auto,
    MissionStart,
}

#[derive(Clone, Debug)]
struct PendingCommand {
    cmd: COMMAND_LONG_DATA,
    purpose: Purpose,
    tries: u32,
    sent_us: Option<u64>,
}

/// Where the survey autostart is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Autostart {
    /// Not configured, or done.
    Off,
    /// Waiting for the origin and odometry, then uploads.
    Waiting,
    /// The survey is being uploaded.
    Uploading,
    /// GUIDED, arm and MISSION_START are queued.
    Starting,
    /// Flying the survey.
    Flying,
    /// Gave up (the reason was logged and sent).
    Failed,
}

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

struct ActiveUpload {
    uploader: MissionUploader,
    items: Vec<MISSION_ITEM_INT_DATA>,
    kind: MissionKind,
    first: usize,
    /// Counted in `uploads_retried` already.
    retried: bool,
    /// Whole attempts at this upload so far (1 = the first).
    attempt: u32,
}

/// Whole attempts at one upload whose transfer failed without the vehicle refusing it (no
/// answer, cancelled by the vehicle, a protocol slip such as a stale ACK).
const UPLOAD_ATTEMPTS: u32 = 3;
/// The wait before the next whole attempt (µs).
const UPLOAD_RETRY_DELAY_US: u64 = 2_000_000;

/// An upload waiting for its next whole attempt.
struct RetryUpload {
    items: Vec<MISSION_ITEM_INT_DATA>,
    kind: MissionKind,
    first: usize,
    attempt: u32,
    due_us: u64,
}

/// The session.
pub struct Session {
    cfg: DaemonConfig,
    survey: Option<Vec<MISSION_ITEM_INT_DATA>>,
    sysid: Option<u8>,
    last_heartbeat_us: Option<u64>,
    link_up: bool,
    armed: bool,
    camera_compid: Option<u8>,
    /// When the camera's heartbeat was last heard.
    camera_last_us: Option<u64>,
    camera_up: bool,
    fallback: bool,
    odometry_seen: bool,
    attitude: Option<(f64, f64, f64)>,
    origin: Option<GeodeticOrigin>,
    origin_requested: bool,
    origin_set_sent_us: Option<u64>,
    commands: VecDeque<PendingCommand>,
    upload: Option<ActiveUpload>,
    queued_upload: Option<(Vec<MISSION_ITEM_INT_DATA>, MissionKind, usize)>,
    retry_upload: Option<RetryUpload>,
    mission: Option<MissionKind>,
    mission_id: Option<u32>,
    mission_total: u16,
    mission_current: u16,
    /// Item count of our own last accepted upload (home included).
    mission_count: Option<u16>,
    /// The current mission's end was handled.
    mission_ended: bool,
    /// The current mission was seen active (a COMPLETE before that is the previous one's).
    mission_started: bool,
    /// The opaque id in the ACK of our running upload.
    ack_opaque_id: u32,
    autostart: Autostart,
    next_heartbeat_us: u64,
    next_period_us: u64,
    next_request: u64,
    /// Planning requests from commands: request → who asked.
    askers: BTreeMap<u64, (u8, u8)>,
    planning: bool,
    last_warn_us: BTreeMap<&'static str, u64>,
    stats: SessionStats,
}

fn text50(s: &str) -> CharArray<50> {
    let mut b = [0u8; 50];
    for (d, c) in b.iter_mut().zip(s.bytes()) {
        *d = c;
    }
    CharArray::new(b)
}

impl Session {
    /// A session for `cfg`; `survey` holds the survey mission's items when one is configured.
    pub fn new(cfg: DaemonConfig, survey: Option<Vec<MISSION_ITEM_INT_DATA>>) -> Self {
        let autostart = if cfg.survey.autostart && survey.is_some() {
            Autostart::Waiting
        } else {
            Autostart::Off
        };
        Session {
            cfg,
            survey,
            sysid: None,
            last_heartbeat_us: None,
            link_up: false,
            armed: false,
            camera_compid: None,
            camera_last_us: None,
            camera_up: false,
            fallback: false,
            odometry_seen: false,
            attitude: None,
            origin: None,
            origin_requested: false,
            origin_set_sent_us: None,
            commands: VecDeque::new(),
            upload: None,
            queued_upload: None,
            retry_upload: None,
            mission: None,
            mission_id: None,
            mission_total: 0,
            mission_current: 0,
            mission_count: None,
            mission_ended: false,
            mission_started: false,
            ack_opaque_id: 0,
            autostart,
            next_heartbeat_us: 0,
            next_period_us: u64::MAX,
            next_request: 1,
            askers: BTreeMap::new(),
            planning: false,
            last_warn_us: BTreeMap::new(),
            stats: SessionStats::default(),
        }
    }

    /// Our (sysid, compid): the autopilot's sysid once heard (before that the configured
    /// target system, or 1, so that our heartbeat opens a UDP or TCP link to a vehicle that
    /// waits for its peer to speak first, as ArduPilot's and our SITL's udpin ports do).
    pub fn own(&self) -> (u8, u8) {
        let sys = self.sysid.unwrap_or(match self.cfg.link.target_system {
            0 => 1,
            s => s,
        });
        (sys, self.cfg.link.compid)
    }

    /// Whether the autopilot's heartbeat is current.
    pub fn link_up(&self) -> bool {
        self.link_up
    }

    /// The vehicle's origin, once it reported one.
    pub fn origin(&self) -> Option<GeodeticOrigin> {
        self.origin
    }

    /// Counters.
    pub fn stats(&self) -> &SessionStats {
        &self.stats
    }

    /// The survey autostart's state.
    pub fn autostart(&self) -> Autostart {
        self.autostart
    }

    /// Flies the survey again (a new survey, plan and fly cycle): with `items`, a new survey
    /// replaces the configured one. The plan flown so far counts as done; the upload waits for
    /// a running one to end. False (and nothing changes) when no survey is configured.
    pub fn restart_survey(&mut self, items: Option<Vec<MISSION_ITEM_INT_DATA>>) -> bool {
        if let Some(items) = items {
            self.survey = Some(items);
        }
        if self.survey.is_none() {
            return false;
        }
        self.autostart = Autostart::Waiting;
        self.stats.plan_complete = false;
        true
    }

    /// Whose mission the vehicle holds.
    pub fn mission(&self) -> Option<MissionKind> {
        self.mission
    }

    /// Whether a mission upload is running.
    pub fn uploading(&self) -> bool {
        self.upload.is_some()
    }

    fn target(&self) -> Sender {
        Sender::new(self.sysid.unwrap_or(1), AUTOPILOT_COMPID)
    }

    fn warn(&mut self, what: &'static str, now_us: u64, msg: String) {
        let last = self.last_warn_us.get(what).copied();
        if last.is_none_or(|l| now_us >= l + WARN_EVERY_US) {
            self.last_warn_us.insert(what, now_us);
            tracing::warn!("{msg}");
        }
    }

    fn status(&self, severity: MavSeverity, text: &str) -> DialectMessage {
        MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: text50(text),
            id: 0,
            chunk_seq: 0,
        })
        .into()
    }

    fn heartbeat(&self) -> DialectMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
        .into()
    }

    fn command(&self, command: MavCmd, target_component: u8, p: [f32; 7]) -> COMMAND_LONG_DATA {
        COMMAND_LONG_DATA {
            param1: p[0],
            param2: p[1],
            param3: p[2],
            param4: p[3],
            param5: p[4],
            param6: p[5],
            param7: p[6],
            command,
            target_system: self.sysid.unwrap_or(1),
            target_component,
            confirmation: 0,
        }
    }

    fn queue(&mut self, purpose: Purpose, cmd: COMMAND_LONG_DATA) {
        if self.commands.iter().any(|c| c.purpose == purpose) {
            return;
        }
        self.commands.push_back(PendingCommand {
            cmd,
            purpose,
            tries: 0,
            sent_us: None,
        });
    }

    fn queue_streams(&mut self) {
        let odo = if self.fallback {
            vec![LOCAL_POSITION_NED_ID, ATTITUDE_ID]
        } else {
            vec![ODOMETRY_ID]
        };
        let interval = (1e6 / self.cfg.link.odometry_hz) as f32;
        for id in odo {
            let c = self.command(
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                AUTOPILOT_COMPID,
                [id as f32, interval, 0.0, 0.0, 0.0, 0.0, 0.0],
            );
            self.queue(Purpose::Stream(id), c);
        }
        self.queue_landmark_stream();
    }

    fn queue_landmark_stream(&mut self) {
        self.commands
            .retain(|c| c.purpose != Purpose::Stream(LANDMARK_OBSERVATION_ID));
        let lm = if self.cfg.link.landmark_hz > 0.0 {
            (1e6 / self.cfg.link.landmark_hz) as f32
        } else {
            0.0
        };
        let comp = self.camera_compid.unwrap_or(AUTOPILOT_COMPID);
        let c = self.command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            comp,
            [LANDMARK_OBSERVATION_ID as f32, lm, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        self.queue(Purpose::Stream(LANDMARK_OBSERVATION_ID), c);
    }

    /// Handles one received frame.
    pub fn on_frame(&mut self, frame: &Frame, now_us: u64) -> Actions {
        let mut a = Actions::default();
        let (src_sys, src_comp) = frame.sender();
        let msg = match &frame.message {
            Ok(DialectMessage::Standard(m)) => m,
            Ok(DialectMessage::Sightline(_)) => {
                if self.sysid == Some(src_sys)
                    && let Ok(m) = &frame.message
                    && let Some(obs) = m.as_landmark_observation()
                {
                    match detection_from_mavlink(obs) {
                        Ok(d) => a.inputs.push(Input::Detection(d)),
                        Err(e) => self.bad_value("LANDMARK_OBSERVATION", now_us, e.to_string()),
                    }
                }
                return a;
            }
            Err(_) => {
                self.stats.undecodable += 1;
                // A command to us the dialect cannot express still gets its NACK.
                return a;
            }
        };
        if let MavMessage::HEARTBEAT(hb) = msg {
            self.on_heartbeat(src_sys, src_comp, hb, now_us, &mut a);
            return a;
        }
        // Commands to us may come from any system (a ground station through the routing).
        if let MavMessage::COMMAND_LONG(c) = msg {
            self.on_command(src_sys, src_comp, c, &mut a);
            return a;
        }
        if self.sysid != Some(src_sys) {
            return a;
        }
        match msg {
            MavMessage::ODOMETRY(o) => match odometry_from_mavlink(o) {
                Ok(s) => {
                    if self.fallback {
                        tracing::info!("ODOMETRY arrives after all: leaving the fallback");
                        self.fallback = false;
                    }
                    self.odometry_seen = true;
                    a.inputs.push(Input::Odometry(Box::new(s)));
                }
                Err(e) => self.bad_value("ODOMETRY", now_us, e.to_string()),
            },
            MavMessage::ATTITUDE(att) if self.fallback => {
                let v = [att.roll, att.pitch, att.yaw].map(f64::from);
                if v.iter().all(|x| x.is_finite()) {
                    self.attitude = Some((v[0], v[1], v[2]));
                } else {
                    self.bad_value("ATTITUDE", now_us, format!("non-finite attitude {v:?}"));
                }
            }
            MavMessage::LOCAL_POSITION_NED(lp) if self.fallback => {
                let p = [lp.x, lp.y, lp.z].map(f64::from);
                match self.attitude {
                    Some((roll, pitch, yaw)) if p.iter().all(|x| x.is_finite()) => {
                        // NED/FRD → ENU/FLU, as the adapter converts ODOMETRY.
                        let r_world_body = Rotation3::from_euler_angles(
                            roll,
                            -pitch,
                            std::f64::consts::FRAC_PI_2 - yaw,
                        );
                        a.inputs.push(Input::Odometry(Box::new(OdometrySample {
                            time_s: f64::from(lp.time_boot_ms) * 1e-3,
                            p_world_m: Vector3::new(p[1], p[0], -p[2]),
                            r_world_body,
                            v_body_mps: Vector3::zeros(),
                            omega_body_radps: Vector3::zeros(),
                            pose_covariance: None,
                            reset_counter: 0,
                            quality: OdometryQuality::Unknown,
                        })));
                    }
                    Some(_) => self.bad_value(
                        "LOCAL_POSITION_NED",
                        now_us,
                        format!("non-finite position {p:?}"),
                    ),
                    None => {}
                }
            }
            MavMessage::GPS_GLOBAL_ORIGIN(g) => match origin_from_gps_global_origin(g) {
                Ok(o) => {
                    if self.origin != Some(o) {
                        tracing::info!(
                            lat = o.lat_deg,
                            lon = o.lon_deg,
                            alt = o.alt_amsl_m,
                            "vehicle origin"
                        );
                    }
                    self.origin = Some(o);
                }
                Err(e) => self.bad_value("GPS_GLOBAL_ORIGIN", now_us, e.to_string()),
            },
            MavMessage::COMMAND_ACK(ack) => self.on_command_ack(src_comp, ack, now_us, &mut a),
            MavMessage::MISSION_CURRENT(mc) => {
                self.mission_total = mc.total;
                if self.mission_current != mc.seq {
                    self.mission_current = mc.seq;
                }
                // A mission id other than the one our upload's ACK announced: someone else's.
                if mc.mission_id != 0 && self.upload.is_none() {
                    match (self.mission, self.mission_id) {
                        (Some(MissionKind::Survey | MissionKind::Plan(_)), None) => {}
                        (_, Some(id)) if id == mc.mission_id => {}
                        (_, None) => self.mission_id = Some(mc.mission_id),
                        (_, Some(_)) => {
                            self.mission = Some(MissionKind::External);
                            self.mission_id = Some(mc.mission_id);
                            self.mission_count = None;
                            self.mission_ended = false;
                            self.mission_started = false;
                        }
                    }
                }
                if mc.mission_state
                    == sightline_mavlink::dialect::MissionState::MISSION_STATE_ACTIVE
                {
                    self.mission_started = true;
                }
                if self.mission_started
                    && mc.mission_state
                        == sightline_mavlink::dialect::MissionState::MISSION_STATE_COMPLETE
                {
                    self.on_mission_end(now_us, &mut a);
                }
                if let Some(MissionKind::Plan(revision)) = self.mission {
                    a.inputs.push(Input::MissionCurrent {
                        revision,
                        seq: mc.seq,
                    });
                }
            }
            MavMessage::MISSION_ITEM_REACHED(r) => {
                self.mission_started = true;
                if self.last_item().is_some_and(|last| r.seq >= last) {
                    self.on_mission_end(now_us, &mut a);
                }
            }
            _ => {}
        }
        // ArduPilot requests items with the deprecated MISSION_REQUEST (#40).
        #[allow(deprecated)]
        let for_uploader = matches!(
            msg,
            MavMessage::MISSION_REQUEST(_)
                | MavMessage::MISSION_REQUEST_INT(_)
                | MavMessage::MISSION_ACK(_)
        );
        if let MavMessage::MISSION_ACK(ack) = msg {
            self.ack_opaque_id = ack.opaque_id;
        }
        if let Some(up) = &mut self.upload
            && for_uploader
        {
            let before = up.uploader.resends() + up.uploader.rerequests();
            let m: DialectMessage = msg.clone().into();
            a.send.extend(up.uploader.on_message(
                Sender::new(src_sys, src_comp),
                &m,
                now_us as f64 * 1e-6,
            ));
            let resent = u64::from(up.uploader.resends() + up.uploader.rerequests() - before);
            self.stats.upload_resends += resent;
            if resent > 0 && !up.retried {
                up.retried = true;
                self.stats.uploads_retried += 1;
            }
            self.finish_upload(now_us, &mut a);
        }
        a
    }

    fn bad_value(&mut self, what: &'static str, now_us: u64, why: String) {
        *self.stats.bad_values.entry(what.to_string()).or_insert(0) += 1;
        self.warn(what, now_us, format!("dropped {what}: {why}"));
    }

    fn on_heartbeat(
        &mut self,
        sys: u8,
        comp: u8,
        hb: &HEARTBEAT_DATA,
        now_us: u64,
        a: &mut Actions,
    ) {
        if hb.mavtype == MavType::MAV_TYPE_CAMERA && self.sysid == Some(sys) {
            self.camera_last_us = Some(now_us);
            if !self.camera_up {
                self.camera_up = true;
                if self.stats.camera_losses > 0 && self.camera_compid == Some(comp) {
                    // Back after a loss: it may have rebooted and forgotten the interval.
                    tracing::info!("camera back: asking for LANDMARK_OBSERVATION again");
                    a.send.push(
                        self.status(MavSeverity::MAV_SEVERITY_INFO, "sightline: camera back"),
                    );
                    if self.link_up {
                        self.queue_landmark_stream();
                    }
                }
            }
            if self.camera_compid != Some(comp) {
                self.camera_compid = Some(comp);
                // Ask the camera itself for its stream.
                self.commands
                    .retain(|c| c.purpose != Purpose::Stream(LANDMARK_OBSERVATION_ID));
                if self.link_up {
                    self.queue_streams();
                }
            }
            return;
        }
        let is_autopilot = comp == AUTOPILOT_COMPID
            && hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID
            && (self.cfg.link.target_system == 0 || self.cfg.link.target_system == sys);
        if !is_autopilot || self.sysid.is_some_and(|s| s != sys) {
            return;
        }
        if self.sysid.is_none() {
            tracing::info!(sysid = sys, "autopilot heard");
            self.sysid = Some(sys);
        }
        self.armed = hb
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
        self.last_heartbeat_us = Some(now_us);
        if !self.link_up {
            self.link_up = true;
            if self.stats.link_losses > 0 {
                tracing::info!("autopilot back: asking for the streams again, resuming uploads");
            }
            self.queue_streams();
            if self.origin.is_none() && !self.origin_requested {
                self.origin_requested = true;
                let c = self.command(
                    MavCmd::MAV_CMD_REQUEST_MESSAGE,
                    AUTOPILOT_COMPID,
                    [GPS_GLOBAL_ORIGIN_ID as f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                );
                self.queue(Purpose::RequestOrigin, c);
            }
            if let Some((items, kind, first)) = self.queued_upload.take() {
                self.start_upload(items, kind, first, now_us, a);
            }
            if self.cfg.triggers.period_s > 0.0 && self.next_period_us == u64::MAX {
                self.next_period_us = now_us + (self.cfg.triggers.period_s * 1e6) as u64;
            }
        }
    }

    fn on_command(&mut self, sys: u8, comp: u8, c: &COMMAND_LONG_DATA, a: &mut Actions) {
        let (own_sys, own_comp) = self.own();
        if c.target_system != own_sys || c.target_component != own_comp {
            return;
        }
        let ack = |result: MavResult| -> DialectMessage {
            MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: c.command,
                result,
                progress: 0,
                result_param2: 0,
                target_system: sys,
                target_component: comp,
            })
            .into()
        };
        if c.command != MavCmd::MAV_CMD_USER_1 {
            a.send.push(ack(MavResult::MAV_RESULT_UNSUPPORTED));
            return;
        }
        let refuse = if !self.cfg.triggers.command {
            Some("planning on command is off")
        } else if self.origin.is_none() {
            Some("no origin yet")
        } else if self.planning {
            Some("already planning")
        } else {
            None
        };
        if let Some(why) = refuse {
            a.send.push(ack(MavResult::MAV_RESULT_DENIED));
            a.send.push(self.status(
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!("sightline: {why}"),
            ));
            return;
        }
        let request = self.request_plan(Trigger::Command, a);
        self.askers.insert(request, (sys, comp));
    }

    fn request_plan(&mut self, trigger: Trigger, a: &mut Actions) -> u64 {
        let request = self.next_request;
        self.next_request += 1;
        self.planning = true;
        self.stats.plan_requests += 1;
        tracing::info!(?trigger, request, "planning");
        a.inputs.push(Input::Plan { trigger, request });
        request
    }

    /// The last item's sequence number: ours from our upload; otherwise MISSION_CURRENT's
    /// `total`, which by the spec excludes home, so the last item has `seq == total`.
    fn last_item(&self) -> Option<u16> {
        match (self.mission, self.mission_count) {
            (Some(MissionKind::Survey | MissionKind::Plan(_)), Some(n)) => {
                Some(n.saturating_sub(1))
            }
            _ if self.mission_total > 0 => Some(self.mission_total),
            _ => None,
        }
    }

    fn on_mission_end(&mut self, _now_us: u64, a: &mut Actions) {
        if self.mission_ended {
            return;
        }
        self.mission_ended = true;
        match self.mission {
            Some(MissionKind::Plan(_)) => {
                if !self.stats.plan_complete {
                    tracing::info!("plan flown to its last item");
                    a.send.push(
                        self.status(MavSeverity::MAV_SEVERITY_INFO, "sightline: goal reached"),
                    );
                }
                self.stats.plan_complete = true;
            }
            _ => {
                if self.autostart == Autostart::Flying {
                    self.autostart = Autostart::Off;
                }
                if self.cfg.triggers.mission_end && !self.planning {
                    self.request_plan(Trigger::MissionEnd, a);
                }
            }
        }
    }

    fn on_command_ack(&mut self, comp: u8, ack: &COMMAND_ACK_DATA, now_us: u64, a: &mut Actions) {
        let Some(head) = self.commands.front() else {
            return;
        };
        if head.sent_us.is_none()
            || head.cmd.command != ack.command
            || head.cmd.target_component != comp
        {
            return;
        }
        if ack.result == MavResult::MAV_RESULT_IN_PROGRESS {
            return;
        }
        let head = self.commands.pop_front().expect("front exists");
        let ok = ack.result == MavResult::MAV_RESULT_ACCEPTED;
        self.on_command_done(head.purpose, ok, Some(ack.result), now_us, a);
    }

    fn on_command_done(
        &mut self,
        purpose: Purpose,
        ok: bool,
        result: Option<MavResult>,
        now_us: u64,
        a: &mut Actions,
    ) {
        match purpose {
            // Only a refusal means the vehicle will not stream it; a lost ACK does not.
            Purpose::Stream(ODOMETRY_ID) if !ok && result.is_some() && !self.odometry_seen => {
                tracing::warn!(
                    ?result,
                    "ODOMETRY refused: falling back to LOCAL_POSITION_NED + ATTITUDE"
                );
                self.fallback = true;
                self.queue_streams();
            }
            Purpose::Stream(id) if !ok => tracing::warn!(id, ?result, "stream request refused"),
            Purpose::Stream(_) => {}
            Purpose::RequestOrigin => {
                if !ok {
                    self.send_origin(now_us, a);
                } else {
                    // Accepted: the answer should follow; set it if it does not.
                    self.origin_set_sent_us = Some(now_us);
                }
            }
            Purpose::Guided | Purpose::Arm | Purpose::Auto | Purpose::MissionStart => {
                if !ok {
                    let text = format!("sightline: {purpose:?} refused ({result:?})");
                    tracing::warn!("{text}");
                    a.send
                        .push(self.status(MavSeverity::MAV_SEVERITY_WARNING, &text));
                    if matches!(self.autostart, Autostart::Starting) {
                        self.autostart = Autostart::Failed;
                        self.commands.clear();
                    }
                } else if purpose == Purpose::MissionStart && self.autostart == Autostart::Starting
                {
                    self.autostart = Autostart::Flying;
                }
            }
        }
    }

    fn send_origin(&mut self, now_us: u64, a: &mut Actions) {
        if !self.cfg.origin.set_if_missing {
            return;
        }
        let o = &self.cfg.origin;
        match GeodeticOrigin::new(o.lat_deg, o.lon_deg, o.alt_m) {
            Ok(origin) => {
                tracing::info!("vehicle has no origin: sending SET_GPS_GLOBAL_ORIGIN");
                a.send.push(set_gps_global_origin_message(
                    &origin,
                    self.sysid.unwrap_or(1),
                    now_us,
                ));
                self.origin_set_sent_us = Some(now_us);
            }
            Err(e) => tracing::error!(error = %e, "configured origin invalid"),
        }
    }

    fn start_upload(
        &mut self,
        items: Vec<MISSION_ITEM_INT_DATA>,
        kind: MissionKind,
        first: usize,
        now_us: u64,
        a: &mut Actions,
    ) {
        if !self.link_up || self.sysid.is_none() {
            self.queued_upload = Some((items, kind, first));
            return;
        }
        if let Some(old) = self.retry_upload.take()
            && let MissionKind::Plan(revision) = old.kind
            && old.kind != kind
        {
            a.inputs.push(Input::UploadDone {
                revision,
                ok: false,
            });
        }
        if let Some(mut old) = self.upload.take() {
            // A newer upload supersedes the running one.
            a.send.extend(old.uploader.cancel());
            if let MissionKind::Plan(revision) = old.kind {
                a.inputs.push(Input::UploadDone {
                    revision,
                    ok: false,
                });
            }
        }
        let config = UploaderConfig {
            own: Sender::new(self.sysid.unwrap_or(1), self.cfg.link.compid),
            target: self.target(),
            timeout_s: self.cfg.upload.timeout_s,
            retries: self.cfg.upload.retries,
        };
        match MissionUploader::new(
            config,
            MavMissionType::MAV_MISSION_TYPE_MISSION,
            items.clone(),
        ) {
            Ok(mut uploader) => {
                self.stats.uploads_attempted += 1;
                a.send.extend(uploader.start(now_us as f64 * 1e-6));
                self.upload = Some(ActiveUpload {
                    uploader,
                    items,
                    kind,
                    first,
                    retried: false,
                    attempt: 1,
                });
            }
            Err(e) => tracing::error!(error = %e, "cannot upload"),
        }
    }

    fn finish_upload(&mut self, now_us: u64, a: &mut Actions) {
        let Some(result) = self
            .upload
            .as_ref()
            .and_then(|u| u.uploader.result().cloned())
        else {
            return;
        };
        let up = self.upload.take().expect("upload exists");
        let ok = result == UploadResult::Success;
        let transient = matches!(
            result,
            UploadResult::Timeout
                | UploadResult::CancelledByVehicle
                | UploadResult::ProtocolError(_)
        );
        if !ok && transient && up.attempt < UPLOAD_ATTEMPTS {
            // The vehicle did not refuse it: the whole upload again, a little later.
            self.stats.uploads_failed += 1;
            tracing::warn!(
                kind = ?up.kind,
                attempt = up.attempt,
                "upload failed ({result:?}): trying again"
            );
            self.retry_upload = Some(RetryUpload {
                items: up.items,
                kind: up.kind,
                first: up.first,
                attempt: up.attempt + 1,
                due_us: now_us + UPLOAD_RETRY_DELAY_US,
            });
            return;
        }
        if let MissionKind::Plan(revision) = up.kind {
            a.inputs.push(Input::UploadDone { revision, ok });
        }
        if !ok {
            self.stats.uploads_failed += 1;
            let text = format!("sightline: upload failed ({result:?}), plan kept");
            tracing::warn!("{text}");
            a.send
                .push(self.status(MavSeverity::MAV_SEVERITY_WARNING, &text));
            if up.kind == MissionKind::Survey {
                self.autostart = Autostart::Failed;
            }
            return;
        }
        self.stats.uploads_completed += 1;
        tracing::info!(kind = ?up.kind, first = up.first, "mission accepted");
        self.mission = Some(up.kind);
        self.mission_id = (self.ack_opaque_id != 0).then_some(self.ack_opaque_id);
        self.mission_total = 0;
        self.mission_count = Some(up.items.len() as u16);
        self.mission_ended = false;
        self.mission_started = false;
        match up.kind {
            MissionKind::Survey => {
                self.autostart = Autostart::Starting;
                let g = self.command(
                    MavCmd::MAV_CMD_DO_SET_MODE,
                    AUTOPILOT_COMPID,
                    [1.0, MODE_GUIDED, 0.0, 0.0, 0.0, 0.0, 0.0],
                );
                self.queue(Purpose::Guided, g);
                let arm = self.command(
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    AUTOPILOT_COMPID,
                    [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                );
                self.queue(Purpose::Arm, arm);
            }
            MissionKind::Plan(_) => {
                self.stats.plan_complete = false;
                let auto = self.command(
                    MavCmd::MAV_CMD_DO_SET_MODE,
                    AUTOPILOT_COMPID,
                    [1.0, MODE_AUTO, 0.0, 0.0, 0.0, 0.0, 0.0],
                );
                self.queue(Purpose::Auto, auto);
            }
            MissionKind::External => {}
        }
        let start = self.command(
            MavCmd::MAV_CMD_MISSION_START,
            AUTOPILOT_COMPID,
            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        // A re-upload in flight resumes at its first item; a survey starts after arming.
        self.commands.retain(|c| c.purpose != Purpose::MissionStart);
        self.queue(Purpose::MissionStart, start);
        let _ = now_us;
    }

    /// Handles one pipeline output (decisions, refusals, uploads).
    pub fn on_output(&mut self, out: &Output, now_us: u64) -> Actions {
        let mut a = Actions::default();
        match out {
            Output::Decision(d) => {
                self.planning = false;
                tracing::info!("{}", d.status_text);
                a.send
                    .push(self.status(MavSeverity::MAV_SEVERITY_INFO, &d.status_text));
                if let Some((sys, comp)) = self.askers.remove(&d.request) {
                    a.send
                        .push(self.ack_user1(sys, comp, MavResult::MAV_RESULT_ACCEPTED));
                }
            }
            Output::Denied { request, reason } => {
                self.planning = false;
                let text = format!("sightline: cannot plan: {reason}");
                tracing::warn!("{text}");
                a.send
                    .push(self.status(MavSeverity::MAV_SEVERITY_WARNING, &text));
                if let Some((sys, comp)) = self.askers.remove(request) {
                    a.send
                        .push(self.ack_user1(sys, comp, MavResult::MAV_RESULT_DENIED));
                }
            }
            Output::Upload(u) => self.upload_plan(u, now_us, &mut a),
            Output::Warning(w) => self.warn("pipeline", now_us, w.clone()),
            Output::Keyframe(_) => {}
        }
        a
    }

    fn ack_user1(&self, sys: u8, comp: u8, result: MavResult) -> DialectMessage {
        MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_USER_1,
            result,
            progress: 0,
            result_param2: 0,
            target_system: sys,
            target_component: comp,
        })
        .into()
    }

    fn upload_plan(&mut self, u: &Upload, now_us: u64, a: &mut Actions) {
        let Some(origin) = self.origin else {
            a.inputs.push(Input::UploadDone {
                revision: u.revision,
                ok: false,
            });
            a.send.push(self.status(
                MavSeverity::MAV_SEVERITY_WARNING,
                "sightline: no origin, plan not uploaded",
            ));
            return;
        };
        match mission_items(&u.waypoints, &origin) {
            Ok(items) => {
                if u.first > 0 {
                    self.stats.reuploads += 1;
                }
                tracing::info!(revision = u.revision, first = u.first, reason = ?u.reason, items = items.len(), "uploading the plan");
                self.start_upload(items, MissionKind::Plan(u.revision), u.first, now_us, a);
            }
            Err(e) => {
                tracing::error!(error = %e, "plan not convertible to mission items");
                a.inputs.push(Input::UploadDone {
                    revision: u.revision,
                    ok: false,
                });
            }
        }
    }

    /// Advances timers: heartbeat, link loss, command retries, origin, upload time-outs, survey
    /// autostart, the periodic trigger.
    pub fn on_tick(&mut self, now_us: u64) -> Actions {
        let mut a = Actions::default();
        if now_us >= self.next_heartbeat_us {
            a.send.push(self.heartbeat());
            let period = (1e6 / self.cfg.link.heartbeat_hz) as u64;
            self.next_heartbeat_us =
                if self.next_heartbeat_us == 0 || now_us > self.next_heartbeat_us + period {
                    now_us + period
                } else {
                    self.next_heartbeat_us + period
                };
        }
        if self.sysid.is_none() {
            return a;
        }
        let timeout_us = (self.cfg.link.heartbeat_timeout_s * 1e6) as u64;
        if self.link_up
            && self
                .last_heartbeat_us
                .is_some_and(|t| now_us > t + timeout_us)
        {
            self.link_up = false;
            self.stats.link_losses += 1;
            tracing::warn!("autopilot heartbeat lost: uploads paused, map kept");
            self.commands.clear();
            if let Some(mut up) = self.upload.take() {
                let _ = up.uploader.cancel();
                // Restart it whole once the autopilot is back.
                self.queued_upload = Some((up.items, up.kind, up.first));
            }
        }
        if !self.link_up {
            return a;
        }
        if self.camera_up && self.camera_last_us.is_some_and(|t| now_us > t + timeout_us) {
            self.camera_up = false;
            self.stats.camera_losses += 1;
            tracing::warn!("camera heartbeat lost: keyframes go on from odometry alone");
            a.send.push(self.status(
                MavSeverity::MAV_SEVERITY_WARNING,
                "sightline: camera feed lost",
            ));
        }
        // Origin: set it if the vehicle did not report one in time.
        if self.origin.is_none()
            && let Some(t) = self.origin_set_sent_us
            && now_us >= t + ORIGIN_RETRY_US
        {
            self.send_origin(now_us, &mut a);
        }
        // Commands, one in flight at a time.
        let timeout = (self.cfg.link.command_timeout_s * 1e6) as u64;
        if let Some(head) = self.commands.front_mut() {
            let due = head.sent_us.is_none_or(|t| now_us >= t + timeout);
            if due {
                if head.tries > self.cfg.link.command_retries {
                    let head = self.commands.pop_front().expect("front exists");
                    tracing::warn!(purpose = ?head.purpose, "no COMMAND_ACK, giving up");
                    self.on_command_done(head.purpose, false, None, now_us, &mut a);
                } else {
                    head.tries += 1;
                    head.sent_us = Some(now_us);
                    a.send
                        .push(MavMessage::COMMAND_LONG(head.cmd.clone()).into());
                }
            }
        }
        if self.upload.is_none()
            && self
                .retry_upload
                .as_ref()
                .is_some_and(|r| now_us >= r.due_us)
            && let Some(r) = self.retry_upload.take()
        {
            let attempt = r.attempt;
            self.start_upload(r.items, r.kind, r.first, now_us, &mut a);
            if let Some(up) = &mut self.upload {
                up.attempt = attempt;
            }
        }
        if let Some(up) = &mut self.upload {
            let before = up.uploader.resends() + up.uploader.rerequests();
            a.send.extend(up.uploader.on_tick(now_us as f64 * 1e-6));
            let resent = u64::from(up.uploader.resends() + up.uploader.rerequests() - before);
            self.stats.upload_resends += resent;
            if resent > 0 && !up.retried {
                up.retried = true;
                self.stats.uploads_retried += 1;
            }
            self.finish_upload(now_us, &mut a);
        }
        if self.autostart == Autostart::Waiting
            && self.origin.is_some()
            && self.upload.is_none()
            && let Some(items) = self.survey.clone()
        {
            tracing::info!(items = items.len(), "uploading the survey");
            self.autostart = Autostart::Uploading;
            self.start_upload(items, MissionKind::Survey, 0, now_us, &mut a);
        }
        if self.cfg.triggers.period_s > 0.0 && now_us >= self.next_period_us {
            self.next_period_us = now_us + (self.cfg.triggers.period_s * 1e6) as u64;
            if self.armed && !self.planning && self.origin.is_some() {
                self.request_plan(Trigger::Period, &mut a);
            }
        }
        a
    }
}

//! The MAVLink mission protocol as pure state machines: a vehicle-side [`MissionServer`] and a
//! ground/companion-side [`MissionUploader`].
//!
//! Both are driven by `on_message(sender, msg, now_s)` and `on_tick(now_s)` and return the
//! messages to send; time is injected (seconds on any monotonic clock), nothing here does I/O or
//! reads a clock. Replies are addressed (target_system/target_component) to the partner, so the
//! caller routes them to the peer the request came from.
//!
//! Protocol behaviour follows the MAVLink mission microservice as ArduPilot and PX4 implement it:
//! the vehicle requests items one by one, re-requests after `retry_interval_s` (ArduPilot ~1 s)
//! and gives up after `give_up_s` (ArduPilot 8 s) with `MAV_MISSION_OPERATION_CANCELLED`; item 0
//! of a mission is home; local frames are refused with `MAV_MISSION_UNSUPPORTED_FRAME`. Uploads
//! are atomic here (the previous plan stays until the last item is accepted).

// The legacy MISSION_REQUEST/MISSION_ITEM and the *_INT frame names are deprecated in the XML but
// ArduPilot and older clients still use them, which is why this module speaks them.
#![allow(deprecated)]

use super::dialect::{
    DialectMessage, MISSION_ACK_DATA, MISSION_COUNT_DATA, MISSION_CURRENT_DATA, MISSION_ITEM_DATA,
    MISSION_ITEM_INT_DATA, MISSION_REQUEST_DATA, MISSION_REQUEST_INT_DATA,
    MISSION_REQUEST_LIST_DATA, MavFrame, MavMessage, MavMissionResult, MavMissionType,
    MissionState,
};
use mavlink::{MavlinkVersion, Message};

/// Who sent a message (from the frame header).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Sender {
    /// System id.
    pub sysid: u8,
    /// Component id.
    pub compid: u8,
}

impl Sender {
    /// A sender with these ids.
    pub fn new(sysid: u8, compid: u8) -> Self {
        Self { sysid, compid }
    }
}

/// Errors of direct calls on the mission state machines.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum MissionError {
    /// `set_current` with a sequence number past the end of the mission.
    #[error("mission seq {seq} out of range: the mission has {count} items")]
    SeqOutOfRange {
        /// The requested seq.
        seq: u16,
        /// Items in the mission.
        count: usize,
    },
    /// More items than MAVLink can count.
    #[error("mission has {count} items; MISSION_COUNT holds at most 65535")]
    TooManyItems {
        /// Items given.
        count: usize,
    },
}

/// Index of a plan store, `None` for `MAV_MISSION_TYPE_ALL`.
fn slot(t: MavMissionType) -> Option<usize> {
    match t {
        MavMissionType::MAV_MISSION_TYPE_MISSION => Some(0),
        MavMissionType::MAV_MISSION_TYPE_FENCE => Some(1),
        MavMissionType::MAV_MISSION_TYPE_RALLY => Some(2),
        MavMissionType::MAV_MISSION_TYPE_ALL => None,
    }
}

const TYPES: [MavMissionType; 3] = [
    MavMissionType::MAV_MISSION_TYPE_MISSION,
    MavMissionType::MAV_MISSION_TYPE_FENCE,
    MavMissionType::MAV_MISSION_TYPE_RALLY,
];

/// Frames whose x/y are latitude/longitude.
#[allow(deprecated)] // the *_INT frames are deprecated names but what missions carry in practice
fn is_global_frame(f: MavFrame) -> bool {
    matches!(
        f,
        MavFrame::MAV_FRAME_GLOBAL
            | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
            | MavFrame::MAV_FRAME_GLOBAL_INT
            | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
            | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT
            | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT
    )
}

/// Checks one received item; the error is the MISSION_ACK result to answer with.
fn check_item(item: &MISSION_ITEM_INT_DATA) -> Result<(), MavMissionResult> {
    // NaN means "unset" for a parameter (MAVLink's rule); an infinite one is an error.
    for (v, err) in [
        (item.param1, MavMissionResult::MAV_MISSION_INVALID_PARAM1),
        (item.param2, MavMissionResult::MAV_MISSION_INVALID_PARAM2),
        (item.param3, MavMissionResult::MAV_MISSION_INVALID_PARAM3),
        (item.param4, MavMissionResult::MAV_MISSION_INVALID_PARAM4),
    ] {
        if v.is_infinite() {
            return Err(err);
        }
    }
    if item.frame == MavFrame::MAV_FRAME_MISSION {
        // Commands that fly to a position need a global frame.
        use super::dialect::MavCmd as C;
        if matches!(
            item.command,
            C::MAV_CMD_NAV_WAYPOINT
                | C::MAV_CMD_NAV_LOITER_UNLIM
                | C::MAV_CMD_NAV_LOITER_TURNS
                | C::MAV_CMD_NAV_LOITER_TIME
                | C::MAV_CMD_NAV_LAND
                | C::MAV_CMD_NAV_TAKEOFF
                | C::MAV_CMD_NAV_SPLINE_WAYPOINT
        ) {
            return Err(MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME);
        }
        if item.z.is_infinite() {
            return Err(MavMissionResult::MAV_MISSION_INVALID_PARAM7);
        }
        return Ok(());
    }
    if !is_global_frame(item.frame) {
        return Err(MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME);
    }
    if !(-900_000_000..=900_000_000).contains(&item.x) {
        return Err(MavMissionResult::MAV_MISSION_INVALID_PARAM5_X);
    }
    if !(-1_800_000_000..=1_800_000_000).contains(&item.y) {
        return Err(MavMissionResult::MAV_MISSION_INVALID_PARAM6_Y);
    }
    if !item.z.is_finite() {
        return Err(MavMissionResult::MAV_MISSION_INVALID_PARAM7);
    }
    Ok(())
}

/// MISSION_ITEM (float x/y: degrees in global frames) → MISSION_ITEM_INT (degE7).
fn item_from_float(m: &MISSION_ITEM_DATA) -> Result<MISSION_ITEM_INT_DATA, MavMissionResult> {
    let scale = if is_global_frame(m.frame) { 1e7 } else { 1.0 };
    let to_int = |v: f32, err| {
        let s = f64::from(v) * scale;
        if s.is_finite() && s.abs() <= f64::from(i32::MAX) {
            Ok(s.round() as i32)
        } else {
            Err(err)
        }
    };
    Ok(MISSION_ITEM_INT_DATA {
        param1: m.param1,
        param2: m.param2,
        param3: m.param3,
        param4: m.param4,
        x: to_int(m.x, MavMissionResult::MAV_MISSION_INVALID_PARAM5_X)?,
        y: to_int(m.y, MavMissionResult::MAV_MISSION_INVALID_PARAM6_Y)?,
        z: m.z,
        seq: m.seq,
        command: m.command,
        target_system: m.target_system,
        target_component: m.target_component,
        frame: m.frame,
        current: m.current,
        autocontinue: m.autocontinue,
        mission_type: m.mission_type,
    })
}

/// MISSION_ITEM_INT → MISSION_ITEM for clients that download with the legacy request.
fn item_to_float(m: &MISSION_ITEM_INT_DATA) -> MISSION_ITEM_DATA {
    let scale = if is_global_frame(m.frame) { 1e-7 } else { 1.0 };
    MISSION_ITEM_DATA {
        param1: m.param1,
        param2: m.param2,
        param3: m.param3,
        param4: m.param4,
        x: (f64::from(m.x) * scale) as f32,
        y: (f64::from(m.y) * scale) as f32,
        z: m.z,
        seq: m.seq,
        command: m.command,
        target_system: m.target_system,
        target_component: m.target_component,
        frame: m.frame,
        current: m.current,
        autocontinue: m.autocontinue,
        mission_type: m.mission_type,
    }
}

/// A stable id of a plan's content (FNV-1a over the encoded items; never 0, which means
/// "no id" in MAVLink). Identical plans get identical ids, so a client can skip a download.
fn plan_id(t: MavMissionType, items: &[MISSION_ITEM_INT_DATA]) -> u32 {
    let mut h: u32 = 0x811C_9DC5;
    let mut eat = |b: u8| {
        h ^= u32::from(b);
        h = h.wrapping_mul(0x0100_0193);
    };
    eat(t as u8);
    let mut buf = [0u8; 64];
    for item in items {
        let mut canonical = item.clone();
        canonical.target_system = 0;
        canonical.target_component = 0;
        canonical.current = 0;
        let n = DialectMessage::from(MavMessage::MISSION_ITEM_INT(canonical))
            .ser(MavlinkVersion::V1, &mut buf);
        buf[..n].iter().for_each(|b| eat(*b));
    }
    if items.is_empty() { 0 } else { h.max(1) }
}

/// Settings of a [`MissionServer`].
#[derive(Clone, Debug, PartialEq)]
pub struct MissionServerConfig {
    /// The vehicle's system id.
    pub sysid: u8,
    /// The vehicle's component id (the autopilot: 1).
    pub compid: u8,
    /// Request items with the legacy MISSION_REQUEST (#40), as ArduPilot always does.
    pub ardupilot_exact: bool,
    /// Re-request an item after this long without it (s).
    pub retry_interval_s: f64,
    /// Abandon an upload after this long without progress (s).
    pub give_up_s: f64,
    /// Largest plan accepted per mission type (items).
    pub max_items: u16,
}

impl Default for MissionServerConfig {
    fn default() -> Self {
        Self {
            sysid: 1,
            compid: 1,
            ardupilot_exact: false,
            retry_interval_s: 1.0,
            give_up_s: 8.0,
            max_items: 724,
        }
    }
}

/// One stored plan.
#[derive(Clone, Debug, Default, PartialEq)]
struct Plan {
    items: Vec<MISSION_ITEM_INT_DATA>,
    opaque_id: u32,
}

/// An upload in progress.
#[derive(Clone, Debug)]
struct Upload {
    partner: Sender,
    mission_type: MavMissionType,
    count: u16,
    items: Vec<MISSION_ITEM_INT_DATA>,
    last_request_s: f64,
    last_progress_s: f64,
}

/// The last completed upload, so a repeated last item (our ACK was lost) is ACKed again.
#[derive(Clone, Debug)]
struct Completed {
    partner: Sender,
    mission_type: MavMissionType,
    last_seq: u16,
}

/// Something the vehicle should act on, reported beside the messages to send.
#[derive(Clone, Debug, PartialEq)]
pub enum MissionServerEvent {
    /// A plan was replaced (upload accepted) or cleared.
    PlanChanged(MavMissionType),
    /// The current mission item changed (MISSION_SET_CURRENT).
    CurrentChanged(u16),
}

/// Vehicle-side mission server for mission, fence and rally plans.
#[derive(Clone, Debug)]
pub struct MissionServer {
    config: MissionServerConfig,
    plans: [Plan; 3],
    upload: Option<Upload>,
    completed: Option<Completed>,
    current_seq: u16,
    events: Vec<MissionServerEvent>,
    /// What a download returns as item 0 of the mission (ArduPilot: home), if set.
    home_item: Option<MISSION_ITEM_INT_DATA>,
}

impl MissionServer {
    /// A server with empty plans.
    pub fn new(config: MissionServerConfig) -> Self {
        Self {
            config,
            plans: Default::default(),
            upload: None,
            completed: None,
            current_seq: 0,
            events: Vec::new(),
            home_item: None,
        }
    }

    /// Sets what a download returns as item 0 of the mission: ArduPilot always returns home
    /// there, whatever was uploaded as item 0 (None: the uploaded item).
    pub fn set_home_item(&mut self, item: Option<MISSION_ITEM_INT_DATA>) {
        self.home_item = item;
    }

    /// Its settings.
    pub fn config(&self) -> &MissionServerConfig {
        &self.config
    }

    /// The stored plan of `mission_type` (empty for `ALL`).
    pub fn plan(&self, mission_type: MavMissionType) -> &[MISSION_ITEM_INT_DATA] {
        slot(mission_type).map_or(&[], |i| &self.plans[i].items)
    }

    /// Opaque id of the stored plan of `mission_type` (0 when empty).
    pub fn opaque_id(&self, mission_type: MavMissionType) -> u32 {
        slot(mission_type).map_or(0, |i| self.plans[i].opaque_id)
    }

    /// Whether an upload is in progress.
    pub fn upload_in_progress(&self) -> bool {
        self.upload.is_some()
    }

    /// Index of the current mission item.
    pub fn current_seq(&self) -> u16 {
        self.current_seq
    }

    /// Sets the current mission item (MISSION_SET_CURRENT, DO_SET_MISSION_CURRENT, or the
    /// vehicle advancing); returns the MISSION_CURRENT to announce it.
    pub fn set_current(
        &mut self,
        seq: u16,
        state: MissionState,
    ) -> Result<DialectMessage, MissionError> {
        let count = self.plans[0].items.len();
        if usize::from(seq) >= count {
            return Err(MissionError::SeqOutOfRange { seq, count });
        }
        if seq != self.current_seq {
            self.current_seq = seq;
            self.events.push(MissionServerEvent::CurrentChanged(seq));
        }
        Ok(self.mission_current(state))
    }

    /// A MISSION_CURRENT message describing the mission (the vehicle decides `state`).
    pub fn mission_current(&self, state: MissionState) -> DialectMessage {
        MavMessage::MISSION_CURRENT(MISSION_CURRENT_DATA {
            seq: self.current_seq,
            total: self.plans[0].items.len() as u16,
            mission_state: state,
            mission_mode: 0,
            mission_id: self.plans[0].opaque_id,
            fence_id: self.plans[1].opaque_id,
            rally_points_id: self.plans[2].opaque_id,
        })
        .into()
    }

    /// Events since the last call (plan replaced or cleared, current item changed).
    pub fn take_events(&mut self) -> Vec<MissionServerEvent> {
        std::mem::take(&mut self.events)
    }

    fn addressed_to_us(&self, target_system: u8, target_component: u8) -> bool {
        (target_system == self.config.sysid || target_system == 0)
            && (target_component == self.config.compid || target_component == 0)
    }

    fn ack(&self, to: Sender, t: MavMissionType, result: MavMissionResult) -> DialectMessage {
        let opaque_id = if result == MavMissionResult::MAV_MISSION_ACCEPTED {
            self.opaque_id(t)
        } else {
            0
        };
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: to.sysid,
            target_component: to.compid,
            mavtype: result,
            mission_type: t,
            opaque_id,
        })
        .into()
    }

    fn request(&self, to: Sender, t: MavMissionType, seq: u16) -> DialectMessage {
        if self.config.ardupilot_exact {
            MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
                seq,
                target_system: to.sysid,
                target_component: to.compid,
                mission_type: t,
            })
        } else {
            MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
                seq,
                target_system: to.sysid,
                target_component: to.compid,
                mission_type: t,
            })
        }
        .into()
    }

    /// Handles one received message; returns the replies.
    pub fn on_message(
        &mut self,
        sender: Sender,
        msg: &DialectMessage,
        now_s: f64,
    ) -> Vec<DialectMessage> {
        let Some(msg) = msg.as_standard() else {
            return Vec::new();
        };
        match msg {
            MavMessage::MISSION_COUNT(m)
                if self.addressed_to_us(m.target_system, m.target_component) =>
            {
                self.on_count(sender, m, now_s)
            }
            MavMessage::MISSION_ITEM_INT(m)
                if self.addressed_to_us(m.target_system, m.target_component) =>
            {
                self.on_item(sender, Ok(m.clone()), m.seq, m.mission_type, now_s)
            }
            MavMessage::MISSION_ITEM(m)
                if self.addressed_to_us(m.target_system, m.target_component) =>
            {
                self.on_item(sender, item_from_float(m), m.seq, m.mission_type, now_s)
            }
            MavMessage::MISSION_REQUEST_LIST(m)
                if self.addressed_to_us(m.target_system, m.target_component) =>
            {
                match slot(m.mission_type) {
                    Some(i) => vec![
                        MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
                            count: self.plans[i].items.len() as u16,
                            target_system: sender.sysid,
                            target_component: sender.compid,
                            mission_type: m.mission_type,
                            opaque_id: self.plans[i].opaque_id,
                        })
                        .into(),
                    ],
                    None => vec![self.ack(
                        sender,
                        m.mission_type,
                        MavMissionResult::MAV_MISSION_UNSUPPORTED,
                    )],
                }
            }
            MavMessage::MISSION_REQUEST_INT(m)
                if self.addressed_to_us(m.target_system, m.target_component) =>
            {
                self.on_download_request(sender, m.seq, m.mission_type, true)
            }
            MavMessage::MISSION_REQUEST(m)
                if self.addressed_to_us(m.target_system, m.target_component) =>
            {
                self.on_download_request(sender, m.seq, m.mission_type, false)
            }
            MavMessage::MISSION_CLEAR_ALL(m)
                if self.addressed_to_us(m.target_system, m.target_component) =>
            {
                self.on_clear(sender, m.mission_type)
            }
            MavMessage::MISSION_SET_CURRENT(m)
                if self.addressed_to_us(m.target_system, m.target_component) =>
            {
                // Out of range: nothing to announce (ArduPilot stays silent too).
                self.set_current(m.seq, MissionState::MISSION_STATE_UNKNOWN)
                    .map(|reply| vec![reply])
                    .unwrap_or_default()
            }
            MavMessage::MISSION_ACK(m)
                if self.addressed_to_us(m.target_system, m.target_component) =>
            {
                // The uploader cancelling its upload.
                if let Some(u) = &self.upload
                    && u.partner == sender
                    && u.mission_type == m.mission_type
                    && m.mavtype != MavMissionResult::MAV_MISSION_ACCEPTED
                {
                    self.upload = None;
                }
                Vec::new()
            }
            _ => Vec::new(),
        }
    }

    fn on_count(
        &mut self,
        sender: Sender,
        m: &MISSION_COUNT_DATA,
        now_s: f64,
    ) -> Vec<DialectMessage> {
        let Some(i) = slot(m.mission_type) else {
            return vec![self.ack(
                sender,
                m.mission_type,
                MavMissionResult::MAV_MISSION_UNSUPPORTED,
            )];
        };
        if let Some(u) = &self.upload
            && u.partner != sender
        {
            // Someone else is uploading: refuse the newcomer, keep the transfer going.
            return vec![self.ack(sender, m.mission_type, MavMissionResult::MAV_MISSION_DENIED)];
        }
        // A repeated COUNT from the same partner restarts its upload.
        self.upload = None;
        self.completed = None;
        if m.count > self.config.max_items {
            return vec![self.ack(
                sender,
                m.mission_type,
                MavMissionResult::MAV_MISSION_NO_SPACE,
            )];
        }
        if m.count == 0 {
            self.replace_plan(i, Vec::new());
            return vec![self.ack(
                sender,
                m.mission_type,
                MavMissionResult::MAV_MISSION_ACCEPTED,
            )];
        }
        self.upload = Some(Upload {
            partner: sender,
            mission_type: m.mission_type,
            count: m.count,
            items: Vec::with_capacity(usize::from(m.count)),
            last_request_s: now_s,
            last_progress_s: now_s,
        });
        vec![self.request(sender, m.mission_type, 0)]
    }

    fn replace_plan(&mut self, i: usize, items: Vec<MISSION_ITEM_INT_DATA>) {
        let t = TYPES[i];
        let opaque_id = plan_id(t, &items);
        self.plans[i] = Plan { items, opaque_id };
        if i == 0 && usize::from(self.current_seq) >= self.plans[0].items.len() {
            self.current_seq = 0;
        }
        self.events.push(MissionServerEvent::PlanChanged(t));
    }

    fn on_item(
        &mut self,
        sender: Sender,
        item: Result<MISSION_ITEM_INT_DATA, MavMissionResult>,
        seq: u16,
        mission_type: MavMissionType,
        now_s: f64,
    ) -> Vec<DialectMessage> {
        let Some(u) = &mut self.upload else {
            // Our final ACK was lost and the uploader repeats its last item: ACK again.
            if let Some(c) = &self.completed
                && c.partner == sender
                && c.mission_type == mission_type
                && c.last_seq == seq
            {
                return vec![self.ack(
                    sender,
                    mission_type,
                    MavMissionResult::MAV_MISSION_ACCEPTED,
                )];
            }
            return Vec::new();
        };
        if u.partner != sender || u.mission_type != mission_type {
            // Not part of this transfer (another client, or another plan type): ignored, so a
            // stray item cannot abort an upload in progress.
            return Vec::new();
        }
        let expected = u.items.len() as u16;
        if seq < expected {
            // A duplicate of an item we already have (our request was repeated): ignore.
            return Vec::new();
        }
        if seq > expected {
            // Out of order: ask again for the one we need.
            u.last_request_s = now_s;
            let t = u.mission_type;
            return vec![self.request(sender, t, expected)];
        }
        let t = u.mission_type;
        let mut item = match item.and_then(|it| check_item(&it).map(|()| it)) {
            Ok(it) => it,
            Err(result) => {
                // Refused: the transfer ends and the previous plan stays.
                self.upload = None;
                return vec![self.ack(sender, t, result)];
            }
        };
        item.target_system = 0;
        item.target_component = 0;
        item.mission_type = t;
        u.items.push(item);
        u.last_progress_s = now_s;
        u.last_request_s = now_s;
        if u.items.len() < usize::from(u.count) {
            let next = u.items.len() as u16;
            return vec![self.request(sender, t, next)];
        }
        let u = self.upload.take().expect("upload in progress");
        let i = slot(t).expect("upload of a concrete type");
        let last_seq = u.count - 1;
        self.replace_plan(i, u.items);
        self.completed = Some(Completed {
            partner: sender,
            mission_type: t,
            last_seq,
        });
        vec![self.ack(sender, t, MavMissionResult::MAV_MISSION_ACCEPTED)]
    }

    /// An item the caller could not decode (its command or frame unknown to the dialect), refused
    /// with `result`: when it is the item the upload waits for, the transfer ends with that
    /// result at once (the previous plan stays) instead of stalling until the time-out.
    pub fn on_refused_item(
        &mut self,
        sender: Sender,
        seq: u16,
        mission_type: u8,
        result: MavMissionResult,
        _now_s: f64,
    ) -> Vec<DialectMessage> {
        let t: MavMissionType = num_traits::FromPrimitive::from_u8(mission_type)
            .unwrap_or(MavMissionType::MAV_MISSION_TYPE_MISSION);
        let Some(u) = &self.upload else {
            return Vec::new();
        };
        if u.partner != sender || u.mission_type != t || usize::from(seq) != u.items.len() {
            return Vec::new();
        }
        self.upload = None;
        vec![self.ack(sender, t, result)]
    }

    fn on_download_request(
        &mut self,
        sender: Sender,
        seq: u16,
        mission_type: MavMissionType,
        int: bool,
    ) -> Vec<DialectMessage> {
        let Some(i) = slot(mission_type) else {
            return vec![self.ack(
                sender,
                mission_type,
                MavMissionResult::MAV_MISSION_UNSUPPORTED,
            )];
        };
        let Some(stored) = self.plans[i].items.get(usize::from(seq)) else {
            return vec![self.ack(
                sender,
                mission_type,
                MavMissionResult::MAV_MISSION_INVALID_SEQUENCE,
            )];
        };
        let mut item = match &self.home_item {
            Some(home) if i == 0 && seq == 0 => home.clone(),
            _ => stored.clone(),
        };
        item.seq = seq;
        item.target_system = sender.sysid;
        item.target_component = sender.compid;
        item.mission_type = mission_type;
        item.current = u8::from(i == 0 && seq == self.current_seq);
        let msg = if int {
            MavMessage::MISSION_ITEM_INT(item)
        } else {
            MavMessage::MISSION_ITEM(item_to_float(&item))
        };
        vec![msg.into()]
    }

    fn on_clear(&mut self, sender: Sender, mission_type: MavMissionType) -> Vec<DialectMessage> {
        let slots: Vec<usize> = match slot(mission_type) {
            Some(i) => vec![i],
            None => vec![0, 1, 2],
        };
        if let Some(u) = &self.upload
            && slots.contains(&slot(u.mission_type).expect("concrete"))
        {
            self.upload = None;
        }
        for i in slots {
            self.replace_plan(i, Vec::new());
        }
        self.completed = None;
        vec![self.ack(sender, mission_type, MavMissionResult::MAV_MISSION_ACCEPTED)]
    }

    /// Re-requests overdue items and abandons stalled uploads; returns the messages to send.
    pub fn on_tick(&mut self, now_s: f64) -> Vec<DialectMessage> {
        let Some(u) = &mut self.upload else {
            return Vec::new();
        };
        let (partner, t) = (u.partner, u.mission_type);
        if now_s - u.last_progress_s >= self.config.give_up_s {
            self.upload = None;
            return vec![self.ack(
                partner,
                t,
                MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
            )];
        }
        if now_s - u.last_request_s >= self.config.retry_interval_s {
            u.last_request_s = now_s;
            let next = u.items.len() as u16;
            return vec![self.request(partner, t, next)];
        }
        Vec::new()
    }
}

/// Settings of a [`MissionUploader`] (defaults as MAVSDK's mission transfer client).
#[derive(Clone, Debug, PartialEq)]
pub struct UploaderConfig {
    /// Our own ids (a ground station: 255/190; a companion: 1/191).
    pub own: Sender,
    /// The vehicle's ids (compid 0 accepts answers from any component of that system).
    pub target: Sender,
    /// Re-send the last message after this long without an answer (s).
    pub timeout_s: f64,
    /// How many times to re-send before giving up.
    pub retries: u32,
}

impl Default for UploaderConfig {
    fn default() -> Self {
        Self {
            own: Sender::new(255, 190),
            target: Sender::new(1, 1),
            timeout_s: 1.5,
            retries: 5,
        }
    }
}

/// Where an upload stands.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Step {
    /// Not started.
    Idle,
    /// MISSION_COUNT sent, waiting for the first request (or the ACK of an empty plan).
    AwaitingFirstRequest,
    /// Items being sent; `last_sent` is the seq of the last item sent (the ACK is expected once
    /// it is the final item).
    SendingItems {
        /// Seq of the last item sent.
        last_sent: u16,
    },
    /// Finished with a result.
    Finished(UploadResult),
}

/// How the vehicle broke the protocol.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ProtocolViolation {
    /// It requested an item that does not exist.
    RequestOutOfRange {
        /// Requested seq.
        seq: u16,
        /// Items in the upload.
        count: u16,
    },
    /// It accepted the plan before receiving every item.
    AcceptedEarly {
        /// Distinct items sent so far (a vehicle that skipped a seq has not received it).
        items_sent: u16,
        /// Items in the upload.
        count: u16,
    },
}

/// Every way an upload (or a download, [`MissionDownloader`]) can end.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum UploadResult {
    /// The vehicle accepted the whole plan (MAV_MISSION_ACCEPTED after the last item), or a
    /// download received every item.
    Success,
    /// No answer after all retries.
    Timeout,
    /// Cancelled by us ([`MissionUploader::cancel`]).
    Cancelled,
    /// The vehicle cancelled (MAV_MISSION_OPERATION_CANCELLED, e.g. its own timeout).
    CancelledByVehicle,
    /// MAV_MISSION_ERROR.
    VehicleError,
    /// MAV_MISSION_UNSUPPORTED_FRAME: an item's frame is not accepted (e.g. a local frame).
    UnsupportedFrame,
    /// MAV_MISSION_UNSUPPORTED: the command or mission type is not supported.
    Unsupported,
    /// MAV_MISSION_NO_SPACE: too many items for the vehicle.
    NoSpace,
    /// MAV_MISSION_INVALID: an item is invalid.
    Invalid,
    /// MAV_MISSION_INVALID_PARAM1..7: parameter `n` (1-7; 5 = x, 6 = y, 7 = z) is invalid.
    InvalidParam(u8),
    /// MAV_MISSION_INVALID_SEQUENCE: the vehicle got an item out of sequence.
    InvalidSequence,
    /// MAV_MISSION_DENIED: the vehicle refuses uploads now (e.g. another one is in progress).
    Denied,
    /// The vehicle broke the protocol.
    ProtocolError(ProtocolViolation),
}

impl UploadResult {
    fn from_ack(r: MavMissionResult) -> Self {
        use MavMissionResult as R;
        match r {
            R::MAV_MISSION_ACCEPTED => Self::Success,
            R::MAV_MISSION_ERROR => Self::VehicleError,
            R::MAV_MISSION_UNSUPPORTED_FRAME => Self::UnsupportedFrame,
            R::MAV_MISSION_UNSUPPORTED => Self::Unsupported,
            R::MAV_MISSION_NO_SPACE => Self::NoSpace,
            R::MAV_MISSION_INVALID => Self::Invalid,
            R::MAV_MISSION_INVALID_PARAM1 => Self::InvalidParam(1),
            R::MAV_MISSION_INVALID_PARAM2 => Self::InvalidParam(2),
            R::MAV_MISSION_INVALID_PARAM3 => Self::InvalidParam(3),
            R::MAV_MISSION_INVALID_PARAM4 => Self::InvalidParam(4),
            R::MAV_MISSION_INVALID_PARAM5_X => Self::InvalidParam(5),
            R::MAV_MISSION_INVALID_PARAM6_Y => Self::InvalidParam(6),
            R::MAV_MISSION_INVALID_PARAM7 => Self::InvalidParam(7),
            R::MAV_MISSION_INVALID_SEQUENCE => Self::InvalidSequence,
            R::MAV_MISSION_DENIED => Self::Denied,
            R::MAV_MISSION_OPERATION_CANCELLED => Self::CancelledByVehicle,
        }
    }
}

/// Ground/companion-side mission upload (MAVSDK-style: explicit steps, timeout, retries).
#[derive(Clone, Debug)]
pub struct MissionUploader {
    config: UploaderConfig,
    mission_type: MavMissionType,
    items: Vec<MISSION_ITEM_INT_DATA>,
    step: Step,
    retries_left: u32,
    last_sent_s: f64,
    last_sent: Option<DialectMessage>,
    resends: u32,
    rerequests: u32,
    /// Which items were sent at least once: an ACCEPTED counts as success only when all were.
    sent: Vec<bool>,
}

impl MissionUploader {
    /// An upload of `items` (seq, target and mission_type are filled in here) as `mission_type`.
    pub fn new(
        config: UploaderConfig,
        mission_type: MavMissionType,
        items: Vec<MISSION_ITEM_INT_DATA>,
    ) -> Result<Self, MissionError> {
        if items.len() > usize::from(u16::MAX) {
            return Err(MissionError::TooManyItems { count: items.len() });
        }
        let items: Vec<MISSION_ITEM_INT_DATA> = items
            .into_iter()
            .enumerate()
            .map(|(seq, mut item)| {
                item.seq = seq as u16;
                item.target_system = config.target.sysid;
                item.target_component = config.target.compid;
                item.mission_type = mission_type;
                item
            })
            .collect();
        let retries_left = config.retries;
        let items_len = items.len();
        Ok(Self {
            config,
            mission_type,
            items,
            step: Step::Idle,
            retries_left,
            last_sent_s: 0.0,
            last_sent: None,
            resends: 0,
            rerequests: 0,
            sent: vec![false; items_len],
        })
    }

    /// Where the upload stands.
    pub fn step(&self) -> &Step {
        &self.step
    }

    /// The result once finished.
    pub fn result(&self) -> Option<&UploadResult> {
        match &self.step {
            Step::Finished(r) => Some(r),
            _ => None,
        }
    }

    /// How many messages were re-sent after a timeout.
    pub fn resends(&self) -> u32 {
        self.resends
    }

    /// How many items were sent again because the vehicle asked for one already sent (its
    /// re-request after a loss, or a duplicated request).
    pub fn rerequests(&self) -> u32 {
        self.rerequests
    }

    fn count(&self) -> u16 {
        self.items.len() as u16
    }

    fn send(&mut self, msg: DialectMessage, now_s: f64) -> Vec<DialectMessage> {
        self.last_sent = Some(msg.clone());
        self.last_sent_s = now_s;
        vec![msg]
    }

    fn finish(&mut self, result: UploadResult) {
        self.step = Step::Finished(result);
        self.last_sent = None;
    }

    fn cancel_ack(&self) -> DialectMessage {
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: self.config.target.sysid,
            target_component: self.config.target.compid,
            mavtype: MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
            mission_type: self.mission_type,
            opaque_id: 0,
        })
        .into()
    }

    /// Starts the upload: returns the MISSION_COUNT to send.
    pub fn start(&mut self, now_s: f64) -> Vec<DialectMessage> {
        if self.step != Step::Idle {
            return Vec::new();
        }
        self.step = Step::AwaitingFirstRequest;
        self.retries_left = self.config.retries;
        let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: self.count(),
            target_system: self.config.target.sysid,
            target_component: self.config.target.compid,
            mission_type: self.mission_type,
            opaque_id: 0,
        });
        self.send(count.into(), now_s)
    }

    /// Abandons the upload; returns the MISSION_ACK telling the vehicle.
    pub fn cancel(&mut self) -> Vec<DialectMessage> {
        match self.step {
            Step::AwaitingFirstRequest | Step::SendingItems { .. } => {
                self.finish(UploadResult::Cancelled);
                vec![self.cancel_ack()]
            }
            Step::Idle => {
                self.finish(UploadResult::Cancelled);
                Vec::new()
            }
            Step::Finished(_) => Vec::new(),
        }
    }

    fn is_target(&self, sender: Sender) -> bool {
        sender.sysid == self.config.target.sysid
            && (self.config.target.compid == 0 || sender.compid == self.config.target.compid)
    }

    fn for_us(&self, target_system: u8, target_component: u8) -> bool {
        (target_system == self.config.own.sysid || target_system == 0)
            && (target_component == self.config.own.compid || target_component == 0)
    }

    /// Handles one received message; returns what to send.
    pub fn on_message(
        &mut self,
        sender: Sender,
        msg: &DialectMessage,
        now_s: f64,
    ) -> Vec<DialectMessage> {
        if !matches!(
            self.step,
            Step::AwaitingFirstRequest | Step::SendingItems { .. }
        ) || !self.is_target(sender)
        {
            return Vec::new();
        }
        let Some(msg) = msg.as_standard() else {
            return Vec::new();
        };
        let (seq, t) = match msg {
            // Both request kinds are answered with MISSION_ITEM_INT (ArduPilot asks with #40).
            MavMessage::MISSION_REQUEST_INT(m)
                if self.for_us(m.target_system, m.target_component) =>
            {
                (m.seq, m.mission_type)
            }
            MavMessage::MISSION_REQUEST(m) if self.for_us(m.target_system, m.target_component) => {
                (m.seq, m.mission_type)
            }
            MavMessage::MISSION_ACK(m)
                if self.for_us(m.target_system, m.target_component)
                    && m.mission_type == self.mission_type =>
            {
                return self.on_ack(m.mavtype);
            }
            _ => return Vec::new(),
        };
        if t != self.mission_type {
            return Vec::new();
        }
        if seq >= self.count() {
            let count = self.count();
            self.finish(UploadResult::ProtocolError(
                ProtocolViolation::RequestOutOfRange { seq, count },
            ));
            return vec![self.cancel_ack()];
        }
        if let Step::SendingItems { last_sent } = self.step
            && seq <= last_sent
        {
            self.rerequests += 1;
        }
        // A request (new or repeated) is progress: the retry budget starts over.
        self.retries_left = self.config.retries;
        self.step = Step::SendingItems { last_sent: seq };
        self.sent[usize::from(seq)] = true;
        let item = MavMessage::MISSION_ITEM_INT(self.items[usize::from(seq)].clone());
        self.send(item.into(), now_s)
    }

    fn on_ack(&mut self, result: MavMissionResult) -> Vec<DialectMessage> {
        if result == MavMissionResult::MAV_MISSION_ACCEPTED {
            // Counted per item, not from the last seq: a vehicle that asked for 0 and 2 and
            // then accepts has not received item 1 (found by fuzzing, see tests/fuzz_corpus.rs).
            let items_sent = self.sent.iter().filter(|s| **s).count() as u16;
            if items_sent == self.count() {
                self.finish(UploadResult::Success);
            } else {
                let count = self.count();
                self.finish(UploadResult::ProtocolError(
                    ProtocolViolation::AcceptedEarly { items_sent, count },
                ));
            }
        } else {
            self.finish(UploadResult::from_ack(result));
        }
        Vec::new()
    }

    /// Re-sends the last message after a timeout, or gives up; returns what to send.
    pub fn on_tick(&mut self, now_s: f64) -> Vec<DialectMessage> {
        if !matches!(
            self.step,
            Step::AwaitingFirstRequest | Step::SendingItems { .. }
        ) {
            return Vec::new();
        }
        if now_s - self.last_sent_s < self.config.timeout_s {
            return Vec::new();
        }
        if self.retries_left == 0 {
            self.finish(UploadResult::Timeout);
            return Vec::new();
        }
        self.retries_left -= 1;
        self.resends += 1;
        match self.last_sent.clone() {
            Some(msg) => self.send(msg, now_s),
            None => Vec::new(),
        }
    }
}

/// Where a download stands.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum DownloadStep {
    /// Not started.
    Idle,
    /// MISSION_REQUEST_LIST sent, waiting for MISSION_COUNT.
    AwaitingCount,
    /// Item `next` requested.
    RequestingItems {
        /// Seq of the item requested.
        next: u16,
        /// Items the vehicle announced.
        count: u16,
    },
    /// Finished with a result.
    Finished(UploadResult),
}

/// Ground/companion-side mission download (REQUEST_LIST → COUNT → REQUEST_INT/ITEM_INT per
/// item → ACK), with the same timeout and retries as the uploader.
#[derive(Clone, Debug)]
pub struct MissionDownloader {
    config: UploaderConfig,
    mission_type: MavMissionType,
    step: DownloadStep,
    items: Vec<MISSION_ITEM_INT_DATA>,
    opaque_id: u32,
    retries_left: u32,
    last_sent_s: f64,
    last_sent: Option<DialectMessage>,
}

impl MissionDownloader {
    /// A download of the vehicle's `mission_type` plan.
    pub fn new(config: UploaderConfig, mission_type: MavMissionType) -> Self {
        let retries_left = config.retries;
        Self {
            config,
            mission_type,
            step: DownloadStep::Idle,
            items: Vec::new(),
            opaque_id: 0,
            retries_left,
            last_sent_s: 0.0,
            last_sent: None,
        }
    }

    /// Where the download stands.
    pub fn step(&self) -> &DownloadStep {
        &self.step
    }

    /// The result once finished.
    pub fn result(&self) -> Option<&UploadResult> {
        match &self.step {
            DownloadStep::Finished(r) => Some(r),
            _ => None,
        }
    }

    /// The items received (all of them once the result is `Success`).
    pub fn items(&self) -> &[MISSION_ITEM_INT_DATA] {
        &self.items
    }

    /// The plan's opaque id as the vehicle announced it in MISSION_COUNT (0 = none).
    pub fn opaque_id(&self) -> u32 {
        self.opaque_id
    }

    fn send(&mut self, msg: DialectMessage, now_s: f64) -> Vec<DialectMessage> {
        self.last_sent = Some(msg.clone());
        self.last_sent_s = now_s;
        self.retries_left = self.config.retries;
        vec![msg]
    }

    fn ack(&self, result: MavMissionResult) -> DialectMessage {
        MavMessage::MISSION_ACK(MISSION_ACK_DATA {
            target_system: self.config.target.sysid,
            target_component: self.config.target.compid,
            mavtype: result,
            mission_type: self.mission_type,
            opaque_id: self.opaque_id,
        })
        .into()
    }

    fn request(&self, seq: u16) -> DialectMessage {
        MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: self.config.target.sysid,
            target_component: self.config.target.compid,
            mission_type: self.mission_type,
        })
        .into()
    }

    fn finish(&mut self, result: UploadResult) {
        self.step = DownloadStep::Finished(result);
        self.last_sent = None;
    }

    /// Starts the download: returns the MISSION_REQUEST_LIST to send.
    pub fn start(&mut self, now_s: f64) -> Vec<DialectMessage> {
        if self.step != DownloadStep::Idle {
            return Vec::new();
        }
        self.step = DownloadStep::AwaitingCount;
        let list = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
            target_system: self.config.target.sysid,
            target_component: self.config.target.compid,
            mission_type: self.mission_type,
        });
        self.send(list.into(), now_s)
    }

    /// Abandons the download; returns the MISSION_ACK telling the vehicle.
    pub fn cancel(&mut self) -> Vec<DialectMessage> {
        let was_running = matches!(
            self.step,
            DownloadStep::AwaitingCount | DownloadStep::RequestingItems { .. }
        );
        if matches!(self.step, DownloadStep::Finished(_)) {
            return Vec::new();
        }
        self.finish(UploadResult::Cancelled);
        if was_running {
            vec![self.ack(MavMissionResult::MAV_MISSION_OPERATION_CANCELLED)]
        } else {
            Vec::new()
        }
    }

    fn for_us(&self, target_system: u8, target_component: u8) -> bool {
        (target_system == self.config.own.sysid || target_system == 0)
            && (target_component == self.config.own.compid || target_component == 0)
    }

    /// Handles one received message; returns what to send.
    pub fn on_message(
        &mut self,
        sender: Sender,
        msg: &DialectMessage,
        now_s: f64,
    ) -> Vec<DialectMessage> {
        let running = matches!(
            self.step,
            DownloadStep::AwaitingCount | DownloadStep::RequestingItems { .. }
        );
        let from_target = sender.sysid == self.config.target.sysid
            && (self.config.target.compid == 0 || sender.compid == self.config.target.compid);
        let Some(msg) = msg.as_standard() else {
            return Vec::new();
        };
        if !running || !from_target {
            return Vec::new();
        }
        let item = match msg {
            MavMessage::MISSION_COUNT(m)
                if self.for_us(m.target_system, m.target_component)
                    && m.mission_type == self.mission_type
                    && self.step == DownloadStep::AwaitingCount =>
            {
                self.opaque_id = m.opaque_id;
                if m.count == 0 {
                    self.finish(UploadResult::Success);
                    return vec![self.ack(MavMissionResult::MAV_MISSION_ACCEPTED)];
                }
                self.step = DownloadStep::RequestingItems {
                    next: 0,
                    count: m.count,
                };
                let req = self.request(0);
                return self.send(req, now_s);
            }
            MavMessage::MISSION_ITEM_INT(m) if self.for_us(m.target_system, m.target_component) => {
                Ok(m.clone())
            }
            MavMessage::MISSION_ITEM(m) if self.for_us(m.target_system, m.target_component) => {
                item_from_float(m)
            }
            MavMessage::MISSION_ACK(m)
                if self.for_us(m.target_system, m.target_component)
                    && m.mission_type == self.mission_type
                    && m.mavtype != MavMissionResult::MAV_MISSION_ACCEPTED =>
            {
                self.finish(UploadResult::from_ack(m.mavtype));
                return Vec::new();
            }
            _ => return Vec::new(),
        };
        let DownloadStep::RequestingItems { next, count } = self.step else {
            return Vec::new();
        };
        let Ok(mut item) = item else {
            // A float item we cannot convert: ask again.
            let req = self.request(next);
            return self.send(req, now_s);
        };
        if item.seq != next || item.mission_type != self.mission_type {
            // Stale duplicate or another plan type: the retry timer handles losses.
            return Vec::new();
        }
        item.target_system = 0;
        item.target_component = 0;
        self.items.push(item);
        if next + 1 == count {
            self.finish(UploadResult::Success);
            return vec![self.ack(MavMissionResult::MAV_MISSION_ACCEPTED)];
        }
        self.step = DownloadStep::RequestingItems {
            next: next + 1,
            count,
        };
        let req = self.request(next + 1);
        self.send(req, now_s)
    }

    /// Re-sends the last request after a timeout, or gives up; returns what to send.
    pub fn on_tick(&mut self, now_s: f64) -> Vec<DialectMessage> {
        if !matches!(
            self.step,
            DownloadStep::AwaitingCount | DownloadStep::RequestingItems { .. }
        ) || now_s - self.last_sent_s < self.config.timeout_s
        {
            return Vec::new();
        }
        if self.retries_left == 0 {
            self.finish(UploadResult::Timeout);
            return Vec::new();
        }
        let left = self.retries_left - 1;
        let out = match self.last_sent.clone() {
            Some(msg) => self.send(msg, now_s),
            None => Vec::new(),
        };
        self.retries_left = left;
        out
    }
}

#[cfg(test)]
#[path = "mission_tests.rs"]
mod tests;

//! Vehicle-side mission server for mission, fence and rally plans: takes uploads (requesting
//! items one by one, re-requesting and giving up through the shared [`Transfer`]), answers
//! downloads, clears, sets the current item and describes the mission in MISSION_CURRENT.

use super::items::{TYPES, check_item, item_from_float, item_to_float, plan_id, slot};
use super::transfer::{RetryPolicy, Tick, Transfer};
use super::{MissionError, Sender};
use crate::dialect::{
    DialectMessage, MISSION_ACK_DATA, MISSION_COUNT_DATA, MISSION_CURRENT_DATA,
    MISSION_ITEM_INT_DATA, MISSION_REQUEST_DATA, MISSION_REQUEST_INT_DATA, MavMessage,
    MavMissionResult, MavMissionType, MissionState,
};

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

impl MissionServerConfig {
    /// The server's side of the retry rule: re-request at every interval, as often as needed,
    /// until `give_up_s` has passed without progress (ArduPilot's behaviour).
    pub fn retry_policy(&self) -> RetryPolicy {
        RetryPolicy {
            timeout_s: self.retry_interval_s,
            retries: u32::MAX,
            give_up_s: self.give_up_s,
        }
    }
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
    /// The request for the next item: re-requested every `retry_interval_s`, abandoned
    /// `give_up_s` after the last item arrived.
    transfer: Transfer,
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
        Sender::new(self.config.sysid, self.config.compid)
            .is_addressed_by(target_system, target_component)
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
        request(self.config.ardupilot_exact, to, t, seq)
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
        let mut transfer = Transfer::new(self.config.retry_policy());
        let out = transfer.send(self.request(sender, m.mission_type, 0), now_s);
        self.upload = Some(Upload {
            partner: sender,
            mission_type: m.mission_type,
            count: m.count,
            items: Vec::with_capacity(usize::from(m.count)),
            transfer,
        });
        out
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
            // Out of order: ask again for the one we need (the pending request).
            return u.transfer.ask_again(now_s).unwrap_or_default();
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
        if u.items.len() < usize::from(u.count) {
            let next = u.items.len() as u16;
            let req = request(self.config.ardupilot_exact, sender, t, next);
            return u.transfer.send(req, now_s);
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
        match u.transfer.on_tick(now_s) {
            Tick::Wait => Vec::new(),
            Tick::Resend(req) => vec![*req],
            Tick::GiveUp => {
                self.upload = None;
                vec![self.ack(
                    partner,
                    t,
                    MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                )]
            }
        }
    }
}

/// MISSION_REQUEST_INT for item `seq`, or the legacy MISSION_REQUEST ArduPilot always sends.
fn request(ardupilot_exact: bool, to: Sender, t: MavMissionType, seq: u16) -> DialectMessage {
    if ardupilot_exact {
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

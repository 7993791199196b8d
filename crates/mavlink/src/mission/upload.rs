//! Ground/companion-side mission upload: MISSION_COUNT → answer each MISSION_REQUEST_INT (or the
//! legacy MISSION_REQUEST, which ArduPilot always sends) with its MISSION_ITEM_INT → MISSION_ACK.
//! Timeouts and retries are the shared [`Transfer`]'s.

use super::transfer::{
    ProtocolViolation, RetryPolicy, Tick, Transfer, TransferConfig, TransferResult,
};
use super::{MissionError, Sender};
use crate::dialect::{
    DialectMessage, MISSION_ACK_DATA, MISSION_COUNT_DATA, MISSION_ITEM_INT_DATA, MavMessage,
    MavMissionResult, MavMissionType,
};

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
    Finished(TransferResult),
}

/// Ground/companion-side mission upload (MAVSDK-style: explicit steps, timeout, retries).
#[derive(Clone, Debug)]
pub struct MissionUploader {
    config: TransferConfig,
    mission_type: MavMissionType,
    items: Vec<MISSION_ITEM_INT_DATA>,
    step: Step,
    transfer: Transfer,
    /// Highest seq requested so far: a request above it is progress, one at or below a repeat.
    highest_requested: Option<u16>,
    /// Which items were sent at least once: an ACCEPTED counts as success only when all were.
    sent: Vec<bool>,
}

impl MissionUploader {
    /// An upload of `items` (seq, target and mission_type are filled in here) as `mission_type`.
    pub fn new(
        config: TransferConfig,
        mission_type: MavMissionType,
        items: Vec<MISSION_ITEM_INT_DATA>,
    ) -> Result<Self, MissionError> {
        TransferConfig::check_count(items.len())?;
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
        let sent = vec![false; items.len()];
        Ok(Self {
            transfer: Transfer::new(RetryPolicy::from(&config)),
            config,
            mission_type,
            items,
            step: Step::Idle,
            highest_requested: None,
            sent,
        })
    }

    /// Where the upload stands.
    pub fn step(&self) -> &Step {
        &self.step
    }

    /// The result once finished.
    pub fn result(&self) -> Option<&TransferResult> {
        match &self.step {
            Step::Finished(r) => Some(r),
            _ => None,
        }
    }

    /// The resend/timeout machine (deadline, retries left).
    pub fn transfer(&self) -> &Transfer {
        &self.transfer
    }

    /// How many messages were re-sent after a timeout.
    pub fn resends(&self) -> u32 {
        self.transfer.resends()
    }

    /// How many items were sent again because the vehicle asked for one already sent (its
    /// re-request after a loss, or a duplicated request).
    pub fn rerequests(&self) -> u32 {
        self.transfer.rerequests()
    }

    fn count(&self) -> u16 {
        self.items.len() as u16
    }

    fn running(&self) -> bool {
        matches!(
            self.step,
            Step::AwaitingFirstRequest | Step::SendingItems { .. }
        )
    }

    fn finish(&mut self, result: TransferResult) {
        self.step = Step::Finished(result);
        self.transfer.finish();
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
        let count = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
            count: self.count(),
            target_system: self.config.target.sysid,
            target_component: self.config.target.compid,
            mission_type: self.mission_type,
            opaque_id: 0,
        });
        self.transfer.send(count.into(), now_s)
    }

    /// Abandons the upload; returns the MISSION_ACK telling the vehicle.
    pub fn cancel(&mut self) -> Vec<DialectMessage> {
        match self.step {
            Step::AwaitingFirstRequest | Step::SendingItems { .. } => {
                self.finish(TransferResult::Cancelled);
                vec![self.cancel_ack()]
            }
            Step::Idle => {
                self.finish(TransferResult::Cancelled);
                Vec::new()
            }
            Step::Finished(_) => Vec::new(),
        }
    }

    /// Handles one received message; returns what to send.
    pub fn on_message(
        &mut self,
        sender: Sender,
        msg: &DialectMessage,
        now_s: f64,
    ) -> Vec<DialectMessage> {
        if !self.running() || !self.config.is_target(sender) {
            return Vec::new();
        }
        let Some(msg) = msg.as_standard() else {
            return Vec::new();
        };
        let (seq, t) = match msg {
            // Both request kinds are answered with MISSION_ITEM_INT (ArduPilot asks with #40).
            MavMessage::MISSION_REQUEST_INT(m)
                if self.config.for_us(m.target_system, m.target_component) =>
            {
                (m.seq, m.mission_type)
            }
            MavMessage::MISSION_REQUEST(m)
                if self.config.for_us(m.target_system, m.target_component) =>
            {
                (m.seq, m.mission_type)
            }
            MavMessage::MISSION_ACK(m)
                if self.config.for_us(m.target_system, m.target_component)
                    && m.mission_type == self.mission_type =>
            {
                self.on_ack(m.mavtype);
                return Vec::new();
            }
            _ => return Vec::new(),
        };
        if t != self.mission_type {
            return Vec::new();
        }
        if seq >= self.count() {
            let count = self.count();
            self.finish(TransferResult::ProtocolError(
                ProtocolViolation::RequestOutOfRange { seq, count },
            ));
            return vec![self.cancel_ack()];
        }
        let item: DialectMessage =
            MavMessage::MISSION_ITEM_INT(self.items[usize::from(seq)].clone()).into();
        self.step = Step::SendingItems { last_sent: seq };
        self.sent[usize::from(seq)] = true;
        if self.highest_requested.is_some_and(|h| seq <= h) {
            // The vehicle asks again (ours was lost, or its request was duplicated): answer,
            // without counting it as progress (see the retry rule in `transfer`).
            return self.transfer.answer_again(item, now_s);
        }
        self.highest_requested = Some(seq);
        self.transfer.send(item, now_s)
    }

    fn on_ack(&mut self, result: MavMissionResult) {
        if result != MavMissionResult::MAV_MISSION_ACCEPTED {
            self.finish(TransferResult::from_ack(result));
            return;
        }
        // Counted per item, not from the last seq: a vehicle that asked for 0 and 2 and then
        // accepts has not received item 1 (found by fuzzing, see tests/fuzz_corpus.rs).
        let items_sent = self.sent.iter().filter(|s| **s).count() as u16;
        let count = self.count();
        self.finish(if items_sent == count {
            TransferResult::Success
        } else {
            TransferResult::ProtocolError(ProtocolViolation::AcceptedEarly { items_sent, count })
        });
    }

    /// Re-sends the last message after a timeout, or gives up; returns what to send.
    pub fn on_tick(&mut self, now_s: f64) -> Vec<DialectMessage> {
        if !self.running() {
            return Vec::new();
        }
        match self.transfer.on_tick(now_s) {
            Tick::Wait => Vec::new(),
            Tick::Resend(m) => vec![*m],
            Tick::GiveUp => {
                self.finish(TransferResult::Timeout);
                Vec::new()
            }
        }
    }
}

//! Ground/companion-side mission download: MISSION_REQUEST_LIST → MISSION_COUNT →
//! MISSION_REQUEST_INT per item → MISSION_ITEM_INT (or the legacy MISSION_ITEM) → our
//! MISSION_ACK. Timeouts and retries are the shared [`Transfer`]'s, as for the upload.

use super::Sender;
use super::items::item_from_float;
use super::transfer::{RetryPolicy, Tick, Transfer, TransferConfig, TransferResult};
use crate::dialect::{
    DialectMessage, MISSION_ACK_DATA, MISSION_ITEM_INT_DATA, MISSION_REQUEST_INT_DATA,
    MISSION_REQUEST_LIST_DATA, MavMessage, MavMissionResult, MavMissionType,
};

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
    Finished(TransferResult),
}

/// Ground/companion-side mission download, with the same timeout and retries as the uploader.
#[derive(Clone, Debug)]
pub struct MissionDownloader {
    config: TransferConfig,
    mission_type: MavMissionType,
    step: DownloadStep,
    items: Vec<MISSION_ITEM_INT_DATA>,
    opaque_id: u32,
    transfer: Transfer,
}

impl MissionDownloader {
    /// A download of the vehicle's `mission_type` plan.
    pub fn new(config: TransferConfig, mission_type: MavMissionType) -> Self {
        Self {
            transfer: Transfer::new(RetryPolicy::from(&config)),
            config,
            mission_type,
            step: DownloadStep::Idle,
            items: Vec::new(),
            opaque_id: 0,
        }
    }

    /// Where the download stands.
    pub fn step(&self) -> &DownloadStep {
        &self.step
    }

    /// The result once finished.
    pub fn result(&self) -> Option<&TransferResult> {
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

    /// The resend/timeout machine (deadline, retries left).
    pub fn transfer(&self) -> &Transfer {
        &self.transfer
    }

    /// How many requests were re-sent of our own accord (timeout, or an out-of-sequence item).
    pub fn resends(&self) -> u32 {
        self.transfer.resends()
    }

    /// Always 0: in a download the vehicle never asks us for anything again (kept so both
    /// directions report the same counters).
    pub fn rerequests(&self) -> u32 {
        self.transfer.rerequests()
    }

    fn running(&self) -> bool {
        matches!(
            self.step,
            DownloadStep::AwaitingCount | DownloadStep::RequestingItems { .. }
        )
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

    fn finish(&mut self, result: TransferResult) {
        self.step = DownloadStep::Finished(result);
        self.transfer.finish();
    }

    /// Finishes with every item received: our ACCEPTED ends the exchange.
    fn succeed(&mut self) -> Vec<DialectMessage> {
        self.finish(TransferResult::Success);
        vec![self.ack(MavMissionResult::MAV_MISSION_ACCEPTED)]
    }

    /// Re-asks for the pending request now, spending a retry; gives up when none is left.
    fn ask_again(&mut self, now_s: f64) -> Vec<DialectMessage> {
        match self.transfer.ask_again(now_s) {
            Some(out) => out,
            None => {
                self.finish(TransferResult::Timeout);
                Vec::new()
            }
        }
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
        self.transfer.send(list.into(), now_s)
    }

    /// Abandons the download; returns the MISSION_ACK telling the vehicle.
    pub fn cancel(&mut self) -> Vec<DialectMessage> {
        let was_running = self.running();
        if matches!(self.step, DownloadStep::Finished(_)) {
            return Vec::new();
        }
        self.finish(TransferResult::Cancelled);
        if was_running {
            vec![self.ack(MavMissionResult::MAV_MISSION_OPERATION_CANCELLED)]
        } else {
            Vec::new()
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
        let (seq, t, item) = match msg {
            MavMessage::MISSION_COUNT(m)
                if self.config.for_us(m.target_system, m.target_component)
                    && m.mission_type == self.mission_type =>
            {
                // A second COUNT (our REQUEST_LIST was resent and both were answered) is a
                // duplicate: dropped.
                if self.step != DownloadStep::AwaitingCount {
                    return Vec::new();
                }
                self.opaque_id = m.opaque_id;
                if m.count == 0 {
                    return self.succeed();
                }
                self.step = DownloadStep::RequestingItems {
                    next: 0,
                    count: m.count,
                };
                let req = self.request(0);
                return self.transfer.send(req, now_s);
            }
            MavMessage::MISSION_ITEM_INT(m)
                if self.config.for_us(m.target_system, m.target_component) =>
            {
                (m.seq, m.mission_type, Ok(m.clone()))
            }
            MavMessage::MISSION_ITEM(m)
                if self.config.for_us(m.target_system, m.target_component) =>
            {
                (m.seq, m.mission_type, item_from_float(m))
            }
            MavMessage::MISSION_ACK(m)
                if self.config.for_us(m.target_system, m.target_component)
                    && m.mission_type == self.mission_type
                    && m.mavtype != MavMissionResult::MAV_MISSION_ACCEPTED =>
            {
                self.finish(TransferResult::from_ack(m.mavtype));
                return Vec::new();
            }
            _ => return Vec::new(),
        };
        let DownloadStep::RequestingItems { next, count } = self.step else {
            return Vec::new();
        };
        if t != self.mission_type || seq < next {
            // Another plan type's item, or a duplicate of one we hold (our request was resent
            // and both were answered): dropped, the deadline stays.
            return Vec::new();
        }
        let mut item = match item {
            Ok(item) if seq == next => item,
            // Out of sequence, or the item we need cannot be read (a float item past i32):
            // the protocol re-requests the expected item at once.
            _ => return self.ask_again(now_s),
        };
        item.target_system = 0;
        item.target_component = 0;
        self.items.push(item);
        if next + 1 == count {
            return self.succeed();
        }
        self.step = DownloadStep::RequestingItems {
            next: next + 1,
            count,
        };
        let req = self.request(next + 1);
        self.transfer.send(req, now_s)
    }

    /// Re-sends the last request after a timeout, or gives up; returns what to send.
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

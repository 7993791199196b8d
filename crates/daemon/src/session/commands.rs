//! The COMMAND_LONGs we send the vehicle: queued by purpose (one of each), one in flight at a
//! time, sent again after a time-out, given up on after the configured retries.

use std::collections::VecDeque;

use sightline_mavlink::dialect::{
    COMMAND_ACK_DATA, COMMAND_LONG_DATA, DialectMessage, MavMessage, MavResult,
};

/// Why a command was sent.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Purpose {
    /// SET_MESSAGE_INTERVAL for this message id.
    Stream(u32),
    /// REQUEST_MESSAGE for GPS_GLOBAL_ORIGIN.
    RequestOrigin,
    /// DO_SET_MODE GUIDED (before arming for the survey).
    Guided,
    /// Arm for the survey.
    Arm,
    /// DO_SET_MODE AUTO (to fly our plan).
    Auto,
    /// MISSION_START.
    MissionStart,
}

/// A command that ended: answered (`result`) or given up on (`result` is `None`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Done {
    /// Why it was sent.
    pub purpose: Purpose,
    /// Accepted.
    pub ok: bool,
    /// The vehicle's answer; `None` when none came.
    pub result: Option<MavResult>,
}

#[derive(Clone, Debug)]
struct Pending {
    cmd: COMMAND_LONG_DATA,
    purpose: Purpose,
    tries: u32,
    sent_us: Option<u64>,
}

/// The queue.
#[derive(Debug, Default)]
pub(super) struct Commands {
    queue: VecDeque<Pending>,
}

impl Commands {
    /// Queues `cmd` unless one for the same purpose waits already.
    pub(super) fn queue(&mut self, purpose: Purpose, cmd: COMMAND_LONG_DATA) {
        if self.queue.iter().any(|c| c.purpose == purpose) {
            return;
        }
        self.queue.push_back(Pending {
            cmd,
            purpose,
            tries: 0,
            sent_us: None,
        });
    }

    /// Queues `cmd` in place of any waiting for the same purpose (its parameters changed).
    pub(super) fn replace(&mut self, purpose: Purpose, cmd: COMMAND_LONG_DATA) {
        self.remove(purpose);
        self.queue(purpose, cmd);
    }

    /// Forgets the command for `purpose`.
    pub(super) fn remove(&mut self, purpose: Purpose) {
        self.queue.retain(|c| c.purpose != purpose);
    }

    /// Forgets every command (the link was lost, or a start sequence failed).
    pub(super) fn clear(&mut self) {
        self.queue.clear();
    }

    /// A COMMAND_ACK from component `comp`: ends the command in flight when it answers it.
    pub(super) fn on_ack(&mut self, comp: u8, ack: &COMMAND_ACK_DATA) -> Option<Done> {
        let head = self.queue.front()?;
        if head.sent_us.is_none()
            || head.cmd.command != ack.command
            || head.cmd.target_component != comp
            || ack.result == MavResult::MAV_RESULT_IN_PROGRESS
        {
            return None;
        }
        let head = self.queue.pop_front()?;
        Some(Done {
            purpose: head.purpose,
            ok: ack.result == MavResult::MAV_RESULT_ACCEPTED,
            result: Some(ack.result),
        })
    }

    /// Sends the head when it is due (first time, or `timeout_us` after the last try); gives it
    /// up after `retries` resends.
    pub(super) fn on_tick(
        &mut self,
        now_us: u64,
        timeout_us: u64,
        retries: u32,
        send: &mut Vec<DialectMessage>,
    ) -> Option<Done> {
        let head = self.queue.front_mut()?;
        if head.sent_us.is_some_and(|t| now_us < t + timeout_us) {
            return None;
        }
        if head.tries > retries {
            let head = self.queue.pop_front()?;
            tracing::warn!(purpose = ?head.purpose, "no COMMAND_ACK, giving up");
            return Some(Done {
                purpose: head.purpose,
                ok: false,
                result: None,
            });
        }
        head.tries += 1;
        head.sent_us = Some(now_us);
        send.push(MavMessage::COMMAND_LONG(head.cmd.clone()).into());
        None
    }
}

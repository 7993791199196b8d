//! The one resend/timeout machine of the mission protocol, as MAVSDK's mission-transfer
//! `WorkItem`s hold it: the message waiting for an answer, its deadline, the retries left for the
//! current step and the time of the last progress. The uploader, the downloader and the vehicle's
//! server each own one [`Transfer`] and call it at the same three moments; nothing else in this
//! module decides when to send again.
//!
//! # The retry rule (both directions)
//! The protocol (mavlink.io/en/services/mission.html, "Timeouts and Retries") resends a message
//! whose answer did not come before the timeout, and cancels after a number of retries;
//! out-of-sequence messages are recoverable, not errors. Here that reads:
//! - **Progress** ([`Transfer::send`]) — an answer that moves the transfer to a new step (the
//!   vehicle asks for an item not asked for before; the next item or the COUNT arrives) — starts
//!   the retry budget and the give-up clock over.
//! - **Our own resends spend one retry each**: the deadline passing ([`Transfer::on_tick`]), or
//!   re-asking at once after an out-of-sequence answer ([`Transfer::ask_again`]). With none left
//!   the transfer gives up ([`Tick::GiveUp`], [`TransferResult::Timeout`]), so a partner that
//!   keeps answering wrongly cannot hold it forever.
//! - **Answering the partner's repeat** ([`Transfer::answer_again`]) — the vehicle asks again for
//!   an item already sent, so ours was lost — is not our retry: it restarts the deadline (the
//!   partner is alive) but neither spends nor refills the budget. The requesting side owns that
//!   exchange's timeout (ArduPilot gives up after 8 s, PX4 after 5 s).
//! - **A duplicate of an answer already taken** (an item held again, a second COUNT) is dropped
//!   by the caller without calling in here: it neither spends, refills nor moves the deadline.

use super::{MissionError, Sender};
use crate::dialect::{DialectMessage, MavMissionResult};

/// When to resend and when to stop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RetryPolicy {
    /// Resend the pending message after this long without an answer (s).
    pub timeout_s: f64,
    /// Resends allowed per step (progress starts the count over).
    pub retries: u32,
    /// Give up this long after the last progress, whatever retries are left (s); infinite for
    /// none (the clients), finite on the vehicle (ArduPilot 8 s).
    pub give_up_s: f64,
}

impl From<&TransferConfig> for RetryPolicy {
    fn from(c: &TransferConfig) -> Self {
        Self {
            timeout_s: c.timeout_s,
            retries: c.retries,
            give_up_s: f64::INFINITY,
        }
    }
}

/// What [`Transfer::on_tick`] decided.
#[derive(Clone, Debug, PartialEq)]
pub enum Tick {
    /// Nothing pending, or its deadline not reached.
    Wait,
    /// The deadline passed: send this again (one retry spent). Boxed: a message is ~300 bytes.
    Resend(Box<DialectMessage>),
    /// No retries left, or no progress for `give_up_s`: the transfer has failed and holds
    /// nothing pending any more.
    GiveUp,
}

#[derive(Clone, Debug)]
struct Pending {
    msg: DialectMessage,
    /// Last time `msg` was sent; the deadline is this plus the timeout.
    sent_s: f64,
    /// Last progress, for `give_up_s`.
    progress_s: f64,
    retries_left: u32,
}

/// One message waiting for its answer, with its deadline and retries (see the module docs).
#[derive(Clone, Debug)]
pub struct Transfer {
    policy: RetryPolicy,
    pending: Option<Pending>,
    resends: u32,
    rerequests: u32,
}

impl Transfer {
    /// Nothing pending yet.
    pub fn new(policy: RetryPolicy) -> Self {
        Self {
            policy,
            pending: None,
            resends: 0,
            rerequests: 0,
        }
    }

    /// Its policy.
    pub fn policy(&self) -> &RetryPolicy {
        &self.policy
    }

    /// Progress: `msg` starts a new step; the budget and the give-up clock start over. Returns
    /// `msg` to send.
    pub fn send(&mut self, msg: DialectMessage, now_s: f64) -> Vec<DialectMessage> {
        self.pending = Some(Pending {
            msg: msg.clone(),
            sent_s: now_s,
            progress_s: now_s,
            retries_left: self.policy.retries,
        });
        vec![msg]
    }

    /// The partner asked again for something already sent: `msg` (its answer) becomes the
    /// pending message and the deadline restarts; the budget is neither spent nor refilled.
    pub fn answer_again(&mut self, msg: DialectMessage, now_s: f64) -> Vec<DialectMessage> {
        self.rerequests += 1;
        match &mut self.pending {
            Some(p) => {
                p.msg = msg.clone();
                p.sent_s = now_s;
            }
            None => {
                self.pending = Some(Pending {
                    msg: msg.clone(),
                    sent_s: now_s,
                    progress_s: now_s,
                    retries_left: self.policy.retries,
                })
            }
        }
        vec![msg]
    }

    /// Our own resend before the deadline (the partner answered out of sequence): spends one
    /// retry. `None` when none is left or nothing is pending; the caller then gives up.
    pub fn ask_again(&mut self, now_s: f64) -> Option<Vec<DialectMessage>> {
        let p = self.pending.as_mut()?;
        if p.retries_left == 0 {
            self.pending = None;
            return None;
        }
        p.retries_left -= 1;
        p.sent_s = now_s;
        self.resends += 1;
        Some(vec![p.msg.clone()])
    }

    /// Resend or give up once the deadline has passed.
    pub fn on_tick(&mut self, now_s: f64) -> Tick {
        let Some(p) = &mut self.pending else {
            return Tick::Wait;
        };
        if now_s - p.progress_s >= self.policy.give_up_s {
            self.pending = None;
            return Tick::GiveUp;
        }
        if now_s - p.sent_s < self.policy.timeout_s {
            return Tick::Wait;
        }
        if p.retries_left == 0 {
            self.pending = None;
            return Tick::GiveUp;
        }
        p.retries_left -= 1;
        p.sent_s = now_s;
        self.resends += 1;
        Tick::Resend(Box::new(p.msg.clone()))
    }

    /// The transfer ended: nothing is pending any more.
    pub fn finish(&mut self) {
        self.pending = None;
    }

    /// Whether a message waits for its answer.
    pub fn is_pending(&self) -> bool {
        self.pending.is_some()
    }

    /// When the pending message is resent (or the transfer gives up) if no answer comes (s).
    pub fn deadline_s(&self) -> Option<f64> {
        self.pending
            .as_ref()
            .map(|p| (p.sent_s + self.policy.timeout_s).min(p.progress_s + self.policy.give_up_s))
    }

    /// Resends left for the current step.
    pub fn retries_left(&self) -> Option<u32> {
        self.pending.as_ref().map(|p| p.retries_left)
    }

    /// Messages we sent again of our own accord (deadline passed, or re-asked after an
    /// out-of-sequence answer): the retries spent.
    pub fn resends(&self) -> u32 {
        self.resends
    }

    /// Messages sent again because the partner asked again.
    pub fn rerequests(&self) -> u32 {
        self.rerequests
    }
}

/// Settings of a [`MissionUploader`](super::MissionUploader) or
/// [`MissionDownloader`](super::MissionDownloader) (defaults as MAVSDK's mission transfer
/// client and the MAVLink guide: 1.5 s, 5 retries).
#[derive(Clone, Debug, PartialEq)]
pub struct TransferConfig {
    /// Our own ids (a ground station: 255/190; a companion: 1/191).
    pub own: Sender,
    /// The vehicle's ids (compid 0 accepts answers from any component of that system).
    pub target: Sender,
    /// Re-send the last message after this long without an answer (s).
    pub timeout_s: f64,
    /// How many times to re-send per step before giving up.
    pub retries: u32,
}

/// The name the uploader's settings had before the download shared them.
pub type UploaderConfig = TransferConfig;

impl Default for TransferConfig {
    fn default() -> Self {
        Self {
            own: Sender::new(255, 190),
            target: Sender::new(1, 1),
            timeout_s: 1.5,
            retries: 5,
        }
    }
}

impl TransferConfig {
    /// Whether `sender` is the vehicle we talk to.
    pub(super) fn is_target(&self, sender: Sender) -> bool {
        sender.sysid == self.target.sysid
            && (self.target.compid == 0 || sender.compid == self.target.compid)
    }

    /// Whether a message with these target fields is addressed to us.
    pub(super) fn for_us(&self, target_system: u8, target_component: u8) -> bool {
        self.own.is_addressed_by(target_system, target_component)
    }

    /// Checks that the items fit a MISSION_COUNT.
    pub(super) fn check_count(count: usize) -> Result<u16, MissionError> {
        u16::try_from(count).map_err(|_| MissionError::TooManyItems { count })
    }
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

/// Every way an upload or a download can end.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum TransferResult {
    /// The vehicle accepted the whole plan (MAV_MISSION_ACCEPTED after the last item), or a
    /// download received every item.
    Success,
    /// No answer after all retries (or the partner kept answering out of sequence).
    Timeout,
    /// Cancelled by us (`cancel`).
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

/// The name the result had before the download shared it.
pub type UploadResult = TransferResult;

impl TransferResult {
    /// The outcome a MISSION_ACK from the vehicle names.
    pub fn from_ack(r: MavMissionResult) -> Self {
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

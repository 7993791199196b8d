//! The MAVLink mission protocol as pure state machines: the ground/companion side's
//! [`MissionUploader`] and [`MissionDownloader`], and the vehicle side's [`MissionServer`].
//!
//! Every machine is driven by `on_message(sender, msg, now_s)` and `on_tick(now_s)` and returns
//! the messages to send; time is injected (seconds on any monotonic clock), nothing here does I/O
//! or reads a clock. Replies are addressed (target_system/target_component) to the partner, so
//! the caller routes them to the peer the request came from.
//!
//! # Files
//! - [`transfer`]: the one resend/timeout machine every direction uses (the pending message, its
//!   deadline, its retries, `on_tick` → resend or give up), the shared configuration and the
//!   result enum naming every outcome.
//! - [`upload`]: COUNT → answer each REQUEST(_INT) with its ITEM_INT → ACK.
//! - [`download`]: REQUEST_LIST → COUNT → REQUEST_INT per item → ITEM(_INT) → our ACK.
//! - [`server`]: the vehicle's side of both, plus clear, set-current and MISSION_CURRENT.
//! - `items`: checks and conversions of single items (float ↔ int, frames, the plan id).
//!
//! # Protocol rules, as implemented
//! Following the MAVLink mission microservice (mavlink.io/en/services/mission.html) as ArduPilot
//! and PX4 implement it: the vehicle requests items one by one and re-requests after
//! `retry_interval_s` (ArduPilot ~1 s), giving up after `give_up_s` (ArduPilot 8 s) with
//! `MAV_MISSION_OPERATION_CANCELLED`; item 0 of a mission is home; local frames are refused with
//! `MAV_MISSION_UNSUPPORTED_FRAME`; an error ACK ends a transfer and the previous plan stays
//! (uploads are atomic here). The retry rule shared by both client directions is written once,
//! in [`transfer`].

// The legacy MISSION_REQUEST/MISSION_ITEM and the *_INT frame names are deprecated in the XML but
// ArduPilot and older clients still use them, which is why this module speaks them.
#![allow(deprecated)]

pub mod download;
mod items;
pub mod server;
pub mod transfer;
pub mod upload;

pub use download::{DownloadStep, MissionDownloader};
pub use server::{MissionServer, MissionServerConfig, MissionServerEvent};
pub use transfer::{
    ProtocolViolation, RetryPolicy, Tick, Transfer, TransferConfig, TransferResult, UploadResult,
    UploaderConfig,
};
pub use upload::{MissionUploader, Step};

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

    /// Whether a message addressed to (`target_system`, `target_component`) is for us (0 is a
    /// broadcast in either field).
    pub fn is_addressed_by(&self, target_system: u8, target_component: u8) -> bool {
        (target_system == self.sysid || target_system == 0)
            && (target_component == self.compid || target_component == 0)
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

#[cfg(test)]
mod tests;

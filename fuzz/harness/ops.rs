//! The input format of the message-sequence targets, and its writer for seed inputs.
//!
//! An input is a sequence of operations, each `[sender, dt, kind, len, payload[len]]`: who sends
//! it (an index into the target's list of senders), how far the clock advances first, which
//! message (an index into the target's list of message ids; an index past it means "no
//! message, only the clock"), and the payload as MAVLink 2 carries it (shorter payloads are
//! zero-extended by the parser, as the spec's trailing-zero trimming requires). The payload is
//! parsed with the dialect exactly as a received frame is, so every field takes every value,
//! including those the dialect cannot decode.

use mavlink::{MavlinkVersion, Message};
use sightline::mav::dialect::DialectMessage;
use sightline::mav::frame::{Frame, FrameHeader, PayloadError};

/// Reads the input byte by byte; past the end everything is zero.
pub struct Reader<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    /// A reader over `data`.
    pub fn new(data: &'a [u8]) -> Self {
        Reader { data, pos: 0 }
    }

    /// Whether everything was read.
    pub fn done(&self) -> bool {
        self.pos >= self.data.len()
    }

    /// The next byte (0 past the end).
    pub fn u8(&mut self) -> u8 {
        let b = self.data.get(self.pos).copied().unwrap_or(0);
        self.pos += 1;
        b
    }

    /// Up to `n` next bytes (fewer at the end).
    pub fn bytes(&mut self, n: usize) -> &'a [u8] {
        let start = self.pos.min(self.data.len());
        let end = (start + n).min(self.data.len());
        self.pos = start + n;
        &self.data[start..end]
    }
}

/// One operation of a sequence.
pub struct Op<'a> {
    /// Index into the target's senders.
    pub sender: u8,
    /// Clock advance, see [`dt_us`].
    pub dt: u8,
    /// Index into the target's message ids.
    pub kind: u8,
    /// The payload.
    pub payload: &'a [u8],
}

/// The next operation, or None at the end of the input.
pub fn next_op<'a>(r: &mut Reader<'a>) -> Option<Op<'a>> {
    if r.done() {
        return None;
    }
    let sender = r.u8();
    let dt = r.u8();
    let kind = r.u8();
    let len = usize::from(r.u8());
    let payload = r.bytes(len);
    Some(Op {
        sender,
        dt,
        kind,
        payload,
    })
}

/// The clock advance of `dt`: 10 ms steps up to 2 s, then whole seconds up to 55 s (so time-outs
/// and give-ups are reachable in a few operations).
pub fn dt_us(dt: u8) -> u64 {
    if dt <= 200 {
        u64::from(dt) * 10_000
    } else {
        u64::from(dt - 200) * 1_000_000
    }
}

/// The payload parsed as message `msg_id`, as a receiver parses a frame's payload.
pub fn parse(msg_id: u32, payload: &[u8]) -> Result<DialectMessage, PayloadError> {
    DialectMessage::parse(MavlinkVersion::V2, msg_id, payload)
        .map_err(|e| PayloadError::from_parser(msg_id, e))
}

/// A frame as a receiver would build it from these header fields and payload (decoded or not).
pub fn frame(sysid: u8, compid: u8, seq: u8, msg_id: u32, payload: &[u8]) -> Frame {
    Frame {
        header: FrameHeader {
            version: MavlinkVersion::V2,
            seq,
            sysid,
            compid,
            msg_id,
            incompat_flags: 0,
            compat_flags: 0,
        },
        payload: payload.to_vec(),
        signature: None,
        message: parse(msg_id, payload),
    }
}

/// Appends one operation carrying `msg` (its MAVLink 2 payload, trailing zeros trimmed) to a
/// seed input; `kinds` is the target's list of message ids.
pub fn write_op(out: &mut Vec<u8>, sender: u8, dt: u8, kinds: &[u32], msg: &DialectMessage) {
    let id = msg.message_id();
    let kind = kinds
        .iter()
        .position(|k| *k == id)
        .unwrap_or_else(|| panic!("message id {id} is not in this target's list"));
    let mut buf = [0u8; 255];
    let mut n = msg.ser(MavlinkVersion::V2, &mut buf);
    while n > 1 && buf[n - 1] == 0 {
        n -= 1;
    }
    out.extend_from_slice(&[sender, dt, kind as u8, n as u8]);
    out.extend_from_slice(&buf[..n]);
}

/// Appends an operation that only advances the clock.
pub fn write_wait(out: &mut Vec<u8>, dt: u8) {
    out.extend_from_slice(&[0, dt, 255, 0]);
}

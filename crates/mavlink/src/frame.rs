//! MAVLink 1 and 2 framing without I/O: a decoder fed arbitrary byte chunks, and an encoder.
//!
//! The decoder never trusts a start byte: a candidate frame whose CRC (with the message's
//! CRC_EXTRA from the generated dialect) does not match costs one byte of resynchronisation, so a
//! truncated or corrupted frame never hides the valid frame that follows it. Every skipped span is
//! reported with a [`SkipReason`] and counted in [`DecodeStats`].

use super::dialect::{self, DialectMessage};
use mavlink::{MavlinkVersion, Message, MessageData};

/// Start byte of a MAVLink 1 frame.
pub const STX_V1: u8 = 0xFE;
/// Start byte of a MAVLink 2 frame.
pub const STX_V2: u8 = 0xFD;
/// MAVLink 2 incompatibility flag: the frame carries a 13-byte signature.
pub const IFLAG_SIGNED: u8 = 0x01;
/// Length of a MAVLink 2 signature.
pub const SIGNATURE_LEN: usize = 13;
/// Largest possible frame (MAVLink 2, 255-byte payload, signed).
pub const MAX_FRAME_LEN: usize = 10 + 255 + 2 + SIGNATURE_LEN;

/// Errors of the framing layer.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum FrameError {
    /// MAVLink 1 frames carry one-byte message ids.
    #[error(
        "message {name} (id {msg_id}) cannot be sent as MAVLink 1: ids above 255 need MAVLink 2"
    )]
    IdTooLargeForV1 {
        /// The message's name.
        name: &'static str,
        /// The message id.
        msg_id: u32,
    },
}

/// Header fields of a received or sent frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameHeader {
    /// Protocol version of the frame.
    pub version: MavlinkVersion,
    /// Sequence number (wraps at 256, per sender).
    pub seq: u8,
    /// Sender's system id.
    pub sysid: u8,
    /// Sender's component id.
    pub compid: u8,
    /// Message id.
    pub msg_id: u32,
    /// MAVLink 2 incompatibility flags (0 for MAVLink 1).
    pub incompat_flags: u8,
    /// MAVLink 2 compatibility flags (0 for MAVLink 1).
    pub compat_flags: u8,
}

/// A frame whose checksum matched; its payload may still fail to decode (e.g. an enum value the
/// dialect does not know), which is why the raw payload is kept beside the decoded message.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Header of the frame.
    pub header: FrameHeader,
    /// Payload as received (MAVLink 2 may have trimmed trailing zero bytes).
    pub payload: Vec<u8>,
    /// The signature of a signed MAVLink 2 frame (not verified here).
    pub signature: Option<[u8; SIGNATURE_LEN]>,
    /// The decoded message, or why the payload could not be decoded.
    pub message: Result<DialectMessage, PayloadError>,
}

/// Why a frame whose checksum matched did not decode: the parser's error, kept as data (the
/// parser's own type is neither `Clone` nor comparable, which frames are).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum PayloadError {
    /// A field holds a value its enum does not define (e.g. a MAV_CMD the dialect lacks).
    #[error("message id {msg_id}: {enum_type} has no value {value}")]
    InvalidEnum {
        /// The message id.
        msg_id: u32,
        /// The enum's name.
        enum_type: &'static str,
        /// The value received.
        value: u64,
    },
    /// The dialect does not define the message.
    #[error("message id {msg_id} is not in the dialect")]
    UnknownMessage {
        /// The message id.
        msg_id: u32,
    },
    /// The payload is longer than the message's definition.
    #[error("message id {msg_id}: payload of {actual} bytes exceeds the definition's {maximum}")]
    PayloadTooLong {
        /// The message id.
        msg_id: u32,
        /// Bytes the definition holds.
        maximum: usize,
        /// Bytes received.
        actual: usize,
    },
    /// The parser's byte reader failed.
    #[error("message id {msg_id}: {reason}")]
    Bytes {
        /// The message id.
        msg_id: u32,
        /// The reader's message.
        reason: String,
    },
}

impl PayloadError {
    /// The parser's error for message `msg_id`, as data.
    pub fn from_parser(msg_id: u32, e: mavlink::error::ParserError) -> Self {
        use mavlink::error::ParserError as P;
        match e {
            P::InvalidEnum { enum_type, value } => Self::InvalidEnum {
                msg_id,
                enum_type,
                value,
            },
            P::UnknownMessage { .. } => Self::UnknownMessage { msg_id },
            P::InvalidPayloadSize {
                maximum, actual, ..
            } => Self::PayloadTooLong {
                msg_id,
                maximum,
                actual,
            },
            P::BytesError(b) => Self::Bytes {
                msg_id,
                reason: b.to_string(),
            },
        }
    }
}

/// The command fields of a COMMAND_LONG or COMMAND_INT read straight from the payload, so a
/// vehicle can NACK a command whose id the dialect does not know (such a payload does not decode).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RawCommand {
    /// The MAV_CMD id.
    pub command: u16,
    /// Addressed system.
    pub target_system: u8,
    /// Addressed component.
    pub target_component: u8,
}

/// The fields of a MISSION_ITEM or MISSION_ITEM_INT read straight from the payload, so a vehicle
/// can refuse an item whose command or frame the dialect does not know (it does not decode).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RawMissionItem {
    /// Sequence number.
    pub seq: u16,
    /// The MAV_CMD id.
    pub command: u16,
    /// Addressed system.
    pub target_system: u8,
    /// Addressed component.
    pub target_component: u8,
    /// MAV_FRAME number.
    pub frame: u8,
    /// MAV_MISSION_TYPE number (0 when the extension is absent).
    pub mission_type: u8,
}

impl Frame {
    /// System and component id of the sender.
    pub fn sender(&self) -> (u8, u8) {
        (self.header.sysid, self.header.compid)
    }

    /// The fields of a MISSION_ITEM / MISSION_ITEM_INT frame, decoded or not. Both hold seq at
    /// payload offset 28, then command, target system and component, frame, and (after current
    /// and autocontinue) mission_type at 37.
    #[allow(deprecated)] // MISSION_ITEM is deprecated in the XML; ArduPilot's clients still send it
    pub fn raw_mission_item(&self) -> Option<RawMissionItem> {
        let id = self.header.msg_id;
        if id != dialect::MISSION_ITEM_DATA::ID && id != dialect::MISSION_ITEM_INT_DATA::ID {
            return None;
        }
        let byte = |i: usize| self.payload.get(i).copied().unwrap_or(0);
        Some(RawMissionItem {
            seq: u16::from_le_bytes([byte(28), byte(29)]),
            command: u16::from_le_bytes([byte(30), byte(31)]),
            target_system: byte(32),
            target_component: byte(33),
            frame: byte(34),
            mission_type: byte(37),
        })
    }

    /// The command id and target of a COMMAND_LONG / COMMAND_INT frame, decoded or not.
    /// Both put `command` at payload offset 28 and the target right after it.
    pub fn raw_command(&self) -> Option<RawCommand> {
        let id = self.header.msg_id;
        if id != dialect::COMMAND_INT_DATA::ID && id != dialect::COMMAND_LONG_DATA::ID {
            return None;
        }
        // MAVLink 2 trims trailing zeros: missing bytes are zero.
        let byte = |i: usize| self.payload.get(i).copied().unwrap_or(0);
        Some(RawCommand {
            command: u16::from_le_bytes([byte(28), byte(29)]),
            target_system: byte(30),
            target_component: byte(31),
        })
    }
}

/// Why bytes were skipped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum SkipReason {
    /// Bytes before a start byte that belong to no frame.
    Garbage,
    /// A complete candidate frame whose checksum did not match.
    BadCrc,
    /// A frame cut short: a valid frame starts inside its claimed length, or the input ended
    /// (see [`FrameDecoder::finish`]).
    Truncated,
    /// A frame with a message id this dialect does not know (its checksum cannot be checked).
    UnknownMessage,
    /// A MAVLink 2 frame with incompatibility flags we do not understand (the spec says drop).
    IncompatibleFlags,
}

/// One result of decoding: a frame, or a span of bytes skipped with its reason.
#[derive(Clone, Debug, PartialEq)]
pub enum DecodeEvent {
    /// A frame with a valid checksum.
    Frame(Box<Frame>),
    /// Bytes dropped.
    Skipped {
        /// Why they were dropped.
        reason: SkipReason,
        /// How many bytes (for frames: the claimed frame length, or what was left of it).
        len: usize,
        /// The message id the skipped candidate claimed (None for garbage).
        msg_id: Option<u32>,
    },
}

/// Counters of everything a decoder has seen.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DecodeStats {
    /// Frames with a valid checksum (whether or not their payload decoded).
    pub frames: u64,
    /// Valid frames whose payload did not decode into a message.
    pub undecodable: u64,
    /// Bytes skipped as garbage.
    pub garbage_bytes: u64,
    /// Candidate frames dropped for a bad checksum.
    pub bad_crc: u64,
    /// Candidate frames dropped as truncated.
    pub truncated: u64,
    /// Candidate frames dropped for an unknown message id.
    pub unknown_message: u64,
    /// Candidate frames dropped for unknown incompatibility flags.
    pub incompatible_flags: u64,
}

impl DecodeStats {
    fn count(&mut self, reason: SkipReason, len: usize) {
        match reason {
            SkipReason::Garbage => self.garbage_bytes += len as u64,
            SkipReason::BadCrc => self.bad_crc += 1,
            SkipReason::Truncated => self.truncated += 1,
            SkipReason::UnknownMessage => self.unknown_message += 1,
            SkipReason::IncompatibleFlags => self.incompatible_flags += 1,
        }
    }
}

/// A rejected candidate frame whose fate is not yet known: if a valid frame starts inside its
/// claimed span it was truncated, otherwise it keeps its own reason.
#[derive(Clone, Copy, Debug)]
struct Pending {
    reason: SkipReason,
    /// Absolute stream offset just past the candidate's claimed end.
    end: u64,
    /// Absolute stream offset of the candidate's start byte.
    start: u64,
    msg_id: Option<u32>,
}

/// Incremental MAVLink frame decoder: `push` bytes, then take events with `next_event`.
#[derive(Debug)]
pub struct FrameDecoder {
    buf: Vec<u8>,
    /// Read position in `buf`.
    pos: usize,
    /// Absolute stream offset of `buf[0]`.
    base: u64,
    /// Garbage bytes seen but not reported yet (they are reported as one span).
    garbage_run: usize,
    pending: Option<Pending>,
    accept_v1: bool,
    at_eof: bool,
    stats: DecodeStats,
}

impl Default for FrameDecoder {
    fn default() -> Self {
        Self::new()
    }
}

/// Outcome of looking at the bytes at the read position.
enum Candidate {
    /// Not a start byte.
    NotStart,
    /// A start byte, but the frame is not complete yet.
    Incomplete,
    /// A rejected candidate claiming `len` bytes.
    Rejected {
        reason: SkipReason,
        len: usize,
        msg_id: Option<u32>,
    },
    /// A valid frame of `len` bytes.
    Valid { frame: Box<Frame>, len: usize },
}

impl FrameDecoder {
    /// A decoder accepting MAVLink 1 and 2 frames.
    pub fn new() -> Self {
        Self {
            buf: Vec::new(),
            pos: 0,
            base: 0,
            garbage_run: 0,
            pending: None,
            accept_v1: true,
            at_eof: false,
            stats: DecodeStats::default(),
        }
    }

    /// Whether MAVLink 1 frames are accepted (they are by default; when not, they are garbage).
    pub fn set_accept_v1(&mut self, accept: bool) {
        self.accept_v1 = accept;
    }

    /// Counters so far.
    pub fn stats(&self) -> &DecodeStats {
        &self.stats
    }

    /// Bytes buffered but not yet consumed.
    pub fn buffered(&self) -> usize {
        self.buf.len() - self.pos
    }

    /// Appends received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        // Compact lazily so the buffer does not grow without bound on a long stream.
        if self.pos > 4096 && self.pos * 2 > self.buf.len() {
            self.buf.drain(..self.pos);
            self.base += self.pos as u64;
            self.pos = 0;
        }
        self.buf.extend_from_slice(bytes);
        self.at_eof = false;
    }

    /// Declares the end of the input (e.g. the end of a UDP datagram or of a file): a frame still
    /// incomplete is dropped as truncated and the bytes after its start are scanned again.
    /// Call `next_event` afterwards to collect what that releases; `push` resumes normal mode.
    pub fn finish(&mut self) {
        self.at_eof = true;
    }

    /// Pushes one self-contained chunk (a UDP datagram), declares its end and returns all events.
    pub fn decode_datagram(&mut self, datagram: &[u8]) -> Vec<DecodeEvent> {
        self.push(datagram);
        self.finish();
        let events = self.drain_events();
        self.at_eof = false;
        // A datagram is self-contained: nothing of it is kept for the next one.
        self.base += self.buf.len() as u64;
        self.buf.clear();
        self.pos = 0;
        events
    }

    /// All events available now.
    pub fn drain_events(&mut self) -> Vec<DecodeEvent> {
        let mut out = Vec::new();
        while let Some(e) = self.next_event() {
            out.push(e);
        }
        out
    }

    fn abs_pos(&self) -> u64 {
        self.base + self.pos as u64
    }

    fn skip_event(&mut self, reason: SkipReason, len: usize, msg_id: Option<u32>) -> DecodeEvent {
        self.stats.count(reason, len);
        DecodeEvent::Skipped {
            reason,
            len,
            msg_id,
        }
    }

    /// Reports the pending rejected candidate with `reason` (its own, or `Truncated`).
    fn resolve_pending(&mut self, truncated: bool) -> Option<DecodeEvent> {
        let p = self.pending.take()?;
        let reason = if truncated {
            SkipReason::Truncated
        } else {
            p.reason
        };
        let len = (p.end.min(self.abs_pos()) - p.start) as usize;
        Some(self.skip_event(reason, len, p.msg_id))
    }

    fn flush_garbage(&mut self) -> Option<DecodeEvent> {
        if self.garbage_run == 0 {
            return None;
        }
        let n = std::mem::take(&mut self.garbage_run);
        Some(self.skip_event(SkipReason::Garbage, n, None))
    }

    /// Garbage seen before a candidate that will open a new pending span is reported first, so
    /// events come out in stream order.
    fn flush_garbage_before_new_pending(&mut self) -> Option<DecodeEvent> {
        let inside_pending = self.pending.is_some_and(|p| self.abs_pos() < p.end);
        if inside_pending {
            None
        } else {
            self.flush_garbage()
        }
    }

    /// Consumes one byte that is not (the start of) a valid frame.
    fn skip_byte(&mut self) {
        let inside_pending = self.pending.is_some_and(|p| self.abs_pos() < p.end);
        self.pos += 1;
        if !inside_pending {
            self.garbage_run += 1;
        }
    }

    /// The next frame or skipped span, or `None` when more input is needed.
    pub fn next_event(&mut self) -> Option<DecodeEvent> {
        loop {
            // A pending rejection whose whole span has been scanned without finding a frame
            // inside keeps its own reason.
            if let Some(p) = self.pending
                && self.abs_pos() >= p.end
            {
                return self.resolve_pending(false);
            }
            if self.pos >= self.buf.len() {
                if self.at_eof {
                    if let Some(e) = self.resolve_pending(false) {
                        return Some(e);
                    }
                    return self.flush_garbage();
                }
                return None;
            }
            match self.candidate() {
                Candidate::NotStart => self.skip_byte(),
                Candidate::Incomplete => {
                    if !self.at_eof {
                        return None;
                    }
                    if let Some(e) = self.flush_garbage_before_new_pending() {
                        return Some(e);
                    }
                    // The input ended inside this frame.
                    let len = self.buf.len() - self.pos;
                    self.reject(SkipReason::Truncated, len, None);
                }
                Candidate::Rejected {
                    reason,
                    len,
                    msg_id,
                } => {
                    if let Some(e) = self.flush_garbage_before_new_pending() {
                        return Some(e);
                    }
                    self.reject(reason, len, msg_id);
                }
                Candidate::Valid { frame, len } => {
                    // Report what came before the frame first; the frame is found again next call.
                    if let Some(p) = self.pending {
                        let truncated = self.abs_pos() < p.end;
                        return self.resolve_pending(truncated);
                    }
                    if let Some(e) = self.flush_garbage() {
                        return Some(e);
                    }
                    self.pos += len;
                    self.stats.frames += 1;
                    if frame.message.is_err() {
                        self.stats.undecodable += 1;
                    }
                    return Some(DecodeEvent::Frame(frame));
                }
            }
        }
    }

    /// Records a rejected candidate at the read position and steps over its start byte.
    fn reject(&mut self, reason: SkipReason, len: usize, msg_id: Option<u32>) {
        let start = self.abs_pos();
        match self.pending {
            // Nested inside an earlier rejected span: part of that one.
            Some(p) if start < p.end => {}
            _ => {
                // Garbage before this candidate is reported separately (kept in garbage_run).
                self.pending = Some(Pending {
                    reason,
                    end: start + len as u64,
                    start,
                    msg_id,
                });
            }
        }
        self.pos += 1;
    }

    fn candidate(&self) -> Candidate {
        let b = &self.buf[self.pos..];
        match b[0] {
            STX_V2 => self.candidate_v2(b),
            STX_V1 if self.accept_v1 => self.candidate_v1(b),
            _ => Candidate::NotStart,
        }
    }

    fn candidate_v1(&self, b: &[u8]) -> Candidate {
        if b.len() < 6 {
            return Candidate::Incomplete;
        }
        let payload_len = b[1] as usize;
        let len = 6 + payload_len + 2;
        let msg_id = u32::from(b[5]);
        let Some(extra) = dialect::crc_extra(msg_id) else {
            return Candidate::Rejected {
                reason: SkipReason::UnknownMessage,
                len,
                msg_id: Some(msg_id),
            };
        };
        if b.len() < len {
            return Candidate::Incomplete;
        }
        let crc = crc_x25(&b[1..6 + payload_len], extra);
        if crc != u16::from_le_bytes([b[len - 2], b[len - 1]]) {
            return Candidate::Rejected {
                reason: SkipReason::BadCrc,
                len,
                msg_id: Some(msg_id),
            };
        }
        let header = FrameHeader {
            version: MavlinkVersion::V1,
            seq: b[2],
            sysid: b[3],
            compid: b[4],
            msg_id,
            incompat_flags: 0,
            compat_flags: 0,
        };
        let payload = b[6..6 + payload_len].to_vec();
        let message = DialectMessage::parse(MavlinkVersion::V1, msg_id, &payload)
            .map_err(|e| PayloadError::from_parser(msg_id, e));
        Candidate::Valid {
            frame: Box::new(Frame {
                header,
                payload,
                signature: None,
                message,
            }),
            len,
        }
    }

    fn candidate_v2(&self, b: &[u8]) -> Candidate {
        if b.len() < 10 {
            return Candidate::Incomplete;
        }
        let payload_len = b[1] as usize;
        let incompat = b[2];
        let signed = incompat & IFLAG_SIGNED != 0;
        let len = 10 + payload_len + 2 + if signed { SIGNATURE_LEN } else { 0 };
        let msg_id = u32::from_le_bytes([b[7], b[8], b[9], 0]);
        if incompat & !IFLAG_SIGNED != 0 {
            return Candidate::Rejected {
                reason: SkipReason::IncompatibleFlags,
                len,
                msg_id: Some(msg_id),
            };
        }
        let Some(extra) = dialect::crc_extra(msg_id) else {
            return Candidate::Rejected {
                reason: SkipReason::UnknownMessage,
                len,
                msg_id: Some(msg_id),
            };
        };
        if b.len() < len {
            return Candidate::Incomplete;
        }
        let crc_at = 10 + payload_len;
        let crc = crc_x25(&b[1..crc_at], extra);
        if crc != u16::from_le_bytes([b[crc_at], b[crc_at + 1]]) {
            return Candidate::Rejected {
                reason: SkipReason::BadCrc,
                len,
                msg_id: Some(msg_id),
            };
        }
        let header = FrameHeader {
            version: MavlinkVersion::V2,
            seq: b[4],
            sysid: b[5],
            compid: b[6],
            msg_id,
            incompat_flags: incompat,
            compat_flags: b[3],
        };
        let payload = b[10..crc_at].to_vec();
        let signature = signed.then(|| {
            let mut s = [0u8; SIGNATURE_LEN];
            s.copy_from_slice(&b[crc_at + 2..crc_at + 2 + SIGNATURE_LEN]);
            s
        });
        let message = DialectMessage::parse(MavlinkVersion::V2, msg_id, &payload)
            .map_err(|e| PayloadError::from_parser(msg_id, e));
        Candidate::Valid {
            frame: Box::new(Frame {
                header,
                payload,
                signature,
                message,
            }),
            len,
        }
    }
}

impl Frame {
    /// The frame as it came on the wire (header, payload, checksum and any signature), for
    /// forwarding it unchanged to another link.
    pub fn to_bytes(&self) -> Vec<u8> {
        let h = &self.header;
        let n = self.payload.len();
        let mut out = Vec::with_capacity(12 + n + SIGNATURE_LEN);
        match h.version {
            MavlinkVersion::V1 => {
                out.extend_from_slice(&[STX_V1, n as u8, h.seq, h.sysid, h.compid, h.msg_id as u8]);
            }
            MavlinkVersion::V2 => {
                let id = h.msg_id.to_le_bytes();
                out.extend_from_slice(&[
                    STX_V2,
                    n as u8,
                    h.incompat_flags,
                    h.compat_flags,
                    h.seq,
                    h.sysid,
                    h.compid,
                    id[0],
                    id[1],
                    id[2],
                ]);
            }
        }
        out.extend_from_slice(&self.payload);
        let crc = crc_x25(&out[1..], dialect::crc_extra(h.msg_id).unwrap_or(0));
        out.extend_from_slice(&crc.to_le_bytes());
        if let Some(s) = &self.signature {
            out.extend_from_slice(s);
        }
        out
    }
}

/// MAVLink 2 message signing (the MAVLink signing spec: SHA-256 over key, frame and a 48-bit
/// timestamp in 10 µs since 2015, truncated to 48 bits; replay protection per (link id, sysid,
/// compid) stream), done by mavlink-core's `SigningData` on frames of ours copied into its raw
/// frame type. Frames without a valid signature — unsigned, MAVLink 1, wrong key, replayed — are
/// refused.
pub struct Signer {
    data: mavlink_core::SigningData,
}

impl std::fmt::Debug for Signer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Signer { .. }")
    }
}

impl Signer {
    /// A signer with the 32-byte `key`, stamping `link_id` into what it signs.
    pub fn new(key: [u8; 32], link_id: u8) -> Self {
        Self {
            data: mavlink_core::SigningData::from_config(mavlink_core::SigningConfig::new(
                key, link_id, true, false,
            )),
        }
    }

    /// The key as MAVProxy's `signing setup PASSPHRASE` makes it: SHA-256 of the passphrase.
    pub fn key_from_passphrase(passphrase: &str) -> [u8; 32] {
        use sha2::Digest;
        let mut h = sha2::Sha256::new();
        h.update(passphrase.as_bytes());
        h.finalize().into()
    }

    /// Whether a received frame carries a valid, fresh signature (it then counts as seen).
    pub fn accept(&self, frame: &Frame, _link: u8) -> bool {
        if frame.header.version != MavlinkVersion::V2 || frame.signature.is_none() {
            return false;
        }
        let bytes = frame.to_bytes();
        let Some(raw) = raw_v2(&bytes) else {
            return false;
        };
        self.data.verify_signature(&raw)
    }

    /// Signs an unsigned MAVLink 2 frame (sets the signed flag, recomputes the checksum, appends
    /// the signature). Anything else (MAVLink 1, already signed) is returned unchanged.
    pub fn sign(&self, frame: &[u8]) -> Vec<u8> {
        if frame.len() < 12 || frame[0] != STX_V2 || frame[2] & IFLAG_SIGNED != 0 {
            return frame.to_vec();
        }
        let n = frame.len();
        let msg_id = u32::from_le_bytes([frame[7], frame[8], frame[9], 0]);
        let mut bytes = frame.to_vec();
        bytes[2] |= IFLAG_SIGNED;
        let crc = crc_x25(&bytes[1..n - 2], dialect::crc_extra(msg_id).unwrap_or(0));
        bytes[n - 2..].copy_from_slice(&crc.to_le_bytes());
        bytes.extend_from_slice(&[0u8; SIGNATURE_LEN]);
        let Some(mut raw) = raw_v2(&bytes) else {
            return frame.to_vec();
        };
        self.data.sign_message(&mut raw);
        raw.raw_bytes().to_vec()
    }
}

fn raw_v2(bytes: &[u8]) -> Option<mavlink_core::MAVLinkV2MessageRaw> {
    let mut buf = [0u8; 283];
    if bytes.len() > buf.len() {
        return None;
    }
    buf[..bytes.len()].copy_from_slice(bytes);
    Some(mavlink_core::MAVLinkV2MessageRaw::from_bytes_unparsed(buf))
}

/// The MAVLink checksum (CRC-16/MCRF4XX, "X.25") over `bytes` followed by `crc_extra`.
pub fn crc_x25(bytes: &[u8], crc_extra: u8) -> u16 {
    let mut crc: u16 = 0xFFFF;
    for &b in bytes.iter().chain(std::iter::once(&crc_extra)) {
        let mut tmp = b ^ (crc & 0xFF) as u8;
        tmp ^= tmp << 4;
        crc = (crc >> 8) ^ (u16::from(tmp) << 8) ^ (u16::from(tmp) << 3) ^ (u16::from(tmp) >> 4);
    }
    crc
}

/// Writes frames for one sender (sysid/compid) with its own wrapping sequence number.
#[derive(Clone, Debug)]
pub struct FrameEncoder {
    sysid: u8,
    compid: u8,
    seq: u8,
    version: MavlinkVersion,
}

impl FrameEncoder {
    /// An encoder writing MAVLink 2 frames as `sysid`/`compid`, starting at sequence number 0.
    pub fn new(sysid: u8, compid: u8) -> Self {
        Self {
            sysid,
            compid,
            seq: 0,
            version: MavlinkVersion::V2,
        }
    }

    /// Switches the protocol version of subsequent frames.
    pub fn set_version(&mut self, version: MavlinkVersion) {
        self.version = version;
    }

    /// Sender system id.
    pub fn sysid(&self) -> u8 {
        self.sysid
    }

    /// Sender component id.
    pub fn compid(&self) -> u8 {
        self.compid
    }

    /// Sequence number the next frame will carry.
    pub fn next_seq(&self) -> u8 {
        self.seq
    }

    /// Encodes `msg` into a complete frame and advances the sequence number.
    pub fn encode(&mut self, msg: &DialectMessage) -> Result<Vec<u8>, FrameError> {
        let bytes = encode_frame(self.version, self.seq, self.sysid, self.compid, msg)?;
        self.seq = self.seq.wrapping_add(1);
        Ok(bytes)
    }
}

/// Encodes one frame with explicit header fields (MAVLink 2 frames are unsigned).
pub fn encode_frame(
    version: MavlinkVersion,
    seq: u8,
    sysid: u8,
    compid: u8,
    msg: &DialectMessage,
) -> Result<Vec<u8>, FrameError> {
    let msg_id = msg.message_id();
    let mut payload = [0u8; 255];
    let mut n = msg.ser(version, &mut payload);
    let extra = dialect::crc_extra(msg_id).unwrap_or(0);
    let mut out = Vec::with_capacity(12 + n);
    match version {
        MavlinkVersion::V1 => {
            if msg_id > 255 {
                return Err(FrameError::IdTooLargeForV1 {
                    name: msg.message_name(),
                    msg_id,
                });
            }
            out.extend_from_slice(&[STX_V1, n as u8, seq, sysid, compid, msg_id as u8]);
        }
        MavlinkVersion::V2 => {
            // MAVLink 2 drops trailing zero bytes of the payload (at least one byte stays).
            while n > 1 && payload[n - 1] == 0 {
                n -= 1;
            }
            let id = msg_id.to_le_bytes();
            out.extend_from_slice(&[
                STX_V2, n as u8, 0, 0, seq, sysid, compid, id[0], id[1], id[2],
            ]);
        }
    }
    out.extend_from_slice(&payload[..n]);
    let crc = crc_x25(&out[1..], extra);
    out.extend_from_slice(&crc.to_le_bytes());
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dialect::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn heartbeat(custom_mode: u32) -> DialectMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
        .into()
    }

    fn observation(track_id: u32) -> DialectMessage {
        LANDMARK_OBSERVATION_DATA {
            time_usec: 1_000_000 + u64::from(track_id),
            track_id,
            camera_id: 0,
            frame: LandmarkObservationFrame::LANDMARK_OBSERVATION_FRAME_CAMERA_FRD,
            range: 10.0 + track_id as f32,
            azimuth: 0.1,
            elevation: -0.05,
            covariance: [0.04, 0.0, 0.0, 1e-4, 0.0, 1e-4],
            x: f32::NAN,
            y: f32::NAN,
            z: f32::NAN,
            quality: 90,
        }
        .into()
    }

    #[allow(deprecated)] // GLOBAL_RELATIVE_ALT_INT is what missions carry in practice
    fn mission_item(seq: u16) -> DialectMessage {
        MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
            seq,
            x: 473_977_420 + i32::from(seq),
            y: 85_455_940,
            z: 20.0,
            command: MavCmd::MAV_CMD_NAV_WAYPOINT,
            frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            target_system: 1,
            target_component: 1,
            autocontinue: 1,
            ..Default::default()
        })
        .into()
    }

    /// A mixed stream: v2 heartbeats, observations, mission items, and v1 heartbeats.
    fn messages() -> Vec<(MavlinkVersion, DialectMessage)> {
        let mut out = Vec::new();
        for i in 0..12u16 {
            out.push((MavlinkVersion::V2, heartbeat(u32::from(i))));
            out.push((MavlinkVersion::V2, observation(u32::from(i) * 7919)));
            out.push((MavlinkVersion::V2, mission_item(i)));
            out.push((MavlinkVersion::V1, heartbeat(100 + u32::from(i))));
        }
        out
    }

    fn encode_all(msgs: &[(MavlinkVersion, DialectMessage)]) -> Vec<Vec<u8>> {
        let mut enc = FrameEncoder::new(1, 1);
        msgs.iter()
            .map(|(v, m)| {
                enc.set_version(*v);
                enc.encode(m).expect("encodes")
            })
            .collect()
    }

    fn frames_of(events: &[DecodeEvent]) -> Vec<&Frame> {
        events
            .iter()
            .filter_map(|e| match e {
                DecodeEvent::Frame(f) => Some(&**f),
                DecodeEvent::Skipped { .. } => None,
            })
            .collect()
    }

    #[test]
    fn crc_matches_the_mavlink_reference_value() {
        // "123456789" under CRC-16/MCRF4XX is 0x6F91; crc_x25 appends the extra byte, so check
        // against the crate's implementation-independent definition by folding it in by hand.
        let mut crc: u16 = 0xFFFF;
        for &b in b"123456789" {
            let mut tmp = b ^ (crc & 0xFF) as u8;
            tmp ^= tmp << 4;
            crc =
                (crc >> 8) ^ (u16::from(tmp) << 8) ^ (u16::from(tmp) << 3) ^ (u16::from(tmp) >> 4);
        }
        assert_eq!(crc, 0x6F91);
        assert_ne!(crc_x25(b"12345678", b'9'), 0);
        assert_eq!(crc_x25(b"12345678", b'9'), 0x6F91);
    }

    #[test]
    fn framing_agrees_with_the_mavlink_crate_both_ways() {
        // Our encoder's frames are read by the crate's reader ...
        let mut enc = FrameEncoder::new(7, 190);
        let bytes = enc.encode(&observation(5)).unwrap();
        let mut reader = mavlink::MavlinkReader::new(&bytes[..]);
        let (header, msg) = reader
            .read_message::<DialectMessage>(MavlinkVersion::V2)
            .expect("crate reads our frame");
        assert_eq!(
            (header.system_id, header.component_id, header.sequence),
            (7, 190, 0)
        );
        assert_eq!(msg.message_id(), LANDMARK_OBSERVATION_ID);
        assert_eq!(enc.next_seq(), 1);
        // ... and the crate's writer's frames by our decoder, byte for byte like ours.
        let header = mavlink::MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 42,
        };
        for (version, msg) in [
            (MavlinkVersion::V2, mission_item(3)),
            (MavlinkVersion::V1, heartbeat(4)),
        ] {
            let mut theirs = Vec::new();
            mavlink::write_versioned_msg(&mut theirs, version, header, &msg).unwrap();
            assert_eq!(theirs, encode_frame(version, 42, 1, 1, &msg).unwrap());
            let mut dec = FrameDecoder::new();
            let events = dec.decode_datagram(&theirs);
            assert_eq!(frames_of(&events)[0].message.as_ref().unwrap(), &msg);
        }
        assert_eq!(
            mavlink::calculate_crc(b"12345678", b'9'),
            crc_x25(b"12345678", b'9')
        );
    }

    #[test]
    fn sequence_numbers_wrap() {
        let mut enc = FrameEncoder::new(1, 1);
        let mut dec = FrameDecoder::new();
        for i in 0..300u32 {
            dec.push(&enc.encode(&heartbeat(i)).unwrap());
        }
        let events = dec.drain_events();
        let seqs: Vec<u8> = frames_of(&events).iter().map(|f| f.header.seq).collect();
        assert_eq!(seqs.len(), 300);
        assert!(seqs.iter().enumerate().all(|(i, s)| *s == (i % 256) as u8));
    }

    #[test]
    fn v1_cannot_carry_our_message() {
        let mut enc = FrameEncoder::new(1, 1);
        enc.set_version(MavlinkVersion::V1);
        assert_eq!(
            enc.encode(&observation(1)),
            Err(FrameError::IdTooLargeForV1 {
                name: "LANDMARK_OBSERVATION",
                msg_id: LANDMARK_OBSERVATION_ID
            })
        );
        assert_eq!(
            enc.next_seq(),
            0,
            "a failed encode does not use a sequence number"
        );
    }

    #[test]
    fn every_chunk_size_yields_the_exact_message_count() {
        let msgs = messages();
        let stream: Vec<u8> = encode_all(&msgs).concat();
        for chunk in 1..=stream.len() {
            let mut dec = FrameDecoder::new();
            let mut events = Vec::new();
            for part in stream.chunks(chunk) {
                dec.push(part);
                events.extend(dec.drain_events());
            }
            dec.finish();
            events.extend(dec.drain_events());
            let frames = frames_of(&events);
            assert_eq!(frames.len(), msgs.len(), "chunk size {chunk}");
            assert_eq!(
                events.len(),
                msgs.len(),
                "chunk size {chunk}: nothing skipped"
            );
            for (f, (v, m)) in frames.iter().zip(&msgs) {
                assert_eq!(f.header.version, *v);
                // NaN != NaN, so compare the observation by its encoding instead.
                let again = encode_frame(*v, f.header.seq, 1, 1, f.message.as_ref().unwrap());
                assert_eq!(
                    again,
                    encode_frame(*v, f.header.seq, 1, 1, m),
                    "chunk {chunk}"
                );
            }
            assert_eq!(dec.buffered(), 0);
        }
    }

    #[test]
    fn seeded_garbage_between_frames_is_skipped_and_counted() {
        let msgs = messages();
        let frames = encode_all(&msgs);
        for seed in 0..20u64 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let mut stream = Vec::new();
            for f in &frames {
                let n = rng.random_range(0..40);
                for _ in 0..n {
                    // Start bytes are over-represented so the resync logic is exercised.
                    let b = match rng.random_range(0..4) {
                        0 => STX_V2,
                        1 => STX_V1,
                        _ => rng.random(),
                    };
                    stream.push(b);
                }
                stream.extend_from_slice(f);
            }
            let mut dec = FrameDecoder::new();
            let mut events = Vec::new();
            let mut i = 0;
            while i < stream.len() {
                let n = rng.random_range(1..64).min(stream.len() - i);
                dec.push(&stream[i..i + n]);
                events.extend(dec.drain_events());
                i += n;
            }
            dec.finish();
            events.extend(dec.drain_events());
            let got = frames_of(&events);
            assert_eq!(got.len(), msgs.len(), "seed {seed}");
            for (f, (_, m)) in got.iter().zip(&msgs) {
                assert_eq!(f.header.msg_id, m.message_id(), "seed {seed}");
            }
            let s = *dec.stats();
            assert_eq!(s.frames, msgs.len() as u64);
            assert!(s.garbage_bytes > 0 || s.bad_crc + s.truncated + s.unknown_message > 0);
            // Every skipped byte is accounted for: frames + skipped spans cover the stream.
            let covered: usize = events
                .iter()
                .map(|e| match e {
                    DecodeEvent::Frame(f) => frame_len(f),
                    DecodeEvent::Skipped { len, .. } => *len,
                })
                .sum();
            assert_eq!(covered, stream.len(), "seed {seed}");
        }
    }

    fn frame_len(f: &Frame) -> usize {
        let sig = if f.signature.is_some() {
            SIGNATURE_LEN
        } else {
            0
        };
        match f.header.version {
            MavlinkVersion::V1 => 8 + f.payload.len(),
            MavlinkVersion::V2 => 12 + f.payload.len() + sig,
        }
    }

    #[test]
    fn truncated_and_corrupted_frames_are_dropped_with_their_reason() {
        let a = encode_frame(MavlinkVersion::V2, 0, 1, 1, &mission_item(3)).unwrap();
        let b = encode_frame(MavlinkVersion::V2, 1, 1, 1, &heartbeat(5)).unwrap();
        let mut corrupted = a.clone();
        corrupted[12] ^= 0x40;
        let mut unknown = encode_frame(MavlinkVersion::V2, 2, 1, 1, &heartbeat(1)).unwrap();
        // The id after ours, which no dialect we speak defines: dropped as unknown.
        let id = (LANDMARK_OBSERVATION_DATA::ID + 1).to_le_bytes();
        assert!(dialect::message_origin(u32::from_le_bytes(id)).is_none());
        unknown[7..10].copy_from_slice(&id[..3]);
        let mut bad_flags = b.clone();
        bad_flags[2] = 0x02;
        let cases: Vec<(Vec<u8>, SkipReason)> = vec![
            (a[..a.len() / 2].to_vec(), SkipReason::Truncated),
            (a[..1].to_vec(), SkipReason::Truncated),
            (corrupted, SkipReason::BadCrc),
            (unknown, SkipReason::UnknownMessage),
            (bad_flags, SkipReason::IncompatibleFlags),
        ];
        for (bad, reason) in cases {
            let mut stream = bad.clone();
            stream.extend_from_slice(&b);
            for chunk in [1, 3, stream.len()] {
                let mut dec = FrameDecoder::new();
                let mut events = Vec::new();
                for part in stream.chunks(chunk) {
                    dec.push(part);
                    events.extend(dec.drain_events());
                }
                dec.finish();
                events.extend(dec.drain_events());
                assert_eq!(events.len(), 2, "{reason:?} chunk {chunk}: {events:?}");
                assert!(
                    matches!(events[0], DecodeEvent::Skipped { reason: r, .. } if r == reason),
                    "{reason:?} chunk {chunk}: {events:?}"
                );
                assert_eq!(frames_of(&events)[0].header.seq, 1);
            }
        }
        // A frame cut off at the very end of the input is truncated once the input ends.
        let mut dec = FrameDecoder::new();
        dec.push(&b);
        dec.push(&a[..20]);
        assert_eq!(frames_of(&dec.drain_events()).len(), 1);
        dec.finish();
        let tail = dec.drain_events();
        assert!(
            matches!(
                tail[..],
                [DecodeEvent::Skipped {
                    reason: SkipReason::Truncated,
                    len: 20,
                    ..
                }]
            ),
            "{tail:?}"
        );
        assert_eq!(dec.stats().truncated, 1);
    }

    #[test]
    fn datagrams_are_self_contained() {
        let b = encode_frame(MavlinkVersion::V2, 1, 1, 1, &heartbeat(5)).unwrap();
        let mut dec = FrameDecoder::new();
        let first = dec.decode_datagram(&b[..b.len() - 3]);
        assert!(matches!(
            first[..],
            [DecodeEvent::Skipped {
                reason: SkipReason::Truncated,
                ..
            }]
        ));
        let second = dec.decode_datagram(&b);
        assert_eq!(frames_of(&second).len(), 1);
        assert_eq!(second.len(), 1);
    }

    /// Frames written by pymavlink from crates/mavlink/definitions/sightline.xml
    /// (tests/data/mav/make_pymavlink_stream.py): an independent encoder of the same XML.
    const PYMAVLINK_STREAM: &[u8] = include_bytes!("../../../tests/data/mav/pymavlink_stream.bin");

    #[test]
    fn decodes_the_pymavlink_fixture() {
        for chunk in [1, 7, PYMAVLINK_STREAM.len()] {
            let mut dec = FrameDecoder::new();
            let mut events = Vec::new();
            for part in PYMAVLINK_STREAM.chunks(chunk) {
                dec.push(part);
                events.extend(dec.drain_events());
            }
            dec.finish();
            events.extend(dec.drain_events());
            assert_eq!(
                events.len(),
                20,
                "chunk {chunk}: every byte belongs to a frame"
            );
            let frames = frames_of(&events);
            assert!(frames.iter().all(|f| f.message.is_ok()), "chunk {chunk}");
            let seqs: Vec<u8> = frames.iter().map(|f| f.header.seq).collect();
            assert_eq!(seqs, (0..20).collect::<Vec<u8>>());
            let obs: Vec<&LANDMARK_OBSERVATION_DATA> = frames
                .iter()
                .filter_map(|f| f.message.as_ref().unwrap().as_landmark_observation())
                .collect();
            assert_eq!(obs.len(), 5);
            for (i, o) in obs.iter().enumerate() {
                assert_eq!(o.time_usec, 1_000_000 + i as u64);
                assert_eq!(o.track_id, 3_000_000_000 + i as u32);
                assert_eq!((o.camera_id, o.quality), (1, 90));
                assert_eq!(
                    (o.range, o.azimuth, o.elevation),
                    (12.5 + i as f32, 0.25, -0.125)
                );
                assert_eq!(o.covariance[..2], [0.04, 0.001]);
                assert!(o.x.is_nan() && o.y.is_nan() && o.z.is_nan());
            }
            let odo: Vec<&ODOMETRY_DATA> = frames
                .iter()
                .filter_map(|f| match f.message.as_ref().unwrap().as_standard() {
                    Some(MavMessage::ODOMETRY(o)) => Some(o),
                    _ => None,
                })
                .collect();
            assert_eq!(odo.len(), 5);
            assert_eq!(
                (odo[4].x, odo[4].reset_counter, odo[4].quality),
                (5.0, 7, 75)
            );
            assert_eq!(
                odo[0].estimator_type,
                MavEstimatorType::MAV_ESTIMATOR_TYPE_VIO
            );
        }
        // Re-encoding the decoded messages reproduces pymavlink's bytes exactly.
        let mut dec = FrameDecoder::new();
        let events = dec.decode_datagram(PYMAVLINK_STREAM);
        let again: Vec<u8> = frames_of(&events)
            .iter()
            .flat_map(|f| {
                encode_frame(
                    f.header.version,
                    f.header.seq,
                    1,
                    1,
                    f.message.as_ref().unwrap(),
                )
                .unwrap()
            })
            .collect();
        assert_eq!(again, PYMAVLINK_STREAM);
    }

    #[test]
    fn raw_command_reads_command_int_and_ignores_other_messages() {
        let cmd = MavMessage::COMMAND_INT(COMMAND_INT_DATA {
            command: MavCmd::MAV_CMD_NAV_TAKEOFF,
            target_system: 1,
            target_component: 0,
            ..Default::default()
        });
        let bytes = encode_frame(MavlinkVersion::V2, 0, 255, 190, &cmd.into()).unwrap();
        let mut dec = FrameDecoder::new();
        let events = dec.decode_datagram(&bytes);
        let f = frames_of(&events)[0];
        assert_eq!(
            f.payload.len(),
            31,
            "trailing zeros trimmed: target_component is missing"
        );
        assert_eq!(
            f.raw_command(),
            Some(RawCommand {
                command: MavCmd::MAV_CMD_NAV_TAKEOFF as u16,
                target_system: 1,
                target_component: 0
            })
        );
        let hb = encode_frame(MavlinkVersion::V2, 0, 1, 1, &heartbeat(0)).unwrap();
        let events = dec.decode_datagram(&hb);
        assert_eq!(frames_of(&events)[0].raw_command(), None);
    }

    #[test]
    fn undecodable_payload_keeps_the_raw_frame() {
        // COMMAND_LONG with a command id the dialect does not know: the CRC is fine, the payload
        // does not decode, and the raw payload still carries the command at offset 28.
        let cmd = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            target_system: 1,
            target_component: 1,
            ..Default::default()
        });
        let mut bytes = encode_frame(MavlinkVersion::V2, 0, 255, 190, &cmd.into()).unwrap();
        let payload_len = bytes[1] as usize;
        bytes[10 + 28] = 0x39; // 0x7A39 = 31289, unknown
        bytes[10 + 29] = 0x7A;
        let crc = crc_x25(
            &bytes[1..10 + payload_len],
            crc_extra(COMMAND_LONG_DATA::ID).unwrap(),
        );
        bytes[10 + payload_len..10 + payload_len + 2].copy_from_slice(&crc.to_le_bytes());
        let mut dec = FrameDecoder::new();
        let events = dec.decode_datagram(&bytes);
        let f = frames_of(&events)[0];
        assert!(
            matches!(
                &f.message,
                Err(PayloadError::InvalidEnum { msg_id, value: 31289, .. })
                    if *msg_id == COMMAND_LONG_DATA::ID
            ),
            "{:?}",
            f.message
        );
        assert_eq!(u16::from_le_bytes([f.payload[28], f.payload[29]]), 31289);
        assert_eq!(
            f.raw_command(),
            Some(RawCommand {
                command: 31289,
                target_system: 1,
                target_component: 1
            })
        );
        assert_eq!(f.sender(), (255, 190));
        assert_eq!(dec.stats().undecodable, 1);
    }

    #[test]
    fn signed_frames_verify_once_and_tampering_or_no_signature_is_refused() {
        let key = Signer::key_from_passphrase("sightline");
        let tx = Signer::new(key, 7);
        let rx = Signer::new(key, 0);
        let mut enc = FrameEncoder::new(255, 190);
        let plain = enc.encode(&heartbeat(3)).unwrap();
        let signed = tx.sign(&plain);
        assert_eq!(signed.len(), plain.len() + SIGNATURE_LEN);
        let frame = |bytes: &[u8]| match FrameDecoder::new().decode_datagram(bytes).remove(0) {
            DecodeEvent::Frame(f) => *f,
            other => panic!("{other:?}"),
        };
        let f = frame(&signed);
        assert_eq!(f.to_bytes(), signed, "a frame re-serialises byte for byte");
        assert!(rx.accept(&f, 0));
        assert!(!rx.accept(&f, 0), "a replay is refused");
        assert!(!rx.accept(&frame(&plain), 0), "unsigned is refused");
        let later = frame(&tx.sign(&enc.encode(&heartbeat(4)).unwrap()));
        assert!(!Signer::new([9; 32], 0).accept(&later, 0), "wrong key");
        let mut bad = tx.sign(&enc.encode(&heartbeat(5)).unwrap());
        let n = bad.len();
        bad[n - 1] ^= 1; // the signature's last byte (the CRC still matches)
        assert!(!rx.accept(&frame(&bad), 0));
        assert!(rx.accept(&later, 0), "a newer frame is fine");
    }
}

//! `frame_decoder`: the MAVLink frame decoder with our dialect, on whole datagrams and on the
//! same bytes as a stream cut into chunks.
//!
//! Input: one control byte (bit 7: refuse MAVLink 1; bits 0-6 seed the chunk sizes), then the
//! bytes. Invariants:
//! - the stream, whatever its chunking, gives the same events and counters as the datagram;
//! - every frame re-encodes (`Frame::to_bytes`) to exactly the bytes it was decoded from, found
//!   in the input in stream order, and those bytes alone decode to the same frame;
//! - a decoded message serialises back to the frame's payload (compared after MAVLink 2's
//!   trailing-zero trimming, and over the message's own length: bytes past it belong to
//!   extension fields this dialect does not have, which a receiver ignores by the spec);
//! - the decoder's buffer holds at most one frame's worth of bytes after the input ended.

use mavlink::{MavlinkVersion, Message};
use sightline::mav::frame::{DecodeEvent, FrameDecoder, MAX_FRAME_LEN, SkipReason};

fn trim(b: &[u8]) -> &[u8] {
    let mut n = b.len();
    while n > 0 && b[n - 1] == 0 {
        n -= 1;
    }
    &b[..n]
}

fn find(hay: &[u8], needle: &[u8], from: usize) -> Option<usize> {
    if needle.is_empty() || hay.len() < from + needle.len() {
        return None;
    }
    (from..=hay.len() - needle.len()).find(|&i| &hay[i..i + needle.len()] == needle)
}

/// A frame's bytes and whether it decoded, or a skip's reason, length and message id.
pub type EventKey = (Vec<u8>, bool, Option<(SkipReason, usize, Option<u32>)>);

/// What identifies an event: a frame's bytes and whether its payload decoded (decoded messages
/// themselves do not compare: a NaN field is unequal to itself), or a skip's reason, length and id.
pub fn key(events: &[DecodeEvent]) -> Vec<EventKey> {
    events
        .iter()
        .map(|e| match e {
            DecodeEvent::Frame(f) => (f.to_bytes(), f.message.is_ok(), None),
            DecodeEvent::Skipped {
                reason,
                len,
                msg_id,
            } => (Vec::new(), false, Some((*reason, *len, *msg_id))),
        })
        .collect()
}

/// Events in short: a frame's message id and sequence number, a skip's reason and length.
fn summary(events: &[DecodeEvent]) -> Vec<String> {
    events
        .iter()
        .map(|e| match e {
            DecodeEvent::Frame(f) => format!("frame {}#{}", f.header.msg_id, f.header.seq),
            DecodeEvent::Skipped { reason, len, .. } => format!("{reason:?} {len}"),
        })
        .collect()
}

/// The target.
pub fn frame_decoder(data: &[u8]) {
    let Some((&ctl, bytes)) = data.split_first() else {
        return;
    };
    let accept_v1 = ctl & 0x80 == 0;

    let mut whole = FrameDecoder::new();
    whole.set_accept_v1(accept_v1);
    let events = whole.decode_datagram(bytes);

    // The same bytes as a stream, in chunks of 1..=64 bytes from a small LCG seeded by `ctl`.
    let mut stream = FrameDecoder::new();
    stream.set_accept_v1(accept_v1);
    let mut streamed = Vec::new();
    let mut state = u32::from(ctl & 0x7f).wrapping_mul(2_654_435_761) | 1;
    let mut at = 0;
    while at < bytes.len() {
        state = state.wrapping_mul(1_103_515_245).wrapping_add(12_345);
        let n = 1 + (state >> 16) as usize % 64;
        let end = (at + n).min(bytes.len());
        stream.push(&bytes[at..end]);
        streamed.extend(stream.drain_events());
        at = end;
        assert!(
            stream.buffered() <= bytes.len(),
            "the stream buffer holds {} bytes of a {}-byte input",
            stream.buffered(),
            bytes.len()
        );
    }
    stream.finish();
    streamed.extend(stream.drain_events());
    if key(&events) != key(&streamed) {
        panic!(
            "a datagram and the same bytes as a stream decode differently:\n datagram {:?}\n stream   {:?}",
            summary(&events),
            summary(&streamed)
        );
    }
    assert_eq!(whole.stats(), stream.stats(), "counters differ by chunking");
    assert!(
        stream.buffered() <= MAX_FRAME_LEN,
        "{} bytes left buffered after the end of the input",
        stream.buffered()
    );

    let mut cursor = 0;
    for e in &events {
        let DecodeEvent::Frame(f) = e else { continue };
        let wire = f.to_bytes();
        let Some(at) = find(bytes, &wire, cursor) else {
            panic!(
                "frame {:?} re-encodes to {wire:02x?}, not found in the input after offset {cursor}",
                f.header
            );
        };
        cursor = at + wire.len();
        let mut alone = FrameDecoder::new();
        alone.set_accept_v1(accept_v1);
        match alone.decode_datagram(&wire).as_slice() {
            [DecodeEvent::Frame(g)] => assert!(
                g.header == f.header
                    && g.payload == f.payload
                    && g.signature == f.signature
                    && g.message.is_ok() == f.message.is_ok(),
                "a frame's own bytes decode differently: {:?}",
                f.header
            ),
            other => panic!("a frame's own bytes {wire:02x?} decode to {other:?}"),
        }
        if let Ok(m) = &f.message {
            assert_eq!(
                m.message_id(),
                f.header.msg_id,
                "decoded as another message"
            );
            let mut buf = [0u8; 255];
            let n = m.ser(f.header.version, &mut buf);
            let received = &f.payload[..f.payload.len().min(n)];
            assert_eq!(
                trim(&buf[..n]),
                trim(received),
                "message {} (id {}) re-serialises to another payload",
                m.message_name(),
                f.header.msg_id
            );
            if f.header.version == MavlinkVersion::V1 {
                assert!(f.header.msg_id <= 255, "a MAVLink 1 frame with a 3-byte id");
            }
        }
    }
}

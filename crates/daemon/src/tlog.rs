//! Telemetry logs in the format pymavlink and MAVProxy write (`.tlog`): each frame as received
//! or sent, preceded by an 8-byte big-endian timestamp in microseconds.

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use super::DaemonError;
use sightline_mavlink::frame::{Frame, FrameDecoder, IFLAG_SIGNED, SIGNATURE_LEN, STX_V1, STX_V2};

/// Appends frames to a `.tlog`.
pub struct TlogWriter {
    path: PathBuf,
    out: BufWriter<std::fs::File>,
}

impl TlogWriter {
    /// Creates (truncates) `path`.
    pub fn create(path: &Path) -> Result<Self, DaemonError> {
        let f = std::fs::File::create(path).map_err(|source| DaemonError::Tlog {
            path: path.display().to_string(),
            source,
        })?;
        Ok(TlogWriter {
            path: path.to_path_buf(),
            out: BufWriter::new(f),
        })
    }

    /// Records one frame's bytes at `time_us`.
    pub fn write(&mut self, time_us: u64, bytes: &[u8]) -> Result<(), DaemonError> {
        self.out
            .write_all(&time_us.to_be_bytes())
            .and_then(|_| self.out.write_all(bytes))
            .map_err(|source| DaemonError::Tlog {
                path: self.path.display().to_string(),
                source,
            })
    }

    /// Flushes to the file.
    pub fn flush(&mut self) -> Result<(), DaemonError> {
        self.out.flush().map_err(|source| DaemonError::Tlog {
            path: self.path.display().to_string(),
            source,
        })
    }
}

/// One record of a tlog.
#[derive(Clone, Debug, PartialEq)]
pub struct TlogRecord {
    /// Its timestamp (µs).
    pub time_us: u64,
    /// The frame.
    pub frame: Frame,
}

/// Reads a whole tlog: every frame with a good checksum and its timestamp. Bytes that do not
/// form a frame after a timestamp are skipped frame by frame (counted in the second value).
pub fn read(bytes: &[u8]) -> (Vec<TlogRecord>, u64) {
    let mut out = Vec::new();
    let mut skipped = 0;
    let mut i = 0;
    while i + 8 < bytes.len() {
        let t = u64::from_be_bytes(bytes[i..i + 8].try_into().expect("8 bytes"));
        let rest = &bytes[i + 8..];
        let len = match rest.first() {
            Some(&STX_V2) if rest.len() >= 3 => {
                let signed = rest[2] & IFLAG_SIGNED != 0;
                // Header, payload, checksum, and the signature when flagged.
                10 + usize::from(rest[1]) + 2 + if signed { SIGNATURE_LEN } else { 0 }
            }
            Some(&STX_V1) if rest.len() >= 2 => 6 + usize::from(rest[1]) + 2,
            _ => {
                skipped += 1;
                i += 1;
                continue;
            }
        };
        if rest.len() < len {
            skipped += 1;
            break;
        }
        let mut dec = FrameDecoder::new();
        dec.set_accept_v1(true);
        // Only a frame that starts right after the timestamp is this record's: a valid frame
        // found further inside the claimed span would be filed under the wrong timestamp and
        // the bytes after the span skipped (found by fuzzing, see tests/fuzz_corpus.rs).
        let frame = match dec.decode_datagram(&rest[..len]).into_iter().next() {
            Some(sightline_mavlink::frame::DecodeEvent::Frame(f)) => Some(*f),
            _ => None,
        };
        match frame {
            Some(frame) => {
                out.push(TlogRecord { time_us: t, frame });
                i += 8 + len;
            }
            None => {
                skipped += 1;
                i += 1;
            }
        }
    }
    (out, skipped)
}

/// Reads a tlog file.
pub fn load(path: &Path) -> Result<(Vec<TlogRecord>, u64), DaemonError> {
    let bytes = std::fs::read(path).map_err(|source| DaemonError::Tlog {
        path: path.display().to_string(),
        source,
    })?;
    Ok(read(&bytes))
}

#[cfg(test)]
mod tests {
    use super::*;
    use sightline_mavlink::dialect::{HEARTBEAT_DATA, MavMessage};
    use sightline_mavlink::frame::{DecodeEvent, FrameEncoder};

    #[test]
    fn frames_round_trip_through_a_tlog() {
        let mut enc = FrameEncoder::new(1, 1);
        let mut dec = FrameDecoder::new();
        let mut bytes = Vec::new();
        let mut frames = Vec::new();
        for i in 0..5u32 {
            let m: sightline_mavlink::dialect::DialectMessage =
                MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: i,
                    ..Default::default()
                })
                .into();
            let b = enc.encode(&m).unwrap();
            let f = match dec.decode_datagram(&b).pop() {
                Some(DecodeEvent::Frame(f)) => *f,
                other => panic!("{other:?}"),
            };
            assert_eq!(f.to_bytes(), b, "received bytes are reproduced exactly");
            bytes.extend_from_slice(&(1000 * u64::from(i)).to_be_bytes());
            bytes.extend_from_slice(&b);
            frames.push(f);
        }
        bytes.extend_from_slice(&[0, 1, 2]);
        let (recs, skipped) = read(&bytes);
        assert_eq!(recs.len(), 5);
        assert_eq!(recs[3].time_us, 3000);
        assert_eq!(recs[3].frame, frames[3]);
        assert_eq!(skipped, 0);

        // A corrupted byte in the third frame's payload and the last frame cut short: the
        // other frames are kept, the bad ones skipped and counted.
        let rec = 8 + frames[0].to_bytes().len();
        let mut bad = bytes[..5 * rec].to_vec();
        bad[2 * rec + 8 + 12] ^= 0x55;
        bad.truncate(5 * rec - 4);
        let (recs, skipped) = read(&bad);
        let kept: Vec<u64> = recs.iter().map(|r| r.time_us).collect();
        assert_eq!(kept, vec![0, 1000, 3000], "{kept:?}");
        assert!(skipped >= 2, "{skipped}");
    }
}

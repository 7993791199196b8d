//! `tlog_reader`: the tlog reader (`daemon::tlog::read`, what `sightline replay` reads).
//!
//! Invariants: no panic; every record is its 8-byte big-endian timestamp followed by exactly the
//! bytes its frame re-encodes to, found in the input in order; writing the records again and
//! reading that gives the same records with nothing skipped.

use sightline::daemon::tlog::read;

/// The target.
pub fn tlog_reader(data: &[u8]) {
    let (records, _skipped) = read(data);
    let mut cursor = 0;
    let mut rewritten = Vec::new();
    for rec in &records {
        let mut bytes = rec.time_us.to_be_bytes().to_vec();
        bytes.extend_from_slice(&rec.frame.to_bytes());
        let at = (cursor..=data.len().saturating_sub(bytes.len()))
            .find(|&i| data[i..].starts_with(&bytes))
            .unwrap_or_else(|| {
                panic!(
                    "record at {} µs ({:?}) is not in the input after offset {cursor}",
                    rec.time_us, rec.frame.header
                )
            });
        cursor = at + bytes.len();
        rewritten.extend_from_slice(&bytes);
    }
    let (again, skipped) = read(&rewritten);
    assert_eq!(skipped, 0, "a rewritten tlog has skipped bytes");
    assert_eq!(
        again.len(),
        records.len(),
        "a rewritten tlog holds another number of records"
    );
    for (i, (a, b)) in again.iter().zip(&records).enumerate() {
        let same = a.time_us == b.time_us
            && a.frame.to_bytes() == b.frame.to_bytes()
            && a.frame.message.is_ok() == b.frame.message.is_ok();
        assert!(
            same,
            "record {i} reads differently once rewritten: {:?} vs {:?}",
            a.frame.header, b.frame.header
        );
    }
}

//! The bodies of the fuzz targets, with the invariants they assert. Included with `#[path]` by
//! every target in `fuzz/fuzz_targets/` (nightly, cargo-fuzz) and by `tests/fuzz_corpus.rs`
//! (stable, replays `fuzz/corpus/<target>/`), so the corpus replay checks exactly what the
//! fuzzer checked. A broken invariant is a panic with a message saying which.

pub mod config;
pub mod daemon;
pub mod frames;
pub mod graph;
pub mod mission;
pub mod ops;
pub mod tlog;

pub use config::config_files;
pub use daemon::daemon_inbound;
pub use frames::frame_decoder;
pub use graph::graph_reader;
pub use mission::{mission_client, mission_server};
pub use tlog::tlog_reader;

/// A target's body.
pub type Target = fn(&[u8]);

/// Every target by the name of its corpus folder, for the replay.
pub const TARGETS: &[(&str, Target)] = &[
    ("frame_decoder", frame_decoder),
    ("mission_server", mission_server),
    ("mission_client", mission_client),
    ("daemon_inbound", daemon_inbound),
    ("graph_reader", graph_reader),
    ("config_files", config_files),
    ("tlog_reader", tlog_reader),
];

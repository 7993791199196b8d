//! The thesis experiment (docs/design.md §5): SLAM leg, candidates, three cases, tables and
//! figures.
//!
//! - [`config`]: scenario files (`config/scenarios/*.toml`), validated.
//! - [`sim`]: "reality" — ground truth, seeded measurements, a hard-cone front end.
//! - [`experiment`]: the cases `slam`, `ideal` and `viewpoint` on every candidate.
//! - [`report`]: the table and the JSON; [`figures`] and [`svg`]: the figures.

pub mod config;
pub mod error;
pub mod experiment;
pub mod figures;
pub mod report;
pub mod sim;
pub mod svg;

pub use config::ScenarioConfig;
pub use error::ScenarioError;
pub use experiment::{Options, run};
pub use report::ScenarioReport;

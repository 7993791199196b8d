//! The thesis experiment (DESIGN §5): SLAM leg, candidates, three cases, tables and figures.

pub mod config;
pub mod error;
pub mod report;
pub mod sim;
pub mod svg;
pub mod truth;

pub use config::ScenarioConfig;
pub use error::ScenarioError;

//! The file layer's error type.

use std::path::PathBuf;

use crate::estimation::{EstimationError, Key};

/// Everything that can go wrong reading or writing graph and trajectory files.
#[derive(Debug, thiserror::Error)]
pub enum IoError {
    /// The file could not be opened or read.
    #[error("{}: cannot read: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The file could not be created or written.
    #[error("{}: cannot write: {source}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// A line does not hold what its record type needs.
    #[error("{file}:{line}: {record}: expected {expected}, found {found}")]
    Parse {
        /// The file's name as given.
        file: String,
        /// 1-based line number.
        line: usize,
        /// The record tag (`EDGE_SE2`, ...), or `line` when the tag itself is the problem.
        record: String,
        /// What the record needs there.
        expected: String,
        /// What the line holds instead.
        found: String,
    },
    /// A well-formed record that cannot be turned into a variable or factor (a missing vertex,
    /// a mixed-up variable type).
    #[error("{file}:{line}: {message}")]
    Semantic {
        /// The file's name as given.
        file: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// The estimation layer rejected a value, noise model or factor built from the file.
    #[error("{context}: {source}")]
    Estimation {
        /// Where in the file or which operation.
        context: String,
        /// The estimation layer's error.
        source: EstimationError,
    },
    /// A value cannot be written in the requested format (e.g. a UAV pose into g2o).
    #[error("cannot write {key} ({type_name}) as {format}")]
    Unsupported {
        /// The variable.
        key: Key,
        /// Its type.
        type_name: &'static str,
        /// The output format.
        format: &'static str,
    },
}

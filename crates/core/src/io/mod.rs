//! Graph and trajectory files: g2o, GTSAM plain formats, TUM.
//!
//! Reading is two steps: [`reader`] turns text into a [`GraphFile`] (records with line numbers,
//! noise already in GTSAM's form), then [`Dataset`] builds the variables and factors. Writing
//! goes back from a [`GraphFile`] whose values were replaced by an estimate. [`pipeline`] solves
//! a dataset end to end (gauge prior, batch, staged or incremental, marginal), for the CLI and
//! the benchmark.

pub mod dataset;
pub mod error;
pub mod pipeline;
pub mod reader;
pub mod records;
pub mod writer;

pub use dataset::Dataset;
pub use error::IoError;
pub use reader::{parse_graph, read_graph_file};
pub use records::{Edge, GraphFile, Measurement, Se2, Se3, Vertex, VertexSource, VertexValue};
pub use writer::{with_values, write_g2o, write_tum};

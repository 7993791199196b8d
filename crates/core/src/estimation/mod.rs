//! The estimation core: variables, factors, the sparse smoother and marginals. Pure: no I/O,
//! no clocks, no global state.

pub mod error;
pub mod factor;
pub mod factors;
pub mod geometry;
pub mod key;
pub mod manifold;
pub mod values;

pub use error::EstimationError;
pub use factor::{
    Factor, Graph, LinearFactor, NoiseModel, NoiseModelFactor, Residual, RobustKernel,
};
pub use geometry::{Point2, Point3, Pose2, Pose3, Rot3, UavPose, wrap_angle};
pub use key::{Key, KeyKind};
pub use manifold::Manifold;
pub use values::{Values, Variable, VariableType};
pub mod linear;
pub mod marginals;
pub mod smoother;
pub mod solver;
// The seeded landmark flight of the unit tests and `bench smoother`: a fixture, not the API.
#[cfg(any(test, feature = "bench-fixtures"))]
#[doc(hidden)]
pub mod synthetic;
// Jacobian checks, manifold laws and seeded random values for the unit tests: not part of the
// library's API.
#[cfg(test)]
pub(crate) mod testing;

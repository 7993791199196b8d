//! SE(2) with GTSAM's Pose2 chart.

use nalgebra::DVector;

use crate::estimation::manifold::Manifold;

/// A planar pose: position (x, y) and heading θ. Tangent `[x, y, θ]` (GTSAM order).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose2 {
    /// x, metres.
    pub x: f64,
    /// y, metres.
    pub y: f64,
    /// heading, radians, in (−π, π].
    pub theta: f64,
}

impl Manifold for Pose2 {
    const DIM: usize = 3;
    fn retract(&self, _d: &[f64]) -> Self {
        todo!("geometry helper: Pose2 Expmap retraction")
    }
    fn local(&self, _other: &Self) -> DVector<f64> {
        todo!("geometry helper: Pose2 Logmap")
    }
}

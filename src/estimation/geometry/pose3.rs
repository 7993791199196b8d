//! SE(3) with GTSAM's Pose3 chart (rotation first, exponential map).

use nalgebra::{DVector, Rotation3, Vector3};

use crate::estimation::manifold::Manifold;

/// A rotation in SO(3).
pub type Rot3 = Rotation3<f64>;

/// A 3-D pose `T_world_body`. Tangent `[rx, ry, rz, tx, ty, tz]` (GTSAM order).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose3 {
    /// Rotation body → world.
    pub rotation: Rot3,
    /// Body origin in the world frame.
    pub translation: Vector3<f64>,
}

impl Manifold for Pose3 {
    const DIM: usize = 6;
    fn retract(&self, _d: &[f64]) -> Self {
        todo!("geometry helper: Pose3 Expmap retraction")
    }
    fn local(&self, _other: &Self) -> DVector<f64> {
        todo!("geometry helper: Pose3 Logmap")
    }
}

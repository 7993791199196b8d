//! Measurement models: priors, between factors, bearing–range and range–azimuth–elevation.
//!
//! Every residual has analytic Jacobians (checked against central differences in the tests with
//! `estimation::testing::check_residual_jacobians`, a test-only module). The constructors below
//! wrap a residual and its noise in a [`NoiseModelFactor`] and check that their dimensions agree.

mod between;
mod pose2;
mod pose3;
mod prior;
mod uav;

use nalgebra::{DMatrix, SMatrix};

pub use between::{Between, BetweenGroup, BetweenPose2, BetweenPose3};
pub use pose2::{BearingRange2D, predict_bearing_range_2d};
pub use pose3::{
    BearingRange3D, bearing_range_covariance_from_point, bearing_range_noise_from_point_information,
};
pub use prior::PriorFactor;
pub use uav::{
    BetweenUav, RaeFrame, RaeLinearization, RaePrediction, RangeAzEl, RangeAzimuthElevation,
    predict_between_uav, predict_range_azimuth_elevation,
};

use crate::estimation::error::EstimationError;
use crate::estimation::factor::{NoiseModel, NoiseModelFactor};
use crate::estimation::geometry::{CameraExtrinsic, LocalJacobian, Pose2, Pose3, UavDelta, Unit3};
use crate::estimation::key::Key;
use crate::estimation::values::VariableType;

/// Writes Jacobian block `idx`, reusing the buffer already there when it has the right shape
/// (callers fill blocks `0, 1, …` in order, then truncate).
pub(crate) fn put_jacobian<const R: usize, const C: usize>(
    jac: &mut Vec<DMatrix<f64>>,
    idx: usize,
    m: &SMatrix<f64, R, C>,
) {
    if let Some(slot) = jac.get_mut(idx) {
        if slot.shape() == (R, C) {
            slot.copy_from(m);
        } else {
            *slot = DMatrix::from_column_slice(R, C, m.as_slice());
        }
    } else {
        debug_assert_eq!(jac.len(), idx, "Jacobian blocks must be written in order");
        jac.push(DMatrix::from_column_slice(R, C, m.as_slice()));
    }
}

/// A prior on `key` at `value` (any variable type), error `Local(value, x)`.
pub fn prior<T: VariableType + LocalJacobian>(
    key: Key,
    value: T,
    noise: NoiseModel,
) -> Result<NoiseModelFactor<PriorFactor<T>>, EstimationError> {
    NoiseModelFactor::new(PriorFactor::new(key, value), noise)
}

/// The UAV odometry factor from `from` to `to` (noise in `[dx, dy, dz, dψ]`, heading frame).
pub fn between_uav(
    from: Key,
    to: Key,
    measured: UavDelta,
    noise: NoiseModel,
) -> Result<NoiseModelFactor<BetweenUav>, EstimationError> {
    NoiseModelFactor::new(BetweenUav::new(from, to, measured), noise)
}

/// The camera's range–azimuth–elevation observation of `landmark` from `pose` (noise in
/// `[range_m, azimuth_rad, elevation_rad]`).
pub fn range_azimuth_elevation(
    pose: Key,
    landmark: Key,
    measured: RangeAzEl,
    camera: CameraExtrinsic,
    noise: NoiseModel,
) -> Result<NoiseModelFactor<RangeAzimuthElevation>, EstimationError> {
    if ![
        measured.range_m,
        measured.azimuth_rad,
        measured.elevation_rad,
    ]
    .iter()
    .all(|v| v.is_finite())
    {
        return Err(EstimationError::BadMeasurement {
            kind: "range-azimuth-elevation",
            pose,
            landmark,
            problem: "not finite",
        });
    }
    NoiseModelFactor::new(
        RangeAzimuthElevation::new(pose, landmark, measured, camera),
        noise,
    )
}

/// GTSAM's `BetweenFactor<Pose2>` from `from` to `to` (noise in `[x, y, θ]`).
pub fn between_pose2(
    from: Key,
    to: Key,
    measured: Pose2,
    noise: NoiseModel,
) -> Result<NoiseModelFactor<BetweenPose2>, EstimationError> {
    NoiseModelFactor::new(BetweenPose2::new(from, to, measured), noise)
}

/// GTSAM's `BetweenFactor<Pose3>` from `from` to `to` (noise in `[rx, ry, rz, tx, ty, tz]`).
pub fn between_pose3(
    from: Key,
    to: Key,
    measured: Pose3,
    noise: NoiseModel,
) -> Result<NoiseModelFactor<BetweenPose3>, EstimationError> {
    NoiseModelFactor::new(BetweenPose3::new(from, to, measured), noise)
}

/// GTSAM's `BearingRangeFactor2D` of `landmark` (Point2) from `pose` (Pose2), noise in
/// `[bearing_rad, range_m]`.
pub fn bearing_range_2d(
    pose: Key,
    landmark: Key,
    bearing_rad: f64,
    range_m: f64,
    noise: NoiseModel,
) -> Result<NoiseModelFactor<BearingRange2D>, EstimationError> {
    if !(bearing_rad.is_finite() && range_m.is_finite()) {
        return Err(EstimationError::BadMeasurement {
            kind: "bearing-range",
            pose,
            landmark,
            problem: "bearing or range not finite",
        });
    }
    NoiseModelFactor::new(
        BearingRange2D::new(pose, landmark, bearing_rad, range_m),
        noise,
    )
}

/// GTSAM's `BearingRangeFactor3D` of `landmark` (Point3) from `pose` (Pose3), noise in
/// `[bearing tangent (2), range_m]`.
pub fn bearing_range_3d(
    pose: Key,
    landmark: Key,
    bearing: Unit3,
    range_m: f64,
    noise: NoiseModel,
) -> Result<NoiseModelFactor<BearingRange3D>, EstimationError> {
    if !range_m.is_finite() {
        return Err(EstimationError::BadMeasurement {
            kind: "bearing-range",
            pose,
            landmark,
            problem: "range not finite",
        });
    }
    NoiseModelFactor::new(BearingRange3D::new(pose, landmark, bearing, range_m), noise)
}

#[cfg(test)]
mod tests;

//! Planar factors: GTSAM's `BearingRangeFactor2D` (the between factor is `between::Between`).

use nalgebra::{DMatrix, DVector, Matrix1x2, Matrix1x3, Matrix2, Matrix2x3, Vector2};

use super::put_jacobian;
use crate::estimation::error::EstimationError;
use crate::estimation::factor::Residual;
use crate::estimation::geometry::{Point2, Pose2, wrap_angle};
use crate::estimation::key::Key;
use crate::estimation::values::Values;

/// GTSAM's `BearingRangeFactor2D` (Pose2 → Point2): `r = [wrap(b̂ − b), r̂ − r]`, the predicted
/// bearing `b̂ = atan2(d_y, d_x)` and range `r̂ = ‖d‖` of `d = Rᵀ(l − t)` in the body frame.
#[derive(Clone, Debug, PartialEq)]
pub struct BearingRange2D {
    keys: [Key; 2],
    /// Measured bearing, radians, body frame, positive left.
    pub bearing_rad: f64,
    /// Measured range, metres.
    pub range_m: f64,
}

impl BearingRange2D {
    /// A bearing–range measurement of `landmark` from `pose`.
    pub fn new(pose: Key, landmark: Key, bearing_rad: f64, range_m: f64) -> Self {
        BearingRange2D {
            keys: [pose, landmark],
            bearing_rad,
            range_m,
        }
    }
}

/// Predicted bearing and range of `l` from `x`, with Jacobians `(∂/∂δ_pose [2×3], ∂/∂l [2×2])`,
/// or `None` when the point is at the pose's origin.
pub fn predict_bearing_range_2d(
    x: &Pose2,
    l: &Vector2<f64>,
) -> Option<(f64, f64, Matrix2x3<f64>, Matrix2<f64>)> {
    let d = x.transform_to(l);
    let rho2 = d.norm_squared();
    let r = rho2.sqrt();
    if r.is_nan() || r <= 1e-12 {
        return None;
    }
    let rt = x.rotation_matrix().transpose();
    // ∂d/∂δ = [−I, (d_y, −d_x)] for x·Exp(δ).
    let dd_dx = Matrix2x3::new(-1.0, 0.0, d.y, 0.0, -1.0, -d.x);
    let db = Matrix1x2::new(-d.y / rho2, d.x / rho2);
    let dr = Matrix1x2::new(d.x / r, d.y / r);
    let hb: Matrix1x3<f64> = db * dd_dx;
    let hr: Matrix1x3<f64> = dr * dd_dx;
    let h_pose = Matrix2x3::from_rows(&[hb, hr]);
    let h_l = Matrix2::from_rows(&[db * rt, dr * rt]);
    Some((d.y.atan2(d.x), r, h_pose, h_l))
}

impl Residual for BearingRange2D {
    fn keys(&self) -> &[Key] {
        &self.keys
    }

    fn dim(&self) -> usize {
        2
    }

    fn evaluate(
        &self,
        values: &Values,
        jacobians: Option<&mut Vec<DMatrix<f64>>>,
    ) -> Result<DVector<f64>, EstimationError> {
        let x: &Pose2 = values.get(self.keys[0])?;
        let l: &Point2 = values.get(self.keys[1])?;
        let (b, r, hp, hl) =
            predict_bearing_range_2d(x, &l.0).ok_or(EstimationError::NonFinite {
                what: "bearing-range 2D: landmark at the pose's origin (bearing undefined)",
                near: Some(self.keys[1]),
            })?;
        if let Some(jac) = jacobians {
            put_jacobian(jac, 0, &hp);
            put_jacobian(jac, 1, &hl);
            jac.truncate(2);
        }
        Ok(DVector::from_column_slice(&[
            wrap_angle(b - self.bearing_rad),
            r - self.range_m,
        ]))
    }
}

//! 3-D factors: GTSAM's `BearingRangeFactor3D`, and the covariance
//! propagation GTSAM applies when it reads g2o's `EDGE_SE3_TRACKXYZ` as a bearing–range factor.

use nalgebra::{DMatrix, DVector, Matrix2x3, Matrix3, Matrix3x6, Vector3};

use super::put_jacobian;
use crate::estimation::error::EstimationError;
use crate::estimation::factor::{NoiseModel, Residual};
use crate::estimation::geometry::{Point3, Pose3, Unit3};
use crate::estimation::key::Key;
use crate::estimation::values::Values;

/// GTSAM's `BearingRangeFactor3D` (Pose3 → Point3): with `p = Rᵀ(l − t)` the landmark in the body
/// frame and `n̂ = p/‖p‖`, `r = [−n̂.localCoordinates(bearing), ‖p‖ − range]` (GTSAM's
/// `ExpressionFactor` error `−Local(h(x), z)`: the bearing part lives in the tangent space of the
/// *predicted* direction, its norm is the angle between predicted and measured directions).
///
/// The Jacobians are the exact derivatives of that error, including the change of the predicted
/// direction's tangent basis. GTSAM linearises with the derivative of the prediction alone,
/// `B(n̂)ᵀ·∂n̂`, which is exact only at zero bearing error; on
/// `known_landmark_localization_20.g2o` the two reach the same chi2 to 3.5e-12 relative and the
/// same final-pose marginal to 1.9e-6 (Frobenius, relative), measured with the gtsam 4.3.0 wheel.
#[derive(Clone, Debug, PartialEq)]
pub struct BearingRange3D {
    keys: [Key; 2],
    /// Measured direction of the landmark in the body frame.
    pub bearing: Unit3,
    /// Measured range, metres.
    pub range_m: f64,
}

impl BearingRange3D {
    /// A bearing–range measurement of `landmark` from `pose`.
    pub fn new(pose: Key, landmark: Key, bearing: Unit3, range_m: f64) -> Self {
        BearingRange3D {
            keys: [pose, landmark],
            bearing,
            range_m,
        }
    }

    /// The measurement of a body-frame point `m_body` (as g2o's `EDGE_SE3_TRACKXYZ` stores it).
    pub fn from_point(
        pose: Key,
        landmark: Key,
        m_body: &Vector3<f64>,
    ) -> Result<Self, EstimationError> {
        let bearing = Unit3::from_point(m_body).ok_or(EstimationError::BadMeasurement {
            kind: "bearing-range",
            pose,
            landmark,
            problem: "the measured point has no direction (zero or not finite)",
        })?;
        Ok(BearingRange3D::new(pose, landmark, bearing, m_body.norm()))
    }
}

impl Residual for BearingRange3D {
    fn keys(&self) -> &[Key] {
        &self.keys
    }

    fn dim(&self) -> usize {
        3
    }

    fn evaluate(
        &self,
        values: &Values,
        jacobians: Option<&mut Vec<DMatrix<f64>>>,
    ) -> Result<DVector<f64>, EstimationError> {
        let x: &Pose3 = values.get(self.keys[0])?;
        let l: &Point3 = values.get(self.keys[1])?;
        let near = Some(self.keys[1]);
        let (p, dp_dx, dp_dl) = x.transform_to_with_jacobians(&l.0);
        let r = p.norm();
        let pred =
            Unit3::from_point(&p)
                .filter(|_| r > 1e-12)
                .ok_or(EstimationError::NonFinite {
                    what: "bearing-range 3D: landmark at the pose's origin",
                    near,
                })?;
        const OPPOSITE: &str = "bearing-range 3D: predicted bearing opposite to the measured one";
        let eb = pred
            .local_coordinates(&self.bearing)
            .ok_or(EstimationError::NonFinite {
                what: OPPOSITE,
                near,
            })?;
        if let Some(jac) = jacobians {
            let n = pred.unit_vector();
            let dn_dp: Matrix3<f64> = (Matrix3::identity() - n * n.transpose()) / r;
            let de_dn: Matrix2x3<f64> = pred
                .negative_local_coordinates_jacobian(&self.bearing)
                .ok_or(EstimationError::NonFinite {
                    what: OPPOSITE,
                    near,
                })?;
            let mut de_dp = Matrix3::zeros();
            de_dp
                .fixed_view_mut::<2, 3>(0, 0)
                .copy_from(&(de_dn * dn_dp));
            de_dp.fixed_view_mut::<1, 3>(2, 0).copy_from(&n.transpose());
            let hx: Matrix3x6<f64> = de_dp * dp_dx;
            let hl: Matrix3<f64> = de_dp * dp_dl;
            put_jacobian(jac, 0, &hx);
            put_jacobian(jac, 1, &hl);
            jac.truncate(2);
        }
        Ok(DVector::from_column_slice(&[
            -eb.x,
            -eb.y,
            r - self.range_m,
        ]))
    }
}

/// The first-order covariance of (bearing tangent, range) for a point measured at `m_body` with
/// covariance `sigma_p` (GTSAM's reading of `EDGE_SE3_TRACKXYZ`): `Σ_br = J Σ_p Jᵀ` with
/// `J = [Bᵀ/‖m‖; mᵀ/‖m‖]`, `B = Unit3(m).basis()`.
pub fn bearing_range_covariance_from_point(
    m_body: &Vector3<f64>,
    sigma_p: &Matrix3<f64>,
) -> Result<Matrix3<f64>, EstimationError> {
    let u = Unit3::from_point(m_body).ok_or(EstimationError::InvalidParameter {
        name: "m_body (norm)",
        value: m_body.norm(),
        requirement: "finite and > 0 (a point with a direction)",
    })?;
    let norm = m_body.norm();
    let b = u.basis();
    let mut j = Matrix3::zeros();
    j.fixed_view_mut::<2, 3>(0, 0)
        .copy_from(&(b.transpose() / norm));
    j.fixed_view_mut::<1, 3>(2, 0)
        .copy_from(&(m_body.transpose() / norm));
    Ok(j * sigma_p * j.transpose())
}

/// The noise model of a [`BearingRange3D`] built from a point measurement `m_body` and its 3×3
/// information matrix (g2o's `EDGE_SE3_TRACKXYZ`), by [`bearing_range_covariance_from_point`].
pub fn bearing_range_noise_from_point_information(
    m_body: &Vector3<f64>,
    information: &Matrix3<f64>,
) -> Result<NoiseModel, EstimationError> {
    let sigma_p = information
        .cholesky()
        .ok_or(EstimationError::NotPositiveDefiniteInput {
            what: "point information matrix",
        })?
        .inverse();
    let s = bearing_range_covariance_from_point(m_body, &sigma_p)?;
    NoiseModel::from_covariance(DMatrix::from_column_slice(3, 3, s.as_slice()))
}

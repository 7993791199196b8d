//! SO(3) helpers: hat, Exp, Log and the right Jacobian with its inverse, stable near 0 and π.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

/// Below this rotation angle the closed forms are replaced by their Taylor series.
const SERIES_ANGLE: f64 = 0.05;

/// The skew-symmetric matrix `[w]×` with `[w]× v = w × v`.
pub fn hat(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// `sin θ/θ`, `(1 − cos θ)/θ²`, `(θ − sin θ)/θ³` for `θ² = theta2`.
pub(crate) fn so3_coefficients(theta2: f64) -> (f64, f64, f64) {
    if theta2 < SERIES_ANGLE * SERIES_ANGLE {
        let t2 = theta2;
        let t4 = t2 * t2;
        (
            1.0 - t2 / 6.0 + t4 / 120.0 - t4 * t2 / 5040.0,
            0.5 - t2 / 24.0 + t4 / 720.0 - t4 * t2 / 40320.0,
            1.0 / 6.0 - t2 / 120.0 + t4 / 5040.0 - t4 * t2 / 362880.0,
        )
    } else {
        let theta = theta2.sqrt();
        let (s, c) = theta.sin_cos();
        (
            s / theta,
            (1.0 - c) / theta2,
            (theta - s) / (theta2 * theta),
        )
    }
}

/// The exponential map `so(3) → SO(3)` (Rodrigues).
pub fn exp(w: &Vector3<f64>) -> Rotation3<f64> {
    let (a, b, _) = so3_coefficients(w.norm_squared());
    let k = hat(w);
    Rotation3::from_matrix_unchecked(Matrix3::identity() + k * a + k * k * b)
}

/// The unit quaternion of a rotation matrix, normalised. nalgebra's `from_rotation_matrix`
/// trusts its input to be orthonormal and returns a quaternion of norm ≠ 1 when it is not;
/// converting that back gives a matrix further from SO(3), so drift compounds (on sphere2500
/// fed pose by pose it grew from rounding to an orthonormality error of 0.9 in 200 poses).
pub fn quaternion_of(r: &Rotation3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::new_normalize(UnitQuaternion::from_rotation_matrix(r).into_inner())
}

/// A rotation within the drift of `r` (through its normalised quaternion): removes rounding
/// drift before it compounds.
pub fn orthonormalized(r: &Rotation3<f64>) -> Rotation3<f64> {
    quaternion_of(r).to_rotation_matrix()
}

/// The logarithm map `SO(3) → so(3)`, angle in [0, π]. Goes through the unit quaternion
/// (Shepperd's method in nalgebra), which stays accurate near 0 and near π where the
/// trace-based formula loses digits.
pub fn log(r: &Rotation3<f64>) -> Vector3<f64> {
    let q = UnitQuaternion::from_rotation_matrix(r);
    let (mut w, mut v) = (q.scalar(), q.vector().into_owned());
    if w < 0.0 {
        // q and −q are the same rotation; the one with w ≥ 0 has angle ≤ π.
        w = -w;
        v = -v;
    }
    let n = v.norm();
    // θ = 2·atan2(n, w); ω = θ/n · v, with the series 2/w·(1 − n²/(3w²)) for small n.
    let scale = if n < 1e-8 {
        2.0 / w * (1.0 - n * n / (3.0 * w * w))
    } else {
        2.0 * n.atan2(w) / n
    };
    v * scale
}

/// The right Jacobian `J_r(w)`: `Exp(w + δ) ≈ Exp(w)·Exp(J_r(w) δ)`.
pub fn right_jacobian(w: &Vector3<f64>) -> Matrix3<f64> {
    let (_, b, c) = so3_coefficients(w.norm_squared());
    let k = hat(w);
    Matrix3::identity() - k * b + k * k * c
}

/// The left Jacobian `J_l(w) = J_r(−w)`: also the `V` of SE(3)'s exponential map.
pub fn left_jacobian(w: &Vector3<f64>) -> Matrix3<f64> {
    right_jacobian(&(-w))
}

/// `1/θ² − (1 + cos θ)/(2θ sin θ)`, written with `cot(θ/2)` so it stays finite at θ = π.
fn inverse_coefficient(theta2: f64) -> f64 {
    if theta2 < SERIES_ANGLE * SERIES_ANGLE {
        1.0 / 12.0 + theta2 / 720.0 + theta2 * theta2 / 30240.0
    } else {
        let theta = theta2.sqrt();
        let h = 0.5 * theta;
        1.0 / theta2 - h.cos() / (h.sin() * 2.0 * theta)
    }
}

/// The inverse right Jacobian `J_r⁻¹(w)`: `Log(Exp(w)·Exp(δ)) ≈ w + J_r⁻¹(w) δ`.
pub fn right_jacobian_inverse(w: &Vector3<f64>) -> Matrix3<f64> {
    let k = hat(w);
    Matrix3::identity() + k * 0.5 + k * k * inverse_coefficient(w.norm_squared())
}

/// The inverse left Jacobian `J_l⁻¹(w) = J_r⁻¹(−w)`.
pub fn left_jacobian_inverse(w: &Vector3<f64>) -> Matrix3<f64> {
    right_jacobian_inverse(&(-w))
}

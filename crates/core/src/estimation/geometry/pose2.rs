//! SE(2) with GTSAM 4.3's Pose2 chart.
//!
//! GTSAM 4.3 (the PyPI wheel) retracts and takes local coordinates of Pose2 with the true
//! exponential map: `x ⊕ ξ = x · Exp(ξ)`, `x ⊖ y = Log(x⁻¹ · y)` (checked against the wheel:
//! `Pose2(1, 2, π/2).localCoordinates(Pose2(1.015, 2.01, π/2 + 0.18))` is
//! `[0.00862299, −0.01585948, 0.18]`, which is `Logmap(between)`, not the `(x, y, θ)` of the
//! between pose). `BetweenFactor<Pose2>`'s error is then `Log(z⁻¹ · x₁⁻¹ · x₂)`, and GTSAM's
//! Jacobians are the exact ones, chained through the inverse right Jacobian.

use nalgebra::{DMatrix, DVector, Matrix2, Matrix3, Vector2, Vector3};

use super::{Group, LocalJacobian, wrap_angle};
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

/// Below this |θ| the series expansions of `sin θ/θ` and friends are used.
const SERIES_ANGLE: f64 = 1e-4;

/// `(sin θ/θ, (1 − cos θ)/θ, (θ − sin θ)/θ², (1 − cos θ)/θ²)`, stable near 0.
fn se2_coefficients(theta: f64) -> (f64, f64, f64, f64) {
    if theta.abs() < SERIES_ANGLE {
        let t2 = theta * theta;
        (
            1.0 - t2 / 6.0 + t2 * t2 / 120.0,
            theta * (0.5 - t2 / 24.0),
            theta * (1.0 / 6.0 - t2 / 120.0),
            0.5 - t2 / 24.0,
        )
    } else {
        let (s, c) = theta.sin_cos();
        (
            s / theta,
            (1.0 - c) / theta,
            (theta - s) / (theta * theta),
            (1.0 - c) / (theta * theta),
        )
    }
}

/// `(θ/2)·cot(θ/2)`, stable near 0 (it is 0 at θ = ±π).
fn half_cot_half(theta: f64) -> f64 {
    if theta.abs() < SERIES_ANGLE {
        let t2 = theta * theta;
        1.0 - t2 / 12.0 - t2 * t2 / 720.0
    } else {
        let h = 0.5 * theta;
        h * h.cos() / h.sin()
    }
}

impl Pose2 {
    /// The pose (x, y, θ), θ wrapped to (−π, π].
    pub fn new(x: f64, y: f64, theta: f64) -> Self {
        Pose2 {
            x,
            y,
            theta: wrap_angle(theta),
        }
    }

    /// Translation as a vector.
    pub fn translation(&self) -> Vector2<f64> {
        Vector2::new(self.x, self.y)
    }

    /// Rotation body → world as a matrix.
    pub fn rotation_matrix(&self) -> Matrix2<f64> {
        let (s, c) = self.theta.sin_cos();
        Matrix2::new(c, -s, s, c)
    }

    /// The point `p_world` in this pose's body frame, `Rᵀ(p − t)`.
    pub fn transform_to(&self, p_world: &Vector2<f64>) -> Vector2<f64> {
        self.rotation_matrix().transpose() * (p_world - self.translation())
    }

    /// The body-frame point `p_body` in the world frame, `R·p + t`.
    pub fn transform_from(&self, p_body: &Vector2<f64>) -> Vector2<f64> {
        self.rotation_matrix() * p_body + self.translation()
    }

    /// The adjoint `Ad_x` on tangent `[vx, vy, ω]`: `x · Exp(ξ) · x⁻¹ = Exp(Ad_x ξ)`.
    pub fn adjoint_map(&self) -> Matrix3<f64> {
        let (s, c) = self.theta.sin_cos();
        Matrix3::new(c, -s, self.y, s, c, -self.x, 0.0, 0.0, 1.0)
    }

    /// The exponential map of se(2), `[vx, vy, ω]` → SE(2).
    pub fn expmap(xi: &Vector3<f64>) -> Pose2 {
        let (a, b, _, _) = se2_coefficients(xi.z);
        // t = V(ω)·v, V = [[a, −b], [b, a]].
        Pose2::new(a * xi.x - b * xi.y, b * xi.x + a * xi.y, xi.z)
    }

    /// The logarithm map SE(2) → `[vx, vy, ω]`, ω in (−π, π].
    pub fn logmap(p: &Pose2) -> Vector3<f64> {
        let w = wrap_angle(p.theta);
        // V(ω)⁻¹ = [[k, ω/2], [−ω/2, k]] with k = (ω/2)·cot(ω/2).
        let k = half_cot_half(w);
        let h = 0.5 * w;
        Vector3::new(k * p.x + h * p.y, -h * p.x + k * p.y, w)
    }

    /// The right Jacobian of Exp: `Exp(ξ + δ) ≈ Exp(ξ) · Exp(J_r(ξ) δ)`.
    pub fn right_jacobian(xi: &Vector3<f64>) -> Matrix3<f64> {
        let (a, b, ca, cb) = se2_coefficients(xi.z);
        let (r1, r2) = (xi.x, xi.y);
        Matrix3::new(
            a,
            b,
            r1 * ca - r2 * cb,
            -b,
            a,
            r1 * cb + r2 * ca,
            0.0,
            0.0,
            1.0,
        )
    }

    /// The inverse of [`Pose2::right_jacobian`]: `Log(Exp(ξ) · Exp(δ)) ≈ ξ + J_r⁻¹(ξ) δ`.
    pub fn right_jacobian_inverse(xi: &Vector3<f64>) -> Matrix3<f64> {
        let jr = Pose2::right_jacobian(xi);
        // J_r = [[A, u], [0, 1]] with A a scaled rotation, so J_r⁻¹ = [[A⁻¹, −A⁻¹u], [0, 1]].
        let a = jr.fixed_view::<2, 2>(0, 0).into_owned();
        let det = a[(0, 0)] * a[(0, 0)] + a[(0, 1)] * a[(0, 1)];
        let a_inv = a.transpose() / det;
        let u = Vector2::new(jr[(0, 2)], jr[(1, 2)]);
        let w = -(a_inv * u);
        Matrix3::new(
            a_inv[(0, 0)],
            a_inv[(0, 1)],
            w.x,
            a_inv[(1, 0)],
            a_inv[(1, 1)],
            w.y,
            0.0,
            0.0,
            1.0,
        )
    }

    /// `self⁻¹ · other` and its Jacobians `(∂/∂δ₁, ∂/∂δ₂)` for right perturbations.
    pub fn between_with_jacobians(&self, other: &Pose2) -> (Pose2, Matrix3<f64>, Matrix3<f64>) {
        let d = self.between(other);
        // (x₁·Exp(δ))⁻¹·x₂ = Exp(−δ)·d = d·Exp(−Ad(d⁻¹)δ).
        let h1 = -d.inverse().adjoint_map();
        (d, h1, Matrix3::identity())
    }

    /// `Log(self⁻¹ · other)` and its derivative with respect to a right perturbation of `other`,
    /// `J_r⁻¹` at the result.
    pub fn local_with_jacobian(&self, other: &Pose2) -> (Vector3<f64>, Matrix3<f64>) {
        let v = Pose2::logmap(&self.between(other));
        (v, Pose2::right_jacobian_inverse(&v))
    }
}

impl Manifold for Pose2 {
    const DIM: usize = 3;
    fn retract(&self, d: &[f64]) -> Self {
        self.compose(&Pose2::expmap(&Vector3::new(d[0], d[1], d[2])))
    }
    fn local(&self, other: &Self) -> DVector<f64> {
        let v = Pose2::logmap(&self.between(other));
        DVector::from_column_slice(v.as_slice())
    }
}

impl LocalJacobian for Pose2 {
    fn local_jacobian(&self, other: &Self) -> DMatrix<f64> {
        let (_, h) = self.local_with_jacobian(other);
        DMatrix::from_column_slice(3, 3, h.as_slice())
    }
}

impl Group for Pose2 {
    fn identity() -> Self {
        Pose2 {
            x: 0.0,
            y: 0.0,
            theta: 0.0,
        }
    }
    fn compose(&self, other: &Self) -> Self {
        let t = self.transform_from(&other.translation());
        Pose2::new(t.x, t.y, self.theta + other.theta)
    }
    fn inverse(&self) -> Self {
        let t = -(self.rotation_matrix().transpose() * self.translation());
        Pose2::new(t.x, t.y, -self.theta)
    }
    fn between(&self, other: &Self) -> Self {
        let t = self.transform_to(&other.translation());
        Pose2::new(t.x, t.y, other.theta - self.theta)
    }
}

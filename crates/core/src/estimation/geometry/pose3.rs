//! SE(3) with GTSAM's Pose3 chart (rotation first, exponential map).
//!
//! `x ⊕ ξ = x · Exp(ξ)`, `x ⊖ y = Log(x⁻¹ · y)` with the true SE(3) exponential and logarithm
//! (GTSAM 4.3 is built with `GTSAM_POSE3_EXPMAP` and `GTSAM_ROT3_EXPMAP`), tangent
//! `ξ = [ω, v] = [rx, ry, rz, tx, ty, tz]`.

use nalgebra::{DMatrix, DVector, Matrix3, Matrix6, Quaternion, UnitQuaternion, Vector3, Vector6};

use super::so3;
use super::{Group, LocalJacobian};
use crate::estimation::manifold::Manifold;

/// A rotation in SO(3).
pub type Rot3 = nalgebra::Rotation3<f64>;

/// A 3-D pose `T_world_body`. Tangent `[rx, ry, rz, tx, ty, tz]` (GTSAM order).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose3 {
    /// Rotation body → world.
    pub rotation: Rot3,
    /// Body origin in the world frame.
    pub translation: Vector3<f64>,
}

/// Below this rotation angle the SE(3) `Q` coefficients use their Taylor series.
const SERIES_ANGLE: f64 = 0.05;

/// Barfoot's `Q(ρ, φ)`, the lower-left block of SE(3)'s left Jacobian in `[ω, v]` order
/// (`ρ = v`, `φ = ω`).
fn q_left(w: &Vector3<f64>, v: &Vector3<f64>) -> Matrix3<f64> {
    let t2 = w.norm_squared();
    let (_, _, a2) = so3::so3_coefficients(t2);
    // a3 = (θ²/2 + cos θ − 1)/θ⁴, b5 = (θ − sin θ − θ³/6)/θ⁵.
    let (a3, b5) = if t2 < SERIES_ANGLE * SERIES_ANGLE {
        let t4 = t2 * t2;
        (
            1.0 / 24.0 - t2 / 720.0 + t4 / 40320.0 - t4 * t2 / 3628800.0,
            -1.0 / 120.0 + t2 / 5040.0 - t4 / 362880.0 + t4 * t2 / 39916800.0,
        )
    } else {
        let t = t2.sqrt();
        let (s, c) = t.sin_cos();
        (
            (0.5 * t2 + c - 1.0) / (t2 * t2),
            (t - s - t2 * t / 6.0) / (t2 * t2 * t),
        )
    };
    let a4 = 0.5 * (a3 + 3.0 * b5);
    let p = so3::hat(w);
    let r = so3::hat(v);
    let pr = p * r;
    let rp = r * p;
    let prp = pr * p;
    let ppr = p * pr;
    r * 0.5 + (pr + rp + prp) * a2 + (ppr + rp * p - prp * 3.0) * a3 + (prp * p + p * prp) * a4
}

impl Pose3 {
    /// A pose from its rotation and translation.
    pub fn new(rotation: Rot3, translation: Vector3<f64>) -> Self {
        Pose3 {
            rotation,
            translation,
        }
    }

    /// A pose from a translation and a quaternion `(qx, qy, qz, qw)` (normalised here), as g2o
    /// and TUM files store them.
    pub fn from_translation_quaternion(
        translation: Vector3<f64>,
        qx: f64,
        qy: f64,
        qz: f64,
        qw: f64,
    ) -> Self {
        let q = UnitQuaternion::from_quaternion(Quaternion::new(qw, qx, qy, qz));
        Pose3 {
            rotation: q.to_rotation_matrix(),
            translation,
        }
    }

    /// The rotation as a unit quaternion.
    pub fn quaternion(&self) -> UnitQuaternion<f64> {
        so3::quaternion_of(&self.rotation)
    }

    /// The exponential map `[ω, v] → SE(3)`: `(Exp(ω), J_l(ω)·v)`.
    pub fn expmap(xi: &Vector6<f64>) -> Pose3 {
        let w = xi.fixed_rows::<3>(0).into_owned();
        let v = xi.fixed_rows::<3>(3).into_owned();
        Pose3 {
            rotation: so3::exp(&w),
            translation: so3::left_jacobian(&w) * v,
        }
    }

    /// The logarithm map SE(3) → `[ω, v]`, rotation angle in [0, π].
    pub fn logmap(p: &Pose3) -> Vector6<f64> {
        let w = so3::log(&p.rotation);
        let v = so3::left_jacobian_inverse(&w) * p.translation;
        Vector6::new(w.x, w.y, w.z, v.x, v.y, v.z)
    }

    /// The right Jacobian of Exp: `Exp(ξ + δ) ≈ Exp(ξ)·Exp(J_r(ξ) δ)`.
    pub fn right_jacobian(xi: &Vector6<f64>) -> Matrix6<f64> {
        let w = xi.fixed_rows::<3>(0).into_owned();
        let v = xi.fixed_rows::<3>(3).into_owned();
        // J_r(ξ) = J_l(−ξ).
        let jr = so3::right_jacobian(&w);
        let q = q_left(&(-w), &(-v));
        let mut j = Matrix6::zeros();
        j.fixed_view_mut::<3, 3>(0, 0).copy_from(&jr);
        j.fixed_view_mut::<3, 3>(3, 3).copy_from(&jr);
        j.fixed_view_mut::<3, 3>(3, 0).copy_from(&q);
        j
    }

    /// The inverse right Jacobian: `Log(Exp(ξ)·Exp(δ)) ≈ ξ + J_r⁻¹(ξ) δ`.
    pub fn right_jacobian_inverse(xi: &Vector6<f64>) -> Matrix6<f64> {
        let w = xi.fixed_rows::<3>(0).into_owned();
        let v = xi.fixed_rows::<3>(3).into_owned();
        let jri = so3::right_jacobian_inverse(&w);
        let q = q_left(&(-w), &(-v));
        let mut j = Matrix6::zeros();
        j.fixed_view_mut::<3, 3>(0, 0).copy_from(&jri);
        j.fixed_view_mut::<3, 3>(3, 3).copy_from(&jri);
        j.fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&(-(jri * q * jri)));
        j
    }

    /// The adjoint `Ad_x = [[R, 0], [t^R, R]]`: `x·Exp(ξ)·x⁻¹ = Exp(Ad_x ξ)`.
    pub fn adjoint_map(&self) -> Matrix6<f64> {
        let r = self.rotation.matrix();
        let mut a = Matrix6::zeros();
        a.fixed_view_mut::<3, 3>(0, 0).copy_from(r);
        a.fixed_view_mut::<3, 3>(3, 3).copy_from(r);
        a.fixed_view_mut::<3, 3>(3, 0)
            .copy_from(&(so3::hat(&self.translation) * r));
        a
    }

    /// A world point in the body frame, `Rᵀ(l − t)`.
    pub fn transform_to(&self, l_world: &Vector3<f64>) -> Vector3<f64> {
        self.rotation.inverse() * (l_world - self.translation)
    }

    /// A body point in the world frame, `R·p + t`.
    pub fn transform_from(&self, p_body: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p_body + self.translation
    }

    /// [`Pose3::transform_to`] with its Jacobians: `∂p/∂δ_pose = [[p]×, −I]` (right
    /// perturbation, `[ω, v]`) and `∂p/∂l = Rᵀ`.
    pub fn transform_to_with_jacobians(
        &self,
        l_world: &Vector3<f64>,
    ) -> (Vector3<f64>, nalgebra::Matrix3x6<f64>, Matrix3<f64>) {
        let rt = self.rotation.matrix().transpose();
        let p = rt * (l_world - self.translation);
        let mut h_pose = nalgebra::Matrix3x6::zeros();
        h_pose.fixed_view_mut::<3, 3>(0, 0).copy_from(&so3::hat(&p));
        h_pose
            .fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(-Matrix3::identity()));
        (p, h_pose, rt)
    }

    /// `self⁻¹ · other` and its Jacobians `(∂/∂δ₁, ∂/∂δ₂)` for right perturbations.
    pub fn between_with_jacobians(&self, other: &Pose3) -> (Pose3, Matrix6<f64>, Matrix6<f64>) {
        let d = self.between(other);
        (d, -d.inverse().adjoint_map(), Matrix6::identity())
    }

    /// `Log(self⁻¹ · other)` and its derivative with respect to a right perturbation of `other`,
    /// `J_r⁻¹` at the result.
    pub fn local_with_jacobian(&self, other: &Pose3) -> (Vector6<f64>, Matrix6<f64>) {
        let v = Pose3::logmap(&self.between(other));
        (v, Pose3::right_jacobian_inverse(&v))
    }
}

impl Manifold for Pose3 {
    const DIM: usize = 6;
    fn retract(&self, d: &[f64]) -> Self {
        let p = self.compose(&Pose3::expmap(&Vector6::from_column_slice(&d[..6])));
        // Projected back onto SO(3), so thousands of retractions accumulate no drift.
        Pose3 {
            rotation: so3::orthonormalized(&p.rotation),
            translation: p.translation,
        }
    }
    fn local(&self, other: &Self) -> DVector<f64> {
        DVector::from_column_slice(Pose3::logmap(&self.between(other)).as_slice())
    }
}

impl LocalJacobian for Pose3 {
    fn local_jacobian(&self, other: &Self) -> DMatrix<f64> {
        let (_, h) = self.local_with_jacobian(other);
        DMatrix::from_column_slice(6, 6, h.as_slice())
    }
}

impl Group for Pose3 {
    fn identity() -> Self {
        Pose3 {
            rotation: Rot3::identity(),
            translation: Vector3::zeros(),
        }
    }
    fn compose(&self, other: &Self) -> Self {
        Pose3 {
            rotation: self.rotation * other.rotation,
            translation: self.transform_from(&other.translation),
        }
    }
    fn inverse(&self) -> Self {
        let rt = self.rotation.inverse();
        Pose3 {
            rotation: rt,
            translation: -(rt * self.translation),
        }
    }
    fn between(&self, other: &Self) -> Self {
        let rt = self.rotation.inverse();
        Pose3 {
            rotation: rt * other.rotation,
            translation: rt * (other.translation - self.translation),
        }
    }
}

//! Test helpers shared by every factor and manifold: central-difference Jacobian checks and the
//! manifold and group laws (GTSAM's `EXPECT_CORRECT_FACTOR_JACOBIANS`, factrs' `test_variable!`),
//! plus seeded random values. Compiled for the unit tests only (`cfg(test)`).

use nalgebra::{DVector, Vector2, Vector3};
use rand::Rng;

use super::factor::Residual;
use super::geometry::{Group, Point2, Point3, Pose2, Pose3, Rot3, UavPose};
use super::manifold::Manifold;
use super::values::Values;

/// Checks a residual's analytic Jacobians against central differences taken through each
/// variable's `retract`: column `j` of block `k` must equal `(r(x_k ⊕ h·e_j) − r(x_k ⊖ h·e_j))/2h`
/// within `tol · max(1, |numeric|)`. Returns a message naming the key, row and column of the
/// worst mismatch, or of a missing or mis-shaped block.
///
/// The residual must be away from its own angle wraps at `values` (a wrapped component jumps by
/// 2π there and has no derivative).
pub fn check_residual_jacobians<R: Residual + ?Sized>(
    residual: &R,
    values: &Values,
    step: f64,
    tol: f64,
) -> Result<(), String> {
    let mut jacobians = Vec::new();
    let r0 = residual
        .evaluate(values, Some(&mut jacobians))
        .map_err(|e| format!("evaluate failed: {e}"))?;
    let keys = residual.keys();
    if r0.len() != residual.dim() {
        return Err(format!(
            "residual has length {} but dim() is {}",
            r0.len(),
            residual.dim()
        ));
    }
    if jacobians.len() != keys.len() {
        return Err(format!(
            "{} Jacobian blocks for {} keys",
            jacobians.len(),
            keys.len()
        ));
    }
    let mut worst: Option<(f64, String)> = None;
    for (k, (key, analytic)) in keys.iter().zip(&jacobians).enumerate() {
        let var = values
            .variable(*key)
            .ok_or_else(|| format!("no value for key {key}"))?;
        let dim = var.dim();
        if analytic.shape() != (r0.len(), dim) {
            return Err(format!(
                "Jacobian block {k} (key {key}) is {:?}, expected {:?}",
                analytic.shape(),
                (r0.len(), dim)
            ));
        }
        for j in 0..dim {
            let mut delta = vec![0.0; dim];
            delta[j] = step;
            let mut plus = values.clone();
            plus.insert_variable(*key, var.retract(&delta));
            delta[j] = -step;
            let mut minus = values.clone();
            minus.insert_variable(*key, var.retract(&delta));
            let rp = residual
                .evaluate(&plus, None)
                .map_err(|e| format!("evaluate at {key}+h·e{j} failed: {e}"))?;
            let rm = residual
                .evaluate(&minus, None)
                .map_err(|e| format!("evaluate at {key}−h·e{j} failed: {e}"))?;
            for i in 0..r0.len() {
                let numeric = (rp[i] - rm[i]) / (2.0 * step);
                let a = analytic[(i, j)];
                let excess = (a - numeric).abs() / (tol * numeric.abs().max(1.0));
                if (excess > 1.0 || excess.is_nan())
                    && worst.as_ref().is_none_or(|(w, _)| excess > *w)
                {
                    worst = Some((
                        excess,
                        format!(
                            "key {key} (block {k}) row {i} col {j}: analytic {a:.10e}, numeric {numeric:.10e}"
                        ),
                    ));
                }
            }
        }
    }
    match worst {
        Some((_, msg)) => Err(format!("Jacobian mismatch (tol {tol:e}): {msg}")),
        None => Ok(()),
    }
}

/// The distance `‖a ⊖ b‖` used to compare manifold values.
fn dist<T: Manifold>(a: &T, b: &T) -> f64 {
    a.local(b).norm()
}

/// Checks the manifold laws at `p` and `q`: `retract(p, local(p, q)) == q`, `local(p, p) == 0`,
/// `retract(p, 0) == p`, `local(p, retract(p, d)) == d` for a small `d`, each within `tol`.
pub fn check_manifold_laws<T: Manifold>(p: &T, q: &T, tol: f64) -> Result<(), String> {
    let d = p.local(q);
    if d.len() != T::DIM {
        return Err(format!("local() has length {}, DIM is {}", d.len(), T::DIM));
    }
    let back = p.retract(d.as_slice());
    if dist(q, &back) > tol {
        return Err(format!(
            "retract(p, local(p, q)) != q: got {back:?}, expected {q:?}"
        ));
    }
    let zero = p.local(p);
    if zero.norm() > tol {
        return Err(format!("local(p, p) = {zero:?}, expected 0"));
    }
    let p0 = p.retract(&vec![0.0; T::DIM]);
    if dist(p, &p0) > tol {
        return Err(format!("retract(p, 0) = {p0:?}, expected {p:?}"));
    }
    let small = DVector::from_fn(
        T::DIM,
        |i, _| if i % 2 == 0 { 0.1 } else { -0.07 } * (i + 1) as f64,
    );
    let again = p.local(&p.retract(small.as_slice()));
    if (&again - &small).norm() > tol {
        return Err(format!(
            "local(p, retract(p, d)) = {again:?}, expected d = {small:?}"
        ));
    }
    Ok(())
}

/// Checks the group laws at `p` and `q`: `p · (p⁻¹ q) == q`, `p · p⁻¹ == e`, `e · p == p`,
/// `(p q) p == p (q p)`, within `tol` (measured by `local`).
pub fn check_group_laws<T: Group>(p: &T, q: &T, tol: f64) -> Result<(), String> {
    let e = T::identity();
    let checks = [
        (
            "p · between(p, q) == q",
            p.compose(&p.between(q)),
            q.clone(),
        ),
        ("p · p⁻¹ == e", p.compose(&p.inverse()), e.clone()),
        ("p⁻¹ · p == e", p.inverse().compose(p), e.clone()),
        ("e · p == p", e.compose(p), p.clone()),
        ("p · e == p", p.compose(&e), p.clone()),
        (
            "(p q) p == p (q p)",
            p.compose(q).compose(p),
            p.compose(&q.compose(p)),
        ),
    ];
    for (name, got, want) in checks {
        if dist(&want, &got) > tol {
            return Err(format!("{name} fails: got {got:?}, expected {want:?}"));
        }
    }
    Ok(())
}

/// A random angle in (−π, π].
pub fn random_angle(rng: &mut impl Rng) -> f64 {
    rng.random_range(-std::f64::consts::PI..std::f64::consts::PI)
}

/// A random vector with components in `[-scale, scale)`.
pub fn random_vector3(rng: &mut impl Rng, scale: f64) -> Vector3<f64> {
    Vector3::new(
        rng.random_range(-scale..scale),
        rng.random_range(-scale..scale),
        rng.random_range(-scale..scale),
    )
}

/// A random Point2 with coordinates in `[-scale, scale)`.
pub fn random_point2(rng: &mut impl Rng, scale: f64) -> Point2 {
    Point2(Vector2::new(
        rng.random_range(-scale..scale),
        rng.random_range(-scale..scale),
    ))
}

/// A random Point3 with coordinates in `[-scale, scale)`.
pub fn random_point3(rng: &mut impl Rng, scale: f64) -> Point3 {
    Point3(random_vector3(rng, scale))
}

/// A random Pose2, translation in `[-scale, scale)`, any heading.
pub fn random_pose2(rng: &mut impl Rng, scale: f64) -> Pose2 {
    Pose2::new(
        rng.random_range(-scale..scale),
        rng.random_range(-scale..scale),
        random_angle(rng),
    )
}

/// A random rotation (random axis, angle up to π).
pub fn random_rot3(rng: &mut impl Rng) -> Rot3 {
    let axis = random_vector3(rng, 1.0);
    let angle = rng.random_range(0.0..std::f64::consts::PI);
    Rot3::from_scaled_axis(axis.normalize() * angle)
}

/// A random Pose3, translation in `[-scale, scale)`.
pub fn random_pose3(rng: &mut impl Rng, scale: f64) -> Pose3 {
    Pose3 {
        rotation: random_rot3(rng),
        translation: random_vector3(rng, scale),
    }
}

/// A random UavPose, position in `[-scale, scale)`, any yaw, roll and pitch within ±0.3 rad.
pub fn random_uav_pose(rng: &mut impl Rng, scale: f64) -> UavPose {
    UavPose::new(random_vector3(rng, scale), random_angle(rng))
        .with_attitude(rng.random_range(-0.3..0.3), rng.random_range(-0.3..0.3))
}

//! Directions on the unit sphere, as GTSAM's `Unit3`.

use nalgebra::{Matrix3, Matrix3x2, Vector2, Vector3};

/// A direction in 3-D (a unit vector), with GTSAM's tangent basis and local coordinates, so that
/// a 3-D bearing error has GTSAM's value.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Unit3 {
    n: Vector3<f64>,
}

/// Below this angle `θ/sin θ` and its derivative use their series.
const SERIES_ANGLE: f64 = 1e-4;

/// `θ/sin θ` and its derivative with respect to `cos θ`, from `sin θ` and `cos θ` (stable at 0).
fn theta_over_sin(s: f64, c: f64) -> (f64, f64) {
    let theta = s.atan2(c);
    if theta < SERIES_ANGLE {
        let t2 = theta * theta;
        (
            1.0 + t2 / 6.0 + 7.0 * t2 * t2 / 360.0,
            -(1.0 / 3.0 + 2.0 * t2 / 15.0),
        )
    } else {
        (theta / s, -(s - theta * c) / (s * s * s))
    }
}

impl Unit3 {
    /// The direction of `p`, or `None` for a zero or non-finite vector.
    pub fn from_point(p: &Vector3<f64>) -> Option<Unit3> {
        let norm = p.norm();
        (norm > 0.0 && norm.is_finite()).then(|| Unit3 { n: p / norm })
    }

    /// The unit vector.
    pub fn unit_vector(&self) -> &Vector3<f64> {
        &self.n
    }

    /// GTSAM's `Unit3::basis()`: `b₁ = normalize(n × a)`, `b₂ = n × b₁`, where `a` is the
    /// coordinate axis along which `|n|` is smallest (x on ties with y or z, then y).
    pub fn basis(&self) -> Matrix3x2<f64> {
        let (x, y, z) = (self.n.x.abs(), self.n.y.abs(), self.n.z.abs());
        let axis = if x <= y && x <= z {
            Vector3::x()
        } else if y <= x && y <= z {
            Vector3::y()
        } else {
            Vector3::z()
        };
        let b1 = self.n.cross(&axis).normalize();
        let b2 = self.n.cross(&b1);
        Matrix3x2::from_columns(&[b1, b2])
    }

    /// GTSAM's `Unit3::localCoordinates`: `Bᵀ(self)·(θ/sin θ)·(other − cos θ·self)`, θ the angle
    /// between the two; its norm is θ. `None` when the directions are opposite (no unique answer;
    /// GTSAM throws there).
    pub fn local_coordinates(&self, other: &Unit3) -> Option<Vector2<f64>> {
        let c = self.n.dot(&other.n);
        let s = self.n.cross(&other.n).norm();
        if c < 0.0 && s < 1e-12 {
            return None;
        }
        let (y, _) = theta_over_sin(s, c);
        Some(self.basis().transpose() * ((other.n - self.n * c) * y))
    }

    /// The exact derivative of `−self.local_coordinates(other)` with respect to `self`'s unit
    /// vector moving in ambient space (`dn`, to be chained with `∂n/∂…`), basis change included.
    /// Returns `None` where `local_coordinates` does.
    pub fn negative_local_coordinates_jacobian(
        &self,
        other: &Unit3,
    ) -> Option<nalgebra::Matrix2x3<f64>> {
        let (n, m) = (self.n, other.n);
        let c = n.dot(&m);
        let s = n.cross(&m).norm();
        if c < 0.0 && s < 1e-12 {
            return None;
        }
        let (y, dy_dc) = theta_over_sin(s, c);
        let g = (m - n * c) * y;
        // dg/dn = (m − c·n)·y'·mᵀ − y·(n·mᵀ + c·I).
        let dg = (m - n * c) * (m.transpose() * dy_dc)
            - (n * m.transpose() + Matrix3::identity() * c) * y;
        // The basis vectors as functions of n (the selecting axis is locally constant).
        let (ax, ay, az) = (n.x.abs(), n.y.abs(), n.z.abs());
        let axis = if ax <= ay && ax <= az {
            Vector3::x()
        } else if ay <= ax && ay <= az {
            Vector3::y()
        } else {
            Vector3::z()
        };
        let cvec = n.cross(&axis);
        let cn = cvec.norm();
        let b1 = cvec / cn;
        let b2 = n.cross(&b1);
        // dc/dn = −[a]×; db₁ = (I − b₁b₁ᵀ)/|c| · dc; db₂ = −[b₁]× dn + [n]× db₁.
        let dcvec = -super::so3::hat(&axis);
        let db1 = (Matrix3::identity() - b1 * b1.transpose()) / cn * dcvec;
        let db2 = -super::so3::hat(&b1) + super::so3::hat(&n) * db1;
        // e = −[b₁·g, b₂·g]: de/dn = −(gᵀ db + bᵀ dg).
        let row1 = -(g.transpose() * db1 + b1.transpose() * dg);
        let row2 = -(g.transpose() * db2 + b2.transpose() * dg);
        Some(nalgebra::Matrix2x3::from_rows(&[row1, row2]))
    }
}

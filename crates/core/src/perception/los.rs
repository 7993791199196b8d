//! Line-of-sight angles and the preserved-LOS store (docs/design.md §3).

use std::collections::BTreeMap;

use nalgebra::Vector3;

use crate::estimation::{EstimationError, Key, Point3, UavPose, Values};

/// The line of sight from a camera position to a landmark, in the world frame (ENU).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Los {
    /// `λ_H = atan2(r_y, r_x)` of `r = l − p`, radians in (−π, π].
    pub horizontal_rad: f64,
    /// `λ_V = atan2(r_z, hypot(r_x, r_y))`, radians in [−π/2, π/2].
    pub vertical_rad: f64,
    /// `‖r‖`, metres.
    pub range_m: f64,
}

impl Los {
    /// The LOS from `p_world` (camera or body position) to the landmark at `l_world`.
    pub fn between(p_world: &Vector3<f64>, l_world: &Vector3<f64>) -> Los {
        Los::from_offset(&(l_world - p_world))
    }

    /// The LOS along `r = l − p` (what [`Los::between`] computes after the subtraction).
    pub fn from_offset(r: &Vector3<f64>) -> Los {
        Los {
            horizontal_rad: r.y.atan2(r.x),
            vertical_rad: r.z.atan2(r.x.hypot(r.y)),
            range_m: r.norm(),
        }
    }

    /// Unit vector along the LOS.
    pub fn unit(&self) -> Vector3<f64> {
        let (sv, cv) = self.vertical_rad.sin_cos();
        let (sh, ch) = self.horizontal_rad.sin_cos();
        Vector3::new(cv * ch, cv * sh, sv)
    }
}

/// Below this squared length a direction's cosines are not formed (the squares could underflow);
/// comparisons against it then always take the exact angle path.
const TINY_SQUARED: f64 = 1e-280;

/// A LOS kept as the cosine and sine of each of its two angles, formed with square roots only, so
/// that the γ pass compares directions without trigonometry ([`crate::perception::SplitCone`]).
/// [`LosDirection::angles`] is the [`Los`] of [`Los::between`] for the same points, bit for bit,
/// for the exact fallback near a threshold.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LosDirection {
    /// `r = l − p`, metres (world frame, ENU).
    pub offset_m: Vector3<f64>,
    /// `(cos λ_H, sin λ_H) = (r_x, r_y) / hypot(r_x, r_y)`; NaN when `r` is (nearly) vertical.
    pub horizontal: [f64; 2],
    /// `(cos λ_V, sin λ_V) = (hypot(r_x, r_y), r_z) / ‖r‖`; NaN when `r` is (nearly) zero.
    pub vertical: [f64; 2],
}

impl LosDirection {
    /// The LOS from `p_world` to `l_world`.
    pub fn between(p_world: &Vector3<f64>, l_world: &Vector3<f64>) -> LosDirection {
        LosDirection::from_offset(l_world - p_world)
    }

    /// The LOS along `r = l − p`.
    pub fn from_offset(r: Vector3<f64>) -> LosDirection {
        let rho2 = r.x * r.x + r.y * r.y;
        let n2 = rho2 + r.z * r.z;
        let horizontal = if rho2 >= TINY_SQUARED {
            let inv = 1.0 / rho2.sqrt();
            [r.x * inv, r.y * inv]
        } else {
            [f64::NAN; 2]
        };
        let vertical = if n2 >= TINY_SQUARED {
            let inv = 1.0 / n2.sqrt();
            [rho2.sqrt() * inv, r.z * inv]
        } else {
            [f64::NAN; 2]
        };
        LosDirection {
            offset_m: r,
            horizontal,
            vertical,
        }
    }

    /// The angles, exactly as [`Los::between`] gives them.
    pub fn angles(&self) -> Los {
        Los::from_offset(&self.offset_m)
    }
}

/// The preserved LOS of every landmark: the (pose key, landmark key) pairs of the observations at
/// which the landmark was identified. Angles are evaluated from the current estimate on demand,
/// so the LOS follow the estimate as it improves.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LosStore {
    poses_by_landmark: BTreeMap<Key, Vec<Key>>,
}

impl LosStore {
    /// An empty store.
    pub fn new() -> Self {
        Self::default()
    }

    /// Records that `landmark` was identified from `pose` (a repeated pair is kept once).
    pub fn add(&mut self, pose: Key, landmark: Key) {
        let poses = self.poses_by_landmark.entry(landmark).or_default();
        if !poses.contains(&pose) {
            poses.push(pose);
        }
    }

    /// The poses `landmark` was identified from, in insertion order (empty if never).
    pub fn poses(&self, landmark: Key) -> &[Key] {
        self.poses_by_landmark
            .get(&landmark)
            .map(Vec::as_slice)
            .unwrap_or(&[])
    }

    /// Landmarks with at least one preserved LOS, in key order.
    pub fn landmarks(&self) -> impl Iterator<Item = Key> + '_ {
        self.poses_by_landmark.keys().copied()
    }

    /// Total number of stored pairs.
    pub fn len(&self) -> usize {
        self.poses_by_landmark.values().map(Vec::len).sum()
    }

    /// Whether no pair is stored.
    pub fn is_empty(&self) -> bool {
        self.poses_by_landmark.is_empty()
    }

    /// The preserved LOS of `landmark`, evaluated at `estimate` (poses are `UavPose`, landmarks
    /// `Point3`). Fails if a stored key has no value of that type.
    pub fn preserved(&self, landmark: Key, estimate: &Values) -> Result<Vec<Los>, EstimationError> {
        self.evaluate(landmark, estimate, Los::between)
    }

    /// [`Self::preserved`] as directions, without trigonometry (the γ pass's split test).
    pub fn preserved_directions(
        &self,
        landmark: Key,
        estimate: &Values,
    ) -> Result<Vec<LosDirection>, EstimationError> {
        self.evaluate(landmark, estimate, LosDirection::between)
    }

    /// `between(pose position, landmark)` for every preserved pair of `landmark` at `estimate`.
    fn evaluate<T>(
        &self,
        landmark: Key,
        estimate: &Values,
        between: impl Fn(&Vector3<f64>, &Vector3<f64>) -> T,
    ) -> Result<Vec<T>, EstimationError> {
        let poses = self.poses(landmark);
        if poses.is_empty() {
            return Ok(Vec::new());
        }
        let l = estimate.get::<Point3>(landmark)?.0;
        poses
            .iter()
            .map(|&k| estimate.get::<UavPose>(k).map(|x| between(&x.p_world, &l)))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn los_angles_follow_enu_conventions() {
        let p = Vector3::new(0.0, 0.0, 10.0);
        let los = Los::between(&p, &Vector3::new(0.0, 10.0, 0.0));
        assert!((los.horizontal_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!((los.vertical_rad + std::f64::consts::FRAC_PI_4).abs() < 1e-12);
        assert!((los.unit() - Vector3::new(0.0, 1.0, -1.0).normalize()).norm() < 1e-12);
    }

    #[test]
    fn store_evaluates_from_the_current_estimate() {
        let mut store = LosStore::new();
        store.add(Key::pose(0), Key::landmark(1));
        store.add(Key::pose(0), Key::landmark(1));
        assert_eq!(store.len(), 1);
        let mut v = Values::new();
        v.insert(Key::pose(0), UavPose::new(Vector3::zeros(), 0.0));
        v.insert(Key::landmark(1), Point3::new(10.0, 0.0, 0.0));
        assert!(
            store.preserved(Key::landmark(1), &v).unwrap()[0]
                .horizontal_rad
                .abs()
                < 1e-12
        );
        // The estimate improves: the LOS moves with it.
        v.insert(Key::landmark(1), Point3::new(0.0, 10.0, 0.0));
        let los = store.preserved(Key::landmark(1), &v).unwrap()[0];
        assert!((los.horizontal_rad - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert!(store.preserved(Key::landmark(7), &v).unwrap().is_empty());
    }
}

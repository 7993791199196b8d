//! Polyline geometry for the generator: length, turn splitting, the vehicle-limit check and the
//! distance that decides whether two candidates repeat each other.

use nalgebra::Vector3;

use super::params::VehicleLimits;
use crate::estimation::wrap_angle;

/// Horizontal heading of `b − a`, or `None` for a (horizontally) zero-length segment.
pub fn heading(a: &Vector3<f64>, b: &Vector3<f64>) -> Option<f64> {
    let d = b - a;
    (d.x.hypot(d.y) > 1e-9).then(|| d.y.atan2(d.x))
}

/// Path length of `start` followed by `points`, metres.
pub fn length(start: &Vector3<f64>, points: &[Vector3<f64>]) -> f64 {
    let mut prev = start;
    let mut s = 0.0;
    for p in points {
        s += (p - prev).norm();
        prev = p;
    }
    s
}

/// Splits every turn sharper than `max_turn_rad` by inserting a waypoint `split_m` along the
/// halfway heading, repeatedly (a reversal needs two or more). `start_yaw` is the heading the
/// vehicle arrives at the start with, if known. Returns the waypoints after the start.
pub fn split_turns(
    start: &Vector3<f64>,
    start_yaw: Option<f64>,
    points: &[Vector3<f64>],
    max_turn_rad: f64,
    split_m: f64,
) -> Vec<Vector3<f64>> {
    let mut path: Vec<Vector3<f64>> = std::iter::once(*start)
        .chain(points.iter().copied())
        .collect();
    let mut i = 0;
    // Each split halves a turn, so a handful per vertex suffices; the cap keeps a pathological
    // input finite (the limit check rejects what is left).
    let mut budget = 8 * path.len();
    while i + 1 < path.len() && budget > 0 {
        let incoming = if i == 0 {
            start_yaw
        } else {
            heading(&path[i - 1], &path[i])
        };
        let outgoing = heading(&path[i], &path[i + 1]);
        if let (Some(a), Some(b)) = (incoming, outgoing) {
            let turn = wrap_angle(b - a);
            if turn.abs() > max_turn_rad + 1e-9 {
                let h = a + 0.5 * turn;
                let z = 0.5 * (path[i].z + path[i + 1].z);
                let q = Vector3::new(
                    path[i].x + split_m * h.cos(),
                    path[i].y + split_m * h.sin(),
                    z,
                );
                path.insert(i + 1, q);
                budget -= 1;
                continue;
            }
        }
        i += 1;
    }
    path.remove(0);
    path
}

/// Why a path breaks the vehicle's limits.
#[derive(Clone, Debug, PartialEq)]
pub enum Violation {
    /// Longer than the budget.
    TooLong,
    /// A waypoint outside the altitude band.
    Altitude,
    /// A segment steeper than the climb limit.
    Climb,
    /// A heading change sharper than the turn limit.
    Turn,
    /// Does not end at the goal.
    Goal,
}

/// Checks `points` (after `start`) against the limits and the length budget.
pub fn check_limits(
    start: &Vector3<f64>,
    start_yaw: Option<f64>,
    points: &[Vector3<f64>],
    goal: &Vector3<f64>,
    limits: &VehicleLimits,
    budget_m: f64,
) -> Result<(), Violation> {
    if points.last().is_none_or(|p| (p - goal).norm() > 1e-6) {
        return Err(Violation::Goal);
    }
    if length(start, points) > budget_m + 1e-9 {
        return Err(Violation::TooLong);
    }
    let tan_climb = limits.max_climb_deg.to_radians().tan();
    let max_turn = limits.max_turn_deg.to_radians();
    let mut prev = *start;
    let mut yaw = start_yaw;
    for p in points {
        if p.z < limits.altitude_min_m - 1e-9 || p.z > limits.altitude_max_m + 1e-9 {
            return Err(Violation::Altitude);
        }
        let d = p - prev;
        if d.z.abs() > tan_climb * d.x.hypot(d.y) + 1e-9 {
            return Err(Violation::Climb);
        }
        if let Some(h) = heading(&prev, p) {
            if yaw.is_some_and(|y| wrap_angle(h - y).abs() > max_turn + 1e-9) {
                return Err(Violation::Turn);
            }
            yaw = Some(h);
        }
        prev = *p;
    }
    Ok(())
}

/// `n + 1` points at equal fractions of the path's length.
fn resample(start: &Vector3<f64>, points: &[Vector3<f64>], n: usize) -> Vec<Vector3<f64>> {
    let total = length(start, points);
    let mut out = Vec::with_capacity(n + 1);
    let mut seg_start = *start;
    let mut s0 = 0.0;
    let mut it = points.iter();
    let mut seg_end = it.next().copied().unwrap_or(*start);
    for k in 0..=n {
        let target = total * k as f64 / n as f64;
        while s0 + (seg_end - seg_start).norm() < target - 1e-12 {
            s0 += (seg_end - seg_start).norm();
            seg_start = seg_end;
            match it.next() {
                Some(p) => seg_end = *p,
                None => break,
            }
        }
        let len = (seg_end - seg_start).norm();
        let t = if len > 0.0 {
            ((target - s0) / len).clamp(0.0, 1.0)
        } else {
            0.0
        };
        out.push(seg_start + (seg_end - seg_start) * t);
    }
    out
}

/// The largest distance between two paths from the same start at equal fractions of their
/// lengths, metres: small only when they fly the same way.
pub fn distance(start: &Vector3<f64>, a: &[Vector3<f64>], b: &[Vector3<f64>]) -> f64 {
    const N: usize = 48;
    resample(start, a, N)
        .iter()
        .zip(resample(start, b, N))
        .map(|(p, q)| (p - q).norm())
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(x: f64, y: f64) -> Vector3<f64> {
        Vector3::new(x, y, 10.0)
    }

    #[test]
    fn a_reversal_is_split_into_turns_within_the_limit() {
        let start = v(0.0, 0.0);
        let pts = vec![v(-100.0, 0.0)];
        let limits = VehicleLimits::default();
        let max = limits.max_turn_deg.to_radians();
        assert_eq!(
            check_limits(&start, Some(0.0), &pts, &v(-100.0, 0.0), &limits, 1e9),
            Err(Violation::Turn)
        );
        let split = split_turns(&start, Some(0.0), &pts, max, 15.0);
        assert!(split.len() >= 2, "{split:?}");
        assert_eq!(
            check_limits(&start, Some(0.0), &split, &v(-100.0, 0.0), &limits, 1e9),
            Ok(())
        );
    }

    #[test]
    fn distance_is_zero_for_the_same_path_and_large_for_a_detour() {
        let start = v(0.0, 0.0);
        let a = vec![v(50.0, 0.0), v(100.0, 0.0)];
        let b = vec![v(100.0, 0.0)];
        assert!(distance(&start, &a, &b) < 1e-9);
        let c = vec![v(50.0, 40.0), v(100.0, 0.0)];
        assert!(distance(&start, &a, &c) > 30.0);
    }

    #[test]
    fn limits_name_what_is_broken() {
        let start = v(0.0, 0.0);
        let l = VehicleLimits::default();
        let goal = v(100.0, 0.0);
        assert_eq!(
            check_limits(&start, None, &[goal], &goal, &l, 50.0),
            Err(Violation::TooLong)
        );
        let high = Vector3::new(100.0, 0.0, 500.0);
        assert_eq!(
            check_limits(&start, None, &[high], &high, &l, 1e9),
            Err(Violation::Altitude)
        );
        let steep = Vector3::new(10.0, 0.0, 100.0);
        assert_eq!(
            check_limits(&start, None, &[steep], &steep, &l, 1e9),
            Err(Violation::Climb)
        );
        assert_eq!(
            check_limits(&start, None, &[goal], &v(0.0, 5.0), &l, 1e9),
            Err(Violation::Goal)
        );
    }
}

//! Ground truth: keyframes along a polyline of waypoints, heading along the direction of travel.

use nalgebra::Vector3;

use crate::estimation::UavPose;

/// Tolerance on arc length below which a keyframe is taken to sit exactly on a waypoint.
const ARC_EPS_M: f64 = 1e-9;

/// Heading (yaw about world up, radians) of the direction from `a` to `b`.
pub fn heading_rad(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    (b.y - a.y).atan2(b.x - a.x)
}

/// Keyframes after `start` along the polyline `start → waypoints[0] → …`, one every `spacing_m`
/// of arc length, plus the last waypoint when the total length is not a multiple of the spacing.
///
/// Each keyframe's yaw is the heading of the segment it lies on; a keyframe exactly on a corner
/// takes the heading of the segment that arrives there (the direction it was flying). `start` is
/// not included. Segments of zero length are skipped.
pub fn keyframes_along(
    start: Vector3<f64>,
    waypoints: &[Vector3<f64>],
    spacing_m: f64,
) -> Vec<UavPose> {
    let mut out = Vec::new();
    let mut a = start;
    // Arc length flown since the last keyframe.
    let mut since_last_m = 0.0;
    let mut last_yaw = None;
    for b in waypoints {
        let seg = b - a;
        let len = seg.norm();
        if len < ARC_EPS_M {
            continue;
        }
        let u = seg / len;
        let yaw = heading_rad(&a, b);
        last_yaw = Some(yaw);
        let mut s = spacing_m - since_last_m;
        while s <= len + ARC_EPS_M {
            let p = if (len - s).abs() <= ARC_EPS_M {
                *b
            } else {
                a + u * s
            };
            out.push(UavPose::new(p, yaw));
            s += spacing_m;
        }
        since_last_m = len - (s - spacing_m);
        if since_last_m.abs() <= ARC_EPS_M {
            since_last_m = 0.0;
        }
        a = *b;
    }
    if since_last_m > ARC_EPS_M
        && let Some(yaw) = last_yaw
    {
        out.push(UavPose::new(a, yaw));
    }
    out
}

/// A whole leg: the first waypoint as the first keyframe (heading towards the second), then the
/// keyframes along the rest.
pub fn leg_keyframes(waypoints: &[Vector3<f64>], spacing_m: f64) -> Vec<UavPose> {
    let Some((first, rest)) = waypoints.split_first() else {
        return Vec::new();
    };
    let yaw = rest
        .iter()
        .find(|w| (*w - first).norm() > ARC_EPS_M)
        .map(|w| heading_rad(first, w))
        .unwrap_or(0.0);
    let mut out = vec![UavPose::new(*first, yaw)];
    out.extend(keyframes_along(*first, rest, spacing_m));
    out
}

/// Length of the polyline `start → waypoints…`, metres.
pub fn path_length_m(start: Vector3<f64>, waypoints: &[Vector3<f64>]) -> f64 {
    let mut a = start;
    let mut total = 0.0;
    for b in waypoints {
        total += (b - a).norm();
        a = *b;
    }
    total
}

#[cfg(test)]
mod tests {
    use std::f64::consts::FRAC_PI_2;

    use super::*;

    #[test]
    fn keyframes_are_evenly_spaced_and_head_along_the_path() {
        let start = Vector3::new(0.0, 0.0, 10.0);
        let wps = [Vector3::new(4.0, 0.0, 10.0), Vector3::new(4.0, 3.0, 10.0)];
        let kf = keyframes_along(start, &wps, 2.0);
        let xy: Vec<(f64, f64)> = kf.iter().map(|k| (k.p_world.x, k.p_world.y)).collect();
        // 2, 4 (corner), then 2 m up the second segment, then the end (remainder 1 m).
        assert_eq!(xy, vec![(2.0, 0.0), (4.0, 0.0), (4.0, 2.0), (4.0, 3.0)]);
        assert_eq!(
            kf[1].yaw_rad, 0.0,
            "a corner keyframe keeps the arriving heading"
        );
        assert!((kf[2].yaw_rad - FRAC_PI_2).abs() < 1e-12);
        assert!((kf[3].yaw_rad - FRAC_PI_2).abs() < 1e-12);
        assert_eq!(path_length_m(start, &wps), 7.0);
    }

    #[test]
    fn a_leg_starts_at_its_first_waypoint_facing_the_next() {
        let wps = [
            Vector3::new(0.0, -20.0, 10.0),
            Vector3::new(200.0, -20.0, 10.0),
        ];
        let kf = leg_keyframes(&wps, 2.0);
        assert_eq!(kf.len(), 101);
        assert_eq!(kf[0].p_world, wps[0]);
        assert_eq!(kf[100].p_world, wps[1]);
        assert!(kf.iter().all(|k| k.yaw_rad == 0.0));
    }
}

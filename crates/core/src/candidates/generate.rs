//! The families: direct, detours left and right, revisits along preserved LOS, sampled via-point
//! paths. Each proposal has its sharp turns split, is checked against the vehicle's limits and
//! dropped when it repeats an earlier one. Deterministic per seed.

use std::collections::BTreeMap;

use nalgebra::{Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::GenerateError;
use super::map::{MappedLandmark, PlanningMap};
use super::params::{Family, GeneratorParams};
use super::path::{Violation, check_limits, distance, split_turns};
use crate::planning::Candidate;

/// Where the candidates go from and to, and what is known there.
#[derive(Clone, Copy, Debug)]
pub struct Request<'a> {
    /// The planning point, map frame.
    pub from: Vector3<f64>,
    /// The goal, map frame.
    pub to: Vector3<f64>,
    /// The heading at the planning point, if known (the first turn counts against the limit).
    pub start_yaw_rad: Option<f64>,
    /// The map at the planning point (may be empty: then there are no revisits).
    pub map: &'a PlanningMap,
}

/// The library and what was left out.
#[derive(Clone, Debug, PartialEq)]
pub struct Generated {
    /// The candidates, in filling order (waypoints after the planning point, ending at the goal).
    pub candidates: Vec<Candidate>,
    /// Proposals dropped, by reason (`too-long`, `turn`, `duplicate`, ...).
    pub dropped: BTreeMap<String, usize>,
}

struct Builder<'a> {
    req: &'a Request<'a>,
    params: &'a GeneratorParams,
    budget_m: f64,
    accepted: Vec<(Candidate, Vec<Vector3<f64>>)>,
    dropped: BTreeMap<String, usize>,
}

fn round_mm(v: f64) -> f64 {
    (v * 1000.0).round() / 1000.0
}

impl Builder<'_> {
    fn full(&self) -> bool {
        self.accepted.len() >= self.params.count
    }

    /// Splits turns, checks limits and repeats; keeps the proposal if it passes.
    fn offer(&mut self, name: String, family: Family, via: &[Vector3<f64>]) -> bool {
        if self.full() {
            return false;
        }
        let req = self.req;
        let lim = &self.params.limits;
        let mut pts: Vec<Vector3<f64>> = via.to_vec();
        pts.push(req.to);
        let pts = split_turns(
            &req.from,
            req.start_yaw_rad,
            &pts,
            lim.max_turn_deg.to_radians(),
            self.params.turn_split_m,
        );
        let pts: Vec<Vector3<f64>> = pts
            .into_iter()
            .map(|p| p.map(round_mm))
            .filter(|p| (p - req.from).norm() > 1e-6)
            .collect();
        let mut pts_dedup: Vec<Vector3<f64>> = Vec::with_capacity(pts.len());
        for p in pts {
            if pts_dedup.last().is_none_or(|q| (p - q).norm() > 1e-6) {
                pts_dedup.push(p);
            }
        }
        let pts = pts_dedup;
        let goal = req.to.map(round_mm);
        if let Err(v) = check_limits(
            &req.from,
            req.start_yaw_rad,
            &pts,
            &goal,
            lim,
            self.budget_m,
        ) {
            let why = match v {
                Violation::TooLong => "too-long",
                Violation::Altitude => "altitude",
                Violation::Climb => "climb",
                Violation::Turn => "turn",
                Violation::Goal => "goal",
            };
            *self.dropped.entry(why.into()).or_default() += 1;
            return false;
        }
        let tol = self.params.dedup_tolerance_m;
        if self
            .accepted
            .iter()
            .any(|(_, other)| distance(&req.from, other, &pts) < tol)
        {
            *self.dropped.entry("duplicate".into()).or_default() += 1;
            return false;
        }
        let mut c = Candidate::from_waypoints(name, pts.iter().map(|p| [p.x, p.y, p.z]).collect());
        c.family = Some(family.name().to_string());
        self.accepted.push((c, pts));
        true
    }

    /// Altitude for a point a fraction `t` of the way from the start to the goal, in the band.
    fn altitude(&self, t: f64) -> f64 {
        let (a, b) = (self.req.from.z, self.req.to.z);
        let l = &self.params.limits;
        (a + (b - a) * t.clamp(0.0, 1.0)).clamp(l.altitude_min_m, l.altitude_max_m)
    }

    fn direct(&mut self) {
        self.offer("direct".into(), Family::Direct, &[]);
    }

    fn detours(&mut self) {
        let (from, to) = (self.req.from, self.req.to);
        let d = (to - from).xy();
        if d.norm() < 1e-6 {
            return;
        }
        let left = Vector2::new(-d.y, d.x).normalize();
        let mid = 0.5 * (from.xy() + to.xy());
        for &o in &self.params.detour_offsets_m.clone() {
            for (side, sign) in [("left", 1.0), ("right", -1.0)] {
                let p = mid + left * (sign * o);
                let via = Vector3::new(p.x, p.y, self.altitude(0.5));
                self.offer(format!("detour-{side}-{o:.0}m"), Family::Detour, &[via]);
            }
        }
    }

    /// The segment flown towards `lm` along one of its preserved LOS, far end first, or `None`
    /// when no preserved LOS leaves a segment whose LOS stays within the cone and the field of view.
    fn revisit_segment(&self, lm: &MappedLandmark) -> Option<[Vector3<f64>; 2]> {
        let s = &self.params.sensor;
        let l = lm.position();
        let z = self.altitude(0.5);
        let dz = l.z - z;
        let r_far = self.params.revisit_far_fraction * s.range_m;
        let r_near = self.params.revisit_near_fraction * s.range_m;
        // Keep well inside the cone and the vertical field of view: the estimates the LOS are
        // computed from are off by the map's error, and the cone's edge is where plans fail.
        let margin = 0.5 * s.r_imp_deg.to_radians();
        let fov_v = 0.9 * s.half_fov_vertical_deg.to_radians();
        let mid = 0.5 * (r_far + r_near);
        // The preserved LOS whose horizontal range is closest to the middle of the segment.
        let best = lm
            .seen_from
            .iter()
            .map(|p| Vector3::from(*p))
            .filter(|p| (l - p).xy().norm() > 1e-6)
            .min_by(|a, b| {
                let ra = ((l - a).xy().norm() - mid).abs();
                let rb = ((l - b).xy().norm() - mid).abs();
                ra.total_cmp(&rb)
            })?;
        let r = l - best;
        let u = r.xy().normalize();
        let v_pres = r.z.atan2(r.xy().norm());
        let ok = |rho: f64| {
            let v = dz.atan2(rho);
            (v - v_pres).abs() < margin && v.abs() < fov_v && rho.hypot(dz) <= s.range_m
        };
        let (mut far, mut near) = (r_far, r_near);
        while far > near && !ok(far) {
            far -= 1.0;
        }
        while near < far && !ok(near) {
            near += 1.0;
        }
        if far - near < 0.15 * s.range_m {
            return None;
        }
        let at = |rho: f64| {
            let p = l.xy() - u * rho;
            Vector3::new(p.x, p.y, z)
        };
        Some([at(far), at(near)])
    }

    fn revisits(&mut self) {
        let mut lms: Vec<&MappedLandmark> = self.req.map.landmarks.iter().collect();
        // Best-known first (a loop closure on them removes the most drift); without
        // uncertainties, earliest identity first, which on a survey leg is the same thing.
        lms.sort_by(|a, b| {
            let (sa, sb) = (
                a.sqrt_trace_m.unwrap_or(f64::INFINITY),
                b.sqrt_trace_m.unwrap_or(f64::INFINITY),
            );
            sa.total_cmp(&sb).then(a.id.cmp(&b.id))
        });
        let segs: Vec<(u64, [Vector3<f64>; 2])> = lms
            .iter()
            .filter_map(|lm| self.revisit_segment(lm).map(|s| (lm.id, s)))
            .collect();
        let mut singles = 0;
        for (id, seg) in &segs {
            if singles >= self.params.max_revisits {
                break;
            }
            if self.offer(format!("revisit-l{id}"), Family::Revisit, seg) {
                singles += 1;
            }
        }
        if segs.len() >= 2 {
            // A chain past every revisitable landmark, nearest next from the start.
            let mut left: Vec<&(u64, [Vector3<f64>; 2])> = segs.iter().collect();
            let mut at = self.req.from;
            let mut via = Vec::new();
            while !left.is_empty() {
                let (k, _) = left
                    .iter()
                    .enumerate()
                    .min_by(|a, b| (a.1.1[0] - at).norm().total_cmp(&(b.1.1[0] - at).norm()))
                    .expect("not empty");
                let (_, seg) = left.remove(k);
                via.extend_from_slice(seg);
                at = seg[1];
            }
            self.offer("revisit-chain".into(), Family::Revisit, &via);
        }
    }

    fn sampled(&mut self, rng: &mut ChaCha8Rng) {
        let (from, to) = (self.req.from, self.req.to);
        let d = (to - from).xy();
        let c = 0.5 * d.norm();
        // Via points inside the ellipse whose foci are the ends and whose string is most of the
        // budget: a path through them is then likely within it.
        let a = (0.45 * self.budget_m).max(c + 1.0);
        let b = (a * a - c * c).sqrt();
        let (ux, uy) = if c > 1e-6 {
            let u = d / (2.0 * c);
            (u, Vector2::new(-u.y, u.x))
        } else {
            (Vector2::x(), Vector2::y())
        };
        let mid = 0.5 * (from.xy() + to.xy());
        let mut n = 0;
        let attempts = 50 * self.params.count;
        for _ in 0..attempts {
            if self.full() {
                break;
            }
            let k = rng.random_range(1..=self.params.max_via_points);
            let mut via: Vec<(f64, Vector3<f64>)> = (0..k)
                .map(|_| {
                    let r = rng.random::<f64>().sqrt();
                    let t = rng.random::<f64>() * std::f64::consts::TAU;
                    let (px, py) = (a * r * t.cos(), b * r * t.sin());
                    let p = mid + ux * px + uy * py;
                    let frac = (px + a) / (2.0 * a);
                    (px, Vector3::new(p.x, p.y, self.altitude(frac)))
                })
                .collect();
            // In order along the way to the goal, so the path does not double back.
            via.sort_by(|x, y| x.0.total_cmp(&y.0));
            let via: Vec<Vector3<f64>> = via.into_iter().map(|v| v.1).collect();
            if self.offer(format!("sampled-{n}"), Family::Sampled, &via) {
                n += 1;
            }
        }
    }
}

/// Generates a candidate library from `req.from` to `req.to`.
pub fn generate(req: &Request<'_>, params: &GeneratorParams) -> Result<Generated, GenerateError> {
    params.validate()?;
    req.map.validate()?;
    for (field, p) in [("from", &req.from), ("to", &req.to)] {
        if !p.iter().all(|v| v.is_finite()) {
            return Err(GenerateError::Invalid {
                field: field.into(),
                value: format!("{:?}", p.as_slice()),
                why: "must be finite",
            });
        }
        let l = &params.limits;
        if p.z < l.altitude_min_m || p.z > l.altitude_max_m {
            return Err(GenerateError::Invalid {
                field: field.into(),
                value: format!("z = {}", p.z),
                why: "must lie in the altitude band [limits.altitude_min_m, limits.altitude_max_m]",
            });
        }
    }
    let direct_m = (req.to - req.from).norm();
    let mut b = Builder {
        req,
        params,
        budget_m: params.length_budget_m(direct_m),
        accepted: Vec::new(),
        dropped: BTreeMap::new(),
    };
    let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
    for f in &params.families {
        match f {
            Family::Direct => b.direct(),
            Family::Detour => b.detours(),
            Family::Revisit => b.revisits(),
            Family::Sampled => b.sampled(&mut rng),
        }
    }
    Ok(Generated {
        candidates: b.accepted.into_iter().map(|(c, _)| c).collect(),
        dropped: b.dropped,
    })
}

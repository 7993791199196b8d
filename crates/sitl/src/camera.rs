//! The simulated camera front end ("reality"): detects landmarks from ground truth, adds
//! range/azimuth/elevation noise, and decides identities with its own re-identification model.
//!
//! Written independently of `sightline_core::perception` on purpose: the closed loop tests the planner's
//! prediction against this model. A landmark is re-identified when the line of sight (LOS, world
//! frame) lies within r_IMP of a direction one of its tracks was identified from; otherwise the
//! front end issues a new track identity, exactly as a feature matcher that fails to recognise
//! the object would. Identified LOS are kept per track, so a continuously tracked landmark keeps
//! its identity as the view direction slides.

use std::collections::BTreeMap;

use nalgebra::Vector3;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::world::{CameraParams, Landmark, ReidModel};

/// Preserved LOS closer than this to an existing one add nothing and are not stored.
const LOS_DEDUP_RAD: f64 = 0.005;

/// One landmark detection, camera frame (x optical axis, y left, z up).
#[derive(Clone, Debug, PartialEq)]
pub struct Detection {
    /// Virtual time (µs).
    pub time_us: u64,
    /// Track identity issued by the front end (what the planner sees).
    pub track_id: u32,
    /// Ground-truth landmark identity (for tests and logs only).
    pub truth_id: u32,
    /// Whether this track was created by this detection (failed re-identification or first sight).
    pub new_track: bool,
    /// Measured range (m).
    pub range_m: f64,
    /// Measured azimuth, positive left (rad).
    pub azimuth_rad: f64,
    /// Measured elevation, positive up (rad).
    pub elevation_rad: f64,
    /// Range noise standard deviation (m).
    pub range_sigma_m: f64,
    /// Azimuth noise standard deviation (rad).
    pub azimuth_sigma_rad: f64,
    /// Elevation noise standard deviation (rad).
    pub elevation_sigma_rad: f64,
    /// Angle between this LOS and the nearest preserved LOS of the chosen track before this
    /// detection (rad; 0 for a new track).
    pub reid_angle_rad: f64,
}

#[derive(Clone, Debug)]
struct Track {
    id: u32,
    /// Identified LOS as (λ_H, λ_V) and unit vector, world frame.
    preserved: Vec<(f64, f64, Vector3<f64>)>,
}

/// The camera front end with its identity bookkeeping.
#[derive(Clone, Debug)]
pub struct CameraFrontEnd {
    params: CameraParams,
    rng: ChaCha8Rng,
    next_track_id: u32,
    /// Tracks per ground-truth landmark id, in creation order.
    tracks: BTreeMap<u32, Vec<Track>>,
}

fn wrap(a: f64) -> f64 {
    use std::f64::consts::PI;
    let r = (a + PI).rem_euclid(2.0 * PI) - PI;
    if r <= -PI { r + 2.0 * PI } else { r }
}

fn gauss(rng: &mut ChaCha8Rng, sigma: f64) -> f64 {
    let n: f64 = StandardNormal.sample(rng);
    n * sigma
}

/// LOS angles of `r` (world): λ_H = atan2(r_y, r_x), λ_V = atan2(r_z, |r_xy|).
pub fn los_angles(r_world: &Vector3<f64>) -> (f64, f64) {
    (
        r_world.y.atan2(r_world.x),
        r_world.z.atan2(r_world.x.hypot(r_world.y)),
    )
}

/// The landmark in the camera frame, given the camera position and yaw (world ENU) and tilt.
pub fn to_camera(r_world: &Vector3<f64>, yaw_rad: f64, tilt_rad: f64) -> Vector3<f64> {
    let (s, c) = yaw_rad.sin_cos();
    let bx = c * r_world.x + s * r_world.y;
    let by = -s * r_world.x + c * r_world.y;
    let bz = r_world.z;
    let (st, ct) = tilt_rad.sin_cos();
    Vector3::new(ct * bx + st * bz, by, -st * bx + ct * bz)
}

/// Who a detection is, as the front end decided it.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Identity {
    pub time_us: u64,
    pub track_id: u32,
    pub truth_id: u32,
    pub new_track: bool,
    pub reid_angle_rad: f64,
}

/// The range sensor's and the bearing's measurement of a landmark at `r_world` from the camera,
/// with the camera's noise (drawn range, azimuth, elevation, in that order): every front end
/// measures alike, only identities differ between them.
pub(crate) fn measure(
    p: &CameraParams,
    rng: &mut ChaCha8Rng,
    r_world: &Vector3<f64>,
    yaw_rad: f64,
    id: Identity,
) -> Detection {
    let rc = to_camera(r_world, yaw_rad, p.tilt_rad);
    let az = rc.y.atan2(rc.x);
    let el = rc.z.atan2(rc.x.hypot(rc.y));
    let range_m = (r_world.norm() + gauss(rng, p.range_sigma_m)).max(0.0);
    let azimuth_rad = wrap(az + gauss(rng, p.azimuth_sigma_rad));
    let elevation_rad = (el + gauss(rng, p.elevation_sigma_rad))
        .clamp(-std::f64::consts::FRAC_PI_2, std::f64::consts::FRAC_PI_2);
    Detection {
        time_us: id.time_us,
        track_id: id.track_id,
        truth_id: id.truth_id,
        new_track: id.new_track,
        range_m,
        azimuth_rad,
        elevation_rad,
        range_sigma_m: p.range_sigma_m,
        azimuth_sigma_rad: p.azimuth_sigma_rad,
        elevation_sigma_rad: p.elevation_sigma_rad,
        reid_angle_rad: id.reid_angle_rad,
    }
}

/// Whether the landmark point at `r_world` from the camera is inside the field of view and the
/// detection range (no facet, no occlusion: those are the front end's business).
pub(crate) fn in_fov_and_range(p: &CameraParams, r_world: &Vector3<f64>, yaw_rad: f64) -> bool {
    let range = r_world.norm();
    if !(range > 1e-6 && range <= p.range_m) {
        return false;
    }
    let rc = to_camera(r_world, yaw_rad, p.tilt_rad);
    let az = rc.y.atan2(rc.x);
    let el = rc.z.atan2(rc.x.hypot(rc.y));
    az.abs() <= p.hfov_rad / 2.0 && el.abs() <= p.vfov_rad / 2.0
}

impl CameraFrontEnd {
    /// A front end with its own seeded generator (the caller derives it from the world seed).
    pub fn new(params: CameraParams, rng: ChaCha8Rng) -> Self {
        CameraFrontEnd {
            params,
            rng,
            next_track_id: 1,
            tracks: BTreeMap::new(),
        }
    }

    /// The parameters.
    pub fn params(&self) -> &CameraParams {
        &self.params
    }

    /// Whether landmark `l` is in the field of view and range of a camera at `p_world` with
    /// heading `yaw_rad`, and its facet faces the camera. Ground truth only.
    pub fn visible(&self, l: &Landmark, p_world: &Vector3<f64>, yaw_rad: f64) -> bool {
        let r = l.p_world - p_world;
        let range = r.norm();
        if !(range > 1e-6 && range <= self.params.range_m) {
            return false;
        }
        if let Some(f) = &l.facet {
            let to_cam = -r / range;
            if f.normal_world.dot(&to_cam) < f.half_angle_rad.cos() {
                return false;
            }
        }
        in_fov_and_range(&self.params, &r, yaw_rad)
    }

    /// The best match among `tracks` for LOS (λ_H, λ_V, u): index and angular distance, or None.
    /// "Distance" is the split test's max(|Δλ_H|, |Δλ_V|) or the 3-D angle, per the model.
    fn nearest(
        &self,
        tracks: &[Track],
        lh: f64,
        lv: f64,
        u: &Vector3<f64>,
    ) -> Option<(usize, f64)> {
        let split = matches!(self.params.reid, ReidModel::Split);
        let mut best: Option<(usize, f64)> = None;
        for (i, t) in tracks.iter().enumerate() {
            for (sh, sv, su) in &t.preserved {
                let d = if split {
                    wrap(lh - sh).abs().max((lv - sv).abs())
                } else {
                    u.dot(su).clamp(-1.0, 1.0).acos()
                };
                if best.is_none_or(|(_, bd)| d < bd) {
                    best = Some((i, d));
                }
            }
        }
        best
    }

    /// One camera frame: detections of every visible landmark, in world-file order.
    pub fn observe(
        &mut self,
        time_us: u64,
        p_world: &Vector3<f64>,
        yaw_rad: f64,
        landmarks: &[Landmark],
    ) -> Vec<Detection> {
        let mut out = Vec::new();
        for l in landmarks {
            if !self.visible(l, p_world, yaw_rad) {
                continue;
            }
            let r = l.p_world - p_world;
            let range = r.norm();
            let u = r / range;
            let (lh, lv) = los_angles(&r);
            let tracks = self.tracks.get(&l.id).map(Vec::as_slice).unwrap_or(&[]);
            let nearest = self.nearest(tracks, lh, lv, &u);
            let r_imp = self.params.r_imp_rad;
            let matched = match (nearest, self.params.reid) {
                (None, _) => None,
                (Some((i, d)), ReidModel::Split | ReidModel::Cone) => (d < r_imp).then_some((i, d)),
                (Some((i, d)), ReidModel::Soft { width_rad }) => {
                    let p = 1.0 / (1.0 + ((d - r_imp) / width_rad).exp());
                    let draw: f64 = self.rng.random();
                    (draw < p).then_some((i, d))
                }
            };
            let list = self.tracks.entry(l.id).or_default();
            let (track_id, new_track, reid_angle) = match matched {
                Some((i, d)) => {
                    let t = &mut list[i];
                    let dup = t
                        .preserved
                        .iter()
                        .any(|(_, _, su)| u.dot(su).clamp(-1.0, 1.0).acos() < LOS_DEDUP_RAD);
                    if !dup {
                        t.preserved.push((lh, lv, u));
                    }
                    (t.id, false, d)
                }
                None => {
                    let id = self.next_track_id;
                    self.next_track_id += 1;
                    list.push(Track {
                        id,
                        preserved: vec![(lh, lv, u)],
                    });
                    (id, true, 0.0)
                }
            };
            out.push(measure(
                &self.params,
                &mut self.rng,
                &r,
                yaw_rad,
                Identity {
                    time_us,
                    track_id,
                    truth_id: l.id,
                    new_track,
                    reid_angle_rad: reid_angle,
                },
            ));
        }
        out
    }

    /// Track identities issued so far for ground-truth landmark `truth_id`, oldest first.
    pub fn tracks_of(&self, truth_id: u32) -> Vec<u32> {
        self.tracks
            .get(&truth_id)
            .map(|ts| ts.iter().map(|t| t.id).collect())
            .unwrap_or_default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn noiseless(reid: ReidModel) -> CameraParams {
        CameraParams {
            range_sigma_m: 0.0,
            azimuth_sigma_rad: 0.0,
            elevation_sigma_rad: 0.0,
            reid,
            ..CameraParams::default()
        }
    }

    fn lm(x: f64, y: f64) -> Landmark {
        Landmark {
            id: 7,
            p_world: Vector3::new(x, y, 0.0),
            facet: None,
        }
    }

    #[test]
    fn noiseless_measurement_matches_geometry() {
        let mut cam =
            CameraFrontEnd::new(noiseless(ReidModel::Split), ChaCha8Rng::seed_from_u64(1));
        // Vehicle at (0,-20,10) heading east; landmark at (50,0,0): ahead-left and below.
        let d = cam.observe(5, &Vector3::new(0.0, -20.0, 10.0), 0.0, &[lm(50.0, 0.0)]);
        assert_eq!(d.len(), 1);
        let r: Vector3<f64> = Vector3::new(50.0, 20.0, -10.0);
        assert!((d[0].range_m - r.norm()).abs() < 1e-12);
        assert!((d[0].azimuth_rad - (20f64).atan2(50.0)).abs() < 1e-12);
        assert!((d[0].elevation_rad - (-10f64).atan2(50f64.hypot(20.0))).abs() < 1e-12);
        assert!(d[0].new_track && d[0].track_id == 1 && d[0].truth_id == 7);
    }

    #[test]
    fn field_of_view_range_and_facet() {
        let cam = CameraFrontEnd::new(noiseless(ReidModel::Split), ChaCha8Rng::seed_from_u64(1));
        let p = Vector3::new(0.0, 0.0, 0.0);
        assert!(cam.visible(&lm(30.0, 29.0), &p, 0.0)); // 44° left
        assert!(!cam.visible(&lm(30.0, 31.0), &p, 0.0)); // 46° left
        assert!(!cam.visible(&lm(-30.0, 0.0), &p, 0.0)); // behind
        assert!(cam.visible(&lm(-30.0, 0.0), &p, std::f64::consts::PI)); // turned around
        assert!(!cam.visible(&lm(61.0, 0.0), &p, 0.0)); // out of range
        let mut faced = lm(30.0, 0.0);
        faced.facet = Some(super::super::world::Facet {
            normal_world: Vector3::new(1.0, 0.0, 0.0),
            half_angle_rad: 80f64.to_radians(),
        });
        assert!(!cam.visible(&faced, &p, 0.0)); // seen from behind its facet
        assert!(cam.visible(&faced, &Vector3::new(60.0, 0.0, 0.0), std::f64::consts::PI));
    }

    #[test]
    fn reidentification_follows_the_hard_cone() {
        for model in [ReidModel::Split, ReidModel::Cone] {
            let mut cam = CameraFrontEnd::new(noiseless(model), ChaCha8Rng::seed_from_u64(1));
            let l = [lm(0.0, 0.0)];
            // Seen from the west at LOS 0°, then from 30° around: identified (same track).
            let at = |deg: f64| {
                let a = (180.0 + deg).to_radians();
                (
                    Vector3::new(40.0 * a.cos(), 40.0 * a.sin(), 0.0),
                    deg.to_radians(),
                )
            };
            let (p0, y0) = at(0.0);
            let first = cam.observe(0, &p0, y0, &l)[0].track_id;
            let (p1, y1) = at(30.0);
            let d1 = cam.observe(1, &p1, y1, &l);
            assert_eq!(d1[0].track_id, first);
            assert!(!d1[0].new_track);
            // A jump to 100° (70° from any preserved LOS): a new identity.
            let (p2, y2) = at(100.0);
            let d2 = cam.observe(2, &p2, y2, &l);
            assert!(d2[0].new_track);
            assert_ne!(d2[0].track_id, first);
            // Back at 10°: the original identity is recognised again (a loop closure).
            let (p3, y3) = at(10.0);
            assert_eq!(cam.observe(3, &p3, y3, &l)[0].track_id, first);
            // Around 180° the wrap must not matter: seen at 175°, then −175° is 10° away.
            let (p4, y4) = at(175.0);
            let t175 = cam.observe(4, &p4, y4, &l)[0].track_id;
            let (p5, y5) = at(-175.0);
            assert_eq!(cam.observe(5, &p5, y5, &l)[0].track_id, t175);
            assert_eq!(cam.tracks_of(7).len(), 3);
        }
    }

    #[test]
    fn soft_model_is_seeded_and_graded() {
        let params = noiseless(ReidModel::Soft {
            width_rad: 3f64.to_radians(),
        });
        let run = |seed: u64, deg: f64| {
            let mut hits = 0;
            for k in 0..200u64 {
                let mut cam =
                    CameraFrontEnd::new(params, ChaCha8Rng::seed_from_u64(seed * 1000 + k));
                let l = [lm(0.0, 0.0)];
                cam.observe(0, &Vector3::new(-40.0, 0.0, 0.0), 0.0, &l);
                let a = (180.0 + deg).to_radians();
                let d = cam.observe(
                    1,
                    &Vector3::new(40.0 * a.cos(), 40.0 * a.sin(), 0.0),
                    deg.to_radians(),
                    &l,
                );
                hits += usize::from(!d[0].new_track);
            }
            hits
        };
        assert_eq!(run(1, 35.0), run(1, 35.0));
        assert!(run(1, 20.0) > 190);
        assert!(run(1, 50.0) < 10);
        let mid = run(1, 35.0);
        assert!((60..140).contains(&mid), "{mid}");
    }
}

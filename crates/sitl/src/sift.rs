//! The camera front end that looks (docs/design.md §10): it renders the frame a decision needs
//! and lets OpenCV's SIFT + RANSAC (`sightline-vision`) decide whether a landmark coming into
//! view is one it knows. Range and bearing still come from geometry plus noise; only identities
//! come from the images, so the daemon flies both front ends over the same wire.
//!
//! As real front ends do, a landmark that stays in view keeps its track from frame to frame
//! (tracking between consecutive frames, here from ground truth); the matcher decides only when
//! a landmark comes into view again. A view is stored whenever a landmark is identified (the
//! image counterpart of a preserved line of sight), and again while it is tracked once its line
//! of sight has turned [`STORE_SPACING_RAD`] from every stored one, so the store covers the
//! directions it was seen from.

use std::collections::BTreeMap;
use std::path::PathBuf;

use nalgebra::Vector3;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use sightline_render::{Frame, Renderer, Scene};
use sightline_vision::{ImageView, Matcher, MatcherParams, PixelBox, TrackId, ViewStore};

use super::SitlError;
use super::appearance::{self, ImageParams};
use super::camera::{Detection, Identity, in_fov_and_range, measure};
use super::world::{CameraParams, Landmark, World};

/// A tracked landmark's new view is stored once its line of sight has turned this far from
/// every stored view of its track (rad): a tenth of the thesis' cone, so the store follows the
/// view direction without extracting every frame.
pub const STORE_SPACING_RAD: f64 = 0.0873; // 5°

/// What the front end decided about one landmark in one frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Decision {
    /// Still in view since the last frame: the same track, no matching.
    Tracked,
    /// Came into view and the matcher re-identified it as a known track of the same landmark.
    Reidentified,
    /// Came into view and the matcher took it for another landmark's track (ground truth says
    /// so; the front end cannot know).
    WrongMatch,
    /// Came into view and the matcher knew it not: a new track.
    New,
    /// In the field of view and range but hidden (fewer visible pixels than the threshold).
    Occluded,
}

/// Counts over a flight.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct SiftStats {
    /// Frames rendered (only those a decision or `--save-frames` needed).
    pub frames_rendered: u64,
    /// Landmarks that came into view and went through the matcher.
    pub decisions: u64,
    /// … re-identified as their own landmark.
    pub reidentified: u64,
    /// … taken for another landmark.
    pub wrong_matches: u64,
    /// … given a new track.
    pub new_tracks: u64,
    /// Views stored (before the per-track cap evicts any).
    pub views_stored: u64,
    /// Renderer or matcher failures (logged; the landmark is not detected that frame).
    pub errors: u64,
}

/// One landmark in a saved frame's record.
#[derive(Clone, Debug, Serialize)]
pub struct LandmarkRecord {
    /// Ground-truth id.
    pub truth_id: u32,
    /// The track id reported on the wire (absent when not detected).
    pub track_id: Option<u32>,
    /// Visible pixels' bounds `[u_min, v_min, u_max, v_max]`, inclusive pixel indices.
    pub pixel_box: Option<[u32; 4]>,
    /// Visible pixels.
    pub visible_px: u32,
    /// The decision.
    pub decision: Decision,
    /// Verified RANSAC inliers of the best known track (0 when not matched).
    pub inliers: u32,
}

/// One line of `frames.jsonl` (see docs/sitl.md).
#[derive(Clone, Debug, Serialize)]
pub struct FrameRecord {
    /// Virtual time (s).
    pub time_s: f64,
    /// The PNG beside this file.
    pub png: String,
    /// True camera position, world ENU (m).
    pub p_enu_m: [f64; 3],
    /// True camera yaw, ENU (rad, 0 = east, counter-clockwise).
    pub yaw_rad: f64,
    /// Optical axis elevation above the horizon (rad).
    pub tilt_rad: f64,
    /// Every landmark in the field of view and range, in world order.
    pub landmarks: Vec<LandmarkRecord>,
}

/// The front end.
pub struct SiftFrontEnd {
    params: CameraParams,
    image: ImageParams,
    scene: Scene,
    renderer: Renderer,
    matcher: Matcher,
    store: ViewStore,
    rng: ChaCha8Rng,
    seed: u64,
    next_track_id: u32,
    /// Landmarks detected in the previous frame: truth id → track id.
    tracked: BTreeMap<u32, u32>,
    /// Which landmark each track was created for (to count wrong matches).
    truth_of_track: BTreeMap<u32, u32>,
    stats: SiftStats,
    save_dir: Option<PathBuf>,
    frames_saved: u64,
}

impl std::fmt::Debug for SiftFrontEnd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SiftFrontEnd")
            .field("stats", &self.stats)
            .field("tracks", &self.truth_of_track.len())
            .finish_non_exhaustive()
    }
}

/// The matcher's region for a rendered pixel box. Render boxes are inclusive pixel indices with
/// centres at i + 0.5; the matcher's pixel centres sit at integers, so pixel i spans
/// [i − 0.5, i + 0.5).
pub(crate) fn matcher_region(b: sightline_render::PixelBox) -> PixelBox {
    PixelBox {
        u_min: f64::from(b.u_min) - 0.5,
        v_min: f64::from(b.v_min) - 0.5,
        u_max: f64::from(b.u_max) + 0.5,
        v_max: f64::from(b.v_max) + 0.5,
    }
}

/// splitmix64: a frame's render seed from the flight's seed and its time, so a frame's noise
/// does not depend on which frames were rendered before it.
fn mix(seed: u64, t: u64) -> u64 {
    let mut z = seed ^ t.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl SiftFrontEnd {
    /// The front end of `world`, its noise from `rng` and its images from `seed`.
    pub fn new(world: &World, rng: ChaCha8Rng, seed: u64) -> Result<Self, SitlError> {
        let params: MatcherParams = toml::Value::Table(world.matcher.clone())
            .try_into()
            .map_err(|e: toml::de::Error| SitlError::InvalidWorld {
                field: "matcher".into(),
                message: e.to_string(),
            })?;
        let matcher = Matcher::new(params.clone())?;
        Ok(SiftFrontEnd {
            params: world.camera,
            image: world.image.clone(),
            scene: appearance::scene(world)?,
            renderer: Renderer::new(),
            store: ViewStore::new(&params),
            matcher,
            rng,
            seed,
            next_track_id: 1,
            tracked: BTreeMap::new(),
            truth_of_track: BTreeMap::new(),
            stats: SiftStats::default(),
            save_dir: None,
            frames_saved: 0,
        })
    }

    /// Writes every camera frame as PNG into `dir`, with one JSON line per frame in
    /// `dir/frames.jsonl` (rendering every frame, not only those a decision needs).
    pub fn save_frames(&mut self, dir: PathBuf) -> Result<(), SitlError> {
        std::fs::create_dir_all(&dir).map_err(|source| SitlError::Io {
            path: dir.clone(),
            op: "create",
            source,
        })?;
        self.save_dir = Some(dir);
        Ok(())
    }

    /// The counts so far.
    pub fn stats(&self) -> SiftStats {
        self.stats
    }

    /// Bytes of descriptors held for `track_id`'s stored views.
    pub fn stored_bytes(&self, track_id: u32) -> usize {
        self.store.bytes(TrackId(track_id))
    }

    /// The largest descriptor store of any track (bytes).
    pub fn max_stored_bytes(&self) -> usize {
        self.store
            .tracks()
            .map(|(id, _)| self.store.bytes(id))
            .max()
            .unwrap_or(0)
    }

    /// Track identities issued so far for ground-truth landmark `truth_id`, oldest first.
    pub fn tracks_of(&self, truth_id: u32) -> Vec<u32> {
        self.truth_of_track
            .iter()
            .filter(|&(_, t)| *t == truth_id)
            .map(|(id, _)| *id)
            .collect()
    }

    fn new_track(&mut self, truth_id: u32) -> u32 {
        let id = self.next_track_id;
        self.next_track_id += 1;
        self.truth_of_track.insert(id, truth_id);
        id
    }

    /// Angle from `los` to the nearest stored view of `track` (π when it has none).
    fn nearest_view_rad(&self, track: u32, los: [f64; 3]) -> f64 {
        self.store
            .views(TrackId(track))
            .iter()
            .map(|v| sightline_vision::angle_between(v.los_world(), los))
            .fold(std::f64::consts::PI, f64::min)
    }

    /// SIFT features of the landmark's visible region, and the region.
    fn features(
        &mut self,
        frame: &Frame,
        b: sightline_render::PixelBox,
    ) -> Result<sightline_vision::Features, SitlError> {
        let img = &frame.image;
        let view = ImageView::new(img.width, img.height, &img.data)?;
        Ok(self.matcher.extract(view, matcher_region(b))?)
    }

    /// One camera frame: detections of every landmark in view, in world order.
    pub fn observe(
        &mut self,
        time_us: u64,
        p_world: &Vector3<f64>,
        yaw_rad: f64,
        landmarks: &[Landmark],
    ) -> Vec<Detection> {
        let p = self.params;
        let in_view: Vec<(usize, Vector3<f64>)> = landmarks
            .iter()
            .enumerate()
            .map(|(i, l)| (i, l.p_world - p_world))
            .filter(|(_, r)| in_fov_and_range(&p, r, yaw_rad))
            .collect();
        let los = |r: &Vector3<f64>| {
            let u = r.normalize();
            [u.x, u.y, u.z]
        };
        let needs_image = self.save_dir.is_some()
            || in_view.iter().any(|(i, r)| {
                let id = landmarks[*i].id;
                match self.tracked.get(&id) {
                    None => true,
                    Some(&t) => self.nearest_view_rad(t, los(r)) > STORE_SPACING_RAD,
                }
            });
        if in_view.is_empty() && self.save_dir.is_none() {
            self.tracked.clear();
            return Vec::new();
        }
        let frame = if needs_image {
            let pose = appearance::camera_pose(p_world, yaw_rad, p.tilt_rad);
            match self.renderer.render(
                &self.scene,
                &self.image.intrinsics,
                &pose,
                &self.image.sensor,
                mix(self.seed, time_us),
            ) {
                Ok(f) => {
                    self.stats.frames_rendered += 1;
                    Some(f)
                }
                Err(e) => {
                    self.stats.errors += 1;
                    tracing::warn!("camera: cannot render the frame at {time_us} µs: {e}");
                    None
                }
            }
        } else {
            None
        };
        let mut out = Vec::new();
        let mut records = Vec::new();
        let mut tracked = BTreeMap::new();
        for (i, r) in in_view {
            let l = &landmarks[i];
            let dir = los(&r);
            let seen = frame
                .as_ref()
                .and_then(|f| f.objects.iter().find(|o| o.id == l.id).copied());
            let visible_px = seen.map_or(0, |o| o.visible_px);
            let pixel_box = seen.and_then(|o| o.pixel_box);
            let mut record = LandmarkRecord {
                truth_id: l.id,
                track_id: None,
                pixel_box: pixel_box.map(|b| [b.u_min, b.v_min, b.u_max, b.v_max]),
                visible_px,
                decision: Decision::Occluded,
                inliers: 0,
            };
            let hidden = frame.is_some() && visible_px < self.image.min_visible_px;
            let prev = self.tracked.get(&l.id).copied();
            if hidden || (prev.is_none() && frame.is_none()) {
                records.push(record);
                continue;
            }
            let decided = match (prev, &frame, pixel_box) {
                (Some(t), _, b) => {
                    // Tracked: store a view once the line of sight has turned far enough.
                    if let (Some(f), Some(b)) = (&frame, b)
                        && self.nearest_view_rad(t, dir) > STORE_SPACING_RAD
                    {
                        self.store_view(f, b, t, dir);
                    }
                    Some((t, Decision::Tracked, 0, 0.0))
                }
                (None, Some(f), Some(b)) => self.decide(f, b, l.id, dir),
                _ => None,
            };
            let Some((track_id, decision, inliers, reid_angle_rad)) = decided else {
                records.push(record);
                continue;
            };
            record.track_id = Some(track_id);
            record.decision = decision;
            record.inliers = inliers;
            records.push(record);
            tracked.insert(l.id, track_id);
            out.push(measure(
                &p,
                &mut self.rng,
                &r,
                yaw_rad,
                Identity {
                    time_us,
                    track_id,
                    truth_id: l.id,
                    new_track: decision == Decision::New,
                    reid_angle_rad,
                },
            ));
        }
        self.tracked = tracked;
        if let (Some(dir), Some(f)) = (self.save_dir.clone(), &frame) {
            self.save(&dir, f, time_us, p_world, yaw_rad, records);
        }
        out
    }

    /// A landmark came into view: match it against every known track.
    fn decide(
        &mut self,
        frame: &Frame,
        b: sightline_render::PixelBox,
        truth_id: u32,
        dir: [f64; 3],
    ) -> Option<(u32, Decision, u32, f64)> {
        let feats = match self.features(frame, b) {
            Ok(f) => f,
            Err(e) => {
                self.stats.errors += 1;
                tracing::warn!("camera: landmark {truth_id}: {e}");
                return None;
            }
        };
        let ident = match self.matcher.identify(&feats, &self.store) {
            Ok(i) => i,
            Err(e) => {
                self.stats.errors += 1;
                tracing::warn!("camera: landmark {truth_id}: {e}");
                return None;
            }
        };
        self.stats.decisions += 1;
        let (track, decision, inliers) = match ident.best {
            Some(m) => {
                let t = m.track_id.0;
                if self.truth_of_track.get(&t) == Some(&truth_id) {
                    self.stats.reidentified += 1;
                    (t, Decision::Reidentified, m.inliers)
                } else {
                    self.stats.wrong_matches += 1;
                    (t, Decision::WrongMatch, m.inliers)
                }
            }
            None => {
                self.stats.new_tracks += 1;
                let best = ident.scores.iter().map(|s| s.inliers).max().unwrap_or(0);
                (self.new_track(truth_id), Decision::New, best)
            }
        };
        let angle = if decision == Decision::New {
            0.0
        } else {
            self.nearest_view_rad(track, dir)
        };
        if !feats.is_empty() {
            self.insert_view(track, dir, feats);
        }
        Some((track, decision, inliers, angle))
    }

    fn store_view(
        &mut self,
        frame: &Frame,
        b: sightline_render::PixelBox,
        track: u32,
        dir: [f64; 3],
    ) {
        match self.features(frame, b) {
            Ok(f) if !f.is_empty() => self.insert_view(track, dir, f),
            Ok(_) => {}
            Err(e) => {
                self.stats.errors += 1;
                tracing::warn!("camera: track {track}: {e}");
            }
        }
    }

    fn insert_view(&mut self, track: u32, dir: [f64; 3], f: sightline_vision::Features) {
        match self.store.insert(TrackId(track), dir, f) {
            Ok(_) => self.stats.views_stored += 1,
            Err(e) => {
                self.stats.errors += 1;
                tracing::warn!("camera: track {track}: {e}");
            }
        }
    }

    fn save(
        &mut self,
        dir: &std::path::Path,
        f: &Frame,
        time_us: u64,
        p_world: &Vector3<f64>,
        yaw_rad: f64,
        landmarks: Vec<LandmarkRecord>,
    ) {
        let png = format!("frame-{:06}.png", self.frames_saved);
        self.frames_saved += 1;
        if let Err(e) = f.image.save_png(dir.join(&png)) {
            self.stats.errors += 1;
            tracing::warn!("camera: {e}");
        }
        let rec = FrameRecord {
            time_s: time_us as f64 * 1e-6,
            png,
            p_enu_m: [p_world.x, p_world.y, p_world.z],
            yaw_rad,
            tilt_rad: self.params.tilt_rad,
            landmarks,
        };
        let line = serde_json::to_string(&rec).unwrap_or_default();
        let path = dir.join("frames.jsonl");
        let wrote = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .and_then(|mut file| {
                use std::io::Write;
                writeln!(file, "{line}")
            });
        if let Err(e) = wrote {
            self.stats.errors += 1;
            tracing::warn!("camera: {}: {e}", path.display());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// One box landmark at the origin, the camera level at 6 m and `range` away at bearing
    /// `deg` (from the landmark, ENU), looking at it.
    fn world() -> World {
        let mut w = World::random(11, 1);
        w.landmarks[0].p_world = Vector3::zeros();
        w.camera.front_end = crate::appearance::FrontEndKind::Sift;
        w.camera.range_m = 80.0;
        w
    }

    fn at(deg: f64, range: f64) -> (Vector3<f64>, f64) {
        let a = deg.to_radians();
        let p = Vector3::new(range * a.cos(), range * a.sin(), 6.0);
        // Aim at the box's middle (4 m up) horizontally: yaw towards the landmark.
        (p, (-p.y).atan2(-p.x))
    }

    fn front_end(w: &World) -> SiftFrontEnd {
        SiftFrontEnd::new(w, ChaCha8Rng::seed_from_u64(1), 7).unwrap()
    }

    #[test]
    fn a_landmark_seen_again_from_near_its_view_is_reidentified_and_from_behind_is_new() {
        let w = world();
        let mut cam = front_end(&w);
        let (p0, y0) = at(180.0, 25.0);
        let first = cam.observe(0, &p0, y0, &w.landmarks);
        assert_eq!(first.len(), 1);
        assert!(first[0].new_track);
        let t = first[0].track_id;
        // Out of view for a frame (looking away), then back 10° around: the matcher decides.
        assert!(cam.observe(1, &p0, y0 + 3.0, &w.landmarks).is_empty());
        let (p1, y1) = at(190.0, 25.0);
        let again = cam.observe(2, &p1, y1, &w.landmarks);
        assert_eq!(again[0].track_id, t, "{:?}", cam.stats());
        assert!(!again[0].new_track);
        assert_eq!(cam.stats().reidentified, 1);
        // Away, then from the far side (the opposite faces carry other textures): a new track.
        assert!(cam.observe(3, &p1, y1 + 3.0, &w.landmarks).is_empty());
        let (p2, y2) = at(0.0, 25.0);
        let behind = cam.observe(4, &p2, y2, &w.landmarks);
        assert!(behind[0].new_track, "{:?}", cam.stats());
        assert_ne!(behind[0].track_id, t);
        assert_eq!(cam.tracks_of(w.landmarks[0].id).len(), 2);
        assert_eq!(cam.stats().wrong_matches, 0);
    }

    #[test]
    fn a_landmark_that_stays_in_view_keeps_its_track_without_matching() {
        let w = world();
        let mut cam = front_end(&w);
        let mut ids = Vec::new();
        for k in 0..40 {
            // Sliding 2° a frame, 80° in all: tracking, not matching, keeps the identity.
            let (p, y) = at(140.0 + 2.0 * f64::from(k), 30.0);
            let d = cam.observe(k as u64, &p, y, &w.landmarks);
            ids.push(d[0].track_id);
        }
        assert!(ids.iter().all(|&i| i == ids[0]), "{ids:?}");
        assert_eq!(cam.stats().decisions, 1);
        // Views were stored along the way (every ~5°), capped per track.
        assert!(cam.stats().views_stored > 3, "{:?}", cam.stats());
        assert!(cam.max_stored_bytes() <= sightline_vision::MAX_DESCRIPTOR_BYTES_PER_TRACK);
    }

    #[test]
    fn frames_are_saved_with_one_json_line_each() {
        let w = world();
        let mut cam = front_end(&w);
        let dir = std::env::temp_dir().join(format!("sightline-frames-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        cam.save_frames(dir.clone()).unwrap();
        let (p, y) = at(180.0, 25.0);
        cam.observe(0, &p, y, &w.landmarks);
        cam.observe(100_000, &p, y, &w.landmarks);
        let lines = std::fs::read_to_string(dir.join("frames.jsonl")).unwrap();
        let recs: Vec<serde_json::Value> = lines
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(recs.len(), 2);
        assert_eq!(recs[0]["landmarks"][0]["decision"], "new");
        assert_eq!(recs[1]["landmarks"][0]["decision"], "tracked");
        assert!(dir.join(recs[1]["png"].as_str().unwrap()).exists());
        let _ = std::fs::remove_dir_all(&dir);
    }
}

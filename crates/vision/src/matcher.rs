//! The matcher: SIFT extraction on a landmark region and identification against stored views.

use opencv::core::{self, DMatch, KeyPoint, Mat, Ptr, Vector};
use opencv::features2d::{BFMatcher, SIFT};
use opencv::imgproc;
use opencv::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{CvContext, VisionError};
use crate::features::{DESCRIPTOR_LEN, Features};
use crate::image::{ImageView, PixelBox, Window};
use crate::params::MatcherParams;
use crate::store::{StoredView, TrackId, ViewStore};
use crate::verify::{Correspondence, face_inliers};

/// SIFT's layers per octave, contrast and edge thresholds and base blur: Lowe's values,
/// which are OpenCV's defaults.
const SIFT_OCTAVE_LAYERS: i32 = 3;
const SIFT_CONTRAST_THRESHOLD: f64 = 0.04;
const SIFT_EDGE_THRESHOLD: f64 = 10.0;
const SIFT_SIGMA: f64 = 1.6;

/// The known landmark a query was re-identified as.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct TrackMatch {
    /// The landmark's identity.
    pub track_id: TrackId,
    /// Verified inliers, summed over faces.
    pub inliers: u32,
    /// Index into [`ViewStore::views`] of the view that gave them.
    pub view_index: usize,
}

/// How well a query matched one known track (its best view).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct TrackScore {
    /// The track.
    pub track_id: TrackId,
    /// Verified inliers of the best view, summed over faces; 0 when none was verified.
    pub inliers: u32,
    /// The view that gave `inliers`, `None` when no view had enough matches to verify.
    pub view_index: Option<usize>,
    /// Inliers per counted face of that view, in the order fitted.
    pub faces: Vec<u32>,
    /// Most matches surviving the ratio test in any one view of the track.
    pub putative_matches: u32,
}

/// The matcher's decision for one query region.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Identification {
    /// The best-scoring track when its inliers reach `min_inliers`; `None` means a new
    /// landmark, and the caller issues a new track id.
    pub best: Option<TrackMatch>,
    /// Inliers of the second-best track (0 with fewer than two tracks): the margin of the call.
    pub runner_up_inliers: u32,
    /// Every known track's score, by ascending track id.
    pub scores: Vec<TrackScore>,
    /// Keypoints in the query.
    pub query_keypoints: usize,
}

impl Identification {
    /// The re-identified track, if any.
    pub fn track_id(&self) -> Option<TrackId> {
        self.best.map(|b| b.track_id)
    }
}

/// Score of a query against one stored view.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct ViewScore {
    /// Matches surviving the ratio test and one-to-one pruning.
    pub putative_matches: u32,
    /// Inliers per counted face, in the order fitted.
    pub faces: Vec<u32>,
}

impl ViewScore {
    /// Verified inliers, summed over faces.
    pub fn inliers(&self) -> u32 {
        self.faces.iter().sum()
    }
}

/// SIFT + Lowe's ratio test + USAC homographies per face, deterministic for a given seed.
pub struct Matcher {
    params: MatcherParams,
    sift: Ptr<SIFT>,
    bf: Ptr<BFMatcher>,
    /// One stored view's descriptors as `f32`, reused across views.
    view_f32: Vec<f32>,
}

impl std::fmt::Debug for Matcher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Matcher")
            .field("params", &self.params)
            .finish_non_exhaustive()
    }
}

impl Matcher {
    /// Validates `params` and builds the OpenCV objects.
    ///
    /// Sets OpenCV to one thread for the whole process: its parallel loops merge per-thread
    /// keypoint lists in an order that depends on scheduling, and the budget is one core anyway.
    pub fn new(params: MatcherParams) -> Result<Self, VisionError> {
        params.validate()?;
        core::set_num_threads(1).op("set_num_threads")?;
        // nfeatures = 0: OpenCV would cap before the region mask; the cap applies after it.
        let sift = SIFT::create_with_descriptor_type(
            0,
            SIFT_OCTAVE_LAYERS,
            SIFT_CONTRAST_THRESHOLD,
            SIFT_EDGE_THRESHOLD,
            SIFT_SIGMA,
            core::CV_8U,
        )
        .op("SIFT create")?;
        let bf = BFMatcher::create(core::NORM_L2SQR, false).op("BFMatcher create")?;
        Ok(Self {
            params,
            sift,
            bf,
            view_f32: Vec::new(),
        })
    }

    /// The parameters in force.
    pub fn params(&self) -> &MatcherParams {
        &self.params
    }

    fn seed_rng(&self) -> Result<(), VisionError> {
        // OpenCV's RNG is per thread: seeding before every call makes results independent of
        // call history and of the calling thread.
        core::set_rng_seed(i32::from_ne_bytes(self.params.seed.to_ne_bytes())).op("set_rng_seed")
    }

    /// SIFT features of the landmark seen in `region` of `image`.
    ///
    /// SIFT runs on the region grown by `region_margin_px` and clipped to the image, so that
    /// keypoints near the region's edge have their full support, after shrinking it so the
    /// region's long side is at most `max_region_px`; keypoints are kept only inside the region
    /// itself, the `max_keypoints` strongest, with positions in full-image pixels.
    pub fn extract(
        &mut self,
        image: ImageView<'_>,
        region: PixelBox,
    ) -> Result<Features, VisionError> {
        image.validate()?;
        let outside = || VisionError::RegionOutsideImage {
            region,
            width: image.width,
            height: image.height,
        };
        Window::covering(&region, image.width, image.height).ok_or_else(outside)?;
        let context = Window::covering(
            &region.grown(f64::from(self.params.region_margin_px)),
            image.width,
            image.height,
        )
        .ok_or_else(outside)?;
        self.seed_rng()?;

        // Large regions are shrunk to `max_region_px` on their long side: SIFT's cost grows
        // with pixels (it first doubles the image), and it is scale-invariant anyway.
        let long_side = (region.u_max - region.u_min).max(region.v_max - region.v_min);
        let max_side = f64::from(self.params.max_region_px);
        let scale = if long_side > max_side {
            max_side / long_side
        } else {
            1.0
        };
        let mut full = Mat::new_rows_cols_with_default(
            context.height() as i32,
            context.width() as i32,
            core::CV_8U,
            core::Scalar::all(0.0),
        )
        .op("region buffer")?;
        context.copy_into(&image, full.data_bytes_mut().op("region buffer")?);
        let mut shrunk = Mat::default();
        if scale < 1.0 {
            let size = core::Size::new(
                ((f64::from(context.width()) * scale).round() as i32).max(1),
                ((f64::from(context.height()) * scale).round() as i32).max(1),
            );
            imgproc::resize(&full, &mut shrunk, size, 0.0, 0.0, imgproc::INTER_AREA)
                .op("resize region")?;
        }
        let work: &Mat = if scale < 1.0 { &shrunk } else { &full };
        // Actual factors after rounding; resize maps pixel centres as x_w = (x + 0.5) s - 0.5.
        let (su, sv) = (
            f64::from(work.cols()) / f64::from(context.width()),
            f64::from(work.rows()) / f64::from(context.height()),
        );
        let (du, dv) = (f64::from(context.col0), f64::from(context.row0));
        let to_full = |p: core::Point2f| {
            [
                ((f64::from(p.x) + 0.5) / su - 0.5 + du) as f32,
                ((f64::from(p.y) + 0.5) / sv - 0.5 + dv) as f32,
            ]
        };

        // Keypoints only inside the region: the margin is SIFT's context, not the landmark.
        let mut mask = Mat::new_rows_cols_with_default(
            work.rows(),
            work.cols(),
            core::CV_8U,
            core::Scalar::all(0.0),
        )
        .op("region mask")?;
        {
            let cols = work.cols() as usize;
            let bytes = mask.data_bytes_mut().op("region mask")?;
            for (i, px) in bytes.iter_mut().enumerate() {
                let p = core::Point2f::new((i % cols) as f32, (i / cols) as f32);
                let [u, v] = to_full(p);
                if region.contains(f64::from(u), f64::from(v)) {
                    *px = 255;
                }
            }
        }
        let mut keypoints = Vector::<KeyPoint>::new();
        let mut descriptors = Mat::default();
        self.sift
            .detect_and_compute(work, &mask, &mut keypoints, &mut descriptors, false)
            .op("SIFT detect_and_compute")?;
        if keypoints.is_empty() {
            return Ok(Features::default());
        }
        let bytes = descriptors.data_bytes().op("read descriptors")?;
        if descriptors.cols() as usize != DESCRIPTOR_LEN
            || descriptors.rows() as usize != keypoints.len()
        {
            return Err(VisionError::OpenCv {
                op: "SIFT detect_and_compute",
                code: core::StsUnmatchedSizes,
                message: format!(
                    "{} descriptors of {} bytes for {} keypoints",
                    descriptors.rows(),
                    descriptors.cols(),
                    keypoints.len()
                ),
            });
        }
        // Strongest first; the stable sort breaks equal responses by detection order.
        let mut order: Vec<(usize, KeyPoint)> = keypoints.iter().enumerate().collect();
        order.sort_by(|a, b| b.1.response().total_cmp(&a.1.response()));
        order.truncate(self.params.max_keypoints as usize);
        let mut positions = Vec::with_capacity(order.len());
        let mut kept = Vec::with_capacity(order.len() * DESCRIPTOR_LEN);
        for (i, kp) in order {
            positions.push(to_full(kp.pt()));
            kept.extend_from_slice(&bytes[i * DESCRIPTOR_LEN..(i + 1) * DESCRIPTOR_LEN]);
        }
        Features::new(positions, kept)
    }

    /// Scores `query` against one stored view: k = 2 nearest neighbours (L2) with Lowe's
    /// ratio test, one match per view keypoint and per query position, then homographies.
    pub fn score_view(
        &mut self,
        query: &Features,
        view: &Features,
    ) -> Result<ViewScore, VisionError> {
        self.seed_rng()?;
        let query_f32 = widen(query);
        let matches = self.putative_matches(query, &query_f32, view)?;
        self.verify(matches)
    }

    fn verify(&self, matches: Vec<Correspondence>) -> Result<ViewScore, VisionError> {
        let putative_matches = matches.len() as u32;
        let faces = if matches.len() >= self.params.min_face_inliers as usize {
            face_inliers(&self.params, &matches)?
        } else {
            Vec::new()
        };
        Ok(ViewScore {
            putative_matches,
            faces,
        })
    }

    /// Ratio-test matches of `query` (with its descriptors widened to `f32` in `query_f32`)
    /// in `view`.
    fn putative_matches(
        &mut self,
        query: &Features,
        query_f32: &[f32],
        view: &Features,
    ) -> Result<Vec<Correspondence>, VisionError> {
        // Ratio test needs a second neighbour.
        if query.is_empty() || view.len() < 2 {
            return Ok(Vec::new());
        }
        // OpenCV's brute-force L2 on floats is SIMD and about 3.5x faster than on bytes here,
        // so the stored bytes are widened per view (linear in the view, against the quadratic
        // distance count) into a buffer kept across calls.
        self.view_f32.clear();
        self.view_f32
            .extend(view.descriptors().iter().map(|&b| f32::from(b)));
        let q = f32_mat(query_f32, query.len())?;
        let t = f32_mat(&self.view_f32, view.len())?;
        let mut knn = Vector::<Vector<DMatch>>::new();
        // Squared distances (no square roots); the ratio test squares the ratio to match.
        self.bf
            .knn_train_match(&q, &t, &mut knn, 2, &core::no_array(), false)
            .op("BFMatcher knn_train_match")?;
        let ratio_sq = self.params.ratio * self.params.ratio;

        // Best match per view keypoint, then per query position (SIFT gives one position
        // several orientations; each would otherwise count as its own inlier).
        let mut by_train: Vec<Option<DMatch>> = vec![None; view.len()];
        for pair in knn.iter() {
            if pair.len() < 2 {
                continue;
            }
            let (m0, m1) = (pair.get(0).op("knn pair")?, pair.get(1).op("knn pair")?);
            if m0.distance >= ratio_sq * m1.distance {
                continue;
            }
            let slot = &mut by_train[m0.train_idx as usize];
            if slot.is_none_or(|s| m0.distance < s.distance) {
                *slot = Some(m0);
            }
        }
        let mut kept: Vec<DMatch> = by_train.into_iter().flatten().collect();
        kept.sort_by(|a, b| {
            a.distance
                .total_cmp(&b.distance)
                .then(a.query_idx.cmp(&b.query_idx))
        });
        let qpos = query.positions_px();
        let mut seen: Vec<[u32; 2]> = Vec::with_capacity(kept.len());
        let mut out = Vec::with_capacity(kept.len());
        for m in kept {
            let p = qpos[m.query_idx as usize];
            let key = [p[0].to_bits(), p[1].to_bits()];
            if seen.contains(&key) {
                continue;
            }
            seen.push(key);
            out.push(Correspondence {
                view_px: view.positions_px()[m.train_idx as usize],
                query_px: p,
            });
        }
        Ok(out)
    }

    /// Identifies `query` among the tracks of `store`.
    ///
    /// Per track, every view gets its ratio-test matches; views are then verified from the
    /// most matches down, stopping once the rest cannot beat the best so far (verified inliers
    /// never exceed putative matches). The best track by inliers wins (ties: the lower id) and
    /// is re-identified when it reaches `min_inliers`.
    pub fn identify(
        &mut self,
        query: &Features,
        store: &ViewStore,
    ) -> Result<Identification, VisionError> {
        self.seed_rng()?;
        let query_f32 = widen(query);
        let mut scores = Vec::with_capacity(store.len());
        for (track_id, views) in store.tracks() {
            scores.push(self.score_track(query, &query_f32, track_id, views)?);
        }
        let mut ranked: Vec<&TrackScore> = scores.iter().collect();
        ranked.sort_by(|a, b| b.inliers.cmp(&a.inliers).then(a.track_id.cmp(&b.track_id)));
        let best = ranked.first().and_then(|s| {
            (s.inliers >= self.params.min_inliers).then(|| TrackMatch {
                track_id: s.track_id,
                inliers: s.inliers,
                view_index: s.view_index.unwrap_or(0),
            })
        });
        let runner_up_inliers = ranked.get(1).map_or(0, |s| s.inliers);
        Ok(Identification {
            best,
            runner_up_inliers,
            scores,
            query_keypoints: query.len(),
        })
    }

    fn score_track(
        &mut self,
        query: &Features,
        query_f32: &[f32],
        track_id: TrackId,
        views: &[StoredView],
    ) -> Result<TrackScore, VisionError> {
        let mut candidates = Vec::with_capacity(views.len());
        for (i, v) in views.iter().enumerate() {
            candidates.push((i, self.putative_matches(query, query_f32, v.features())?));
        }
        let putative_matches = candidates.iter().map(|c| c.1.len()).max().unwrap_or(0) as u32;
        candidates.sort_by(|a, b| b.1.len().cmp(&a.1.len()).then(a.0.cmp(&b.0)));
        let mut best: Option<(usize, ViewScore)> = None;
        for (i, matches) in candidates {
            let bound = matches.len() as u32;
            if bound < self.params.min_face_inliers
                || best.as_ref().is_some_and(|b| bound <= b.1.inliers())
            {
                break;
            }
            let score = self.verify(matches)?;
            if best
                .as_ref()
                .is_none_or(|b| score.inliers() > b.1.inliers())
            {
                best = Some((i, score));
            }
        }
        let (view_index, faces) = match best {
            Some((i, s)) if s.inliers() > 0 => (Some(i), s.faces),
            _ => (None, Vec::new()),
        };
        Ok(TrackScore {
            track_id,
            inliers: faces.iter().sum(),
            view_index,
            faces,
            putative_matches,
        })
    }
}

/// Descriptor bytes as `f32`, OpenCV's fast path for L2.
fn widen(f: &Features) -> Vec<f32> {
    f.descriptors().iter().map(|&b| f32::from(b)).collect()
}

/// A zero-copy `rows x 128` `CV_32F` view of widened descriptors.
fn f32_mat(data: &[f32], rows: usize) -> Result<opencv::boxed_ref::BoxedRef<'_, Mat>, VisionError> {
    Mat::new_rows_cols_with_data(rows as i32, DESCRIPTOR_LEN as i32, data).op("wrap descriptors")
}

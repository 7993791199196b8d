//! The matcher: SIFT extraction on a landmark region and identification against stored views.

use opencv::core::{self, DMatch, KeyPoint, Mat, Ptr, Vector};
use opencv::features2d::{BFMatcher, SIFT};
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
    /// Inliers per counted face of that view, largest first.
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
    /// Inliers per counted face, largest first.
    pub faces: Vec<u32>,
}

impl ViewScore {
    /// Verified inliers, summed over faces.
    pub fn inliers(&self) -> u32 {
        self.faces.iter().sum()
    }
}

/// SIFT + Lowe's ratio test + RANSAC homographies, deterministic for a given seed.
pub struct Matcher {
    params: MatcherParams,
    sift: Ptr<SIFT>,
    bf: Ptr<BFMatcher>,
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
        // nfeatures = 0: keep every keypoint here; the cap applies after the region filter.
        let sift = SIFT::create_with_descriptor_type(
            0,
            SIFT_OCTAVE_LAYERS,
            SIFT_CONTRAST_THRESHOLD,
            SIFT_EDGE_THRESHOLD,
            SIFT_SIGMA,
            core::CV_8U,
        )
        .op("SIFT create")?;
        let bf = BFMatcher::create(core::NORM_L2, false).op("BFMatcher create")?;
        Ok(Self { params, sift, bf })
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
    /// keypoints near the region's edge have their full support; keypoints are then kept only
    /// inside the region itself, the `max_keypoints` strongest, with positions in full-image
    /// pixels.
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

        let pixels = context.copy_from(&image);
        let mat =
            Mat::new_rows_cols_with_data(context.height() as i32, context.width() as i32, &pixels)
                .op("wrap region pixels")?;
        let mut detected = Vector::<KeyPoint>::new();
        self.sift
            .detect(&mat, &mut detected, &core::no_array())
            .op("SIFT detect")?;

        let (du, dv) = (context.col0 as f32, context.row0 as f32);
        let mut kept: Vec<(usize, KeyPoint)> = detected
            .iter()
            .enumerate()
            .filter(|(_, kp)| {
                let p = kp.pt();
                region.contains(f64::from(p.x + du), f64::from(p.y + dv))
            })
            .collect();
        // Strongest first; the stable sort breaks equal responses by detection order.
        kept.sort_by(|a, b| b.1.response().total_cmp(&a.1.response()));
        kept.truncate(self.params.max_keypoints as usize);
        if kept.is_empty() {
            return Ok(Features::default());
        }
        let mut keypoints: Vector<KeyPoint> = kept.into_iter().map(|(_, kp)| kp).collect();
        let mut descriptors = Mat::default();
        self.sift
            .compute(&mat, &mut keypoints, &mut descriptors)
            .op("SIFT compute")?;

        let bytes = descriptors.data_bytes().op("read descriptors")?;
        if descriptors.cols() as usize != DESCRIPTOR_LEN
            || descriptors.rows() as usize != keypoints.len()
        {
            return Err(VisionError::OpenCv {
                op: "SIFT compute",
                code: core::StsUnmatchedSizes,
                message: format!(
                    "{} descriptors of {} bytes for {} keypoints",
                    descriptors.rows(),
                    descriptors.cols(),
                    keypoints.len()
                ),
            });
        }
        let positions = keypoints
            .iter()
            .map(|kp| {
                let p = kp.pt();
                [p.x + du, p.y + dv]
            })
            .collect();
        Features::new(positions, bytes.to_vec())
    }

    /// Scores `query` against one stored view: k = 2 nearest neighbours (L2) with Lowe's
    /// ratio test, one match per view keypoint and per query position, then homographies.
    pub fn score_view(
        &mut self,
        query: &Features,
        view: &Features,
    ) -> Result<ViewScore, VisionError> {
        self.seed_rng()?;
        let matches = self.putative_matches(query, view)?;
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

    fn putative_matches(
        &self,
        query: &Features,
        view: &Features,
    ) -> Result<Vec<Correspondence>, VisionError> {
        // Ratio test needs a second neighbour.
        if query.is_empty() || view.len() < 2 {
            return Ok(Vec::new());
        }
        let q = descriptor_mat(query)?;
        let t = descriptor_mat(view)?;
        let mut knn = Vector::<Vector<DMatch>>::new();
        self.bf
            .knn_train_match(&q, &t, &mut knn, 2, &core::no_array(), false)
            .op("BFMatcher knn_train_match")?;

        // Best match per view keypoint, then per query position (SIFT gives one position
        // several orientations; each would otherwise count as its own inlier).
        let mut by_train: Vec<Option<DMatch>> = vec![None; view.len()];
        for pair in knn.iter() {
            if pair.len() < 2 {
                continue;
            }
            let (m0, m1) = (pair.get(0).op("knn pair")?, pair.get(1).op("knn pair")?);
            if m0.distance >= self.params.ratio * m1.distance {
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
        let mut scores = Vec::with_capacity(store.len());
        for (track_id, views) in store.tracks() {
            scores.push(self.score_track(query, track_id, views)?);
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
        &self,
        query: &Features,
        track_id: TrackId,
        views: &[StoredView],
    ) -> Result<TrackScore, VisionError> {
        let mut candidates = Vec::with_capacity(views.len());
        for (i, v) in views.iter().enumerate() {
            candidates.push((i, self.putative_matches(query, v.features())?));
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

/// A zero-copy `rows x 128` `CV_8U` view of the descriptors.
fn descriptor_mat(f: &Features) -> Result<opencv::boxed_ref::BoxedRef<'_, Mat>, VisionError> {
    Mat::new_rows_cols_with_data(f.len() as i32, DESCRIPTOR_LEN as i32, f.descriptors())
        .op("wrap descriptors")
}

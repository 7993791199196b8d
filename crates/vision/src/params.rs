//! Matcher parameters: read from config, validated once, with errors that name the key.

use serde::{Deserialize, Serialize};

use crate::error::VisionError;
use crate::features::DESCRIPTOR_LEN;

/// Upper bound on the descriptor bytes one landmark may hold in the store (2 MB).
pub const MAX_DESCRIPTOR_BYTES_PER_TRACK: usize = 2_000_000;

/// What the matcher needs to decide re-identification. Every field has a default, so a config
/// names only what it changes; an unknown key is an error rather than silently ignored.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MatcherParams {
    /// Lowe's ratio: a match survives when its nearest neighbour is closer than `ratio` times
    /// the second nearest (0 < ratio < 1).
    pub ratio: f32,
    /// Reprojection threshold of a homography inlier, full-image pixels.
    pub ransac_reproj_px: f64,
    /// Iteration cap of one homography fit (OpenCV's USAC).
    pub ransac_max_iters: u32,
    /// Verified inliers (summed over faces) at which a known landmark is re-identified.
    pub min_inliers: u32,
    /// Inliers a homography needs before its face counts at all; well above the 4 that any
    /// minimal sample explains for free, so chance fits on a wrong landmark add nothing.
    pub min_face_inliers: u32,
    /// Homographies fitted in turn per view, each on the matches the earlier ones left
    /// (a box shows at most three faces).
    pub max_faces: u32,
    /// SIFT keypoints kept per region, strongest first.
    pub max_keypoints: u32,
    /// Regions longer than this on either side are shrunk to it before SIFT, pixels: SIFT's
    /// cost grows with the region's area.
    pub max_region_px: u32,
    /// Views stored per track; when full, views are dropped to keep the rest spread over
    /// directions.
    pub max_views_per_track: u32,
    /// Context around the region that SIFT sees, pixels; keypoints are kept only inside the
    /// region itself.
    pub region_margin_px: u32,
    /// Seed of OpenCV's RNG, set before every extraction and identification.
    pub seed: u32,
}

impl Default for MatcherParams {
    fn default() -> Self {
        Self {
            ratio: 0.8,
            ransac_reproj_px: 3.0,
            ransac_max_iters: 2000,
            min_inliers: 12,
            min_face_inliers: 8,
            max_faces: 3,
            max_keypoints: 112,
            max_region_px: 112,
            max_views_per_track: 4,
            region_margin_px: 16,
            seed: 0,
        }
    }
}

fn invalid(key: &'static str, value: impl ToString, reason: &'static str) -> VisionError {
    VisionError::InvalidParam {
        key,
        value: value.to_string(),
        reason,
    }
}

impl MatcherParams {
    /// Checks every field, returning the first out-of-range one by key and value.
    pub fn validate(&self) -> Result<(), VisionError> {
        if !(self.ratio > 0.0 && self.ratio < 1.0) {
            return Err(invalid("ratio", self.ratio, "must lie in (0, 1)"));
        }
        if !(self.ransac_reproj_px.is_finite() && self.ransac_reproj_px > 0.0) {
            return Err(invalid(
                "ransac_reproj_px",
                self.ransac_reproj_px,
                "must be a finite number of pixels > 0",
            ));
        }
        if self.ransac_max_iters == 0 || self.ransac_max_iters > i32::MAX as u32 {
            return Err(invalid(
                "ransac_max_iters",
                self.ransac_max_iters,
                "must be at least 1 (and fit an i32)",
            ));
        }
        if self.min_face_inliers < 5 {
            return Err(invalid(
                "min_face_inliers",
                self.min_face_inliers,
                "must be at least 5: any 4 matches fit a homography exactly",
            ));
        }
        if self.min_inliers < self.min_face_inliers {
            return Err(invalid(
                "min_inliers",
                self.min_inliers,
                "must be at least min_face_inliers",
            ));
        }
        if !(1..=6).contains(&self.max_faces) {
            return Err(invalid("max_faces", self.max_faces, "must lie in 1..=6"));
        }
        if self.max_keypoints < self.min_inliers || self.max_keypoints > i32::MAX as u32 {
            return Err(invalid(
                "max_keypoints",
                self.max_keypoints,
                "must be at least min_inliers",
            ));
        }
        if !(16..=4096).contains(&self.max_region_px) {
            return Err(invalid(
                "max_region_px",
                self.max_region_px,
                "must lie in 16..=4096",
            ));
        }
        if self.max_views_per_track == 0 {
            return Err(invalid(
                "max_views_per_track",
                self.max_views_per_track,
                "must be at least 1",
            ));
        }
        let worst =
            self.max_keypoints as usize * self.max_views_per_track as usize * DESCRIPTOR_LEN;
        if worst > MAX_DESCRIPTOR_BYTES_PER_TRACK {
            return Err(invalid(
                "max_views_per_track",
                self.max_views_per_track,
                "max_views_per_track * max_keypoints * 128 descriptor bytes exceeds 2 MB per track",
            ));
        }
        if self.region_margin_px > 1024 {
            return Err(invalid(
                "region_margin_px",
                self.region_margin_px,
                "must be at most 1024",
            ));
        }
        Ok(())
    }
}

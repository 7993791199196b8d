//! Geometric verification of putative matches by homographies, one per planar face.
//!
//! Why a homography and not the fundamental matrix: landmarks are boxes with planar faces, and
//! the matches of one face all lie on one plane, where F is degenerate (a plane plus any point
//! off it fits many F's). A homography maps each point to a point, so an inlier must land within
//! `ransac_reproj_px` of where the face puts it rather than anywhere on an epipolar line: a far
//! tighter test against matches on a wrong landmark. Several faces may be seen at once, so the
//! fit is repeated on the matches the earlier faces left, up to `max_faces`, and the score is
//! the sum of the faces' inliers: a view across a box corner counts both faces (the largest
//! face alone would undercount such views by a third or more). A face counts only with at least
//! `min_face_inliers` inliers, well above the 4 that any minimal sample fits for free, so
//! summing cannot turn chance fits on a wrong landmark into a match; and a homography that
//! mirrors the image at an inlier (a sign change of its Jacobian, which no two views of the
//! front of a plane produce) does not count it.
//!
//! The estimator is OpenCV's USAC (`USAC_ACCURATE`: PROSAC-like sampling, SPRT, local
//! optimisation), not classic `RANSAC`: on 30 matches that are all outliers, the usual case for
//! a wrong landmark, classic RANSAC runs its 2000 iterations in ~28 ms, USAC stops in ~0.5 ms.
//! USAC seeds its own generator with a fixed state, so the fit is deterministic.

use opencv::calib3d;
use opencv::core::{Mat, Point2f, Vector};
use opencv::prelude::*;

use crate::error::{CvContext, VisionError};
use crate::params::MatcherParams;

/// RANSAC's confidence that it found the best model, before it stops early.
const RANSAC_CONFIDENCE: f64 = 0.995;

/// A putative match: a point in the stored view and its match in the query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Correspondence {
    pub view_px: [f32; 2],
    pub query_px: [f32; 2],
}

/// Fits up to `max_faces` homographies in turn and returns each counted face's inliers.
pub(crate) fn face_inliers(
    params: &MatcherParams,
    matches: &[Correspondence],
) -> Result<Vec<u32>, VisionError> {
    let min_face = params.min_face_inliers as usize;
    let mut remaining = matches.to_vec();
    let mut faces = Vec::new();
    while faces.len() < params.max_faces as usize && remaining.len() >= min_face {
        let Some(inlier) = fit_face(params, &remaining)? else {
            break;
        };
        let count = inlier.iter().filter(|&&b| b).count();
        if count < min_face {
            break;
        }
        faces.push(count as u32);
        let mut keep = inlier.iter().map(|b| !b);
        remaining.retain(|_| keep.next().unwrap_or(true));
    }
    Ok(faces)
}

/// One USAC homography and the matches it explains within `ransac_reproj_px`, or `None`
/// when OpenCV finds no model.
fn fit_face(
    params: &MatcherParams,
    matches: &[Correspondence],
) -> Result<Option<Vec<bool>>, VisionError> {
    let pt = |p: [f32; 2]| Point2f::new(p[0], p[1]);
    let src: Vector<Point2f> = matches.iter().map(|m| pt(m.view_px)).collect();
    let dst: Vector<Point2f> = matches.iter().map(|m| pt(m.query_px)).collect();
    let mut mask = Mat::default();
    let h = calib3d::find_homography_ext(
        &src,
        &dst,
        calib3d::USAC_ACCURATE,
        params.ransac_reproj_px,
        &mut mask,
        params.ransac_max_iters as i32,
        RANSAC_CONFIDENCE,
    )
    .op("find_homography")?;
    if h.empty() {
        return Ok(None);
    }
    let mut m = [[0.0f64; 3]; 3];
    for (r, row) in m.iter_mut().enumerate() {
        for (c, x) in row.iter_mut().enumerate() {
            *x = *h.at_2d::<f64>(r as i32, c as i32).op("read homography")?;
        }
    }
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    // Inliers are counted here, by the forward reprojection error in the query, rather than
    // taken from the estimator's mask: USAC's local optimisation and graph cut label inliers by
    // its own criteria, and the count is what the decision rests on.
    let threshold_sq = params.ransac_reproj_px * params.ransac_reproj_px;
    let inlier = matches
        .iter()
        .map(|c| {
            let (x, y) = (f64::from(c.view_px[0]), f64::from(c.view_px[1]));
            let w = m[2][0] * x + m[2][1] * y + m[2][2];
            // The map's Jacobian determinant is det(H) / w^3: it must be positive (no mirror).
            if det * w <= 0.0 {
                return false;
            }
            let du = (m[0][0] * x + m[0][1] * y + m[0][2]) / w - f64::from(c.query_px[0]);
            let dv = (m[1][0] * x + m[1][1] * y + m[1][2]) / w - f64::from(c.query_px[1]);
            du * du + dv * dv <= threshold_sq
        })
        .collect();
    Ok(Some(inlier))
}

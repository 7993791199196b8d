//! Re-identification rate of one landmark over a list of viewpoint changes.

use crate::error::VisionError;
use crate::image::{ImageView, PixelBox};
use crate::matcher::Matcher;
use crate::params::MatcherParams;

/// A landmark's region in one image.
#[derive(Debug, Clone, Copy)]
pub struct Shot<'a> {
    /// The frame.
    pub image: ImageView<'a>,
    /// The landmark's region in it.
    pub region: PixelBox,
}

/// Verified inliers of each query against the reference view.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Sweep {
    /// Inliers per query, in the order given.
    pub inliers: Vec<u32>,
    /// The threshold in force.
    pub min_inliers: u32,
}

impl Sweep {
    /// Whether each query was re-identified.
    pub fn reidentified(&self) -> Vec<bool> {
        self.inliers
            .iter()
            .map(|&n| n >= self.min_inliers)
            .collect()
    }

    /// Fraction of queries re-identified (0 for none).
    pub fn rate(&self) -> f64 {
        if self.inliers.is_empty() {
            return 0.0;
        }
        let hits = self.reidentified().iter().filter(|&&b| b).count();
        hits as f64 / self.inliers.len() as f64
    }
}

/// Scores each query shot against the reference shot alone: the matcher's P(re-id | Δ) for one
/// landmark when the queries are the reference seen after each viewpoint change.
pub fn viewpoint_sweep(
    params: &MatcherParams,
    reference: Shot<'_>,
    queries: &[Shot<'_>],
) -> Result<Sweep, VisionError> {
    let mut matcher = Matcher::new(params.clone())?;
    let stored = matcher.extract(reference.image, reference.region)?;
    let mut inliers = Vec::with_capacity(queries.len());
    for q in queries {
        let features = matcher.extract(q.image, q.region)?;
        inliers.push(matcher.score_view(&features, &stored)?.inliers());
    }
    Ok(Sweep {
        inliers,
        min_inliers: params.min_inliers,
    })
}

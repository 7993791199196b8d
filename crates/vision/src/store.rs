//! Stored views of known landmarks: the image counterpart of preserved lines of sight.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::error::VisionError;
use crate::features::Features;
use crate::params::MatcherParams;

/// The identity the matcher gives a landmark (the wire's track id).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct TrackId(pub u32);

/// One stored view: the features of a landmark's region and the direction it was seen from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StoredView {
    los_world: [f64; 3],
    features: Features,
    seq: u64,
}

impl StoredView {
    /// Unit line of sight (camera to landmark, world frame) when the view was taken.
    pub fn los_world(&self) -> [f64; 3] {
        self.los_world
    }

    /// The view's SIFT features.
    pub fn features(&self) -> &Features {
        &self.features
    }

    /// Insertion number, store-wide: larger is newer.
    pub fn seq(&self) -> u64 {
        self.seq
    }

    /// Heap bytes held by the features.
    pub fn bytes(&self) -> usize {
        self.features.bytes()
    }
}

/// Angle between two unit vectors, radians; `atan2` stays accurate for small angles.
pub fn angle_between(a: [f64; 3], b: [f64; 3]) -> f64 {
    let cross = [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ];
    let sin = (cross[0] * cross[0] + cross[1] * cross[1] + cross[2] * cross[2]).sqrt();
    let cos = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    sin.atan2(cos)
}

/// Views per track, ordered by track id so every walk over the store is deterministic.
///
/// Cap policy: a new view is always inserted; when that puts a track over its cap, the store
/// finds the two views whose lines of sight are closest and drops the one of them that is also
/// closer to the rest (ties: the older). No angle threshold to tune, and the kept views stay
/// spread over directions whatever order they arrive in.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ViewStore {
    max_views_per_track: usize,
    tracks: BTreeMap<TrackId, Vec<StoredView>>,
    next_seq: u64,
}

impl ViewStore {
    /// An empty store capped at `params.max_views_per_track` views per track.
    pub fn new(params: &MatcherParams) -> Self {
        Self::with_cap(params.max_views_per_track as usize)
    }

    /// An empty store capped at `max_views_per_track` (at least 1) views per track.
    pub fn with_cap(max_views_per_track: usize) -> Self {
        Self {
            max_views_per_track: max_views_per_track.max(1),
            tracks: BTreeMap::new(),
            next_seq: 0,
        }
    }

    /// Stores a view of `track_id` seen along `los_world` (normalised here). Returns the view
    /// the cap evicted, which may be the new one.
    pub fn insert(
        &mut self,
        track_id: TrackId,
        los_world: [f64; 3],
        features: Features,
    ) -> Result<Option<StoredView>, VisionError> {
        let norm = los_world.iter().map(|x| x * x).sum::<f64>().sqrt();
        if !(norm.is_finite() && norm > 0.0) {
            return Err(VisionError::BadLineOfSight { los: los_world });
        }
        let view = StoredView {
            los_world: los_world.map(|x| x / norm),
            features,
            seq: self.next_seq,
        };
        self.next_seq += 1;
        let views = self.tracks.entry(track_id).or_default();
        views.push(view);
        if views.len() <= self.max_views_per_track {
            return Ok(None);
        }
        let drop = Self::most_redundant(views);
        Ok(Some(views.remove(drop)))
    }

    /// Index of the view to drop: of the closest pair, the one nearer to the others.
    fn most_redundant(views: &[StoredView]) -> usize {
        let n = views.len();
        let angle = |i: usize, j: usize| angle_between(views[i].los_world, views[j].los_world);
        let mut pair = (0, 1);
        let mut closest = f64::INFINITY;
        for i in 0..n {
            for j in i + 1..n {
                let a = angle(i, j);
                if a < closest {
                    closest = a;
                    pair = (i, j);
                }
            }
        }
        let (i, j) = pair;
        let nearest_other = |k: usize| {
            (0..n)
                .filter(|&m| m != i && m != j)
                .map(|m| angle(k, m))
                .fold(f64::INFINITY, f64::min)
        };
        let (di, dj) = (nearest_other(i), nearest_other(j));
        let older = if views[i].seq < views[j].seq { i } else { j };
        if di < dj {
            i
        } else if dj < di {
            j
        } else {
            older
        }
    }

    /// The views of `track_id`, oldest surviving first; empty for an unknown track.
    pub fn views(&self, track_id: TrackId) -> &[StoredView] {
        self.tracks.get(&track_id).map_or(&[], Vec::as_slice)
    }

    /// Every track with its views, by ascending track id.
    pub fn tracks(&self) -> impl Iterator<Item = (TrackId, &[StoredView])> {
        self.tracks.iter().map(|(id, v)| (*id, v.as_slice()))
    }

    /// Number of known tracks.
    pub fn len(&self) -> usize {
        self.tracks.len()
    }

    /// Whether no track is known.
    pub fn is_empty(&self) -> bool {
        self.tracks.is_empty()
    }

    /// The per-track view cap.
    pub fn max_views_per_track(&self) -> usize {
        self.max_views_per_track
    }

    /// Heap bytes of features held for `track_id`.
    pub fn bytes(&self, track_id: TrackId) -> usize {
        self.views(track_id).iter().map(StoredView::bytes).sum()
    }

    /// Heap bytes of features held for all tracks.
    pub fn total_bytes(&self) -> usize {
        self.tracks.values().flatten().map(StoredView::bytes).sum()
    }

    /// Forgets a track, returning its views.
    pub fn remove(&mut self, track_id: TrackId) -> Vec<StoredView> {
        self.tracks.remove(&track_id).unwrap_or_default()
    }
}

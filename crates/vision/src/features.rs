//! SIFT features of one landmark region, held without OpenCV types.

use serde::{Deserialize, Serialize};

use crate::error::VisionError;

/// Bytes in one SIFT descriptor (4 x 4 cells x 8 orientation bins).
pub const DESCRIPTOR_LEN: usize = 128;

/// Keypoint positions and their SIFT descriptors.
///
/// Descriptors are stored as bytes: OpenCV's SIFT rounds and saturates every element to
/// 0..=255 even when it returns floats, so `u8` loses nothing (a test pins this) and takes a
/// quarter of the space.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Features {
    positions_px: Vec<[f32; 2]>,
    descriptors: Vec<u8>,
}

impl Features {
    /// Builds features from positions `[u, v]` in full-image pixels and `128 * n` descriptor
    /// bytes, row-major, one row per keypoint.
    pub fn new(positions_px: Vec<[f32; 2]>, descriptors: Vec<u8>) -> Result<Self, VisionError> {
        let expected = positions_px.len() * DESCRIPTOR_LEN;
        if descriptors.len() != expected {
            return Err(VisionError::FeaturesShape {
                keypoints: positions_px.len(),
                expected,
                actual: descriptors.len(),
            });
        }
        Ok(Self {
            positions_px,
            descriptors,
        })
    }

    /// Number of keypoints.
    pub fn len(&self) -> usize {
        self.positions_px.len()
    }

    /// Whether there are no keypoints.
    pub fn is_empty(&self) -> bool {
        self.positions_px.is_empty()
    }

    /// Keypoint positions `[u, v]`, full-image pixels.
    pub fn positions_px(&self) -> &[[f32; 2]] {
        &self.positions_px
    }

    /// All descriptors, `128` bytes per keypoint, in keypoint order.
    pub fn descriptors(&self) -> &[u8] {
        &self.descriptors
    }

    /// The descriptor of keypoint `i`.
    pub fn descriptor(&self, i: usize) -> &[u8] {
        &self.descriptors[i * DESCRIPTOR_LEN..(i + 1) * DESCRIPTOR_LEN]
    }

    /// Heap bytes held (positions and descriptors).
    pub fn bytes(&self) -> usize {
        self.positions_px.len() * std::mem::size_of::<[f32; 2]>() + self.descriptors.len()
    }
}

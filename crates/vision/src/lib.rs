//! Landmark re-identification from images, decided by a real matcher: OpenCV SIFT keypoints
//! and descriptors on a landmark's region, k = 2 nearest neighbours with Lowe's ratio test
//! against every stored view of every known landmark, and RANSAC homographies per planar face.
//!
//! The API takes and returns this crate's types only: [`ImageView`] and [`PixelBox`] in,
//! [`Features`] and [`Identification`] out, [`VisionError`] on failure.

#![warn(missing_docs)]

mod error;
mod features;
mod image;
mod matcher;
mod params;
mod store;
mod sweep;
mod verify;

pub use error::VisionError;
pub use features::{DESCRIPTOR_LEN, Features};
pub use image::{ImageView, PixelBox};
pub use matcher::{Identification, Matcher, TrackMatch, TrackScore, ViewScore};
pub use params::{MAX_DESCRIPTOR_BYTES_PER_TRACK, MatcherParams};
pub use store::{StoredView, TrackId, ViewStore, angle_between};
pub use sweep::{Shot, Sweep, viewpoint_sweep};

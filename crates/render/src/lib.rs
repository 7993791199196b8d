//! sightline's camera: a pure-Rust renderer of textured boxes (the landmarks) on a textured
//! ground, for the SITL's images that a real feature matcher reads.
//!
//! Frames and units. World: ENU, metres. Camera: x forward along the optical axis, y left, z up;
//! a pose maps `q_cam = r_cam_world·(p_world − t_world_cam)`. Image: u right, v down, continuous,
//! pixel `(i, j)` covering `[i, i+1) × [j, j+1)` with its centre at `(i + 0.5, j + 0.5)`;
//! `u = cx − fx·q.y/q.x`, `v = cy − fy·q.z/q.x`. Intensities: digital numbers (DN), 0–255.
//!
//! ```no_run
//! use sightline_render::*;
//! let mut scene = Scene::new(7, 0.0)?;
//! let base = [30.0, 0.0, 0.0].into();
//! scene.boxes.push(BoxObject::landmark(7, 1, base, [8.0, 8.0, 10.0], 0.3, 512)?);
//! let pose = CameraPose::look_at([0.0, 0.0, 12.0].into(), [30.0, 0.0, 5.0].into());
//! let frame = render(&scene, &Intrinsics::default(), &pose, &SensorParams::default(), 1)?;
//! frame.image.save_png("frame.png")?;
//! # Ok::<(), RenderError>(())
//! ```

#![forbid(unsafe_code)]
#![warn(missing_docs)]

mod camera;
mod error;
mod gray;
mod noise;
pub mod procedural;
mod raster;
mod scene;
mod texture;

pub use camera::{CameraPose, Intrinsics, MAX_SIDE_PX};
pub use error::RenderError;
pub use gray::GrayImage;
pub use raster::{
    FLAT_DN, Frame, GROUND_FAR_M, NEAR_M, ObjectInView, PixelBox, ProjectedBox, Renderer,
    SensorParams, render,
};
pub use scene::{BoxObject, Face, FacePlane, Scene, landmark_family};
pub use texture::{MAX_TEXTURE_PX, Texture};

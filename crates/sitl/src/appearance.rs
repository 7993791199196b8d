//! What the landmarks look like to a camera that renders them (docs/design.md §10): every
//! landmark a textured box standing on a textured ground, and the image the world's camera
//! forms. Pure: it builds the renderer's scene from a world; nothing here decides identities.

use std::path::PathBuf;

use nalgebra::Vector3;
use sightline_render::{BoxObject, CameraPose, Face, Intrinsics, Scene, SensorParams, Texture};

use super::SitlError;
use super::world::{CameraParams, World};

/// How the SITL's camera front end decides identities.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum FrontEndKind {
    /// Today's cone (or soft) model on ground truth: [`crate::camera::CameraFrontEnd`].
    #[default]
    Model,
    /// Rendered images and the SIFT + RANSAC matcher (the `vision` feature).
    Sift,
}

impl std::str::FromStr for FrontEndKind {
    type Err = SitlError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "model" => Ok(FrontEndKind::Model),
            "sift" => Ok(FrontEndKind::Sift),
            other => Err(SitlError::InvalidWorld {
                field: "camera.front_end".into(),
                message: format!("{other:?} is not one of \"model\", \"sift\""),
            }),
        }
    }
}

/// One landmark's body: a box whose base centre is the landmark's position (the point the
/// range and bearing measure), and optionally an image file for its faces.
#[derive(Clone, Debug, PartialEq)]
pub struct LandmarkLook {
    /// Extent along the box's own x, y, z (m).
    pub size_m: [f64; 3],
    /// The box's heading, ENU (rad).
    pub yaw_rad: f64,
    /// A PNG for every face instead of the procedural textures.
    pub texture: Option<PathBuf>,
}

/// The rendered camera: pixels, intrinsics and sensor.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageParams {
    /// Image size and pinhole intrinsics (px).
    pub intrinsics: Intrinsics,
    /// Sensor noise and exposure changes between frames.
    pub sensor: SensorParams,
    /// Procedural face textures, texels a side.
    pub texture_px: u32,
    /// A landmark with fewer visible pixels than this is not detected (occluded or too far).
    pub min_visible_px: u32,
}

impl ImageParams {
    /// 640×480 with the camera's horizontal field of view and square pixels.
    pub fn for_camera(camera: &CameraParams) -> ImageParams {
        ImageParams {
            intrinsics: Intrinsics::from_fov(camera.hfov_rad, 640, 480),
            sensor: SensorParams::default(),
            texture_px: 256,
            min_visible_px: 64,
        }
    }
}

/// The default box: 6 m a side, 8 m tall — a small building, about 30 px wide at the 60 m
/// detection range of the thesis' camera.
pub const DEFAULT_BOX_M: [f64; 3] = [6.0, 6.0, 8.0];

/// The camera's pose in the world: at `p_world`, looking along `yaw_rad` and `tilt_rad` above
/// the horizon (the SITL's camera is level-stabilised, as [`CameraParams`] says).
pub fn camera_pose(p_world: &Vector3<f64>, yaw_rad: f64, tilt_rad: f64) -> CameraPose {
    CameraPose::from_yaw_tilt(*p_world, yaw_rad, -tilt_rad)
}

/// The renderer's scene of `world`: its ground and one box per landmark, in world order.
///
/// A landmark with a facet (a sign seen only from one side) gets a texture on the face whose
/// normal is nearest the facet's and plain faces elsewhere, so the geometry itself decides from
/// where it can be recognised.
pub fn scene(world: &World) -> Result<Scene, SitlError> {
    let mut scene = Scene::new(world.seed, world.ground_z_m)?;
    for (i, l) in world.landmarks.iter().enumerate() {
        let look = &world.looks[i];
        let base = Vector3::new(l.p_world.x, l.p_world.y, l.p_world.z.max(world.ground_z_m));
        let mut b = BoxObject::landmark(
            world.seed,
            l.id,
            base,
            look.size_m,
            look.yaw_rad,
            world.image.texture_px,
        )
        .map_err(|e| SitlError::InvalidWorld {
            field: format!("landmarks[{i}]"),
            message: e.to_string(),
        })?;
        if let Some(path) = &look.texture {
            let t = Texture::from_png(path).map_err(|e| SitlError::InvalidWorld {
                field: format!("landmarks[{i}].texture"),
                message: e.to_string(),
            })?;
            for f in Face::ALL {
                b.faces[f as usize] = Some(t.clone());
            }
        }
        if let Some(facet) = &l.facet {
            let best = Face::ALL
                .into_iter()
                .max_by(|a, c| {
                    let na = b.face_plane(*a).normal().dot(&facet.normal_world);
                    let nc = b.face_plane(*c).normal().dot(&facet.normal_world);
                    na.total_cmp(&nc)
                })
                .unwrap_or(Face::PosX);
            for f in Face::ALL {
                if f != best {
                    b.faces[f as usize] = None;
                }
            }
        }
        scene.boxes.push(b);
    }
    scene.validate()?;
    Ok(scene)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_landmark_is_a_box_on_its_point_and_faces_differ_between_landmarks() {
        let world = World::random(3, 4);
        let s = scene(&world).unwrap();
        assert_eq!(s.boxes.len(), 4);
        for (b, l) in s.boxes.iter().zip(&world.landmarks) {
            assert_eq!(b.id, l.id);
            assert!((b.base_centre_world.xy() - l.p_world.xy()).norm() < 1e-12);
        }
        let t0 = s.boxes[0].faces[0].as_ref().unwrap();
        let t1 = s.boxes[1].faces[0].as_ref().unwrap();
        assert_ne!(t0, t1);
    }

    #[test]
    fn a_missing_texture_file_names_the_landmark_and_the_file() {
        let mut world = World::random(3, 2);
        world.looks[1].texture = Some("/nonexistent/face.png".into());
        let e = scene(&world).unwrap_err().to_string();
        assert!(e.contains("landmarks[1].texture"), "{e}");
        assert!(e.contains("/nonexistent/face.png"), "{e}");
    }
}

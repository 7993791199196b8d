//! The SITL's camera front end, whichever decides identities: the cone model on ground truth,
//! or rendered images and SIFT + RANSAC (the `vision` feature). Both report detections alike.

use nalgebra::Vector3;
use rand_chacha::ChaCha8Rng;

use super::SitlError;
use super::appearance::FrontEndKind;
use super::camera::{CameraFrontEnd, Detection};
use super::world::{Landmark, World};

/// The front end of a simulation.
#[derive(Debug)]
// Only with `vision` is there a second variant, boxed already; one front end per simulation.
#[allow(clippy::large_enum_variant)]
pub enum FrontEnd {
    /// The cone (or soft) model.
    Model(CameraFrontEnd),
    /// Rendered images, SIFT and RANSAC.
    #[cfg(feature = "vision")]
    Sift(Box<super::sift::SiftFrontEnd>),
}

impl FrontEnd {
    /// The front end `world.camera.front_end` names, its noise from `rng`, its images from
    /// `seed`. Asking for `sift` from a build without `vision` is an error saying how to build it.
    pub fn new(world: &World, rng: ChaCha8Rng, seed: u64) -> Result<FrontEnd, SitlError> {
        match world.camera.front_end {
            FrontEndKind::Model => Ok(FrontEnd::Model(CameraFrontEnd::new(world.camera, rng))),
            #[cfg(feature = "vision")]
            FrontEndKind::Sift => Ok(FrontEnd::Sift(Box::new(super::sift::SiftFrontEnd::new(
                world, rng, seed,
            )?))),
            #[cfg(not(feature = "vision"))]
            FrontEndKind::Sift => {
                let _ = seed;
                Err(SitlError::VisionNotBuilt)
            }
        }
    }

    /// One camera frame: detections of every landmark in view, in world order.
    pub fn observe(
        &mut self,
        time_us: u64,
        p_world: &Vector3<f64>,
        yaw_rad: f64,
        landmarks: &[Landmark],
    ) -> Vec<Detection> {
        match self {
            FrontEnd::Model(m) => m.observe(time_us, p_world, yaw_rad, landmarks),
            #[cfg(feature = "vision")]
            FrontEnd::Sift(s) => s.observe(time_us, p_world, yaw_rad, landmarks),
        }
    }

    /// Writes every frame as PNG with a JSON line each into `dir` (the SIFT front end only:
    /// the records carry the matcher's decisions).
    pub fn save_frames(&mut self, dir: std::path::PathBuf) -> Result<(), SitlError> {
        #[cfg(not(feature = "vision"))]
        let _ = dir;
        match self {
            FrontEnd::Model(_) => Err(SitlError::InvalidWorld {
                field: "--save-frames".into(),
                message: "needs the rendering camera: --camera sift".into(),
            }),
            #[cfg(feature = "vision")]
            FrontEnd::Sift(s) => s.save_frames(dir),
        }
    }

    /// Track identities issued so far for ground-truth landmark `truth_id`, oldest first.
    pub fn tracks_of(&self, truth_id: u32) -> Vec<u32> {
        match self {
            FrontEnd::Model(m) => m.tracks_of(truth_id),
            #[cfg(feature = "vision")]
            FrontEnd::Sift(s) => s.tracks_of(truth_id),
        }
    }

    /// The SIFT front end, when it is the one.
    #[cfg(feature = "vision")]
    pub fn sift(&self) -> Option<&super::sift::SiftFrontEnd> {
        match self {
            FrontEnd::Sift(s) => Some(s),
            FrontEnd::Model(_) => None,
        }
    }

    /// The SIFT front end, mutably, when it is the one.
    #[cfg(feature = "vision")]
    pub fn sift_mut(&mut self) -> Option<&mut super::sift::SiftFrontEnd> {
        match self {
            FrontEnd::Sift(s) => Some(s),
            FrontEnd::Model(_) => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[cfg(not(feature = "vision"))]
    #[test]
    fn sift_without_vision_says_how_to_build_it() {
        let mut w = World::random(1, 2);
        w.camera.front_end = FrontEndKind::Sift;
        let e = FrontEnd::new(&w, ChaCha8Rng::seed_from_u64(1), 1).unwrap_err();
        assert!(matches!(e, SitlError::VisionNotBuilt));
        assert!(e.to_string().contains("--features vision"), "{e}");
    }

    #[test]
    fn the_model_cannot_save_frames() {
        let w = World::random(1, 2);
        let mut f = FrontEnd::new(&w, ChaCha8Rng::seed_from_u64(1), 1).unwrap();
        let e = f.save_frames("/tmp/unused".into()).unwrap_err().to_string();
        assert!(e.contains("--camera sift"), "{e}");
    }
}

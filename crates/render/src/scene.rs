//! What the camera looks at: a textured ground plane, textured boxes and a flat sky.

use nalgebra::Vector3;

use crate::error::{RenderError, check};
use crate::texture::Texture;

/// Salts separating the texture families a world seed makes.
const LANDMARK_FAMILY_SALT: u64 = 0x6c61_6e64_6d61_726b;
const GROUND_FAMILY_SALT: u64 = 0x6772_6f75_6e64_0000;

/// The drawn faces of a box, in the order of [`BoxObject::faces`]. Side faces are named by their
/// outward normal in the box's own axes (x along `yaw_rad`, y to its left, z up).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Face {
    /// Normal +x.
    PosX = 0,
    /// Normal −x.
    NegX = 1,
    /// Normal +y.
    PosY = 2,
    /// Normal −y.
    NegY = 3,
    /// Normal +z (the roof).
    Top = 4,
}

impl Face {
    /// Every drawn face, in index order.
    pub const ALL: [Face; 5] = [Face::PosX, Face::NegX, Face::PosY, Face::NegY, Face::Top];
}

/// A planar rectangle and how a texture lies on it: texture `(s, t) ∈ [0,1]²` (as fractions of
/// the texture) sits at `origin + s·s_edge + t·t_edge`. Seen from outside (from the side the
/// normal points to), s runs right and t down, so a texture appears upright and unmirrored.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FacePlane {
    /// The corner where the texture's first texel lies, world metres.
    pub origin_world: Vector3<f64>,
    /// The edge along texture s (the texture's width), world metres.
    pub s_edge_world: Vector3<f64>,
    /// The edge along texture t (the texture's height), world metres.
    pub t_edge_world: Vector3<f64>,
}

impl FacePlane {
    /// Outward unit normal (`t_edge × s_edge`, toward the side the face is seen from).
    pub fn normal(&self) -> Vector3<f64> {
        self.t_edge_world.cross(&self.s_edge_world).normalize()
    }

    /// The four corners: origin, +s, +s+t, +t.
    pub fn corners(&self) -> [Vector3<f64>; 4] {
        let o = self.origin_world;
        [
            o,
            o + self.s_edge_world,
            o + self.s_edge_world + self.t_edge_world,
            o + self.t_edge_world,
        ]
    }
}

/// A box standing on its bottom face, its faces textured or flat mid-gray.
#[derive(Clone, Debug, PartialEq)]
pub struct BoxObject {
    /// The landmark's id (the frame lists it by this).
    pub id: u32,
    /// Centre of the bottom face, world ENU metres: the landmark's reference point.
    pub base_centre_world: Vector3<f64>,
    /// Extent along the box's own x, y and z, metres.
    pub size_m: [f64; 3],
    /// Heading of the box's x axis from world x, radians (counter-clockwise).
    pub yaw_rad: f64,
    /// Textures of the faces, indexed by [`Face`]; `None` is flat mid-gray, featureless but
    /// opaque. The bottom face is never drawn.
    pub faces: [Option<Texture>; 5],
}

impl BoxObject {
    /// A box with flat mid-gray faces.
    pub fn untextured(
        id: u32,
        base_centre_world: Vector3<f64>,
        size_m: [f64; 3],
        yaw_rad: f64,
    ) -> Self {
        BoxObject {
            id,
            base_centre_world,
            size_m,
            yaw_rad,
            faces: Default::default(),
        }
    }

    /// Landmark `id` of world `world_seed`: every face its own procedural texture of
    /// `texture_px` square, all of the world's landmark family (alike, never equal: the
    /// instance seed is `id·8 + face`, so no two faces of any two landmarks share one).
    pub fn landmark(
        world_seed: u64,
        id: u32,
        base_centre_world: Vector3<f64>,
        size_m: [f64; 3],
        yaw_rad: f64,
        texture_px: u32,
    ) -> Result<Self, RenderError> {
        let mut b = BoxObject::untextured(id, base_centre_world, size_m, yaw_rad);
        b.validate()?;
        let family = landmark_family(world_seed);
        for face in Face::ALL {
            let instance = u64::from(id) * 8 + face as u64;
            b.faces[face as usize] = Some(Texture::procedural(family, instance, texture_px)?);
        }
        Ok(b)
    }

    /// Finite position and yaw, sizes finite and > 0; the error names the field and value.
    pub fn validate(&self) -> Result<(), RenderError> {
        let id = self.id;
        for (i, s) in self.size_m.iter().enumerate() {
            check(
                || format!("box {id}: size_m[{i}]"),
                *s,
                s.is_finite() && *s > 0.0,
                "must be finite and > 0",
            )?;
        }
        for (i, p) in self.base_centre_world.iter().enumerate() {
            check(
                || format!("box {id}: base_centre_world[{i}]"),
                *p,
                p.is_finite(),
                "must be finite",
            )?;
        }
        check(
            || format!("box {id}: yaw_rad"),
            self.yaw_rad,
            self.yaw_rad.is_finite(),
            "must be finite",
        )
    }

    /// The box's x, y, z axes in the world.
    fn axes(&self) -> [Vector3<f64>; 3] {
        let (s, c) = self.yaw_rad.sin_cos();
        [
            Vector3::new(c, s, 0.0),
            Vector3::new(-s, c, 0.0),
            Vector3::z(),
        ]
    }

    /// The eight corners, bottom four first (counter-clockwise from −x−y), then the top four.
    pub fn corners_world(&self) -> [Vector3<f64>; 8] {
        let [ex, ey, ez] = self.axes();
        let [sx, sy, sz] = self.size_m;
        let mut out = [Vector3::zeros(); 8];
        for (k, (i, j)) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
            .into_iter()
            .enumerate()
        {
            let foot = self.base_centre_world + ex * (i * sx / 2.0) + ey * (j * sy / 2.0);
            out[k] = foot;
            out[k + 4] = foot + ez * sz;
        }
        out
    }

    /// Where face `face` lies and how its texture is laid on it.
    pub fn face_plane(&self, face: Face) -> FacePlane {
        let [ex, ey, ez] = self.axes();
        let [sx, sy, sz] = self.size_m;
        let top_centre = self.base_centre_world + ez * sz;
        let side = |normal: Vector3<f64>, half_depth: f64, width: f64| {
            // Seen from outside, right is up × outward normal.
            let s_edge = ez.cross(&normal) * width;
            FacePlane {
                origin_world: top_centre + normal * half_depth - s_edge / 2.0,
                s_edge_world: s_edge,
                t_edge_world: -ez * sz,
            }
        };
        match face {
            Face::PosX => side(ex, sx / 2.0, sy),
            Face::NegX => side(-ex, sx / 2.0, sy),
            Face::PosY => side(ey, sy / 2.0, sx),
            Face::NegY => side(-ey, sy / 2.0, sx),
            Face::Top => FacePlane {
                origin_world: top_centre - ex * (sx / 2.0) + ey * (sy / 2.0),
                s_edge_world: ex * sx,
                t_edge_world: -ey * sy,
            },
        }
    }

    /// The bottom face (never drawn; it bounds the box for the projected box).
    pub(crate) fn bottom_plane(&self) -> FacePlane {
        let [ex, ey, _] = self.axes();
        let [sx, sy, _] = self.size_m;
        FacePlane {
            origin_world: self.base_centre_world - ex * (sx / 2.0) - ey * (sy / 2.0),
            s_edge_world: ex * sx,
            t_edge_world: ey * sy,
        }
    }
}

/// The texture family of a world's landmarks.
pub fn landmark_family(world_seed: u64) -> u64 {
    world_seed ^ LANDMARK_FAMILY_SALT
}

/// A world for the camera.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// Height of the ground plane, world metres.
    pub ground_z_m: f64,
    /// The ground's texture, tiled; `None` is flat mid-gray.
    pub ground_texture: Option<Texture>,
    /// Size of one ground texel, metres.
    pub ground_m_per_texel: f64,
    /// The sky's value where no surface is hit, digital numbers (0–255).
    pub sky_dn: f64,
    /// The boxes; ids unique.
    pub boxes: Vec<BoxObject>,
}

impl Scene {
    /// Ground at `ground_z_m` with a 1024² procedural texture at 5 cm per texel (tiles every
    /// 51.2 m) of the world's ground family, a bright sky, no boxes.
    pub fn new(world_seed: u64, ground_z_m: f64) -> Result<Scene, RenderError> {
        Ok(Scene {
            ground_z_m,
            ground_texture: Some(Texture::procedural(
                world_seed ^ GROUND_FAMILY_SALT,
                0,
                1024,
            )?),
            ground_m_per_texel: 0.05,
            sky_dn: 215.0,
            boxes: Vec::new(),
        })
    }

    /// Checks every field and every box; ids must be unique.
    pub fn validate(&self) -> Result<(), RenderError> {
        check(
            || "scene.ground_z_m".into(),
            self.ground_z_m,
            self.ground_z_m.is_finite(),
            "must be finite",
        )?;
        check(
            || "scene.ground_m_per_texel".into(),
            self.ground_m_per_texel,
            self.ground_m_per_texel.is_finite() && self.ground_m_per_texel > 0.0,
            "must be finite and > 0",
        )?;
        check(
            || "scene.sky_dn".into(),
            self.sky_dn,
            (0.0..=255.0).contains(&self.sky_dn),
            "must be in [0, 255]",
        )?;
        let mut ids = std::collections::BTreeSet::new();
        for b in &self.boxes {
            b.validate()?;
            if !ids.insert(b.id) {
                return Err(RenderError::DuplicateId { id: b.id });
            }
        }
        Ok(())
    }
}

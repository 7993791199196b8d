//! Synthetic scenes for the tests and the bench: seeded planar textures seen from a camera
//! rotated about the plane's centre, warped with OpenCV by the plane-induced homography.
#![allow(dead_code)] // each test binary uses a part

use nalgebra::{Matrix3, Rotation3, Unit, Vector3};
use opencv::core::{BORDER_CONSTANT, Mat, Scalar, Size};
use opencv::imgproc;
use opencv::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sightline_vision::{ImageView, PixelBox};

/// Frame size and pinhole intrinsics of the test camera (about 65 degrees across).
pub const WIDTH: u32 = 640;
pub const HEIGHT: u32 = 480;
pub const FOCAL_PX: f64 = 500.0;
/// Uniform gray around the texture: the plane's untextured rest.
pub const BACKGROUND: u8 = 100;

/// An owned gray frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

impl Frame {
    pub fn view(&self) -> ImageView<'_> {
        ImageView {
            width: self.width,
            height: self.height,
            data: &self.data,
        }
    }
}

/// K of the test camera; pixel centres at integers, so the principal point is the middle.
pub fn intrinsics() -> Matrix3<f64> {
    Matrix3::new(
        FOCAL_PX,
        0.0,
        (f64::from(WIDTH) - 1.0) / 2.0,
        0.0,
        FOCAL_PX,
        (f64::from(HEIGHT) - 1.0) / 2.0,
        0.0,
        0.0,
        1.0,
    )
}

/// A seeded texture of `side x side` pixels with structure at several scales: filled
/// rectangles (corners), Gaussian blobs of both signs, and a checker patch.
pub fn texture(seed: u64, side: u32) -> Vec<u8> {
    texture_with_density(seed, side, 1)
}

/// As [`texture`], with `density` times as many rectangles and blobs, drawn smaller: more
/// keypoints per region.
pub fn texture_with_density(seed: u64, side: u32, density: u32) -> Vec<u8> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let k = f64::from(density.max(1));
    let n = side as usize;
    let s = f64::from(side);
    let mut img = vec![128.0f64; n * n];
    for _ in 0..40 * density.max(1) {
        let big = s / (4.0 * k.sqrt());
        let (w, h) = (rng.random_range(3.0..big), rng.random_range(3.0..big));
        let (x0, y0) = (rng.random_range(0.0..s - w), rng.random_range(0.0..s - h));
        let level = rng.random_range(0.0..255.0);
        for y in y0 as usize..(y0 + h) as usize {
            for x in x0 as usize..(x0 + w) as usize {
                img[y * n + x] = level;
            }
        }
    }
    for _ in 0..60 * density.max(1) {
        let sigma: f64 = rng.random_range(1.5..s / (12.0 * k.sqrt()));
        let (cx, cy) = (rng.random_range(0.0..s), rng.random_range(0.0..s));
        let amp = rng.random_range(40.0..120.0) * if rng.random_bool(0.5) { 1.0 } else { -1.0 };
        let r = (3.0 * sigma) as i64;
        for y in (cy as i64 - r).max(0)..(cy as i64 + r).min(n as i64) {
            for x in (cx as i64 - r).max(0)..(cx as i64 + r).min(n as i64) {
                let d2 = (x as f64 - cx).powi(2) + (y as f64 - cy).powi(2);
                img[y as usize * n + x as usize] += amp * (-d2 / (2.0 * sigma * sigma)).exp();
            }
        }
    }
    let cell = rng.random_range(6.0..14.0);
    let (x0, y0) = (
        rng.random_range(0.0..s * 0.6),
        rng.random_range(0.0..s * 0.6),
    );
    for y in y0 as usize..((y0 + 4.0 * cell) as usize).min(n) {
        for x in x0 as usize..((x0 + 4.0 * cell) as usize).min(n) {
            let odd = (((x as f64 - x0) / cell) as i64 + ((y as f64 - y0) / cell) as i64) % 2;
            img[y * n + x] = if odd == 1 { 230.0 } else { 25.0 };
        }
    }
    img.iter().map(|v| v.clamp(0.0, 255.0) as u8).collect()
}

/// The reference frame: `tex` (`side x side`) fronto-parallel, centred, on the background.
/// Returns the frame and the texture's region.
pub fn reference_frame(tex: &[u8], side: u32) -> (Frame, PixelBox) {
    let mut data = vec![BACKGROUND; (WIDTH * HEIGHT) as usize];
    let (u0, v0) = ((WIDTH - side) / 2, (HEIGHT - side) / 2);
    for y in 0..side {
        let dst = ((v0 + y) * WIDTH + u0) as usize;
        let src = (y * side) as usize;
        data[dst..dst + side as usize].copy_from_slice(&tex[src..src + side as usize]);
    }
    let region = PixelBox {
        u_min: f64::from(u0) - 0.5,
        v_min: f64::from(v0) - 0.5,
        u_max: f64::from(u0 + side) - 0.5,
        v_max: f64::from(v0 + side) - 0.5,
    };
    (
        Frame {
            width: WIDTH,
            height: HEIGHT,
            data,
        },
        region,
    )
}

/// Homography from the reference camera's image to that of a camera rotated by `angle_rad`
/// about `axis` (camera frame: x right, y down, z forward) through the plane's centre.
///
/// Geometry: the reference camera sits at the origin looking along +z at the plane z = d,
/// whose unit normal towards the camera is n = (0, 0, -1), so the plane is nᵀX + d = 0.
/// The second camera has orientation R_rot (its axes in the reference frame) and centre
/// c2 = C + R_rot (0 - C) with C = (0, 0, d): it keeps looking at C from distance d. A point
/// maps as X2 = R X + t with R = R_rotᵀ and t = -R c2, and on the plane -nᵀX / d = 1, so
/// X2 = (R - t nᵀ / d) X and H = K (R - t nᵀ / d) K⁻¹. The distance d cancels out of H.
pub fn view_change_homography(axis: Vector3<f64>, angle_rad: f64) -> Matrix3<f64> {
    let d = 10.0;
    let c = Vector3::new(0.0, 0.0, d);
    let n = Vector3::new(0.0, 0.0, -1.0);
    let rot = Rotation3::from_axis_angle(&Unit::new_normalize(axis), angle_rad);
    let c2 = c + rot * (-c);
    let r = rot.inverse();
    let t = -(r * c2);
    let k = intrinsics();
    let h = k * (r.matrix() - t * n.transpose() / d) * k.try_inverse().expect("K invertible");
    h / h[(2, 2)]
}

/// Maps a pixel by `h`; `None` when it lands behind the camera (w <= 0).
pub fn apply(h: &Matrix3<f64>, u: f64, v: f64) -> Option<(f64, f64)> {
    let p = h * Vector3::new(u, v, 1.0);
    (p.z > 1e-9).then(|| (p.x / p.z, p.y / p.z))
}

/// Warps `frame` by `h` with OpenCV (bilinear, background outside).
pub fn warp(frame: &Frame, h: &Matrix3<f64>) -> Frame {
    let src = Mat::new_rows_cols_with_data(frame.height as i32, frame.width as i32, &frame.data)
        .expect("wrap frame");
    let rows: Vec<[f64; 3]> = (0..3).map(|r| [h[(r, 0)], h[(r, 1)], h[(r, 2)]]).collect();
    let m = Mat::from_slice_2d(&rows).expect("H as Mat");
    let mut dst = Mat::default();
    imgproc::warp_perspective(
        &src,
        &mut dst,
        &m,
        Size::new(frame.width as i32, frame.height as i32),
        imgproc::INTER_LINEAR,
        BORDER_CONSTANT,
        Scalar::all(f64::from(BACKGROUND)),
    )
    .expect("warp_perspective");
    Frame {
        width: frame.width,
        height: frame.height,
        data: dst.data_bytes().expect("warped bytes").to_vec(),
    }
}

/// Bounding box of `region` mapped by `h` (its corners are all in front of the camera in
/// every scene here).
pub fn warp_box(h: &Matrix3<f64>, region: &PixelBox) -> PixelBox {
    let corners = [
        (region.u_min, region.v_min),
        (region.u_max, region.v_min),
        (region.u_min, region.v_max),
        (region.u_max, region.v_max),
    ];
    let mapped: Vec<(f64, f64)> = corners
        .iter()
        .map(|&(u, v)| apply(h, u, v).expect("corner in front"))
        .collect();
    PixelBox {
        u_min: mapped.iter().map(|p| p.0).fold(f64::INFINITY, f64::min),
        v_min: mapped.iter().map(|p| p.1).fold(f64::INFINITY, f64::min),
        u_max: mapped.iter().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max),
        v_max: mapped.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max),
    }
}

/// A landmark texture seen after a rotation of `angle_deg` about the vertical image axis:
/// the frame and the texture's region in it.
pub fn rotated_view(tex: &[u8], side: u32, angle_deg: f64) -> (Frame, PixelBox) {
    rotated_view_about(tex, side, Vector3::y(), angle_deg)
}

/// As [`rotated_view`], about any axis of the camera frame.
pub fn rotated_view_about(
    tex: &[u8],
    side: u32,
    axis: Vector3<f64>,
    angle_deg: f64,
) -> (Frame, PixelBox) {
    let (frame, region) = reference_frame(tex, side);
    let h = view_change_homography(axis, angle_deg.to_radians());
    (warp(&frame, &h), warp_box(&h, &region))
}

/// A textured planar face in the reference camera's frame (x right, y down, z forward):
/// texture pixel (s, t) sits at `origin + s * e_s + t * e_t`.
#[derive(Debug, Clone)]
pub struct Face {
    pub texture: Vec<u8>,
    pub side: u32,
    pub origin: Vector3<f64>,
    pub e_s: Vector3<f64>,
    pub e_t: Vector3<f64>,
}

/// A camera at `centre` whose axes, in the reference frame, are the columns of `rotation`.
#[derive(Debug, Clone, Copy)]
pub struct Camera {
    pub rotation: Rotation3<f64>,
    pub centre: Vector3<f64>,
}

impl Camera {
    /// The reference camera rotated by `angle_rad` about the vertical (y) axis through `pivot`,
    /// so that it keeps looking at `pivot`.
    pub fn orbiting(pivot: Vector3<f64>, angle_rad: f64) -> Self {
        let rotation = Rotation3::from_axis_angle(&Vector3::y_axis(), angle_rad);
        Self {
            rotation,
            centre: pivot + rotation * (-pivot),
        }
    }
}

/// Homography from a face's texture pixels to the camera's image pixels:
/// x ~ K Rᵀ [e_s  e_t  origin - centre] (s, t, 1)ᵀ.
pub fn face_homography(face: &Face, camera: &Camera) -> Matrix3<f64> {
    let r = camera.rotation.inverse();
    let cols = Matrix3::from_columns(&[
        r * face.e_s,
        r * face.e_t,
        r * (face.origin - camera.centre),
    ]);
    intrinsics() * cols
}

/// Renders the faces a camera sees (front side only; faces of a convex box do not overlap in
/// the image) with OpenCV's warp, and the bounding box of what it drew.
pub fn render_faces(faces: &[Face], camera: &Camera) -> (Frame, PixelBox) {
    let n = (WIDTH * HEIGHT) as usize;
    let mut data = vec![BACKGROUND; n];
    let mut bounds = PixelBox {
        u_min: f64::INFINITY,
        v_min: f64::INFINITY,
        u_max: f64::NEG_INFINITY,
        v_max: f64::NEG_INFINITY,
    };
    for face in faces {
        // With s right and t down, e_s x e_t points into the face (as x x y = z points ahead),
        // so the front normal is e_t x e_s.
        let normal = face.e_t.cross(&face.e_s);
        let centre = face.origin + (face.e_s + face.e_t) * (f64::from(face.side) / 2.0);
        if normal.dot(&(camera.centre - centre)) <= 0.0 {
            continue; // seen from behind or edge-on
        }
        let h = face_homography(face, camera);
        let tex = Frame {
            width: face.side,
            height: face.side,
            data: face.texture.clone(),
        };
        let white = Frame {
            data: vec![255; face.texture.len()],
            ..tex.clone()
        };
        let warped = warp_to(&tex, &h);
        let mask = warp_to(&white, &h);
        for ((px, &m), &w) in data.iter_mut().zip(&mask.data).zip(&warped.data) {
            if m > 127 {
                *px = w;
            }
        }
        let s = f64::from(face.side) - 0.5;
        let tex_box = PixelBox {
            u_min: -0.5,
            v_min: -0.5,
            u_max: s,
            v_max: s,
        };
        let b = warp_box(&h, &tex_box);
        bounds = PixelBox {
            u_min: bounds.u_min.min(b.u_min),
            v_min: bounds.v_min.min(b.v_min),
            u_max: bounds.u_max.max(b.u_max),
            v_max: bounds.v_max.max(b.v_max),
        };
    }
    (
        Frame {
            width: WIDTH,
            height: HEIGHT,
            data,
        },
        bounds,
    )
}

/// Warps `src` (any size) into a full test frame by `h`, black outside.
fn warp_to(src: &Frame, h: &Matrix3<f64>) -> Frame {
    let m = Mat::new_rows_cols_with_data(src.height as i32, src.width as i32, &src.data)
        .expect("wrap source");
    let rows: Vec<[f64; 3]> = (0..3).map(|r| [h[(r, 0)], h[(r, 1)], h[(r, 2)]]).collect();
    let hm = Mat::from_slice_2d(&rows).expect("H as Mat");
    let mut dst = Mat::default();
    imgproc::warp_perspective(
        &m,
        &mut dst,
        &hm,
        Size::new(WIDTH as i32, HEIGHT as i32),
        imgproc::INTER_LINEAR,
        BORDER_CONSTANT,
        Scalar::all(0.0),
    )
    .expect("warp_perspective");
    Frame {
        width: WIDTH,
        height: HEIGHT,
        data: dst.data_bytes().expect("warped bytes").to_vec(),
    }
}

/// Two faces of a box, 4 m a side, meeting at a vertical edge 10 m straight ahead, each at 45
/// degrees to the line of sight: the corner a camera sees when it looks at a box diagonally.
pub fn box_corner(seed_a: u64, seed_b: u64, side: u32) -> (Vec<Face>, Vector3<f64>) {
    let (edge_m, distance_m) = (4.0, 10.0);
    let px = edge_m / f64::from(side);
    let top = Vector3::new(0.0, -edge_m / 2.0, distance_m);
    let down = Vector3::new(0.0, px, 0.0);
    let left_back = Vector3::new(-1.0, 0.0, 1.0).normalize();
    let right_back = Vector3::new(1.0, 0.0, 1.0).normalize();
    let faces = vec![
        // Face A runs from its far left edge towards the corner, so it faces the camera.
        Face {
            texture: texture(seed_a, side),
            side,
            origin: top + left_back * edge_m,
            e_s: -left_back * px,
            e_t: down,
        },
        Face {
            texture: texture(seed_b, side),
            side,
            origin: top,
            e_s: right_back * px,
            e_t: down,
        },
    ];
    (faces, Vector3::new(0.0, 0.0, distance_m))
}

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

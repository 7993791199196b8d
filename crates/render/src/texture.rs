//! Grayscale textures with a box-filtered mip pyramid, and their mip-mapped bilinear sampling.
//!
//! Texture coordinates `(s, t)` are in base-level texels, continuous: texel `(x, y)` covers
//! `[x, x+1) × [y, y+1)` (centre at `+0.5`), s right, t down, as the image's u and v.

use std::path::Path;
use std::sync::Arc;

use crate::error::{RenderError, check};
use crate::gray::GrayImage;

/// Largest texture side accepted, texels.
pub const MAX_TEXTURE_PX: u32 = 8192;

/// Bytes per side of a storage tile: 8×8 bytes is one 64-byte cache line.
const TILE: usize = 8;
/// Texels a tile advances by: tiles overlap by one column and one row, so every 2×2 bilinear
/// footprint lies inside one tile.
const STRIDE: usize = TILE - 1;

/// The pyramid's texels, every level stored in overlapping 8×8 tiles of one cache line each:
/// a bilinear sample reads one line whichever way the image row runs across the texture (with
/// row-major storage, a row of the image running down a 1024² ground texture touched two lines
/// per pixel, which doubled the frame time). All levels share one buffer, so a [`Tap`] is a
/// plain index.
struct Pyramid {
    texels: Vec<u8>,
    levels: Vec<Level>,
}

/// Where one level's texels are: the four texels of the footprint whose top-left texel is
/// `(x, y)` sit at `i, i+1, i+8, i+9` for `i = col[x + 1] + row[y + 1]`. The tables start one
/// texel before the level (entry 0 is column −1, i.e. the last one) and tiles past the right and
/// bottom edges hold the wrapped texels, so a tiled sample needs no edge logic; clamp-to-edge is
/// done on the coordinate.
struct Level {
    col: Vec<u32>,
    row: Vec<u32>,
    w: i32,
    h: i32,
    /// Level texels per base texel along s and t, times 256 (fixed-point positions).
    sx256: f32,
    sy256: f32,
}

/// One bilinear footprint: the index of its top-left texel and the 8-bit weights of its right
/// and lower neighbours.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Tap {
    index: u32,
    fx: i32,
    fy: i32,
}

impl Pyramid {
    fn new(images: &[GrayImage]) -> Pyramid {
        let tiles = |img: &GrayImage| {
            (
                (img.width as usize).div_ceil(STRIDE),
                (img.height as usize).div_ceil(STRIDE),
            )
        };
        let len: usize = images
            .iter()
            .map(|img| {
                let (tw, th) = tiles(img);
                tw * th * TILE * TILE
            })
            .sum();
        // Start the tiles on a cache-line boundary: one tile, one line.
        let mut texels: Vec<u8> = Vec::with_capacity(len + 63);
        let mut start = texels.as_ptr().align_offset(64).min(63);
        texels.resize(start + len, 0);
        let (base_w, base_h) = (images[0].width as f32, images[0].height as f32);
        let mut levels = Vec::with_capacity(images.len());
        for image in images {
            let (w, h) = (image.width as usize, image.height as usize);
            let (tiles_w, tiles_h) = tiles(image);
            for tj in 0..tiles_h {
                for ti in 0..tiles_w {
                    let tile = start + (tj * tiles_w + ti) * TILE * TILE;
                    for dy in 0..TILE {
                        let y = (tj * STRIDE + dy) % h;
                        for dx in 0..TILE {
                            let x = (ti * STRIDE + dx) % w;
                            texels[tile + dy * TILE + dx] = image.data[y * w + x];
                        }
                    }
                }
            }
            // Entry k is texel k − 1, with −1 standing for the last one (the pair it starts
            // is (last, first)).
            let before = |k: usize, n: usize| if k == 0 { n - 1 } else { k - 1 };
            let col = (0..=w)
                .map(|k| {
                    let x = before(k, w);
                    (start + (x / STRIDE) * TILE * TILE + x % STRIDE) as u32
                })
                .collect();
            let row = (0..=h)
                .map(|k| {
                    let y = before(k, h);
                    ((y / STRIDE) * tiles_w * TILE * TILE + (y % STRIDE) * TILE) as u32
                })
                .collect();
            levels.push(Level {
                col,
                row,
                w: w as i32,
                h: h as i32,
                sx256: 256.0 * w as f32 / base_w,
                sy256: 256.0 * h as f32 / base_h,
            });
            start += tiles_w * tiles_h * TILE * TILE;
        }
        Pyramid { texels, levels }
    }

    fn level_image(&self, level: &Level) -> GrayImage {
        let (w, h) = (level.w as usize, level.h as usize);
        let data = (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .map(|(x, y)| self.texels[(level.col[x + 1] + level.row[y + 1]) as usize])
            .collect();
        GrayImage {
            width: w as u32,
            height: h as u32,
            data,
        }
    }
}

/// A grayscale texture and its mip pyramid (each level the 2×2 box average of the one below,
/// down to 1×1). Cloning shares the pixels.
#[derive(Clone)]
pub struct Texture {
    pyramid: Arc<Pyramid>,
}

impl std::fmt::Debug for Texture {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "Texture({}×{}, {} levels)",
            self.width_px(),
            self.height_px(),
            self.level_count()
        )
    }
}

impl PartialEq for Texture {
    /// Equal base images (the pyramid is a function of the base).
    fn eq(&self, other: &Texture) -> bool {
        Arc::ptr_eq(&self.pyramid, &other.pyramid) || self.base_image() == other.base_image()
    }
}

impl Texture {
    /// The texture of an image (its base level); builds the pyramid.
    pub fn from_image(base: GrayImage) -> Result<Texture, RenderError> {
        base.validate()?;
        let max = f64::from(MAX_TEXTURE_PX);
        check(
            || "texture width".into(),
            f64::from(base.width),
            f64::from(base.width) <= max,
            "must be ≤ 8192",
        )?;
        check(
            || "texture height".into(),
            f64::from(base.height),
            f64::from(base.height) <= max,
            "must be ≤ 8192",
        )?;
        let mut images = vec![base];
        while let Some(last) = images.last().filter(|l| l.width > 1 || l.height > 1) {
            let next = downsample(last);
            images.push(next);
        }
        Ok(Texture {
            pyramid: Arc::new(Pyramid::new(&images)),
        })
    }

    /// A PNG file's texture (8-bit gray, gray+alpha, RGB or RGBA, converted to gray).
    pub fn from_png(path: impl AsRef<Path>) -> Result<Texture, RenderError> {
        Texture::from_image(GrayImage::load_png(path)?)
    }

    /// A seeded procedural texture, `size_px` square, rich in blobs and corners at several
    /// scales (see [`crate::procedural`]). Textures of one `family_seed` share their statistics;
    /// two `(family_seed, instance_seed)` pairs never share a random stream.
    pub fn procedural(
        family_seed: u64,
        instance_seed: u64,
        size_px: u32,
    ) -> Result<Texture, RenderError> {
        check(
            || "procedural size_px".into(),
            f64::from(size_px),
            (8..=MAX_TEXTURE_PX).contains(&size_px),
            "must be in [8, 8192]",
        )?;
        Texture::from_image(crate::procedural::generate(
            family_seed,
            instance_seed,
            size_px,
        ))
    }

    /// Base-level width, texels.
    pub fn width_px(&self) -> u32 {
        self.pyramid.levels[0].w as u32
    }

    /// Base-level height, texels.
    pub fn height_px(&self) -> u32 {
        self.pyramid.levels[0].h as u32
    }

    /// The base level as an image (a copy).
    pub fn base_image(&self) -> GrayImage {
        self.pyramid.level_image(&self.pyramid.levels[0])
    }

    /// Number of pyramid levels (the last is 1×1).
    pub fn level_count(&self) -> usize {
        self.pyramid.levels.len()
    }

    /// Pyramid level `i` (0 = base) as an image (a copy), if there is one.
    pub fn level_image(&self, i: usize) -> Option<GrayImage> {
        let p = &self.pyramid;
        p.levels.get(i).map(|l| p.level_image(l))
    }

    /// Index of the coarsest level (its 1×1 texel), as a float for [`level_and_blend`].
    pub(crate) fn top_level(&self) -> f32 {
        (self.pyramid.levels.len() - 1) as f32
    }

    /// The bilinear footprint of base-level coordinates `(s, t)` on `level` (which must exist),
    /// in fixed point: positions in 1/256 texel, weights in 8 bits (a 1/256-texel step is far
    /// below what the eye or SIFT sees). `WRAP` tiles the texture; otherwise coordinates clamp
    /// to the edge texels. With `WRAP`, `s` and `t` must already lie in `[0, width]` and
    /// `[0, height]` (see [`wrap_coordinate`]).
    #[inline(always)]
    pub(crate) fn tap<const WRAP: bool>(&self, level: usize, s: f32, t: f32) -> Tap {
        let l = &self.pyramid.levels[level];
        // Texel centres sit at +0.5: subtract half a texel (128/256) before splitting.
        // Clamping to the edge texels' centres is clamp-to-edge; a wrapped (reduced) coordinate
        // may sit up to half a texel beyond either edge, where the tables and tiles hold the
        // wrapped neighbour. Either clamp also keeps a meaningless coordinate (non-finite,
        // huge) inside the tables.
        let (xr, yr) = if WRAP {
            ((-256, l.w * 256 - 1), (-256, l.h * 256 - 1))
        } else {
            ((0, (l.w - 1) * 256), (0, (l.h - 1) * 256))
        };
        let x = round_i32(s * l.sx256 - 128.0).clamp(xr.0, xr.1);
        let y = round_i32(t * l.sy256 - 128.0).clamp(yr.0, yr.1);
        Tap {
            index: l.col[((x >> 8) + 1) as usize] + l.row[((y >> 8) + 1) as usize],
            fx: x & 255,
            fy: y & 255,
        }
    }

    /// The bilinear value of a footprint.
    #[inline(always)]
    pub(crate) fn fetch(&self, tap: Tap) -> f32 {
        let i = tap.index as usize;
        // One bounds check: texels i, i+1 (this row) and i+8, i+9 (the next).
        let q = &self.pyramid.texels[i..i + TILE + 2];
        let (p00, p10) = (i32::from(q[0]), i32::from(q[1]));
        let (p01, p11) = (i32::from(q[TILE]), i32::from(q[TILE + 1]));
        // Top and bottom rows ×256, the result ×65536: at most 255·65536, well inside i32.
        let top = (p00 << 8) + (p10 - p00) * tap.fx;
        let bottom = (p01 << 8) + (p11 - p01) * tap.fx;
        ((top << 8) + (bottom - top) * tap.fy) as f32 * (1.0 / 65536.0)
    }

    /// Mip-mapped bilinear sample at `(s, t)` for level of detail `lod` (see
    /// [`level_and_blend`] and [`Self::tap`]).
    #[cfg_attr(not(test), allow(dead_code))]
    pub(crate) fn sample<const WRAP: bool>(&self, s: f32, t: f32, lod: f32) -> f32 {
        let (level, blend) = level_and_blend(lod, self.top_level());
        let level = level as usize;
        let a = self.fetch(self.tap::<WRAP>(level, s, t));
        if blend > 0.0 {
            let b = self.fetch(self.tap::<WRAP>(level + 1, s, t));
            a + (b - a) * blend
        } else {
            a
        }
    }
}

/// The levels to sample for level of detail `lod` (log2 of the footprint in base texels; ≤ 0
/// or NaN is the base level) in a pyramid whose coarsest level is `top`: `(l, 0)` for level `l`
/// alone, `(l, b)` with `0 < b < 1` for level `l` blended with `l + 1` by `b`. The blend spans
/// only the middle half of each octave ("brilinear"); a level alone serves the quarter octave
/// either side of it. That halves the texel reads of plain trilinear filtering and keeps its
/// seamless transitions; the quarter octave sampled sharper than the footprint (at most
/// 2^¼ = 1.19 texels a pixel) does not alias visibly. Branch-free, so a loop of it vectorises.
#[inline(always)]
pub(crate) fn level_and_blend(lod: f32, top: f32) -> (i32, f32) {
    let lod = if lod > 0.0 { lod } else { 0.0 };
    let lod = if lod < top { lod } else { top };
    // floor(lod), or one less at an exact integer (ties to even): then the fraction is 1, the
    // blend saturates and the next level is taken, the same answer.
    let l0 = round_i32(lod - 0.5);
    let b = 2.0 * (lod - l0 as f32) - 0.5;
    let b = if b > 0.0 { b } else { 0.0 };
    let up = b >= 1.0;
    (l0 + i32::from(up), if up { 0.0 } else { b })
}

/// `x` reduced into `[0, period]` (float rounding can give either end).
#[inline(always)]
pub(crate) fn wrap_coordinate(x: f32, period: f32, inv_period: f32) -> f32 {
    x - round_i32(x * inv_period - 0.5) as f32 * period
}

/// 1.5·2²³: added to an f32 below 2²² in magnitude, it leaves the nearest integer in the low
/// mantissa bits.
const ROUND_MAGIC: f32 = 12_582_912.0;

/// The nearest integer to `x` (ties to even) for |x| < 2²², by the float-add trick: `as` would
/// cost a saturation check per conversion, and the baseline x86-64 target has no rounding
/// instruction. Larger or non-finite `x` give a meaningless integer, which callers clamp.
#[inline(always)]
pub(crate) fn round_i32(x: f32) -> i32 {
    ((x + ROUND_MAGIC).to_bits() as i32).wrapping_sub(0x4B40_0000)
}

/// The next pyramid level: 2×2 box average, rounding half up; an odd last row or column is
/// averaged with itself.
fn downsample(src: &GrayImage) -> GrayImage {
    let (w, h) = (src.width as usize, src.height as usize);
    let (nw, nh) = (w.div_ceil(2), h.div_ceil(2));
    let mut data = Vec::with_capacity(nw * nh);
    for y in 0..nh {
        let ya = 2 * y;
        let yb = (2 * y + 1).min(h - 1);
        let (ra, rb) = (&src.data[ya * w..][..w], &src.data[yb * w..][..w]);
        for x in 0..nw {
            let xa = 2 * x;
            let xb = (2 * x + 1).min(w - 1);
            let sum = u32::from(ra[xa]) + u32::from(ra[xb]) + u32::from(rb[xa]) + u32::from(rb[xb]);
            data.push(((sum + 2) / 4) as u8);
        }
    }
    GrayImage {
        width: nw as u32,
        height: nh as u32,
        data,
    }
}

/// `log2(x)` to within 0.008 without a libm call: exponent bits plus a quadratic in the mantissa.
/// Zero and subnormals give about −127, infinity and NaN about +129: both clamp to a valid level.
#[inline(always)]
pub(crate) fn log2_approx(x: f32) -> f32 {
    let bits = x.to_bits();
    let exponent = ((bits >> 23) & 0xff) as i32 - 127;
    let m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000) - 1.0;
    exponent as f32 + m + 0.3466 * m * (1.0 - m)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(w: u32, h: u32) -> GrayImage {
        let data = (0..h)
            .flat_map(|y| (0..w).map(move |x| (x * 7 + y * 3) as u8))
            .collect();
        GrayImage {
            width: w,
            height: h,
            data,
        }
    }

    #[test]
    fn pyramid_goes_down_to_one_texel_and_keeps_the_mean() {
        let t = Texture::from_image(GrayImage::filled(12, 5, 77)).unwrap();
        let sizes: Vec<_> = (0..t.level_count())
            .map(|i| t.level_image(i).unwrap())
            .map(|l| (l.width, l.height))
            .collect();
        assert_eq!(sizes, vec![(12, 5), (6, 3), (3, 2), (2, 1), (1, 1)]);
        assert!(t.level_image(4).unwrap().data == vec![77]);
    }

    #[test]
    fn bilinear_at_texel_centres_returns_texels_and_interpolates_between() {
        let t = Texture::from_image(ramp(8, 8)).unwrap();
        for (x, y) in [(0u32, 0u32), (3, 5), (7, 7)] {
            let v = t.sample::<false>(x as f32 + 0.5, y as f32 + 0.5, -1.0);
            assert_eq!(v, f32::from(t.base_image().get(x, y).unwrap()));
        }
        let mid = t.sample::<false>(2.0, 3.5, 0.0);
        let (a, b) = (
            t.base_image().get(1, 3).unwrap(),
            t.base_image().get(2, 3).unwrap(),
        );
        assert!((mid - (f32::from(a) + f32::from(b)) / 2.0).abs() < 1e-4);
    }

    #[test]
    fn wrapping_joins_the_last_texel_to_the_first() {
        let t = Texture::from_image(ramp(8, 4)).unwrap();
        let s = wrap_coordinate(-0.0001 + 8.0 * 3.0, 8.0, 1.0 / 8.0);
        assert!((0.0..=8.0).contains(&s));
        let edge = t.sample::<true>(8.0, 0.5, 0.0);
        let (a, b) = (
            t.base_image().get(7, 0).unwrap(),
            t.base_image().get(0, 0).unwrap(),
        );
        assert!((edge - (f32::from(a) + f32::from(b)) / 2.0).abs() < 1e-4);
    }

    #[test]
    fn levels_blend_only_mid_octave() {
        let top = 6.0;
        let cases = [
            (-1.0, (0, 0.0)),
            (f32::NAN, (0, 0.0)),
            (0.0, (0, 0.0)),
            (0.2, (0, 0.0)),
            (0.5, (0, 0.5)),
            (0.8, (1, 0.0)),
            (1.0, (1, 0.0)),
            (2.0, (2, 0.0)),
            (3.0, (3, 0.0)),
            (3.25, (3, 0.0)),
            (3.625, (3, 0.75)),
            (6.0, (6, 0.0)),
            (9.0, (6, 0.0)),
        ];
        for (lod, want) in cases {
            assert_eq!(level_and_blend(lod, top), want, "lod {lod}");
        }
    }

    #[test]
    fn log2_is_close() {
        for x in [1e-6f32, 0.3, 1.0, 1.5, 2.0, 3.0, 1000.0, 1e12] {
            assert!((log2_approx(x) - x.log2()).abs() < 0.008, "{x}");
        }
        assert!(log2_approx(0.0) < -100.0 && log2_approx(f32::INFINITY) > 100.0);
    }

    #[test]
    fn tiled_storage_round_trips() {
        for (w, h) in [(1, 1), (8, 8), (13, 7), (64, 3)] {
            let image = ramp(w, h);
            let t = Texture::from_image(image.clone()).unwrap();
            assert_eq!(t.base_image(), image);
        }
    }

    #[test]
    fn round_matches_std() {
        for x in [
            -2.5f32,
            -1.0,
            -0.7,
            -0.2,
            0.0,
            0.7,
            1.5,
            3.0,
            1e6 + 0.25,
            4_000_000.0,
        ] {
            assert_eq!(round_i32(x), x.round_ties_even() as i32, "{x}");
        }
        // Out of range it is meaningless, but sampling neither panics nor reads outside.
        let t = Texture::from_image(ramp(7, 5)).unwrap();
        for x in [f32::NAN, f32::INFINITY, -1e30, 1e30, 5e6] {
            let v = t.sample::<true>(x, x, 0.0) + t.sample::<false>(x, -x, 2.5);
            assert!(v.is_finite());
        }
    }
}

//! Seeded procedural textures in the manner of facades and signs.
//!
//! A *family* (one seed) fixes the statistics: the mean gray, a palette of six gray levels, the
//! mix of shape kinds, how much each scale covers, an aspect bias (wide signs or tall windows)
//! and the strength of a value-noise background. An *instance* (a second seed) draws the shapes:
//! rectangles, framed panels, hard and soft ellipses, checker patches and grids of windows, in
//! five octaves from half the texture down to 1/32 of it, so SIFT finds blobs and corners at
//! every scale. Instances of one family therefore look alike (wrong matches stay possible), but
//! no two share a random stream: the generator's 256-bit seed holds both seeds verbatim.
//! Everything wraps around the edges, so a texture tiles without seams (the ground uses this).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::gray::GrayImage;

/// Kinds of shape, in the order of [`Family::weights`].
#[derive(Clone, Copy, Debug)]
enum Kind {
    Rect,
    FramedRect,
    Ellipse,
    Checker,
    Windows,
}

const KINDS: [Kind; 5] = [
    Kind::Rect,
    Kind::FramedRect,
    Kind::Ellipse,
    Kind::Checker,
    Kind::Windows,
];

/// Salts that keep the family's and the instance's streams apart.
const FAMILY_SALT: u64 = 0x6661_6d69_6c79_0001;
const INSTANCE_SALT: u64 = 0x696e_7374_616e_6365;

/// What one family's textures share.
struct Family {
    mean: f32,
    noise_amp: f32,
    palette: [f32; 6],
    weights: [f32; 5],
    coverage: f32,
    coverage_decay: f32,
    log_aspect: f32,
    soft_blobs: f32,
}

fn rng_for(a: u64, b: u64, salt: u64) -> ChaCha8Rng {
    let mut seed = [0u8; 32];
    seed[..8].copy_from_slice(&a.to_le_bytes());
    seed[8..16].copy_from_slice(&b.to_le_bytes());
    seed[16..24].copy_from_slice(&salt.to_le_bytes());
    ChaCha8Rng::from_seed(seed)
}

impl Family {
    fn new(family_seed: u64) -> Family {
        let mut r = rng_for(family_seed, 0, FAMILY_SALT);
        let mean = r.random_range(85.0..165.0);
        let noise_amp = r.random_range(6.0..22.0);
        // Six levels spread over the range, jittered, so each family has its own contrasts.
        let mut palette = [0.0f32; 6];
        for (i, p) in palette.iter_mut().enumerate() {
            *p = 20.0 + 215.0 * (i as f32 + r.random_range(0.1..0.9)) / 6.0;
        }
        let mut weights = [0.0f32; 5];
        for w in &mut weights {
            *w = r.random_range(0.2..1.0);
        }
        Family {
            mean,
            noise_amp,
            palette,
            weights,
            coverage: r.random_range(0.35..0.7),
            coverage_decay: r.random_range(0.6..0.85),
            log_aspect: r.random_range(-0.6..0.6),
            soft_blobs: r.random_range(0.2..0.7),
        }
    }

    fn kind(&self, r: &mut ChaCha8Rng) -> Kind {
        let total: f32 = self.weights.iter().sum();
        let mut x = r.random_range(0.0..total);
        for (k, w) in KINDS.iter().zip(self.weights) {
            if x < w {
                return *k;
            }
            x -= w;
        }
        Kind::Rect
    }

    /// Two different palette levels, each jittered.
    fn two_values(&self, r: &mut ChaCha8Rng) -> (f32, f32) {
        let a = r.random_range(0..6);
        let b = (a + r.random_range(1..6)) % 6;
        (
            self.palette[a] + r.random_range(-8.0..8.0),
            self.palette[b] + r.random_range(-8.0..8.0),
        )
    }
}

/// A square canvas whose drawing wraps around the edges.
struct Canvas {
    n: usize,
    px: Vec<f32>,
}

impl Canvas {
    #[inline]
    fn blend(&mut self, x: i64, y: i64, value: f32, alpha: f32) {
        let n = self.n as i64;
        let i = (y.rem_euclid(n) * n + x.rem_euclid(n)) as usize;
        let p = &mut self.px[i];
        *p += (value - *p) * alpha;
    }

    fn rect(&mut self, x0: i64, y0: i64, w: i64, h: i64, value: f32, alpha: f32) {
        for y in y0..y0 + h {
            for x in x0..x0 + w {
                self.blend(x, y, value, alpha);
            }
        }
    }
}

/// The texture of `(family_seed, instance_seed)`, `size_px` square (at least 8).
pub(crate) fn generate(family_seed: u64, instance_seed: u64, size_px: u32) -> GrayImage {
    let family = Family::new(family_seed);
    let mut r = rng_for(family_seed, instance_seed, INSTANCE_SALT);
    let n = size_px as usize;
    let mut canvas = Canvas {
        n,
        px: vec![family.mean; n * n],
    };
    value_noise(&mut canvas, &family, &mut r);
    for octave in 0..5 {
        let side = n as f32 / (2u32 << octave) as f32;
        if side < 3.0 {
            break;
        }
        let cover = family.coverage * family.coverage_decay.powi(octave);
        let count = (cover * (n as f32 / side).powi(2)).ceil() as usize;
        for _ in 0..count {
            shape(&mut canvas, &family, &mut r, side);
        }
    }
    GrayImage {
        width: size_px,
        height: size_px,
        data: canvas
            .px
            .iter()
            .map(|v| (v + 0.5).clamp(0.0, 255.0) as u8)
            .collect(),
    }
}

/// Periodic value noise in four octaves (wavelengths n/4 … n/32): the background's mottling.
fn value_noise(canvas: &mut Canvas, family: &Family, r: &mut ChaCha8Rng) {
    let n = canvas.n;
    let mut amp = family.noise_amp;
    for octave in 0..4 {
        let cells = (4usize << octave).min(n / 2).max(1);
        let lattice: Vec<f32> = (0..cells * cells)
            .map(|_| r.random_range(-1.0..1.0))
            .collect();
        let scale = cells as f32 / n as f32;
        // Interpolation weights along one axis, shared by rows and columns.
        let axis: Vec<(usize, usize, f32)> = (0..n)
            .map(|i| {
                let x = (i as f32 + 0.5) * scale;
                let c = x as usize % cells;
                let f = x - x.trunc();
                (c, (c + 1) % cells, f * f * (3.0 - 2.0 * f))
            })
            .collect();
        for (y, &(y0, y1, fy)) in axis.iter().enumerate() {
            let row = &mut canvas.px[y * n..][..n];
            for (p, &(x0, x1, fx)) in row.iter_mut().zip(&axis) {
                let a = lattice[y0 * cells + x0];
                let b = lattice[y0 * cells + x1];
                let c = lattice[y1 * cells + x0];
                let d = lattice[y1 * cells + x1];
                let top = a + (b - a) * fx;
                let bottom = c + (d - c) * fx;
                *p += amp * (top + (bottom - top) * fy);
            }
        }
        amp *= 0.6;
    }
}

/// One shape of nominal size `side` at a uniform position.
fn shape(canvas: &mut Canvas, family: &Family, r: &mut ChaCha8Rng, side: f32) {
    let n = canvas.n as i64;
    let size = side * r.random_range(0.4..1.0);
    let aspect = (family.log_aspect + r.random_range(-0.5..0.5)).exp().sqrt();
    let w = ((size * aspect).round() as i64).clamp(2, n);
    let h = ((size / aspect).round() as i64).clamp(2, n);
    let x0 = r.random_range(0..n);
    let y0 = r.random_range(0..n);
    let (v, v2) = family.two_values(r);
    let alpha = r.random_range(0.7..1.0);
    match family.kind(r) {
        Kind::Rect => canvas.rect(x0, y0, w, h, v, alpha),
        Kind::FramedRect => {
            let b = (w.min(h) / 6).max(1);
            canvas.rect(x0, y0, w, h, v2, alpha);
            if w > 2 * b && h > 2 * b {
                canvas.rect(x0 + b, y0 + b, w - 2 * b, h - 2 * b, v, alpha);
            }
        }
        Kind::Ellipse => {
            let soft = r.random::<f32>() < family.soft_blobs;
            let (rx, ry) = (w as f32 / 2.0, h as f32 / 2.0);
            for y in 0..h {
                for x in 0..w {
                    let dx = (x as f32 + 0.5 - rx) / rx;
                    let dy = (y as f32 + 0.5 - ry) / ry;
                    let d2 = dx * dx + dy * dy;
                    if d2 < 1.0 {
                        let a = if soft {
                            alpha * (1.0 - d2) * (1.0 - d2)
                        } else {
                            alpha
                        };
                        canvas.blend(x0 + x, y0 + y, v, a);
                    }
                }
            }
        }
        Kind::Checker => {
            let (nx, ny) = (r.random_range(2..=4i64), r.random_range(2..=4i64));
            for y in 0..h {
                for x in 0..w {
                    let odd = (x * nx / w + y * ny / h) % 2 == 1;
                    canvas.blend(x0 + x, y0 + y, if odd { v2 } else { v }, alpha);
                }
            }
        }
        Kind::Windows => {
            let (nx, ny) = (r.random_range(2..=5i64), r.random_range(2..=5i64));
            let margin = r.random_range(0.15..0.35);
            canvas.rect(x0, y0, w, h, v, alpha);
            for y in 0..h {
                let fy = (y as f32 + 0.5) * ny as f32 / h as f32;
                if (fy - fy.trunc() - 0.5).abs() > 0.5 - margin {
                    continue;
                }
                for x in 0..w {
                    let fx = (x as f32 + 0.5) * nx as f32 / w as f32;
                    if (fx - fx.trunc() - 0.5).abs() <= 0.5 - margin {
                        canvas.blend(x0 + x, y0 + y, v2, alpha);
                    }
                }
            }
        }
    }
}

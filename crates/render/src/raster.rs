//! The renderer: depth-buffered rasterisation of planar faces, perspective-correct mip-mapped
//! texturing through each face's image → texture homography, then exposure and sensor noise.
//!
//! Two passes over the frame. The first walks each visible face over the rows its projection
//! covers (a convex polygon gives one span per row), keeping per pixel the largest inverse depth
//! `1/x` and the face that gave it; for a plane `1/x` is affine in `(u, v)`, and it is exactly the
//! third row of the homography, so no ray is cast. The second walks each row in runs of one face
//! and samples that face's texture once per pixel (no overdraw), then applies gain, offset and
//! noise and rounds to 8 bits.

use nalgebra::{Matrix3, Vector3};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::camera::{CameraPose, Intrinsics};
use crate::error::{RenderError, check};
use crate::gray::GrayImage;
use crate::scene::{BoxObject, Face, FacePlane, Scene};
use crate::texture::{Tap, Texture, level_and_blend, log2_approx, wrap_coordinate};

/// Faces are clipped at this distance along the optical axis, metres.
pub const NEAR_M: f64 = 0.05;
/// Ground farther than this along the optical axis is sky, metres (the horizon band, where one
/// pixel spans kilometres of ground and the coarsest mip level is all there is).
pub const GROUND_FAR_M: f64 = 10_000.0;
/// Value of an untextured face, digital numbers.
pub const FLAT_DN: f32 = 128.0;

/// The sensor between the scene's radiance and the 8-bit frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SensorParams {
    /// Standard deviation of the additive Gaussian noise, digital numbers.
    pub noise_sigma_dn: f64,
    /// The frame's gain is uniform in `[1 − gain_jitter, 1 + gain_jitter]`.
    pub gain_jitter: f64,
    /// The frame's offset is uniform in `[−offset_jitter_dn, +offset_jitter_dn]`, digital numbers.
    pub offset_jitter_dn: f64,
}

impl Default for SensorParams {
    /// σ = 2 DN, gain ±5 %, offset ±4 DN: a modest machine-vision sensor in daylight.
    fn default() -> Self {
        SensorParams {
            noise_sigma_dn: 2.0,
            gain_jitter: 0.05,
            offset_jitter_dn: 4.0,
        }
    }
}

impl SensorParams {
    /// No noise, gain 1, offset 0: the frame is the scene's radiance rounded.
    pub fn ideal() -> Self {
        SensorParams {
            noise_sigma_dn: 0.0,
            gain_jitter: 0.0,
            offset_jitter_dn: 0.0,
        }
    }

    /// Finite, non-negative, gain jitter below 1.
    pub fn validate(&self) -> Result<(), RenderError> {
        check(
            || "sensor.noise_sigma_dn".into(),
            self.noise_sigma_dn,
            self.noise_sigma_dn.is_finite() && self.noise_sigma_dn >= 0.0,
            "must be finite and ≥ 0",
        )?;
        check(
            || "sensor.gain_jitter".into(),
            self.gain_jitter,
            (0.0..1.0).contains(&self.gain_jitter),
            "must be in [0, 1)",
        )?;
        check(
            || "sensor.offset_jitter_dn".into(),
            self.offset_jitter_dn,
            self.offset_jitter_dn.is_finite() && self.offset_jitter_dn >= 0.0,
            "must be finite and ≥ 0",
        )
    }
}

/// Pixel bounds, inclusive column and row indices.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct PixelBox {
    /// Leftmost column.
    pub u_min: u32,
    /// Top row.
    pub v_min: u32,
    /// Rightmost column.
    pub u_max: u32,
    /// Bottom row.
    pub v_max: u32,
}

/// Bounds in continuous image coordinates (pixel `(i, j)` covers `[i, i+1) × [j, j+1)`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProjectedBox {
    /// Smallest u.
    pub u_min: f64,
    /// Smallest v.
    pub v_min: f64,
    /// Largest u.
    pub u_max: f64,
    /// Largest v.
    pub v_max: f64,
}

/// A box whose drawn faces cover at least one pixel centre of the frame (before occlusion).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectInView {
    /// The box's id.
    pub id: u32,
    /// Bounds of the pixels where the box is the nearest surface; `None` when hidden.
    pub pixel_box: Option<PixelBox>,
    /// Pixels where the box is the nearest surface.
    pub visible_px: u32,
    /// Pixels its front faces cover before occlusion (`visible_px ≤ footprint_px`).
    pub footprint_px: u32,
    /// Bounds of the projection of its eight corners (of the part in front of the near plane
    /// when it crosses it), not clipped to the image.
    pub projected_box: ProjectedBox,
}

/// One rendered frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// The 8-bit image.
    pub image: GrayImage,
    /// The boxes in view, sorted by id.
    pub objects: Vec<ObjectInView>,
    /// The exposure gain drawn for this frame.
    pub gain: f64,
    /// The exposure offset drawn for this frame, digital numbers.
    pub offset_dn: f64,
}

/// Renders one frame with fresh buffers; see [`Renderer::render`].
pub fn render(
    scene: &Scene,
    intrinsics: &Intrinsics,
    pose: &CameraPose,
    sensor: &SensorParams,
    seed: u64,
) -> Result<Frame, RenderError> {
    Renderer::new().render(scene, intrinsics, pose, sensor, seed)
}

/// Keeps the frame-sized buffers between frames (about 1.5 MB at 640×480).
#[derive(Debug, Default)]
pub struct Renderer {
    depth: Vec<f32>,
    /// Which plan is nearest at each pixel (0: sky); 16 bits halve the buffer's traffic.
    ids: Vec<u16>,
    row: Vec<f32>,
    noise: Vec<u8>,
    deviates: Vec<f32>,
}

/// How a face looks.
enum Look<'a> {
    Flat(f32),
    Clamped(&'a Texture),
    /// Tiled with this period in base texels.
    Tiled(&'a Texture, [f32; 2]),
}

/// A face ready to shade: its image → texture homography (rows give S, T and W = 1/x, with
/// texture `(s, t) = (S/W, T/W)` in base texels) and which object it belongs to.
struct Plan<'a> {
    hinv: Matrix3<f64>,
    look: Look<'a>,
    object: Option<usize>,
}

/// Visible-pixel statistics of one box.
#[derive(Clone, Copy)]
struct Tally {
    visible: u32,
    footprint: u32,
    bounds: [u32; 4],
}

impl Tally {
    const EMPTY: Tally = Tally {
        visible: 0,
        footprint: 0,
        bounds: [u32::MAX, u32::MAX, 0, 0],
    };
}

/// The camera model in the form the rasteriser needs.
struct View {
    k: Matrix3<f64>,
    r: Matrix3<f64>,
    t: Vector3<f64>,
    intr: Intrinsics,
}

impl View {
    fn new(intr: &Intrinsics, pose: &CameraPose) -> View {
        // Maps a camera-frame point to homogeneous pixels: (cx·x − fx·y, cy·x − fy·z, x).
        let k = Matrix3::new(
            intr.cx_px,
            -intr.fx_px,
            0.0,
            intr.cy_px,
            0.0,
            -intr.fy_px,
            1.0,
            0.0,
            0.0,
        );
        View {
            k,
            r: pose.r_cam_world,
            t: pose.t_world_cam,
            intr: *intr,
        }
    }

    /// Image → texture homography of a plane whose base texel `(s, t)` lies at
    /// `origin + s·s_texel + t·t_texel` (world); `None` when the plane is seen edge-on.
    fn texture_homography(
        &self,
        origin: &Vector3<f64>,
        s_texel: &Vector3<f64>,
        t_texel: &Vector3<f64>,
    ) -> Option<Matrix3<f64>> {
        let m = Matrix3::from_columns(&[
            self.r * s_texel,
            self.r * t_texel,
            self.r * (origin - self.t),
        ]);
        (self.k * m).try_inverse()
    }
}

/// A projected convex polygon (a quad clipped by the near plane has at most five vertices).
#[derive(Clone, Copy)]
struct Poly {
    pts: [[f64; 2]; 6],
    n: usize,
}

/// The face's corners in the camera frame, clipped to `x ≥ NEAR_M`, projected.
fn project_clipped(view: &View, corners: &[Vector3<f64>; 4]) -> Poly {
    let q: [Vector3<f64>; 4] = corners.map(|c| view.r * (c - view.t));
    let mut out = Poly {
        pts: [[0.0; 2]; 6],
        n: 0,
    };
    let mut push = |p: &Vector3<f64>| {
        out.pts[out.n] = [
            view.intr.cx_px - view.intr.fx_px * p.y / p.x,
            view.intr.cy_px - view.intr.fy_px * p.z / p.x,
        ];
        out.n += 1;
    };
    for k in 0..4 {
        let (a, b) = (&q[k], &q[(k + 1) % 4]);
        let (ina, inb) = (a.x >= NEAR_M, b.x >= NEAR_M);
        if ina {
            push(a);
        }
        if ina != inb {
            let f = (NEAR_M - a.x) / (b.x - a.x);
            push(&(a + (b - a) * f));
        }
    }
    out
}

/// Calls `span(j, i0, i1)` for every row `j` of the image whose pixel centres `i + 0.5`,
/// `i0 ≤ i < i1`, fall inside the convex polygon (left edges in, right edges out; top in,
/// bottom out, so faces sharing an edge neither overlap nor leave a gap).
fn spans(poly: &Poly, width: usize, height: usize, mut span: impl FnMut(usize, usize, usize)) {
    if poly.n < 3 {
        return;
    }
    let pts = &poly.pts[..poly.n];
    let (mut vmin, mut vmax) = (f64::INFINITY, f64::NEG_INFINITY);
    for p in pts {
        vmin = vmin.min(p[1]);
        vmax = vmax.max(p[1]);
    }
    let j0 = (vmin - 0.5).ceil().clamp(0.0, height as f64) as usize;
    let j1 = (vmax - 0.5).ceil().clamp(0.0, height as f64) as usize;
    for j in j0..j1 {
        let vc = j as f64 + 0.5;
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for k in 0..pts.len() {
            let (p, q) = (pts[k], pts[(k + 1) % pts.len()]);
            // One orientation per edge, so two faces sharing it compute the same crossing.
            let (a, b) = if (p[1], p[0]) <= (q[1], q[0]) {
                (p, q)
            } else {
                (q, p)
            };
            if a[1] <= vc && vc < b[1] {
                let u = a[0] + (vc - a[1]) * (b[0] - a[0]) / (b[1] - a[1]);
                lo = lo.min(u);
                hi = hi.max(u);
            }
        }
        if lo < hi {
            let i0 = (lo - 0.5).ceil().clamp(0.0, width as f64) as usize;
            let i1 = (hi - 0.5).ceil().clamp(0.0, width as f64) as usize;
            if i0 < i1 {
                span(j, i0, i1);
            }
        }
    }
}

impl Renderer {
    /// A renderer with empty buffers (they grow on the first frame).
    pub fn new() -> Renderer {
        Renderer::default()
    }

    /// Renders `scene` from `pose`: for every pixel the nearest surface, its texture sampled
    /// perspective-correctly with mip-mapped bilinear filtering (level from the pixel's
    /// footprint, blended between levels), the sky where nothing is hit; then
    /// `gain·I + offset + σ·n` rounded to 8 bits, with gain, offset and the noise field drawn
    /// from `seed` alone (the same seed, the same frame, byte for byte).
    pub fn render(
        &mut self,
        scene: &Scene,
        intrinsics: &Intrinsics,
        pose: &CameraPose,
        sensor: &SensorParams,
        seed: u64,
    ) -> Result<Frame, RenderError> {
        intrinsics.validate()?;
        pose.validate()?;
        scene.validate()?;
        sensor.validate()?;
        let (w, h) = (intrinsics.width_px as usize, intrinsics.height_px as usize);
        let view = View::new(intrinsics, pose);
        self.depth.resize(w * h, 0.0);
        self.ids.resize(w * h, 0);

        // Plan 0 is the sky: nothing drawn there.
        let mut plans = vec![Plan {
            hinv: Matrix3::zeros(),
            look: Look::Flat(scene.sky_dn as f32),
            object: None,
        }];
        // The ground pass writes every pixel (ground or sky), so the buffers need no clearing.
        match ground_plan(scene, &view) {
            Some(ground) => {
                self.draw_ground(&ground.hinv, 1, w, h);
                plans.push(ground);
            }
            None => {
                self.depth.fill(0.0);
                self.ids.fill(0);
            }
        }
        let mut tallies = vec![Tally::EMPTY; scene.boxes.len()];
        for (index, b) in scene.boxes.iter().enumerate() {
            for face in Face::ALL {
                let plane = b.face_plane(face);
                let Some((plan, poly)) = face_plan(&view, b, face, &plane, index) else {
                    continue;
                };
                let Ok(id) = u16::try_from(plans.len()) else {
                    return Err(RenderError::Invalid {
                        field: "scene.boxes (faces in view)".into(),
                        value: plans.len() as f64,
                        expected: "at most 65535 faces in one frame",
                    });
                };
                let row = [plan.hinv[(2, 0)], plan.hinv[(2, 1)], plan.hinv[(2, 2)]];
                let (depth, ids) = (&mut self.depth, &mut self.ids);
                let mut covered = 0;
                spans(&poly, w, h, |j, i0, i1| {
                    covered += (i1 - i0) as u32;
                    let (d, ids) = (&mut depth[j * w..][..w], &mut ids[j * w..][..w]);
                    draw_span(d, ids, row, j, i0, i1, id);
                });
                // A face that covers no pixel centre needs no plan (its id was written nowhere).
                if covered > 0 {
                    tallies[index].footprint += covered;
                    plans.push(plan);
                }
            }
        }

        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let gain = 1.0 + sensor.gain_jitter * rng.random_range(-1.0..=1.0);
        let offset_dn = sensor.offset_jitter_dn * rng.random_range(-1.0..=1.0);
        let mut image = GrayImage::filled(w as u32, h as u32, 0);
        self.row.resize(w, 0.0);
        self.noise.resize(2 * w, 0);
        self.deviates.resize(w, 0.0);
        let table = crate::noise::table();
        let mask = (1u16 << crate::noise::TABLE_BITS) - 1;
        let (g, o, sigma) = (gain as f32, offset_dn as f32, sensor.noise_sigma_dn as f32);
        for j in 0..h {
            let ids = &self.ids[j * w..][..w];
            let row = &mut self.row[..w];
            let mut i = 0;
            while i < w {
                let id = ids[i];
                // Runs are long (a face's span): compare eight ids at a time first.
                let mut k = i + 1;
                while k + 8 <= w && ids[k..k + 8] == [id; 8] {
                    k += 8;
                }
                while k < w && ids[k] == id {
                    k += 1;
                }
                let plan = &plans[id as usize];
                shade_run(plan, j, i, &mut row[i..k]);
                if let Some(index) = plan.object {
                    let t = &mut tallies[index];
                    t.visible += (k - i) as u32;
                    t.bounds[0] = t.bounds[0].min(i as u32);
                    t.bounds[1] = t.bounds[1].min(j as u32);
                    t.bounds[2] = t.bounds[2].max(k as u32 - 1);
                    t.bounds[3] = t.bounds[3].max(j as u32);
                }
                i = k;
            }
            let out = &mut image.data[j * w..][..w];
            if sigma > 0.0 {
                // The table lookups apart from the arithmetic, which then vectorises.
                rng.fill_bytes(&mut self.noise);
                let deviates = &mut self.deviates[..w];
                for (z, n) in deviates.iter_mut().zip(self.noise.chunks_exact(2)) {
                    *z = table[usize::from(u16::from_le_bytes([n[0], n[1]]) & mask)];
                }
                for ((px, radiance), z) in out.iter_mut().zip(row.iter()).zip(deviates.iter()) {
                    *px = quantise(g * radiance + o + sigma * z);
                }
            } else {
                for (px, radiance) in out.iter_mut().zip(row.iter()) {
                    *px = quantise(g * radiance + o);
                }
            }
        }

        let mut objects: Vec<ObjectInView> = scene
            .boxes
            .iter()
            .zip(&tallies)
            .filter(|(_, t)| t.footprint > 0)
            .map(|(b, t)| ObjectInView {
                id: b.id,
                pixel_box: (t.visible > 0).then(|| PixelBox {
                    u_min: t.bounds[0],
                    v_min: t.bounds[1],
                    u_max: t.bounds[2],
                    v_max: t.bounds[3],
                }),
                visible_px: t.visible,
                footprint_px: t.footprint,
                projected_box: projected_box(&view, b),
            })
            .collect();
        objects.sort_by_key(|o| o.id);
        Ok(Frame {
            image,
            objects,
            gain,
            offset_dn,
        })
    }

    /// The ground is an unbounded plane: every pixel whose ray meets it nearer than
    /// [`GROUND_FAR_M`] is ground, every other one sky (W = 1/x is affine along a row).
    fn draw_ground(&mut self, hinv: &Matrix3<f64>, id: u16, w: usize, h: usize) {
        let far = (1.0 / GROUND_FAR_M) as f32;
        let a = hinv[(2, 0)] as f32;
        for j in 0..h {
            let c = (hinv[(2, 1)] * (j as f64 + 0.5) + hinv[(2, 2)]) as f32;
            let depth = &mut self.depth[j * w..][..w];
            let ids = &mut self.ids[j * w..][..w];
            for (i, (d, id_px)) in depth.iter_mut().zip(ids.iter_mut()).enumerate() {
                // Through i32: a 64-bit integer to float conversion does not vectorise.
                let inv = a * (i as i32 as f32 + 0.5) + c;
                let ground = inv > far;
                *d = if ground { inv } else { 0.0 };
                *id_px = if ground { id } else { 0 };
            }
        }
    }
}

/// Depth test and write of one span; `row` is the third row of the face's homography.
#[inline]
fn draw_span(
    depth: &mut [f32],
    ids: &mut [u16],
    row: [f64; 3],
    j: usize,
    i0: usize,
    i1: usize,
    id: u16,
) {
    let a = row[0] as f32;
    let c = (row[1] * (j as f64 + 0.5) + row[2]) as f32;
    for i in i0..i1 {
        let inv = a * (i as i32 as f32 + 0.5) + c;
        if inv > depth[i] {
            depth[i] = inv;
            ids[i] = id;
        }
    }
}

/// The ground's plan, or `None` when the camera is not above it (its back would face us). The
/// texture origin is moved to the tile corner under the camera so coordinates stay small.
fn ground_plan<'a>(scene: &'a Scene, view: &View) -> Option<Plan<'a>> {
    if view.t.z <= scene.ground_z_m {
        return None;
    }
    let m = scene.ground_m_per_texel;
    let (look, period) = match &scene.ground_texture {
        Some(tex) => {
            let period = [tex.width_px() as f32, tex.height_px() as f32];
            (
                Look::Tiled(tex, period),
                [f64::from(period[0]) * m, f64::from(period[1]) * m],
            )
        }
        None => (Look::Flat(FLAT_DN), [m, m]),
    };
    let origin = Vector3::new(
        (view.t.x / period[0]).floor() * period[0],
        (view.t.y / period[1]).floor() * period[1],
        scene.ground_z_m,
    );
    // s along world x, t along world −y: upright and unmirrored seen from above.
    let hinv = view.texture_homography(&origin, &(Vector3::x() * m), &(-Vector3::y() * m))?;
    Some(Plan {
        hinv,
        look,
        object: None,
    })
}

/// The plan and projected polygon of one face of a box, or `None` when it is culled: seen from
/// behind or edge-on, entirely behind the near plane, or degenerate.
fn face_plan<'a>(
    view: &View,
    b: &'a BoxObject,
    face: Face,
    plane: &FacePlane,
    index: usize,
) -> Option<(Plan<'a>, Poly)> {
    let to_camera = view.t - plane.origin_world;
    // Edge-on carries nothing: demand the camera be clearly on the outward side.
    if plane.normal().dot(&to_camera) <= 1e-9 * to_camera.norm() {
        return None;
    }
    let poly = project_clipped(view, &plane.corners());
    if poly.n < 3 {
        return None;
    }
    let texture = b.faces[face as usize].as_ref();
    let (tw, th) = texture.map_or((1.0, 1.0), |t| {
        (f64::from(t.width_px()), f64::from(t.height_px()))
    });
    let hinv = view.texture_homography(
        &plane.origin_world,
        &(plane.s_edge_world / tw),
        &(plane.t_edge_world / th),
    )?;
    let look = match texture {
        Some(t) => Look::Clamped(t),
        None => Look::Flat(FLAT_DN),
    };
    Some((
        Plan {
            hinv,
            look,
            object: Some(index),
        },
        poly,
    ))
}

/// Bounds of the projection of the box's part in front of the near plane.
fn projected_box(view: &View, b: &BoxObject) -> ProjectedBox {
    let mut bounds = ProjectedBox {
        u_min: f64::INFINITY,
        v_min: f64::INFINITY,
        u_max: f64::NEG_INFINITY,
        v_max: f64::NEG_INFINITY,
    };
    let planes = Face::ALL
        .map(|f| b.face_plane(f))
        .into_iter()
        .chain(std::iter::once(b.bottom_plane()));
    for plane in planes {
        let poly = project_clipped(view, &plane.corners());
        for p in &poly.pts[..poly.n] {
            bounds.u_min = bounds.u_min.min(p[0]);
            bounds.v_min = bounds.v_min.min(p[1]);
            bounds.u_max = bounds.u_max.max(p[0]);
            bounds.v_max = bounds.v_max.max(p[1]);
        }
    }
    bounds
}

/// Radiance of the run of pixels `i0..i0 + out.len()` of row `j`, all on one face.
fn shade_run(plan: &Plan, j: usize, i0: usize, out: &mut [f32]) {
    match plan.look {
        Look::Flat(v) => out.fill(v),
        Look::Clamped(tex) => shade_textured::<false>(&plan.hinv, tex, [0.0; 2], j, i0, out),
        Look::Tiled(tex, period) => shade_textured::<true>(&plan.hinv, tex, period, j, i0, out),
    }
}

/// Pixels per block of [`shade_textured`]: its coordinate loop has a fixed trip count, which
/// the compiler turns into SIMD.
const BLOCK: usize = 16;

/// Perspective-correct mip-mapped texturing along a run. The level of detail is log2 of the
/// longer of the two pixel-step vectors in texture space, `∂(s,t)/∂u` and `∂(s,t)/∂v`, taken
/// from the homography's exact derivative at the pixel: `∂s/∂u = (h₀₀ − s·h₂₀)/W` and so on.
/// Coordinates and levels are computed a block at a time (vectorised), then the texels fetched.
#[inline(never)]
fn shade_textured<const WRAP: bool>(
    hinv: &Matrix3<f64>,
    tex: &Texture,
    period: [f32; 2],
    j: usize,
    i0: usize,
    out: &mut [f32],
) {
    let vc = j as f64 + 0.5;
    let h = |r: usize, c: usize| hinv[(r, c)] as f32;
    let (h00, h10, h20) = (h(0, 0), h(1, 0), h(2, 0));
    let (h01, h11, h21) = (h(0, 1), h(1, 1), h(2, 1));
    let row = |r: usize| (hinv[(r, 1)] * vc + hinv[(r, 2)]) as f32;
    let (rs, rt, rw) = (row(0), row(1), row(2));
    let inv_period = [1.0 / period[0], 1.0 / period[1]];
    let (mut s_block, mut t_block) = ([0.0f32; BLOCK], [0.0f32; BLOCK]);
    let mut level_block = [0i32; BLOCK];
    let top = tex.top_level();
    let (mut tap_a, mut tap_b) = ([Tap::default(); BLOCK], [Tap::default(); BLOCK]);
    let mut blend_block = [0.0f32; BLOCK];
    for (b, chunk) in out.chunks_mut(BLOCK).enumerate() {
        let u0 = (i0 + b * BLOCK) as f32 + 0.5;
        // Past the run's end the values are computed and ignored: a fixed count vectorises.
        for k in 0..BLOCK {
            let u = u0 + k as f32;
            let r = 1.0 / (h20 * u + rw);
            let s = (h00 * u + rs) * r;
            let t = (h10 * u + rt) * r;
            let (su, tu) = ((h00 - s * h20) * r, (h10 - t * h20) * r);
            let (sv, tv) = ((h01 - s * h21) * r, (h11 - t * h21) * r);
            let (along_u, along_v) = (su * su + tu * tu, sv * sv + tv * tv);
            let rho2 = if along_u > along_v { along_u } else { along_v };
            let (level, blend) = level_and_blend(0.5 * log2_approx(rho2), top);
            level_block[k] = level;
            blend_block[k] = blend;
            if WRAP {
                s_block[k] = wrap_coordinate(s, period[0], inv_period[0]);
                t_block[k] = wrap_coordinate(t, period[1], inv_period[1]);
            } else {
                s_block[k] = s;
                t_block[k] = t;
            }
        }
        // Footprints first, texels second: the second loop's loads depend on nothing but the
        // first loop's indices, so many of them are in flight at once (on a large ground
        // texture they miss the L1 cache).
        for k in 0..chunk.len() {
            let level = level_block[k] as usize;
            let a = tex.tap::<WRAP>(level, s_block[k], t_block[k]);
            tap_a[k] = a;
            tap_b[k] = if blend_block[k] > 0.0 {
                tex.tap::<WRAP>(level + 1, s_block[k], t_block[k])
            } else {
                a
            };
        }
        for (k, o) in chunk.iter_mut().enumerate() {
            let a = tex.fetch(tap_a[k]);
            *o = if blend_block[k] > 0.0 {
                a + (tex.fetch(tap_b[k]) - a) * blend_block[k]
            } else {
                a
            };
        }
    }
}

/// Round to the nearest integer (ties to even) and saturate to 0–255; NaN gives 0. The
/// float-add rounding vectorises where a saturating `as` does not.
#[inline(always)]
fn quantise(x: f32) -> u8 {
    (x.clamp(0.0, 255.0) + 12_582_912.0).to_bits() as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantise_rounds_and_saturates() {
        let cases = [
            (-3.0, 0),
            (0.0, 0),
            (0.49, 0),
            (0.51, 1),
            (127.4, 127),
            (254.6, 255),
            (300.0, 255),
            (f32::NAN, 0),
        ];
        for (x, want) in cases {
            assert_eq!(quantise(x), want, "{x}");
        }
    }
}

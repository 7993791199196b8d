//! The renderer against geometry computed here from the documented conventions, not from its
//! own code path: homographies from four projected corners, visible areas from pixel-centre
//! counts of projected rectangles.

use std::path::PathBuf;

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};
use sightline_render::{
    BoxObject, CameraPose, Face, Frame, GrayImage, Intrinsics, RenderError, Scene, SensorParams,
    Texture, render,
};

// ---------------------------------------------------------------------------------------------
// Helpers

/// A flat gray ground at z = 0, a sky of 200 DN, no boxes.
fn bare_scene() -> Scene {
    Scene {
        ground_z_m: 0.0,
        ground_texture: None,
        ground_m_per_texel: 0.05,
        sky_dn: 200.0,
        boxes: Vec::new(),
    }
}

fn ideal() -> SensorParams {
    SensorParams::ideal()
}

fn frame(scene: &Scene, pose: &CameraPose, seed: u64) -> Frame {
    render(scene, &Intrinsics::default(), pose, &ideal(), seed).expect("frame")
}

/// The documented projection: `u = cx − fx·q.y/q.x`, `v = cy − fy·q.z/q.x`.
fn project(intr: &Intrinsics, pose: &CameraPose, p_world: Vector3<f64>) -> [f64; 2] {
    let q = pose.r_cam_world * (p_world - pose.t_world_cam);
    assert!(q.x > 0.0, "point behind the camera");
    [
        intr.cx_px - intr.fx_px * q.y / q.x,
        intr.cy_px - intr.fy_px * q.z / q.x,
    ]
}

/// The homography taking `src[k]` to `dst[k]` (direct linear transform, h₂₂ = 1).
fn homography(src: [[f64; 2]; 4], dst: [[f64; 2]; 4]) -> Matrix3<f64> {
    let mut a = SMatrix::<f64, 8, 8>::zeros();
    let mut b = SVector::<f64, 8>::zeros();
    for k in 0..4 {
        let ([x, y], [u, v]) = (src[k], dst[k]);
        let r = 2 * k;
        a.row_mut(r)
            .copy_from_slice(&[x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y]);
        a.row_mut(r + 1)
            .copy_from_slice(&[0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y]);
        b[r] = u;
        b[r + 1] = v;
    }
    let h = a.lu().solve(&b).expect("corners in general position");
    Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0)
}

fn apply(h: &Matrix3<f64>, x: f64, y: f64) -> [f64; 2] {
    let p = h * Vector3::new(x, y, 1.0);
    [p.x / p.z, p.y / p.z]
}

/// Bilinear value of an image at continuous coordinates (pixel centres at +0.5).
fn sample(img: &GrayImage, u: f64, v: f64) -> f64 {
    let (x, y) = (u - 0.5, v - 0.5);
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let at = |i: f64, j: f64| f64::from(img.get(i as u32, j as u32).expect("inside the image"));
    let top = at(x0, y0) * (1.0 - fx) + at(x0 + 1.0, y0) * fx;
    let bottom = at(x0, y0 + 1.0) * (1.0 - fx) + at(x0 + 1.0, y0 + 1.0) * fx;
    top * (1.0 - fy) + bottom * fy
}

/// Number of pixel centres `i + 0.5` in `[lo, hi)`.
fn centres(lo: f64, hi: f64) -> i64 {
    ((hi - 0.5).ceil() - (lo - 0.5).ceil()).max(0.0) as i64
}

fn temp_path(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("sightline-render-tests-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir.join(name)
}

fn mean_std(values: &[u8]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
    let var = values
        .iter()
        .map(|&v| (f64::from(v) - mean).powi(2))
        .sum::<f64>()
        / n;
    (mean, var.sqrt())
}

/// Normalised cross-correlation of two equal-size images.
fn ncc(a: &[u8], b: &[u8]) -> f64 {
    let (ma, sa) = mean_std(a);
    let (mb, sb) = mean_std(b);
    let cov = a
        .iter()
        .zip(b)
        .map(|(&x, &y)| (f64::from(x) - ma) * (f64::from(y) - mb))
        .sum::<f64>()
        / a.len() as f64;
    cov / (sa * sb)
}

// ---------------------------------------------------------------------------------------------
// (a) Perspective-correct texturing: the rendered face, warped back into texture space by the
// homography the camera model predicts, is the texture.

/// Mean absolute difference between the texture and the frame sampled at `h·(texel centre)`,
/// over the texels at least `border` from the edge.
fn warp_back_error(frame: &GrayImage, texture: &GrayImage, h: &Matrix3<f64>, border: u32) -> f64 {
    let mut sum = 0.0;
    let mut n = 0;
    for y in border..texture.height - border {
        for x in border..texture.width - border {
            let [u, v] = apply(h, f64::from(x) + 0.5, f64::from(y) + 0.5);
            let rendered = sample(frame, u, v);
            sum += (rendered - f64::from(texture.get(x, y).unwrap())).abs();
            n += 1;
        }
    }
    sum / f64::from(n)
}

fn check_face_warp(pose: CameraPose) -> (f64, f64) {
    let texture = Texture::procedural(3, 1, 64).unwrap();
    let mut b = BoxObject::untextured(1, Vector3::zeros(), [8.0, 8.0, 8.0], 0.0);
    b.faces[Face::PosX as usize] = Some(texture.clone());
    let scene = Scene {
        boxes: vec![b],
        ..bare_scene()
    };
    let intr = Intrinsics::default();
    let img = frame(&scene, &pose, 0).image;
    // Documented convention: seen from outside, texture s runs right and t down, texel (0, 0)
    // at the top-left corner. From +x, right is +y.
    let (w, t) = (
        f64::from(texture.width_px()),
        f64::from(texture.height_px()),
    );
    let corners_world = [
        Vector3::new(4.0, -4.0, 8.0),
        Vector3::new(4.0, 4.0, 8.0),
        Vector3::new(4.0, 4.0, 0.0),
        Vector3::new(4.0, -4.0, 0.0),
    ];
    let corners_px = corners_world.map(|p| project(&intr, &pose, p));
    let h = homography([[0.0, 0.0], [w, 0.0], [w, t], [0.0, t]], corners_px);
    let base = texture.base_image();
    let error = warp_back_error(&img, &base, &h, 3);
    // The same comparison one texel off: what a wrong mapping would score.
    let shifted = h * Matrix3::new(1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0);
    let control = warp_back_error(&img, &base, &shifted, 3);
    (error, control)
}

#[test]
fn frontal_face_warped_back_is_the_texture() {
    let pose = CameraPose::look_at(Vector3::new(12.3, 0.1, 4.2), Vector3::new(4.0, 0.1, 4.2));
    let (error, control) = check_face_warp(pose);
    assert!(
        error < 3.0,
        "mean abs error {error:.2} DN (one texel off: {control:.2})"
    );
    assert!(control > 3.0 * error, "{error:.2} vs {control:.2}");
}

#[test]
fn face_at_40_degrees_warped_back_is_the_texture() {
    let centre = Vector3::new(4.0, 0.0, 4.0);
    let a = 40f64.to_radians();
    let eye = centre + Vector3::new(a.cos(), a.sin(), 0.0) * 9.0;
    let (error, control) = check_face_warp(CameraPose::look_at(eye, centre));
    assert!(
        error < 3.0,
        "mean abs error {error:.2} DN (one texel off: {control:.2})"
    );
    assert!(control > 3.0 * error, "{error:.2} vs {control:.2}");
}

#[test]
fn distant_fine_checker_is_filtered_not_aliased() {
    // One-texel checker: unfiltered point samples at ~8 texels a pixel would give 0 or 255
    // at random; the mip pyramid gives its mean.
    let checker = GrayImage {
        width: 256,
        height: 256,
        data: (0..256 * 256)
            .map(|i| if (i % 256 + i / 256) % 2 == 0 { 0 } else { 255 })
            .collect(),
    };
    let mut b = BoxObject::untextured(1, Vector3::zeros(), [8.0, 8.0, 8.0], 0.0);
    b.faces[Face::PosX as usize] = Some(Texture::from_image(checker).unwrap());
    let scene = Scene {
        boxes: vec![b],
        ..bare_scene()
    };
    // 8 m = 256 texels over ~32 px: 8 texels a pixel.
    let pose = CameraPose::look_at(Vector3::new(84.0, 0.0, 4.0), Vector3::new(4.0, 0.0, 4.0));
    let f = frame(&scene, &pose, 0);
    let pb = f.objects[0].pixel_box.unwrap();
    let inner: Vec<u8> = (pb.v_min + 3..=pb.v_max - 3)
        .flat_map(|v| (pb.u_min + 3..=pb.u_max - 3).map(move |u| (u, v)))
        .map(|(u, v)| f.image.get(u, v).unwrap())
        .collect();
    let (mean, std) = mean_std(&inner);
    assert!(
        (mean - 127.5).abs() < 4.0 && std < 4.0,
        "mean {mean:.1}, std {std:.1}"
    );
}

#[test]
fn ground_seen_from_above_is_its_texture_tiled() {
    // Texel (s, t) of the ground lies at world (s·m, −t·m) modulo the tile: s east, t south.
    let texture = Texture::procedural(8, 2, 64).unwrap();
    let base = texture.base_image();
    let m = 0.1;
    let scene = Scene {
        ground_texture: Some(texture),
        ground_m_per_texel: m,
        ..bare_scene()
    };
    let eye = Vector3::new(1.3, 2.7, 10.0);
    let pose = CameraPose::look_at(eye, Vector3::new(1.3, 2.7, 0.0));
    let intr = Intrinsics::default();
    let img = frame(&scene, &pose, 0).image;
    let texel = |s: f64, t: f64| {
        // Bilinear on the tiled texture.
        let (x, y) = (s - 0.5, t - 0.5);
        let (x0, y0) = (x.floor(), y.floor());
        let at = |i: f64, j: f64| {
            let (i, j) = (i.rem_euclid(64.0) as u32, j.rem_euclid(64.0) as u32);
            f64::from(base.get(i, j).unwrap())
        };
        let (fx, fy) = (x - x0, y - y0);
        let top = at(x0, y0) * (1.0 - fx) + at(x0 + 1.0, y0) * fx;
        let bottom = at(x0, y0 + 1.0) * (1.0 - fx) + at(x0 + 1.0, y0 + 1.0) * fx;
        top * (1.0 - fy) + bottom * fy
    };
    let (mut sum, mut n) = (0.0, 0);
    for v in (20..460).step_by(7) {
        for u in (20..620).step_by(7) {
            let (uc, vc) = (f64::from(u) + 0.5, f64::from(v) + 0.5);
            let ray_cam = Vector3::new(
                1.0,
                (intr.cx_px - uc) / intr.fx_px,
                (intr.cy_px - vc) / intr.fy_px,
            );
            let ray = pose.r_cam_world.transpose() * ray_cam;
            let p = eye + ray * (-eye.z / ray.z);
            let want = texel(p.x / m, -p.y / m);
            sum += (f64::from(img.get(u, v).unwrap()) - want).abs();
            n += 1;
        }
    }
    let error = sum / f64::from(n);
    assert!(error < 1.5, "mean abs error {error:.2} DN over {n} pixels");
}

// ---------------------------------------------------------------------------------------------
// (b) Occlusion and what is listed.

/// A camera at (0, 0, 5) looking along +x; 90° across 640 px, so fx = fy = 320.
fn forward_pose() -> CameraPose {
    CameraPose::from_yaw_tilt(Vector3::new(0.0, 0.0, 5.0), 0.0, 0.0)
}

/// Pixel centres inside the image rectangle a frontal face at distance `x` covers.
fn face_rect(x: f64, y: [f64; 2], z: [f64; 2]) -> [f64; 4] {
    let u = |y: f64| 320.0 - 320.0 * y / x;
    let v = |z: f64| 240.0 - 320.0 * (z - 5.0) / x;
    [u(y[1]), v(z[1]), u(y[0]), v(z[0])]
}

fn rect_px(r: [f64; 4]) -> i64 {
    centres(r[0].max(0.0), r[2].min(640.0)) * centres(r[1].max(0.0), r[3].min(480.0))
}

#[test]
fn a_box_behind_another_is_hidden_by_the_expected_amount() {
    // Near: front face at x = 19, |y| ≤ 2, z ∈ [0, 10]. Far: front face at x = 39, |y| ≤ 8,
    // z ∈ [0, 10]. The camera's y and z lie inside both boxes' extents, so only the front faces
    // face it. The near face spans more rows than the far one, so it hides a full-height band.
    let near = BoxObject::untextured(1, Vector3::new(20.0, 0.0, 0.0), [2.0, 4.0, 10.0], 0.0);
    let far = BoxObject::untextured(2, Vector3::new(40.0, 0.0, 0.0), [2.0, 16.0, 10.0], 0.0);
    let hidden = BoxObject::untextured(3, Vector3::new(40.0, 0.0, 0.0), [2.0, 2.0, 4.0], 0.0);
    let pose = forward_pose();

    let far_alone = frame(
        &Scene {
            boxes: vec![far.clone()],
            ..bare_scene()
        },
        &pose,
        0,
    );
    let far_rect = face_rect(39.0, [-8.0, 8.0], [0.0, 10.0]);
    let near_rect = face_rect(19.0, [-2.0, 2.0], [0.0, 10.0]);
    assert_eq!(
        i64::from(far_alone.objects[0].visible_px),
        rect_px(far_rect)
    );

    let both = frame(
        &Scene {
            boxes: vec![near, far],
            ..bare_scene()
        },
        &pose,
        0,
    );
    let band = centres(near_rect[0], near_rect[2]) * centres(far_rect[1], far_rect[3]);
    let expected = rect_px(far_rect) - band;
    let far_seen = both.objects.iter().find(|o| o.id == 2).unwrap();
    assert_eq!(i64::from(far_seen.visible_px), expected, "{far_seen:?}");
    assert_eq!(i64::from(far_seen.footprint_px), rect_px(far_rect));
    let near_seen = both.objects.iter().find(|o| o.id == 1).unwrap();
    assert_eq!(i64::from(near_seen.visible_px), rect_px(near_rect));

    // A small box wholly behind the near one: listed (it is in view) but nothing visible.
    let near = BoxObject::untextured(1, Vector3::new(20.0, 0.0, 0.0), [2.0, 4.0, 10.0], 0.0);
    let f = frame(
        &Scene {
            boxes: vec![near, hidden],
            ..bare_scene()
        },
        &pose,
        0,
    );
    let h = f.objects.iter().find(|o| o.id == 3).unwrap();
    assert_eq!((h.visible_px, h.pixel_box), (0, None));
    assert!(h.footprint_px > 0);
}

#[test]
fn boxes_behind_the_camera_or_outside_the_view_are_not_listed() {
    let behind = BoxObject::untextured(1, Vector3::new(-20.0, 0.0, 0.0), [4.0, 4.0, 10.0], 0.0);
    let beside = BoxObject::untextured(2, Vector3::new(0.0, 50.0, 0.0), [4.0, 4.0, 10.0], 0.0);
    let ahead = BoxObject::untextured(3, Vector3::new(30.0, 0.0, 0.0), [4.0, 4.0, 10.0], 0.0);
    let scene = Scene {
        boxes: vec![ahead, behind, beside],
        ..bare_scene()
    };
    let f = frame(&scene, &forward_pose(), 0);
    let ids: Vec<u32> = f.objects.iter().map(|o| o.id).collect();
    assert_eq!(ids, vec![3]);
}

#[test]
fn a_face_seen_edge_on_carries_nothing() {
    // The camera lies in the plane of the +y face; only that face is white.
    let white = Texture::from_image(GrayImage::filled(16, 16, 255)).unwrap();
    let mut b = BoxObject::untextured(1, Vector3::zeros(), [8.0, 8.0, 8.0], 0.0);
    b.faces[Face::PosY as usize] = Some(white);
    let scene = Scene {
        boxes: vec![b],
        ..bare_scene()
    };
    let pose = CameraPose::look_at(Vector3::new(20.0, 4.0, 4.0), Vector3::new(0.0, 4.0, 4.0));
    let f = frame(&scene, &pose, 0);
    assert!(f.objects[0].visible_px > 1000);
    assert!(!f.image.data.contains(&255));
    // A little to the side, the face shows.
    let pose = CameraPose::look_at(Vector3::new(20.0, 6.0, 4.0), Vector3::new(0.0, 4.0, 4.0));
    assert!(frame(&scene, &pose, 0).image.data.contains(&255));
}

#[test]
fn sky_is_flat_above_the_horizon_and_ground_below() {
    let scene = Scene::new(5, 0.0).unwrap();
    let f = frame(&scene, &forward_pose(), 0);
    // Level camera: the horizon is the middle row; the top row is sky, the bottom ground.
    assert!(f.image.data[..640 * 200].iter().all(|&v| v == 215));
    let bottom = &f.image.data[640 * 400..];
    assert!(mean_std(bottom).1 > 5.0, "the ground is textured");
    assert!(f.objects.is_empty());
}

// ---------------------------------------------------------------------------------------------
// (c) Bounds.

#[test]
fn pixel_box_of_a_fully_visible_box_is_its_projected_corners_bounds() {
    let mut scene = Scene::new(11, 0.0).unwrap();
    let b = BoxObject::landmark(
        11,
        4,
        Vector3::new(0.0, 0.0, 0.0),
        [6.0, 8.0, 10.0],
        0.3,
        128,
    )
    .unwrap();
    let corners = b.corners_world();
    scene.boxes.push(b);
    let intr = Intrinsics::default();
    let pose = CameraPose::look_at(
        Vector3::new(-30.0, -20.0, 25.0),
        Vector3::new(0.0, 0.0, 5.0),
    );
    let f = render(&scene, &intr, &pose, &SensorParams::default(), 3).unwrap();
    let o = f.objects[0];
    let px = corners.map(|c| project(&intr, &pose, c));
    let (umin, umax) = px
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p[0]), b.max(p[0])));
    let (vmin, vmax) = px
        .iter()
        .fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p[1]), b.max(p[1])));
    assert!(
        umin > 0.0 && vmin > 0.0 && umax < 640.0 && vmax < 480.0,
        "fully in the image"
    );
    let pb = o.pixel_box.unwrap();
    for (got, want) in [
        (f64::from(pb.u_min), umin),
        (f64::from(pb.v_min), vmin),
        (f64::from(pb.u_max) + 1.0, umax),
        (f64::from(pb.v_max) + 1.0, vmax),
    ] {
        assert!(
            (got - want).abs() <= 1.0,
            "pixel box {pb:?} vs corners [{umin}, {vmin}, {umax}, {vmax}]"
        );
    }
    let p = o.projected_box;
    for (got, want) in [
        (p.u_min, umin),
        (p.v_min, vmin),
        (p.u_max, umax),
        (p.v_max, vmax),
    ] {
        assert!((got - want).abs() < 1e-9);
    }
    assert_eq!(o.visible_px, o.footprint_px, "nothing occludes it");
}

// ---------------------------------------------------------------------------------------------
// (d) Determinism and the sensor.

fn landmark_scene() -> Scene {
    let mut scene = Scene::new(21, 0.0).unwrap();
    for k in 0..3 {
        let base = Vector3::new(30.0 + 15.0 * f64::from(k), -10.0 + 10.0 * f64::from(k), 0.0);
        scene.boxes.push(
            BoxObject::landmark(21, k, base, [8.0, 8.0, 10.0], 0.4 * f64::from(k), 128).unwrap(),
        );
    }
    scene
}

#[test]
fn the_same_seed_gives_the_same_bytes_and_another_seed_other_noise() {
    let scene = landmark_scene();
    let pose = CameraPose::from_yaw_tilt(Vector3::new(0.0, 0.0, 12.0), 0.0, 0.2);
    let intr = Intrinsics::default();
    let sensor = SensorParams::default();
    let a = render(&scene, &intr, &pose, &sensor, 7).unwrap();
    let b = render(&scene, &intr, &pose, &sensor, 7).unwrap();
    assert_eq!(a, b);
    let c = render(&scene, &intr, &pose, &sensor, 8).unwrap();
    let differ = a
        .image
        .data
        .iter()
        .zip(&c.image.data)
        .filter(|(x, y)| x != y)
        .count();
    assert!(differ > a.image.data.len() / 2, "{differ} pixels differ");
    assert_eq!(a.objects, c.objects, "geometry does not depend on the seed");
    // Without noise or exposure change the seed does not matter.
    let (i7, i8) = (
        render(&scene, &intr, &pose, &ideal(), 7).unwrap(),
        render(&scene, &intr, &pose, &ideal(), 8).unwrap(),
    );
    assert_eq!(i7.image, i8.image);
}

#[test]
fn noise_has_the_configured_sigma_and_exposure_stays_in_its_bounds() {
    let mut scene = bare_scene();
    scene.sky_dn = 100.0;
    let up = CameraPose::from_yaw_tilt(Vector3::new(0.0, 0.0, 5.0), 0.0, -1.2);
    let sensor = SensorParams {
        noise_sigma_dn: 6.0,
        gain_jitter: 0.1,
        offset_jitter_dn: 5.0,
    };
    let mut gains = Vec::new();
    for seed in 0..6 {
        let f = render(&scene, &Intrinsics::default(), &up, &sensor, seed).unwrap();
        let (mean, std) = mean_std(&f.image.data);
        let expected = 100.0 * f.gain + f.offset_dn;
        assert!((mean - expected).abs() < 0.1, "mean {mean} vs {expected}");
        assert!((std - 6.0).abs() < 0.1, "std {std}");
        assert!((0.9..=1.1).contains(&f.gain) && f.offset_dn.abs() <= 5.0);
        gains.push(f.gain);
    }
    gains.dedup();
    assert_eq!(gains.len(), 6, "each seed its own exposure");
}

// ---------------------------------------------------------------------------------------------
// (e) Textures.

#[test]
fn instance_seeds_give_distinct_textures_of_alike_statistics() {
    let family = 1234;
    let textures: Vec<GrayImage> = (0..6)
        .map(|i| Texture::procedural(family, i, 256).unwrap().base_image())
        .collect();
    let stats: Vec<(f64, f64)> = textures.iter().map(|t| mean_std(&t.data)).collect();
    for i in 0..textures.len() {
        for j in i + 1..textures.len() {
            assert_ne!(textures[i], textures[j]);
            let r = ncc(&textures[i].data, &textures[j].data);
            assert!(r.abs() < 0.3, "instances {i} and {j} correlate: {r:.2}");
        }
        // Rich in structure, and of the family's look.
        let (mean, std) = stats[i];
        assert!(std > 20.0, "instance {i}: std {std:.1}");
        assert!(
            (mean - stats[0].0).abs() < 25.0 && (std / stats[0].1 - 1.0).abs() < 0.4,
            "{stats:?}"
        );
    }
    // The same seeds, the same texture.
    assert_eq!(
        Texture::procedural(family, 3, 256).unwrap().base_image(),
        textures[3]
    );
}

#[test]
fn landmark_faces_are_all_distinct_within_and_across_landmarks() {
    let faces: Vec<GrayImage> = (0..3)
        .flat_map(|id| {
            let b = BoxObject::landmark(9, id, Vector3::zeros(), [4.0, 4.0, 4.0], 0.0, 64).unwrap();
            b.faces
                .into_iter()
                .map(|f| f.expect("textured").base_image())
        })
        .collect();
    assert_eq!(faces.len(), 15);
    for i in 0..faces.len() {
        for j in i + 1..faces.len() {
            assert_ne!(faces[i], faces[j], "faces {i} and {j}");
        }
    }
}

// ---------------------------------------------------------------------------------------------
// (f) PNG input and output, and every bad-input error.

#[test]
fn png_round_trip_and_colour_files_become_gray() {
    let img = Texture::procedural(1, 2, 64).unwrap().base_image();
    let path = temp_path("round-trip.png");
    img.save_png(&path).unwrap();
    assert_eq!(GrayImage::load_png(&path).unwrap(), img);
    assert_eq!(Texture::from_png(&path).unwrap().base_image(), img);

    // RGB and RGBA files load as their luma.
    let rgb = image::RgbImage::from_fn(8, 4, |x, y| {
        image::Rgb([(x * 30) as u8, (y * 60) as u8, 90])
    });
    let rgb_path = temp_path("rgb.png");
    rgb.save(&rgb_path).unwrap();
    let gray = GrayImage::load_png(&rgb_path).unwrap();
    assert_eq!((gray.width, gray.height), (8, 4));
    let luma = image::DynamicImage::ImageRgb8(rgb.clone()).into_luma8();
    assert_eq!(gray.data, luma.into_raw());
    let rgba = image::RgbaImage::from_fn(8, 4, |x, _| image::Rgba([(x * 30) as u8, 0, 0, 128]));
    let rgba_path = temp_path("rgba.png");
    rgba.save(&rgba_path).unwrap();
    assert_eq!(Texture::from_png(&rgba_path).unwrap().width_px(), 8);
}

fn expect_path_in(err: RenderError, path: &std::path::Path) -> String {
    let text = err.to_string();
    assert!(text.contains(&path.display().to_string()), "{text}");
    text
}

#[test]
fn bad_png_files_are_typed_errors_naming_the_path() {
    let missing = temp_path("does-not-exist.png");
    let e = Texture::from_png(&missing).unwrap_err();
    assert!(matches!(e, RenderError::Io { .. }), "{e:?}");
    expect_path_in(e, &missing);

    let text_file = temp_path("not-a.png");
    std::fs::write(&text_file, b"these bytes are not a PNG file at all").unwrap();
    let e = Texture::from_png(&text_file).unwrap_err();
    assert!(matches!(e, RenderError::NotPng { .. }), "{e:?}");
    expect_path_in(e, &text_file);

    let tiny = temp_path("tiny.png");
    std::fs::write(&tiny, b"\x89PN").unwrap();
    assert!(matches!(
        GrayImage::load_png(&tiny),
        Err(RenderError::NotPng { .. })
    ));

    let deep = temp_path("sixteen-bit.png");
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_fn(4, 4, |x, _| {
        image::Luma([x as u16 * 4000])
    })
    .save(&deep)
    .unwrap();
    let e = Texture::from_png(&deep).unwrap_err();
    assert!(matches!(e, RenderError::UnsupportedPng { .. }), "{e:?}");
    assert!(expect_path_in(e, &deep).contains("L16"));

    // A real PNG cut short.
    let good = temp_path("good.png");
    GrayImage::filled(64, 64, 9).save_png(&good).unwrap();
    let bytes = std::fs::read(&good).unwrap();
    let cut = temp_path("truncated.png");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = Texture::from_png(&cut).unwrap_err();
    assert!(matches!(e, RenderError::CorruptPng { .. }), "{e:?}");
    expect_path_in(e, &cut);

    // A directory is not readable as a file.
    let dir = std::env::temp_dir();
    assert!(matches!(
        GrayImage::load_png(&dir),
        Err(RenderError::Io { .. })
    ));
}

fn invalid_field(err: RenderError) -> (String, f64) {
    match err {
        RenderError::Invalid { field, value, .. } => (field, value),
        other => panic!("expected Invalid, got {other:?}"),
    }
}

#[test]
fn bad_box_sizes_name_the_field_and_value() {
    for (size, index, value) in [
        ([0.0, 2.0, 2.0], 0, 0.0),
        ([2.0, -3.0, 2.0], 1, -3.0),
        ([2.0, 2.0, f64::INFINITY], 2, f64::INFINITY),
    ] {
        let b = BoxObject::untextured(7, Vector3::zeros(), size, 0.0);
        let (field, got) = invalid_field(b.validate().unwrap_err());
        assert_eq!(field, format!("box 7: size_m[{index}]"));
        assert_eq!(got, value);
        let e = BoxObject::landmark(1, 7, Vector3::zeros(), size, 0.0, 32).unwrap_err();
        assert!(e.to_string().contains("size_m"), "{e}");
        // A scene holding it refuses to render.
        let scene = Scene {
            boxes: vec![b],
            ..bare_scene()
        };
        assert!(render(&scene, &Intrinsics::default(), &forward_pose(), &ideal(), 0).is_err());
    }
    let nan = BoxObject::untextured(2, Vector3::new(f64::NAN, 0.0, 0.0), [1.0; 3], 0.0);
    assert_eq!(
        invalid_field(nan.validate().unwrap_err()).0,
        "box 2: base_centre_world[0]"
    );
    let twins = Scene {
        boxes: vec![
            BoxObject::untextured(5, Vector3::zeros(), [1.0; 3], 0.0),
            BoxObject::untextured(5, Vector3::new(9.0, 0.0, 0.0), [1.0; 3], 0.0),
        ],
        ..bare_scene()
    };
    assert!(matches!(
        twins.validate(),
        Err(RenderError::DuplicateId { id: 5 })
    ));
}

#[test]
fn bad_intrinsics_name_the_field_and_value() {
    let good = Intrinsics::default();
    assert!((good.fx_px - 320.0).abs() < 1e-9 && good.fx_px == good.fy_px);
    assert_eq!((good.cx_px, good.cy_px), (320.0, 240.0));
    good.validate().unwrap();
    let cases = [
        (
            Intrinsics {
                cx_px: 700.0,
                ..good
            },
            "intrinsics.cx_px",
            700.0,
        ),
        (
            Intrinsics {
                cy_px: -1.0,
                ..good
            },
            "intrinsics.cy_px",
            -1.0,
        ),
        (Intrinsics { fx_px: 0.0, ..good }, "intrinsics.fx_px", 0.0),
        (
            Intrinsics {
                fy_px: -5.0,
                ..good
            },
            "intrinsics.fy_px",
            -5.0,
        ),
        (
            Intrinsics {
                width_px: 0,
                ..good
            },
            "intrinsics.width_px",
            0.0,
        ),
        (
            Intrinsics {
                height_px: 0,
                ..good
            },
            "intrinsics.height_px",
            0.0,
        ),
    ];
    for (intr, name, value) in cases {
        let e = intr.validate().unwrap_err();
        assert!(e.to_string().contains(name), "{e}");
        assert_eq!(invalid_field(e), (name.to_string(), value));
        assert!(render(&bare_scene(), &intr, &forward_pose(), &ideal(), 0).is_err());
    }
    // A field of view of 180° or more has no focal length.
    assert!(
        Intrinsics::from_fov(std::f64::consts::PI, 640, 480)
            .validate()
            .is_err()
    );
}

#[test]
fn other_bad_parameters_are_refused() {
    let noisy = SensorParams {
        noise_sigma_dn: -1.0,
        ..SensorParams::default()
    };
    assert_eq!(
        invalid_field(noisy.validate().unwrap_err()).0,
        "sensor.noise_sigma_dn"
    );
    let sheared = CameraPose {
        r_cam_world: Matrix3::new(1.0, 0.5, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        t_world_cam: Vector3::zeros(),
    };
    assert!(sheared.validate().is_err());
    let mirrored = CameraPose {
        r_cam_world: Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, 1.0)),
        t_world_cam: Vector3::zeros(),
    };
    assert!(mirrored.validate().is_err());
    assert!(Texture::procedural(1, 1, 0).is_err());
    assert!(
        Texture::from_image(GrayImage {
            width: 4,
            height: 4,
            data: vec![0; 3]
        })
        .is_err()
    );
    let mut scene = bare_scene();
    scene.ground_m_per_texel = 0.0;
    assert_eq!(
        invalid_field(scene.validate().unwrap_err()).0,
        "scene.ground_m_per_texel"
    );
}

//! Behaviour of the matcher on synthetic planar landmarks: re-identification over viewpoint
//! change, wrong landmarks, several faces, determinism, the view store and every error path.

mod common;

use common::{
    BACKGROUND, Frame, HEIGHT, WIDTH, apply, reference_frame, rotated_view, rotated_view_about,
    texture, texture_with_density, view_change_homography, warp_box,
};
use nalgebra::{Matrix3, Vector3};
use opencv::core::{self, KeyPoint, Mat, Vector};
use opencv::features2d::SIFT;
use opencv::prelude::*;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use sightline_vision::{
    DESCRIPTOR_LEN, Features, ImageView, Matcher, MatcherParams, PixelBox, Shot, TrackId,
    ViewStore, VisionError, angle_between, viewpoint_sweep,
};

const SIDE: u32 = 200;
const SEEDS: u64 = 10;

fn matcher() -> Matcher {
    Matcher::new(MatcherParams::default()).expect("default params are valid")
}

/// A store holding one view of `track` along the reference camera's axis.
fn store_with(matcher: &mut Matcher, track: u32, frame: &Frame, region: PixelBox) -> ViewStore {
    let mut store = ViewStore::new(matcher.params());
    let features = matcher.extract(frame.view(), region).expect("extract");
    store
        .insert(TrackId(track), [0.0, 0.0, 1.0], features)
        .expect("insert");
    store
}

/// Re-identification of `tex` seen after `angle_deg` about `axis`, against its reference.
fn reidentify(tex: &[u8], axis: Vector3<f64>, angle_deg: f64) -> (bool, u32) {
    let mut m = matcher();
    let (f0, r0) = reference_frame(tex, SIDE);
    let store = store_with(&mut m, 1, &f0, r0);
    let (f1, r1) = rotated_view_about(tex, SIDE, axis, angle_deg);
    let q = m.extract(f1.view(), r1).expect("extract");
    let id = m.identify(&q, &store).expect("identify");
    (id.track_id() == Some(TrackId(1)), id.scores[0].inliers)
}

#[test]
fn the_test_geometry_is_a_rotation_about_the_plane_centre() {
    let identity = view_change_homography(Vector3::y(), 0.0);
    assert!((identity - Matrix3::identity()).abs().max() < 1e-12);
    let h = view_change_homography(Vector3::new(0.3, 1.0, 0.0), 35f64.to_radians());
    // The camera keeps looking at the plane's centre, which stays at the principal point.
    let (cu, cv) = (
        (f64::from(WIDTH) - 1.0) / 2.0,
        (f64::from(HEIGHT) - 1.0) / 2.0,
    );
    let (u, v) = apply(&h, cu, cv).expect("in front");
    assert!((u - cu).abs() < 1e-9 && (v - cv).abs() < 1e-9);
    // Seen at 60 degrees about the vertical axis, the plane is foreshortened to about cos 60.
    let r = reference_frame(&texture(0, SIDE), SIDE).1;
    let b = warp_box(
        &view_change_homography(Vector3::y(), 60f64.to_radians()),
        &r,
    );
    let ratio = (b.u_max - b.u_min) / (r.u_max - r.u_min);
    assert!((0.4..0.65).contains(&ratio), "width ratio {ratio}");
    // Turning the other way mirrors the picture: same width.
    let m = warp_box(
        &view_change_homography(Vector3::y(), -60f64.to_radians()),
        &r,
    );
    assert!(((m.u_max - m.u_min) - (b.u_max - b.u_min)).abs() < 1e-6);
    // At 90 degrees the second camera lies in the plane, which it sees edge-on: H is singular.
    let edge_on = view_change_homography(Vector3::y(), 90f64.to_radians());
    let k = common::intrinsics();
    assert!(edge_on.determinant().abs() < 1e-9 * (k * k).determinant().abs().cbrt());
}

#[test]
fn the_same_view_twice_is_reidentified_with_many_inliers() {
    let mut m = matcher();
    let (frame, region) = reference_frame(&texture(3, SIDE), SIDE);
    let store = store_with(&mut m, 7, &frame, region);
    let q = m.extract(frame.view(), region).expect("extract");
    let id = m.identify(&q, &store).expect("identify");
    let best = id.best.expect("re-identified");
    assert_eq!(best.track_id, TrackId(7));
    assert_eq!(best.view_index, 0);
    assert!(
        best.inliers >= 4 * m.params().min_inliers && best.inliers as usize * 2 >= q.len(),
        "{} inliers of {} keypoints",
        best.inliers,
        q.len()
    );
}

#[test]
fn twenty_degrees_of_viewpoint_change_is_reidentified_on_most_seeds() {
    let axes = [Vector3::y(), Vector3::x(), Vector3::new(0.3, 1.0, 0.0)];
    let results: Vec<(bool, u32)> = (0..SEEDS)
        .map(|seed| {
            let sign = if seed % 2 == 0 { 1.0 } else { -1.0 };
            reidentify(&texture(seed, SIDE), axes[seed as usize % 3], sign * 20.0)
        })
        .collect();
    let hits = results.iter().filter(|r| r.0).count();
    assert!(
        hits >= 8,
        "re-identified on {hits} of {SEEDS} seeds: {results:?}"
    );
}

#[test]
fn grazing_views_are_not_reidentified() {
    for angle in [80.0, 85.0] {
        let results: Vec<(bool, u32)> = (0..SEEDS)
            .map(|seed| reidentify(&texture(seed, SIDE), Vector3::y(), angle))
            .collect();
        assert!(
            results.iter().all(|r| !r.0),
            "{angle} degrees re-identified: {results:?}"
        );
    }
}

#[test]
fn a_different_landmark_of_the_same_family_is_not_reidentified() {
    let mut m = matcher();
    let threshold = m.params().min_inliers;
    for seed in 0..SEEDS {
        let (f0, r0) = reference_frame(&texture(seed, SIDE), SIDE);
        let store = store_with(&mut m, 1, &f0, r0);
        let (f1, r1) = rotated_view(&texture(seed + 100, SIDE), SIDE, 10.0);
        let q = m.extract(f1.view(), r1).expect("extract");
        let id = m.identify(&q, &store).expect("identify");
        assert_eq!(id.best, None, "seed {seed}: {id:?}");
        assert!(
            id.scores[0].inliers * 2 < threshold,
            "seed {seed}: {} inliers, threshold {threshold}",
            id.scores[0].inliers
        );
    }
}

#[test]
fn the_right_track_wins_among_several() {
    let mut m = matcher();
    let mut store = ViewStore::new(m.params());
    for track in 0..6u32 {
        let tex = texture_with_density(u64::from(track) + 20, SIDE, 2);
        for angle in [-15.0f64, 15.0] {
            let (f, r) = rotated_view(&tex, SIDE, angle);
            let features = m.extract(f.view(), r).expect("extract");
            let los = [angle.to_radians().sin(), 0.0, angle.to_radians().cos()];
            store.insert(TrackId(track), los, features).expect("insert");
        }
    }
    let tex = texture_with_density(24, SIDE, 2);
    let (f, r) = rotated_view_about(&tex, SIDE, Vector3::new(0.2, 1.0, 0.0), 30.0);
    let q = m.extract(f.view(), r).expect("extract");
    let id = m.identify(&q, &store).expect("identify");
    let best = id.best.expect("re-identified");
    assert_eq!(best.track_id, TrackId(4), "{id:?}");
    // Rotated +30 degrees, the query is nearest the view stored at +15 degrees (index 1).
    assert_eq!(best.view_index, 1, "{id:?}");
    assert_eq!(id.scores.len(), 6);
    assert!(id.runner_up_inliers * 2 < m.params().min_inliers, "{id:?}");
}

#[test]
fn a_box_corner_counts_both_faces() {
    // Two perpendicular faces seen diagonally, then after orbiting 15 degrees about the edge.
    let (faces, pivot) = common::box_corner(41, 42, 160);
    let (stored, region) = common::render_faces(&faces, &common::Camera::orbiting(pivot, 0.0));
    let moved = common::Camera::orbiting(pivot, 15f64.to_radians());
    let (query, query_region) = common::render_faces(&faces, &moved);
    let score = |max_faces: u32| {
        let mut m = Matcher::new(MatcherParams {
            max_faces,
            max_region_px: 256,
            max_keypoints: 256,
            ..MatcherParams::default()
        })
        .expect("params");
        let s = m.extract(stored.view(), region).expect("extract");
        let q = m.extract(query.view(), query_region).expect("extract");
        m.score_view(&q, &s).expect("score")
    };
    let (one, three) = (score(1), score(3));
    assert_eq!(one.faces.len(), 1);
    assert!(three.faces.len() >= 2, "{three:?}");
    let min_face = MatcherParams::default().min_face_inliers;
    assert!(three.faces[1] >= 2 * min_face, "{three:?}");
    assert!(
        three.inliers() >= one.inliers() + 2 * min_face,
        "{one:?} {three:?}"
    );
}

#[test]
fn two_runs_give_identical_features_and_decisions() {
    let run = || {
        let mut m = matcher();
        let mut store = ViewStore::new(m.params());
        for track in 0..3u32 {
            let (f, r) = reference_frame(&texture(u64::from(track), 250), 250);
            let features = m.extract(f.view(), r).expect("extract");
            store
                .insert(TrackId(track), [0.0, 0.0, 1.0], features)
                .expect("insert");
        }
        let (f, r) = rotated_view(&texture(1, 250), 250, 35.0);
        let q = m.extract(f.view(), r).expect("extract");
        let id = m.identify(&q, &store).expect("identify");
        (q, store, id)
    };
    let (a, b) = (run(), run());
    assert!(!a.0.is_empty());
    assert_eq!(a.0, b.0);
    assert_eq!(a.1, b.1);
    assert_eq!(a.2, b.2);
    assert_eq!(a.2.track_id(), Some(TrackId(1)));
}

#[test]
fn sift_float_descriptors_are_bytes_so_u8_storage_is_lossless() {
    core::set_num_threads(1).expect("threads");
    let (frame, _) = reference_frame(&texture_with_density(5, 250, 4), 250);
    let img = Mat::new_rows_cols_with_data(HEIGHT as i32, WIDTH as i32, &frame.data).expect("mat");
    let mut float_sift =
        SIFT::create_with_descriptor_type(0, 3, 0.04, 10.0, 1.6, core::CV_32F).expect("sift");
    let mut byte_sift =
        SIFT::create_with_descriptor_type(0, 3, 0.04, 10.0, 1.6, core::CV_8U).expect("sift");
    let mut keypoints = Vector::<KeyPoint>::new();
    let mut floats = Mat::default();
    float_sift
        .detect_and_compute(&img, &core::no_array(), &mut keypoints, &mut floats, false)
        .expect("float descriptors");
    assert!(keypoints.len() > 100, "{} keypoints", keypoints.len());
    let mut bytes = Mat::default();
    byte_sift
        .compute(&img, &mut keypoints, &mut bytes)
        .expect("byte descriptors");
    let floats: &[f32] = floats.data_typed().expect("f32 data");
    let bytes: &[u8] = bytes.data_typed().expect("u8 data");
    assert_eq!(floats.len(), keypoints.len() * DESCRIPTOR_LEN);
    assert_eq!(floats.len(), bytes.len());
    for (f, b) in floats.iter().zip(bytes) {
        assert!(f.fract() == 0.0 && (0.0..=255.0).contains(f), "element {f}");
        assert_eq!(*f, f32::from(*b));
    }
}

/// `tex` pasted with its top-left pixel at (`u0`, `v0`) on the background.
fn pasted(tex: &[u8], side: u32, u0: u32, v0: u32) -> (Frame, PixelBox) {
    let mut data = vec![BACKGROUND; (WIDTH * HEIGHT) as usize];
    for y in 0..side {
        let dst = ((v0 + y) * WIDTH + u0) as usize;
        data[dst..dst + side as usize]
            .copy_from_slice(&tex[(y * side) as usize..((y + 1) * side) as usize]);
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

#[test]
fn keypoints_are_in_full_image_pixels_inside_the_region() {
    // Shrunk (250 px > max_region_px) and not (100 px): a shift moves every keypoint by it.
    for side in [250u32, 100] {
        let tex = texture_with_density(9, side, 2);
        let mut m = matcher();
        let (fa, ra) = pasted(&tex, side, 40, 30);
        let (fb, rb) = pasted(&tex, side, 40 + 317, 30 + 171);
        let (a, b) = (
            m.extract(fa.view(), ra).expect("extract"),
            m.extract(fb.view(), rb).expect("extract"),
        );
        assert!(a.len() >= 50, "{} keypoints", a.len());
        assert!(a.descriptors() == b.descriptors(), "descriptors differ");
        for (pa, pb) in a.positions_px().iter().zip(b.positions_px()) {
            assert!(ra.contains(f64::from(pa[0]), f64::from(pa[1])), "{pa:?}");
            assert!((pb[0] - pa[0] - 317.0).abs() < 1e-3, "{pa:?} {pb:?}");
            assert!((pb[1] - pa[1] - 171.0).abs() < 1e-3, "{pa:?} {pb:?}");
        }
    }
}

#[test]
fn a_region_on_the_image_edge_is_clipped() {
    let mut m = matcher();
    let (frame, _) = pasted(&texture(2, 200), 200, 0, 100);
    let region = PixelBox {
        u_min: -120.0,
        v_min: 99.5,
        u_max: 199.5,
        v_max: 299.5,
    };
    let f = m.extract(frame.view(), region).expect("extract");
    assert!(f.len() > 30, "{} keypoints", f.len());
    assert!(f.positions_px().iter().all(|p| p[0] >= 0.0));
}

#[test]
fn viewpoint_sweep_falls_from_certain_to_never() {
    let tex = texture(6, SIDE);
    let (f0, r0) = reference_frame(&tex, SIDE);
    let views: Vec<(Frame, PixelBox)> = [0.0, 10.0, 20.0, 75.0, 80.0, 85.0]
        .iter()
        .map(|&a| rotated_view(&tex, SIDE, a))
        .collect();
    let shots: Vec<Shot<'_>> = views
        .iter()
        .map(|(f, r)| Shot {
            image: f.view(),
            region: *r,
        })
        .collect();
    let reference = Shot {
        image: f0.view(),
        region: r0,
    };
    let near = viewpoint_sweep(&MatcherParams::default(), reference, &shots[..3]).expect("sweep");
    let far = viewpoint_sweep(&MatcherParams::default(), reference, &shots[3..]).expect("sweep");
    assert_eq!(near.rate(), 1.0, "{near:?}");
    assert_eq!(far.rate(), 0.0, "{far:?}");
    assert!(near.inliers[0] >= near.inliers[2], "{near:?}");
}

fn fake_features(n: usize, fill: u8) -> Features {
    let positions = (0..n).map(|i| [i as f32, 0.0]).collect();
    Features::new(positions, vec![fill; n * DESCRIPTOR_LEN]).expect("shape")
}

fn unit(azimuth_deg: f64, elevation_deg: f64) -> [f64; 3] {
    let (a, e) = (azimuth_deg.to_radians(), elevation_deg.to_radians());
    [e.cos() * a.cos(), e.cos() * a.sin(), e.sin()]
}

#[test]
fn the_store_cap_keeps_views_spread_over_directions() {
    // 24 directions 15 degrees apart around the horizon, arriving in a seeded random order.
    let mut azimuths: Vec<f64> = (0..24).map(|i| f64::from(i) * 15.0).collect();
    azimuths.shuffle(&mut ChaCha8Rng::seed_from_u64(11));
    let mut store = ViewStore::with_cap(4);
    let mut naive = Vec::new();
    for &az in &azimuths {
        store
            .insert(TrackId(1), unit(az, 0.0), fake_features(10, 1))
            .expect("insert");
        naive.push(unit(az, 0.0));
    }
    let kept: Vec<[f64; 3]> = store
        .views(TrackId(1))
        .iter()
        .map(|v| v.los_world())
        .collect();
    assert_eq!(kept.len(), 4);
    let min_gap = |dirs: &[[f64; 3]]| {
        let mut m = f64::INFINITY;
        for i in 0..dirs.len() {
            for j in i + 1..dirs.len() {
                m = m.min(angle_between(dirs[i], dirs[j]));
            }
        }
        m.to_degrees()
    };
    let newest_four = min_gap(&naive[naive.len() - 4..]);
    // The best possible is 90 degrees; keeping the newest four gives far less here.
    assert!(
        min_gap(&kept) >= 60.0,
        "kept {:.1} deg apart",
        min_gap(&kept)
    );
    assert!(min_gap(&kept) > newest_four, "newest four {newest_four:.1}");
}

#[test]
fn a_near_duplicate_evicts_one_of_its_pair_and_bytes_stay_bounded() {
    let mut store = ViewStore::with_cap(3);
    for az in [0.0, 120.0, 240.0] {
        assert!(
            store
                .insert(TrackId(2), unit(az, 0.0), fake_features(100, 1))
                .expect("insert")
                .is_none()
        );
    }
    let bytes_full = store.bytes(TrackId(2));
    assert_eq!(bytes_full, 3 * 100 * (DESCRIPTOR_LEN + 8));
    let evicted = store
        .insert(TrackId(2), unit(121.0, 1.0), fake_features(100, 2))
        .expect("insert")
        .expect("over the cap");
    let az = evicted.los_world()[1]
        .atan2(evicted.los_world()[0])
        .to_degrees();
    assert!((119.0..122.0).contains(&az), "evicted azimuth {az}");
    assert_eq!(store.views(TrackId(2)).len(), 3);
    assert_eq!(store.bytes(TrackId(2)), bytes_full);
    assert_eq!(store.total_bytes(), bytes_full);
    assert!(store.views(TrackId(9)).is_empty() && store.bytes(TrackId(9)) == 0);
}

#[test]
fn stored_real_views_stay_under_two_megabytes_per_track() {
    let params = MatcherParams::default();
    let mut m = matcher();
    let mut store = ViewStore::new(&params);
    let tex = texture_with_density(8, 250, 4);
    for angle in [-40.0f64, -25.0, -10.0, 0.0, 10.0, 25.0, 40.0] {
        let (f, r) = rotated_view(&tex, 250, angle);
        let features = m.extract(f.view(), r).expect("extract");
        assert!(features.len() <= params.max_keypoints as usize);
        let los = [angle.to_radians().sin(), 0.0, angle.to_radians().cos()];
        store.insert(TrackId(0), los, features).expect("insert");
    }
    let per_view_max = params.max_keypoints as usize * (DESCRIPTOR_LEN + 8);
    assert_eq!(
        store.views(TrackId(0)).len(),
        params.max_views_per_track as usize
    );
    assert!(store.bytes(TrackId(0)) <= params.max_views_per_track as usize * per_view_max);
    assert!(store.bytes(TrackId(0)) <= 2_000_000);
}

#[test]
fn bad_images_and_regions_are_typed_errors() {
    let mut m = matcher();
    let data = vec![0u8; 64 * 48];
    let image = ImageView {
        width: 64,
        height: 48,
        data: &data,
    };
    let inside = PixelBox {
        u_min: 10.0,
        v_min: 10.0,
        u_max: 30.0,
        v_max: 30.0,
    };
    let short = ImageView {
        width: 64,
        height: 49,
        data: &data,
    };
    assert!(matches!(
        m.extract(short, inside),
        Err(VisionError::DataLength {
            expected: 3136,
            actual: 3072,
            ..
        })
    ));
    assert!(matches!(
        ImageView::new(64, 49, &data),
        Err(VisionError::DataLength { .. })
    ));
    assert!(matches!(
        m.extract(
            ImageView {
                width: 0,
                height: 48,
                data: &[]
            },
            inside
        ),
        Err(VisionError::EmptyImage { width: 0, .. })
    ));
    let outside = [
        PixelBox {
            u_min: 70.0,
            v_min: 10.0,
            u_max: 90.0,
            v_max: 30.0,
        },
        PixelBox {
            u_min: 30.0,
            v_min: 10.0,
            u_max: 10.0,
            v_max: 30.0,
        },
        PixelBox {
            u_min: f64::NAN,
            ..inside
        },
        PixelBox {
            v_min: -50.0,
            v_max: -1.0,
            ..inside
        },
    ];
    for region in outside {
        let err = m.extract(image, region).expect_err("outside");
        assert!(
            matches!(
                err,
                VisionError::RegionOutsideImage {
                    width: 64,
                    height: 48,
                    ..
                }
            ),
            "{region:?}: {err}"
        );
    }
    // A flat image has no keypoints: an empty result, not an error.
    assert!(m.extract(image, inside).expect("flat").is_empty());
}

#[test]
fn bad_params_name_the_key_and_value() {
    let cases: Vec<(MatcherParams, &str)> = vec![
        (
            MatcherParams {
                ratio: 1.5,
                ..Default::default()
            },
            "ratio",
        ),
        (
            MatcherParams {
                ratio: f32::NAN,
                ..Default::default()
            },
            "ratio",
        ),
        (
            MatcherParams {
                ransac_reproj_px: -1.0,
                ..Default::default()
            },
            "ransac_reproj_px",
        ),
        (
            MatcherParams {
                ransac_max_iters: 0,
                ..Default::default()
            },
            "ransac_max_iters",
        ),
        (
            MatcherParams {
                min_face_inliers: 4,
                ..Default::default()
            },
            "min_face_inliers",
        ),
        (
            MatcherParams {
                min_inliers: 6,
                ..Default::default()
            },
            "min_inliers",
        ),
        (
            MatcherParams {
                max_faces: 0,
                ..Default::default()
            },
            "max_faces",
        ),
        (
            MatcherParams {
                max_keypoints: 3,
                ..Default::default()
            },
            "max_keypoints",
        ),
        (
            MatcherParams {
                max_region_px: 8,
                ..Default::default()
            },
            "max_region_px",
        ),
        (
            MatcherParams {
                max_views_per_track: 0,
                ..Default::default()
            },
            "max_views_per_track",
        ),
        (
            MatcherParams {
                max_views_per_track: 100,
                max_keypoints: 200,
                ..Default::default()
            },
            "max_views_per_track",
        ),
        (
            MatcherParams {
                region_margin_px: 5000,
                ..Default::default()
            },
            "region_margin_px",
        ),
    ];
    for (params, key) in cases {
        let err = Matcher::new(params.clone()).expect_err(key);
        match &err {
            VisionError::InvalidParam { key: k, .. } => assert_eq!(*k, key, "{err}"),
            other => panic!("{key}: {other}"),
        }
        assert!(err.to_string().contains(key), "{err}");
    }
    let err = MatcherParams {
        ratio: 1.5,
        ..Default::default()
    }
    .validate()
    .expect_err("ratio");
    assert!(err.to_string().contains("`ratio` = 1.5"), "{err}");
}

#[test]
fn params_read_from_toml_with_defaults_and_refuse_unknown_keys() {
    let empty: MatcherParams = toml::from_str("").expect("defaults");
    assert_eq!(empty, MatcherParams::default());
    let some: MatcherParams = toml::from_str("ratio = 0.7\nmin_inliers = 15\n").expect("parse");
    assert_eq!(some.ratio, 0.7);
    assert_eq!(some.min_inliers, 15);
    assert_eq!(some.ransac_reproj_px, 3.0);
    let err = toml::from_str::<MatcherParams>("ratioo = 0.7\n").expect_err("unknown key");
    assert!(err.to_string().contains("ratioo"), "{err}");
}

#[test]
fn bad_lines_of_sight_and_feature_shapes_are_typed_errors() {
    let mut store = ViewStore::with_cap(2);
    for los in [[0.0; 3], [f64::NAN, 0.0, 1.0], [f64::INFINITY, 0.0, 0.0]] {
        assert!(matches!(
            store.insert(TrackId(0), los, Features::default()),
            Err(VisionError::BadLineOfSight { .. })
        ));
    }
    assert!(store.is_empty());
    assert!(matches!(
        Features::new(vec![[0.0, 0.0]; 2], vec![0; 128]),
        Err(VisionError::FeaturesShape {
            keypoints: 2,
            expected: 256,
            actual: 128
        })
    ));
}

#[test]
fn an_empty_store_or_query_gives_no_match() {
    let mut m = matcher();
    let (f, r) = reference_frame(&texture(1, SIDE), SIDE);
    let q = m.extract(f.view(), r).expect("extract");
    let id = m
        .identify(&q, &ViewStore::new(m.params()))
        .expect("identify");
    assert_eq!(id.best, None);
    assert!(id.scores.is_empty());
    let store = store_with(&mut m, 3, &f, r);
    let id = m.identify(&Features::default(), &store).expect("identify");
    assert_eq!(id.best, None);
    assert_eq!(id.scores[0].inliers, 0);
}

#[test]
fn the_matcher_and_store_can_move_to_another_thread() {
    fn send<T: Send>() {}
    send::<Matcher>();
    send::<ViewStore>();
    send::<VisionError>();
}

/// The README's viewpoint figures: `cargo test --release -- --ignored --nocapture viewpoint_table`.
#[test]
#[ignore = "prints a table; run by hand"]
fn viewpoint_table() {
    let params = MatcherParams::default();
    let angles = [0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0];
    let mut inliers = vec![Vec::new(); angles.len()];
    for seed in 0..SEEDS {
        let tex = texture(seed, SIDE);
        let (f0, r0) = reference_frame(&tex, SIDE);
        let views: Vec<(Frame, PixelBox)> = angles
            .iter()
            .map(|&a| rotated_view(&tex, SIDE, a))
            .collect();
        let shots: Vec<Shot<'_>> = views
            .iter()
            .map(|(f, r)| Shot {
                image: f.view(),
                region: *r,
            })
            .collect();
        let reference = Shot {
            image: f0.view(),
            region: r0,
        };
        let sweep = viewpoint_sweep(&params, reference, &shots).expect("sweep");
        for (i, n) in sweep.inliers.iter().enumerate() {
            inliers[i].push(*n);
        }
    }
    for (angle, row) in angles.iter().zip(&inliers) {
        let hits = row.iter().filter(|&&n| n >= params.min_inliers).count();
        println!("{angle:>4} deg: re-identified {hits}/{SEEDS}, inliers {row:?}");
    }
}

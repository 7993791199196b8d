//! Milliseconds per 640×480 frame along a moving camera, median and p90 over 200 frames.
//!
//! Run with `flock /work/bench.lock cargo bench --bench render`. Variants isolate where the time
//! goes: the full frame; without noise; the ground alone; sky alone (the fixed cost of a frame);
//! a fresh `render` call (buffer allocation); and 307,200 normal deviates from `rand_distr`'s
//! ziggurat for comparison with the renderer's table. `RENDER_BENCH_PNG=dir` writes frames 0,
//! 100 and 199 there.

use std::hint::black_box;
use std::time::Instant;

use nalgebra::Vector3;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use sightline_render::{BoxObject, CameraPose, Intrinsics, Renderer, Scene, SensorParams, render};

const FRAMES: usize = 200;
const WORLD_SEED: u64 = 7;

fn scene() -> Scene {
    let mut scene = Scene::new(WORLD_SEED, 0.0).expect("ground texture");
    let spots = [
        (40.0, -14.0, 0.2),
        (55.0, 9.0, -0.4),
        (70.0, -4.0, 0.7),
        (85.0, 18.0, 0.1),
        (100.0, -1.0, -0.9),
    ];
    for (k, (x, y, yaw)) in spots.into_iter().enumerate() {
        let b = BoxObject::landmark(
            WORLD_SEED,
            k as u32,
            Vector3::new(x, y, 0.0),
            [8.0, 8.0, 10.0],
            yaw,
            512,
        )
        .expect("landmark");
        scene.boxes.push(b);
    }
    scene
}

/// Frame `i` of the flight: along world x at 12 m, the view swinging ±0.35 rad, tilted 0.2 rad.
fn pose(i: usize) -> CameraPose {
    let f = i as f64 / FRAMES as f64;
    let yaw = 0.35 * (f * std::f64::consts::TAU).sin();
    CameraPose::from_yaw_tilt(Vector3::new(60.0 * f, 2.0, 12.0), yaw, 0.2)
}

fn stats(mut ms: Vec<f64>) -> (f64, f64) {
    ms.sort_by(f64::total_cmp);
    let at = |q: f64| ms[((ms.len() - 1) as f64 * q).round() as usize];
    (at(0.5), at(0.9))
}

fn time_frames(mut frame: impl FnMut(usize)) -> (f64, f64) {
    frame(0); // warm the caches and the noise table
    let ms = (0..FRAMES)
        .map(|i| {
            let start = Instant::now();
            frame(i);
            start.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    stats(ms)
}

fn main() {
    let scene = scene();
    let ground_only = Scene {
        boxes: Vec::new(),
        ..scene.clone()
    };
    let intr = Intrinsics::default();
    let noisy = SensorParams::default();
    let ideal = SensorParams::ideal();
    let mut r = Renderer::new();

    let mut in_view = 0usize;
    let full = time_frames(|i| {
        let f = r
            .render(&scene, &intr, &pose(i), &noisy, i as u64)
            .expect("frame");
        in_view += f.objects.iter().filter(|o| o.visible_px > 0).count();
        black_box(f);
    });
    let quiet = time_frames(|i| {
        black_box(
            r.render(&scene, &intr, &pose(i), &ideal, i as u64)
                .expect("frame"),
        );
    });
    let ground = time_frames(|i| {
        black_box(
            r.render(&ground_only, &intr, &pose(i), &noisy, i as u64)
                .expect("frame"),
        );
    });
    let sky = time_frames(|i| {
        let up = CameraPose::from_yaw_tilt(Vector3::new(0.0, 0.0, 12.0), 0.0, -1.2);
        black_box(
            r.render(&scene, &intr, &up, &noisy, i as u64)
                .expect("frame"),
        );
    });
    let fresh = time_frames(|i| {
        black_box(render(&scene, &intr, &pose(i), &noisy, i as u64).expect("frame"));
    });
    let pixels = (intr.width_px * intr.height_px) as usize;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let ziggurat = time_frames(|_| {
        let mut sum = 0.0f64;
        for _ in 0..pixels {
            let z: f64 = StandardNormal.sample(&mut rng);
            sum += z;
        }
        black_box(sum);
    });

    println!("render 640x480, {FRAMES} frames of a moving camera, ms per frame (median / p90)");
    println!(
        "  full frame (ground, {:.1} boxes visible on average, noise): {:.2} / {:.2}",
        in_view as f64 / (FRAMES + 1) as f64,
        full.0,
        full.1
    );
    println!(
        "  same, ideal sensor (no noise):                  {:.2} / {:.2}",
        quiet.0, quiet.1
    );
    println!(
        "  ground only, noise:                             {:.2} / {:.2}",
        ground.0, ground.1
    );
    println!(
        "  sky only, noise (fixed cost of a frame):        {:.2} / {:.2}",
        sky.0, sky.1
    );
    println!(
        "  full frame through render() (fresh buffers):    {:.2} / {:.2}",
        fresh.0, fresh.1
    );
    println!(
        "  rand_distr ziggurat, one deviate per pixel:     {:.2} / {:.2}",
        ziggurat.0, ziggurat.1
    );

    if let Ok(dir) = std::env::var("RENDER_BENCH_PNG") {
        for i in [0, 100, 199] {
            let f = r
                .render(&scene, &intr, &pose(i), &noisy, i as u64)
                .expect("frame");
            let path = std::path::Path::new(&dir).join(format!("render-bench-{i:03}.png"));
            f.image.save_png(&path).expect("png");
            println!(
                "  wrote {} ({} objects listed)",
                path.display(),
                f.objects.len()
            );
        }
    }
}

//! Milliseconds per 640×480 frame along a moving camera, median and p90 over 200 frames.
//!
//! Run with `flock /work/bench.lock cargo bench --bench render`. Variants isolate where the time
//! goes: the full frame; without noise; the ground alone; sky alone (the fixed cost of a frame);
//! a fresh `render` call (buffer allocation); and 307,200 normal deviates from `rand_distr`'s
//! ziggurat for comparison with the renderer's table. `RENDER_BENCH_PNG=dir` writes frames 0,
//! 100 and 199 there; `RENDER_BENCH_ONLY=full` (or another row's key) runs one variant and
//! `RENDER_BENCH_FRAMES=n` times n frames spread along the flight (for cachegrind).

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

/// Frames timed per variant: `RENDER_BENCH_FRAMES` (spread along the same flight) or all of them.
fn frame_count() -> usize {
    std::env::var("RENDER_BENCH_FRAMES")
        .ok()
        .and_then(|n| n.parse().ok())
        .unwrap_or(FRAMES)
        .clamp(1, FRAMES)
}

fn stats(mut ms: Vec<f64>) -> (f64, f64) {
    ms.sort_by(f64::total_cmp);
    eprintln!("min {:.2}", ms[0]);
    let at = |q: f64| ms[((ms.len() - 1) as f64 * q).round() as usize];
    (at(0.5), at(0.9))
}

/// This thread's CPU time, seconds.
fn cpu_s() -> f64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
    t.tv_sec as f64 + t.tv_nsec as f64 * 1e-9
}

/// Wall-clock and CPU (median, p90) ms per frame.
struct Timing {
    wall: (f64, f64),
    cpu: (f64, f64),
}

impl std::fmt::Display for Timing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "wall {:6.2} / {:6.2}   cpu {:6.2} / {:6.2}",
            self.wall.0, self.wall.1, self.cpu.0, self.cpu.1
        )
    }
}

/// Times `frame` over the flight, or returns `None` when `RENDER_BENCH_ONLY` names another
/// variant (for profiling one of them under `perf`).
fn time_frames(name: &str, mut frame: impl FnMut(usize)) -> Option<Timing> {
    if std::env::var("RENDER_BENCH_ONLY").is_ok_and(|only| only != name) {
        return None;
    }
    frame(0); // warm the caches and the noise table
    let (mut wall, mut cpu) = (Vec::new(), Vec::new());
    let frames = frame_count();
    for k in 0..frames {
        let i = k * FRAMES / frames;
        let (start, start_cpu) = (Instant::now(), cpu_s());
        frame(i);
        cpu.push((cpu_s() - start_cpu) * 1e3);
        wall.push(start.elapsed().as_secs_f64() * 1e3);
    }
    Some(Timing {
        wall: stats(wall),
        cpu: stats(cpu),
    })
}

fn main() {
    let built = Instant::now();
    let scene = scene();
    let build_ms = built.elapsed().as_secs_f64() * 1e3;
    let ground_only = Scene {
        boxes: Vec::new(),
        ..scene.clone()
    };
    let intr = Intrinsics::default();
    let noisy = SensorParams::default();
    let ideal = SensorParams::ideal();
    let mut r = Renderer::new();

    let mut in_view = 0usize;
    let full = time_frames("full", |i| {
        let f = r
            .render(&scene, &intr, &pose(i), &noisy, i as u64)
            .expect("frame");
        in_view += f.objects.iter().filter(|o| o.visible_px > 0).count();
        black_box(f);
    });
    let quiet = time_frames("quiet", |i| {
        black_box(
            r.render(&scene, &intr, &pose(i), &ideal, i as u64)
                .expect("frame"),
        );
    });
    let ground = time_frames("ground", |i| {
        black_box(
            r.render(&ground_only, &intr, &pose(i), &noisy, i as u64)
                .expect("frame"),
        );
    });
    let sky = time_frames("sky", |i| {
        let up = CameraPose::from_yaw_tilt(Vector3::new(0.0, 0.0, 12.0), 0.0, -1.2);
        black_box(
            r.render(&scene, &intr, &up, &noisy, i as u64)
                .expect("frame"),
        );
    });
    let fresh = time_frames("fresh", |i| {
        black_box(render(&scene, &intr, &pose(i), &noisy, i as u64).expect("frame"));
    });
    let pixels = (intr.width_px * intr.height_px) as usize;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let ziggurat = time_frames("ziggurat", |_| {
        let mut sum = 0.0f64;
        for _ in 0..pixels {
            let z: f64 = StandardNormal.sample(&mut rng);
            sum += z;
        }
        black_box(sum);
    });

    let frames = frame_count();
    println!("render 640x480, {frames} frames of a moving camera, ms per frame (median / p90)");
    let rows = [
        ("full", "full frame (ground, boxes, noise)", full),
        ("quiet", "same, ideal sensor (no noise)", quiet),
        ("ground", "ground only, noise", ground),
        ("sky", "sky only, noise (fixed cost of a frame)", sky),
        (
            "fresh",
            "full frame through render() (fresh buffers)",
            fresh,
        ),
        (
            "ziggurat",
            "rand_distr ziggurat, one deviate per pixel",
            ziggurat,
        ),
    ];
    for (key, what, timing) in rows {
        if let Some(t) = timing {
            println!("  {key:8} {what:45} {t}");
        }
    }
    println!(
        "  boxes visible per frame on average: {:.1}",
        in_view as f64 / (frames + 1) as f64
    );
    println!(
        "  building the scene (25 procedural textures of 512², one of 1024²): {build_ms:.0} ms"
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

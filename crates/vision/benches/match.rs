//! Per-region cost of the matcher on one core: SIFT extraction, identification against the
//! stored views of 8 tracks x 4 views (ratio test + RANSAC), and the two together.
//!
//! Run: `flock /work/bench.lock cargo bench --bench match`. Prints wall-clock and this
//! thread's CPU time (the latter is less disturbed when other jobs share the cores).

#[path = "../tests/common/mod.rs"]
mod common;

use std::time::Instant;

use nalgebra::Vector3;
use sightline_vision::{Matcher, MatcherParams, TrackId, ViewStore};

const TRACKS: u64 = 8;
const STORED_ANGLES_DEG: [f64; 4] = [-30.0, -10.0, 10.0, 30.0];
const RUNS: usize = 30;

/// CPU time of this thread, ms.
fn thread_cpu_ms() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec through a valid pointer.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime");
    ts.tv_sec as f64 * 1e3 + ts.tv_nsec as f64 / 1e6
}

/// Nearest-rank percentile of sorted samples.
fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn summary(mut ms: Vec<f64>) -> String {
    ms.sort_by(f64::total_cmp);
    format!(
        "median {:6.2} p90 {:6.2}",
        percentile(&ms, 0.5),
        percentile(&ms, 0.9)
    )
}

#[derive(Default)]
struct Samples {
    wall: [Vec<f64>; 3],
    cpu: [Vec<f64>; 3],
}

fn bench_case(label: &str, params: &MatcherParams, side: u32, density: u32, known: bool) {
    let mut matcher = Matcher::new(params.clone()).expect("matcher");
    let mut store = ViewStore::new(params);
    for seed in 0..TRACKS {
        let tex = common::texture_with_density(seed, side, density);
        for angle in STORED_ANGLES_DEG {
            let (frame, region) = common::rotated_view(&tex, side, angle);
            let f = matcher.extract(frame.view(), region).expect("extract");
            let los = [angle.to_radians().sin(), 0.0, angle.to_radians().cos()];
            store.insert(TrackId(seed as u32), los, f).expect("insert");
        }
    }
    let tex = common::texture_with_density(if known { 3 } else { 1000 }, side, density);
    let (frame, region) = common::rotated_view_about(&tex, side, Vector3::new(0.3, 1.0, 0.0), 20.0);
    let mut s = Samples::default();
    let mut last = None;
    for _ in 0..RUNS {
        let (w0, c0) = (Instant::now(), thread_cpu_ms());
        let q = matcher.extract(frame.view(), region).expect("extract");
        let (w1, c1) = (Instant::now(), thread_cpu_ms());
        let id = matcher.identify(&q, &store).expect("identify");
        let (w2, c2) = (Instant::now(), thread_cpu_ms());
        let wall = [(w1 - w0), (w2 - w1), (w2 - w0)].map(|d| d.as_secs_f64() * 1e3);
        let cpu = [c1 - c0, c2 - c1, c2 - c0];
        for i in 0..3 {
            s.wall[i].push(wall[i]);
            s.cpu[i].push(cpu[i]);
        }
        last = Some((q.len(), id));
    }
    let (kp, id) = last.expect("ran");
    let views: usize = store.tracks().map(|(_, v)| v.len()).sum();
    let stored_kp: usize = store
        .tracks()
        .flat_map(|(_, v)| v.iter().map(|view| view.features().len()))
        .sum();
    println!(
        "{label}: region {side} px, texture density {density}, {} query: {kp} query kp vs {views} views / {stored_kp} kp ({} B per view, {} B per track); best {:?}, runner-up {}",
        if known { "known" } else { "unknown" },
        store.total_bytes() / views,
        store.total_bytes() / TRACKS as usize,
        id.best.map(|b| (b.track_id.0, b.inliers)),
        id.runner_up_inliers,
    );
    for (i, name) in ["extract ", "identify", "total   "].iter().enumerate() {
        println!(
            "  {name} wall {} | cpu {} ms",
            summary(s.wall[i].clone()),
            summary(s.cpu[i].clone())
        );
    }
}

fn main() {
    let defaults = MatcherParams::default();
    for side in [100, 200, 250] {
        bench_case("defaults", &defaults, side, 4, true);
    }
    bench_case("defaults", &defaults, 250, 4, false);
    bench_case("defaults", &defaults, 250, 1, true);
    for (px, kp) in [(96, 100), (128, 128)] {
        let p = MatcherParams {
            max_region_px: px,
            max_keypoints: kp,
            ..defaults.clone()
        };
        bench_case(&format!("{px} px, {kp} kp"), &p, 250, 4, true);
    }
    let large = MatcherParams {
        max_region_px: 160,
        max_keypoints: 250,
        ..defaults.clone()
    };
    bench_case("160 px, 250 kp", &large, 250, 4, true);
}

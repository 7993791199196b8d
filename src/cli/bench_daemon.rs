//! `sightline bench daemon`: demo flights on both thesis worlds, seed after seed, until the
//! requested simulated time is flown; the pipeline's time per odometry sample (frame received →
//! estimate updated, keyframe updates included), planning, CPU and memory.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use sightline::daemon::demo::{Flight, demo_config};
use sightline::estimation::smoother::SmootherParams;
use sightline::perception::IdentificationMode;
use sightline::sitl::world::World;

/// Arguments.
#[derive(clap::Args, Debug)]
pub struct BenchDaemonArgs {
    /// Simulated minutes to fly (flights of both worlds, seeds 1, 2, …).
    #[arg(long, default_value = "10")]
    minutes: f64,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

fn cpu_s() -> f64 {
    // utime + stime of this process, in clock ticks (100 Hz on Linux).
    std::fs::read_to_string("/proc/self/stat")
        .ok()
        .and_then(|s| {
            let rest = s.rsplit_once(')')?.1.split_whitespace().collect::<Vec<_>>();
            Some((rest.get(11)?.parse::<f64>().ok()? + rest.get(12)?.parse::<f64>().ok()?) / 100.0)
        })
        .unwrap_or(f64::NAN)
}

fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            let l = s.lines().find(|l| l.starts_with("VmHWM:"))?;
            l.split_whitespace().nth(1)?.parse::<f64>().ok()
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// Runs the benchmark.
pub fn run(args: BenchDaemonArgs) -> anyhow::Result<ExitCode> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let worlds: Vec<World> = ["one-landmark", "multi-landmark"]
        .iter()
        .map(|w| World::load(&root.join(format!("sitl/worlds/{w}.toml"))))
        .collect::<Result<_, _>>()?;
    let target_s = args.minutes * 60.0;
    let (cpu0, wall0) = (cpu_s(), Instant::now());
    let mut flown_s = 0.0;
    let mut odo = Vec::new();
    let mut plan_ms = Vec::new();
    let mut count_ms = Vec::new();
    let mut flights = 0;
    let mut seed = 1;
    while flown_s < target_s {
        for w in &worlds {
            let cfg = demo_config(w, None)?;
            let mut f = Flight::new(
                w,
                seed,
                &cfg,
                IdentificationMode::Viewpoint,
                SmootherParams::default(),
                None,
            )?;
            f.fly_to_goal(2_000.0, None, &mut |_, _| true)?;
            flown_s += f.now_us as f64 * 1e-6;
            odo.extend(f.daemon.odometry_ms.iter().copied());
            plan_ms.extend(f.daemon.plan_ms.iter().copied());
            count_ms.extend(f.daemon.trigger_to_count_ms.iter().copied());
            flights += 1;
        }
        seed += 1;
    }
    let cpu = cpu_s() - cpu0;
    odo.sort_by(f64::total_cmp);
    count_ms.sort_by(f64::total_cmp);
    let report = serde_json::json!({
        "simulated_s": flown_s,
        "flights": flights,
        "odometry_samples": odo.len(),
        "odometry_to_estimate_ms": {"median": percentile(&odo, 0.5), "p99": percentile(&odo, 0.99), "max": odo.last().copied().unwrap_or(f64::NAN)},
        "trigger_to_mission_count_ms": {"median": percentile(&count_ms, 0.5), "max": count_ms.last().copied().unwrap_or(f64::NAN)},
        "plan_ms_max": plan_ms.iter().copied().fold(f64::NAN, f64::max),
        "cpu_s_per_flight_min": cpu / (flown_s / 60.0),
        "peak_rss_mb": peak_rss_mb(),
        "wall_s": wall0.elapsed().as_secs_f64(),
        "not_measured": "trigger_to_mission_count at 5,000 keyframes with 1,000 candidates; frames_dropped (in-process link drops none)",
    });
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "{flights} demo flights, {:.0} s simulated, {} odometry samples",
            flown_s,
            odo.len()
        );
        println!(
            "odometry -> estimate: median {:.3} ms, p99 {:.3} ms, max {:.2} ms",
            percentile(&odo, 0.5),
            percentile(&odo, 0.99),
            odo.last().copied().unwrap_or(f64::NAN)
        );
        println!(
            "trigger -> MISSION_COUNT: median {:.1} ms, max {:.1} ms",
            percentile(&count_ms, 0.5),
            count_ms.last().copied().unwrap_or(f64::NAN)
        );
        println!(
            "CPU {:.3} s per flight minute (SITL and daemon together), peak RSS {:.0} MB",
            cpu / (flown_s / 60.0),
            peak_rss_mb()
        );
    }
    Ok(ExitCode::SUCCESS)
}

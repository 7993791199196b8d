//! `sightline soak`: the SITL and the daemon fly survey → plan → goal cycles for hours of
//! simulated time under a lossy, duplicating, reordering link, with odometry resets and
//! camera-feed dropouts; the table (or `--json`) says what was flown, uploaded, dropped and why,
//! how memory grew, whether anything panicked and how long the daemon's heartbeat went unheard.

use std::path::PathBuf;
use std::process::ExitCode;

use sightline::rig::soak::{self, Rss, SoakOptions};

use super::daemon::{init_logs, parse_mode};
use super::procfs::{heap_mb, peak_rss_mb, rss_mb};

/// Arguments.
#[derive(clap::Args, Debug)]
pub struct SoakArgs {
    /// Simulated minutes to fly.
    #[arg(long, default_value = "120")]
    minutes: f64,
    /// Probability that a frame is lost, each direction.
    #[arg(long, default_value = "0.05")]
    loss: f64,
    /// Probability that a frame arrives twice, each direction.
    #[arg(long, default_value = "0.05")]
    duplicate: f64,
    /// Probability that a frame is held back behind later ones, each direction.
    #[arg(long, default_value = "0.05")]
    reorder: f64,
    /// Seed of the SITL, the link, the fault times and each cycle's survey.
    #[arg(long, default_value = "1")]
    seed: u64,
    /// The world.
    #[arg(long, default_value = "sitl/worlds/one-landmark.toml")]
    world: PathBuf,
    /// Mean simulated seconds between odometry resets (each ±25 %).
    #[arg(long, default_value = "600")]
    reset_every: f64,
    /// Mean simulated seconds between camera-feed dropouts (each ±25 %).
    #[arg(long, default_value = "300")]
    dropout_every: f64,
    /// Simulated seconds each feed dropout lasts.
    #[arg(long, default_value = "30")]
    dropout_length: f64,
    /// The daemon's heartbeat rate (default: the configuration's, 1 Hz).
    #[arg(long)]
    heartbeat_hz: Option<f64>,
    /// The planner's mode: viewpoint, ideal or viewpoint-soft.
    #[arg(long, default_value = "viewpoint")]
    planner: String,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
    /// Log the daemon at info level.
    #[arg(long, short)]
    verbose: bool,
}

/// Runs the soak.
pub fn run(args: SoakArgs) -> anyhow::Result<ExitCode> {
    init_logs(args.verbose);
    let mut opts = SoakOptions::new(args.world.clone());
    opts.minutes = args.minutes;
    opts.link.loss = args.loss;
    opts.link.duplicate = args.duplicate;
    opts.link.reorder = args.reorder;
    opts.seed = args.seed;
    opts.reset_every_s = args.reset_every;
    opts.dropout_every_s = args.dropout_every;
    opts.dropout_s = args.dropout_length;
    opts.heartbeat_hz = args.heartbeat_hz;
    opts.planner = parse_mode(&args.planner)?;
    opts.validate().map_err(anyhow::Error::msg)?;
    let r = soak::run(&opts, &mut |which| match which {
        Rss::Peak => peak_rss_mb(),
        Rss::Current => rss_mb(),
        Rss::Heap => heap_mb(),
    })?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print_table(&args, &r);
    }
    Ok(if r.panics == 0 {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

fn print_table(args: &SoakArgs, r: &soak::SoakReport) {
    let d = &r.details;
    println!(
        "sightline soak: {}, seed {}, loss {:.0} %, duplication {:.0} %, reordering {:.0} %",
        args.world.display(),
        args.seed,
        args.loss * 100.0,
        args.duplicate * 100.0,
        args.reorder * 100.0
    );
    println!();
    let row = |k: &str, v: String| println!("{k:<34} {v}");
    row(
        "simulated / wall",
        format!(
            "{:.0} s / {:.1} s = {:.0}x real time",
            r.simulated_s, r.wall_s, d.speed_factor
        ),
    );
    let mean_cycle = d.cycle_s.iter().sum::<f64>() / d.cycle_s.len().max(1) as f64;
    row(
        "cycles to the goal",
        format!(
            "{} (mean {:.0} s simulated; {} timed out)",
            r.cycles, mean_cycle, d.cycles_timed_out
        ),
    );
    row(
        "decisions",
        format!(
            "{} ({})",
            r.decisions,
            d.chosen
                .iter()
                .map(|(k, v)| format!("{k} {v}"))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    );
    row(
        "uploads attempted/completed/retried",
        format!(
            "{} / {} / {} ({} failed, {} resends, {} re-uploads after corrections)",
            r.uploads.attempted,
            r.uploads.completed,
            r.uploads.retried,
            d.uploads_failed,
            d.upload_resends,
            d.reuploads
        ),
    );
    row(
        "operator retries",
        format!("{} (survey again or MAV_CMD_USER_1)", d.operator_retries),
    );
    row(
        "faults injected",
        format!(
            "{} odometry resets, {} feed dropouts",
            d.odometry_resets, d.feed_dropouts
        ),
    );
    row(
        "autopilot heartbeat lost",
        format!("{} times (daemon's count)", d.link_losses),
    );
    row(
        "daemon heartbeat, longest gap",
        format!(
            "{:.2} s simulated as emitted ({} sent by the session)",
            r.heartbeat_gap_max_s, d.heartbeats_sent
        ),
    );
    row(
        "  as the SITL received it",
        format!(
            "{:.2} s simulated after the link ({} received)",
            r.heartbeat_gap_received_max_s, d.heartbeats_received
        ),
    );
    row("panics", r.panics.to_string());
    for m in &d.panic_messages {
        row("  panic", m.clone());
    }
    row(
        "map at the end",
        format!("{} keyframes, {} landmarks", d.keyframes, d.landmarks),
    );
    let first = r.rss_mb.first().map_or(f64::NAN, |x| x.1);
    let at10 = r
        .rss_mb
        .iter()
        .find(|x| x.0 == 10)
        .map_or(f64::NAN, |x| x.1);
    let last = r.rss_mb.last().map_or(f64::NAN, |x| x.1);
    row(
        "peak RSS at min 1 / 10 / end",
        format!("{first:.1} / {at10:.1} / {last:.1} MB"),
    );
    row(
        "RSS growth after min 10",
        match r.rss_growth_kb_per_keyframe {
            Some(g) => format!("{g:.2} kB per keyframe"),
            None => "not measured (shorter than 10 min)".into(),
        },
    );
    let mb = |x: Option<f64>| x.map_or("?".into(), |v| format!("{v:.1}"));
    row(
        "resident at the end",
        format!(
            "{} MB; dropping the SITL frees {} MB, then the daemon and the link {} MB",
            mb(d.rss_end_mb),
            mb(d.freed_by_sitl_mb),
            mb(d.freed_by_daemon_mb)
        ),
    );
    if let (Some(base), Some(end)) = (d.rss_base_mb, d.rss_end_mb) {
        row(
            "resident (trimmed) min 10 -> end",
            format!("{base:.1} -> {end:.1} MB"),
        );
    }
    if let Some(g) = &r.memory_growth {
        row(
            "growth after min 10, per keyframe",
            format!(
                "{} keyframes added: RSS (peak) {:.1} MB = {:.2} kB, live heap {:.1} MB = {:.2} kB",
                g.keyframes, g.rss_mb, g.rss_kb_per_keyframe, g.heap_mb, g.heap_kb_per_keyframe
            ),
        );
        row(
            "  of the heap: the map / the rest",
            format!(
                "{:.1} MB = {:.2} kB / {:.2} MB = {:.3} kB per keyframe",
                g.map_mb, g.map_kb_per_keyframe, g.non_map_mb, g.non_map_kb_per_keyframe
            ),
        );
        for (when, h) in [("min 10", &g.at_base), ("end", &g.at_end)] {
            row(
                &format!("  heap held at {when}"),
                format!(
                    "{:.1} MB: pipeline (map) {:.1}, SITL {:.2}, session {:.3}, rest of the \
                     flight {:.2}, soak and statics {:.2}",
                    h.total_mb,
                    h.pipeline_mb,
                    h.sitl_mb,
                    h.session_mb,
                    h.other_flight_mb,
                    h.rest_mb
                ),
            );
        }
        if g.keyframes_at_base.0 != g.keyframes_at_base.1 {
            row(
                "  WARNING",
                format!(
                    "the rerun to min 10 had {} keyframes, the soak {}: not the same map",
                    g.keyframes_at_base.1, g.keyframes_at_base.0
                ),
            );
        }
    }
    println!();
    println!("{:<34} count", "frames dropped, by reason");
    for (k, v) in &r.frames_dropped {
        println!("  {k:<32} {v}");
    }
}

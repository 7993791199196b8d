//! `sightline run`, `sightline demo` and `sightline replay`: the daemon live, in one process
//! with the SITL, and on a recorded flight.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use sightline::daemon::config::DaemonConfig;
use sightline::daemon::{replay, runtime};
use sightline::estimation::smoother::SmootherParams;
use sightline::mav::transport::Endpoint;
use sightline::perception::IdentificationMode;
use sightline::rig::demo;
use tokio_util::sync::CancellationToken;

pub(crate) fn init_logs(verbose: bool) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| {
        tracing_subscriber::EnvFilter::new(if verbose { "info" } else { "warn" })
    });
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .try_init();
}

pub(crate) fn parse_mode(s: &str) -> anyhow::Result<IdentificationMode> {
    s.parse::<IdentificationMode>()
        .map_err(|e| anyhow::anyhow!("--planner {s:?}: {e}"))
}

/// `sightline run`.
#[derive(clap::Args, Debug)]
#[command(after_long_help = "\
LINKS (--connect, or link.connect in the configuration)
  udpout:HOST:PORT   send to the vehicle there and answer whoever replies (the SITL's
                     companion port: `sightline sitl` listens on udpin:127.0.0.1:14560)
  udpin:HOST:PORT    listen there; answer every peer that sends to us
  tcp:HOST:PORT      connect as a TCP client (ArduPilot SITL serves tcp:127.0.0.1:5760)
  serial:DEVICE:BAUD a serial port, e.g. serial:/dev/ttyAMA0:921600

EXAMPLE
  sightline sitl --world sitl/worlds/one-landmark.toml --speed 10 &
  sightline run --tlog flight.tlog --json-log decisions.jsonl
  # a ground station on udp 14550 flies the survey; at its end the daemon plans, uploads and
  # flies the winner; MAV_CMD_USER_1 (31010) to (1, 195) asks it to plan now")]
pub struct RunArgs {
    /// The daemon's configuration.
    #[arg(long, default_value = "config/sightline.toml")]
    config: PathBuf,
    /// The link, overriding link.connect.
    #[arg(long)]
    connect: Option<String>,
    /// The planner's mode, overriding planning.mode: viewpoint, ideal or viewpoint-soft.
    #[arg(long)]
    planner: Option<String>,
    /// Record every frame in and out to this .tlog (pymavlink and MAVProxy read it).
    #[arg(long)]
    tlog: Option<PathBuf>,
    /// Write each decision as a JSON line here.
    #[arg(long)]
    json_log: Option<PathBuf>,
    /// Log at info level (RUST_LOG overrides).
    #[arg(long, short)]
    verbose: bool,
}

/// Runs `sightline run` until SIGINT or SIGTERM.
pub fn run(args: RunArgs) -> anyhow::Result<ExitCode> {
    init_logs(true);
    let _ = args.verbose;
    let mut config = DaemonConfig::load(&args.config)?;
    let from = match args.connect {
        Some(c) => {
            config.link.connect = c;
            "--connect".to_string()
        }
        None => format!("link.connect in {}", args.config.display()),
    };
    // The daemon opens the link later; the one endpoint grammar checks the text now, so a typo
    // fails before anything starts and the message says where the text came from.
    let endpoint: Endpoint = config.link.connect.parse().with_context(|| from.clone())?;
    anyhow::ensure!(
        !matches!(endpoint, Endpoint::TcpIn(_)),
        "{from}: {endpoint}: the daemon connects to the vehicle; tcpin: is the SITL's (use tcp:HOST:PORT)"
    );
    let mode = match &args.planner {
        Some(p) => parse_mode(p)?,
        None => config.planning.mode,
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .context("starting the runtime")?;
    let summary = rt.block_on(async move {
        let shutdown = CancellationToken::new();
        let s = shutdown.clone();
        tokio::spawn(async move {
            let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {},
                _ = async { match term.as_mut() { Some(t) => { t.recv().await; }, None => std::future::pending().await } } => {},
            }
            s.cancel();
        });
        runtime::run(
            runtime::RunOptions {
                config,
                mode,
                tlog: args.tlog,
                json_log: args.json_log,
                smoother: SmootherParams::default(),
            },
            shutdown,
        )
        .await
    })?;
    eprintln!(
        "sightline: stopped after {} frames in, {} out, {} decisions",
        summary.frames_in, summary.frames_out, summary.decisions
    );
    Ok(ExitCode::SUCCESS)
}

/// `sightline demo`.
#[derive(clap::Args, Debug)]
pub struct DemoArgs {
    /// The world.
    #[arg(long, default_value = "sitl/worlds/one-landmark.toml")]
    world: PathBuf,
    /// The planner's mode: viewpoint, ideal or viewpoint-soft.
    #[arg(long, default_value = "viewpoint")]
    planner: String,
    /// The SITL's seed (default: the world's).
    #[arg(long)]
    seed: Option<u64>,
    /// Virtual seconds per wall second, or "max".
    #[arg(long, default_value = "max")]
    speed: String,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
    /// Write the map of the flight (SVG) into this folder.
    #[arg(long)]
    figures: Option<PathBuf>,
    /// Record the daemon's frames to this .tlog.
    #[arg(long)]
    tlog: Option<PathBuf>,
    /// Log the daemon at info level.
    #[arg(long, short)]
    verbose: bool,
    /// Who decides re-identification in the SITL: `model` (the cone on ground truth) or `sift`
    /// (rendered images and OpenCV SIFT + RANSAC; a build with `--features vision`).
    #[arg(long)]
    camera: Option<String>,
    /// Write every camera frame as PNG plus one JSON line per frame into this folder
    /// (`--camera sift`).
    #[arg(long)]
    save_frames: Option<PathBuf>,
}

/// Runs `sightline demo`.
pub fn demo(args: DemoArgs) -> anyhow::Result<ExitCode> {
    init_logs(args.verbose);
    let speed = match args.speed.as_str() {
        "max" => None,
        s => {
            let v: f64 = s
                .parse()
                .with_context(|| format!("--speed {s:?} is not a number or \"max\""))?;
            anyhow::ensure!(v.is_finite() && v > 0.0, "--speed {v} must be > 0");
            Some(v)
        }
    };
    let opts = demo::DemoOptions {
        world: args.world.clone(),
        planner: parse_mode(&args.planner)?,
        seed: args.seed,
        speed,
        tlog: args.tlog,
        config: None,
        smoother: SmootherParams::default(),
        camera: args
            .camera
            .as_deref()
            .map(str::parse)
            .transpose()
            .with_context(|| format!("--camera {}", args.camera.as_deref().unwrap_or("")))?,
        save_frames: args.save_frames,
    };
    let report = demo::run(&opts)?;
    if let Some(dir) = &args.figures {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let world = sightline::sitl::world::World::load(&args.world)?;
        let path = dir.join(format!("demo-{}-{}.svg", report.world, args.planner));
        std::fs::write(&path, demo::figure(&report, &world))
            .with_context(|| format!("writing {}", path.display()))?;
        eprintln!("wrote {}", path.display());
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "sightline demo: world {}, planner {}, seed {}",
        report.world, args.planner, report.seed
    );
    println!();
    println!(
        "{:<10} {:>22} {:>20}",
        "candidate", "predicted sqrt-trace", "re-identified steps"
    );
    for (name, c) in &report.candidates {
        let mark = if *name == report.chosen {
            " <- chosen"
        } else {
            ""
        };
        println!(
            "{name:<10} {:>20.2} m {:>20}{mark}",
            c.predicted_sqrt_trace_m,
            c.reidentified_steps.len()
        );
    }
    let o = &report.outcome;
    println!();
    println!(
        "flown to the goal ({} re-uploads of the remaining plan)",
        o.reuploads
    );
    println!(
        "  estimated sqrt-trace at the goal   {:>7.2} m",
        o.final_sqrt_trace_m
    );
    println!(
        "  true distance from the goal        {:>7.2} m",
        o.true_goal_error_m
    );
    println!(
        "  true distance from its estimate    {:>7.2} m   (NEES {:.2}; 99 % bound 11.34)",
        o.true_estimate_error_m, o.nees
    );
    let t = &report.timings;
    println!(
        "  plan {:.1} ms, trigger -> MISSION_COUNT {:.1} ms, {:.1} s wall, {:.0}x real time",
        t.plan_ms, t.trigger_to_mission_count_ms, t.wall_s, t.speed_factor
    );
    let c = &report.camera;
    if c.front_end == "sift" {
        println!(
            "  camera sift: {} frames rendered, {} landmarks came into view: {} re-identified, \
             {} new tracks, {} wrong matches; largest view store {:.0} kB",
            c.frames_rendered,
            c.decisions,
            c.reidentified,
            c.new_tracks,
            c.wrong_matches,
            c.max_stored_bytes as f64 / 1024.0
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// `sightline replay`.
#[derive(clap::Args, Debug)]
pub struct ReplayArgs {
    /// The recorded flight.
    tlog: PathBuf,
    /// The configuration the flight ran with.
    #[arg(long, default_value = "config/sightline.toml")]
    config: PathBuf,
    /// A demo flight: the demo's configuration for this world (instead of --config).
    #[arg(long)]
    world: Option<PathBuf>,
    /// The planner's mode it ran with (default: the configuration's).
    #[arg(long)]
    planner: Option<String>,
    /// Print the decisions as JSON.
    #[arg(long)]
    json: bool,
}

/// Runs `sightline replay`.
pub fn replay(args: ReplayArgs) -> anyhow::Result<ExitCode> {
    init_logs(false);
    let config = match &args.world {
        Some(w) => demo::demo_config(&sightline::sitl::world::World::load(w)?, None)?,
        None => DaemonConfig::load(&args.config)?,
    };
    let mode = match &args.planner {
        Some(p) => parse_mode(p)?,
        None => config.planning.mode,
    };
    let r = replay::run(&args.tlog, &config, mode, SmootherParams::default())?;
    if args.json {
        let uploads: Vec<_> = r
            .uploads
            .iter()
            .map(|u| {
                serde_json::json!({
                    "revision": u.revision,
                    "first": u.first,
                    "reason": u.reason,
                    "waypoints_odom_m": u.waypoints.iter().map(|w| [w.p_world_m.x, w.p_world_m.y, w.p_world_m.z]).collect::<Vec<_>>(),
                })
            })
            .collect();
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "records": r.records, "inbound": r.inbound, "decisions": r.decisions, "uploads": uploads,
            }))?
        );
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "replayed {} records ({} inbound frames)",
        r.records, r.inbound
    );
    for d in &r.decisions {
        println!("{}", d.status_text);
        for c in &d.candidates {
            println!(
                "  {:<10} predicted {:.4} m, {} re-identified steps",
                c.name,
                c.predicted_sqrt_trace_m,
                c.reidentified_steps.len()
            );
        }
    }
    println!("{} uploads", r.uploads.len());
    Ok(ExitCode::SUCCESS)
}

//! `sightline sitl`: the built-in SITL, a simulated copter and world speaking MAVLink 2 like
//! ArduCopter.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use sightline::mav::transport::Endpoint;
use sightline::sitl::link::{self, SitlConfig};
use sightline::sitl::world::World;
use tokio_util::sync::CancellationToken;

/// Arguments.
#[derive(clap::Args, Debug)]
#[command(after_long_help = "\
ENDPOINTS
  udpout:HOST:PORT  send to HOST:PORT from an ephemeral port and answer whoever replies from it,
                    as ArduPilot's SITL does with its outputs: a client listening with
                    `udpin:HOST:PORT` (pymavlink) or `udpin://HOST:PORT` (MAVSDK) connects.
  udpin:HOST:PORT   bind HOST:PORT and answer every peer that sends to it (clients connect with
                    `udpout:HOST:PORT`).
  Each endpoint keeps a table of peers; telemetry goes to all of them, replies to the asker.

THE VEHICLE
  sysid 1, compid 1, ArduCopter 4.5 personality (modes STABILIZE 0, ALT_HOLD 2, AUTO 3, GUIDED 4,
  LOITER 5, RTL 6, LAND 9, BRAKE 17), GPS-denied: it flies on a drifting visual-odometry estimate
  (ODOMETRY, 30 Hz), reports ground truth as SIM_STATE and landmark detections as
  LANDMARK_OBSERVATION (id 43210, dialect mavlink/sightline.xml).

EXAMPLES
  sightline sitl --world sitl/worlds/one-landmark.toml --speed 10
  .venv/bin/python sitl/examples/fly_square.py --connect udpin:127.0.0.1:14550")]
pub struct SitlArgs {
    /// World file (sitl/worlds/NAME.toml), or random:SEED:N for a generated world.
    #[arg(long)]
    world: String,
    /// Speed factor: virtual seconds per wall second; 0 or "max" = as fast as possible.
    #[arg(long, default_value = "1")]
    speed: String,
    /// Seed of every random stream (default: the world's).
    #[arg(long)]
    seed: Option<u64>,
    /// Ground-station endpoint.
    #[arg(long, default_value = "udpout:127.0.0.1:14550")]
    gcs: String,
    /// Companion-computer endpoint ("none" to disable).
    #[arg(long, default_value = "udpin:127.0.0.1:14560")]
    companion: String,
    /// Write the ground truth to this TUM file (t x y z qx qy qz qw, world ENU, at the SIM_STATE rate).
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Request mission items with MISSION_REQUEST (#40) exactly as ArduPilot does.
    #[arg(long)]
    ardupilot_exact: bool,
    /// Stop after this much virtual time (s).
    #[arg(long)]
    max_time: Option<f64>,
    /// No links: fly the thesis route (SLAM leg, then T2) in-process as fast as possible, framing
    /// every message, and print the speed factor.
    #[arg(long)]
    bench: bool,
}

fn parse_speed(s: &str) -> anyhow::Result<Option<f64>> {
    if s == "max" {
        return Ok(None);
    }
    let v: f64 = s
        .parse()
        .with_context(|| format!("--speed {s:?} is not a number or \"max\""))?;
    anyhow::ensure!(
        v.is_finite() && v >= 0.0,
        "--speed {v} must be non-negative"
    );
    Ok(if v == 0.0 { None } else { Some(v) })
}

/// Runs the subcommand.
pub fn run(args: SitlArgs) -> anyhow::Result<ExitCode> {
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .try_init();
    let world = World::from_spec(&args.world).with_context(|| format!("--world {}", args.world))?;
    let speed = parse_speed(&args.speed)?;
    if args.bench {
        let seed = args.seed.unwrap_or(world.seed);
        let r = sightline::sitl::bench::run(&world, seed, args.max_time.unwrap_or(3600.0));
        println!(
            "sitl bench {}: {:.1} s virtual in {:.3} s wall = {:.0}x real time; {} frames ({} kB), \
             {} detections, items reached {:?}, final drift {:.2} m",
            world.name,
            r.virtual_s,
            r.wall_s,
            r.virtual_s / r.wall_s.max(1e-9),
            r.frames,
            r.bytes / 1000,
            r.detections,
            r.reached,
            r.final_drift_m
        );
        return Ok(ExitCode::SUCCESS);
    }
    let mut endpoints = vec![args.gcs.parse::<Endpoint>().context("--gcs")?];
    if args.companion != "none" {
        endpoints.push(args.companion.parse::<Endpoint>().context("--companion")?);
    }
    if let Some(t) = args.max_time {
        anyhow::ensure!(t.is_finite() && t > 0.0, "--max-time {t} must be positive");
    }
    let config = SitlConfig {
        seed: args.seed.unwrap_or(world.seed),
        world,
        speed,
        endpoints,
        truth: args.truth,
        ardupilot_exact: args.ardupilot_exact,
        max_time_s: args.max_time,
    };
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let report = rt.block_on(async move {
        let shutdown = CancellationToken::new();
        let stop = shutdown.clone();
        tokio::spawn(async move {
            // Ctrl-C or SIGTERM (how test harnesses stop it): stop at a safe point, flush.
            let mut term =
                tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()).ok();
            let term_fut = async {
                match term.as_mut() {
                    Some(t) => {
                        t.recv().await;
                    }
                    None => std::future::pending::<()>().await,
                }
            };
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term_fut => {}
            }
            stop.cancel();
        });
        link::run(config, shutdown).await
    })?;
    eprintln!(
        "sitl: flew {:.1} s of virtual time in {:.1} s ({:.1}x), {} frames out, {} in, {} dropped spans",
        report.virtual_s,
        report.wall_s,
        report.virtual_s / report.wall_s.max(1e-9),
        report.frames_out,
        report.frames_in,
        report.skipped_in
    );
    Ok(ExitCode::SUCCESS)
}

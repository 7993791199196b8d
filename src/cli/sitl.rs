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
ENDPOINTS (any number: --out repeatable, plus --gcs and --companion)
  udpout:HOST:PORT  send to HOST:PORT from an ephemeral port and answer whoever replies from it,
                    as ArduPilot's SITL does with its outputs: a client listening with
                    `udpin:HOST:PORT` (pymavlink) or `udpin://HOST:PORT` (MAVSDK) connects.
  udpin:HOST:PORT   bind HOST:PORT and answer every peer that sends to it (clients connect with
                    `udpout:HOST:PORT`); an address becomes a peer with its first good frame.
  tcpin:HOST:PORT   listen for TCP clients (several at once), as ArduPilot's SITL on 5760
                    (MAVProxy: --master tcp:HOST:PORT).
  Every peer is a channel with its own stream rates (SET_MESSAGE_INTERVAL, REQUEST_DATA_STREAM);
  frames are routed between peers as ArduPilot routes between its links; a UDP peer silent for
  10 s stops getting telemetry until it speaks again.

THE VEHICLE
  sysid 1, compid 1, ArduCopter 4.5 personality (modes STABILIZE 0, ALT_HOLD 2, AUTO 3, GUIDED 4,
  LOITER 5, RTL 6, LAND 9, BRAKE 17), GPS-denied: it flies on a drifting visual-odometry estimate
  (ODOMETRY, LOCAL_NED, 30 Hz), reports ground truth as SIM_STATE; the camera is component 100
  with its own HEARTBEAT and sends LANDMARK_OBSERVATION (id 43210, dialect crates/mavlink/definitions/sightline.xml).
  Without an origin at boot (the thesis worlds) it needs SET_GPS_GLOBAL_ORIGIN before AUTO.

SIGNING
  --signing-key FILE: FILE holds a passphrase; the key is its SHA-256 (MAVProxy's
  `signing setup PASSPHRASE`). Everything sent is signed; unsigned or badly signed frames are
  dropped and counted.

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
    /// Ground-station endpoint ("none" to disable).
    #[arg(long, default_value = "udpout:127.0.0.1:14550")]
    gcs: String,
    /// Companion-computer endpoint ("none" to disable).
    #[arg(long, default_value = "udpin:127.0.0.1:14560")]
    companion: String,
    /// A further endpoint (udpin:, udpout:, tcpin:); repeatable.
    #[arg(long = "out")]
    out: Vec<String>,
    /// File holding the MAVLink 2 signing passphrase.
    #[arg(long)]
    signing_key: Option<PathBuf>,
    /// Probability of losing a frame, each direction.
    #[arg(long, default_value_t = 0.0)]
    link_loss: f64,
    /// Probability of duplicating a frame, each direction.
    #[arg(long, default_value_t = 0.0)]
    link_duplicate: f64,
    /// Probability of holding a frame back behind later ones, each direction.
    #[arg(long, default_value_t = 0.0)]
    link_reorder: f64,
    /// One-way delay MEAN[:JITTER] in milliseconds, each direction.
    #[arg(long)]
    link_delay_ms: Option<String>,
    /// Probability of flipping a bit in a frame, each direction.
    #[arg(long, default_value_t = 0.0)]
    link_corrupt: f64,
    /// Cut every link START:DURATION wall seconds after start (all frames lost both ways).
    #[arg(long)]
    link_blackout: Option<String>,
    /// Schedule an odometry reset (VIO relocalisation) at this virtual time (s).
    #[arg(long)]
    odometry_reset_at: Option<f64>,
    /// Write the ground truth to this TUM file (t x y z qx qy qz qw, world ENU, at the SIM_STATE rate).
    #[arg(long)]
    truth: Option<PathBuf>,
    /// Request mission items with MISSION_REQUEST_INT (#51) instead of ArduPilot's
    /// MISSION_REQUEST (#40).
    #[arg(long)]
    request_int: bool,
    /// Kept for old scripts: #40 is the default now.
    #[arg(long, hide = true)]
    ardupilot_exact: bool,
    /// Stop after this much virtual time (s).
    #[arg(long)]
    max_time: Option<f64>,
    /// Who decides re-identification: `model` (the cone on ground truth; the world's
    /// `camera.front_end`, default) or `sift` (rendered images and OpenCV SIFT + RANSAC; a build
    /// with `--features vision`).
    #[arg(long)]
    camera: Option<String>,
    /// Write every camera frame as PNG plus one JSON line per frame into this folder
    /// (`--camera sift`; docs/sitl.md says what the lines hold).
    #[arg(long)]
    save_frames: Option<PathBuf>,
    /// No sockets: fly the thesis route (SLAM leg, then T2) in-process as fast as possible with
    /// two clients on impaired in-memory links, framing every message, and print the speed factor.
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

fn parse_delay(s: &str) -> anyhow::Result<(f64, f64)> {
    let (mean, jitter) = s.split_once(':').unwrap_or((s, "0"));
    let p = |v: &str| -> anyhow::Result<f64> {
        v.parse::<f64>()
            .with_context(|| format!("--link-delay-ms {s:?}: {v:?} is not a number"))
    };
    Ok((p(mean)? * 1e-3, p(jitter)? * 1e-3))
}

/// Reads a signing passphrase file (surrounding whitespace ignored) into the key.
fn signing_key(path: &std::path::Path) -> anyhow::Result<[u8; 32]> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("--signing-key {}", path.display()))?;
    let pass = text.trim();
    anyhow::ensure!(
        !pass.is_empty(),
        "--signing-key {}: the file holds no passphrase",
        path.display()
    );
    Ok(sightline::mav::frame::Signer::key_from_passphrase(pass))
}

/// Runs the subcommand.
pub fn run(args: SitlArgs) -> anyhow::Result<ExitCode> {
    use std::io::IsTerminal;
    // Colour only on a terminal: log files get plain text.
    let _ = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with_ansi(std::io::stderr().is_terminal())
        .with_writer(std::io::stderr)
        .try_init();
    let mut world =
        World::from_spec(&args.world).with_context(|| format!("--world {}", args.world))?;
    if let Some(c) = &args.camera {
        world.camera.front_end = c.parse().with_context(|| format!("--camera {c}"))?;
    }
    let speed = parse_speed(&args.speed)?;
    if args.bench {
        let seed = args.seed.unwrap_or(world.seed);
        let impair = sightline::sitl::impair::ImpairParams {
            loss: args.link_loss,
            duplicate: args.link_duplicate,
            reorder: args.link_reorder,
            corrupt: args.link_corrupt,
            ..Default::default()
        };
        impair.validate().map_err(anyhow::Error::msg)?;
        let r = sightline::sitl::bench::run(&world, seed, args.max_time.unwrap_or(3600.0), impair)?;
        println!(
            "sitl bench {} (2 clients, loss {:.0} %): {:.1} s virtual in {:.3} s wall = {:.0}x real \
             time; {} frames ({} kB), {} detections, items reached {:?}, final drift {:.2} m",
            world.name,
            args.link_loss * 100.0,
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
    let mut endpoints = Vec::new();
    if args.gcs != "none" {
        endpoints.push(args.gcs.parse::<Endpoint>().context("--gcs")?);
    }
    if args.companion != "none" {
        endpoints.push(args.companion.parse::<Endpoint>().context("--companion")?);
    }
    for o in &args.out {
        endpoints.push(
            o.parse::<Endpoint>()
                .with_context(|| format!("--out {o}"))?,
        );
    }
    anyhow::ensure!(
        !endpoints.is_empty(),
        "no endpoint: give --out, or keep --gcs / --companion"
    );
    let (delay_s, jitter_s) = match &args.link_delay_ms {
        Some(s) => parse_delay(s)?,
        None => (0.0, 0.0),
    };
    let impair = sightline::sitl::impair::ImpairParams {
        loss: args.link_loss,
        duplicate: args.link_duplicate,
        reorder: args.link_reorder,
        delay_s,
        jitter_s,
        corrupt: args.link_corrupt,
    };
    impair.validate().map_err(anyhow::Error::msg)?;
    if let Some(t) = args.odometry_reset_at {
        anyhow::ensure!(
            t.is_finite() && t >= 0.0,
            "--odometry-reset-at {t} must be a non-negative time"
        );
    }
    let signing_key = args.signing_key.as_deref().map(signing_key).transpose()?;
    let blackout_s = match &args.link_blackout {
        Some(s) => {
            let (a, b) = parse_delay(s).with_context(|| format!("--link-blackout {s}"))?;
            // parse_delay reads milliseconds; these are seconds.
            let (a, b) = (a * 1e3, b * 1e3);
            anyhow::ensure!(
                a >= 0.0 && b > 0.0,
                "--link-blackout {s}: START:DURATION, both in seconds, DURATION > 0"
            );
            Some((a, b))
        }
        None => None,
    };
    if let Some(t) = args.max_time {
        anyhow::ensure!(t.is_finite() && t > 0.0, "--max-time {t} must be positive");
    }
    let config = SitlConfig {
        seed: args.seed.unwrap_or(world.seed),
        world,
        speed,
        endpoints,
        truth: args.truth,
        ardupilot_exact: !args.request_int,
        max_time_s: args.max_time,
        signing_key,
        impair_in: impair,
        impair_out: impair,
        odometry_reset_at_s: args.odometry_reset_at,
        blackout_s,
        save_frames: args.save_frames,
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
        "sitl: flew {:.1} s of virtual time in {:.1} s ({:.1}x), {} frames out, {} in, {} dropped spans, \
         {} forwarded, {} unsigned/bad signature, {} lost to impairment",
        report.virtual_s,
        report.wall_s,
        report.virtual_s / report.wall_s.max(1e-9),
        report.frames_out,
        report.frames_in,
        report.skipped_in,
        report.forwarded,
        report.unsigned_rejected,
        report.impaired_lost
    );
    Ok(ExitCode::SUCCESS)
}

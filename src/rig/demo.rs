//! `sightline demo`: the SITL and the daemon in one process, real MAVLink frames both ways on a
//! virtual clock, faster than real time. The daemon flies the world's survey, plans at its end,
//! uploads the winner and flies it to the goal; the report compares its estimate with the
//! SITL's ground truth, which only this report reads.

use std::path::{Path, PathBuf};
use std::time::Instant;

use nalgebra::{Matrix3, Vector3};

use crate::daemon::DaemonError;
use crate::daemon::config::DaemonConfig;
use crate::daemon::engine::{Daemon, Framer, Out as DaemonOut, PipelineHost};
use crate::daemon::pipeline::{Decision, Input, Output, Pipeline};
use crate::daemon::session::Session;
use crate::daemon::tlog::TlogWriter;
use crate::estimation::smoother::SmootherParams;
use crate::mav::dialect::{DialectMessage, MavMessage};
use crate::mav::frame::{DecodeEvent, Frame, FrameDecoder, FrameEncoder};
use crate::perception::IdentificationMode;
use crate::rig::RigError;
use crate::sitl::appearance::FrontEndKind;
use crate::sitl::autopilot::{Autopilot, AutopilotOptions, Dest, Out};
use crate::sitl::front_end::FrontEnd;
use crate::sitl::impair::{ImpairParams, Impairer};
use crate::sitl::link::OutEncoder;
use crate::sitl::sim::TruthSample;
use crate::sitl::world::World;

/// The step of the virtual clock (µs).
const STEP_US: u64 = 10_000;
/// The vehicle hovers this long at the goal before the outcome is read (s).
pub const SETTLE_AT_GOAL_S: f64 = 3.0;
/// A demo flight that has not reached the goal by then has failed (virtual s).
const MAX_FLIGHT_S: f64 = 2_000.0;

/// How to run the demo.
#[derive(Clone, Debug)]
pub struct DemoOptions {
    /// The world file.
    pub world: PathBuf,
    /// The planner's identification mode.
    pub planner: IdentificationMode,
    /// The SITL's seed (noise, drift, detections); `None` = the world's.
    pub seed: Option<u64>,
    /// Virtual seconds per wall second; `None` = as fast as possible.
    pub speed: Option<f64>,
    /// Record the daemon's frames to this tlog.
    pub tlog: Option<PathBuf>,
    /// The daemon configuration to start from (the demo sets the world's goal, library and
    /// survey and turns autostart on).
    pub config: Option<PathBuf>,
    /// Smoother parameters.
    pub smoother: SmootherParams,
    /// Who decides re-identification in the SITL (`None` = the world's `camera.front_end`).
    pub camera: Option<FrontEndKind>,
    /// Write every camera frame as PNG plus a JSON line into this folder (`--camera sift`).
    pub save_frames: Option<PathBuf>,
}

/// What the SITL's camera front end did over the flight.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct CameraSummary {
    /// `model` (the cone on ground truth) or `sift` (rendered images, SIFT + RANSAC).
    pub front_end: String,
    /// Frames rendered (those a decision needed).
    pub frames_rendered: u64,
    /// Landmarks that came into view and went through the matcher.
    pub decisions: u64,
    /// … re-identified as their own landmark.
    pub reidentified: u64,
    /// … taken for another landmark (ground truth says so).
    pub wrong_matches: u64,
    /// … given a new track.
    pub new_tracks: u64,
    /// The largest descriptor store of any track (bytes).
    pub max_stored_bytes: usize,
    /// Renderer or matcher failures.
    pub errors: u64,
}

impl CameraSummary {
    fn of(front_end: &FrontEnd) -> CameraSummary {
        match front_end {
            FrontEnd::Model(_) => CameraSummary {
                front_end: "model".into(),
                ..CameraSummary::default()
            },
            #[cfg(feature = "vision")]
            FrontEnd::Sift(s) => {
                let st = s.stats();
                CameraSummary {
                    front_end: "sift".into(),
                    frames_rendered: st.frames_rendered,
                    decisions: st.decisions,
                    reidentified: st.reidentified,
                    wrong_matches: st.wrong_matches,
                    new_tracks: st.new_tracks,
                    max_stored_bytes: s.max_stored_bytes(),
                    errors: st.errors,
                }
            }
        }
    }
}

/// One candidate in the demo's table.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct DemoCandidate {
    /// Predicted `sqrt(tr Σ_pos)` at its end (m).
    pub predicted_sqrt_trace_m: f64,
    /// Look-ahead steps with a re-identification.
    pub reidentified_steps: Vec<usize>,
}

/// How the flight ended.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct DemoOutcome {
    /// `sqrt(tr Σ_pos)` of the estimate at the goal (m).
    pub final_sqrt_trace_m: f64,
    /// True distance of the vehicle from the goal (m).
    pub true_goal_error_m: f64,
    /// True distance of the vehicle from its own estimate (m).
    pub true_estimate_error_m: f64,
    /// `eᵀ Σ⁻¹ e` of the position error (3 degrees of freedom; 11.34 is the 99 % bound).
    pub nees: f64,
    /// Re-uploads of the remaining plan after a correction.
    pub reuploads: u64,
}

/// Timings.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct DemoTimings {
    /// Settle plus planner (wall ms).
    pub plan_ms: f64,
    /// Trigger received → first MISSION_COUNT sent (wall ms).
    pub trigger_to_mission_count_ms: f64,
    /// The whole demo (wall s).
    pub wall_s: f64,
    /// Virtual seconds flown per wall second.
    pub speed_factor: f64,
}

/// The demo's report (`--json` prints it).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct DemoReport {
    /// The world's name.
    pub world: String,
    /// The planner's mode.
    pub planner: IdentificationMode,
    /// The SITL's seed.
    pub seed: u64,
    /// The chosen candidate.
    pub chosen: String,
    /// Every candidate.
    pub candidates: std::collections::BTreeMap<String, DemoCandidate>,
    /// The outcome.
    pub outcome: DemoOutcome,
    /// Timings.
    pub timings: DemoTimings,
    /// The SITL's camera front end.
    pub camera: CameraSummary,
    /// The decision as the daemon logged it.
    #[serde(skip)]
    pub decision: Decision,
    /// Every upload the pipeline asked for, in order.
    #[serde(skip)]
    pub uploads: Vec<crate::daemon::pipeline::Upload>,
    /// Ground truth along the flight (world ENU), for figures.
    #[serde(skip)]
    pub truth_xy: Vec<[f64; 2]>,
    /// The mapped landmarks (map frame), for figures.
    #[serde(skip)]
    pub landmarks_xy: Vec<[f64; 2]>,
    /// The estimate at each keyframe (map frame), for figures.
    #[serde(skip)]
    pub estimate_xy: Vec<[f64; 2]>,
    /// Every few keyframes: the estimate and its horizontal position covariance (m²) from the
    /// final smoother's marginals, for figures.
    #[serde(skip)]
    pub ellipses_xy: Vec<PositionEllipse>,
    /// Keyframes (estimate, map frame) where a landmark came back under a track id it had
    /// before, after a gap: the re-identifications that closed loops, for figures.
    #[serde(skip)]
    pub reidentified_xy: Vec<[f64; 2]>,
}

/// Keyframes apart that make a sighting of a known track a re-identification rather than the
/// same pass (10 keyframes = 20 m at the default spacing).
const REID_GAP_KEYFRAMES: u64 = 10;

/// The keyframes where a landmark was seen again under its track id after at least
/// [`REID_GAP_KEYFRAMES`] without it.
fn reidentifications(p: &Pipeline) -> Vec<[f64; 2]> {
    let mapper = p.mapper();
    let est = mapper.smoother().estimate();
    let mut at = std::collections::BTreeSet::new();
    for l in mapper.preserved().landmarks() {
        let mut poses: Vec<u64> = mapper
            .preserved()
            .poses(l)
            .iter()
            .map(|k| k.index)
            .collect();
        poses.sort_unstable();
        at.extend(
            poses
                .windows(2)
                .filter(|w| w[1] - w[0] >= REID_GAP_KEYFRAMES)
                .map(|w| w[1]),
        );
    }
    at.into_iter()
        .filter_map(|i| {
            est.get::<crate::estimation::UavPose>(crate::estimation::Key::pose(i))
                .ok()
        })
        .map(|u| [u.p_world.x, u.p_world.y])
        .collect()
}

/// A keyframe's estimate (map frame, m) and horizontal position covariance (m²).
pub type PositionEllipse = ([f64; 2], [[f64; 2]; 2]);

/// About 30 keyframes along the flight with their marginal horizontal covariance.
fn ellipses(p: &mut Pipeline) -> Result<Vec<PositionEllipse>, RigError> {
    let n = p.mapper().num_keyframes() as u64;
    let every = (n / 30).max(1);
    let mut out = Vec::new();
    for i in (0..n).step_by(every as usize) {
        let key = crate::estimation::Key::pose(i);
        let Ok(u) = p
            .mapper()
            .smoother()
            .estimate()
            .get::<crate::estimation::UavPose>(key)
        else {
            continue;
        };
        let c = [u.p_world.x, u.p_world.y];
        let cov = p.mapper_mut().position_covariance(key)?;
        out.push((c, [[cov[(0, 0)], cov[(0, 1)]], [cov[(1, 0)], cov[(1, 1)]]]));
    }
    Ok(out)
}

/// The daemon configuration the demo runs for `world`: the shipped file (or `base`) with the
/// world's goal, its candidate library and survey, autostart on.
pub fn demo_config(world: &World, base: Option<&Path>) -> Result<DaemonConfig, RigError> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
    let mut cfg = match base {
        Some(p) => DaemonConfig::load(p)?,
        None => DaemonConfig::load(&root.join("sightline.toml")).or_else(|_| {
            DaemonConfig::from_toml(
                "config/sightline.toml (built in)",
                crate::daemon::config::DEFAULT_TOML,
                &root,
            )
        })?,
    };
    cfg.planning.goal_m = [world.goal_world.x, world.goal_world.y, world.goal_world.z];
    cfg.planning.library = PathBuf::from(format!("candidates/{}.toml", world.name));
    cfg.survey.mission = Some(PathBuf::from(format!(
        "missions/{}-survey.waypoints",
        world.name
    )));
    cfg.survey.autostart = true;
    let (lat, lon, alt) = world.origin.to_geodetic(&Vector3::zeros());
    cfg.origin.lat_deg = lat;
    cfg.origin.lon_deg = lon;
    cfg.origin.alt_m = alt;
    cfg.validate("demo configuration")?;
    Ok(cfg)
}

fn decode_all(dec: &mut FrameDecoder, bytes: &[u8]) -> Vec<Frame> {
    dec.decode_datagram(bytes)
        .into_iter()
        .filter_map(|e| match e {
            DecodeEvent::Frame(f) => Some(*f),
            _ => None,
        })
        .collect()
}

/// The pipeline inline, timed for the demo's report and `bench daemon` (wall ms per odometry
/// sample and per plan, when the last plan began), keeping the latest odometry sample.
struct TimedPipeline {
    /// The pipeline.
    pub pipeline: Pipeline,
    odometry_ms: Vec<f64>,
    plan_ms: Vec<f64>,
    plan_started: Option<Instant>,
    last_odometry: Option<crate::mav::adapter::OdometrySample>,
}

impl PipelineHost for TimedPipeline {
    fn submit(&mut self, input: Input) -> Vec<Output> {
        let t0 = Instant::now();
        let (is_odometry, is_plan) = match &input {
            Input::Odometry(s) => {
                self.last_odometry = Some((**s).clone());
                (true, false)
            }
            Input::Plan { .. } => {
                self.plan_started = Some(t0);
                (false, true)
            }
            _ => (false, false),
        };
        let outs = self.pipeline.handle(input);
        let ms = t0.elapsed().as_secs_f64() * 1e3;
        if is_odometry {
            self.odometry_ms.push(ms);
        }
        if is_plan {
            self.plan_ms.push(ms);
        }
        outs
    }
}

/// The daemon side of an in-process flight: the daemon (its pipeline inline, timed), the
/// framer, the decoder, the tlog, and what the reports read.
pub struct DaemonSide {
    daemon: Daemon<TimedPipeline>,
    framer: Framer,
    dec: FrameDecoder,
    tlog: Option<TlogWriter>,
    /// Decisions taken, in order.
    pub decisions: Vec<Decision>,
    /// Every upload the pipeline asked for (revision, waypoints in the odometry frame).
    pub uploads: Vec<crate::daemon::pipeline::Upload>,
    /// Wall ms of each plan (settle + planner).
    pub plan_ms: Vec<f64>,
    /// Wall ms from a trigger to the first MISSION_COUNT after it.
    pub trigger_to_count_ms: Vec<f64>,
    trigger_started: Option<Instant>,
    /// Wall ms the pipeline took on each odometry sample (keyframe updates included).
    pub odometry_ms: Vec<f64>,
    /// The latest odometry sample seen.
    pub last_odometry: Option<crate::mav::adapter::OdometrySample>,
    /// The session's HEARTBEATs as it emits them, before any link (virtual clock).
    pub heartbeats_sent: HeartbeatWatch,
}

impl DaemonSide {
    /// A daemon for `cfg`.
    pub fn new(
        cfg: &DaemonConfig,
        mode: IdentificationMode,
        smoother: SmootherParams,
        tlog: Option<&Path>,
    ) -> Result<Self, RigError> {
        let (session, pipeline) = crate::daemon::engine::load(cfg, mode, smoother)?;
        let host = TimedPipeline {
            pipeline,
            odometry_ms: Vec::new(),
            plan_ms: Vec::new(),
            plan_started: None,
            last_odometry: None,
        };
        Ok(DaemonSide {
            daemon: Daemon::new(session, host),
            framer: Framer::default(),
            dec: FrameDecoder::new(),
            tlog: tlog.map(TlogWriter::create).transpose()?,
            decisions: Vec::new(),
            uploads: Vec::new(),
            plan_ms: Vec::new(),
            trigger_to_count_ms: Vec::new(),
            trigger_started: None,
            odometry_ms: Vec::new(),
            last_odometry: None,
            heartbeats_sent: HeartbeatWatch::default(),
        })
    }

    /// The protocol state machine.
    pub fn session(&self) -> &Session {
        self.daemon.session()
    }

    /// The protocol state machine, mutably (a soak restarts the survey).
    pub fn session_mut(&mut self) -> &mut Session {
        self.daemon.session_mut()
    }

    /// Estimation and planning.
    pub fn pipeline(&self) -> &Pipeline {
        &self.daemon.host().pipeline
    }

    /// Estimation and planning, mutably (marginals for reports).
    pub fn pipeline_mut(&mut self) -> &mut Pipeline {
        &mut self.daemon.host_mut().pipeline
    }

    /// The session and the pipeline (a soak measures what each holds).
    pub fn into_parts(self) -> (Session, Pipeline) {
        let (session, host) = self.daemon.into_parts();
        (session, host.pipeline)
    }

    /// Feeds received bytes; returns the bytes to send back.
    pub fn receive(&mut self, bytes: &[u8], now_us: u64) -> Result<Vec<Vec<u8>>, RigError> {
        let mut out = Vec::new();
        for f in decode_all(&mut self.dec, bytes) {
            if let Some(t) = self.tlog.as_mut() {
                t.write(now_us, &f.to_bytes())?;
            }
            let outs = self.daemon.on_frame(now_us, &f);
            out.extend(self.emit(outs, now_us)?);
        }
        Ok(out)
    }

    /// Advances the daemon's timers.
    pub fn tick(&mut self, now_us: u64) -> Result<Vec<Vec<u8>>, RigError> {
        let outs = self.daemon.on_tick(now_us);
        self.emit(outs, now_us)
    }

    /// Records what the daemon answered and frames what it sends.
    fn emit(&mut self, outs: Vec<DaemonOut>, now_us: u64) -> Result<Vec<Vec<u8>>, RigError> {
        let host = self.daemon.host_mut();
        self.odometry_ms.append(&mut host.odometry_ms);
        self.plan_ms.append(&mut host.plan_ms);
        if let Some(t0) = host.plan_started.take() {
            self.trigger_started = Some(t0);
        }
        if let Some(s) = host.last_odometry.take() {
            self.last_odometry = Some(s);
        }
        let own = self.daemon.own();
        let mut out = Vec::with_capacity(outs.len());
        for o in outs {
            let m = match o {
                DaemonOut::Send(m) => m,
                DaemonOut::Answer(Output::Decision(d)) => {
                    self.decisions.push(*d);
                    continue;
                }
                DaemonOut::Answer(Output::Upload(u)) => {
                    self.uploads.push(u);
                    continue;
                }
                DaemonOut::Answer(_) => continue,
            };
            if let (Some(t0), DialectMessage::Standard(MavMessage::MISSION_COUNT(_))) =
                (self.trigger_started, &m)
            {
                self.trigger_to_count_ms
                    .push(t0.elapsed().as_secs_f64() * 1e3);
                self.trigger_started = None;
            }
            if let DialectMessage::Standard(MavMessage::HEARTBEAT(_)) = &m {
                self.heartbeats_sent.record(now_us);
            }
            let b = self.framer.encode(own, &m).map_err(|e| DaemonError::Link {
                endpoint: "in-process".into(),
                message: e.to_string(),
            })?;
            if let Some(t) = self.tlog.as_mut() {
                t.write(now_us, &b)?;
            }
            out.push(b);
        }
        Ok(out)
    }

    /// What the daemon's frame decoder dropped (bad CRC, truncated, garbage, unknown ids).
    pub fn decode_stats(&self) -> &crate::mav::frame::DecodeStats {
        self.dec.stats()
    }

    /// Flushes the tlog.
    pub fn finish(&mut self) -> Result<(), RigError> {
        if let Some(t) = self.tlog.as_mut() {
            t.flush()?;
        }
        Ok(())
    }
}

/// What a fault hook may do with a message from the SITL to the daemon.
pub type Hook<'a> = dyn FnMut(&mut Out, u64) -> bool + 'a;

/// The two directions of an impaired in-process link (the SITL's [`Impairer`], seeded).
#[derive(Debug)]
pub struct FlightLink {
    /// SITL → daemon.
    pub to_daemon: Impairer<Vec<u8>>,
    /// Daemon → SITL.
    pub to_sitl: Impairer<Vec<u8>>,
}

/// Gaps in a heartbeat on the virtual clock: the daemon's as it emits it, or as the SITL
/// receives it.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct HeartbeatWatch {
    /// Heartbeats received.
    pub count: u64,
    /// Virtual time of the last one (µs).
    pub last_us: Option<u64>,
    /// The longest gap between two of them (µs).
    pub max_gap_us: u64,
}

impl HeartbeatWatch {
    /// One heartbeat at `now_us`.
    pub fn record(&mut self, now_us: u64) {
        if let Some(l) = self.last_us {
            self.max_gap_us = self.max_gap_us.max(now_us.saturating_sub(l));
        }
        self.last_us = Some(now_us);
        self.count += 1;
    }

    /// The longest gap so far, counting the silence since the last one up to `now_us` (s).
    pub fn max_gap_s(&self, now_us: u64) -> f64 {
        let open = self.last_us.map_or(now_us, |l| now_us.saturating_sub(l));
        self.max_gap_us.max(open) as f64 * 1e-6
    }
}

/// The SITL and the daemon wired in one process: real frames both ways on a virtual clock.
pub struct Flight {
    /// The simulated vehicle.
    pub ap: Autopilot,
    /// The daemon.
    pub daemon: DaemonSide,
    wire: OutEncoder,
    sitl_dec: FrameDecoder,
    /// Virtual time (µs).
    pub now_us: u64,
    /// Ground truth (world ENU) at the SIM_STATE rate.
    pub truth_xy: Vec<[f64; 2]>,
    /// Loss, duplication and reordering between the two (none unless [`Self::impair`] was
    /// called).
    pub link: Option<FlightLink>,
    /// The daemon's heartbeat as the SITL hears it.
    pub heartbeats: HeartbeatWatch,
    daemon_compid: u8,
}

impl Flight {
    /// A flight of `world` with seed `seed` and the daemon configured by `cfg`.
    pub fn new(
        world: &World,
        seed: u64,
        cfg: &DaemonConfig,
        mode: IdentificationMode,
        smoother: SmootherParams,
        tlog: Option<&Path>,
    ) -> Result<Self, RigError> {
        Ok(Flight {
            ap: Autopilot::new(
                world.clone(),
                seed,
                AutopilotOptions {
                    ardupilot_exact: true,
                    speedup: 0.0,
                },
            )?,
            daemon: DaemonSide::new(cfg, mode, smoother, tlog)?,
            wire: OutEncoder::new(),
            sitl_dec: FrameDecoder::new(),
            now_us: 0,
            truth_xy: Vec::new(),
            link: None,
            heartbeats: HeartbeatWatch::default(),
            daemon_compid: cfg.link.compid,
        })
    }

    /// Puts `params` on both directions of the link, each direction its own random stream
    /// from `seed` (as `sightline sitl --link-loss …` does on its sockets).
    pub fn impair(&mut self, params: ImpairParams, seed: u64) {
        self.link = Some(FlightLink {
            to_daemon: Impairer::new(params, seed ^ 0x2222),
            to_sitl: Impairer::new(params, seed ^ 0x1111),
        });
    }

    /// Passes datagrams through one direction of the link: what is due now (these, unless lost
    /// or held back, and any held back earlier that are due).
    fn through(&mut self, to_sitl: bool, batch: Vec<Vec<u8>>) -> Vec<Vec<u8>> {
        let Some(link) = self.link.as_mut() else {
            return batch;
        };
        let now_s = self.now_us as f64 * 1e-6;
        let imp = if to_sitl {
            &mut link.to_sitl
        } else {
            &mut link.to_daemon
        };
        for d in batch {
            imp.push(d, now_s);
        }
        imp.pop_due(now_s)
    }

    /// Frames `msg` from `sender` to the daemon (a ground station, a fault), returning what the
    /// daemon sends to the vehicle in answer.
    pub fn inject(&mut self, msg: &DialectMessage, sender: (u8, u8)) -> Result<(), RigError> {
        let mut enc = FrameEncoder::new(sender.0, sender.1);
        let b = enc.encode(msg).map_err(|e| DaemonError::Link {
            endpoint: "in-process".into(),
            message: e.to_string(),
        })?;
        let to_sitl = self.daemon.receive(&b, self.now_us)?;
        self.deliver(to_sitl, &mut |_, _| true)
    }

    fn deliver(&mut self, to_sitl: Vec<Vec<u8>>, hook: &mut Hook<'_>) -> Result<(), RigError> {
        let now_s = self.now_us as f64 * 1e-6;
        let mut to_sitl = self.through(true, to_sitl);
        while !to_sitl.is_empty() {
            for b in &to_sitl {
                for f in decode_all(&mut self.sitl_dec, b) {
                    if f.header.compid == self.daemon_compid
                        && matches!(
                            f.message,
                            Ok(DialectMessage::Standard(MavMessage::HEARTBEAT(_)))
                        )
                    {
                        self.heartbeats.record(self.now_us);
                    }
                    self.ap.on_frame(Dest::Peer(0), &f, now_s);
                }
            }
            let mut to_daemon = Vec::new();
            for (_, mut o) in self.ap.take_out() {
                if hook(&mut o, self.now_us)
                    && let Some(b) = self.wire.encode(&o)
                {
                    to_daemon.push(b);
                }
            }
            let mut replies = Vec::new();
            for b in self.through(false, to_daemon) {
                replies.extend(self.daemon.receive(&b, self.now_us)?);
            }
            to_sitl = self.through(true, replies);
        }
        Ok(())
    }

    /// Advances one step of the virtual clock; `hook` sees (and may change or drop, by
    /// returning false) every message from the SITL to the daemon.
    pub fn step(&mut self, hook: &mut Hook<'_>) -> Result<(), RigError> {
        self.now_us += STEP_US;
        let now_s = self.now_us as f64 * 1e-6;
        let (mut outs, truths) = self.ap.advance_to(self.now_us);
        outs.extend(self.ap.tick_link(now_s));
        for t in &truths {
            self.truth_xy.push([t.p_world.x, t.p_world.y]);
        }
        let mut to_daemon = Vec::new();
        for (d, mut o) in outs {
            if matches!(d, Dest::All | Dest::Peer(0))
                && hook(&mut o, self.now_us)
                && let Some(b) = self.wire.encode(&o)
            {
                to_daemon.push(b);
            }
        }
        let mut to_sitl = Vec::new();
        for b in self.through(false, to_daemon) {
            to_sitl.extend(self.daemon.receive(&b, self.now_us)?);
        }
        to_sitl.extend(self.daemon.tick(self.now_us)?);
        self.deliver(to_sitl, hook)
    }

    /// Steps until the plan has been flown to its last item and the vehicle has hovered there
    /// for a few seconds, or `max_s` of virtual time passed; returns the truth then.
    pub fn fly_to_goal(
        &mut self,
        max_s: f64,
        pace: Option<f64>,
        hook: &mut Hook<'_>,
    ) -> Result<Option<TruthSample>, RigError> {
        let wall = Instant::now();
        let mut done_at_us: Option<u64> = None;
        while (self.now_us as f64) * 1e-6 < max_s {
            if let Some(s) = pace {
                let due = std::time::Duration::from_secs_f64(self.now_us as f64 * 1e-6 / s);
                if let Some(wait) = due.checked_sub(wall.elapsed()) {
                    std::thread::sleep(wait);
                }
            }
            self.step(hook)?;
            if self.daemon.session().stats().plan_complete && done_at_us.is_none() {
                done_at_us = Some(self.now_us);
            }
            if let Some(t) = done_at_us
                && self.now_us >= t + (SETTLE_AT_GOAL_S * 1e6) as u64
            {
                return Ok(Some(self.ap.sim().truth()));
            }
        }
        Ok(None)
    }
}

/// Runs the demo.
pub fn run(opts: &DemoOptions) -> Result<DemoReport, RigError> {
    let mut world = World::load(&opts.world)?;
    if let Some(kind) = opts.camera {
        world.camera.front_end = kind;
    }
    let seed = opts.seed.unwrap_or(world.seed);
    let cfg = demo_config(&world, opts.config.as_deref())?;
    let mut flight = Flight::new(
        &world,
        seed,
        &cfg,
        opts.planner,
        opts.smoother.clone(),
        opts.tlog.as_deref(),
    )?;
    if let Some(dir) = &opts.save_frames {
        flight.ap.camera_mut().save_frames(dir.clone())?;
    }
    let wall = Instant::now();
    let last_truth = flight.fly_to_goal(MAX_FLIGHT_S, opts.speed, &mut |_, _| true)?;
    let camera = CameraSummary::of(flight.ap.sim().camera());
    let now_us = flight.now_us;
    let truth_xy = std::mem::take(&mut flight.truth_xy);
    let mut daemon = flight.daemon;
    daemon.finish()?;
    let wall_s = wall.elapsed().as_secs_f64();
    let decision = daemon
        .decisions
        .first()
        .cloned()
        .ok_or_else(|| DaemonError::Config {
            file: opts.world.display().to_string(),
            message: format!("the demo took no decision in {MAX_FLIGHT_S} s of flight"),
        })?;
    let truth = last_truth.ok_or_else(|| DaemonError::Config {
        file: opts.world.display().to_string(),
        message: format!("the demo did not reach the goal in {MAX_FLIGHT_S} s of flight"),
    })?;
    let mapper = daemon.pipeline_mut().mapper_mut();
    let cov: Matrix3<f64> = mapper.current_position_covariance()?;
    let odom_now = daemon
        .last_odometry
        .as_ref()
        .map(|s| s.p_world_m)
        .unwrap_or_default();
    let est = daemon.pipeline().correction().odom_to_map(&odom_now);
    let e = truth.p_world - est;
    let nees = cov
        .try_inverse()
        .map(|i| (e.transpose() * i * e)[(0, 0)])
        .unwrap_or(f64::NAN);
    let goal = Vector3::from(cfg.planning.goal_m);
    let estimate_xy = keyframe_track(daemon.pipeline());
    let ellipses_xy = ellipses(daemon.pipeline_mut())?;
    let reidentified_xy = reidentifications(daemon.pipeline());
    let estimate = daemon.pipeline().mapper().smoother().estimate();
    let landmarks_xy = estimate
        .iter()
        .filter(|(k, _)| !k.is_pose())
        .filter_map(|(k, _)| estimate.get::<crate::estimation::Point3>(k).ok())
        .map(|p| [p.0.x, p.0.y])
        .collect();
    Ok(DemoReport {
        world: world.name.clone(),
        planner: opts.planner,
        seed,
        chosen: decision.chosen.clone(),
        candidates: decision
            .candidates
            .iter()
            .map(|c| {
                (
                    c.name.clone(),
                    DemoCandidate {
                        predicted_sqrt_trace_m: c.predicted_sqrt_trace_m,
                        reidentified_steps: c.reidentified_steps.clone(),
                    },
                )
            })
            .collect(),
        outcome: DemoOutcome {
            final_sqrt_trace_m: cov.trace().max(0.0).sqrt(),
            true_goal_error_m: (truth.p_world - goal).norm(),
            true_estimate_error_m: e.norm(),
            nees,
            reuploads: daemon.session().stats().reuploads,
        },
        timings: DemoTimings {
            plan_ms: daemon.plan_ms.first().copied().unwrap_or(f64::NAN),
            trigger_to_mission_count_ms: daemon
                .trigger_to_count_ms
                .first()
                .copied()
                .unwrap_or(f64::NAN),
            wall_s,
            speed_factor: now_us as f64 * 1e-6 / wall_s,
        },
        camera,
        decision,
        uploads: daemon.uploads.clone(),
        truth_xy,
        estimate_xy,
        landmarks_xy,
        ellipses_xy,
        reidentified_xy,
    })
}

fn keyframe_track(p: &Pipeline) -> Vec<[f64; 2]> {
    let est = p.mapper().smoother().estimate();
    (0..p.mapper().num_keyframes() as u64)
        .filter_map(|i| {
            est.get::<crate::estimation::UavPose>(crate::estimation::Key::pose(i))
                .ok()
        })
        .map(|u| [u.p_world.x, u.p_world.y])
        .collect()
}

/// The demo's figure: the flown path (truth), the estimate, the landmarks, the goal.
pub fn figure(report: &DemoReport, world: &World) -> String {
    use crate::scenario::svg::{Ellipse, Line, Markers, Plot, Shape};
    let mut plot = Plot::new(
        format!(
            "sightline demo: {} ({:?}), chose {}",
            report.world, report.planner, report.chosen
        ),
        "east (m)",
        "north (m)",
    );
    plot.equal_aspect = true;
    plot.subtitle = Some(format!(
        "goal error {:.2} m (true), estimate error {:.2} m, final sqrt-trace {:.2} m",
        report.outcome.true_goal_error_m,
        report.outcome.true_estimate_error_m,
        report.outcome.final_sqrt_trace_m
    ));
    plot.lines.push(Line {
        label: Some("true path".into()),
        points: report.truth_xy.iter().map(|p| (p[0], p[1])).collect(),
        color: "#444444".into(),
        width: 1.5,
        dash: None,
    });
    plot.lines.push(Line {
        label: Some("estimate (keyframes)".into()),
        points: report.estimate_xy.iter().map(|p| (p[0], p[1])).collect(),
        color: "#1f77b4".into(),
        width: 1.5,
        dash: Some("5,3".into()),
    });
    plot.ellipses = report
        .ellipses_xy
        .iter()
        .map(|(c, cov)| Ellipse {
            center: (c[0], c[1]),
            covariance: *cov,
            sigmas: 3.0,
            color: "#1f77b4".into(),
        })
        .collect();
    plot.ellipse_label = Some("3σ (final marginals)".into());
    plot.markers.push(Markers {
        label: Some("re-identified".into()),
        points: report
            .reidentified_xy
            .iter()
            .map(|p| (p[0], p[1]))
            .collect(),
        shape: Shape::Circle,
        color: "#ff7f0e".into(),
        size: 6.0,
    });
    plot.markers.push(Markers {
        label: Some("landmarks".into()),
        points: world
            .landmarks
            .iter()
            .map(|l| (l.p_world.x, l.p_world.y))
            .collect(),
        shape: Shape::Square,
        color: "#2ca02c".into(),
        size: 8.0,
    });
    plot.markers.push(Markers {
        label: Some("goal".into()),
        points: vec![(world.goal_world.x, world.goal_world.y)],
        shape: Shape::Cross,
        color: "#d62728".into(),
        size: 10.0,
    });
    plot.render()
}

//! `sightline soak`: a long flight under a bad link. The SITL and the daemon of the demo
//! ([`Flight`]) fly survey → plan → fly-to-goal cycles, one after the other, in one process on
//! the virtual clock, for hours of simulated time, with loss, duplication and reordering on the
//! link (the SITL's [`ImpairParams`], seeded), odometry resets (the SITL's
//! [`OdometryFaults`]) and camera-feed dropouts (LANDMARK_OBSERVATION withheld) at seeded times.
//! One daemon and one vehicle fly the whole soak, so the map grows across cycles as it would on
//! a companion computer that is never restarted. Each cycle runs under `catch_unwind`; every
//! count in the report is a counter of the code path it names (session, mapper, decoder, link,
//! fault hook), never derived.
//!
//! Memory is sampled by a callback (the binary reads `/proc`), so this module reads no clock
//! but the wall time it reports and does no I/O of its own.

use std::cell::Cell;
use std::collections::BTreeMap;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::PathBuf;
use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::daemon::DaemonError;
use crate::daemon::qgc_wpl;
use crate::daemon::session::{Autostart, MissionKind};
use crate::estimation::smoother::SmootherParams;
use crate::mav::dialect::{COMMAND_LONG_DATA, MavCmd, MavMessage, MavMissionType};
use crate::perception::IdentificationMode;
use crate::rig::RigError;
use crate::rig::demo::{Flight, SETTLE_AT_GOAL_S, demo_config};
use crate::sitl::autopilot::{OdometryFaults, Out};
use crate::sitl::impair::ImpairParams;
use crate::sitl::world::World;

/// The ground station's ids when the soak, as an operator would, asks the daemon to plan again.
const GCS: (u8, u8) = (255, 190);
/// Memory growth is measured from this simulated minute on (the first minutes allocate the
/// pools, buffers and the planner's working set once).
const RSS_BASE_MINUTE: u64 = 10;

/// Which resident-memory figure the soak asks its sampler for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Rss {
    /// The peak so far (VmHWM).
    Peak,
    /// Resident now (VmRSS).
    Current,
    /// Live heap: bytes allocated and not yet freed, as the binary's counting global allocator
    /// sees them (`None` where there is none, e.g. a test).
    Heap,
}

/// How to run the soak.
#[derive(Clone, Debug)]
pub struct SoakOptions {
    /// The world file.
    pub world: PathBuf,
    /// Simulated minutes to fly.
    pub minutes: f64,
    /// The link's impairment, both directions.
    pub link: ImpairParams,
    /// Seed of everything: the SITL, the link, the fault times, each cycle's survey.
    pub seed: u64,
    /// Mean interval between odometry resets (simulated s; each drawn ±25 % from the seed).
    pub reset_every_s: f64,
    /// Mean interval between camera-feed dropouts (simulated s, ±25 %).
    pub dropout_every_s: f64,
    /// How long each dropout lasts (simulated s).
    pub dropout_s: f64,
    /// A cycle that has not reached its goal after this long is abandoned and the next starts.
    pub cycle_timeout_s: f64,
    /// The survey's planning point moves by up to this much east and north each cycle (m).
    pub survey_jitter_m: f64,
    /// The daemon's heartbeat rate; `None` keeps the configuration's.
    pub heartbeat_hz: Option<f64>,
    /// The planner's identification mode.
    pub planner: IdentificationMode,
    /// Smoother parameters.
    pub smoother: SmootherParams,
}

impl SoakOptions {
    /// The defaults of `sightline soak` for `world`: 120 minutes, 5 % loss, duplication and
    /// reordering, a reset every 10 minutes, a 30 s feed dropout every 5 minutes.
    pub fn new(world: PathBuf) -> Self {
        SoakOptions {
            world,
            minutes: 120.0,
            link: ImpairParams {
                loss: 0.05,
                duplicate: 0.05,
                reorder: 0.05,
                ..ImpairParams::default()
            },
            seed: 1,
            reset_every_s: 600.0,
            dropout_every_s: 300.0,
            dropout_s: 30.0,
            cycle_timeout_s: 900.0,
            survey_jitter_m: 15.0,
            heartbeat_hz: None,
            planner: IdentificationMode::Viewpoint,
            smoother: SmootherParams::default(),
        }
    }

    /// Checks the values; the message names the option and the value.
    pub fn validate(&self) -> Result<(), String> {
        self.link.validate()?;
        let positive = [
            ("--minutes", self.minutes),
            ("--reset-every", self.reset_every_s),
            ("--dropout-every", self.dropout_every_s),
            ("cycle_timeout_s", self.cycle_timeout_s),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} {v} must be a positive number"));
            }
        }
        if !(self.dropout_s.is_finite() && self.dropout_s >= 0.0) {
            return Err(format!(
                "--dropout-length {} must be non-negative",
                self.dropout_s
            ));
        }
        if !(self.survey_jitter_m.is_finite() && self.survey_jitter_m >= 0.0) {
            return Err(format!(
                "survey_jitter_m {} must be non-negative",
                self.survey_jitter_m
            ));
        }
        if let Some(hz) = self.heartbeat_hz
            && !(hz.is_finite() && hz > 0.0 && hz <= 50.0)
        {
            return Err(format!("--heartbeat-hz {hz} must lie in (0, 50]"));
        }
        Ok(())
    }
}

/// Mission uploads over the soak (the session's counters).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct SoakUploads {
    /// Uploads started.
    pub attempted: u64,
    /// Accepted by the vehicle.
    pub completed: u64,
    /// Uploads that needed at least one item or count sent again (a time-out or re-request).
    pub retried: u64,
}

/// Figures the table prints beside the JSON keys.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SoakDetails {
    /// Cycles abandoned at the cycle time-out.
    pub cycles_timed_out: u64,
    /// Times the soak acted as an operator: a survey flown again after its upload or start
    /// failed, or MAV_CMD_USER_1 after the plan's first upload failed.
    pub operator_retries: u64,
    /// Uploads that failed (error ACK or time-out after the retries).
    pub uploads_failed: u64,
    /// Items or counts sent again.
    pub upload_resends: u64,
    /// Re-uploads of the remaining plan after a correction.
    pub reuploads: u64,
    /// Times the autopilot's heartbeat was lost (the daemon's count).
    pub link_losses: u64,
    /// Odometry resets that fired.
    pub odometry_resets: u64,
    /// Camera-feed dropouts that began.
    pub feed_dropouts: u64,
    /// Keyframes and landmarks in the map(s) at the end.
    pub keyframes: u64,
    /// See `keyframes`.
    pub landmarks: u64,
    /// Heartbeats the daemon emitted (its session, before the link).
    pub heartbeats_sent: u64,
    /// Heartbeats of the daemon the SITL received.
    pub heartbeats_received: u64,
    /// Decisions by chosen candidate.
    pub chosen: BTreeMap<String, u64>,
    /// Simulated duration of each completed cycle (s).
    pub cycle_s: Vec<f64>,
    /// Each panic's message.
    pub panic_messages: Vec<String>,
    /// Simulated seconds per wall second.
    pub speed_factor: f64,
    /// Resident memory at minute 10 (MB, freed heap handed back first): the base of the
    /// growth the end's figures are compared with.
    pub rss_base_mb: Option<f64>,
    /// Resident memory at the end (MB), then how much of it dropping the SITL and then the
    /// daemon (session, pipeline, map) gave back: where the growth lived.
    pub rss_end_mb: Option<f64>,
    /// See `rss_end_mb`.
    pub freed_by_sitl_mb: Option<f64>,
    /// See `rss_end_mb`.
    pub freed_by_daemon_mb: Option<f64>,
}

/// The live heap one flight holds, part by part: what dropping each part, in this order,
/// handed back to the allocator (MB).
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct HeapHeld {
    /// The whole process's live heap before the drops.
    pub total_mb: f64,
    /// The SITL (vehicle, world, mission store, its outbound queue).
    pub sitl_mb: f64,
    /// The daemon's pipeline: the map (keyframer, smoother, landmarks, preserved lines of
    /// sight) and the planner with its candidate library.
    pub pipeline_mb: f64,
    /// The daemon's session (protocol state, counters, the queued upload).
    pub session_mb: f64,
    /// The rest of the flight: the link's queues, the decoders and encoders, the demo's
    /// per-sample vectors (emptied every simulated minute).
    pub other_flight_mb: f64,
    /// What stays: the soak's own bookkeeping and the process's statics.
    pub rest_mb: f64,
}

/// Memory growth from simulated minute 10 to the end, attributed by measurement. The heap is
/// the binary's counting allocator; the parts are [`HeapHeld`] at the end and at minute 10 (the
/// same seeded soak flown again to minute 10 and taken apart there: the soak is deterministic,
/// and `keyframes_at_base` must agree). `non_map` = heap − pipeline growth.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct MemoryGrowth {
    /// Keyframes added after minute 10.
    pub keyframes: u64,
    /// Keyframes at minute 10 in the soak and in its rerun to minute 10 (must be equal).
    pub keyframes_at_base: (u64, u64),
    /// Growth of the peak RSS (MB).
    pub rss_mb: f64,
    /// Growth of the live heap (MB).
    pub heap_mb: f64,
    /// Growth of the pipeline's heap (the map) (MB).
    pub map_mb: f64,
    /// Heap growth that is not the pipeline's (MB): should be ~0.
    pub non_map_mb: f64,
    /// `rss_mb` per keyframe added (kB).
    pub rss_kb_per_keyframe: f64,
    /// `heap_mb` per keyframe added (kB).
    pub heap_kb_per_keyframe: f64,
    /// `map_mb` per keyframe added (kB).
    pub map_kb_per_keyframe: f64,
    /// `non_map_mb` per keyframe added (kB).
    pub non_map_kb_per_keyframe: f64,
    /// The heap's parts at minute 10.
    pub at_base: HeapHeld,
    /// The heap's parts at the end.
    pub at_end: HeapHeld,
}

/// The soak's report (`--json` prints the serialised keys only).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct SoakReport {
    /// Survey → plan → goal cycles flown to the goal.
    pub cycles: u64,
    /// Mission uploads.
    pub uploads: SoakUploads,
    /// Everything dropped, by reason: the daemon's mapper, session and decoder, the link's
    /// losses each way, and the detections the feed dropouts withheld.
    pub frames_dropped: BTreeMap<String, u64>,
    /// Planning decisions taken.
    pub decisions: u64,
    /// Peak RSS so far (MB) at the end of each simulated minute.
    pub rss_mb: Vec<(u64, f64)>,
    /// (peak RSS at the end − at minute 10) / keyframes added since (kB); `None` (null) when
    /// the soak is shorter or memory could not be read.
    pub rss_growth_kb_per_keyframe: Option<f64>,
    /// Live heap (MB) at the end of each simulated minute (empty where it cannot be read).
    pub heap_mb: Vec<(u64, f64)>,
    /// Where memory grew after minute 10, measured; `None` (null) when the soak is shorter or
    /// the heap cannot be read.
    pub memory_growth: Option<MemoryGrowth>,
    /// Cycles that panicked (caught; the flight was started afresh).
    pub panics: u64,
    /// The longest gap in the daemon's heartbeat as the daemon emits it: its session's
    /// outbound HEARTBEATs, timestamped on the simulated clock before the impaired link
    /// (simulated s). What the daemon can be held to.
    pub heartbeat_gap_max_s: f64,
    /// The longest gap in the daemon's heartbeat as the SITL received it, after the link's loss
    /// and reordering (simulated s): at 1 Hz, k heartbeats lost in a row make a (k + 1) s gap.
    pub heartbeat_gap_received_max_s: f64,
    /// Simulated time flown (s).
    pub simulated_s: f64,
    /// Wall time (s).
    pub wall_s: f64,
    /// More figures, for the table.
    #[serde(skip)]
    pub details: SoakDetails,
}

/// Counters of flights already ended (after a panic the flight starts afresh; its counts stay).
#[derive(Debug, Default)]
struct Totals {
    uploads: SoakUploads,
    dropped: BTreeMap<String, u64>,
    uploads_failed: u64,
    upload_resends: u64,
    reuploads: u64,
    link_losses: u64,
    keyframes: u64,
    landmarks: u64,
    heartbeats: u64,
    gap_max_s: f64,
    heartbeats_sent: u64,
    gap_sent_max_s: f64,
}

fn snake(s: &str) -> String {
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if c.is_uppercase() {
            if i > 0 {
                out.push('_');
            }
            out.extend(c.to_lowercase());
        } else {
            out.push(c);
        }
    }
    out
}

impl Totals {
    /// Adds the counters of `f` (the flight ends or the report is taken).
    fn absorb(&mut self, f: &Flight) {
        let st = f.daemon.session().stats();
        self.uploads.attempted += st.uploads_attempted;
        self.uploads.completed += st.uploads_completed;
        self.uploads.retried += st.uploads_retried;
        self.uploads_failed += st.uploads_failed;
        self.upload_resends += st.upload_resends;
        self.reuploads += st.reuploads;
        self.link_losses += st.link_losses;
        let mut add = |k: String, n: u64| {
            if n > 0 {
                *self.dropped.entry(k).or_insert(0) += n;
            }
        };
        for (r, n) in f.daemon.pipeline().mapper().drops() {
            add(snake(&format!("{r:?}")), *n);
        }
        for (m, n) in &st.bad_values {
            add(format!("bad_value_{}", m.to_lowercase()), *n);
        }
        add("undecodable".into(), st.undecodable);
        let d = f.daemon.decode_stats();
        add("bad_crc".into(), d.bad_crc);
        add("truncated".into(), d.truncated);
        add("unknown_message".into(), d.unknown_message);
        add("incompatible_flags".into(), d.incompatible_flags);
        if let Some(l) = &f.link {
            add("link_lost_to_daemon".into(), l.to_daemon.lost);
            add("link_lost_to_sitl".into(), l.to_sitl.lost);
            add("link_corrupted_to_daemon".into(), l.to_daemon.corrupted);
            add("link_corrupted_to_sitl".into(), l.to_sitl.corrupted);
        }
        let m = f.daemon.pipeline().mapper();
        self.keyframes += m.num_keyframes() as u64;
        self.landmarks += m.num_landmarks() as u64;
        self.heartbeats += f.heartbeats.count;
        self.gap_max_s = self.gap_max_s.max(f.heartbeats.max_gap_s(f.now_us));
        let sent = &f.daemon.heartbeats_sent;
        self.heartbeats_sent += sent.count;
        self.gap_sent_max_s = self.gap_sent_max_s.max(sent.max_gap_s(f.now_us));
    }
}

/// How a cycle ended.
enum CycleEnd {
    /// Flown to the goal.
    Goal,
    /// Abandoned at the time-out.
    TimedOut,
    /// The soak's time ran out during it.
    SoakOver,
}

/// The soak's state across cycles: schedules, counters, samples.
struct Soak<'a> {
    opts: &'a SoakOptions,
    world: World,
    cfg: crate::daemon::config::DaemonConfig,
    base_survey: Vec<crate::mav::dialect::MISSION_ITEM_INT_DATA>,
    rng: ChaCha8Rng,
    /// Simulated time of earlier flights (µs; a flight restarted after a panic starts at 0).
    base_us: u64,
    end_us: u64,
    next_reset_us: u64,
    reset_pending: bool,
    dropouts: Vec<(u64, u64)>,
    withheld: Cell<u64>,
    next_minute: u64,
    rss: Vec<(u64, f64)>,
    heap: Vec<(u64, f64)>,
    keyframes_at_minute: BTreeMap<u64, u64>,
    decisions: u64,
    chosen: BTreeMap<String, u64>,
    details: SoakDetails,
    totals: Totals,
    flights: u64,
}

impl<'a> Soak<'a> {
    fn soak_us(&self, f: &Flight) -> u64 {
        self.base_us + f.now_us
    }

    fn new_flight(&mut self) -> Result<Flight, RigError> {
        let seed = self.opts.seed.wrapping_add(self.flights * 7919);
        self.flights += 1;
        let mut f = Flight::new(
            &self.world,
            seed,
            &self.cfg,
            self.opts.planner,
            self.opts.smoother.clone(),
            None,
        )?;
        f.impair(self.opts.link, seed ^ 0x5EED_0000);
        self.reset_pending = false;
        Ok(f)
    }

    /// The survey for the next cycle: the configured one with its last waypoint (the
    /// planning point) moved by a seeded offset.
    fn survey(&mut self) -> Vec<crate::mav::dialect::MISSION_ITEM_INT_DATA> {
        let mut items = self.base_survey.clone();
        let j = self.opts.survey_jitter_m;
        let (de, dn) = if j > 0.0 {
            (self.rng.random_range(-j..=j), self.rng.random_range(-j..=j))
        } else {
            (0.0, 0.0)
        };
        if let Some(last) = items.iter_mut().rev().find(|i| i.x != 0 || i.y != 0)
            && last.mission_type == MavMissionType::MAV_MISSION_TYPE_MISSION
        {
            let o = &self.world.origin;
            let p = o.to_enu(f64::from(last.x) * 1e-7, f64::from(last.y) * 1e-7, 0.0);
            let q = p + nalgebra::Vector3::new(de, dn, 0.0);
            let (lat, lon, _) = o.to_geodetic(&q);
            last.x = (lat * 1e7).round() as i32;
            last.y = (lon * 1e7).round() as i32;
        }
        items
    }

    fn jittered(&mut self, mean_s: f64) -> u64 {
        (mean_s * self.rng.random_range(0.75..=1.25) * 1e6) as u64
    }

    /// Schedules the next odometry reset on the SITL, or counts the one that fired.
    fn faults(&mut self, f: &mut Flight) {
        let faults = f.ap.odometry_faults();
        if self.reset_pending && faults.reset_at_s.is_none() {
            self.reset_pending = false;
            self.details.odometry_resets += 1;
            let d = self.jittered(self.opts.reset_every_s);
            self.next_reset_us = self.soak_us(f) + d;
        }
        if !self.reset_pending {
            let at_flight_us = self.next_reset_us.saturating_sub(self.base_us);
            f.ap.set_odometry_faults(OdometryFaults {
                reset_at_s: Some(at_flight_us as f64 * 1e-6),
                ..faults
            });
            self.reset_pending = true;
        }
    }

    /// At the end of each simulated minute: memory, and the demo's per-sample instrumentation
    /// emptied (counted first), so that only the daemon's own state stays.
    fn minute(&mut self, f: &mut Flight, rss: &mut dyn FnMut(Rss) -> Option<f64>) {
        while self.soak_us(f) >= self.next_minute * 60_000_000 {
            if let Some(mb) = rss(Rss::Peak) {
                self.rss.push((self.next_minute, mb));
            }
            if let Some(mb) = rss(Rss::Heap) {
                self.heap.push((self.next_minute, mb));
            }
            if self.next_minute == RSS_BASE_MINUTE {
                self.details.rss_base_mb = rss(Rss::Current);
            }
            let kf = self.totals.keyframes + f.daemon.pipeline().mapper().num_keyframes() as u64;
            self.keyframes_at_minute.insert(self.next_minute, kf);
            self.next_minute += 1;
        }
        self.drain(f);
    }

    fn drain(&mut self, f: &mut Flight) {
        for d in f.daemon.decisions.drain(..) {
            self.decisions += 1;
            *self.chosen.entry(d.chosen).or_insert(0) += 1;
        }
        f.daemon.uploads.clear();
        f.daemon.odometry_ms.clear();
        f.daemon.plan_ms.clear();
        f.daemon.trigger_to_count_ms.clear();
        f.truth_xy.clear();
    }

    fn ask_to_plan(&mut self, f: &mut Flight) -> Result<(), RigError> {
        let (sys, comp) = f.daemon.session().own();
        let cmd = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: 0.0,
            param2: 0.0,
            param3: 0.0,
            param4: 0.0,
            param5: 0.0,
            param6: 0.0,
            param7: 0.0,
            command: MavCmd::MAV_CMD_USER_1,
            target_system: sys,
            target_component: comp,
            confirmation: 0,
        });
        self.details.operator_retries += 1;
        f.inject(&cmd.into(), GCS)
    }

    /// One survey → plan → goal cycle.
    fn cycle(
        &mut self,
        f: &mut Flight,
        rss: &mut dyn FnMut(Rss) -> Option<f64>,
    ) -> Result<CycleEnd, RigError> {
        f.daemon.pipeline_mut().end_plan();
        let survey = self.survey();
        f.daemon.session_mut().restart_survey(Some(survey));
        let start_us = f.now_us;
        let plans_before = f.daemon.session().stats().plan_requests;
        let mut failed_seen = f.daemon.session().stats().uploads_failed;
        let mut goal_at: Option<u64> = None;
        let timeout_us = (self.opts.cycle_timeout_s * 1e6) as u64;
        loop {
            if self.soak_us(f) >= self.end_us {
                return Ok(CycleEnd::SoakOver);
            }
            self.faults(f);
            {
                let base = self.base_us;
                let dropouts = &self.dropouts;
                let withheld = &self.withheld;
                let mut hook = |o: &mut Out, now: u64| -> bool {
                    let t = base + now;
                    let Out::Landmark(_) = o else {
                        return true;
                    };
                    // Windows are sorted: the last one begun is the only one that may be open.
                    let k = dropouts.partition_point(|w| w.0 <= t);
                    if k > 0 && t < dropouts[k - 1].1 {
                        withheld.set(withheld.get() + 1);
                        return false;
                    }
                    true
                };
                f.step(&mut hook)?;
            }
            self.minute(f, rss);
            let st = f.daemon.session().stats();
            if st.plan_complete && goal_at.is_none() {
                goal_at = Some(f.now_us);
            }
            if let Some(t) = goal_at
                && f.now_us >= t + (SETTLE_AT_GOAL_S * 1e6) as u64
            {
                self.details
                    .cycle_s
                    .push((f.now_us - start_us) as f64 * 1e-6);
                return Ok(CycleEnd::Goal);
            }
            // The operator's part: fly the survey again if its upload or start failed; ask
            // for a plan again if the plan's first upload failed (the vehicle still holds
            // the survey).
            if f.daemon.session().autostart() == Autostart::Failed {
                self.details.operator_retries += 1;
                f.daemon.session_mut().restart_survey(None);
            }
            let st = f.daemon.session().stats();
            if st.uploads_failed > failed_seen {
                failed_seen = st.uploads_failed;
                if st.plan_requests > plans_before
                    && !f.daemon.session().uploading()
                    && f.daemon.session().mission() == Some(MissionKind::Survey)
                    && f.daemon.session().autostart() == Autostart::Off
                {
                    self.ask_to_plan(f)?;
                }
            }
            if f.now_us >= start_us + timeout_us {
                self.details.cycles_timed_out += 1;
                return Ok(CycleEnd::TimedOut);
            }
        }
    }
}

fn panic_text(p: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = p.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = p.downcast_ref::<String>() {
        s.clone()
    } else {
        "(not a string)".into()
    }
}

/// A soak flown to its end, before the report is taken.
struct Flown<'a> {
    s: Soak<'a>,
    flight: Flight,
    cycles: u64,
    panics: u64,
    wall_s: f64,
}

/// Flies the soak of `opts` for `minutes` simulated minutes. The schedules are drawn so that a
/// shorter soak is the start of a longer one with the same seed.
fn fly<'a>(
    opts: &'a SoakOptions,
    minutes: f64,
    mem: &mut dyn FnMut(Rss) -> Option<f64>,
) -> Result<Flown<'a>, RigError> {
    let world = World::load(&opts.world)?;
    let mut cfg = demo_config(&world, None)?;
    if let Some(hz) = opts.heartbeat_hz {
        cfg.link.heartbeat_hz = hz;
    }
    let survey_path = cfg
        .survey
        .mission
        .clone()
        .ok_or_else(|| DaemonError::Config {
            file: opts.world.display().to_string(),
            message: "the demo configuration has no survey mission".into(),
        })?;
    let base_survey = qgc_wpl::load(&cfg.resolve(&survey_path))?;
    let end_us = (minutes * 60e6) as u64;
    // The dropouts have their own stream: how many are drawn depends on the length.
    let mut dropout_rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0xD40F);
    let mut dropouts = Vec::new();
    let mut t = 0u64;
    loop {
        t += (opts.dropout_every_s * dropout_rng.random_range(0.75..=1.25) * 1e6) as u64;
        if t >= end_us {
            break;
        }
        dropouts.push((t, t + (opts.dropout_s * 1e6) as u64));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0x50A4);
    let first_reset = (opts.reset_every_s * rng.random_range(0.75..=1.25) * 1e6) as u64;
    let mut s = Soak {
        opts,
        world,
        cfg,
        base_survey,
        rng,
        base_us: 0,
        end_us,
        next_reset_us: first_reset,
        reset_pending: false,
        dropouts,
        withheld: Cell::new(0),
        next_minute: 1,
        rss: Vec::new(),
        heap: Vec::new(),
        keyframes_at_minute: BTreeMap::new(),
        decisions: 0,
        chosen: BTreeMap::new(),
        details: SoakDetails::default(),
        totals: Totals::default(),
        flights: 0,
    };
    let wall = Instant::now();
    let mut flight = s.new_flight()?;
    let mut cycles = 0u64;
    let mut panics = 0u64;
    loop {
        let r = catch_unwind(AssertUnwindSafe(|| s.cycle(&mut flight, mem)));
        match r {
            Ok(Ok(CycleEnd::Goal)) => cycles += 1,
            Ok(Ok(CycleEnd::TimedOut)) => {}
            Ok(Ok(CycleEnd::SoakOver)) => break,
            Ok(Err(e)) => return Err(e),
            Err(p) => {
                panics += 1;
                s.details.panic_messages.push(panic_text(p.as_ref()));
                // The flight's state may be half-updated: keep its counts, fly a new one.
                s.drain(&mut flight);
                s.totals.absorb(&flight);
                s.base_us += flight.now_us;
                flight = s.new_flight()?;
            }
        }
        if s.soak_us(&flight) >= s.end_us {
            break;
        }
    }
    s.drain(&mut flight);
    s.totals.absorb(&flight);
    Ok(Flown {
        s,
        flight,
        cycles,
        panics,
        wall_s: wall.elapsed().as_secs_f64(),
    })
}

/// Takes `flight` apart, measuring what each part held: the live heap before and after each
/// drop (`None` without a heap figure), and the resident memory (trimmed) at the end, after the
/// SITL and after the daemon.
fn dismantle(
    flight: Flight,
    mem: &mut dyn FnMut(Rss) -> Option<f64>,
) -> (Option<HeapHeld>, [Option<f64>; 3]) {
    let rss0 = mem(Rss::Current);
    let h0 = mem(Rss::Heap);
    let (h1, h2, h3, rss1);
    {
        let Flight { ap, daemon, .. } = flight;
        drop(ap);
        h1 = mem(Rss::Heap);
        rss1 = mem(Rss::Current);
        let (session, pipeline) = daemon.into_parts();
        drop(pipeline);
        h2 = mem(Rss::Heap);
        drop(session);
        h3 = mem(Rss::Heap);
        // The rest of the daemon and of the flight are dropped here.
    }
    let h4 = mem(Rss::Heap);
    let rss2 = mem(Rss::Current);
    let held = (|| {
        let (h0, h1, h2, h3, h4) = (h0?, h1?, h2?, h3?, h4?);
        Some(HeapHeld {
            total_mb: h0,
            sitl_mb: h0 - h1,
            pipeline_mb: h1 - h2,
            session_mb: h2 - h3,
            other_flight_mb: h3 - h4,
            rest_mb: h4,
        })
    })();
    (held, [rss0, rss1, rss2])
}

/// Runs the soak; `mem` reads the process's memory (MB): the peak RSS and the live heap once
/// per simulated minute, the current RSS and the heap around the drops at the end. A soak
/// longer than 10 minutes is then flown again to minute 10 and taken apart there, to measure
/// what each part held at the base of the growth figures.
pub fn run(
    opts: &SoakOptions,
    mem: &mut dyn FnMut(Rss) -> Option<f64>,
) -> Result<SoakReport, RigError> {
    opts.validate().map_err(|message| DaemonError::Config {
        file: "sightline soak".into(),
        message,
    })?;
    let Flown {
        mut s,
        flight,
        cycles,
        panics,
        wall_s,
    } = fly(opts, opts.minutes, mem)?;
    let simulated_s = s.soak_us(&flight) as f64 * 1e-6;
    let (held_end, [rss_end, after_sitl, after_daemon]) = dismantle(flight, mem);
    let diff = |a: Option<f64>, b: Option<f64>| Some(a? - b?);
    let t = &mut s.totals;
    if s.withheld.get() > 0 {
        t.dropped
            .insert("feed_dropout_landmark".into(), s.withheld.get());
    }
    let base_and_end = |v: &[(u64, f64)]| -> Option<(f64, u64, f64)> {
        let base = v.iter().find(|(m, _)| *m == RSS_BASE_MINUTE)?.1;
        let &(m, end) = v.last()?;
        (m > RSS_BASE_MINUTE).then_some((base, m, end))
    };
    let kf_at = |m: u64| s.keyframes_at_minute.get(&m).copied();
    let added = |m: u64| {
        kf_at(m)
            .unwrap_or(t.keyframes)
            .checked_sub(kf_at(RSS_BASE_MINUTE)?)
    };
    let growth = base_and_end(&s.rss).and_then(|(base, m, end)| {
        let k = added(m)?;
        (k > 0).then(|| (end - base) * 1024.0 / k as f64)
    });
    let memory_growth = match (base_and_end(&s.rss), base_and_end(&s.heap), held_end) {
        (Some((r0, _, r1)), Some((h0, m, h1)), Some(at_end)) if opts.minutes > 10.0 => {
            let kf0 = kf_at(RSS_BASE_MINUTE).unwrap_or(0);
            let k = added(m).unwrap_or(0);
            // The same soak to minute 10, taken apart there.
            let probe = fly(opts, RSS_BASE_MINUTE as f64, &mut |w| match w {
                Rss::Heap => mem(Rss::Heap),
                _ => None,
            })?;
            let probe_kf = probe.s.totals.keyframes;
            let (at_base, _) = dismantle(probe.flight, mem);
            at_base.filter(|_| k > 0).map(|at_base| {
                let per_kf = |mb: f64| mb * 1024.0 / k as f64;
                let map_mb = at_end.pipeline_mb - at_base.pipeline_mb;
                let heap_mb = h1 - h0;
                MemoryGrowth {
                    keyframes: k,
                    keyframes_at_base: (kf0, probe_kf),
                    rss_mb: r1 - r0,
                    heap_mb,
                    map_mb,
                    non_map_mb: heap_mb - map_mb,
                    rss_kb_per_keyframe: per_kf(r1 - r0),
                    heap_kb_per_keyframe: per_kf(heap_mb),
                    map_kb_per_keyframe: per_kf(map_mb),
                    non_map_kb_per_keyframe: per_kf(heap_mb - map_mb),
                    at_base,
                    at_end,
                }
            })
        }
        _ => None,
    };
    let details = SoakDetails {
        uploads_failed: t.uploads_failed,
        upload_resends: t.upload_resends,
        reuploads: t.reuploads,
        link_losses: t.link_losses,
        keyframes: t.keyframes,
        landmarks: t.landmarks,
        heartbeats_received: t.heartbeats,
        heartbeats_sent: t.heartbeats_sent,
        feed_dropouts: s
            .dropouts
            .partition_point(|w| w.0 <= s.end_us.min((simulated_s * 1e6) as u64))
            as u64,
        rss_end_mb: rss_end,
        freed_by_sitl_mb: diff(rss_end, after_sitl),
        freed_by_daemon_mb: diff(after_sitl, after_daemon),
        chosen: s.chosen.clone(),
        speed_factor: simulated_s / wall_s.max(1e-9),
        ..std::mem::take(&mut s.details)
    };
    Ok(SoakReport {
        cycles,
        uploads: t.uploads,
        frames_dropped: t.dropped.clone(),
        decisions: s.decisions,
        rss_mb: s.rss.clone(),
        rss_growth_kb_per_keyframe: growth,
        heap_mb: s.heap.clone(),
        memory_growth,
        panics,
        heartbeat_gap_max_s: t.gap_sent_max_s,
        heartbeat_gap_received_max_s: t.gap_max_s,
        simulated_s,
        wall_s,
        details,
    })
}

#[cfg(test)]
mod tests {
    use crate::rig::demo::HeartbeatWatch;

    #[test]
    fn the_gap_watcher_shows_a_heartbeat_that_stops_and_one_still_stopped_at_the_end() {
        let mut w = HeartbeatWatch::default();
        for t in [0, 1_000_000, 2_000_000, 5_500_000, 6_500_000] {
            w.record(t);
        }
        assert_eq!(w.count, 5);
        assert!((w.max_gap_s(6_500_000) - 3.5).abs() < 1e-9);
        // Silent since 6.5 s: at 12 s the open gap is the longest.
        assert!((w.max_gap_s(12_000_000) - 5.5).abs() < 1e-9);
        // Never heard: the whole time is one gap.
        assert!((HeartbeatWatch::default().max_gap_s(2_000_000) - 2.0).abs() < 1e-9);
    }
}

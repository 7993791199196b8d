//! `daemon_inbound`: the daemon's inbound handling — the frame decoder and the
//! [`Daemon`](sightline::daemon::Daemon) every driver runs, its pipeline inline — fed sequences of ODOMETRY, LANDMARK_OBSERVATION,
//! COMMAND_LONG and the rest of what a vehicle, its camera and a ground station send.
//! Input format: [`super::ops`]; a valid autopilot heartbeat from (1, 1) comes first.
//!
//! Invariants, after every frame:
//! - no panic; the vehicle state (latest keyframe estimate, the odometry correction) and every
//!   variable of the map stay finite;
//! - nothing is lost: an ODOMETRY or LANDMARK_OBSERVATION from the vehicle becomes exactly one
//!   pipeline input or one counted bad value; every detection the pipeline took is attached, or
//!   counted as dropped, or still waits (at most `MAX_PENDING_DETECTIONS`); keyframes and
//!   landmarks are never removed;
//! - a COMMAND_LONG addressed to the daemon gets exactly one COMMAND_ACK for its command, sent
//!   to whoever asked.

use std::sync::OnceLock;

use super::ops::{Reader, dt_us, frame, next_op};
use mavlink::MessageData;
use sightline::daemon::config::DaemonConfig;
use sightline::daemon::library::{load_library, planner_params};
use sightline::daemon::mapper::{DropReason, MAX_PENDING_DETECTIONS};
use sightline::daemon::pipeline::{Input, Output, Pipeline};
use sightline::daemon::qgc_wpl;
use sightline::daemon::session::Session;
use sightline::daemon::{Daemon, Out, PipelineHost};
use sightline::estimation::smoother::SmootherParams;
use sightline::estimation::values::Variable;
use sightline::mav::dialect::{
    ATTITUDE_DATA, COMMAND_ACK_DATA, COMMAND_INT_DATA, COMMAND_LONG_DATA, DialectMessage,
    GPS_GLOBAL_ORIGIN_DATA, HEARTBEAT_DATA, LANDMARK_OBSERVATION_DATA, LOCAL_POSITION_NED_DATA,
    MISSION_ACK_DATA, MISSION_CURRENT_DATA, MISSION_ITEM_INT_DATA, MISSION_ITEM_REACHED_DATA,
    MISSION_REQUEST_INT_DATA, MavAutopilot, MavMessage, MavModeFlag, MavState, MavType,
    ODOMETRY_DATA, SYSTEM_TIME_DATA,
};
use sightline::mav::frame::{DecodeEvent, Frame, FrameDecoder};
use sightline::perception::IdentificationMode;
use sightline::planning::{Candidate, PlannerParams};
use sightline::rig::demo::demo_config;
use sightline::sitl::world::World;

/// Messages the daemon is fed (ids; index = the op's kind): HEARTBEAT, ODOMETRY,
/// LANDMARK_OBSERVATION, COMMAND_LONG, COMMAND_ACK, MISSION_CURRENT, MISSION_REQUEST_INT,
/// MISSION_REQUEST, MISSION_ACK, MISSION_ITEM_REACHED, GPS_GLOBAL_ORIGIN, ATTITUDE,
/// LOCAL_POSITION_NED, SYSTEM_TIME, COMMAND_INT.
#[allow(deprecated)] // MISSION_REQUEST: ArduPilot still asks for items with it.
pub const KINDS: &[u32] = &[
    HEARTBEAT_DATA::ID,
    ODOMETRY_DATA::ID,
    LANDMARK_OBSERVATION_DATA::ID,
    COMMAND_LONG_DATA::ID,
    COMMAND_ACK_DATA::ID,
    MISSION_CURRENT_DATA::ID,
    MISSION_REQUEST_INT_DATA::ID,
    sightline::mav::dialect::MISSION_REQUEST_DATA::ID,
    MISSION_ACK_DATA::ID,
    MISSION_ITEM_REACHED_DATA::ID,
    GPS_GLOBAL_ORIGIN_DATA::ID,
    ATTITUDE_DATA::ID,
    LOCAL_POSITION_NED_DATA::ID,
    SYSTEM_TIME_DATA::ID,
    COMMAND_INT_DATA::ID,
];
/// Who sends: the autopilot, the camera, a ground station, another vehicle.
pub const SENDERS: &[(u8, u8)] = &[(1, 1), (1, 100), (255, 190), (2, 1)];

struct Fixture {
    cfg: DaemonConfig,
    candidates: Vec<Candidate>,
    params: PlannerParams,
    survey: Option<Vec<MISSION_ITEM_INT_DATA>>,
}

/// The one-landmark demo's configuration, library and survey, read once.
fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let world = World::from_toml(include_str!("../../sitl/worlds/one-landmark.toml"))
            .expect("the one-landmark world");
        let cfg = demo_config(&world, None).expect("the demo configuration");
        let candidates =
            load_library(&cfg.resolve(&cfg.planning.library)).expect("the candidate library");
        let params =
            planner_params(&cfg, IdentificationMode::Viewpoint).expect("the planner parameters");
        let survey = cfg
            .survey
            .mission
            .as_ref()
            .map(|p| qgc_wpl::load(&cfg.resolve(p)).expect("the survey mission"));
        Fixture {
            cfg,
            candidates,
            params,
            survey,
        }
    })
}

/// The autopilot heartbeat every sequence starts with.
pub fn autopilot_heartbeat() -> DialectMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    })
    .into()
}

/// The pipeline inline, counting what it is fed and the observations it attaches.
struct Counting {
    pipeline: Pipeline,
    odometry_inputs: u64,
    detection_inputs: u64,
    observations: u64,
}

impl PipelineHost for Counting {
    fn submit(&mut self, input: Input) -> Vec<Output> {
        match &input {
            Input::Odometry(_) => self.odometry_inputs += 1,
            Input::Detection(_) => self.detection_inputs += 1,
            _ => {}
        }
        let outs = self.pipeline.handle(input);
        for o in &outs {
            if let Output::Keyframe(u) = o {
                self.observations += u.observations as u64;
            }
        }
        outs
    }
}

fn check_finite(pipeline: &Pipeline) {
    let mapper = pipeline.mapper();
    if let Some((est, _)) = mapper.latest() {
        assert!(
            est.p_world.iter().all(|v| v.is_finite()) && est.yaw_rad.is_finite(),
            "the latest keyframe estimate is not finite: {est:?}"
        );
    }
    let c = pipeline.correction();
    assert!(
        c.yaw_rad.is_finite() && c.t_m.iter().all(|v| v.is_finite()),
        "the odometry correction is not finite: {c:?}"
    );
    for (key, v) in mapper.smoother().estimate().iter() {
        let finite = match v {
            Variable::UavPose(p) => {
                p.p_world.iter().all(|x| x.is_finite()) && p.yaw_rad.is_finite()
            }
            Variable::Point3(p) => p.0.iter().all(|x| x.is_finite()),
            _ => true,
        };
        assert!(finite, "map variable {key:?} is not finite: {v:?}");
    }
}

fn detection_drops(pipeline: &Pipeline) -> u64 {
    pipeline
        .mapper()
        .drops()
        .iter()
        .filter(|(r, _)| !matches!(r, DropReason::OdometryNotNewer | DropReason::OdometryFailed))
        .map(|(_, n)| *n)
        .sum()
}

/// The daemon the target drives (the one-landmark demo's, its pipeline inline), checking the
/// invariants after every frame.
pub struct Harness {
    daemon: Daemon<Counting>,
    /// COMMAND_ACKs sent: (command id, to system, to component).
    command_acks: Vec<(u16, u8, u8)>,
    keyframes: usize,
    landmarks: usize,
}

impl Default for Harness {
    fn default() -> Self {
        Self::new()
    }
}

impl Harness {
    /// A fresh daemon.
    pub fn new() -> Self {
        let fx = fixture();
        let pipeline = Pipeline::new(
            &fx.cfg,
            fx.candidates.clone(),
            fx.params,
            SmootherParams::default(),
        );
        let host = Counting {
            pipeline,
            odometry_inputs: 0,
            detection_inputs: 0,
            observations: 0,
        };
        Harness {
            daemon: Daemon::new(Session::new(fx.cfg.clone(), fx.survey.clone()), host),
            command_acks: Vec::new(),
            keyframes: 0,
            landmarks: 0,
        }
    }

    /// The daemon's ids.
    pub fn own(&self) -> (u8, u8) {
        self.daemon.own()
    }

    fn tally(&mut self, outs: &[Out]) {
        for o in outs {
            if let Out::Send(DialectMessage::Standard(MavMessage::COMMAND_ACK(ack))) = o {
                self.command_acks.push((
                    ack.command as u16,
                    ack.target_system,
                    ack.target_component,
                ));
            }
        }
    }

    /// Advances the clock.
    pub fn tick(&mut self, now_us: u64) -> Vec<Out> {
        let outs = self.daemon.on_tick(now_us);
        self.tally(&outs);
        outs
    }

    /// One frame: what the daemon answers, having checked that nothing was lost (an ODOMETRY
    /// or LANDMARK_OBSERVATION from the vehicle became one input or one bad value) and that a
    /// command to us got exactly one ACK.
    pub fn frame(&mut self, f: &Frame, now_us: u64) -> Vec<Out> {
        let bad_before = self.daemon.stats().bad_values.clone();
        let host = self.daemon.host();
        let (odo_before, det_before) = (host.odometry_inputs, host.detection_inputs);
        let acks_before = self.command_acks.len();
        let own = self.daemon.own();
        let outs = self.daemon.on_frame(now_us, f);
        self.tally(&outs);
        let bad = |name: &str, stats: &std::collections::BTreeMap<String, u64>| {
            stats.get(name).copied().unwrap_or(0)
        };
        let bad_after = &self.daemon.stats().bad_values;
        let host = self.daemon.host();
        let from_vehicle = f.header.sysid == own.0;
        let (sys, comp) = f.sender();
        match &f.message {
            Ok(m) if from_vehicle && m.as_landmark_observation().is_some() => {
                let used = host.detection_inputs - det_before;
                let refused = bad("LANDMARK_OBSERVATION", bad_after)
                    - bad("LANDMARK_OBSERVATION", &bad_before);
                assert_eq!(
                    used + refused,
                    1,
                    "a LANDMARK_OBSERVATION became {used} detections and {refused} bad values"
                );
            }
            Ok(DialectMessage::Standard(MavMessage::ODOMETRY(_))) if from_vehicle => {
                let used = host.odometry_inputs - odo_before;
                let refused = bad("ODOMETRY", bad_after) - bad("ODOMETRY", &bad_before);
                assert_eq!(
                    used + refused,
                    1,
                    "an ODOMETRY became {used} samples and {refused} bad values"
                );
            }
            Ok(DialectMessage::Standard(MavMessage::COMMAND_LONG(c)))
                if (c.target_system, c.target_component) == own =>
            {
                let acks: Vec<_> = self.command_acks[acks_before..]
                    .iter()
                    .filter(|a| a.0 == c.command as u16)
                    .collect();
                assert_eq!(
                    acks,
                    [&(c.command as u16, sys, comp)],
                    "COMMAND_LONG {:?} from ({sys}, {comp}) got these ACKs",
                    c.command
                );
            }
            _ => {}
        }
        outs
    }

    /// The map's invariants: everything finite, keyframes and landmarks never removed, every
    /// detection attached, dropped or waiting.
    pub fn check(&mut self) {
        let host = self.daemon.host();
        check_finite(&host.pipeline);
        let m = host.pipeline.mapper();
        assert!(
            m.num_keyframes() >= self.keyframes,
            "keyframes were removed"
        );
        assert!(
            m.num_landmarks() >= self.landmarks,
            "landmarks were removed"
        );
        (self.keyframes, self.landmarks) = (m.num_keyframes(), m.num_landmarks());
        let drops = detection_drops(&host.pipeline);
        let accounted = host.observations + drops;
        assert!(
            accounted <= host.detection_inputs
                && host.detection_inputs - accounted <= MAX_PENDING_DETECTIONS as u64,
            "{} detections in, {} attached, {} dropped: {} unaccounted",
            host.detection_inputs,
            host.observations,
            drops,
            host.detection_inputs as i64 - accounted as i64
        );
    }
}

/// The target.
pub fn daemon_inbound(data: &[u8]) {
    let mut h = Harness::new();
    let mut dec = FrameDecoder::new();
    let mut now_us = 0u64;
    let mut seq = 0u8;
    let mut r = Reader::new(data);
    let mut first = true;
    loop {
        let (sys, comp, msg_id, payload, dt) = if first {
            first = false;
            let hb = autopilot_heartbeat();
            let mut buf = [0u8; 255];
            let n = mavlink::Message::ser(&hb, mavlink::MavlinkVersion::V2, &mut buf);
            (1, 1, 0, buf[..n].to_vec(), 0)
        } else {
            let Some(op) = next_op(&mut r) else { break };
            match KINDS.get(usize::from(op.kind)) {
                Some(&id) => {
                    let (s, c) = SENDERS[usize::from(op.sender) % SENDERS.len()];
                    (s, c, id, op.payload.to_vec(), dt_us(op.dt))
                }
                None => {
                    now_us += dt_us(op.dt);
                    h.tick(now_us);
                    continue;
                }
            }
        };
        now_us += dt;
        let wire = frame(sys, comp, seq, msg_id, &payload).to_bytes();
        seq = seq.wrapping_add(1);
        for e in dec.decode_datagram(&wire) {
            let DecodeEvent::Frame(f) = e else {
                panic!("a frame built with its own checksum was skipped: {e:?}")
            };
            h.frame(&f, now_us);
        }
        h.tick(now_us);
        h.check();
    }
}

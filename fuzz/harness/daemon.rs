//! `daemon_inbound`: the daemon's inbound handling — frame decoder, session and pipeline wired
//! as `sightline replay` wires them — fed sequences of ODOMETRY, LANDMARK_OBSERVATION,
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

use std::collections::VecDeque;
use std::sync::OnceLock;

use super::ops::{Reader, dt_us, frame, next_op};
use sightline::daemon::config::DaemonConfig;
use sightline::daemon::library::{load_library, planner_params};
use sightline::daemon::mapper::{DropReason, MAX_PENDING_DETECTIONS};
use sightline::daemon::pipeline::{Input, Output, Pipeline};
use sightline::daemon::qgc_wpl;
use sightline::daemon::session::{Actions, Session};
use sightline::estimation::smoother::SmootherParams;
use sightline::estimation::values::Variable;
use sightline::mav::dialect::{
    DialectMessage, HEARTBEAT_DATA, MISSION_ITEM_INT_DATA, MavAutopilot, MavMessage, MavModeFlag,
    MavState, MavType,
};
use sightline::mav::frame::{DecodeEvent, FrameDecoder};
use sightline::perception::IdentificationMode;
use sightline::planning::{Candidate, PlannerParams};
use sightline::rig::demo::demo_config;
use sightline::sitl::world::World;

/// Messages the daemon is fed (ids; index = the op's kind): HEARTBEAT, ODOMETRY,
/// LANDMARK_OBSERVATION, COMMAND_LONG, COMMAND_ACK, MISSION_CURRENT, MISSION_REQUEST_INT,
/// MISSION_REQUEST, MISSION_ACK, MISSION_ITEM_REACHED, GPS_GLOBAL_ORIGIN, ATTITUDE,
/// LOCAL_POSITION_NED, SYSTEM_TIME, COMMAND_INT.
pub const KINDS: &[u32] = &[0, 331, 43210, 76, 77, 42, 51, 40, 47, 46, 49, 30, 32, 2, 75];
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

#[derive(Default)]
struct Tally {
    odometry_inputs: u64,
    detection_inputs: u64,
    observations: u64,
    /// COMMAND_ACKs sent: (command id, to system, to component).
    command_acks: Vec<(u16, u8, u8)>,
}

/// Runs the pipeline on `a`'s inputs, feeding its outputs back to the session (as replay does).
fn run(
    a: Actions,
    now_us: u64,
    session: &mut Session,
    pipeline: &mut Pipeline,
    tally: &mut Tally,
) -> Vec<DialectMessage> {
    let mut send = a.send;
    let mut pending: VecDeque<Input> = a.inputs.into();
    while let Some(input) = pending.pop_front() {
        match &input {
            Input::Odometry(_) => tally.odometry_inputs += 1,
            Input::Detection(_) => tally.detection_inputs += 1,
            _ => {}
        }
        for o in pipeline.handle(input) {
            if let Output::Keyframe(u) = &o {
                tally.observations += u.observations as u64;
            }
            let b = session.on_output(&o, now_us);
            send.extend(b.send);
            pending.extend(b.inputs);
        }
    }
    for m in &send {
        if let Some(MavMessage::COMMAND_ACK(ack)) = m.as_standard() {
            tally
                .command_acks
                .push((ack.command as u16, ack.target_system, ack.target_component));
        }
    }
    send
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

/// The target.
pub fn daemon_inbound(data: &[u8]) {
    let fx = fixture();
    let mut session = Session::new(fx.cfg.clone(), fx.survey.clone());
    let mut pipeline = Pipeline::new(
        &fx.cfg,
        fx.candidates.clone(),
        fx.params,
        SmootherParams::default(),
    );
    let mut dec = FrameDecoder::new();
    let mut tally = Tally::default();
    let mut now_us = 0u64;
    let mut seq = 0u8;
    let mut r = Reader::new(data);
    let mut first = true;
    let (mut keyframes, mut landmarks) = (0, 0);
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
                    let a = session.on_tick(now_us);
                    run(a, now_us, &mut session, &mut pipeline, &mut tally);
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
            let bad_before = session.stats().bad_values.clone();
            let (odo_before, det_before) = (tally.odometry_inputs, tally.detection_inputs);
            let acks_before = tally.command_acks.len();
            let own = session.own();
            let a = session.on_frame(&f, now_us);
            run(a, now_us, &mut session, &mut pipeline, &mut tally);
            let bad = |name: &str, stats: &std::collections::BTreeMap<String, u64>| {
                stats.get(name).copied().unwrap_or(0)
            };
            let bad_after = &session.stats().bad_values;
            let from_vehicle = f.header.sysid == own.0;
            match &f.message {
                Ok(m) if from_vehicle && m.as_landmark_observation().is_some() => {
                    let used = tally.detection_inputs - det_before;
                    let refused = bad("LANDMARK_OBSERVATION", bad_after)
                        - bad("LANDMARK_OBSERVATION", &bad_before);
                    assert_eq!(
                        used + refused,
                        1,
                        "a LANDMARK_OBSERVATION became {used} detections and {refused} bad values"
                    );
                }
                Ok(DialectMessage::Standard(MavMessage::ODOMETRY(_))) if from_vehicle => {
                    let used = tally.odometry_inputs - odo_before;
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
                    let acks: Vec<_> = tally.command_acks[acks_before..]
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
        }
        let a = session.on_tick(now_us);
        run(a, now_us, &mut session, &mut pipeline, &mut tally);

        check_finite(&pipeline);
        let m = pipeline.mapper();
        assert!(m.num_keyframes() >= keyframes, "keyframes were removed");
        assert!(m.num_landmarks() >= landmarks, "landmarks were removed");
        (keyframes, landmarks) = (m.num_keyframes(), m.num_landmarks());
        let accounted = tally.observations + detection_drops(&pipeline);
        assert!(
            accounted <= tally.detection_inputs
                && tally.detection_inputs - accounted <= MAX_PENDING_DETECTIONS as u64,
            "{} detections in, {} attached, {} dropped: {} unaccounted",
            tally.detection_inputs,
            tally.observations,
            detection_drops(&pipeline),
            tally.detection_inputs as i64 - accounted as i64
        );
    }
}

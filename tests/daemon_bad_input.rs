//! Bad input at the daemon, each in-process against the SITL on the virtual clock (the rows of
//! docs/robustness.md that `daemon_resilience.rs` does not hold): the camera's feed stopping and
//! coming back, the flight controller rebooting (its clock restarting), a negative variance in
//! ODOMETRY's covariance, and MAVLink 1 frames from a ground station.

use mavlink::MavlinkVersion;
use sightline::daemon::mapper::DropReason;
use sightline::mav::dialect::{COMMAND_LONG_DATA, MavCmd, MavMessage, MavResult};
use sightline::mav::frame::{DecodeEvent, FrameDecoder, FrameEncoder};
use sightline::sitl::autopilot::Out;

mod common;
use common::{MAX_S, flight, goal_error};

#[test]
fn a_camera_feed_that_stops_is_reported_asked_for_again_and_the_flight_goes_on() {
    let mut f = flight();
    // The camera component (heartbeat, detections, its ACKs) is silent from 15 s to 35 s of the
    // survey leg.
    let (from, to) = (15_000_000u64, 35_000_000u64);
    let asked_after = std::cell::Cell::new(0usize);
    let mut hook = |o: &mut Out, now: u64| -> bool {
        let camera = matches!(o, Out::Camera(_) | Out::Landmark(_));
        if let Out::Camera(MavMessage::COMMAND_ACK(a)) = o
            && a.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL
            && now >= to
        {
            asked_after.set(asked_after.get() + 1);
        }
        !(camera && (from..to).contains(&now))
    };
    let mut keyframes_at_loss = None;
    let mut keyframes_at_return = None;
    let mut truth = None;
    while f.now_us < (MAX_S * 1e6) as u64 {
        f.step(&mut hook).unwrap();
        let st = f.daemon.session().stats();
        if st.camera_losses == 1 && keyframes_at_loss.is_none() {
            keyframes_at_loss = Some(f.daemon.pipeline().mapper().num_keyframes());
        }
        if f.now_us == to {
            keyframes_at_return = Some(f.daemon.pipeline().mapper().num_keyframes());
        }
        if st.plan_complete {
            truth = Some(f.ap.sim().truth());
            break;
        }
    }
    let truth = truth.expect("the plan was flown");
    assert_eq!(f.daemon.session().stats().camera_losses, 1);
    // Odometry alone went on making keyframes while the camera was silent.
    assert!(keyframes_at_return.unwrap() > keyframes_at_loss.unwrap() + 5);
    assert!(
        asked_after.get() >= 1,
        "LANDMARK_OBSERVATION asked for again"
    );
    assert_eq!(f.daemon.decisions[0].chosen, "T2");
    assert!(goal_error(&f, &truth) < 6.0);
}

#[test]
fn a_flight_controller_reboot_restarts_its_clock_and_the_map_goes_on() {
    let mut f = flight();
    // From 25 s on, every timestamp the vehicle sends restarts from 1 s, as after a reboot (the
    // SITL's own simulation goes on; only what it reports is shifted).
    let at = 25_000_000u64;
    let shift = at - 1_000_000;
    let mut hook = |o: &mut Out, now: u64| -> bool {
        if now >= at {
            match o {
                Out::Msg(MavMessage::ODOMETRY(od)) => od.time_usec -= shift,
                Out::Landmark(d) => d.time_us = d.time_us.saturating_sub(shift),
                _ => {}
            }
        }
        true
    };
    let truth = f
        .fly_to_goal(MAX_S, None, &mut hook)
        .unwrap()
        .expect("reached the goal");
    let drops = f.daemon.pipeline().mapper().drops();
    assert_eq!(f.daemon.decisions[0].chosen, "T2", "{drops:?}");
    // The detections after the reboot were used: none refused as older than the map.
    assert_eq!(
        drops
            .get(&DropReason::DetectionOlderThanMap)
            .copied()
            .unwrap_or(0),
        0,
        "{drops:?}"
    );
    assert!(
        !f.daemon.decisions[0].candidates[1]
            .reidentified_steps
            .is_empty()
    );
    // The map's clock ran on: keyframe times increase through the reboot, so detections after
    // it attached to the keyframes flown after it, and the estimate stayed with the truth.
    let (est, odom) = f.daemon.pipeline().mapper().latest().unwrap();
    let now_s = f.now_us as f64 * 1e-6;
    // (The vehicle's own clock is 24 s behind; the latest keyframe may be a few s old.)
    assert!(
        odom.time_s <= now_s && odom.time_s > now_s - 12.0,
        "map time {} at {now_s} s",
        odom.time_s
    );
    let e = (est.p_world - truth.p_world).norm();
    assert!(
        e < 3.0,
        "estimate {:?} vs truth {:?}",
        est.p_world,
        truth.p_world
    );
    assert!(goal_error(&f, &truth) < 6.0);
}

#[test]
fn a_negative_variance_in_odometry_is_dropped_and_named() {
    let mut f = flight();
    let mut hook = |o: &mut Out, now: u64| -> bool {
        if let Out::Msg(MavMessage::ODOMETRY(od)) = o
            && (20_000_000..22_000_000).contains(&now)
        {
            od.pose_covariance[0] = -1.0;
        }
        true
    };
    let truth = f
        .fly_to_goal(MAX_S, None, &mut hook)
        .unwrap()
        .expect("reached the goal");
    let bad = &f.daemon.session().stats().bad_values;
    assert!(bad.get("ODOMETRY").copied().unwrap_or(0) >= 50, "{bad:?}");
    assert!(goal_error(&f, &truth) < 6.0);
}

#[test]
fn mavlink_1_commands_from_a_ground_station_are_answered() {
    let mut f = flight();
    while !f.daemon.session().link_up() {
        f.step(&mut |_, _| true).unwrap();
    }
    let (sys, comp) = f.daemon.session().own();
    let mut enc = FrameEncoder::new(255, 190);
    enc.set_version(MavlinkVersion::V1);
    let cmd = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        target_system: sys,
        target_component: comp,
        command: MavCmd::MAV_CMD_USER_1,
        confirmation: 0,
        param1: 0.0,
        param2: 0.0,
        param3: 0.0,
        param4: 0.0,
        param5: 0.0,
        param6: 0.0,
        param7: 0.0,
    });
    let bytes = enc.encode(&cmd.into()).unwrap();
    assert_eq!(bytes[0], 0xFE, "a MAVLink 1 frame");
    let out = f.daemon.receive(&bytes, f.now_us).unwrap();
    let mut dec = FrameDecoder::new();
    let acks: Vec<_> = out
        .iter()
        .flat_map(|b| dec.decode_datagram(b))
        .filter_map(|e| match e {
            DecodeEvent::Frame(fr) => match fr.message {
                Ok(sightline::mav::dialect::DialectMessage::Standard(MavMessage::COMMAND_ACK(
                    a,
                ))) => Some(a),
                _ => None,
            },
            _ => None,
        })
        .collect();
    // No map yet: DENIED, with the reason on STATUSTEXT (the command was read, not dropped).
    assert_eq!(acks.len(), 1, "{acks:?}");
    assert_eq!(acks[0].command, MavCmd::MAV_CMD_USER_1);
    assert_eq!(acks[0].result, MavResult::MAV_RESULT_DENIED);
}

#[test]
#[allow(deprecated)] // ArduPilot (and the SITL) still ask for items with MISSION_REQUEST
fn a_vehicle_that_vanishes_mid_transfer_gets_the_whole_plan_again() {
    let mut f = flight();
    // The plan's upload (the second one to ask for item 0; the first is the survey's) loses the
    // vehicle's mission requests and ACKs for 10 s, longer than the uploader's 5 × 1.5 s of
    // retries; then the link is whole again.
    let firsts = std::cell::Cell::new(0u32);
    let lost_from: std::cell::Cell<Option<u64>> = std::cell::Cell::new(None);
    let mut hook = |o: &mut Out, now: u64| -> bool {
        let seq = match o {
            Out::Msg(MavMessage::MISSION_REQUEST_INT(r)) => Some(r.seq),
            Out::Msg(MavMessage::MISSION_REQUEST(r)) => Some(r.seq),
            _ => None,
        };
        if seq == Some(0) {
            firsts.set(firsts.get() + 1);
            if firsts.get() == 2 {
                lost_from.set(Some(now));
            }
        }
        let mission = seq.is_some() || matches!(o, Out::Msg(MavMessage::MISSION_ACK(_)));
        !(mission && lost_from.get().is_some_and(|t| now < t + 10_000_000))
    };
    let mut truth = None;
    while f.now_us < (MAX_S * 1e6) as u64 {
        f.step(&mut hook).unwrap();
        if f.daemon.session().stats().plan_complete {
            truth = Some(f.ap.sim().truth());
            break;
        }
    }
    let st = f.daemon.session().stats().clone();
    let truth = truth.unwrap_or_else(|| panic!("the plan was flown after all: {st:?}"));
    assert!(lost_from.get().is_some(), "the plan's upload was cut");
    assert!(st.uploads_failed >= 1, "{st:?}");
    assert!(st.uploads_completed >= 2, "survey, then the plan: {st:?}");
    assert!(goal_error(&f, &truth) < 6.0);
}

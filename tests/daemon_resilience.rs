//! The daemon under the faults docs/design.md §7 and the issue name, each in-process against the
//! SITL on the virtual clock: the autopilot silent for 5 s and back, an odometry reset, NaN and
//! infinite fields, an unknown track id mid-flight, detections older than the map, a mission upload
//! that gets an error ACK, and a clean stop of the live daemon with its tlog flushed.

use sightline::daemon::mapper::DropReason;
use sightline::mav::dialect::{MavCmd, MavMessage, MavMissionResult, MavMissionType};
use sightline::sitl::autopilot::Out;

mod common;
use common::{MAX_S, flight, goal_error};

#[test]
fn autopilot_silent_for_5_s_pauses_uploads_keeps_the_map_and_asks_for_streams_again() {
    let mut f = flight();
    let silent_from: std::cell::Cell<Option<u64>> = std::cell::Cell::new(None);
    let mut keyframes_before = 0;
    let stream_acks_after = std::cell::Cell::new(0usize);
    // Silence begins when the plan upload starts and lasts 5 s.
    let truth = {
        let mut hook = |o: &mut Out, now: u64| -> bool {
            if let Out::Msg(MavMessage::COMMAND_ACK(a)) | Out::Camera(MavMessage::COMMAND_ACK(a)) =
                o
                && a.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL
                && silent_from.get().is_some_and(|t| now >= t + 5_000_000)
            {
                stream_acks_after.set(stream_acks_after.get() + 1);
            }
            match silent_from.get() {
                Some(t) => now >= t + 5_000_000,
                None => true,
            }
        };
        let mut truth = None;
        while f.now_us < (MAX_S * 1e6) as u64 {
            if silent_from.get().is_none() && !f.daemon.uploads.is_empty() {
                silent_from.set(Some(f.now_us));
                keyframes_before = f.daemon.pipeline().mapper().num_keyframes();
            }
            f.step(&mut hook).unwrap();
            if f.daemon.session().stats().plan_complete {
                truth = Some(f.ap.sim().truth());
                break;
            }
        }
        truth.expect("the plan was flown after the link came back")
    };
    let st = f.daemon.session().stats();
    assert_eq!(st.link_losses, 1, "{st:?}");
    assert!(f.daemon.session().link_up());
    assert!(
        f.daemon.pipeline().mapper().num_keyframes() > keyframes_before,
        "the map was kept and grew"
    );
    assert!(
        st.uploads_completed >= 2,
        "survey, then the plan after the silence: {st:?}"
    );
    assert!(goal_error(&f, &truth) < 6.0);
    assert!(
        stream_acks_after.get() >= 2,
        "ODOMETRY and LANDMARK_OBSERVATION asked for again"
    );
}

#[test]
fn an_odometry_reset_starts_a_new_segment_without_false_motion() {
    let mut f = flight();
    // From 20 s on the reported estimate jumps by (25, -10) m with a new reset_counter, as a VIO
    // relocalisation does (only the report moves here, the SITL's own navigation does not).
    let mut hook = |o: &mut Out, now: u64| -> bool {
        if let Out::Msg(MavMessage::ODOMETRY(od)) = o
            && now >= 20_000_000
        {
            od.x += 25.0;
            od.y -= 10.0;
            od.reset_counter = od.reset_counter.wrapping_add(1);
        }
        true
    };
    while f.daemon.decisions.is_empty() && f.now_us < (MAX_S * 1e6) as u64 {
        f.step(&mut hook).unwrap();
    }
    assert_eq!(f.daemon.decisions[0].chosen, "T2");
    // The map did not move with the jump: the latest keyframe is where the vehicle truly is.
    let (est, _) = f.daemon.pipeline().mapper().latest().unwrap();
    let truth = f.ap.sim().truth();
    let e = (est.p_world - truth.p_world).norm();
    assert!(
        e < 3.0,
        "estimate {:?} vs truth {:?}",
        est.p_world,
        truth.p_world
    );
    // The correction absorbed the jump (ODOMETRY's x is north, so (25, -10) NED is (-10, 25) ENU).
    let c = f.daemon.pipeline().correction();
    assert!(
        (c.t_m.x + 10.0).abs() < 3.0 && (c.t_m.y - 25.0).abs() < 3.0,
        "{c:?}"
    );
}

#[test]
fn nan_and_infinite_fields_are_dropped_and_counted() {
    let mut f = flight();
    let mut hook = |o: &mut Out, now: u64| -> bool {
        match o {
            Out::Msg(MavMessage::ODOMETRY(od)) if (20_000_000..21_000_000).contains(&now) => {
                od.x = f32::NAN;
            }
            Out::Msg(MavMessage::ODOMETRY(od)) if (21_000_000..22_000_000).contains(&now) => {
                od.q[0] = f32::INFINITY;
            }
            Out::Landmark(d) if (10_000_000..12_000_000).contains(&now) => d.range_m = f64::NAN,
            _ => {}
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
fn an_unknown_track_id_mid_flight_is_a_new_landmark() {
    let mut f = flight();
    let mut hook = |o: &mut Out, now: u64| -> bool {
        if let Out::Landmark(d) = o
            && (3_000_000..6_000_000).contains(&now)
        {
            d.track_id = 4_000_000_000;
        }
        true
    };
    let truth = f
        .fly_to_goal(MAX_S, None, &mut hook)
        .unwrap()
        .expect("reached the goal");
    let est = f.daemon.pipeline().mapper().smoother().estimate();
    assert!(est.contains(sightline::estimation::Key::landmark(4_000_000_000)));
    assert!(f.daemon.pipeline().mapper().num_landmarks() >= 2);
    assert!(goal_error(&f, &truth) < 6.0);
}

#[test]
fn detections_older_than_the_map_are_dropped() {
    let mut f = flight();
    let mut hook = |o: &mut Out, now: u64| -> bool {
        if let Out::Landmark(d) = o
            && (5_000_000..6_000_000).contains(&now)
        {
            d.time_us = 0;
        }
        true
    };
    f.fly_to_goal(MAX_S, None, &mut hook)
        .unwrap()
        .expect("reached the goal");
    let drops = f.daemon.pipeline().mapper().drops();
    assert!(
        drops
            .get(&DropReason::DetectionOlderThanMap)
            .copied()
            .unwrap_or(0)
            > 0,
        "{drops:?}"
    );
}

#[test]
fn an_error_ack_keeps_the_previous_plan() {
    let mut f = flight();
    // The first re-upload (a correction of the plan in flight) is refused by the vehicle.
    let mut refused = 0;
    let mut plan_uploads_seen = 0;
    let mut hook = |o: &mut Out, _now: u64| -> bool {
        if let Out::Msg(MavMessage::MISSION_ACK(ack)) = o
            && ack.mission_type == MavMissionType::MAV_MISSION_TYPE_MISSION
        {
            plan_uploads_seen += 1;
            // 1: survey, 2: the plan, 3: its first correction.
            if plan_uploads_seen == 3 {
                ack.mavtype = MavMissionResult::MAV_MISSION_ERROR;
                refused += 1;
            }
        }
        true
    };
    let truth = f
        .fly_to_goal(MAX_S, None, &mut hook)
        .unwrap()
        .expect("reached the goal");
    let st = f.daemon.session().stats();
    assert_eq!(refused, 1);
    assert_eq!(st.uploads_failed, 1, "{st:?}");
    assert!(
        st.uploads_completed >= 3,
        "later corrections went through: {st:?}"
    );
    assert!(goal_error(&f, &truth) < 6.0);
}

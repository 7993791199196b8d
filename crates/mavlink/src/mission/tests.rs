//! Tests of the mission state machines: hand-written sequences, and server against uploader
//! through a lossy link driven by a virtual clock.

// The legacy MISSION_REQUEST/MISSION_ITEM and the *_INT frame names are deprecated in the XML but
// ArduPilot and older clients still use them, which is why this module speaks them.
#![allow(deprecated)]

use super::*;
use crate::dialect::*;
use crate::frame::{DecodeEvent, FrameDecoder, FrameEncoder};

const GCS: Sender = Sender {
    sysid: 255,
    compid: 190,
};
const VEHICLE: Sender = Sender {
    sysid: 1,
    compid: 1,
};

#[allow(deprecated)] // GLOBAL_RELATIVE_ALT_INT: what missions carry in practice
fn wp(seq: u16, lat_deg_e7: i32, lon_deg_e7: i32, alt_m: f32) -> MISSION_ITEM_INT_DATA {
    MISSION_ITEM_INT_DATA {
        seq,
        x: lat_deg_e7,
        y: lon_deg_e7,
        z: alt_m,
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        target_system: 1,
        target_component: 1,
        autocontinue: 1,
        ..Default::default()
    }
}

/// Home placeholder plus `n` waypoints.
fn plan(n: u16) -> Vec<MISSION_ITEM_INT_DATA> {
    let mut items = vec![MISSION_ITEM_INT_DATA {
        frame: MavFrame::MAV_FRAME_GLOBAL,
        ..wp(0, 473_977_420, 85_455_940, 0.0)
    }];
    for i in 1..=n {
        items.push(wp(i, 473_977_420 + i32::from(i) * 100, 85_455_940, 20.0));
    }
    items
}

fn count(n: u16, t: MavMissionType) -> DialectMessage {
    MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: n,
        target_system: 1,
        target_component: 1,
        mission_type: t,
        opaque_id: 0,
    })
    .into()
}

fn item_msg(item: &MISSION_ITEM_INT_DATA, t: MavMissionType) -> DialectMessage {
    let mut item = item.clone();
    item.mission_type = t;
    MavMessage::MISSION_ITEM_INT(item).into()
}

fn requested_seq(msgs: &[DialectMessage]) -> Option<(u16, bool)> {
    match msgs {
        [m] => match m.as_standard()? {
            MavMessage::MISSION_REQUEST_INT(r) => Some((r.seq, true)),
            MavMessage::MISSION_REQUEST(r) => Some((r.seq, false)),
            _ => None,
        },
        _ => None,
    }
}

fn ack_of(msgs: &[DialectMessage]) -> Option<MISSION_ACK_DATA> {
    match msgs {
        [m] => match m.as_standard()? {
            MavMessage::MISSION_ACK(a) => Some(a.clone()),
            _ => None,
        },
        _ => None,
    }
}

/// Uploads `items` by hand, item by item, as a careful client would.
fn upload_by_hand(
    server: &mut MissionServer,
    items: &[MISSION_ITEM_INT_DATA],
    t: MavMissionType,
) -> MISSION_ACK_DATA {
    let mut out = server.on_message(GCS, &count(items.len() as u16, t), 0.0);
    for (i, item) in items.iter().enumerate() {
        assert_eq!(requested_seq(&out).map(|r| r.0), Some(i as u16), "{out:?}");
        let mut item = item.clone();
        item.seq = i as u16;
        out = server.on_message(GCS, &item_msg(&item, t), 0.1);
    }
    ack_of(&out).expect("final ACK")
}

#[test]
fn upload_then_download_gives_back_the_plan() {
    let mut server = MissionServer::new(MissionServerConfig::default());
    let items = plan(3);
    let ack = upload_by_hand(
        &mut server,
        &items,
        MavMissionType::MAV_MISSION_TYPE_MISSION,
    );
    assert_eq!(ack.mavtype, MavMissionResult::MAV_MISSION_ACCEPTED);
    assert_eq!((ack.target_system, ack.target_component), (255, 190));
    let id = server.opaque_id(MavMissionType::MAV_MISSION_TYPE_MISSION);
    assert_ne!(id, 0);
    assert_eq!(ack.opaque_id, id);
    assert_eq!(
        server.take_events(),
        vec![MissionServerEvent::PlanChanged(
            MavMissionType::MAV_MISSION_TYPE_MISSION
        )]
    );

    let list = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    });
    let out = server.on_message(GCS, &list.into(), 1.0);
    let Some(MavMessage::MISSION_COUNT(c)) = out[0].as_standard() else {
        panic!("{out:?}")
    };
    assert_eq!((c.count, c.opaque_id), (4, id));
    for (i, sent) in items.iter().enumerate() {
        let req = MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq: i as u16,
            target_system: 1,
            target_component: 1,
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        });
        let out = server.on_message(GCS, &req.into(), 1.0);
        let Some(MavMessage::MISSION_ITEM_INT(got)) = out[0].as_standard() else {
            panic!("{out:?}")
        };
        assert_eq!(
            (got.seq, got.x, got.y, got.z),
            (sent.seq, sent.x, sent.y, sent.z)
        );
        assert_eq!((got.frame, got.command), (sent.frame, sent.command));
        assert_eq!((got.target_system, got.target_component), (255, 190));
        assert_eq!(got.current, u8::from(i == 0));
    }
    // Past the end: INVALID_SEQUENCE.
    let req = MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
        seq: 4,
        target_system: 1,
        target_component: 1,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    });
    let ack = ack_of(&server.on_message(GCS, &req.into(), 1.0)).unwrap();
    assert_eq!(ack.mavtype, MavMissionResult::MAV_MISSION_INVALID_SEQUENCE);
    // The same plan uploaded again gets the same id; a different one another id.
    upload_by_hand(
        &mut server,
        &items,
        MavMissionType::MAV_MISSION_TYPE_MISSION,
    );
    assert_eq!(
        server.opaque_id(MavMissionType::MAV_MISSION_TYPE_MISSION),
        id
    );
    upload_by_hand(
        &mut server,
        &plan(2),
        MavMissionType::MAV_MISSION_TYPE_MISSION,
    );
    assert_ne!(
        server.opaque_id(MavMissionType::MAV_MISSION_TYPE_MISSION),
        id
    );
}

#[test]
fn ardupilot_exact_requests_with_message_40_and_accepts_float_items() {
    let mut server = MissionServer::new(MissionServerConfig {
        ardupilot_exact: true,
        ..Default::default()
    });
    let t = MavMissionType::MAV_MISSION_TYPE_MISSION;
    let out = server.on_message(GCS, &count(2, t), 0.0);
    assert_eq!(
        requested_seq(&out),
        Some((0, false)),
        "MISSION_REQUEST, not _INT"
    );
    #[allow(deprecated)]
    let float_item = MISSION_ITEM_DATA {
        seq: 0,
        x: 47.397_742,
        y: 8.545_594,
        z: 0.0,
        frame: MavFrame::MAV_FRAME_GLOBAL,
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    };
    let out = server.on_message(GCS, &MavMessage::MISSION_ITEM(float_item).into(), 0.1);
    assert_eq!(requested_seq(&out), Some((1, false)));
    let out = server.on_message(
        GCS,
        &item_msg(&wp(1, 473_977_520, 85_455_940, 20.0), t),
        0.2,
    );
    assert_eq!(
        ack_of(&out).unwrap().mavtype,
        MavMissionResult::MAV_MISSION_ACCEPTED
    );
    let stored = server.plan(t);
    // f32 degrees carry ~4e-6 deg (~0.4 m) at this latitude: the reason MISSION_ITEM_INT exists.
    assert!((stored[0].x - 473_977_420).abs() <= 40, "{}", stored[0].x);
    assert!((stored[0].y - 85_455_940).abs() <= 40, "{}", stored[0].y);
    // Download with the legacy request answers in degrees.
    let req = MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
        seq: 1,
        target_system: 1,
        target_component: 1,
        mission_type: t,
    });
    let out = server.on_message(GCS, &req.into(), 1.0);
    let Some(MavMessage::MISSION_ITEM(got)) = out[0].as_standard() else {
        panic!("{out:?}")
    };
    assert!(
        (f64::from(got.x) - 47.397_752).abs() < 1e-5 && (f64::from(got.y) - 8.545_594).abs() < 1e-5
    );
}

#[test]
fn duplicate_and_out_of_order_items_are_handled() {
    let mut server = MissionServer::new(MissionServerConfig::default());
    let t = MavMissionType::MAV_MISSION_TYPE_MISSION;
    let items = plan(3);
    server.on_message(GCS, &count(4, t), 0.0);
    let out = server.on_message(GCS, &item_msg(&items[0], t), 0.1);
    assert_eq!(requested_seq(&out), Some((1, true)));
    // Item 0 again (a duplicate): ignored.
    assert!(
        server
            .on_message(GCS, &item_msg(&items[0], t), 0.2)
            .is_empty()
    );
    // Item 3 before 1: the server asks for 1 again.
    assert_eq!(
        requested_seq(&server.on_message(GCS, &item_msg(&items[3], t), 0.3)),
        Some((1, true))
    );
    // Item seq far out of range: same.
    let mut far = items[2].clone();
    far.seq = 999;
    assert_eq!(
        requested_seq(&server.on_message(GCS, &item_msg(&far, t), 0.3)),
        Some((1, true))
    );
    for (i, item) in items.iter().enumerate().skip(1) {
        let out = server.on_message(GCS, &item_msg(item, t), 0.4);
        if i < 3 {
            assert_eq!(requested_seq(&out), Some((i as u16 + 1, true)));
        } else {
            assert_eq!(
                ack_of(&out).unwrap().mavtype,
                MavMissionResult::MAV_MISSION_ACCEPTED
            );
        }
    }
    assert_eq!(server.plan(t).len(), 4);
    // The uploader missed our ACK and repeats its last item: ACK again, once per repeat.
    let again = server.on_message(GCS, &item_msg(&items[3], t), 0.5);
    assert_eq!(
        ack_of(&again).unwrap().mavtype,
        MavMissionResult::MAV_MISSION_ACCEPTED
    );
}

#[test]
fn wrong_mission_type_and_foreign_targets_are_ignored() {
    let mut server = MissionServer::new(MissionServerConfig::default());
    let items = plan(1);
    server.on_message(
        GCS,
        &count(2, MavMissionType::MAV_MISSION_TYPE_MISSION),
        0.0,
    );
    // An item of another plan type does not touch the mission upload.
    assert!(
        server
            .on_message(
                GCS,
                &item_msg(&items[0], MavMissionType::MAV_MISSION_TYPE_FENCE),
                0.1
            )
            .is_empty()
    );
    assert!(server.upload_in_progress());
    // A message for system 2 is not for us.
    let mut other = items[0].clone();
    other.target_system = 2;
    assert!(
        server
            .on_message(
                GCS,
                &item_msg(&other, MavMissionType::MAV_MISSION_TYPE_MISSION),
                0.1
            )
            .is_empty()
    );
    // A second client trying to upload meanwhile is denied; the first continues.
    let out = server.on_message(
        Sender::new(1, 191),
        &count(3, MavMissionType::MAV_MISSION_TYPE_MISSION),
        0.2,
    );
    let ack = ack_of(&out).unwrap();
    assert_eq!(ack.mavtype, MavMissionResult::MAV_MISSION_DENIED);
    assert_eq!((ack.target_system, ack.target_component), (1, 191));
    let out = server.on_message(
        GCS,
        &item_msg(&items[0], MavMissionType::MAV_MISSION_TYPE_MISSION),
        0.3,
    );
    assert_eq!(requested_seq(&out), Some((1, true)));
    // MAV_MISSION_TYPE_ALL cannot be uploaded.
    let out = server.on_message(
        Sender::new(1, 191),
        &count(1, MavMissionType::MAV_MISSION_TYPE_ALL),
        0.3,
    );
    assert_eq!(
        ack_of(&out).unwrap().mavtype,
        MavMissionResult::MAV_MISSION_UNSUPPORTED
    );
}

#[test]
fn local_frames_are_refused_and_the_old_plan_stays() {
    let mut server = MissionServer::new(MissionServerConfig::default());
    let t = MavMissionType::MAV_MISSION_TYPE_MISSION;
    upload_by_hand(&mut server, &plan(2), t);
    let old = server.plan(t).to_vec();
    let mut items = plan(2);
    items[1].frame = MavFrame::MAV_FRAME_LOCAL_NED;
    server.on_message(GCS, &count(3, t), 0.0);
    server.on_message(GCS, &item_msg(&items[0], t), 0.1);
    let ack = ack_of(&server.on_message(GCS, &item_msg(&items[1], t), 0.2)).unwrap();
    assert_eq!(ack.mavtype, MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME);
    assert!(!server.upload_in_progress());
    assert_eq!(server.plan(t), &old[..]);
    // Latitude out of range names parameter 5.
    let mut bad = plan(1);
    bad[1].x = 910_000_000;
    server.on_message(GCS, &count(2, t), 1.0);
    server.on_message(GCS, &item_msg(&bad[0], t), 1.1);
    let ack = ack_of(&server.on_message(GCS, &item_msg(&bad[1], t), 1.2)).unwrap();
    assert_eq!(ack.mavtype, MavMissionResult::MAV_MISSION_INVALID_PARAM5_X);
}

#[test]
fn fence_and_rally_are_separate_plans_and_clear_all_clears() {
    let mut server = MissionServer::new(MissionServerConfig::default());
    upload_by_hand(
        &mut server,
        &plan(2),
        MavMissionType::MAV_MISSION_TYPE_MISSION,
    );
    upload_by_hand(
        &mut server,
        &plan(1)[1..],
        MavMissionType::MAV_MISSION_TYPE_RALLY,
    );
    assert_eq!(
        server.plan(MavMissionType::MAV_MISSION_TYPE_MISSION).len(),
        3
    );
    assert_eq!(server.plan(MavMissionType::MAV_MISSION_TYPE_RALLY).len(), 1);
    assert!(
        server
            .plan(MavMissionType::MAV_MISSION_TYPE_FENCE)
            .is_empty()
    );
    let clear = |t| {
        DialectMessage::from(MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: t,
        }))
    };
    let ack = ack_of(&server.on_message(GCS, &clear(MavMissionType::MAV_MISSION_TYPE_RALLY), 0.0))
        .unwrap();
    assert_eq!(ack.mavtype, MavMissionResult::MAV_MISSION_ACCEPTED);
    assert!(
        server
            .plan(MavMissionType::MAV_MISSION_TYPE_RALLY)
            .is_empty()
    );
    assert_eq!(
        server.plan(MavMissionType::MAV_MISSION_TYPE_MISSION).len(),
        3
    );
    server.on_message(GCS, &clear(MavMissionType::MAV_MISSION_TYPE_ALL), 0.0);
    assert!(
        server
            .plan(MavMissionType::MAV_MISSION_TYPE_MISSION)
            .is_empty()
    );
    assert_eq!(
        server.opaque_id(MavMissionType::MAV_MISSION_TYPE_MISSION),
        0
    );
    // An upload of zero items clears too.
    upload_by_hand(
        &mut server,
        &plan(1),
        MavMissionType::MAV_MISSION_TYPE_FENCE,
    );
    let ack =
        ack_of(&server.on_message(GCS, &count(0, MavMissionType::MAV_MISSION_TYPE_FENCE), 0.0))
            .unwrap();
    assert_eq!(ack.mavtype, MavMissionResult::MAV_MISSION_ACCEPTED);
    assert!(
        server
            .plan(MavMissionType::MAV_MISSION_TYPE_FENCE)
            .is_empty()
    );
}

#[test]
fn set_current_announces_mission_current() {
    let mut server = MissionServer::new(MissionServerConfig::default());
    upload_by_hand(
        &mut server,
        &plan(3),
        MavMissionType::MAV_MISSION_TYPE_MISSION,
    );
    server.take_events();
    let set = |seq| {
        DialectMessage::from(MavMessage::MISSION_SET_CURRENT(MISSION_SET_CURRENT_DATA {
            seq,
            target_system: 1,
            target_component: 1,
        }))
    };
    let out = server.on_message(GCS, &set(2), 0.0);
    let Some(MavMessage::MISSION_CURRENT(c)) = out[0].as_standard() else {
        panic!("{out:?}")
    };
    assert_eq!((c.seq, c.total), (2, 4));
    assert_eq!(
        c.mission_id,
        server.opaque_id(MavMissionType::MAV_MISSION_TYPE_MISSION)
    );
    assert_eq!(
        server.take_events(),
        vec![MissionServerEvent::CurrentChanged(2)]
    );
    assert!(server.on_message(GCS, &set(4), 0.0).is_empty());
    assert_eq!(server.current_seq(), 2);
    assert_eq!(
        server.set_current(9, MissionState::MISSION_STATE_ACTIVE),
        Err(MissionError::SeqOutOfRange { seq: 9, count: 4 })
    );
}

#[test]
fn server_re_requests_every_second_and_gives_up_after_eight() {
    let mut server = MissionServer::new(MissionServerConfig::default());
    let t = MavMissionType::MAV_MISSION_TYPE_MISSION;
    server.on_message(GCS, &count(3, t), 10.0);
    let mut re_requests = 0;
    let mut cancelled_at = None;
    for step in 1..=1000 {
        let now = 10.0 + f64::from(step) * 0.01;
        let out = server.on_tick(now);
        if requested_seq(&out) == Some((0, true)) {
            re_requests += 1;
        } else if let Some(ack) = ack_of(&out) {
            assert_eq!(
                ack.mavtype,
                MavMissionResult::MAV_MISSION_OPERATION_CANCELLED
            );
            cancelled_at = Some(now);
            break;
        }
    }
    assert_eq!(re_requests, 7, "at 1 s, 2 s, ... 7 s");
    let at = cancelled_at.expect("gives up");
    assert!((at - 18.0).abs() < 0.011, "{at}");
    assert!(!server.upload_in_progress());
    assert!(server.on_tick(30.0).is_empty());
}

// ---- the uploader against hand-written vehicle behaviour ----

fn request_int(seq: u16, t: MavMissionType) -> DialectMessage {
    MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
        seq,
        target_system: 255,
        target_component: 190,
        mission_type: t,
    })
    .into()
}

fn request_legacy(seq: u16) -> DialectMessage {
    MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
        seq,
        target_system: 255,
        target_component: 190,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
    })
    .into()
}

fn vehicle_ack(r: MavMissionResult) -> DialectMessage {
    MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: 255,
        target_component: 190,
        mavtype: r,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        opaque_id: 0,
    })
    .into()
}

fn sent_item_seq(out: &[DialectMessage]) -> Option<u16> {
    match out {
        [m] => match m.as_standard()? {
            MavMessage::MISSION_ITEM_INT(i) => Some(i.seq),
            _ => None,
        },
        _ => None,
    }
}

fn uploader(n: u16) -> MissionUploader {
    MissionUploader::new(
        UploaderConfig::default(),
        MavMissionType::MAV_MISSION_TYPE_MISSION,
        plan(n),
    )
    .unwrap()
}

#[test]
fn uploader_answers_both_request_kinds_and_repeats() {
    let mut up = uploader(2);
    let t = MavMissionType::MAV_MISSION_TYPE_MISSION;
    let out = up.start(0.0);
    assert!(matches!(out[0].as_standard(), Some(MavMessage::MISSION_COUNT(c)) if c.count == 3));
    assert_eq!(up.step(), &Step::AwaitingFirstRequest);
    assert_eq!(
        sent_item_seq(&up.on_message(VEHICLE, &request_legacy(0), 0.1)),
        Some(0)
    );
    assert_eq!(
        sent_item_seq(&up.on_message(VEHICLE, &request_int(1, t), 0.2)),
        Some(1)
    );
    // The same request again: the same item again.
    assert_eq!(
        sent_item_seq(&up.on_message(VEHICLE, &request_int(1, t), 0.3)),
        Some(1)
    );
    // A request of another plan type or from another system is ignored.
    assert!(
        up.on_message(
            VEHICLE,
            &request_int(2, MavMissionType::MAV_MISSION_TYPE_FENCE),
            0.3
        )
        .is_empty()
    );
    assert!(
        up.on_message(Sender::new(2, 1), &request_int(2, t), 0.3)
            .is_empty()
    );
    assert_eq!(
        sent_item_seq(&up.on_message(VEHICLE, &request_legacy(2), 0.4)),
        Some(2)
    );
    assert_eq!(up.step(), &Step::SendingItems { last_sent: 2 });
    up.on_message(
        VEHICLE,
        &vehicle_ack(MavMissionResult::MAV_MISSION_ACCEPTED),
        0.5,
    );
    assert_eq!(up.result(), Some(&UploadResult::Success));
    // Finished: nothing more is sent.
    assert!(up.on_message(VEHICLE, &request_int(0, t), 0.6).is_empty());
    assert!(up.on_tick(100.0).is_empty());
}

#[test]
fn uploader_names_protocol_violations_and_vehicle_errors() {
    let t = MavMissionType::MAV_MISSION_TYPE_MISSION;
    let mut up = uploader(2);
    up.start(0.0);
    let out = up.on_message(VEHICLE, &request_int(7, t), 0.1);
    assert_eq!(
        up.result(),
        Some(&UploadResult::ProtocolError(
            ProtocolViolation::RequestOutOfRange { seq: 7, count: 3 }
        ))
    );
    assert_eq!(
        ack_of(&out).unwrap().mavtype,
        MavMissionResult::MAV_MISSION_OPERATION_CANCELLED
    );

    let mut up = uploader(2);
    up.start(0.0);
    up.on_message(VEHICLE, &request_int(0, t), 0.1);
    up.on_message(
        VEHICLE,
        &vehicle_ack(MavMissionResult::MAV_MISSION_ACCEPTED),
        0.2,
    );
    assert_eq!(
        up.result(),
        Some(&UploadResult::ProtocolError(
            ProtocolViolation::AcceptedEarly {
                items_sent: 1,
                count: 3
            }
        ))
    );

    for (ack, expect) in [
        (
            MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME,
            UploadResult::UnsupportedFrame,
        ),
        (
            MavMissionResult::MAV_MISSION_NO_SPACE,
            UploadResult::NoSpace,
        ),
        (MavMissionResult::MAV_MISSION_DENIED, UploadResult::Denied),
        (
            MavMissionResult::MAV_MISSION_INVALID_PARAM6_Y,
            UploadResult::InvalidParam(6),
        ),
        (
            MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
            UploadResult::CancelledByVehicle,
        ),
    ] {
        let mut up = uploader(2);
        up.start(0.0);
        up.on_message(VEHICLE, &vehicle_ack(ack), 0.1);
        assert_eq!(up.result(), Some(&expect));
    }

    let mut up = uploader(1);
    up.start(0.0);
    let out = up.cancel();
    assert_eq!(
        ack_of(&out).unwrap().mavtype,
        MavMissionResult::MAV_MISSION_OPERATION_CANCELLED
    );
    assert_eq!(up.result(), Some(&UploadResult::Cancelled));
}

#[test]
fn uploader_retries_five_times_then_times_out() {
    let mut up = uploader(1);
    up.start(0.0);
    let mut resent = Vec::new();
    let mut now = 0.0;
    let mut tick = 0u32;
    while up.result().is_none() && now < 60.0 {
        tick += 1;
        now = f64::from(tick) * 0.01;
        let out = up.on_tick(now);
        if !out.is_empty() {
            resent.push(now);
            assert!(matches!(
                out[0].as_standard(),
                Some(MavMessage::MISSION_COUNT(_))
            ));
        }
    }
    assert_eq!(resent.len(), 5);
    assert_eq!(up.result(), Some(&UploadResult::Timeout));
    // Each of the six waits may end one 10 ms tick late.
    assert!(
        (9.0..9.07).contains(&now),
        "1.5 s x (1 + 5 retries), got {now}"
    );
    // A request resets the retry budget: it re-sends that item, not the count.
    let mut up = uploader(1);
    up.start(0.0);
    up.on_message(
        VEHICLE,
        &request_int(1, MavMissionType::MAV_MISSION_TYPE_MISSION),
        1.0,
    );
    assert_eq!(sent_item_seq(&up.on_tick(2.6)), Some(1));
    assert_eq!(up.resends(), 1);
}

// ---- server and uploader through a lossy link on a virtual clock ----

/// One direction of a link: frames through real encoding, every `drop_every`-th frame lost.
struct LossyPipe {
    encoder: FrameEncoder,
    decoder: FrameDecoder,
    drop_every: Option<usize>,
    sent: usize,
    dropped: usize,
    in_flight: Vec<(f64, Vec<u8>)>,
}

impl LossyPipe {
    fn new(from: Sender, drop_every: Option<usize>) -> Self {
        Self {
            encoder: FrameEncoder::new(from.sysid, from.compid),
            decoder: FrameDecoder::new(),
            drop_every,
            sent: 0,
            dropped: 0,
            in_flight: Vec::new(),
        }
    }

    fn send(&mut self, now: f64, msgs: Vec<DialectMessage>) {
        for m in msgs {
            self.sent += 1;
            let bytes = self.encoder.encode(&m).unwrap();
            if self.drop_every.is_some_and(|k| self.sent.is_multiple_of(k)) {
                self.dropped += 1;
                continue;
            }
            self.in_flight.push((now + 0.02, bytes));
        }
    }

    fn deliver(&mut self, now: f64) -> Vec<(Sender, DialectMessage)> {
        let (due, later): (Vec<_>, Vec<_>) = self.in_flight.drain(..).partition(|(t, _)| *t <= now);
        self.in_flight = later;
        let mut out = Vec::new();
        for (_, bytes) in due {
            for e in self.decoder.decode_datagram(&bytes) {
                if let DecodeEvent::Frame(f) = e {
                    out.push((
                        Sender::new(f.header.sysid, f.header.compid),
                        f.message.unwrap(),
                    ));
                }
            }
        }
        out
    }
}

/// Runs an upload to completion on a virtual clock; returns (result, seconds, frames dropped).
fn run_upload(
    server: &mut MissionServer,
    items: Vec<MISSION_ITEM_INT_DATA>,
    drop_every: Option<usize>,
) -> (UploadResult, f64, usize) {
    let mut up = MissionUploader::new(
        UploaderConfig::default(),
        MavMissionType::MAV_MISSION_TYPE_MISSION,
        items,
    )
    .unwrap();
    let mut to_vehicle = LossyPipe::new(GCS, drop_every);
    let mut to_gcs = LossyPipe::new(VEHICLE, drop_every);
    let dt = 0.01;
    let mut now = 0.0;
    to_vehicle.send(now, up.start(now));
    while up.result().is_none() && now < 120.0 {
        now += dt;
        for (from, msg) in to_vehicle.deliver(now) {
            let out = server.on_message(from, &msg, now);
            to_gcs.send(now, out);
        }
        let out = server.on_tick(now);
        to_gcs.send(now, out);
        for (from, msg) in to_gcs.deliver(now) {
            let out = up.on_message(from, &msg, now);
            to_vehicle.send(now, out);
        }
        let out = up.on_tick(now);
        to_vehicle.send(now, out);
    }
    (
        up.result().cloned().expect("finished"),
        now,
        to_vehicle.dropped + to_gcs.dropped,
    )
}

#[test]
fn upload_completes_through_a_lossless_link_quickly() {
    let mut server = MissionServer::new(MissionServerConfig::default());
    let items = plan(10);
    let (result, secs, _) = run_upload(&mut server, items.clone(), None);
    assert_eq!(result, UploadResult::Success);
    assert!(secs < 1.0, "{secs}");
    let stored = server.plan(MavMissionType::MAV_MISSION_TYPE_MISSION);
    assert_eq!(stored.len(), 11);
    for (a, b) in stored.iter().zip(&items) {
        assert_eq!((a.x, a.y, a.z, a.seq), (b.x, b.y, b.z, b.seq));
    }
}

#[test]
fn upload_completes_when_every_kth_frame_is_lost() {
    for k in [2, 3, 4, 5, 7] {
        for exact in [false, true] {
            let mut server = MissionServer::new(MissionServerConfig {
                ardupilot_exact: exact,
                ..Default::default()
            });
            let (result, secs, dropped) = run_upload(&mut server, plan(8), Some(k));
            assert_eq!(
                result,
                UploadResult::Success,
                "k={k} exact={exact} after {secs} s"
            );
            assert!(dropped > 0);
            assert_eq!(
                server.plan(MavMissionType::MAV_MISSION_TYPE_MISSION).len(),
                9,
                "k={k}"
            );
            assert!(!server.upload_in_progress());
        }
    }
}

#[test]
fn upload_times_out_when_everything_is_lost() {
    let mut server = MissionServer::new(MissionServerConfig::default());
    let (result, secs, _) = run_upload(&mut server, plan(3), Some(1));
    assert_eq!(result, UploadResult::Timeout);
    assert!((9.0..9.07).contains(&secs), "{secs}");
    assert!(
        server
            .plan(MavMissionType::MAV_MISSION_TYPE_MISSION)
            .is_empty()
    );
}

// ---- the downloader ----

/// Runs a download against `server` through lossy pipes; returns it when finished.
fn run_download(server: &mut MissionServer, drop_every: Option<usize>) -> (MissionDownloader, f64) {
    let mut down = MissionDownloader::new(
        UploaderConfig::default(),
        MavMissionType::MAV_MISSION_TYPE_MISSION,
    );
    let mut to_vehicle = LossyPipe::new(GCS, drop_every);
    let mut to_gcs = LossyPipe::new(VEHICLE, drop_every);
    let mut tick = 0u32;
    let mut now = 0.0;
    to_vehicle.send(now, down.start(now));
    while down.result().is_none() && now < 120.0 {
        tick += 1;
        now = f64::from(tick) * 0.01;
        for (from, msg) in to_vehicle.deliver(now) {
            let out = server.on_message(from, &msg, now);
            to_gcs.send(now, out);
        }
        for (from, msg) in to_gcs.deliver(now) {
            let out = down.on_message(from, &msg, now);
            to_vehicle.send(now, out);
        }
        let out = down.on_tick(now);
        to_vehicle.send(now, out);
    }
    (down, now)
}

#[test]
fn download_returns_what_was_uploaded_even_through_loss() {
    for drop_every in [None, Some(2), Some(3), Some(5)] {
        let mut server = MissionServer::new(MissionServerConfig::default());
        let items = plan(6);
        upload_by_hand(
            &mut server,
            &items,
            MavMissionType::MAV_MISSION_TYPE_MISSION,
        );
        let (down, secs) = run_download(&mut server, drop_every);
        assert_eq!(
            down.result(),
            Some(&UploadResult::Success),
            "{drop_every:?} after {secs} s"
        );
        assert_eq!(
            down.opaque_id(),
            server.opaque_id(MavMissionType::MAV_MISSION_TYPE_MISSION)
        );
        let got = down.items();
        assert_eq!(got.len(), items.len());
        // The download marks the current item; otherwise the items are the stored ones.
        assert_eq!(
            got.iter().map(|i| i.current).collect::<Vec<_>>(),
            [1, 0, 0, 0, 0, 0, 0]
        );
        for (a, b) in got
            .iter()
            .zip(server.plan(MavMissionType::MAV_MISSION_TYPE_MISSION))
        {
            assert_eq!(
                MISSION_ITEM_INT_DATA {
                    current: 0,
                    ..a.clone()
                },
                *b,
                "{drop_every:?}"
            );
        }
    }
}

#[test]
fn download_of_an_empty_plan_and_timeouts() {
    let mut server = MissionServer::new(MissionServerConfig::default());
    let (down, _) = run_download(&mut server, None);
    assert_eq!(down.result(), Some(&UploadResult::Success));
    assert!(down.items().is_empty());
    let (down, secs) = run_download(&mut server, Some(1));
    assert_eq!(down.result(), Some(&UploadResult::Timeout));
    assert!((9.0..9.07).contains(&secs), "{secs}");
    // Hand-written: stale items are ignored, a vehicle error ends the download.
    let mut down = MissionDownloader::new(
        UploaderConfig::default(),
        MavMissionType::MAV_MISSION_TYPE_MISSION,
    );
    down.start(0.0);
    let c = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: 2,
        target_system: 255,
        target_component: 190,
        mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        opaque_id: 77,
    });
    let out = down.on_message(VEHICLE, &c.into(), 0.1);
    assert_eq!(requested_seq(&out), Some((0, true)));
    let mut stale = wp(1, 1, 1, 1.0);
    stale.mission_type = MavMissionType::MAV_MISSION_TYPE_MISSION;
    assert!(
        down.on_message(VEHICLE, &MavMessage::MISSION_ITEM_INT(stale).into(), 0.2)
            .is_empty()
    );
    down.on_message(
        VEHICLE,
        &vehicle_ack(MavMissionResult::MAV_MISSION_INVALID_SEQUENCE),
        0.3,
    );
    assert_eq!(down.result(), Some(&UploadResult::InvalidSequence));
    assert_eq!(down.opaque_id(), 77);
}

// ---- the retry rule both directions share (transfer.rs) ----

/// Pins the rule of `transfer.rs` in both directions: progress refills the budget; our own
/// resends (deadline passed, or re-asking after an out-of-sequence answer) spend it; answering
/// the partner's repeat restarts the deadline without refilling; a duplicate answer changes
/// nothing. Before the split the uploader refilled on every request and the downloader on every
/// request it sent, so the two gave up at different times for the same losses.
#[test]
fn both_directions_spend_and_refill_retries_by_one_rule() {
    let t = MavMissionType::MAV_MISSION_TYPE_MISSION;
    // Upload: the vehicle's repeat is answered but does not refill the budget.
    let mut up = uploader(2);
    up.start(0.0);
    assert_eq!(
        sent_item_seq(&up.on_message(VEHICLE, &request_int(0, t), 0.1)),
        Some(0)
    );
    assert_eq!(up.transfer().retries_left(), Some(5));
    assert_eq!(sent_item_seq(&up.on_tick(1.6)), Some(0), "deadline passed");
    assert_eq!(up.transfer().retries_left(), Some(4));
    assert_eq!(
        sent_item_seq(&up.on_message(VEHICLE, &request_int(0, t), 2.0)),
        Some(0),
        "the vehicle asks again: answered"
    );
    assert_eq!(up.transfer().retries_left(), Some(4), "not refilled");
    assert_eq!(
        up.transfer().deadline_s(),
        Some(3.5),
        "but the deadline restarts"
    );
    assert!(up.on_tick(3.4).is_empty());
    let mut gave_up_at = None;
    for i in 0..=40 {
        let now = 3.5 + f64::from(i) * 0.5;
        up.on_tick(now);
        if up.result().is_some() {
            gave_up_at = Some(now);
            break;
        }
    }
    assert_eq!(up.result(), Some(&TransferResult::Timeout));
    assert_eq!(
        gave_up_at,
        Some(9.5),
        "4 more resends at 3.5 … 8.0, then 1.5 s"
    );
    assert_eq!((up.resends(), up.rerequests()), (5, 1));
    // A request for a new item is progress: the budget is full again.
    let mut up = uploader(2);
    up.start(0.0);
    up.on_message(VEHICLE, &request_int(0, t), 0.1);
    up.on_tick(1.6);
    up.on_message(VEHICLE, &request_int(1, t), 1.7);
    assert_eq!(up.transfer().retries_left(), Some(5));

    // Download: a duplicate item changes nothing; an item ahead of sequence is re-asked at once
    // and spends a retry, so a vehicle that keeps answering wrongly ends in Timeout.
    let mut down = MissionDownloader::new(UploaderConfig::default(), t);
    down.start(0.0);
    let c = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: 3,
        target_system: 255,
        target_component: 190,
        mission_type: t,
        opaque_id: 0,
    });
    assert_eq!(
        requested_seq(&down.on_message(VEHICLE, &c.clone().into(), 0.1)),
        Some((0, true))
    );
    let item = |seq: u16| {
        let mut i = wp(seq, 1, 1, 1.0);
        (i.target_system, i.target_component) = (255, 190);
        DialectMessage::from(MavMessage::MISSION_ITEM_INT(i))
    };
    assert_eq!(
        requested_seq(&down.on_message(VEHICLE, &item(0), 0.2)),
        Some((1, true))
    );
    assert_eq!(down.transfer().retries_left(), Some(5));
    assert_eq!(down.transfer().deadline_s(), Some(1.7));
    assert!(
        down.on_message(VEHICLE, &item(0), 1.0).is_empty(),
        "duplicate"
    );
    assert!(
        down.on_message(VEHICLE, &c.into(), 1.0).is_empty(),
        "second COUNT"
    );
    assert_eq!(down.transfer().retries_left(), Some(5));
    assert_eq!(
        down.transfer().deadline_s(),
        Some(1.7),
        "the deadline stays"
    );
    for left in (0..5).rev() {
        assert_eq!(
            requested_seq(&down.on_message(VEHICLE, &item(2), 1.1)),
            Some((1, true)),
            "out of sequence: item 1 asked for again at once"
        );
        assert_eq!(down.transfer().retries_left(), Some(left));
    }
    assert!(down.on_message(VEHICLE, &item(2), 1.2).is_empty());
    assert_eq!(down.result(), Some(&TransferResult::Timeout));
    assert_eq!((down.resends(), down.rerequests()), (5, 0));
    assert_eq!(down.items().len(), 1);
}

/// The vehicle's server runs on the same machine with its own policy: no retry limit, a
/// deadline of `give_up_s` after the last item, and an out-of-order item re-requested at once.
#[test]
fn the_server_re_requests_out_of_order_items_through_the_same_machine() {
    let mut server = MissionServer::new(MissionServerConfig::default());
    let t = MavMissionType::MAV_MISSION_TYPE_MISSION;
    let items = plan(2);
    server.on_message(GCS, &count(3, t), 0.0);
    server.on_message(GCS, &item_msg(&items[0], t), 0.5);
    for k in 0..20 {
        assert_eq!(
            requested_seq(&server.on_message(
                GCS,
                &item_msg(&items[2], t),
                0.6 + f64::from(k) * 0.1
            )),
            Some((1, true))
        );
    }
    assert!(server.upload_in_progress(), "no retry limit on the vehicle");
    // Give-up counts from the last progress (0.5 s), not from the last re-request.
    assert_eq!(requested_seq(&server.on_tick(8.4)), Some((1, true)));
    let ack = ack_of(&server.on_tick(8.5)).expect("gives up");
    assert_eq!(
        ack.mavtype,
        MavMissionResult::MAV_MISSION_OPERATION_CANCELLED
    );
    assert!(!server.upload_in_progress());
}

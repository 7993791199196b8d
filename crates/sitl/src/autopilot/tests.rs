//! Unit tests of the autopilot state machine: frames in, messages out, on a virtual clock.

use super::*;
use sightline_mavlink::adapter::{GeodeticOrigin, set_gps_global_origin_message};
use sightline_mavlink::dialect::{DialectMessage, MavMessage};
use sightline_mavlink::frame::{DecodeEvent, FrameDecoder, FrameEncoder};

const GCS: usize = 0;
const COMPANION: usize = 1;

fn world() -> World {
    World::from_toml(
        r#"
        name = "test"
        seed = 1
        [origin]
        lat_deg = 32.7767
        lon_deg = 35.0231
        alt_m = 200.0
        at_boot = false
        [start]
        p_enu_m = [0.0, 0.0, 10.0]
        [goal]
        p_enu_m = [50.0, 0.0, 10.0]
        "#,
    )
    .unwrap()
}

struct Bench {
    ap: Autopilot,
    enc: [FrameEncoder; 2],
}

impl Bench {
    fn new() -> Self {
        Self {
            ap: Autopilot::new(world(), 1, AutopilotOptions::default()).unwrap(),
            enc: [FrameEncoder::new(255, 190), FrameEncoder::new(1, 195)],
        }
    }

    /// Frames `msg` as peer `ch` would, decodes it, feeds it; returns what the autopilot said.
    fn send(&mut self, ch: usize, msg: MavMessage) -> Vec<(Dest, Out)> {
        let bytes = self.enc[ch].encode(&DialectMessage::from(msg)).unwrap();
        self.send_bytes(ch, &bytes)
    }

    fn send_bytes(&mut self, ch: usize, bytes: &[u8]) -> Vec<(Dest, Out)> {
        for ev in FrameDecoder::new().decode_datagram(bytes) {
            if let DecodeEvent::Frame(f) = ev {
                self.ap.on_frame(Dest::Peer(ch), &f, 0.0);
            }
        }
        self.ap.take_out()
    }

    fn origin(&mut self) {
        let o = GeodeticOrigin::new(32.7767, 35.0231, 200.0).unwrap();
        let m = set_gps_global_origin_message(&o, 1, 0);
        self.send(GCS, m.as_standard().unwrap().clone());
    }

    fn command(&mut self, ch: usize, cmd: apm::MavCmd, p: [f32; 7]) -> Vec<(Dest, Out)> {
        self.send(
            ch,
            MavMessage::COMMAND_LONG(apm::COMMAND_LONG_DATA {
                param1: p[0],
                param2: p[1],
                param3: p[2],
                param4: p[3],
                param5: p[4],
                param6: p[5],
                param7: p[6],
                command: cmd,
                target_system: 1,
                target_component: 1,
                confirmation: 0,
            }),
        )
    }

    /// Takes off in GUIDED to 10 m.
    fn airborne(&mut self) {
        use apm::MavCmd as C;
        self.command(GCS, C::MAV_CMD_DO_SET_MODE, [1.0, 4.0, 0., 0., 0., 0., 0.]);
        self.command(
            GCS,
            C::MAV_CMD_COMPONENT_ARM_DISARM,
            [1.0, 0., 0., 0., 0., 0., 0.],
        );
        self.command(GCS, C::MAV_CMD_NAV_TAKEOFF, [0., 0., 0., 0., 0., 0., 10.0]);
        let t = self.ap.time_us();
        self.ap.advance_to(t + 10_000_000);
    }

    fn state_is_finite(&self) -> bool {
        let s = &self.ap.sim().vehicle.state;
        s.p_nav.iter().chain(s.p_true.iter()).all(|v| v.is_finite())
            && s.v_true.iter().all(|v| v.is_finite())
            && s.yaw_nav.is_finite()
            && s.yaw_true.is_finite()
    }
}

fn msgs(out: &[(Dest, Out)]) -> Vec<(Dest, MavMessage)> {
    out.iter()
        .filter_map(|(d, o)| match o {
            Out::Msg(m) => Some((*d, m.clone())),
            _ => None,
        })
        .collect()
}

fn ack(out: &[(Dest, Out)], cmd: apm::MavCmd) -> Option<apm::MavResult> {
    msgs(out).into_iter().find_map(|(_, m)| match m {
        MavMessage::COMMAND_ACK(a) if a.command == cmd => Some(a.result),
        _ => None,
    })
}

fn count_id(out: &[(Dest, Out)], dest: Dest, id: u32) -> usize {
    msgs(out)
        .iter()
        .filter(|(d, m)| *d == dest && m.message_id() == id)
        .count()
}

fn item(seq: u16, cmd: apm::MavCmd, frame: apm::MavFrame, p1: f32, z: f32) -> MavMessage {
    MavMessage::MISSION_ITEM_INT(apm::MISSION_ITEM_INT_DATA {
        param1: p1,
        x: if frame == apm::MavFrame::MAV_FRAME_MISSION {
            0
        } else {
            327_767_000 + i32::from(seq) * 100
        },
        y: if frame == apm::MavFrame::MAV_FRAME_MISSION {
            0
        } else {
            350_231_000
        },
        z,
        seq,
        command: cmd,
        frame,
        target_system: 1,
        target_component: 1,
        autocontinue: 1,
        ..Default::default()
    })
}

fn count(n: u16) -> MavMessage {
    MavMessage::MISSION_COUNT(apm::MISSION_COUNT_DATA {
        count: n,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    })
}

fn mission_acks(out: &[(Dest, Out)]) -> Vec<(Dest, apm::MavMissionResult)> {
    msgs(out)
        .into_iter()
        .filter_map(|(d, m)| match m {
            MavMessage::MISSION_ACK(a) => Some((d, a.mavtype)),
            _ => None,
        })
        .collect()
}

#[test]
fn items_are_requested_with_mission_request_40_by_default() {
    let mut b = Bench::new();
    let out = b.send(COMPANION, count(2));
    assert!(matches!(
        msgs(&out)[0],
        (Dest::Peer(COMPANION), MavMessage::MISSION_REQUEST(ref r)) if r.seq == 0
    ));
}

#[test]
fn mission_replies_and_rerequests_go_to_the_uploader_not_to_whoever_spoke_last() {
    let mut b = Bench::new();
    b.send(COMPANION, count(3));
    // The ground station downloads meanwhile: its answer goes to it...
    let out = b.send(
        GCS,
        MavMessage::MISSION_REQUEST_LIST(apm::MISSION_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 1,
            ..Default::default()
        }),
    );
    assert!(matches!(
        msgs(&out)[0],
        (Dest::Peer(GCS), MavMessage::MISSION_COUNT(_))
    ));
    // ...and a second uploader is refused without disturbing the first.
    let out = b.send(GCS, count(2));
    assert_eq!(
        mission_acks(&out),
        vec![(Dest::Peer(GCS), apm::MavMissionResult::MAV_MISSION_DENIED)]
    );
    // The re-request after the retry interval goes to the companion.
    let out = b.ap.tick_link(1.5);
    assert!(
        matches!(msgs(&out)[0], (Dest::Peer(COMPANION), MavMessage::MISSION_REQUEST(ref r)) if r.seq == 0),
        "{out:?}"
    );
}

#[test]
fn an_item_with_a_command_the_dialect_does_not_know_is_refused_at_once() {
    let mut b = Bench::new();
    b.send(COMPANION, count(2));
    let m = item(
        0,
        apm::MavCmd::MAV_CMD_NAV_WAYPOINT,
        apm::MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        0.0,
        10.0,
    );
    let mut bytes = b.enc[COMPANION].encode(&DialectMessage::from(m)).unwrap();
    // Command 31999 at payload offset 30; fix the checksum.
    bytes[10 + 30..10 + 32].copy_from_slice(&31999u16.to_le_bytes());
    let n = bytes.len();
    let crc = sightline_mavlink::frame::crc_x25(
        &bytes[1..n - 2],
        sightline_mavlink::dialect::crc_extra(apm::MISSION_ITEM_INT_DATA::ID).unwrap(),
    );
    bytes[n - 2..].copy_from_slice(&crc.to_le_bytes());
    let out = b.send_bytes(COMPANION, &bytes);
    assert_eq!(
        mission_acks(&out),
        vec![(
            Dest::Peer(COMPANION),
            apm::MavMissionResult::MAV_MISSION_UNSUPPORTED
        )]
    );
}

#[test]
fn a_tiny_heartbeat_interval_is_clamped_and_a_huge_one_does_not_overflow() {
    let mut b = Bench::new();
    b.ap.advance_to(1_000_000);
    let out = b.command(
        GCS,
        apm::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [apm::HEARTBEAT_DATA::ID as f32, 0.5, 0., 0., 0., 0., 0.],
    );
    assert_eq!(
        ack(&out, apm::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL),
        Some(apm::MavResult::MAV_RESULT_ACCEPTED)
    );
    let (out, _) = b.ap.advance_to(2_000_000);
    let n = count_id(&out, Dest::Peer(GCS), apm::HEARTBEAT_DATA::ID);
    assert!((45..=51).contains(&n), "{n} heartbeats in a second");
    // The companion's rate is its own.
    assert!(count_id(&out, Dest::Peer(COMPANION), apm::HEARTBEAT_DATA::ID) <= 1);
    for huge in [1e30f32, f32::MAX, 3e9] {
        b.command(
            GCS,
            apm::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [
                apm::GLOBAL_POSITION_INT_DATA::ID as f32,
                huge,
                0.,
                0.,
                0.,
                0.,
                0.,
            ],
        );
    }
    for bad in [f32::NAN, f32::INFINITY] {
        let out = b.command(
            GCS,
            apm::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [apm::HEARTBEAT_DATA::ID as f32, bad, 0., 0., 0., 0., 0.],
        );
        assert_eq!(
            ack(&out, apm::MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL),
            Some(apm::MavResult::MAV_RESULT_FAILED)
        );
    }
    let out = b.command(
        GCS,
        apm::MavCmd::MAV_CMD_GET_MESSAGE_INTERVAL,
        [
            apm::GLOBAL_POSITION_INT_DATA::ID as f32,
            0.,
            0.,
            0.,
            0.,
            0.,
            0.,
        ],
    );
    let interval = msgs(&out).into_iter().find_map(|(_, m)| match m {
        MavMessage::MESSAGE_INTERVAL(i) => Some(i.interval_us),
        _ => None,
    });
    assert_eq!(interval, Some(i32::MAX));
    let (out, _) = b.ap.advance_to(60_000_000);
    assert!(
        count_id(&out, Dest::Peer(GCS), apm::HEARTBEAT_DATA::ID) > 2000,
        "still streaming"
    );
    assert!(b.state_is_finite());
}

#[test]
fn no_origin_means_no_global_position_and_no_auto() {
    let mut b = Bench::new();
    let (out, _) = b.ap.advance_to(2_000_000);
    assert_eq!(
        count_id(&out, Dest::All, apm::GLOBAL_POSITION_INT_DATA::ID),
        0
    );
    assert!(
        count_id(&out, Dest::All, apm::LOCAL_POSITION_NED_DATA::ID) > 0,
        "local position is there"
    );
    let out = b.command(
        GCS,
        apm::MavCmd::MAV_CMD_DO_SET_MODE,
        [1.0, 3.0, 0., 0., 0., 0., 0.],
    );
    assert_eq!(
        ack(&out, apm::MavCmd::MAV_CMD_DO_SET_MODE),
        Some(apm::MavResult::MAV_RESULT_FAILED)
    );
    assert!(
        msgs(&out)
            .iter()
            .any(|(_, m)| matches!(m, MavMessage::STATUSTEXT(s)
        if s.text.to_str().unwrap_or("").contains("need position estimate")))
    );
    b.origin();
    assert!(b.ap.origin_known());
    let (out, _) = b.ap.advance_to(4_000_000);
    assert!(count_id(&out, Dest::Peer(GCS), apm::GLOBAL_POSITION_INT_DATA::ID) > 0);
}

#[test]
fn timesync_is_answered_and_the_camera_has_its_own_heartbeat() {
    let mut b = Bench::new();
    b.ap.advance_to(3_000_000);
    let out = b.send(
        GCS,
        MavMessage::TIMESYNC(apm::TIMESYNC_DATA {
            tc1: 0,
            ts1: 12345,
            ..Default::default()
        }),
    );
    assert!(msgs(&out).iter().any(|(d, m)| *d == Dest::Peer(GCS)
        && matches!(m, MavMessage::TIMESYNC(t) if t.ts1 == 12345 && t.tc1 == 3_000_000_000)));
    let (out, _) = b.ap.advance_to(5_000_000);
    let cams = out
        .iter()
        .filter(|(_, o)| {
            matches!(o, Out::Camera(MavMessage::HEARTBEAT(h)) if h.mavtype == apm::MavType::MAV_TYPE_CAMERA)
        })
        .count();
    assert!(cams >= 2, "{cams}");
    assert_eq!(
        Out::Camera(telemetry::camera_heartbeat()).sender_compid(),
        CAMERA_COMPID
    );
}

#[test]
fn a_nan_yaw_in_a_velocity_target_is_refused_and_the_state_stays_finite() {
    let mut b = Bench::new();
    b.airborne();
    let before = b.ap.sim().vehicle.state.clone();
    b.send(
        GCS,
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(apm::SET_POSITION_TARGET_LOCAL_NED_DATA {
            vx: 1.0,
            yaw: f32::NAN,
            type_mask: apm::PositionTargetTypemask::from_bits_truncate(0b0000_1001_1100_0111),
            target_system: 1,
            target_component: 1,
            coordinate_frame: apm::MavFrame::MAV_FRAME_LOCAL_NED,
            ..Default::default()
        }),
    );
    b.send(
        GCS,
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(apm::SET_POSITION_TARGET_LOCAL_NED_DATA {
            x: f32::INFINITY,
            y: 1e30,
            type_mask: apm::PositionTargetTypemask::from_bits_truncate(0b0000_1111_1111_1000),
            target_system: 1,
            target_component: 1,
            coordinate_frame: apm::MavFrame::MAV_FRAME_LOCAL_NED,
            ..Default::default()
        }),
    );
    let t = b.ap.time_us();
    b.ap.advance_to(t + 5_000_000);
    assert!(b.state_is_finite());
    let after = &b.ap.sim().vehicle.state;
    assert!((after.p_nav - before.p_nav).norm() < 1.0, "it kept holding");
}

#[test]
fn extreme_mission_items_never_reach_the_vehicle_as_non_finite_values() {
    use apm::MavCmd as C;
    use apm::MavFrame as F;
    let mut b = Bench::new();
    b.origin();
    // Hold time ∞ is refused; 1e30 is clamped; NaN fields of a MAV_FRAME_MISSION item ignored.
    b.send(COMPANION, count(3));
    b.send(
        COMPANION,
        item(
            0,
            C::MAV_CMD_NAV_WAYPOINT,
            F::MAV_FRAME_GLOBAL_INT,
            0.0,
            200.0,
        ),
    );
    let out = b.send(
        COMPANION,
        item(
            1,
            C::MAV_CMD_NAV_WAYPOINT,
            F::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            f32::INFINITY,
            10.0,
        ),
    );
    assert_eq!(
        mission_acks(&out),
        vec![(
            Dest::Peer(COMPANION),
            apm::MavMissionResult::MAV_MISSION_INVALID_PARAM1
        )]
    );
    b.send(COMPANION, count(4));
    b.send(
        COMPANION,
        item(
            0,
            C::MAV_CMD_NAV_WAYPOINT,
            F::MAV_FRAME_GLOBAL_INT,
            0.0,
            200.0,
        ),
    );
    b.send(
        COMPANION,
        item(
            1,
            C::MAV_CMD_NAV_TAKEOFF,
            F::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            0.0,
            10.0,
        ),
    );
    b.send(
        COMPANION,
        item(
            2,
            C::MAV_CMD_DO_CHANGE_SPEED,
            F::MAV_FRAME_MISSION,
            f32::NAN,
            f32::NAN,
        ),
    );
    let out = b.send(
        COMPANION,
        item(
            3,
            C::MAV_CMD_NAV_WAYPOINT,
            F::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            1e30,
            10.0,
        ),
    );
    assert_eq!(
        mission_acks(&out),
        vec![(
            Dest::Peer(COMPANION),
            apm::MavMissionResult::MAV_MISSION_ACCEPTED
        )]
    );
    b.command(GCS, C::MAV_CMD_DO_SET_MODE, [1.0, 4.0, 0., 0., 0., 0., 0.]);
    b.command(
        GCS,
        C::MAV_CMD_COMPONENT_ARM_DISARM,
        [1.0, 0., 0., 0., 0., 0., 0.],
    );
    let out = b.command(GCS, C::MAV_CMD_MISSION_START, [0.0; 7]);
    assert_eq!(
        ack(&out, C::MAV_CMD_MISSION_START),
        Some(apm::MavResult::MAV_RESULT_ACCEPTED)
    );
    // Fly to the last waypoint and hold there (65535 s at most): no overflow, nothing NaN.
    b.ap.advance_to(120_000_000);
    assert!(b.state_is_finite());
    assert_eq!(b.ap.sim().vehicle.mission_current(), 3);
    b.ap.advance_to(400_000_000);
    assert!(b.state_is_finite());
}

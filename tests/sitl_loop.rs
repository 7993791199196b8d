//! The SITL's autopilot driven through real frames in-process: a MAVSDK-style mission upload with
//! the adapter's `MissionUploader`, MISSION_START, and the flight to touchdown on the virtual
//! clock (no sockets, no sleeping). Also the raw NACK of a command id no dialect knows.

use std::path::Path;

use sightline::mav::adapter::{GeodeticOrigin, set_gps_global_origin_message};
use sightline::mav::dialect::{
    COMMAND_LONG_DATA, DialectMessage, MISSION_ITEM_INT_DATA, MavCmd, MavMessage, MavMissionType,
    MavResult,
};
use sightline::mav::frame::{DecodeEvent, FrameDecoder, FrameEncoder};
use sightline::mav::mission::{MissionUploader, Sender, UploadResult, UploaderConfig};
use sightline::sitl::autopilot::{Autopilot, AutopilotOptions, Dest, Out};
use sightline::sitl::bench::{mission_items, thesis_route};
use sightline::sitl::world::World;

const GCS: (u8, u8) = (255, 190);

struct Gcs {
    enc: FrameEncoder,
    dec: FrameDecoder,
}

impl Gcs {
    fn new() -> Self {
        Gcs {
            enc: FrameEncoder::new(GCS.0, GCS.1),
            dec: FrameDecoder::new(),
        }
    }

    /// Frames `msg`, decodes it as the vehicle's link would, and hands it to the autopilot.
    fn send(&mut self, ap: &mut Autopilot, msg: &DialectMessage, now_s: f64) {
        let bytes = self.enc.encode(msg).unwrap();
        self.send_bytes(ap, &bytes, now_s);
    }

    fn send_bytes(&mut self, ap: &mut Autopilot, bytes: &[u8], now_s: f64) {
        for ev in self.dec.decode_datagram(bytes) {
            if let DecodeEvent::Frame(f) = ev {
                ap.on_frame(Dest::Peer(0), &f, now_s);
            }
        }
    }
}

fn world() -> World {
    World::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("sitl/worlds/one-landmark.toml"))
        .unwrap()
}

fn std_msgs(out: &[(Dest, Out)]) -> Vec<MavMessage> {
    out.iter()
        .filter_map(|(_, o)| match o {
            Out::Msg(m) => Some(m.clone()),
            _ => None,
        })
        .collect()
}

fn command(cmd: MavCmd, p1: f32, p2: f32, p7: f32) -> DialectMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p1,
        param2: p2,
        param7: p7,
        command: cmd,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    })
    .into()
}

fn acks(out: &[(Dest, Out)], cmd: MavCmd) -> Vec<MavResult> {
    std_msgs(out)
        .iter()
        .filter_map(|m| match m {
            MavMessage::COMMAND_ACK(a) if a.command == cmd => Some(a.result),
            _ => None,
        })
        .collect()
}

#[test]
fn mission_upload_and_auto_flight_through_frames() {
    let w = world();
    let mut ap = Autopilot::new(
        w.clone(),
        3,
        AutopilotOptions {
            ardupilot_exact: true,
            speedup: 0.0,
        },
    )
    .unwrap();
    let mut gcs = Gcs::new();
    let raw = mission_items(&w, &thesis_route(&w));
    let items: Vec<MISSION_ITEM_INT_DATA> = raw
        .iter()
        .map(|r| MISSION_ITEM_INT_DATA {
            param1: r.params[0],
            param2: r.params[1],
            param3: r.params[2],
            param4: r.params[3],
            x: r.x,
            y: r.y,
            z: r.z,
            command: num_traits::FromPrimitive::from_u16(r.command).unwrap(),
            frame: num_traits::FromPrimitive::from_u8(r.frame).unwrap(),
            autocontinue: 1,
            ..Default::default()
        })
        .collect();
    let mut up = MissionUploader::new(
        UploaderConfig {
            own: Sender::new(GCS.0, GCS.1),
            target: Sender::new(1, 1),
            ..UploaderConfig::default()
        },
        MavMissionType::MAV_MISSION_TYPE_MISSION,
        items.clone(),
    )
    .unwrap();
    // Drive the upload: everything the uploader sends goes to the vehicle, every reply back.
    let mut to_vehicle = up.start(0.0);
    let mut rounds = 0;
    while up.result().is_none() {
        rounds += 1;
        assert!(rounds < 1000, "upload did not finish");
        for m in std::mem::take(&mut to_vehicle) {
            gcs.send(&mut ap, &m, 0.0);
        }
        for m in std_msgs(&ap.take_out()) {
            let d: DialectMessage = m.into();
            to_vehicle.extend(up.on_message(Sender::new(1, 1), &d, 0.0));
        }
    }
    assert_eq!(up.result(), Some(&UploadResult::Success));
    // GPS-denied world: without an origin, MISSION_START is refused with a STATUSTEXT.
    gcs.send(
        &mut ap,
        &command(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 4.0, 0.0),
        0.0,
    );
    gcs.send(
        &mut ap,
        &command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0, 0.0),
        0.0,
    );
    gcs.send(
        &mut ap,
        &command(MavCmd::MAV_CMD_MISSION_START, 0.0, 0.0, 0.0),
        0.0,
    );
    let out = ap.take_out();
    assert_eq!(
        acks(&out, MavCmd::MAV_CMD_MISSION_START),
        vec![MavResult::MAV_RESULT_FAILED]
    );
    assert!(std_msgs(&out).iter().any(|m| matches!(m,
        MavMessage::STATUSTEXT(s) if s.text.to_str().unwrap_or("").contains("need position estimate"))));
    assert!(!ap.origin_known());
    let o = w.origin;
    let origin = GeodeticOrigin::new(o.lat_deg, o.lon_deg, o.alt_m).unwrap();
    gcs.send(&mut ap, &set_gps_global_origin_message(&origin, 1, 0), 0.0);
    let out = ap.take_out();
    assert!(
        std_msgs(&out)
            .iter()
            .any(|m| matches!(m, MavMessage::GPS_GLOBAL_ORIGIN(_)))
    );
    // Arm in GUIDED and start: the mission flies to touchdown.
    gcs.send(
        &mut ap,
        &command(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 4.0, 0.0),
        0.0,
    );
    gcs.send(
        &mut ap,
        &command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0, 0.0),
        0.0,
    );
    gcs.send(
        &mut ap,
        &command(MavCmd::MAV_CMD_MISSION_START, 0.0, 0.0, 0.0),
        0.0,
    );
    let out = ap.take_out();
    assert_eq!(
        acks(&out, MavCmd::MAV_CMD_MISSION_START),
        vec![MavResult::MAV_RESULT_ACCEPTED]
    );
    let mut reached = Vec::new();
    let mut t = 0;
    while ap.sim().vehicle.armed() && t < 600_000_000 {
        t += 50_000;
        let (out, _) = ap.advance_to(t);
        for m in std_msgs(&out) {
            if let MavMessage::MISSION_ITEM_REACHED(r) = m {
                reached.push(r.seq);
            }
        }
    }
    assert!(!ap.sim().vehicle.armed());
    assert_eq!(reached, (1..items.len() as u16).collect::<Vec<_>>());
    // Landed near the goal in the odometry frame.
    let p = ap.sim().vehicle.state.p_nav;
    assert!((p.xy() - w.goal_world.xy()).norm() < 2.5, "{p:?}");
}

#[test]
fn unknown_command_id_is_nacked_from_the_raw_frame() {
    let mut ap = Autopilot::new(
        world(),
        1,
        AutopilotOptions {
            ardupilot_exact: false,
            speedup: 0.0,
        },
    )
    .unwrap();
    let mut gcs = Gcs::new();
    // A COMMAND_LONG for a real command, then its command id replaced by one no dialect has.
    let msg = command(MavCmd::MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0);
    let mut bytes = gcs.enc.encode(&msg).unwrap();
    let payload_start = 10;
    bytes[payload_start + 28] = 0x39; // 31801 = 0x7C39
    bytes[payload_start + 29] = 0x7C;
    let n = bytes.len();
    let crc = sightline::mav::frame::crc_x25(
        &bytes[1..n - 2],
        sightline::mav::dialect::crc_extra(76).unwrap(),
    );
    bytes[n - 2..].copy_from_slice(&crc.to_le_bytes());
    gcs.send_bytes(&mut ap, &bytes, 0.0);
    let out = ap.take_out();
    let raw: Vec<_> = out
        .iter()
        .filter_map(|(d, o)| match o {
            Out::RawCommandAck {
                command,
                result,
                target_system,
                ..
            } => Some((*d, *command, *result, *target_system)),
            _ => None,
        })
        .collect();
    assert_eq!(
        raw,
        vec![(
            Dest::Peer(0),
            31801,
            MavResult::MAV_RESULT_UNSUPPORTED as u8,
            GCS.0
        )]
    );
    // The wire form of that ACK decodes with the right command id and a valid checksum.
    let mut enc = FrameEncoder::new(1, 1);
    let ack = sightline::sitl::link::raw_command_ack(&mut enc, 31801, 3, (GCS.0, GCS.1)).unwrap();
    let mut dec = FrameDecoder::new();
    let evs = dec.decode_datagram(&ack);
    let DecodeEvent::Frame(f) = &evs[0] else {
        panic!("{evs:?}")
    };
    assert_eq!(f.header.msg_id, 77);
    assert_eq!(u16::from_le_bytes([f.payload[0], f.payload[1]]), 31801);
    assert_eq!(f.payload[2], 3);
}

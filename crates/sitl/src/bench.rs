//! The thesis flight flown in-process as fast as possible, with every outgoing message framed as
//! it would be for UDP: the SITL's speed factor on one core (`sightline sitl --bench`).

use std::time::Instant;

use nalgebra::Vector3;

use super::SitlError;
use super::autopilot::{Autopilot, AutopilotOptions, Dest, MissionItemRaw};
use super::impair::{ImpairParams, Impairer};
use super::link::OutEncoder;
use super::world::World;
use sightline_mavlink::adapter::{GeodeticOrigin, set_gps_global_origin_message};
use sightline_mavlink::dialect::{
    COMMAND_LONG_DATA, DialectMessage, HEARTBEAT_DATA, MISSION_ITEM_INT_DATA, MavAutopilot, MavCmd,
    MavFrame, MavMessage, MavMissionType, MavResult, MavType,
};
use sightline_mavlink::frame::{DecodeEvent, FrameDecoder, FrameEncoder};
use sightline_mavlink::mission::{MissionUploader, Sender, UploadResult, UploaderConfig};

/// The thesis' SLAM leg east along y = −20 to P = (200, −20), then trajectory T2 back to the
/// goal (docs/design.md §5), at the start altitude: waypoints in world ENU (m).
pub fn thesis_route(world: &World) -> Vec<Vector3<f64>> {
    let z = world.start_world.z;
    [
        (200.0, -20.0),
        (200.0, -60.0),
        (-20.0, -60.0),
        (-20.0, -20.0),
        (30.0, -20.0),
        (30.0, 40.0),
        (world.goal_world.x, world.goal_world.y),
    ]
    .iter()
    .map(|(x, y)| Vector3::new(*x, *y, z))
    .collect()
}

/// A mission (item 0 home, take-off, the waypoints, land) in GLOBAL_RELATIVE_ALT_INT items.
pub fn mission_items(world: &World, route: &[Vector3<f64>]) -> Vec<MissionItemRaw> {
    use sightline_mavlink::dialect::{MavCmd as C, MavFrame as F};
    let home = world.home_world();
    let alt = |p: &Vector3<f64>| (p.z - home.z) as f32;
    let e7 = |d: f64| (d * 1e7).round() as i32;
    let (hlat, hlon, halt) = world.origin.to_geodetic(&home);
    let mut items = vec![
        MissionItemRaw {
            frame: F::MAV_FRAME_GLOBAL as u8,
            command: C::MAV_CMD_NAV_WAYPOINT as u16,
            params: [0.0; 4],
            x: e7(hlat),
            y: e7(hlon),
            z: halt as f32,
        },
        MissionItemRaw {
            frame: F::MAV_FRAME_GLOBAL_RELATIVE_ALT as u8,
            command: C::MAV_CMD_NAV_TAKEOFF as u16,
            params: [0.0; 4],
            x: 0,
            y: 0,
            z: alt(&world.start_world),
        },
    ];
    for p in route {
        let (lat, lon, _) = world.origin.to_geodetic(p);
        items.push(MissionItemRaw {
            frame: F::MAV_FRAME_GLOBAL_RELATIVE_ALT as u8,
            command: C::MAV_CMD_NAV_WAYPOINT as u16,
            params: [0.0; 4],
            x: e7(lat),
            y: e7(lon),
            z: alt(p),
        });
    }
    items.push(MissionItemRaw {
        frame: F::MAV_FRAME_GLOBAL_RELATIVE_ALT as u8,
        command: C::MAV_CMD_NAV_LAND as u16,
        params: [0.0; 4],
        x: 0,
        y: 0,
        z: 0.0,
    });
    items
}

/// What a bench flight measured.
#[derive(Clone, Debug, PartialEq)]
pub struct BenchReport {
    /// Virtual time flown (s).
    pub virtual_s: f64,
    /// Wall time (s).
    pub wall_s: f64,
    /// Frames encoded by the vehicle.
    pub frames: u64,
    /// Bytes encoded by the vehicle.
    pub bytes: u64,
    /// Mission items reached, in order (as the ground station heard them).
    pub reached: Vec<u16>,
    /// Landmark detections the companion received.
    pub detections: u64,
    /// Distance between where the odometry and the truth end (m).
    pub final_drift_m: f64,
    /// How the companion's upload ended, and how many frames it re-sent.
    pub upload: Option<UploadResult>,
    /// Re-sent upload frames.
    pub upload_resends: u32,
    /// Frames lost to the impairment (all four directions).
    pub lost: u64,
}

/// One client on an in-memory link to the vehicle, each direction impaired on its own stream.
struct Client {
    ch: usize,
    own: (u8, u8),
    enc: FrameEncoder,
    dec: FrameDecoder,
    vehicle_dec: FrameDecoder,
    up: Impairer<Vec<u8>>,
    down: Impairer<Vec<u8>>,
}

impl Client {
    fn new(ch: usize, own: (u8, u8), impair: ImpairParams, seed: u64) -> Self {
        Self {
            ch,
            own,
            enc: FrameEncoder::new(own.0, own.1),
            dec: FrameDecoder::new(),
            vehicle_dec: FrameDecoder::new(),
            up: Impairer::new(impair, seed),
            down: Impairer::new(impair, seed ^ 0x5555),
        }
    }

    fn send(&mut self, msg: &DialectMessage, now_s: f64) {
        if let Ok(b) = self.enc.encode(msg) {
            self.up.push(b, now_s);
        }
    }

    /// Delivers what reached the vehicle by `now_s`.
    fn deliver_to_vehicle(&mut self, ap: &mut Autopilot, now_s: f64) {
        for b in self.up.pop_due(now_s) {
            for ev in self.vehicle_dec.decode_datagram(&b) {
                if let DecodeEvent::Frame(f) = ev {
                    ap.on_frame(Dest::Peer(self.ch), &f, now_s);
                }
            }
        }
    }

    /// Messages that reached the client by `now_s`.
    fn received(&mut self, now_s: f64) -> Vec<(Sender, DialectMessage)> {
        let mut out = Vec::new();
        for b in self.down.pop_due(now_s) {
            for ev in self.dec.decode_datagram(&b) {
                if let DecodeEvent::Frame(f) = ev
                    && let Ok(m) = f.message
                {
                    out.push((Sender::new(f.header.sysid, f.header.compid), m));
                }
            }
        }
        out
    }
}

fn command_msg(command: MavCmd, p1: f32, p2: f32) -> DialectMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p1,
        param2: p2,
        command,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    })
    .into()
}

/// What the companion does next.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Phase {
    Origin,
    Upload,
    Guided,
    Arm,
    Start,
    Flying,
}

/// Flies the thesis route of `world` to touchdown (or `limit_s` of virtual time) with two
/// clients — a ground station (255, 190) that listens, and a companion (1, 195) that sets the
/// origin, uploads the mission with [`MissionUploader`], arms and starts it — each on an
/// in-memory link impaired by `impair` in both directions. Every frame is encoded and decoded.
pub fn run(
    world: &World,
    seed: u64,
    limit_s: f64,
    impair: ImpairParams,
) -> Result<BenchReport, SitlError> {
    let route = thesis_route(world);
    let raw = mission_items(world, &route);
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
            command: num_traits::FromPrimitive::from_u16(r.command)
                .unwrap_or(MavCmd::MAV_CMD_NAV_WAYPOINT),
            frame: num_traits::FromPrimitive::from_u8(r.frame)
                .unwrap_or(MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT),
            autocontinue: 1,
            ..Default::default()
        })
        .collect();
    let t0 = Instant::now();
    let mut ap = Autopilot::new(
        world.clone(),
        seed,
        AutopilotOptions {
            ardupilot_exact: true,
            speedup: 0.0,
        },
    )?;
    let mut gcs = Client::new(0, (255, 190), impair, seed ^ 0xA1);
    let mut companion = Client::new(1, (1, 195), impair, seed ^ 0xB2);
    ap.open_channel(gcs.ch);
    ap.open_channel(companion.ch);
    let mut uploader = MissionUploader::new(
        UploaderConfig {
            own: Sender::new(companion.own.0, companion.own.1),
            target: Sender::new(1, 1),
            ..UploaderConfig::default()
        },
        MavMissionType::MAV_MISSION_TYPE_MISSION,
        items,
    )
    .ok();
    let o = world.origin;
    let origin = GeodeticOrigin::new(o.lat_deg, o.lon_deg, o.alt_m).ok();
    let mut enc = OutEncoder::new();
    let (mut frames, mut bytes, mut detections) = (0u64, 0u64, 0u64);
    let mut reached = Vec::new();
    let mut phase = Phase::Origin;
    let mut last_try_s = f64::NEG_INFINITY;
    let mut t_us = 0u64;
    let limit_us = (limit_s * 1e6) as u64;
    let mut flew = false;
    while t_us < limit_us {
        t_us += 10_000;
        let now_s = t_us as f64 * 1e-6;
        let (mut out, _) = ap.advance_to(t_us);
        gcs.deliver_to_vehicle(&mut ap, now_s);
        companion.deliver_to_vehicle(&mut ap, now_s);
        out.extend(ap.take_out());
        out.extend(ap.tick_link(now_s));
        for (dest, o) in &out {
            let Some(b) = enc.encode(o) else { continue };
            frames += 1;
            bytes += b.len() as u64;
            for c in [&mut gcs, &mut companion] {
                if *dest == Dest::All || *dest == Dest::Peer(c.ch) {
                    c.down.push(b.clone(), now_s);
                }
            }
        }
        for (_, m) in gcs.received(now_s) {
            if let Some(MavMessage::MISSION_ITEM_REACHED(r)) = m.as_standard() {
                reached.push(r.seq);
            }
        }
        let heard = companion.received(now_s);
        for (from, m) in &heard {
            if m.as_landmark_observation().is_some() {
                detections += 1;
            }
            let ack_ok = |cmd: MavCmd| {
                matches!(m.as_standard(), Some(MavMessage::COMMAND_ACK(a))
                    if a.command == cmd && a.result == MavResult::MAV_RESULT_ACCEPTED)
            };
            match phase {
                Phase::Origin
                    if matches!(m.as_standard(), Some(MavMessage::GPS_GLOBAL_ORIGIN(_))) =>
                {
                    phase = Phase::Upload;
                    if let Some(u) = uploader.as_mut() {
                        for msg in u.start(now_s) {
                            companion.send(&msg, now_s);
                        }
                    }
                }
                Phase::Upload => {
                    if let Some(u) = uploader.as_mut() {
                        for msg in u.on_message(*from, m, now_s) {
                            companion.send(&msg, now_s);
                        }
                        if u.result().is_some() {
                            phase = Phase::Guided;
                            last_try_s = f64::NEG_INFINITY;
                        }
                    }
                }
                Phase::Guided if ack_ok(MavCmd::MAV_CMD_DO_SET_MODE) => {
                    phase = Phase::Arm;
                    last_try_s = f64::NEG_INFINITY;
                }
                Phase::Arm if ack_ok(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM) => {
                    phase = Phase::Start;
                    last_try_s = f64::NEG_INFINITY;
                }
                Phase::Start if ack_ok(MavCmd::MAV_CMD_MISSION_START) => phase = Phase::Flying,
                _ => {}
            }
        }
        // Retries once a second, as a script would.
        if now_s - last_try_s >= 1.0 {
            last_try_s = now_s;
            gcs.send(
                &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    mavtype: MavType::MAV_TYPE_GCS,
                    autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                    mavlink_version: 3,
                    ..Default::default()
                })
                .into(),
                now_s,
            );
            let retry = match phase {
                Phase::Origin => origin
                    .as_ref()
                    .map(|o| set_gps_global_origin_message(o, 1, 0)),
                Phase::Guided => Some(command_msg(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 4.0)),
                Phase::Arm => Some(command_msg(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0)),
                Phase::Start => Some(command_msg(MavCmd::MAV_CMD_MISSION_START, 0.0, 0.0)),
                Phase::Upload | Phase::Flying => None,
            };
            if let Some(m) = retry {
                companion.send(&m, now_s);
            }
        }
        if phase == Phase::Upload
            && let Some(u) = uploader.as_mut()
        {
            for msg in u.on_tick(now_s) {
                companion.send(&msg, now_s);
            }
            if u.result().is_some() {
                phase = Phase::Guided;
            }
        }
        let armed = ap.sim().vehicle.armed();
        flew |= armed;
        if flew && !armed {
            break;
        }
    }
    let st = &ap.sim().vehicle.state;
    Ok(BenchReport {
        virtual_s: ap.time_us() as f64 * 1e-6,
        wall_s: t0.elapsed().as_secs_f64(),
        frames,
        bytes,
        reached,
        detections,
        final_drift_m: (st.p_true - st.p_nav).norm(),
        upload: uploader.as_ref().and_then(|u| u.result().cloned()),
        upload_resends: uploader.as_ref().map_or(0, |u| u.resends()),
        lost: gcs.up.lost + gcs.down.lost + companion.up.lost + companion.down.lost,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn thesis_flight_completes_every_item() {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../sitl/worlds/one-landmark.toml");
        let world = World::load(&path).unwrap();
        let r = run(&world, 1, 1000.0, Default::default()).unwrap();
        let n = mission_items(&world, &thesis_route(&world)).len() as u16;
        assert_eq!(r.upload, Some(UploadResult::Success));
        assert_eq!(r.reached, (1..n).collect::<Vec<_>>());
        assert!(r.detections > 100, "{}", r.detections);
        // About 660 m at 5 m/s plus take-off and landing.
        assert!(
            r.virtual_s > 120.0 && r.virtual_s < 300.0,
            "{}",
            r.virtual_s
        );
        assert!(
            r.final_drift_m > 0.0 && r.final_drift_m < 20.0,
            "{}",
            r.final_drift_m
        );
    }

    #[test]
    fn thesis_flight_completes_under_30_percent_loss_both_ways() {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../sitl/worlds/one-landmark.toml");
        let world = World::load(&path).unwrap();
        let impair = ImpairParams {
            loss: 0.3,
            duplicate: 0.05,
            reorder: 0.05,
            ..Default::default()
        };
        let r = run(&world, 2, 1000.0, impair).unwrap();
        assert_eq!(r.upload, Some(UploadResult::Success));
        assert!(r.upload_resends > 0, "30 % loss must cost re-sends");
        assert!(r.lost > 1000, "{}", r.lost);
        // Lossy telemetry: the ground station hears most MISSION_ITEM_REACHED, in order.
        let n = mission_items(&world, &thesis_route(&world)).len();
        assert!(r.reached.len() >= n / 2, "{:?}", r.reached);
        assert!(r.reached.windows(2).all(|w| w[0] <= w[1]));
        assert!(
            r.virtual_s > 120.0 && r.virtual_s < 400.0,
            "{}",
            r.virtual_s
        );
    }
}

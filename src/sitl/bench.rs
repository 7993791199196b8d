//! The thesis flight flown in-process as fast as possible, with every outgoing message framed as
//! it would be for UDP: the SITL's speed factor on one core (`sightline sitl --bench`).

use std::time::Instant;

use nalgebra::Vector3;

use super::autopilot::{Autopilot, AutopilotOptions, Dest, MissionItemRaw, Out};
use super::world::World;
use crate::mav::dialect::{COMMAND_LONG_DATA, DialectMessage, MavCmd, MavMessage};
use crate::mav::frame::FrameEncoder;

/// The thesis' SLAM leg east along y = −20 to P = (200, −20), then trajectory T2 back to the
/// goal (DESIGN §5), at the start altitude: waypoints in world ENU (m).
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
    let home = world.home_world();
    let alt = |p: &Vector3<f64>| (p.z - home.z) as f32;
    let e7 = |d: f64| (d * 1e7).round() as i32;
    let (hlat, hlon, halt) = world.origin.to_geodetic(&home);
    let mut items = vec![
        MissionItemRaw {
            frame: 0,
            command: 16,
            params: [0.0; 4],
            x: e7(hlat),
            y: e7(hlon),
            z: halt as f32,
        },
        MissionItemRaw {
            frame: 3,
            command: 22,
            params: [0.0; 4],
            x: 0,
            y: 0,
            z: alt(&world.start_world),
        },
    ];
    for p in route {
        let (lat, lon, _) = world.origin.to_geodetic(p);
        items.push(MissionItemRaw {
            frame: 3,
            command: 16,
            params: [0.0; 4],
            x: e7(lat),
            y: e7(lon),
            z: alt(p),
        });
    }
    items.push(MissionItemRaw {
        frame: 3,
        command: 21,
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
    /// Frames encoded.
    pub frames: u64,
    /// Bytes encoded.
    pub bytes: u64,
    /// Mission items reached, in order.
    pub reached: Vec<u16>,
    /// Landmark detections sent.
    pub detections: u64,
    /// Distance between where the odometry and the truth end (m).
    pub final_drift_m: f64,
}

fn command(ap: &mut Autopilot, command: MavCmd, p1: f32, p2: f32) {
    let msg = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: p1,
        param2: p2,
        command,
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    ap.on_message(Dest::Peer(0), (255, 190), &msg);
}

/// Flies the thesis route of `world` to touchdown (or `limit_s` of virtual time).
pub fn run(world: &World, seed: u64, limit_s: f64) -> BenchReport {
    let route = thesis_route(world);
    let items = mission_items(world, &route);
    let t0 = Instant::now();
    let mut ap = Autopilot::new(
        world.clone(),
        seed,
        AutopilotOptions {
            ardupilot_exact: false,
            speedup: 0.0,
        },
    );
    ap.set_mission(&items);
    command(&mut ap, MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 4.0);
    command(&mut ap, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0);
    command(&mut ap, MavCmd::MAV_CMD_MISSION_START, 0.0, 0.0);
    let mut enc = FrameEncoder::new(1, 1);
    let (mut frames, mut bytes, mut detections) = (0u64, 0u64, 0u64);
    let mut reached = Vec::new();
    let mut t = 0u64;
    let limit_us = (limit_s * 1e6) as u64;
    let mut encode = |outs: Vec<(Dest, Out)>, reached: &mut Vec<u16>, detections: &mut u64| {
        for (_, o) in outs {
            let msg: DialectMessage = match o {
                Out::Msg(m) => {
                    if let MavMessage::MISSION_ITEM_REACHED(r) = &m {
                        reached.push(r.seq);
                    }
                    m.into()
                }
                Out::Landmark(d) => {
                    *detections += 1;
                    match super::link::landmark_message(&d) {
                        Some(m) => m,
                        None => continue,
                    }
                }
                Out::RawCommandAck { .. } => continue,
            };
            if let Ok(b) = enc.encode(&msg) {
                frames += 1;
                bytes += b.len() as u64;
            }
        }
    };
    let out = ap.take_out();
    encode(out, &mut reached, &mut detections);
    while t < limit_us {
        t += 10_000;
        let (out, _) = ap.advance_to(t);
        encode(out, &mut reached, &mut detections);
        if !ap.sim().vehicle.armed() {
            break;
        }
    }
    let st = &ap.sim().vehicle.state;
    BenchReport {
        virtual_s: ap.time_us() as f64 * 1e-6,
        wall_s: t0.elapsed().as_secs_f64(),
        frames,
        bytes,
        reached,
        detections,
        final_drift_m: (st.p_true - st.p_nav).norm(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn thesis_flight_completes_every_item() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("sitl/worlds/one-landmark.toml");
        let world = World::load(&path).unwrap();
        let r = run(&world, 1, 1000.0);
        let n = mission_items(&world, &thesis_route(&world)).len() as u16;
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
}

//! Thin tokio wiring around the [`Autopilot`]: UDP endpoints (each with its own peer table), the
//! virtual clock paced by a speed factor, and the ground-truth file. Nothing here decides
//! vehicle behaviour.

use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use tokio_util::sync::CancellationToken;

use super::SitlError;
use super::autopilot::{Autopilot, AutopilotOptions, Dest, Out};
use super::camera::Detection;
use super::sim::TruthSample;
use super::world::World;
use crate::mav::adapter;
use crate::mav::dialect::{self, DialectMessage, MavCmd, MavMessage, MavResult};
use crate::mav::frame::{DecodeEvent, FrameEncoder, crc_x25};
use crate::mav::transport::{Endpoint, PeerId, UdpLink};

/// How the SITL runs.
#[derive(Clone, Debug)]
pub struct SitlConfig {
    /// The world.
    pub world: World,
    /// Seed of every random stream.
    pub seed: u64,
    /// Virtual seconds per wall second; None = as fast as possible.
    pub speed: Option<f64>,
    /// Endpoints (ground station first, then the companion, then any others).
    pub endpoints: Vec<Endpoint>,
    /// Ground-truth TUM file.
    pub truth: Option<PathBuf>,
    /// Request mission items with MISSION_REQUEST (#40) as ArduPilot does.
    pub ardupilot_exact: bool,
    /// Stop after this much virtual time (s).
    pub max_time_s: Option<f64>,
}

/// What a run did.
#[derive(Clone, Debug, PartialEq)]
pub struct RunReport {
    /// Virtual time flown (s).
    pub virtual_s: f64,
    /// Wall time (s).
    pub wall_s: f64,
    /// Frames sent.
    pub frames_out: u64,
    /// Valid frames received.
    pub frames_in: u64,
    /// Byte spans dropped by the decoders (garbage, bad CRC, truncated, unknown).
    pub skipped_in: u64,
}

/// Encodes one detection as LANDMARK_OBSERVATION with the adapter (FRD-style on the wire).
pub fn landmark_message(d: &Detection) -> Option<DialectMessage> {
    let det = adapter::Detection {
        time_s: d.time_us as f64 * 1e-6,
        track_id: d.track_id,
        camera_id: 0,
        frame: adapter::DetectionFrame::Camera,
        range_m: Some(d.range_m),
        azimuth_rad: d.azimuth_rad,
        elevation_rad: d.elevation_rad,
        covariance: Some(Matrix3::from_diagonal(&Vector3::new(
            d.range_sigma_m * d.range_sigma_m,
            d.azimuth_sigma_rad * d.azimuth_sigma_rad,
            d.elevation_sigma_rad * d.elevation_sigma_rad,
        ))),
        p_frame_m: None,
        quality_percent: Some(100),
    };
    match adapter::detection_to_mavlink(&det) {
        Ok(m) => Some(m),
        Err(e) => {
            tracing::warn!(error = %e, "detection not encodable");
            None
        }
    }
}

/// A COMMAND_ACK frame for a command id the dialect cannot express: a typed ACK is encoded,
/// then its command field (payload bytes 0–1) is replaced and the checksum recomputed.
pub fn raw_command_ack(
    enc: &mut FrameEncoder,
    command: u16,
    result: u8,
    target: (u8, u8),
) -> Option<Vec<u8>> {
    let msg: DialectMessage = MavMessage::COMMAND_ACK(dialect::COMMAND_ACK_DATA {
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        result: MavResult::MAV_RESULT_UNSUPPORTED,
        progress: 0,
        result_param2: 0,
        target_system: target.0,
        target_component: target.1,
    })
    .into();
    let mut bytes = enc.encode(&msg).ok()?;
    // MAVLink 2 header is 10 bytes; the payload holds at least command and result (3 bytes).
    if bytes.len() < 10 + 3 + 2 || bytes[0] != crate::mav::frame::STX_V2 {
        return None;
    }
    let c = command.to_le_bytes();
    bytes[10] = c[0];
    bytes[11] = c[1];
    bytes[12] = result;
    let n = bytes.len();
    let crc = crc_x25(&bytes[1..n - 2], dialect::crc_extra(77)?);
    bytes[n - 2..].copy_from_slice(&crc.to_le_bytes());
    Some(bytes)
}

fn tum_line(t: &TruthSample) -> String {
    // FLU attitude: roll as FRD roll, pitch negated (FRD pitch up = FLU rotation about y down).
    let q = UnitQuaternion::from_euler_angles(t.roll_rad, -t.pitch_rad, t.yaw_rad);
    format!(
        "{:.6} {:.6} {:.6} {:.6} {:.9} {:.9} {:.9} {:.9}\n",
        t.time_us as f64 * 1e-6,
        t.p_world.x,
        t.p_world.y,
        t.p_world.z,
        q.i,
        q.j,
        q.k,
        q.w
    )
}

struct Links {
    links: Vec<UdpLink>,
    /// Peers known by (link index, peer), indexed by `Dest::Peer`.
    peers: Vec<(usize, PeerId)>,
    raw_encoder: FrameEncoder,
    frames_out: u64,
    frames_in: u64,
    skipped_in: u64,
}

impl Links {
    fn peer_index(&mut self, link: usize, peer: PeerId) -> usize {
        if let Some(i) = self.peers.iter().position(|p| *p == (link, peer)) {
            return i;
        }
        self.peers.push((link, peer));
        self.peers.len() - 1
    }

    fn send(&mut self, dest: Dest, out: &Out) {
        let msg: DialectMessage = match out {
            Out::Msg(m) => m.clone().into(),
            Out::Landmark(d) => match landmark_message(d) {
                Some(m) => m,
                None => return,
            },
            Out::RawCommandAck {
                command,
                result,
                target_system,
                target_component,
            } => {
                let Dest::Peer(i) = dest else { return };
                let Some(&(link, PeerId::Udp(addr))) = self.peers.get(i) else {
                    return;
                };
                if let Some(bytes) = raw_command_ack(
                    &mut self.raw_encoder,
                    *command,
                    *result,
                    (*target_system, *target_component),
                ) && self.links[link].send_raw(addr, &bytes)
                {
                    self.frames_out += 1;
                }
                return;
            }
        };
        match dest {
            Dest::All => {
                for l in &mut self.links {
                    match l.broadcast(&msg) {
                        Ok(n) => self.frames_out += n as u64,
                        Err(e) => tracing::warn!(error = %e, "send failed"),
                    }
                }
            }
            Dest::Peer(i) => {
                if let Some(&(link, peer)) = self.peers.get(i) {
                    match self.links[link].send_to(peer, &msg) {
                        Ok(true) => self.frames_out += 1,
                        Ok(false) => {}
                        Err(e) => tracing::warn!(error = %e, "send failed"),
                    }
                }
            }
        }
    }
}

async fn recv_on(
    links: &mut [UdpLink],
    i: usize,
) -> Option<Result<crate::mav::transport::Incoming, crate::mav::transport::TransportError>> {
    match links.get_mut(i) {
        Some(l) => Some(l.recv().await),
        None => std::future::pending().await,
    }
}

/// Runs the SITL until `shutdown` fires or `max_time_s` of virtual time has passed.
pub async fn run(config: SitlConfig, shutdown: CancellationToken) -> Result<RunReport, SitlError> {
    if config.endpoints.is_empty() || config.endpoints.len() > 2 {
        return Err(SitlError::Link(format!(
            "need one or two endpoints (ground station, companion), got {}",
            config.endpoints.len()
        )));
    }
    let speed = config.speed;
    let mut ap = Autopilot::new(
        config.world.clone(),
        config.seed,
        AutopilotOptions {
            ardupilot_exact: config.ardupilot_exact,
            speedup: speed.unwrap_or(0.0),
        },
    );
    let mut links = Links {
        links: Vec::new(),
        peers: Vec::new(),
        raw_encoder: FrameEncoder::new(super::autopilot::SYSID, super::autopilot::COMPID),
        frames_out: 0,
        frames_in: 0,
        skipped_in: 0,
    };
    for e in &config.endpoints {
        let l = UdpLink::open(*e, super::autopilot::SYSID, super::autopilot::COMPID)
            .await
            .map_err(|err| SitlError::Link(err.to_string()))?;
        let local = l.local_addr().map(|a| a.to_string()).unwrap_or_default();
        tracing::info!(endpoint = %e, local = %local, "sitl endpoint open");
        links.links.push(l);
    }
    let mut truth_file = match &config.truth {
        Some(p) => Some(std::io::BufWriter::new(std::fs::File::create(p).map_err(
            |e| SitlError::Io {
                path: p.display().to_string(),
                message: e.to_string(),
            },
        )?)),
        None => None,
    };
    let max_us = config
        .max_time_s
        .map(|s| (s * 1e6) as u64)
        .unwrap_or(u64::MAX);
    let start = Instant::now();
    let mut paced_origin_us = 0u64;
    let mut paced_origin_wall = start;
    loop {
        let target_us = match speed {
            Some(s) => {
                paced_origin_us + (paced_origin_wall.elapsed().as_secs_f64() * s * 1e6) as u64
            }
            None => ap.time_us() + 10_000,
        }
        .min(max_us);
        let (out, truths) = ap.advance_to(target_us);
        for (dest, o) in &out {
            links.send(*dest, o);
        }
        if let Some(f) = truth_file.as_mut() {
            for t in &truths {
                let _ = f.write_all(tum_line(t).as_bytes());
            }
        }
        for (dest, o) in ap.tick_link(start.elapsed().as_secs_f64()) {
            links.send(dest, &o);
        }
        if ap.time_us() + super::sim::PHYSICS_DT_US > max_us {
            break;
        }
        // Wait for traffic or the next slice of virtual time.
        let wait = match speed {
            Some(_) => Duration::from_millis(1),
            None => Duration::ZERO,
        };
        let (first, rest) = links.links.split_at_mut(1);
        let received = tokio::select! {
            biased;
            _ = shutdown.cancelled() => break,
            r = recv_on(first, 0) => r.map(|r| (0usize, r)),
            r = recv_on(rest, 0) => r.map(|r| (1usize, r)),
            _ = tokio::time::sleep(wait) => None,
        };
        if let Some((li, r)) = received {
            match r {
                Ok(incoming) => {
                    let dest = Dest::Peer(links.peer_index(li, incoming.peer));
                    let now_s = start.elapsed().as_secs_f64();
                    for ev in incoming.events {
                        match ev {
                            DecodeEvent::Frame(f) => {
                                links.frames_in += 1;
                                ap.on_frame(dest, &f, now_s);
                            }
                            DecodeEvent::Skipped {
                                reason,
                                len,
                                msg_id,
                            } => {
                                links.skipped_in += 1;
                                tracing::info!(
                                    ?reason,
                                    len,
                                    ?msg_id,
                                    "dropped bytes from {}",
                                    incoming.peer
                                );
                            }
                        }
                    }
                    for (dest, o) in ap.take_out() {
                        links.send(dest, &o);
                    }
                }
                Err(e) => tracing::warn!(error = %e, "receive failed"),
            }
        }
        if speed.is_none() {
            tokio::task::yield_now().await;
        }
        // Keep pacing exact after long stalls: never try to catch up more than 0.5 s of virtual
        // time at once (a suspended process should not fly a minute in one step).
        if let Some(s) = speed {
            let behind =
                paced_origin_us + (paced_origin_wall.elapsed().as_secs_f64() * s * 1e6) as u64;
            if behind > ap.time_us() + 500_000 {
                paced_origin_us = ap.time_us();
                paced_origin_wall = Instant::now();
            }
        }
    }
    if let Some(mut f) = truth_file {
        let _ = f.flush();
    }
    Ok(RunReport {
        virtual_s: ap.time_us() as f64 * 1e-6,
        wall_s: start.elapsed().as_secs_f64(),
        frames_out: links.frames_out,
        frames_in: links.frames_in,
        skipped_in: links.skipped_in,
    })
}

//! The vehicle's MAVLink personality: an ArduCopter-like autopilot (sysid 1, compid 1) and its
//! camera component (compid 100) as a state machine driven by received frames and the virtual
//! clock. No I/O: the wiring feeds it frames and sends what it returns.
//!
//! One idea per file: [`streams`] schedules telemetry per channel, [`telemetry`] builds each
//! message from the state, [`commands`] dispatches commands, parameters and messages,
//! [`guided`] turns position targets into vehicle targets, [`mission_glue`] joins the mission
//! server to the flown mission.
//!
//! Frames: the simulation is ENU/FLU; everything here converts to MAVLink's NED/FRD at the
//! boundary (x_ned = y_enu, y_ned = x_enu, z_ned = −z_enu, yaw_ned = π/2 − yaw_enu).
//!
//! Channels: the wiring passes `Dest::Peer(i)` with each frame; the autopilot remembers which
//! channel each (sysid, compid) speaks on, gives each channel its own stream rates, and sends
//! transfer replies and re-requests to the channel of the partner they are addressed to.

// ArduPilot still speaks messages the spec has since deprecated (SET_MODE, SET_GPS_GLOBAL_ORIGIN,
// REQUEST_DATA_STREAM, PROTOCOL_VERSION, the *_INT frames); clients send them, so must we.
#![allow(deprecated)]

pub mod commands;
pub mod guided;
pub mod mission_glue;
pub mod streams;
pub mod telemetry;

use std::collections::BTreeMap;

use mavlink::MessageData;
use mavlink::dialects::ardupilotmega as apm;
use mavlink::types::CharArray;
use nalgebra::{Vector2, Vector3};
use num_traits::FromPrimitive;

use super::camera::Detection;
use super::geodetic::GeoOrigin;
use super::params::ParamTable;
use super::sim::{SimEvent, Simulation, TruthSample};
use super::vehicle::{FlightMode, Refusal, VehicleEvent, VehicleParams};
use super::world::World;
use mavlink::Message;
use sightline_mavlink::dialect::DialectMessage;
use sightline_mavlink::frame::Frame;
use sightline_mavlink::mission::{MissionServer, MissionServerConfig};

pub use mission_glue::MissionItemRaw;
pub use sightline_mavlink::dialect::LANDMARK_OBSERVATION_ID;
pub use streams::STREAMS;

/// Our system id.
pub const SYSID: u8 = 1;
/// Our component id (autopilot).
pub const COMPID: u8 = 1;
/// The camera front end's component id (MAV_COMP_ID_CAMERA).
pub const CAMERA_COMPID: u8 = 100;

/// Where a message goes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Dest {
    /// Every peer.
    All,
    /// Only the peer the request came from (identified by the wiring's peer index).
    Peer(usize),
}

/// One thing to send.
#[derive(Clone, Debug, PartialEq)]
pub enum Out {
    /// A standard message from the autopilot (compid 1).
    Msg(apm::MavMessage),
    /// A landmark detection from the camera (compid 100; encode with
    /// [`crate::link::landmark_message`]).
    Landmark(Detection),
    /// A COMMAND_ACK for a command id the dialect does not know (cannot be a typed message).
    RawCommandAck {
        /// The command id.
        command: u16,
        /// MAV_RESULT.
        result: u8,
        /// The requester's system.
        target_system: u8,
        /// The requester's component.
        target_component: u8,
    },
    /// A standard message from the camera component (compid 100): its HEARTBEAT and the
    /// COMMAND_ACKs of commands addressed to it.
    Camera(apm::MavMessage),
}

impl Out {
    /// The component that sends it.
    pub fn sender_compid(&self) -> u8 {
        match self {
            Out::Landmark(_) | Out::Camera(_) => CAMERA_COMPID,
            Out::Msg(_) | Out::RawCommandAck { .. } => COMPID,
        }
    }
}

/// Options that change behaviour.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AutopilotOptions {
    /// Request mission items with the legacy MISSION_REQUEST (#40) as ArduPilot does (the CLI's
    /// default; `--request-int` turns it off).
    pub ardupilot_exact: bool,
    /// The speed factor, reported as the SIM_SPEEDUP parameter.
    pub speedup: f64,
}

impl Default for AutopilotOptions {
    fn default() -> Self {
        Self {
            ardupilot_exact: true,
            speedup: 1.0,
        }
    }
}

/// Converts an ENU vector to NED.
fn ned(v: &Vector3<f64>) -> [f32; 3] {
    [v.y as f32, v.x as f32, -v.z as f32]
}

/// NED vector → ENU.
fn enu(n: f64, e: f64, d: f64) -> Vector3<f64> {
    Vector3::new(e, n, -d)
}

/// ENU yaw (0 = east, CCW) → NED yaw (0 = north, CW), wrapped to (−π, π].
fn yaw_ned(yaw_enu: f64) -> f64 {
    sightline_core::estimation::geometry::wrap_angle(std::f64::consts::FRAC_PI_2 - yaw_enu)
}

/// Degrees ×1e7, saturating.
fn deg_e7(d: f64) -> i32 {
    (d * 1e7)
        .round()
        .clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
}

/// ArduCopter's custom_mode number of a mode.
pub fn custom_mode(m: FlightMode) -> u32 {
    match m {
        FlightMode::Stabilize => 0,
        FlightMode::AltHold => 2,
        FlightMode::Auto => 3,
        FlightMode::Guided => 4,
        FlightMode::Loiter => 5,
        FlightMode::Rtl => 6,
        FlightMode::Land => 9,
        FlightMode::Brake => 17,
    }
}

/// ArduCopter custom_mode → mode, for the modes this vehicle flies.
pub fn mode_from_custom(n: u32) -> Option<FlightMode> {
    Some(match n {
        0 => FlightMode::Stabilize,
        2 => FlightMode::AltHold,
        3 => FlightMode::Auto,
        4 => FlightMode::Guided,
        5 => FlightMode::Loiter,
        6 => FlightMode::Rtl,
        9 => FlightMode::Land,
        17 => FlightMode::Brake,
        _ => return None,
    })
}

fn mav_result(r: Result<(), Refusal>) -> apm::MavResult {
    match r {
        Ok(()) => apm::MavResult::MAV_RESULT_ACCEPTED,
        Err(Refusal::Failed(why)) => {
            tracing::info!(%why, "command failed");
            apm::MavResult::MAV_RESULT_FAILED
        }
        Err(Refusal::Denied(why)) => {
            tracing::info!(%why, "command denied");
            apm::MavResult::MAV_RESULT_DENIED
        }
    }
}

fn text50(s: &str) -> CharArray<50> {
    let mut b = [0u8; 50];
    for (d, c) in b.iter_mut().zip(s.bytes()) {
        *d = c;
    }
    CharArray::new(b)
}

fn name16(s: &str) -> CharArray<16> {
    let mut b = [0u8; 16];
    for (d, c) in b.iter_mut().zip(s.bytes()) {
        *d = c;
    }
    CharArray::new(b)
}

/// The odometry's behaviour over time (a VIO relocalisation, a tracking dropout).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct OdometryFaults {
    /// Virtual time (s) of an odometry reset: the estimate jumps and `reset_counter` increments.
    pub reset_at_s: Option<f64>,
    /// A dropout (start s, end s) during which `quality` falls.
    pub dropout_s: Option<(f64, f64)>,
}

/// The autopilot.
#[derive(Debug)]
pub struct Autopilot {
    sim: Simulation,
    options: AutopilotOptions,
    params: ParamTable,
    streams: streams::Scheduler,
    origin: GeoOrigin,
    /// Whether the origin is known: at boot only if the world says so, else once set.
    origin_known: bool,
    origin_set_by_gcs: bool,
    home_alt_amsl_m: f64,
    mission_raw: Vec<MissionItemRaw>,
    missions: MissionServer,
    /// The channel each (sysid, compid) was last heard on, so replies addressed to it go there.
    partners: BTreeMap<(u8, u8), Dest>,
    mission_complete: bool,
    mission_started: bool,
    odometry_faults: OdometryFaults,
    reset_counter: u8,
    /// Offset added to the reported odometry position after a reset (ENU, m), and to yaw (rad).
    odometry_offset: (Vector3<f64>, f64),
    /// Frames and values refused because they were out of range or not finite.
    rejected_values: u64,
    /// When each destination last got the camera's heartbeat (µs).
    camera_heartbeat_us: BTreeMap<Dest, u64>,
    out: Vec<(Dest, Out)>,
}

impl Autopilot {
    /// An autopilot flying `world` from `seed`.
    pub fn new(world: World, seed: u64, options: AutopilotOptions) -> Self {
        let params = ParamTable::arducopter(options.speedup);
        let mut vp = VehicleParams::default();
        params.apply(&mut vp);
        let origin = world.origin;
        let origin_known = world.origin_at_boot;
        let faults = OdometryFaults {
            reset_at_s: world.odometry_reset_at_s,
            dropout_s: world.odometry_dropout_s,
        };
        let home_alt_amsl_m = origin.alt_m + world.ground_z_m;
        let sim = Simulation::new(world, vp, seed);
        Autopilot {
            sim,
            options,
            params,
            streams: streams::Scheduler::new(),
            origin,
            origin_known,
            origin_set_by_gcs: false,
            home_alt_amsl_m,
            mission_raw: Vec::new(),
            missions: MissionServer::new(MissionServerConfig {
                sysid: SYSID,
                compid: COMPID,
                ardupilot_exact: options.ardupilot_exact,
                ..MissionServerConfig::default()
            }),
            partners: BTreeMap::new(),
            mission_complete: false,
            mission_started: false,
            odometry_faults: faults,
            reset_counter: 0,
            odometry_offset: (Vector3::zeros(), 0.0),
            rejected_values: 0,
            camera_heartbeat_us: BTreeMap::new(),
            out: Vec::new(),
        }
    }

    /// The odometry faults scheduled.
    pub fn odometry_faults(&self) -> OdometryFaults {
        self.odometry_faults
    }

    /// Schedules odometry faults (replaces the world's).
    pub fn set_odometry_faults(&mut self, faults: OdometryFaults) {
        self.odometry_faults = faults;
    }

    /// The simulation (read-only).
    pub fn sim(&self) -> &Simulation {
        &self.sim
    }

    /// The options.
    pub fn options(&self) -> AutopilotOptions {
        self.options
    }

    /// Virtual time (µs).
    pub fn time_us(&self) -> u64 {
        self.sim.time_us()
    }

    /// The geodetic origin in effect (the world's until one is set; see [`Self::origin_known`]).
    pub fn origin(&self) -> GeoOrigin {
        self.origin
    }

    /// Whether the vehicle has a global origin (at boot only when the world says so).
    pub fn origin_known(&self) -> bool {
        self.origin_known
    }

    /// Received values refused as out of range or not finite, so far.
    pub fn rejected_values(&self) -> u64 {
        self.rejected_values
    }

    /// The earliest virtual time at which a periodic message is due.
    pub fn next_due_us(&self) -> u64 {
        self.streams.next_due_us()
    }

    /// Starts telemetry to channel `i` (the wiring calls it for a udpout target or a new TCP
    /// client before they speak; a channel is also opened by its first frame).
    pub fn open_channel(&mut self, i: usize) {
        let now = self.sim.time_us();
        self.streams.open(i, now);
    }

    /// Stops (`false`) or resumes telemetry to channel `i` (a peer silent for too long).
    pub fn set_channel_active(&mut self, i: usize, active: bool) {
        self.streams.set_active(i, active);
    }

    /// Forgets channel `i` (its peer is gone): its rates and the partners heard on it.
    pub fn forget_channel(&mut self, i: usize) {
        self.streams.forget(i);
        self.camera_heartbeat_us.remove(&Dest::Peer(i));
        self.partners.retain(|_, d| *d != Dest::Peer(i));
    }

    fn push(&mut self, dest: Dest, m: apm::MavMessage) {
        self.out.push((dest, Out::Msg(m)));
    }

    /// Advances the clock to `t_us`: physics, events, periodic streams. Returns what to send and
    /// the truth samples taken at the SIM_STATE rate (for the truth file).
    pub fn advance_to(&mut self, t_us: u64) -> (Vec<(Dest, Out)>, Vec<TruthSample>) {
        let mut truths = Vec::new();
        // Step in slices that end at stream due times, so every sample sees its own instant.
        let mut first = true;
        loop {
            let now = self.sim.time_us();
            if !first && now + super::sim::PHYSICS_DT_US > t_us {
                break;
            }
            first = false;
            let due = self.next_due_us();
            // At least one physics step per slice (due times need not be multiples of it).
            let target = due.max(now + super::sim::PHYSICS_DT_US).min(t_us);
            let events = self.sim.advance_to(target);
            self.handle_events(events);
            self.apply_odometry_faults();
            let now = self.sim.time_us();
            // Each message is built once per slice, however many channels it goes to.
            let mut built: BTreeMap<u32, Option<apm::MavMessage>> = BTreeMap::new();
            let mut truth_taken = false;
            for (dest, ids) in self.streams.take_due(now) {
                for id in ids {
                    if id == apm::SIM_STATE_DATA::ID && !truth_taken {
                        truths.push(self.sim.truth());
                        truth_taken = true;
                    }
                    let m = built.entry(id).or_insert_with(|| self.message(id)).clone();
                    if let Some(m) = m {
                        self.out.push((dest, Out::Msg(m)));
                    }
                    // The camera's heartbeat rides on the autopilot's, at 1 Hz whatever rate
                    // a client asked of the autopilot's.
                    let last = self.camera_heartbeat_us.get(&dest).copied();
                    if id == apm::HEARTBEAT_DATA::ID
                        && last.is_none_or(|l| now >= l.saturating_add(999_000))
                    {
                        self.camera_heartbeat_us.insert(dest, now);
                        self.out
                            .push((dest, Out::Camera(telemetry::camera_heartbeat())));
                    }
                }
            }
        }
        (std::mem::take(&mut self.out), truths)
    }

    /// Takes what message handling produced.
    pub fn take_out(&mut self) -> Vec<(Dest, Out)> {
        std::mem::take(&mut self.out)
    }

    fn apply_odometry_faults(&mut self) {
        let Some(t) = self.odometry_faults.reset_at_s else {
            return;
        };
        if (self.sim.time_us() as f64) * 1e-6 >= t {
            self.odometry_faults.reset_at_s = None;
            // A relocalisation: the reported estimate jumps (a VIO's new map frame), the
            // counter tells consumers not to read the jump as motion.
            self.reset_counter = self.reset_counter.wrapping_add(1);
            self.odometry_offset.0 += Vector3::new(3.0, -2.0, 0.0);
            self.odometry_offset.1 += 0.2;
            self.status_text(
                apm::MavSeverity::MAV_SEVERITY_WARNING as u8,
                "VIO: odometry reset",
            );
        }
    }

    fn handle_events(&mut self, events: Vec<SimEvent>) {
        for e in events {
            match e {
                SimEvent::Detection(d) => {
                    for dest in self.streams.landmark_dests() {
                        self.out.push((dest, Out::Landmark(d.clone())));
                    }
                }
                SimEvent::Vehicle(v) => match v {
                    VehicleEvent::ItemReached(seq) => {
                        self.push(
                            Dest::All,
                            apm::MavMessage::MISSION_ITEM_REACHED(apm::MISSION_ITEM_REACHED_DATA {
                                seq,
                            }),
                        );
                    }
                    VehicleEvent::CurrentItem(seq) => {
                        // Keep the server's idea of the current item in step; its own
                        // CurrentChanged echo is dropped (the vehicle is already there).
                        let _ = self
                            .missions
                            .set_current(seq, apm::MissionState::MISSION_STATE_ACTIVE);
                        let _ = self.missions.take_events();
                        if let Some(m) = self.message(apm::MISSION_CURRENT_DATA::ID) {
                            self.push(Dest::All, m);
                        }
                    }
                    VehicleEvent::MissionComplete => self.mission_complete = true,
                    VehicleEvent::ModeChanged(_) | VehicleEvent::Disarmed => {
                        if self.sim.vehicle.mode() == FlightMode::Auto {
                            self.mission_started = true;
                        }
                        if let Some(m) = self.message(apm::HEARTBEAT_DATA::ID) {
                            self.push(Dest::All, m);
                        }
                    }
                    VehicleEvent::Landed | VehicleEvent::TookOff => {
                        if let Some(m) = self.message(apm::EXTENDED_SYS_STATE_DATA::ID) {
                            self.push(Dest::All, m);
                        }
                    }
                    VehicleEvent::Text(sev, s) => self.status_text(sev, &s),
                },
            }
        }
    }

    /// Sends a STATUSTEXT to everyone (cut to 50 characters).
    pub fn status_text(&mut self, severity: u8, s: &str) {
        tracing::info!(severity, text = s, "statustext");
        let severity =
            apm::MavSeverity::from_u8(severity).unwrap_or(apm::MavSeverity::MAV_SEVERITY_INFO);
        self.push(
            Dest::All,
            apm::MavMessage::STATUSTEXT(apm::STATUSTEXT_DATA {
                severity,
                text: text50(s),
                id: 0,
                chunk_seq: 0,
            }),
        );
    }

    fn time_boot_ms(&self) -> u32 {
        (self.sim.time_us() / 1000) as u32
    }

    fn home_world(&self) -> Vector3<f64> {
        self.sim.vehicle.home_nav()
    }

    /// Vehicle xy in the navigation frame (for tests and logs).
    pub fn nav_xy(&self) -> Vector2<f64> {
        self.sim.vehicle.state.p_nav.xy()
    }

    /// Mission state flags: (started, complete).
    pub fn mission_flags(&self) -> (bool, bool) {
        (self.mission_started, self.mission_complete)
    }

    /// Handles one received frame (from the peer `dest`); `link_now_s` is the link clock (wall
    /// seconds in the wiring) used for protocol timeouts, which are about the link, not the flight.
    pub fn on_frame(&mut self, dest: Dest, frame: &Frame, link_now_s: f64) {
        let from = (frame.header.sysid, frame.header.compid);
        if let Dest::Peer(i) = dest {
            let now = self.sim.time_us();
            self.streams.open(i, now);
            self.partners.insert(from, dest);
        }
        match &frame.message {
            Ok(DialectMessage::Standard(m)) => {
                self.on_mission_message(dest, from, m, link_now_s);
                self.on_message(dest, from, m);
            }
            Ok(other) => {
                tracing::debug!(id = frame.header.msg_id, "ignored {}", other.message_name())
            }
            Err(why) => {
                let id = frame.header.msg_id;
                if let Some(rc) = frame.raw_command() {
                    // COMMAND_INT / COMMAND_LONG with a command the dialect does not know.
                    self.on_unknown_command(
                        dest,
                        rc.command,
                        (rc.target_system, rc.target_component),
                        from,
                    );
                } else if let Some(item) = frame.raw_mission_item() {
                    // A mission item whose command (or frame) the dialect does not know.
                    self.on_undecodable_mission_item(dest, from, item, link_now_s);
                } else {
                    tracing::debug!(id, %why, "undecodable message ignored");
                }
            }
        }
    }

    /// Where a reply addressed to (sysid, compid) goes: the channel it was heard on.
    fn dest_of(&self, target: (u8, u8)) -> Dest {
        self.partners.get(&target).copied().unwrap_or(Dest::All)
    }

    /// Link-clock housekeeping (mission re-requests and time-outs); returns what to send. Each
    /// goes to the channel of the partner it is addressed to, never to whoever spoke last.
    pub fn tick_link(&mut self, link_now_s: f64) -> Vec<(Dest, Out)> {
        for r in self.missions.on_tick(link_now_s) {
            if let DialectMessage::Standard(m) = r {
                let target = (
                    m.target_system_id().unwrap_or(0),
                    m.target_component_id().unwrap_or(0),
                );
                let dest = self.dest_of(target);
                self.push(dest, m);
            }
        }
        std::mem::take(&mut self.out)
    }
}

#[cfg(test)]
mod tests;

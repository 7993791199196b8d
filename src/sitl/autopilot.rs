//! The vehicle's MAVLink personality: an ArduCopter-like autopilot (sysid 1, compid 1) as a state
//! machine driven by received messages and the virtual clock. No I/O: the wiring feeds it frames
//! and sends what it returns.
//!
//! Frames: the simulation is ENU/FLU; everything here converts to MAVLink's NED/FRD at the
//! boundary (x_ned = y_enu, y_ned = x_enu, z_ned = −z_enu, yaw_ned = π/2 − yaw_enu).

// ArduPilot still speaks messages the spec has since deprecated (SET_MODE, SET_GPS_GLOBAL_ORIGIN,
// REQUEST_DATA_STREAM, PROTOCOL_VERSION, the *_INT frames); clients send them, so must we.
#![allow(deprecated)]

use std::collections::BTreeMap;

use mavlink::dialects::ardupilotmega as apm;
use mavlink::types::CharArray;
use nalgebra::{Matrix6, Rotation3, UnitQuaternion, Vector2, Vector3, Vector6};
use num_traits::FromPrimitive;

use super::camera::Detection;
use super::geodetic::GeoOrigin;
use super::params::{ParamTable, ParamType};
use super::sim::{SimEvent, Simulation, TruthSample};
use super::vehicle::{FlightMode, NavCommand, Refusal, VehicleEvent, VehicleParams};
use super::world::World;
use crate::mav::adapter::{OdometryQuality, OdometrySample, odometry_to_mavlink};
use crate::mav::dialect::DialectMessage;
use crate::mav::frame::Frame;
use crate::mav::mission::{MissionServer, MissionServerConfig, MissionServerEvent, Sender};
use mavlink::Message;

/// Our system id.
pub const SYSID: u8 = 1;
/// Our component id (autopilot).
pub const COMPID: u8 = 1;

/// ArduCopter firmware version reported in AUTOPILOT_VERSION: 4.5.7 official.
const FLIGHT_SW_VERSION: u32 = (4 << 24) | (5 << 16) | (7 << 8) | 255;

/// Message ids the autopilot streams, with default rates (Hz).
pub const STREAMS: [(u32, f64); 13] = [
    (0, 1.0),                       // HEARTBEAT
    (1, 1.0),                       // SYS_STATUS
    (24, 1.0),                      // GPS_RAW_INT
    (30, 10.0),                     // ATTITUDE
    (32, 5.0),                      // LOCAL_POSITION_NED
    (33, 5.0),                      // GLOBAL_POSITION_INT
    (42, 1.0),                      // MISSION_CURRENT
    (74, 4.0),                      // VFR_HUD
    (108, 30.0),                    // SIM_STATE (ground truth, the odometry rate)
    (242, 0.2),                     // HOME_POSITION
    (245, 1.0),                     // EXTENDED_SYS_STATE
    (331, 30.0),                    // ODOMETRY
    (LANDMARK_OBSERVATION_ID, 0.0), // event-driven (one per detection); 0 = not periodic
];

/// Our dialect's landmark message id (sent per detection, not periodically).
pub const LANDMARK_OBSERVATION_ID: u32 = 43210;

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
    /// A standard message.
    Msg(apm::MavMessage),
    /// A landmark detection (the wiring encodes it as LANDMARK_OBSERVATION).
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
}

/// Options that change behaviour.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AutopilotOptions {
    /// Request mission items with the legacy MISSION_REQUEST (#40) as ArduPilot does.
    pub ardupilot_exact: bool,
    /// The speed factor, reported as the SIM_SPEEDUP parameter.
    pub speedup: f64,
}

#[derive(Clone, Copy, Debug)]
struct Stream {
    interval_us: u64,
    next_us: u64,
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
    crate::estimation::geometry::wrap_angle(std::f64::consts::FRAC_PI_2 - yaw_enu)
}

/// Degrees ×1e7, saturating.
fn deg_e7(d: f64) -> i32 {
    (d * 1e7).round().clamp(i32::MIN as f64, i32::MAX as f64) as i32
}

fn custom_mode(m: FlightMode) -> u32 {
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

fn param_type(k: ParamType) -> apm::MavParamType {
    match k {
        ParamType::Int8 => apm::MavParamType::MAV_PARAM_TYPE_INT8,
        ParamType::Int16 => apm::MavParamType::MAV_PARAM_TYPE_INT16,
        ParamType::Int32 => apm::MavParamType::MAV_PARAM_TYPE_INT32,
        ParamType::Real32 => apm::MavParamType::MAV_PARAM_TYPE_REAL32,
    }
}

/// A mission item in MAVLink's integer form (as MISSION_ITEM_INT carries it).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MissionItemRaw {
    /// MAV_FRAME number.
    pub frame: u8,
    /// MAV_CMD number.
    pub command: u16,
    /// param1..param4.
    pub params: [f32; 4],
    /// Latitude (deg×1e7) or local x.
    pub x: i32,
    /// Longitude (deg×1e7) or local y.
    pub y: i32,
    /// Altitude (m) or local z.
    pub z: f32,
}

/// The autopilot.
#[derive(Debug)]
pub struct Autopilot {
    sim: Simulation,
    options: AutopilotOptions,
    params: ParamTable,
    streams: BTreeMap<u32, Stream>,
    origin: GeoOrigin,
    origin_set_by_gcs: bool,
    home_alt_amsl_m: f64,
    landmarks_enabled: bool,
    mission_raw: Vec<MissionItemRaw>,
    missions: MissionServer,
    mission_peer: Option<Dest>,
    mission_complete: bool,
    mission_started: bool,
    out: Vec<(Dest, Out)>,
}

impl Autopilot {
    /// An autopilot flying `world` from `seed`.
    pub fn new(world: World, seed: u64, options: AutopilotOptions) -> Self {
        let params = ParamTable::arducopter(options.speedup);
        let mut vp = VehicleParams::default();
        params.apply(&mut vp);
        let origin = world.origin;
        let home_alt_amsl_m = origin.alt_m + world.ground_z_m;
        let sim = Simulation::new(world, vp, seed);
        let streams = STREAMS
            .iter()
            .filter(|(_, hz)| *hz > 0.0)
            .map(|(id, hz)| {
                (
                    *id,
                    Stream {
                        interval_us: (1e6 / hz).round() as u64,
                        next_us: 0,
                    },
                )
            })
            .collect();
        Autopilot {
            sim,
            options,
            params,
            streams,
            origin,
            origin_set_by_gcs: false,
            home_alt_amsl_m,
            landmarks_enabled: true,
            mission_raw: Vec::new(),
            missions: MissionServer::new(MissionServerConfig {
                sysid: SYSID,
                compid: COMPID,
                ardupilot_exact: options.ardupilot_exact,
                ..MissionServerConfig::default()
            }),
            mission_peer: None,
            mission_complete: false,
            mission_started: false,
            out: Vec::new(),
        }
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

    /// The geodetic origin in effect.
    pub fn origin(&self) -> GeoOrigin {
        self.origin
    }

    /// The earliest virtual time at which a periodic message is due.
    pub fn next_due_us(&self) -> u64 {
        self.streams
            .values()
            .map(|s| s.next_us)
            .min()
            .unwrap_or(u64::MAX)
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
            let now = self.sim.time_us();
            let due_ids: Vec<u32> = self
                .streams
                .iter()
                .filter(|(_, s)| s.next_us <= now)
                .map(|(id, _)| *id)
                .collect();
            for id in due_ids {
                if let Some(s) = self.streams.get_mut(&id) {
                    s.next_us = (s.next_us + s.interval_us).max(now + 1);
                }
                if id == 108 {
                    truths.push(self.sim.truth());
                }
                if let Some(m) = self.message(id) {
                    self.push(Dest::All, m);
                }
            }
        }
        (std::mem::take(&mut self.out), truths)
    }

    /// Takes what message handling produced.
    pub fn take_out(&mut self) -> Vec<(Dest, Out)> {
        std::mem::take(&mut self.out)
    }

    fn handle_events(&mut self, events: Vec<SimEvent>) {
        for e in events {
            match e {
                SimEvent::Detection(d) => {
                    if self.landmarks_enabled {
                        self.out.push((Dest::All, Out::Landmark(d)));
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
                        if let Some(m) = self.message(42) {
                            self.push(Dest::All, m);
                        }
                    }
                    VehicleEvent::MissionComplete => self.mission_complete = true,
                    VehicleEvent::ModeChanged(_) | VehicleEvent::Disarmed => {
                        if self.sim.vehicle.mode() == FlightMode::Auto {
                            self.mission_started = true;
                        }
                        if let Some(m) = self.message(0) {
                            self.push(Dest::All, m);
                        }
                    }
                    VehicleEvent::Landed | VehicleEvent::TookOff => {
                        if let Some(m) = self.message(245) {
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

    /// Builds the message with id `id` from the current state, if it is one we produce.
    pub fn message(&self, id: u32) -> Option<apm::MavMessage> {
        let v = &self.sim.vehicle;
        let nav = self.sim.nav();
        let t_ms = self.time_boot_ms();
        Some(match id {
            0 => {
                let mode = v.mode();
                let mut base = apm::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                    | apm::MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
                if matches!(
                    mode,
                    FlightMode::Auto
                        | FlightMode::Guided
                        | FlightMode::Loiter
                        | FlightMode::Rtl
                        | FlightMode::Brake
                ) {
                    base |= apm::MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
                }
                if v.armed() {
                    base |= apm::MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
                }
                apm::MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA {
                    custom_mode: custom_mode(mode),
                    mavtype: apm::MavType::MAV_TYPE_QUADROTOR,
                    autopilot: apm::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                    base_mode: base,
                    system_status: if v.armed() {
                        apm::MavState::MAV_STATE_ACTIVE
                    } else {
                        apm::MavState::MAV_STATE_STANDBY
                    },
                    mavlink_version: 3,
                })
            }
            1 => {
                use apm::MavSysStatusSensor as S;
                let sensors = S::MAV_SYS_STATUS_SENSOR_3D_GYRO
                    | S::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                    | S::MAV_SYS_STATUS_SENSOR_3D_MAG
                    | S::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                    | S::MAV_SYS_STATUS_SENSOR_VISION_POSITION
                    | S::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                    | S::MAV_SYS_STATUS_SENSOR_YAW_POSITION
                    | S::MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                    | S::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
                    | S::MAV_SYS_STATUS_AHRS
                    | S::MAV_SYS_STATUS_SENSOR_BATTERY
                    | S::MAV_SYS_STATUS_PREARM_CHECK;
                apm::MavMessage::SYS_STATUS(apm::SYS_STATUS_DATA {
                    onboard_control_sensors_present: sensors,
                    onboard_control_sensors_enabled: sensors,
                    onboard_control_sensors_health: sensors,
                    load: 100,
                    voltage_battery: 12_600,
                    current_battery: if v.armed() { 1_500 } else { 50 },
                    battery_remaining: 100,
                    ..Default::default()
                })
            }
            24 => apm::MavMessage::GPS_RAW_INT(apm::GPS_RAW_INT_DATA {
                time_usec: self.sim.time_us(),
                fix_type: apm::GpsFixType::GPS_FIX_TYPE_NO_GPS,
                eph: u16::MAX,
                epv: u16::MAX,
                vel: u16::MAX,
                cog: u16::MAX,
                ..Default::default()
            }),
            30 => {
                let y = yaw_ned(nav.yaw_rad);
                apm::MavMessage::ATTITUDE(apm::ATTITUDE_DATA {
                    time_boot_ms: t_ms,
                    roll: nav.roll_rad as f32,
                    pitch: nav.pitch_rad as f32,
                    yaw: y as f32,
                    rollspeed: 0.0,
                    pitchspeed: 0.0,
                    yawspeed: -nav.yaw_rate_rad_s as f32,
                })
            }
            32 => {
                let p = ned(&nav.p_nav);
                let vel = ned(&nav.v_nav);
                apm::MavMessage::LOCAL_POSITION_NED(apm::LOCAL_POSITION_NED_DATA {
                    time_boot_ms: t_ms,
                    x: p[0],
                    y: p[1],
                    z: p[2],
                    vx: vel[0],
                    vy: vel[1],
                    vz: vel[2],
                })
            }
            33 => {
                let (lat, lon, alt) = self.origin.to_geodetic(&nav.p_nav);
                let vel = ned(&nav.v_nav);
                let rel = nav.p_nav.z - self.home_world().z;
                let hdg = (yaw_ned(nav.yaw_rad).to_degrees().rem_euclid(360.0) * 100.0).round()
                    as u16
                    % 36000;
                apm::MavMessage::GLOBAL_POSITION_INT(apm::GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: t_ms,
                    lat: deg_e7(lat),
                    lon: deg_e7(lon),
                    alt: (alt * 1000.0).round() as i32,
                    relative_alt: (rel * 1000.0).round() as i32,
                    vx: (vel[0] * 100.0).round() as i16,
                    vy: (vel[1] * 100.0).round() as i16,
                    vz: (vel[2] * 100.0).round() as i16,
                    hdg,
                })
            }
            42 => {
                let n = v.mission_len();
                let state = if n <= 1 {
                    apm::MissionState::MISSION_STATE_NO_MISSION
                } else if self.mission_complete {
                    apm::MissionState::MISSION_STATE_COMPLETE
                } else if v.mode() == FlightMode::Auto && self.mission_started {
                    apm::MissionState::MISSION_STATE_ACTIVE
                } else if self.mission_started {
                    apm::MissionState::MISSION_STATE_PAUSED
                } else {
                    apm::MissionState::MISSION_STATE_NOT_STARTED
                };
                apm::MavMessage::MISSION_CURRENT(apm::MISSION_CURRENT_DATA {
                    seq: v.mission_current(),
                    total: n.saturating_sub(1) as u16,
                    mission_state: state,
                    mission_mode: u8::from(v.mode() == FlightMode::Auto),
                    mission_id: self
                        .missions
                        .opaque_id(apm::MavMissionType::MAV_MISSION_TYPE_MISSION),
                    fence_id: self
                        .missions
                        .opaque_id(apm::MavMissionType::MAV_MISSION_TYPE_FENCE),
                    rally_points_id: self
                        .missions
                        .opaque_id(apm::MavMissionType::MAV_MISSION_TYPE_RALLY),
                })
            }
            74 => {
                let (_, _, alt) = self.origin.to_geodetic(&nav.p_nav);
                apm::MavMessage::VFR_HUD(apm::VFR_HUD_DATA {
                    airspeed: nav.v_nav.xy().norm() as f32,
                    groundspeed: nav.v_nav.xy().norm() as f32,
                    alt: alt as f32,
                    climb: nav.v_nav.z as f32,
                    heading: yaw_ned(nav.yaw_rad).to_degrees().rem_euclid(360.0).round() as i16
                        % 360,
                    throttle: if v.armed() && !v.landed() { 50 } else { 0 },
                })
            }
            108 => {
                let tr = self.sim.truth();
                let (lat, lon, alt) = self.origin.to_geodetic(&tr.p_world);
                let yaw = yaw_ned(tr.yaw_rad);
                let q = UnitQuaternion::from_euler_angles(tr.roll_rad, tr.pitch_rad, yaw);
                let vel = ned(&tr.v_world);
                apm::MavMessage::SIM_STATE(apm::SIM_STATE_DATA {
                    q1: q.w as f32,
                    q2: q.i as f32,
                    q3: q.j as f32,
                    q4: q.k as f32,
                    roll: tr.roll_rad as f32,
                    pitch: tr.pitch_rad as f32,
                    yaw: yaw as f32,
                    xacc: 0.0,
                    yacc: 0.0,
                    zacc: -9.80665,
                    xgyro: 0.0,
                    ygyro: 0.0,
                    zgyro: 0.0,
                    lat: lat as f32,
                    lon: lon as f32,
                    alt: alt as f32,
                    std_dev_horz: 0.0,
                    std_dev_vert: 0.0,
                    vn: vel[0],
                    ve: vel[1],
                    vd: vel[2],
                    lat_int: deg_e7(lat),
                    lon_int: deg_e7(lon),
                })
            }
            242 => {
                let h = self.home_world();
                let (lat, lon, alt) = self.origin.to_geodetic(&h);
                let p = ned(&h);
                apm::MavMessage::HOME_POSITION(apm::HOME_POSITION_DATA {
                    latitude: deg_e7(lat),
                    longitude: deg_e7(lon),
                    altitude: (alt * 1000.0).round() as i32,
                    x: p[0],
                    y: p[1],
                    z: p[2],
                    q: [1.0, 0.0, 0.0, 0.0],
                    approach_x: 0.0,
                    approach_y: 0.0,
                    approach_z: 0.0,
                    time_usec: self.sim.time_us(),
                })
            }
            245 => {
                let landed = if v.landed() {
                    apm::MavLandedState::MAV_LANDED_STATE_ON_GROUND
                } else if matches!(v.mode(), FlightMode::Land)
                    || (nav.v_nav.z < -0.3 && v.mode() == FlightMode::Rtl)
                {
                    apm::MavLandedState::MAV_LANDED_STATE_LANDING
                } else {
                    apm::MavLandedState::MAV_LANDED_STATE_IN_AIR
                };
                apm::MavMessage::EXTENDED_SYS_STATE(apm::EXTENDED_SYS_STATE_DATA {
                    vtol_state: apm::MavVtolState::MAV_VTOL_STATE_UNDEFINED,
                    landed_state: landed,
                })
            }
            331 => self.odometry(),
            148 => {
                use apm::MavProtocolCapability as C;
                #[allow(deprecated)]
                let caps = C::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                    | C::MAV_PROTOCOL_CAPABILITY_MISSION_INT
                    | C::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                    | C::MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                    | C::MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                    | C::MAV_PROTOCOL_CAPABILITY_MISSION_RALLY
                    | C::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                    | C::MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT;
                apm::MavMessage::AUTOPILOT_VERSION(apm::AUTOPILOT_VERSION_DATA {
                    capabilities: caps,
                    uid: 0x5349_474C_494E_4531,
                    flight_sw_version: FLIGHT_SW_VERSION,
                    ..Default::default()
                })
            }
            300 => apm::MavMessage::PROTOCOL_VERSION(apm::PROTOCOL_VERSION_DATA {
                version: 200,
                min_version: 100,
                max_version: 200,
                spec_version_hash: [0; 8],
                library_version_hash: [0; 8],
            }),
            49 => {
                let o = self.origin;
                apm::MavMessage::GPS_GLOBAL_ORIGIN(apm::GPS_GLOBAL_ORIGIN_DATA {
                    latitude: deg_e7(o.lat_deg),
                    longitude: deg_e7(o.lon_deg),
                    altitude: (o.alt_m * 1000.0).round() as i32,
                    time_usec: self.sim.time_us(),
                })
            }
            _ => return None,
        })
    }

    /// ODOMETRY: the drifting estimate, LOCAL_FRD (axes as NED, origin the EKF origin) with
    /// BODY_FRD, pose covariance from the accumulated odometry variance, estimator VIO.
    fn odometry(&self) -> apm::MavMessage {
        let nav = self.sim.nav();
        // FLU body → ENU world: roll as FRD roll, FLU pitch = −FRD pitch.
        let r = Rotation3::from_euler_angles(nav.roll_rad, -nav.pitch_rad, nav.yaw_rad);
        let cov = Matrix6::from_diagonal(&Vector6::new(
            nav.var_xy_m2.max(1e-6),
            nav.var_xy_m2.max(1e-6),
            nav.var_z_m2.max(1e-6),
            1e-4,
            1e-4,
            nav.var_yaw_rad2.max(1e-6),
        ));
        let sample = OdometrySample {
            time_s: nav.time_us as f64 * 1e-6,
            p_world_m: nav.p_nav,
            r_world_body: r,
            v_body_mps: r.inverse() * nav.v_nav,
            omega_body_radps: Vector3::new(0.0, 0.0, nav.yaw_rate_rad_s),
            pose_covariance: Some(cov),
            reset_counter: 0,
            quality: OdometryQuality::Percent(100),
        };
        match odometry_to_mavlink(&sample) {
            Ok(DialectMessage::Standard(m)) => m,
            other => {
                // Only non-finite state could get here; report it rather than send garbage.
                tracing::warn!(?other, "odometry not encodable");
                apm::MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA::default())
            }
        }
    }

    fn ack(&mut self, dest: Dest, command: apm::MavCmd, result: apm::MavResult, sys: u8, comp: u8) {
        let at = self.out.len();
        self.ack_at(at, dest, command, result, sys, comp);
    }

    /// Queues a COMMAND_ACK at position `at`: before whatever the command itself produced (a
    /// requested message follows its ACK, as on ArduPilot).
    fn ack_at(
        &mut self,
        at: usize,
        dest: Dest,
        command: apm::MavCmd,
        result: apm::MavResult,
        sys: u8,
        comp: u8,
    ) {
        self.out.insert(
            at.min(self.out.len()),
            (
                dest,
                Out::Msg(apm::MavMessage::COMMAND_ACK(apm::COMMAND_ACK_DATA {
                    command,
                    result,
                    progress: 0,
                    result_param2: 0,
                    target_system: sys,
                    target_component: comp,
                })),
            ),
        );
    }

    /// Whether a message addressed to (system, component) is for us (0 = broadcast).
    fn for_us(sys: u8, comp: u8) -> bool {
        (sys == 0 || sys == SYSID) && (comp == 0 || comp == COMPID)
    }

    /// A COMMAND_LONG/COMMAND_INT whose command id the dialect does not know: NACK it.
    pub fn on_unknown_command(
        &mut self,
        dest: Dest,
        command: u16,
        target: (u8, u8),
        from: (u8, u8),
    ) {
        if !Self::for_us(target.0, target.1) {
            return;
        }
        tracing::info!(command, "unsupported command");
        self.out.push((
            dest,
            Out::RawCommandAck {
                command,
                result: apm::MavResult::MAV_RESULT_UNSUPPORTED as u8,
                target_system: from.0,
                target_component: from.1,
            },
        ));
    }

    /// Handles one decoded message from peer `dest` sent by (sysid, compid) `from`.
    pub fn on_message(&mut self, dest: Dest, from: (u8, u8), msg: &apm::MavMessage) {
        use apm::MavMessage as M;
        let now = self.sim.time_us();
        match msg {
            M::COMMAND_LONG(c) => {
                if !Self::for_us(c.target_system, c.target_component) {
                    return;
                }
                let p = [
                    c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                ]
                .map(f64::from);
                let global = (
                    f64::from(c.param5),
                    f64::from(c.param6),
                    f64::from(c.param7),
                );
                let before = self.out.len();
                let r = self.command(dest, c.command, p, Some(global), false, now);
                self.ack_at(before, dest, c.command, r, from.0, from.1);
            }
            M::COMMAND_INT(c) => {
                if !Self::for_us(c.target_system, c.target_component) {
                    return;
                }
                let p = [
                    f64::from(c.param1),
                    f64::from(c.param2),
                    f64::from(c.param3),
                    f64::from(c.param4),
                    f64::from(c.x) * 1e-7,
                    f64::from(c.y) * 1e-7,
                    f64::from(c.z),
                ];
                let relative = matches!(
                    c.frame,
                    apm::MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
                        | apm::MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
                );
                let before = self.out.len();
                let r = self.command(dest, c.command, p, Some((p[4], p[5], p[6])), relative, now);
                self.ack_at(before, dest, c.command, r, from.0, from.1);
            }
            M::SET_MODE(m) => {
                if m.target_system != SYSID && m.target_system != 0 {
                    return;
                }
                let r = match mode_from_custom(m.custom_mode) {
                    Some(mode) => self.sim.vehicle.set_mode(mode, now),
                    None => Err(Refusal::Failed(format!("unknown mode {}", m.custom_mode))),
                };
                let r = mav_result(r);
                self.ack(dest, apm::MavCmd::MAV_CMD_DO_SET_MODE, r, from.0, from.1);
            }
            M::PARAM_REQUEST_LIST(p) => {
                if !Self::for_us(p.target_system, p.target_component) {
                    return;
                }
                for i in 0..self.params.len() {
                    if let Some(m) = self.param_value(i) {
                        self.push(dest, m);
                    }
                }
            }
            M::PARAM_REQUEST_READ(p) => {
                if !Self::for_us(p.target_system, p.target_component) {
                    return;
                }
                let index = if p.param_index >= 0 {
                    Some(p.param_index as usize)
                } else {
                    self.params
                        .by_name(p.param_id.to_str().unwrap_or(""))
                        .map(|(i, _)| i)
                };
                match index.and_then(|i| self.param_value(i)) {
                    Some(m) => self.push(dest, m),
                    None => {
                        tracing::info!(index = p.param_index, name = ?p.param_id.to_str(), "PARAM_REQUEST_READ: no such parameter")
                    }
                }
            }
            M::PARAM_SET(p) => {
                if !Self::for_us(p.target_system, p.target_component) {
                    return;
                }
                let name = p.param_id.to_str().unwrap_or("").to_string();
                match self.params.set(&name, p.param_value) {
                    Some(i) => {
                        let mut vp = self.sim.vehicle.params;
                        self.params.apply(&mut vp);
                        self.sim.vehicle.params = vp;
                        if let Some(m) = self.param_value(i) {
                            self.push(Dest::All, m);
                        }
                    }
                    None => {
                        tracing::info!(%name, value = p.param_value, "PARAM_SET ignored: unknown parameter or bad value")
                    }
                }
            }
            M::SET_POSITION_TARGET_LOCAL_NED(t) => {
                if !Self::for_us(t.target_system, t.target_component) {
                    return;
                }
                if let Err(e) = self.position_target_local(t, now) {
                    tracing::info!(?e, "SET_POSITION_TARGET_LOCAL_NED refused");
                }
            }
            M::SET_POSITION_TARGET_GLOBAL_INT(t) => {
                if !Self::for_us(t.target_system, t.target_component) {
                    return;
                }
                if let Err(e) = self.position_target_global(t, now) {
                    tracing::info!(?e, "SET_POSITION_TARGET_GLOBAL_INT refused");
                }
            }
            M::SET_GPS_GLOBAL_ORIGIN(o) => {
                if o.target_system != SYSID && o.target_system != 0 {
                    return;
                }
                self.set_origin(o.latitude, o.longitude, o.altitude);
                if let Some(m) = self.message(49) {
                    self.push(Dest::All, m);
                }
            }
            M::REQUEST_DATA_STREAM(r) => {
                // MAVProxy sends these; ArduPilot maps them to its SRn_ rates. Tolerated.
                tracing::debug!(stream = ?r.req_stream_id, rate = r.req_message_rate, "REQUEST_DATA_STREAM tolerated");
            }
            M::HEARTBEAT(_) => {}
            other => {
                tracing::trace!(msg = ?other, "ignored message");
            }
        }
    }

    /// Replaces the flown mission by the items stored by the mission server (item 0 = home).
    pub fn set_mission(&mut self, items: &[MissionItemRaw]) {
        self.mission_raw = items.to_vec();
        let home = self.home_world();
        let cmds: Vec<NavCommand> = items
            .iter()
            .enumerate()
            .map(|(i, it)| self.nav_command(i, it, home))
            .collect();
        self.mission_complete = false;
        let now = self.sim.time_us();
        self.sim.vehicle.set_mission(cmds, now);
        if let Some(m) = self.message(42) {
            self.push(Dest::All, m);
        }
    }

    fn nav_command(&self, index: usize, it: &MissionItemRaw, home: Vector3<f64>) -> NavCommand {
        if index == 0 {
            return NavCommand::Home;
        }
        let lat = f64::from(it.x) * 1e-7;
        let lon = f64::from(it.y) * 1e-7;
        let xy = if it.x == 0 && it.y == 0 {
            None
        } else {
            Some(self.origin.to_enu(lat, lon, 0.0).xy())
        };
        // Frames 0/5 (GLOBAL, AMSL), 3/6 (RELATIVE_ALT), 10/11 (terrain: flat ground = relative).
        let z = match it.frame {
            0 | 5 => f64::from(it.z) - self.origin.alt_m,
            _ => home.z + f64::from(it.z),
        };
        match it.command {
            16 => NavCommand::Waypoint {
                xy_nav: xy,
                z_nav: z,
                hold_s: f64::from(it.params[0]).max(0.0),
                accept_m: f64::from(it.params[1]).max(0.0),
            },
            22 => NavCommand::Takeoff { z_nav: z },
            21 => NavCommand::Land { xy_nav: xy },
            20 => NavCommand::ReturnToLaunch,
            178 => NavCommand::ChangeSpeed {
                speed_m_s: f64::from(it.params[1]),
            },
            c => NavCommand::Other { command: c },
        }
    }

    fn set_origin(&mut self, lat_e7: i32, lon_e7: i32, alt_mm: i32) {
        if self.origin_set_by_gcs {
            tracing::info!("SET_GPS_GLOBAL_ORIGIN ignored: the origin is set once");
            return;
        }
        let lat = f64::from(lat_e7) * 1e-7;
        let lon = f64::from(lon_e7) * 1e-7;
        if !(lat.abs() <= 89.0 && lon.abs() <= 180.0) {
            tracing::info!(lat, lon, "SET_GPS_GLOBAL_ORIGIN ignored: out of range");
            return;
        }
        self.origin = GeoOrigin {
            lat_deg: lat,
            lon_deg: lon,
            alt_m: f64::from(alt_mm) * 1e-3,
        };
        self.home_alt_amsl_m = self.origin.alt_m + self.home_world().z;
        self.origin_set_by_gcs = true;
        // Existing mission items refer to lat/lon: reinterpret them with the new origin.
        if !self.mission_raw.is_empty() {
            let raw = self.mission_raw.clone();
            self.set_mission(&raw);
        }
        self.status_text(6, "EKF3 origin set");
    }

    fn param_value(&self, index: usize) -> Option<apm::MavMessage> {
        let (name, p) = self.params.by_index(index)?;
        Some(apm::MavMessage::PARAM_VALUE(apm::PARAM_VALUE_DATA {
            param_value: p.value,
            param_count: self.params.len() as u16,
            param_index: index as u16,
            param_id: name16(name),
            param_type: param_type(p.kind),
        }))
    }

    fn position_target_local(
        &mut self,
        t: &apm::SET_POSITION_TARGET_LOCAL_NED_DATA,
        now: u64,
    ) -> Result<(), Refusal> {
        let mask = t.type_mask.bits();
        let use_pos = mask & 0b111 == 0;
        let use_vel = mask & 0b111_000 == 0;
        let yaw = (mask & 1024 == 0).then(|| std::f64::consts::FRAC_PI_2 - f64::from(t.yaw));
        let st = &self.sim.vehicle.state;
        let (p_nav, yaw_nav) = (st.p_nav, st.yaw_nav);
        let body = |v: Vector3<f64>| {
            // FRD body offset → ENU: forward along yaw, right = −left.
            let (s, c) = yaw_nav.sin_cos();
            let fwd = v.y; // enu() put NED x in ENU y
            let right = v.x;
            Vector3::new(c * fwd + s * right, s * fwd - c * right, v.z)
        };
        use apm::MavFrame as F;
        if use_pos {
            let d = enu(f64::from(t.x), f64::from(t.y), f64::from(t.z));
            let target = match t.coordinate_frame {
                F::MAV_FRAME_LOCAL_NED => d,
                F::MAV_FRAME_LOCAL_OFFSET_NED => p_nav + d,
                F::MAV_FRAME_BODY_OFFSET_NED | F::MAV_FRAME_BODY_NED | F::MAV_FRAME_BODY_FRD => {
                    p_nav + body(d)
                }
                f => {
                    return Err(Refusal::Failed(format!(
                        "position target frame {f:?} unsupported"
                    )));
                }
            };
            self.sim.vehicle.guided_position(target, yaw)
        } else if use_vel {
            let d = enu(f64::from(t.vx), f64::from(t.vy), f64::from(t.vz));
            let v = match t.coordinate_frame {
                F::MAV_FRAME_BODY_OFFSET_NED | F::MAV_FRAME_BODY_NED | F::MAV_FRAME_BODY_FRD => {
                    body(d)
                }
                _ => d,
            };
            self.sim.vehicle.guided_velocity(v, yaw, now)
        } else {
            Err(Refusal::Failed(format!(
                "type_mask {mask:#x}: neither position nor velocity"
            )))
        }
    }

    fn position_target_global(
        &mut self,
        t: &apm::SET_POSITION_TARGET_GLOBAL_INT_DATA,
        now: u64,
    ) -> Result<(), Refusal> {
        let mask = t.type_mask.bits();
        let yaw = (mask & 1024 == 0).then(|| std::f64::consts::FRAC_PI_2 - f64::from(t.yaw));
        if mask & 0b111 == 0 {
            let lat = f64::from(t.lat_int) * 1e-7;
            let lon = f64::from(t.lon_int) * 1e-7;
            let z = self.alt_to_z(f64::from(t.alt), t.coordinate_frame);
            let xy = self.origin.to_enu(lat, lon, 0.0);
            self.sim
                .vehicle
                .guided_position(Vector3::new(xy.x, xy.y, z), yaw)
        } else if mask & 0b111_000 == 0 {
            let v = enu(f64::from(t.vx), f64::from(t.vy), f64::from(t.vz));
            self.sim.vehicle.guided_velocity(v, yaw, now)
        } else {
            Err(Refusal::Failed(format!(
                "type_mask {mask:#x}: neither position nor velocity"
            )))
        }
    }

    fn alt_to_z(&self, alt: f64, frame: apm::MavFrame) -> f64 {
        use apm::MavFrame as F;
        match frame {
            F::MAV_FRAME_GLOBAL | F::MAV_FRAME_GLOBAL_INT => alt - self.origin.alt_m,
            _ => self.home_world().z + alt,
        }
    }

    fn request_message(&mut self, dest: Dest, id: u32) -> Result<(), Refusal> {
        match self.message(id) {
            Some(m) => {
                self.push(dest, m);
                Ok(())
            }
            None if id == LANDMARK_OBSERVATION_ID => Ok(()),
            None => Err(Refusal::Failed(format!("message {id} cannot be requested"))),
        }
    }

    fn set_interval(&mut self, id: u32, interval_us: f64) -> Result<(), Refusal> {
        if id == LANDMARK_OBSERVATION_ID {
            self.landmarks_enabled = interval_us >= 0.0;
            return Ok(());
        }
        let Some(&(_, default_hz)) = STREAMS.iter().find(|(i, _)| *i == id) else {
            return Err(Refusal::Failed(format!("message {id} cannot be streamed")));
        };
        if !interval_us.is_finite() {
            return Err(Refusal::Failed("interval not finite".into()));
        }
        let now = self.sim.time_us();
        if interval_us < 0.0 {
            self.streams.remove(&id);
            return Ok(());
        }
        let us = if interval_us == 0.0 {
            1e6 / default_hz
        } else {
            interval_us.max(1000.0)
        };
        let us = us.round() as u64;
        self.streams.insert(
            id,
            Stream {
                interval_us: us,
                next_us: now + us,
            },
        );
        Ok(())
    }

    fn get_interval(&mut self, dest: Dest, id: u32) -> Result<(), Refusal> {
        let interval_us = match self.streams.get(&id) {
            Some(s) => s.interval_us as i32,
            None if STREAMS.iter().any(|(i, _)| *i == id) => -1,
            None => 0,
        };
        self.push(
            dest,
            apm::MavMessage::MESSAGE_INTERVAL(apm::MESSAGE_INTERVAL_DATA {
                message_id: id as u16,
                interval_us,
            }),
        );
        Ok(())
    }

    /// Executes one command; `global` holds (lat deg, lon deg, alt) for the commands that take a
    /// location (params 5–7), `relative` whether that altitude is above home.
    fn command(
        &mut self,
        dest: Dest,
        cmd: apm::MavCmd,
        p: [f64; 7],
        global: Option<(f64, f64, f64)>,
        relative: bool,
        now: u64,
    ) -> apm::MavResult {
        use apm::MavCmd as C;
        let v = &mut self.sim.vehicle;
        let r: Result<(), Refusal> = match cmd {
            C::MAV_CMD_COMPONENT_ARM_DISARM => {
                if p[0] >= 0.5 {
                    v.arm()
                } else {
                    v.disarm((p[1] - 21196.0).abs() < 0.5)
                }
            }
            C::MAV_CMD_DO_SET_MODE => {
                let custom = p[1];
                if !(custom.is_finite() && custom >= 0.0) {
                    Err(Refusal::Failed(format!("bad custom mode {custom}")))
                } else {
                    match mode_from_custom(custom as u32) {
                        Some(m) => v.set_mode(m, now),
                        None => Err(Refusal::Failed(format!("unknown mode {custom}"))),
                    }
                }
            }
            C::MAV_CMD_NAV_TAKEOFF => v.takeoff(p[6]),
            C::MAV_CMD_NAV_LAND => v.set_mode(FlightMode::Land, now),
            C::MAV_CMD_NAV_RETURN_TO_LAUNCH => v.set_mode(FlightMode::Rtl, now),
            C::MAV_CMD_MISSION_START => {
                let first = if p[0].is_finite() && p[0] >= 0.0 && p[0] < 65535.0 {
                    p[0] as u16
                } else {
                    0
                };
                let r = v.start_mission(first, now);
                if r.is_ok() {
                    self.mission_started = true;
                    self.mission_complete = false;
                }
                r
            }
            C::MAV_CMD_DO_SET_MISSION_CURRENT => {
                if p[0].is_finite() && p[0] >= 0.0 && p[0] < 65535.0 {
                    let r = v.set_mission_current(p[0] as u16, now);
                    if r.is_ok() {
                        self.mission_complete = false;
                    }
                    r
                } else {
                    Err(Refusal::Failed(format!("bad mission item {}", p[0])))
                }
            }
            C::MAV_CMD_DO_CHANGE_SPEED => v.change_speed(p[1]),
            C::MAV_CMD_DO_SET_HOME => {
                if p[0] >= 0.5 {
                    let mut h = v.state.p_nav;
                    h.z = v.home_nav().z;
                    v.set_home(h);
                    Ok(())
                } else if let Some((lat, lon, alt)) = global {
                    if lat.abs() <= 90.0
                        && lon.abs() <= 180.0
                        && alt.is_finite()
                        && !(lat == 0.0 && lon == 0.0)
                    {
                        let mut h = self.origin.to_enu(lat, lon, alt);
                        if relative {
                            h.z = self.sim.vehicle.home_nav().z + alt;
                        }
                        self.sim.vehicle.set_home(h);
                        Ok(())
                    } else {
                        Err(Refusal::Failed(format!("bad home {lat} {lon} {alt}")))
                    }
                } else {
                    Err(Refusal::Failed("no home location".into()))
                }
            }
            C::MAV_CMD_DO_REPOSITION => match global {
                Some((lat, lon, alt))
                    if lat.abs() <= 90.0 && lon.abs() <= 180.0 && !(lat == 0.0 && lon == 0.0) =>
                {
                    let xy = self.origin.to_enu(lat, lon, 0.0);
                    // Altitude above home (ArduPilot's usual frame for reposition).
                    let _ = relative;
                    let z = if alt.is_finite() {
                        self.home_world().z + alt
                    } else {
                        self.sim.vehicle.state.p_nav.z
                    };
                    let v = &mut self.sim.vehicle;
                    if v.mode() != FlightMode::Guided {
                        let _ = v.set_mode(FlightMode::Guided, now);
                    }
                    v.guided_position(Vector3::new(xy.x, xy.y, z), None)
                }
                _ => Err(Refusal::Failed("reposition needs a location".into())),
            },
            C::MAV_CMD_SET_MESSAGE_INTERVAL => {
                if p[0].is_finite() && p[0] >= 0.0 {
                    self.set_interval(p[0] as u32, p[1])
                } else {
                    Err(Refusal::Failed(format!("bad message id {}", p[0])))
                }
            }
            C::MAV_CMD_GET_MESSAGE_INTERVAL => {
                if p[0].is_finite() && p[0] >= 0.0 {
                    self.get_interval(dest, p[0] as u32)
                } else {
                    Err(Refusal::Failed(format!("bad message id {}", p[0])))
                }
            }
            C::MAV_CMD_REQUEST_MESSAGE => {
                if p[0].is_finite() && p[0] >= 0.0 {
                    self.request_message(dest, p[0] as u32)
                } else {
                    Err(Refusal::Failed(format!("bad message id {}", p[0])))
                }
            }
            C::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => self.request_message(dest, 148),
            C::MAV_CMD_REQUEST_PROTOCOL_VERSION => self.request_message(dest, 300),
            C::MAV_CMD_GET_HOME_POSITION => self.request_message(dest, 242),
            other => {
                tracing::info!(command = ?other, "unsupported command");
                return apm::MavResult::MAV_RESULT_UNSUPPORTED;
            }
        };
        mav_result(r)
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
        match &frame.message {
            Ok(DialectMessage::Standard(m)) => {
                self.on_mission_message(
                    dest,
                    from,
                    &DialectMessage::Standard(m.clone()),
                    link_now_s,
                );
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
                } else {
                    tracing::info!(id, %why, "undecodable message ignored");
                }
            }
        }
    }

    /// Feeds the mission server; applies accepted plans and current-item changes to the vehicle.
    fn on_mission_message(
        &mut self,
        dest: Dest,
        from: (u8, u8),
        msg: &DialectMessage,
        link_now_s: f64,
    ) {
        let is_mission = matches!(
            msg.as_standard(),
            Some(
                apm::MavMessage::MISSION_COUNT(_)
                    | apm::MavMessage::MISSION_ITEM_INT(_)
                    | apm::MavMessage::MISSION_ITEM(_)
                    | apm::MavMessage::MISSION_REQUEST_LIST(_)
                    | apm::MavMessage::MISSION_REQUEST_INT(_)
                    | apm::MavMessage::MISSION_REQUEST(_)
                    | apm::MavMessage::MISSION_CLEAR_ALL(_)
                    | apm::MavMessage::MISSION_SET_CURRENT(_)
                    | apm::MavMessage::MISSION_ACK(_)
            )
        );
        if !is_mission {
            return;
        }
        self.mission_peer = Some(dest);
        let replies = self
            .missions
            .on_message(Sender::new(from.0, from.1), msg, link_now_s);
        for r in replies {
            if let DialectMessage::Standard(m) = r {
                self.push(dest, m);
            }
        }
        self.apply_mission_events();
    }

    fn apply_mission_events(&mut self) {
        for e in self.missions.take_events() {
            match e {
                MissionServerEvent::PlanChanged(apm::MavMissionType::MAV_MISSION_TYPE_MISSION) => {
                    let items: Vec<MissionItemRaw> = self
                        .missions
                        .plan(apm::MavMissionType::MAV_MISSION_TYPE_MISSION)
                        .iter()
                        .map(|it| MissionItemRaw {
                            frame: it.frame as u8,
                            command: it.command as u16,
                            params: [it.param1, it.param2, it.param3, it.param4],
                            x: it.x,
                            y: it.y,
                            z: it.z,
                        })
                        .collect();
                    tracing::info!(items = items.len(), "mission stored");
                    self.set_mission(&items);
                }
                MissionServerEvent::PlanChanged(t) => tracing::info!(?t, "plan stored (not flown)"),
                MissionServerEvent::CurrentChanged(seq) => {
                    let now = self.sim.time_us();
                    if let Err(e) = self.sim.vehicle.set_mission_current(seq, now) {
                        tracing::info!(?e, "MISSION_SET_CURRENT refused");
                    }
                    self.mission_complete = false;
                }
            }
        }
    }

    /// Link-clock housekeeping (mission re-requests and time-outs); returns what to send.
    pub fn tick_link(&mut self, link_now_s: f64) -> Vec<(Dest, Out)> {
        let dest = self.mission_peer.unwrap_or(Dest::All);
        for r in self.missions.on_tick(link_now_s) {
            if let DialectMessage::Standard(m) = r {
                self.push(dest, m);
            }
        }
        std::mem::take(&mut self.out)
    }
}

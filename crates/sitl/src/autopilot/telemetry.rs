//! Telemetry builders: each message the vehicle sends, built from the simulation's state.

#![allow(deprecated)]

use mavlink::MessageData;
use mavlink::dialects::ardupilotmega as apm;
use nalgebra::{Matrix6, UnitQuaternion, Vector3, Vector6};

use super::{Autopilot, custom_mode, deg_e7};
use crate::vehicle::FlightMode;
use sightline_mavlink::adapter::{OdometryQuality, OdometrySample, odometry_to_mavlink};
use sightline_mavlink::dialect::DialectMessage;
use sightline_mavlink::ned_enu::{
    ned_from_enu, r_enu_flu_from_frd_euler, yaw_enu_rad_to_heading_deg, yaw_ned_from_enu,
    yaw_rate_ned_from_enu,
};

/// ArduCopter firmware version reported in AUTOPILOT_VERSION: 4.5.7 official.
const FLIGHT_SW_VERSION: u32 = (4 << 24) | (5 << 16) | (7 << 8) | 255;

/// Odometry quality during a dropout (tracking nearly lost) and outside it.
const QUALITY_DROPOUT: u8 = 10;
const QUALITY_NOMINAL: u8 = 100;

/// The camera component's HEARTBEAT (MAV_TYPE_CAMERA, no autopilot).
pub fn camera_heartbeat() -> apm::MavMessage {
    apm::MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: apm::MavType::MAV_TYPE_CAMERA,
        autopilot: apm::MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: apm::MavModeFlag::empty(),
        system_status: apm::MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

impl Autopilot {
    /// Builds the message with id `id` from the current state, if it is one we produce (the
    /// global ones only once the vehicle has an origin).
    pub fn message(&self, id: u32) -> Option<apm::MavMessage> {
        let v = &self.sim.vehicle;
        let nav = self.sim.nav();
        let t_ms = self.time_boot_ms();
        Some(match id {
            apm::HEARTBEAT_DATA::ID => {
                let mode = v.mode();
                // ArduCopter: custom mode, stabilised, manual input (RC) enabled; guided in the
                // modes that fly to targets; armed.
                let mut base = apm::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                    | apm::MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED
                    | apm::MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED;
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
            apm::SYS_STATUS_DATA::ID => {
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
                // No GPS and no fence present; everything present is healthy, the pre-arm check
                // only once the vehicle could fly a mission (it has an origin). As ArduPilot,
                // GEOFENCE is healthy (no breach) although absent: MAVProxy announces "fence
                // breach" when that health bit is clear.
                let mut health = sensors | S::MAV_SYS_STATUS_GEOFENCE;
                if !self.origin_known {
                    health.remove(S::MAV_SYS_STATUS_PREARM_CHECK);
                }
                apm::MavMessage::SYS_STATUS(apm::SYS_STATUS_DATA {
                    onboard_control_sensors_present: sensors,
                    onboard_control_sensors_enabled: sensors,
                    onboard_control_sensors_health: health,
                    load: 100,
                    voltage_battery: 12_600,
                    current_battery: if v.armed() { 1_500 } else { 50 },
                    battery_remaining: 100,
                    ..Default::default()
                })
            }
            // No GPS: no wall-clock time source, so time_unix_usec is 0 as on ArduPilot.
            apm::SYSTEM_TIME_DATA::ID => apm::MavMessage::SYSTEM_TIME(apm::SYSTEM_TIME_DATA {
                time_unix_usec: 0,
                time_boot_ms: t_ms,
            }),
            apm::GPS_RAW_INT_DATA::ID => apm::MavMessage::GPS_RAW_INT(apm::GPS_RAW_INT_DATA {
                time_usec: self.sim.time_us(),
                fix_type: apm::GpsFixType::GPS_FIX_TYPE_NO_GPS,
                eph: u16::MAX,
                epv: u16::MAX,
                vel: u16::MAX,
                cog: u16::MAX,
                ..Default::default()
            }),
            apm::ATTITUDE_DATA::ID => {
                let y = yaw_ned_from_enu(nav.yaw_rad);
                apm::MavMessage::ATTITUDE(apm::ATTITUDE_DATA {
                    time_boot_ms: t_ms,
                    roll: nav.roll_rad as f32,
                    pitch: nav.pitch_rad as f32,
                    yaw: y as f32,
                    rollspeed: 0.0,
                    pitchspeed: 0.0,
                    yawspeed: yaw_rate_ned_from_enu(nav.yaw_rate_rad_s) as f32,
                })
            }
            apm::LOCAL_POSITION_NED_DATA::ID => {
                let p = ned_from_enu(&nav.p_nav).cast::<f32>();
                let vel = ned_from_enu(&nav.v_nav).cast::<f32>();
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
            apm::GLOBAL_POSITION_INT_DATA::ID if self.origin_known => {
                let (lat, lon, alt) = self.origin.to_geodetic(&nav.p_nav);
                let vel = ned_from_enu(&nav.v_nav).cast::<f32>();
                let rel = nav.p_nav.z - self.home_world().z;
                let hdg = (yaw_enu_rad_to_heading_deg(nav.yaw_rad) * 100.0).round() as u16 % 36000;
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
            apm::MISSION_CURRENT_DATA::ID => {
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
            apm::VFR_HUD_DATA::ID => {
                let (_, _, alt) = self.origin.to_geodetic(&nav.p_nav);
                apm::MavMessage::VFR_HUD(apm::VFR_HUD_DATA {
                    airspeed: nav.v_nav.xy().norm() as f32,
                    groundspeed: nav.v_nav.xy().norm() as f32,
                    alt: alt as f32,
                    climb: nav.v_nav.z as f32,
                    heading: yaw_enu_rad_to_heading_deg(nav.yaw_rad).round() as i16 % 360,
                    throttle: if v.armed() && !v.landed() { 50 } else { 0 },
                })
            }
            apm::SIM_STATE_DATA::ID => {
                let tr = self.sim.truth();
                let (lat, lon, alt) = self.origin.to_geodetic(&tr.p_world);
                let yaw = yaw_ned_from_enu(tr.yaw_rad);
                let q = UnitQuaternion::from_euler_angles(tr.roll_rad, tr.pitch_rad, yaw);
                let vel = ned_from_enu(&tr.v_world).cast::<f32>();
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
            apm::HOME_POSITION_DATA::ID if self.origin_known => {
                let h = self.home_world();
                let (lat, lon, alt) = self.origin.to_geodetic(&h);
                let p = ned_from_enu(&h).cast::<f32>();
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
            apm::EXTENDED_SYS_STATE_DATA::ID => {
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
            apm::ODOMETRY_DATA::ID => self.odometry()?,
            apm::AUTOPILOT_VERSION_DATA::ID => {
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
            apm::PROTOCOL_VERSION_DATA::ID => {
                apm::MavMessage::PROTOCOL_VERSION(apm::PROTOCOL_VERSION_DATA {
                    version: 200,
                    min_version: 100,
                    max_version: 200,
                    spec_version_hash: [0; 8],
                    library_version_hash: [0; 8],
                })
            }
            apm::GPS_GLOBAL_ORIGIN_DATA::ID if self.origin_known => {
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

    /// ODOMETRY: the drifting estimate in the north-aligned local frame of its start
    /// (LOCAL_NED, origin the EKF origin) with BODY_FRD, pose covariance from the accumulated
    /// odometry variance, estimator VIO; after a reset the reported estimate jumps and
    /// `reset_counter` increments; `quality` falls during a dropout. None (and a log line) if
    /// the state cannot be encoded, which only non-finite state could cause.
    fn odometry(&self) -> Option<apm::MavMessage> {
        let nav = self.sim.nav();
        let (dp, dyaw) = self.odometry_offset;
        let yaw = nav.yaw_rad + dyaw;
        let p = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), dyaw) * nav.p_nav + dp;
        let v = nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), dyaw) * nav.v_nav;
        let r = r_enu_flu_from_frd_euler(nav.roll_rad, nav.pitch_rad, yaw);
        let cov = Matrix6::from_diagonal(&Vector6::new(
            nav.var_xy_m2.max(1e-6),
            nav.var_xy_m2.max(1e-6),
            nav.var_z_m2.max(1e-6),
            1e-4,
            1e-4,
            nav.var_yaw_rad2.max(1e-6),
        ));
        let t_s = nav.time_us as f64 * 1e-6;
        let dropout = self
            .odometry_faults
            .dropout_s
            .is_some_and(|(a, b)| t_s >= a && t_s < b);
        let sample = OdometrySample {
            time_s: t_s,
            p_world_m: p,
            r_world_body: r,
            v_body_mps: r.inverse() * v,
            omega_body_radps: Vector3::new(0.0, 0.0, nav.yaw_rate_rad_s),
            pose_covariance: Some(cov),
            reset_counter: self.reset_counter,
            quality: OdometryQuality::Percent(if dropout {
                QUALITY_DROPOUT
            } else {
                QUALITY_NOMINAL
            }),
        };
        match odometry_to_mavlink(&sample) {
            Ok(DialectMessage::Standard(m)) => Some(m),
            Ok(_) => None,
            Err(e) => {
                tracing::warn!(error = %e, "odometry not encodable; not sent");
                None
            }
        }
    }
}

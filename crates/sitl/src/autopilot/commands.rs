//! Command dispatch: COMMAND_LONG/COMMAND_INT, the messages that act like commands (SET_MODE,
//! parameters, SET_GPS_GLOBAL_ORIGIN, TIMESYNC, REQUEST_DATA_STREAM), their ACKs, and the checks
//! every received float passes before it reaches the simulation.

#![allow(deprecated)]

use mavlink::MessageData;
use mavlink::dialects::ardupilotmega as apm;
use nalgebra::Vector3;

use super::{
    Autopilot, CAMERA_COMPID, COMPID, Dest, Out, SYSID, mav_result, mode_from_custom, name16,
};
use crate::geodetic::GeoOrigin;
use crate::params::ParamType;
use crate::vehicle::{FlightMode, Refusal};
use sightline_mavlink::dialect::LANDMARK_OBSERVATION_ID;

fn param_type(k: ParamType) -> apm::MavParamType {
    match k {
        ParamType::Int8 => apm::MavParamType::MAV_PARAM_TYPE_INT8,
        ParamType::Int16 => apm::MavParamType::MAV_PARAM_TYPE_INT16,
        ParamType::Int32 => apm::MavParamType::MAV_PARAM_TYPE_INT32,
        ParamType::Real32 => apm::MavParamType::MAV_PARAM_TYPE_REAL32,
    }
}

impl Autopilot {
    fn ack(&mut self, dest: Dest, command: apm::MavCmd, result: apm::MavResult, sys: u8, comp: u8) {
        let at = self.out.len();
        self.ack_at(at, dest, command, result, (sys, comp), false);
    }

    /// Queues a COMMAND_ACK at position `at`: before whatever the command itself produced (a
    /// requested message follows its ACK, as on ArduPilot).
    fn ack_at(
        &mut self,
        at: usize,
        dest: Dest,
        command: apm::MavCmd,
        result: apm::MavResult,
        to: (u8, u8),
        from_camera: bool,
    ) {
        let ack = apm::MavMessage::COMMAND_ACK(apm::COMMAND_ACK_DATA {
            command,
            result,
            progress: 0,
            result_param2: 0,
            target_system: to.0,
            target_component: to.1,
        });
        let out = if from_camera {
            Out::Camera(ack)
        } else {
            Out::Msg(ack)
        };
        self.out.insert(at.min(self.out.len()), (dest, out));
    }

    /// Whether a message addressed to (system, component) is for the autopilot (0 = broadcast).
    pub(super) fn for_us(sys: u8, comp: u8) -> bool {
        (sys == 0 || sys == SYSID) && (comp == 0 || comp == COMPID)
    }

    /// Whether a command addressed to (system, component) is for the camera component.
    fn for_camera(sys: u8, comp: u8) -> bool {
        (sys == 0 || sys == SYSID) && comp == CAMERA_COMPID
    }

    /// A COMMAND_LONG/COMMAND_INT whose command id the dialect does not know: NACK it.
    pub fn on_unknown_command(
        &mut self,
        dest: Dest,
        command: u16,
        target: (u8, u8),
        from: (u8, u8),
    ) {
        if !Self::for_us(target.0, target.1) && !Self::for_camera(target.0, target.1) {
            return;
        }
        tracing::debug!(command, "unsupported command");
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
                if Self::for_camera(c.target_system, c.target_component) {
                    let p = [c.param1, c.param2].map(f64::from);
                    let before = self.out.len();
                    let r = self.camera_command(dest, c.command, p);
                    self.ack_at(before, dest, c.command, r, from, true);
                    return;
                }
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
                self.ack_at(before, dest, c.command, r, from, false);
            }
            M::COMMAND_INT(c) => {
                if Self::for_camera(c.target_system, c.target_component) {
                    let p = [c.param1, c.param2].map(f64::from);
                    let before = self.out.len();
                    let r = self.camera_command(dest, c.command, p);
                    self.ack_at(before, dest, c.command, r, from, true);
                    return;
                }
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
                self.ack_at(before, dest, c.command, r, from, false);
            }
            M::SET_MODE(m) => {
                if m.target_system != SYSID && m.target_system != 0 {
                    return;
                }
                let r = match mode_from_custom(m.custom_mode) {
                    Some(mode) => self.set_mode(mode, now),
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
                if let Some(m) = self.message(apm::GPS_GLOBAL_ORIGIN_DATA::ID) {
                    self.push(Dest::All, m);
                }
            }
            M::REQUEST_DATA_STREAM(r) => {
                // MAVProxy sends these; ArduPilot maps them to its SRn_ rates for that link.
                if !Self::for_us(r.target_system, r.target_component) {
                    return;
                }
                self.streams.set_for_mut(dest, now).request_data_stream(
                    r.req_stream_id as u8,
                    r.req_message_rate,
                    r.start_stop != 0,
                    now,
                );
            }
            M::TIMESYNC(ts) => {
                // A request (tc1 = 0) is answered with our clock in tc1 and its ts1 echoed.
                if ts.tc1 == 0 {
                    let now_ns = (now as i64).saturating_mul(1000);
                    self.push(
                        dest,
                        apm::MavMessage::TIMESYNC(apm::TIMESYNC_DATA {
                            tc1: now_ns,
                            ts1: ts.ts1,
                            target_system: from.0,
                            target_component: from.1,
                        }),
                    );
                }
            }
            M::HEARTBEAT(_) => {}
            other => {
                tracing::trace!(msg = ?other, "ignored message");
            }
        }
    }

    fn set_origin(&mut self, lat_e7: i32, lon_e7: i32, alt_mm: i32) {
        if self.origin_set_by_gcs {
            tracing::info!("SET_GPS_GLOBAL_ORIGIN ignored: the origin is set once");
            return;
        }
        let lat = f64::from(lat_e7) * 1e-7;
        let lon = f64::from(lon_e7) * 1e-7;
        let alt = f64::from(alt_mm) * 1e-3;
        if !(lat.abs() <= 89.0 && lon.abs() <= 180.0 && (-1000.0..=10_000.0).contains(&alt)) {
            self.rejected_values += 1;
            tracing::info!(lat, lon, alt, "SET_GPS_GLOBAL_ORIGIN ignored: out of range");
            return;
        }
        self.origin = GeoOrigin {
            lat_deg: lat,
            lon_deg: lon,
            alt_m: f64::from(alt_mm) * 1e-3,
        };
        self.home_alt_amsl_m = self.origin.alt_m + self.home_world().z;
        self.origin_set_by_gcs = true;
        self.origin_known = true;
        // Existing mission items refer to lat/lon: reinterpret them with the new origin.
        if !self.mission_raw.is_empty() {
            let raw = self.mission_raw.clone();
            self.set_mission(&raw);
        }
        self.status_text(
            apm::MavSeverity::MAV_SEVERITY_INFO as u8,
            "EKF3 IMU0 origin set",
        );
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

    /// Changes mode as ArduCopter does: AUTO (and GUIDED to a global target) needs a position
    /// estimate with an origin.
    pub(super) fn set_mode(&mut self, mode: FlightMode, now: u64) -> Result<(), Refusal> {
        if mode == FlightMode::Auto && !self.origin_known {
            return self.refuse_without_origin("Mode change to AUTO");
        }
        self.sim.vehicle.set_mode(mode, now)
    }

    /// Refuses with ArduCopter's words, also as STATUSTEXT (a ground station shows it).
    fn refuse_without_origin(&mut self, what: &str) -> Result<(), Refusal> {
        let text = format!("{what} failed: need position estimate (no origin)");
        self.status_text(apm::MavSeverity::MAV_SEVERITY_WARNING as u8, &text);
        Err(Refusal::Failed(text))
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

    fn set_interval(&mut self, dest: Dest, id: u32, interval_us: f64) -> Result<(), Refusal> {
        let now = self.sim.time_us();
        self.streams
            .set_for_mut(dest, now)
            .set_interval(id, interval_us, now)
            .map(|_| ())
    }

    fn get_interval(&mut self, dest: Dest, id: u32) -> Result<(), Refusal> {
        let interval_us = self.streams.set_for(dest).interval_field(id);
        let msg = apm::MavMessage::MESSAGE_INTERVAL(apm::MESSAGE_INTERVAL_DATA {
            message_id: id.min(u32::from(u16::MAX)) as u16,
            interval_us,
        });
        self.push(dest, msg);
        Ok(())
    }

    /// Commands addressed to the camera component: its message interval, its heartbeat.
    fn camera_command(&mut self, dest: Dest, cmd: apm::MavCmd, p: [f64; 2]) -> apm::MavResult {
        use apm::MavCmd as C;
        let id_ok = p[0].is_finite() && (0.0..=f64::from(u32::MAX)).contains(&p[0]);
        let r = match cmd {
            C::MAV_CMD_SET_MESSAGE_INTERVAL if id_ok && p[0] as u32 == LANDMARK_OBSERVATION_ID => {
                self.set_interval(dest, LANDMARK_OBSERVATION_ID, p[1])
            }
            C::MAV_CMD_GET_MESSAGE_INTERVAL if id_ok && p[0] as u32 == LANDMARK_OBSERVATION_ID => {
                let interval_us = self
                    .streams
                    .set_for(dest)
                    .interval_field(LANDMARK_OBSERVATION_ID);
                let msg = apm::MavMessage::MESSAGE_INTERVAL(apm::MESSAGE_INTERVAL_DATA {
                    message_id: LANDMARK_OBSERVATION_ID as u16,
                    interval_us,
                });
                self.out.push((dest, Out::Camera(msg)));
                Ok(())
            }
            C::MAV_CMD_REQUEST_MESSAGE if id_ok && p[0] as u32 == apm::HEARTBEAT_DATA::ID => {
                self.out
                    .push((dest, Out::Camera(super::telemetry::camera_heartbeat())));
                Ok(())
            }
            C::MAV_CMD_SET_MESSAGE_INTERVAL
            | C::MAV_CMD_GET_MESSAGE_INTERVAL
            | C::MAV_CMD_REQUEST_MESSAGE => Err(Refusal::Failed(format!(
                "the camera does not send message {}",
                p[0]
            ))),
            _ => return apm::MavResult::MAV_RESULT_UNSUPPORTED,
        };
        mav_result(r)
    }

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
                if !(custom.is_finite() && (0.0..=f64::from(u32::MAX)).contains(&custom)) {
                    Err(Refusal::Failed(format!("bad custom mode {custom}")))
                } else {
                    match mode_from_custom(custom as u32) {
                        Some(m) => self.set_mode(m, now),
                        None => Err(Refusal::Failed(format!("unknown mode {custom}"))),
                    }
                }
            }
            C::MAV_CMD_ARM_AUTHORIZATION_REQUEST => Err(Refusal::Denied("no authority".into())),
            C::MAV_CMD_NAV_TAKEOFF => v.takeoff(p[6]),
            C::MAV_CMD_NAV_LAND => v.set_mode(FlightMode::Land, now),
            C::MAV_CMD_NAV_RETURN_TO_LAUNCH => v.set_mode(FlightMode::Rtl, now),
            C::MAV_CMD_MISSION_START => {
                // ArduPilot's default (MIS_RESTART = 0): resume at the current item, restart
                // once the mission has completed. A first item in param1 is honoured (ArduPilot
                // ignores it; written down in the README).
                let first = if p[0].is_finite() && p[0] >= 1.0 && p[0] < 65535.0 {
                    p[0] as u16
                } else if self.mission_complete {
                    1
                } else {
                    v.mission_current().max(1)
                };
                let r = if self.origin_known {
                    v.start_mission(first, now)
                } else {
                    self.refuse_without_origin("Mission start")
                };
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
                } else if !self.origin_known {
                    Err(Refusal::Failed("DO_SET_HOME: no origin".into()))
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
            C::MAV_CMD_DO_REPOSITION if !self.origin_known => {
                Err(Refusal::Failed("DO_REPOSITION: no origin".into()))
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
                if p[0].is_finite() && (0.0..=f64::from(u32::MAX)).contains(&p[0]) {
                    self.set_interval(dest, p[0] as u32, p[1])
                } else {
                    Err(Refusal::Failed(format!("bad message id {}", p[0])))
                }
            }
            C::MAV_CMD_GET_MESSAGE_INTERVAL => {
                if p[0].is_finite() && (0.0..=f64::from(u32::MAX)).contains(&p[0]) {
                    self.get_interval(dest, p[0] as u32)
                } else {
                    Err(Refusal::Failed(format!("bad message id {}", p[0])))
                }
            }
            C::MAV_CMD_REQUEST_MESSAGE => {
                if p[0].is_finite() && (0.0..=f64::from(u32::MAX)).contains(&p[0]) {
                    self.request_message(dest, p[0] as u32)
                } else {
                    Err(Refusal::Failed(format!("bad message id {}", p[0])))
                }
            }
            C::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => {
                self.request_message(dest, apm::AUTOPILOT_VERSION_DATA::ID)
            }
            C::MAV_CMD_REQUEST_PROTOCOL_VERSION => {
                self.request_message(dest, apm::PROTOCOL_VERSION_DATA::ID)
            }
            C::MAV_CMD_GET_HOME_POSITION => self.request_message(dest, apm::HOME_POSITION_DATA::ID),
            other => {
                tracing::info!(command = ?other, "unsupported command");
                return apm::MavResult::MAV_RESULT_UNSUPPORTED;
            }
        };
        mav_result(r)
    }
}

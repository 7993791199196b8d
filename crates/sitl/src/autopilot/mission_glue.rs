//! Mission glue: the mission server's accepted plans become the vehicle's flown mission
//! (item 0 = home), and its replies go to the channel of the transfer's partner.

#![allow(deprecated)]

use mavlink::MessageData;
use mavlink::dialects::ardupilotmega as apm;
use nalgebra::Vector3;

use super::{Autopilot, Dest};
use crate::vehicle::NavCommand;
use sightline_mavlink::dialect::DialectMessage;
use sightline_mavlink::frame::RawMissionItem;
use sightline_mavlink::mission::{MissionServerEvent, Sender};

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

/// ArduPilot stores a waypoint's hold time as whole seconds in 16 bits.
const MAX_HOLD_S: f64 = 65_535.0;
/// Acceptance radii beyond this are not a multicopter's (m).
const MAX_ACCEPT_M: f64 = 1_000.0;

/// A parameter as a value in `[0, max]`: NaN ("unset" in the spec) and negatives give 0, larger
/// values and +∞ give `max`.
fn param_in(v: f32, max: f64) -> f64 {
    let v = f64::from(v);
    if v.is_nan() { 0.0 } else { v.clamp(0.0, max) }
}

impl Autopilot {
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
        if let Some(m) = self.message(apm::MISSION_CURRENT_DATA::ID) {
            self.push(Dest::All, m);
        }
    }

    fn nav_command(&self, index: usize, it: &MissionItemRaw, home: Vector3<f64>) -> NavCommand {
        if index == 0 {
            return NavCommand::Home;
        }
        use apm::MavCmd as C;
        use apm::MavFrame as F;
        let lat = f64::from(it.x) * 1e-7;
        let lon = f64::from(it.y) * 1e-7;
        let global = matches!(
            num_traits::FromPrimitive::from_u8(it.frame),
            Some(
                F::MAV_FRAME_GLOBAL
                    | F::MAV_FRAME_GLOBAL_INT
                    | F::MAV_FRAME_GLOBAL_RELATIVE_ALT
                    | F::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
                    | F::MAV_FRAME_GLOBAL_TERRAIN_ALT
                    | F::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT
            )
        );
        let xy = if !global || (it.x == 0 && it.y == 0) {
            None
        } else {
            Some(self.origin.to_enu(lat, lon, 0.0).xy())
        };
        // A position item outside a global frame (MAV_FRAME_MISSION) or without a finite
        // altitude keeps the current altitude: NaN never reaches the vehicle.
        let alt = f64::from(it.z);
        let z = if !global || !alt.is_finite() {
            self.sim.vehicle.state.p_nav.z
        } else if matches!(
            num_traits::FromPrimitive::from_u8(it.frame),
            Some(F::MAV_FRAME_GLOBAL | F::MAV_FRAME_GLOBAL_INT)
        ) {
            alt - self.origin.alt_m
        } else {
            // Relative and terrain frames: flat ground, so both are above home.
            home.z + alt
        };
        let cmd: Option<C> = num_traits::FromPrimitive::from_u16(it.command);
        match cmd {
            Some(C::MAV_CMD_NAV_WAYPOINT) => NavCommand::Waypoint {
                xy_nav: xy,
                z_nav: z,
                hold_s: param_in(it.params[0], MAX_HOLD_S),
                accept_m: param_in(it.params[1], MAX_ACCEPT_M),
            },
            Some(C::MAV_CMD_NAV_TAKEOFF) => NavCommand::Takeoff { z_nav: z },
            Some(C::MAV_CMD_NAV_LAND) => NavCommand::Land { xy_nav: xy },
            Some(C::MAV_CMD_NAV_RETURN_TO_LAUNCH) => NavCommand::ReturnToLaunch,
            Some(C::MAV_CMD_DO_CHANGE_SPEED) => NavCommand::ChangeSpeed {
                // ≤ 0 keeps the current speed; NaN/∞ too.
                speed_m_s: if it.params[1].is_finite() {
                    f64::from(it.params[1])
                } else {
                    0.0
                },
            },
            _ => NavCommand::Other {
                command: it.command,
            },
        }
    }

    /// Feeds the mission server; applies accepted plans and current-item changes to the vehicle.
    /// Replies go to the asker's channel; a MISSION_CURRENT announcing a new current item is the
    /// streamed one (same total and state).
    pub(super) fn on_mission_message(
        &mut self,
        dest: Dest,
        from: (u8, u8),
        msg: &apm::MavMessage,
        link_now_s: f64,
    ) {
        let is_mission = matches!(
            msg,
            apm::MavMessage::MISSION_COUNT(_)
                | apm::MavMessage::MISSION_ITEM_INT(_)
                | apm::MavMessage::MISSION_ITEM(_)
                | apm::MavMessage::MISSION_REQUEST_LIST(_)
                | apm::MavMessage::MISSION_REQUEST_INT(_)
                | apm::MavMessage::MISSION_REQUEST(_)
                | apm::MavMessage::MISSION_CLEAR_ALL(_)
                | apm::MavMessage::MISSION_SET_CURRENT(_)
                | apm::MavMessage::MISSION_ACK(_)
        );
        if !is_mission {
            return;
        }
        if matches!(
            msg,
            apm::MavMessage::MISSION_REQUEST_INT(_) | apm::MavMessage::MISSION_REQUEST(_)
        ) {
            let home = self.home_item();
            self.missions.set_home_item(home);
        }
        let replies = self.missions.on_message(
            Sender::new(from.0, from.1),
            &DialectMessage::Standard(msg.clone()),
            link_now_s,
        );
        self.apply_mission_events();
        for r in replies {
            if let DialectMessage::Standard(m) = r {
                let m = match m {
                    apm::MavMessage::MISSION_CURRENT(_) => {
                        match self.message(apm::MISSION_CURRENT_DATA::ID) {
                            Some(streamed) => streamed,
                            None => continue,
                        }
                    }
                    other => other,
                };
                self.push(dest, m);
            }
        }
    }

    /// Item 0 of a download: home, in the global frame once there is an origin (before, the
    /// uploaded item 0 is returned as stored).
    fn home_item(&self) -> Option<apm::MISSION_ITEM_INT_DATA> {
        if !self.origin_known {
            return None;
        }
        let (lat, lon, alt) = self.origin.to_geodetic(&self.home_world());
        Some(apm::MISSION_ITEM_INT_DATA {
            x: super::deg_e7(lat),
            y: super::deg_e7(lon),
            z: alt as f32,
            command: apm::MavCmd::MAV_CMD_NAV_WAYPOINT,
            frame: apm::MavFrame::MAV_FRAME_GLOBAL_INT,
            autocontinue: 1,
            ..Default::default()
        })
    }

    /// A MISSION_ITEM(_INT) whose payload does not decode (a command or frame the dialect does
    /// not know): refused at once, as ArduPilot does, instead of stalling the upload.
    pub(super) fn on_undecodable_mission_item(
        &mut self,
        dest: Dest,
        from: (u8, u8),
        item: RawMissionItem,
        link_now_s: f64,
    ) {
        let result = if <apm::MavCmd as num_traits::FromPrimitive>::from_u16(item.command).is_none()
        {
            apm::MavMissionResult::MAV_MISSION_UNSUPPORTED
        } else {
            apm::MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME
        };
        let replies = self.missions.on_refused_item(
            Sender::new(from.0, from.1),
            item.seq,
            item.mission_type,
            result,
            link_now_s,
        );
        for r in replies {
            if let DialectMessage::Standard(m) = r {
                self.push(dest, m);
            }
        }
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
                    tracing::debug!(items = items.len(), "mission stored");
                    self.set_mission(&items);
                }
                MissionServerEvent::PlanChanged(t) => {
                    tracing::debug!(?t, "plan stored (not flown)")
                }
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
}

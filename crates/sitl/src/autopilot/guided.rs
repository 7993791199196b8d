//! Guided-mode targets: SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT turned into vehicle
//! targets, every field checked finite before it is used.

#![allow(deprecated)]

use mavlink::dialects::ardupilotmega as apm;
use nalgebra::Vector3;

use super::Autopilot;
use crate::vehicle::Refusal;
use sightline_mavlink::ned_enu::{enu_from_frd_at_yaw, enu_from_ned, yaw_enu_from_ned};

/// Targets farther than this from the origin are refused (m): no mission or guided target of a
/// multicopter is 1000 km away, and such values only come from a corrupt or hostile sender.
pub const MAX_TARGET_M: f64 = 1e6;

/// The yaw of a target (ENU rad) if the mask asks for one; refused when not finite.
fn target_yaw(mask: u16, yaw_ned: f32) -> Result<Option<f64>, Refusal> {
    if mask & 1024 != 0 {
        return Ok(None);
    }
    let y = f64::from(yaw_ned);
    if !y.is_finite() {
        return Err(Refusal::Failed(format!("target yaw {y} not finite")));
    }
    Ok(Some(yaw_enu_from_ned(y)))
}

/// The three values as a vector if each is finite and within `limit`.
fn checked(what: &str, v: [f32; 3], limit: f64) -> Result<Vector3<f64>, Refusal> {
    let v = v.map(f64::from);
    if v.iter().all(|x| x.is_finite() && x.abs() <= limit) {
        Ok(Vector3::new(v[0], v[1], v[2]))
    } else {
        Err(Refusal::Failed(format!("{what} {v:?} out of range")))
    }
}

impl Autopilot {
    pub(super) fn position_target_local(
        &mut self,
        t: &apm::SET_POSITION_TARGET_LOCAL_NED_DATA,
        now: u64,
    ) -> Result<(), Refusal> {
        let mask = t.type_mask.bits();
        let use_pos = mask & 0b111 == 0;
        let use_vel = mask & 0b111_000 == 0;
        let yaw = target_yaw(mask, t.yaw)?;
        let st = &self.sim.vehicle.state;
        let (p_nav, yaw_nav) = (st.p_nav, st.yaw_nav);
        let body = |v_frd: Vector3<f64>| enu_from_frd_at_yaw(yaw_nav, &v_frd);
        use apm::MavFrame as F;
        if use_pos {
            let d = checked("position", [t.x, t.y, t.z], MAX_TARGET_M)?;
            let target = match t.coordinate_frame {
                F::MAV_FRAME_LOCAL_NED => enu_from_ned(&d),
                F::MAV_FRAME_LOCAL_OFFSET_NED => p_nav + enu_from_ned(&d),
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
            let d = checked("velocity", [t.vx, t.vy, t.vz], MAX_TARGET_M)?;
            let v = match t.coordinate_frame {
                F::MAV_FRAME_BODY_OFFSET_NED | F::MAV_FRAME_BODY_NED | F::MAV_FRAME_BODY_FRD => {
                    body(d)
                }
                _ => enu_from_ned(&d),
            };
            self.sim.vehicle.guided_velocity(v, yaw, now)
        } else {
            Err(Refusal::Failed(format!(
                "type_mask {mask:#x}: neither position nor velocity"
            )))
        }
    }

    pub(super) fn position_target_global(
        &mut self,
        t: &apm::SET_POSITION_TARGET_GLOBAL_INT_DATA,
        now: u64,
    ) -> Result<(), Refusal> {
        let mask = t.type_mask.bits();
        let yaw = target_yaw(mask, t.yaw)?;
        if mask & 0b111 == 0 {
            if !self.origin_known {
                return Err(Refusal::Failed("global target: no origin".into()));
            }
            if !f64::from(t.alt).is_finite() || f64::from(t.alt).abs() > MAX_TARGET_M {
                return Err(Refusal::Failed(format!("altitude {} out of range", t.alt)));
            }
            let lat = f64::from(t.lat_int) * 1e-7;
            let lon = f64::from(t.lon_int) * 1e-7;
            let z = self.alt_to_z(f64::from(t.alt), t.coordinate_frame);
            let xy = self.origin.to_enu(lat, lon, 0.0);
            self.sim
                .vehicle
                .guided_position(Vector3::new(xy.x, xy.y, z), yaw)
        } else if mask & 0b111_000 == 0 {
            let v = checked("velocity", [t.vx, t.vy, t.vz], MAX_TARGET_M)?;
            self.sim.vehicle.guided_velocity(enu_from_ned(&v), yaw, now)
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
}

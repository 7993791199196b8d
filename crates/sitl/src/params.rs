//! A small, realistic ArduCopter parameter set (names, values and types as ArduCopter 4.5 has
//! them), the part of it that drives the simulated vehicle, and the parameter protocol's lookups.

use std::collections::BTreeMap;

use super::vehicle::VehicleParams;

/// MAV_PARAM_TYPE of a parameter.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ParamType {
    /// MAV_PARAM_TYPE_INT8 (2).
    Int8,
    /// MAV_PARAM_TYPE_INT16 (4).
    Int16,
    /// MAV_PARAM_TYPE_INT32 (6).
    Int32,
    /// MAV_PARAM_TYPE_REAL32 (9).
    Real32,
}

/// One parameter.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Param {
    /// Value (the parameter protocol carries every value as a float, ArduPilot's C cast).
    pub value: f32,
    /// Declared type.
    pub kind: ParamType,
}

/// The parameter table, in name order (index = position, as PARAM_VALUE reports it).
#[derive(Clone, Debug)]
pub struct ParamTable {
    params: BTreeMap<String, Param>,
}

impl ParamTable {
    /// ArduCopter defaults, set up for a GPS-denied copter flying on external navigation.
    pub fn arducopter(speedup: f64) -> Self {
        use ParamType::*;
        let v = VehicleParams::default();
        let list: [(&str, f64, ParamType); 28] = [
            ("SYSID_THISMAV", 1.0, Int16),
            ("SYSID_MYGCS", 255.0, Int16),
            ("FRAME_CLASS", 1.0, Int8),
            ("FRAME_TYPE", 1.0, Int8),
            ("ARMING_CHECK", 1.0, Int32),
            ("DISARM_DELAY", 10.0, Int8),
            ("ANGLE_MAX", 3000.0, Int16),
            ("WPNAV_SPEED", v.speed_m_s * 100.0, Real32),
            ("WPNAV_SPEED_UP", v.climb_m_s * 100.0, Real32),
            ("WPNAV_SPEED_DN", v.descent_m_s * 100.0, Real32),
            ("WPNAV_ACCEL", v.accel_m_s2 * 100.0, Real32),
            ("WPNAV_RADIUS", v.wp_radius_m * 100.0, Real32),
            ("WP_YAW_BEHAVIOR", 2.0, Int8),
            ("ATC_RATE_Y_MAX", v.yaw_rate_rad_s.to_degrees(), Real32),
            ("LAND_SPEED", v.land_speed_m_s * 100.0, Int16),
            ("LAND_ALT_LOW", v.land_alt_low_m * 100.0, Int16),
            ("RTL_ALT", v.rtl_alt_m * 100.0, Int32),
            ("RTL_LOIT_TIME", 0.0, Int32),
            ("PILOT_SPEED_UP", 250.0, Int16),
            ("GPS_TYPE", 0.0, Int8),
            ("VISO_TYPE", 1.0, Int8),
            ("EK3_SRC1_POSXY", 6.0, Int8),
            ("EK3_SRC1_VELXY", 6.0, Int8),
            ("EK3_SRC1_POSZ", 1.0, Int8),
            ("EK3_SRC1_YAW", 6.0, Int8),
            ("FS_GCS_ENABLE", 0.0, Int8),
            ("SIM_SPEEDUP", speedup, Real32),
            ("SR0_POSITION", 4.0, Int16),
        ];
        let params = list
            .iter()
            .map(|(n, val, k)| {
                (
                    n.to_string(),
                    Param {
                        value: *val as f32,
                        kind: *k,
                    },
                )
            })
            .collect();
        ParamTable { params }
    }

    /// Number of parameters.
    pub fn len(&self) -> usize {
        self.params.len()
    }

    /// Whether the table is empty.
    pub fn is_empty(&self) -> bool {
        self.params.is_empty()
    }

    /// The parameter at `index` with its name.
    pub fn by_index(&self, index: usize) -> Option<(&str, Param)> {
        self.params.iter().nth(index).map(|(n, p)| (n.as_str(), *p))
    }

    /// The parameter called `name` with its index.
    pub fn by_name(&self, name: &str) -> Option<(usize, Param)> {
        let p = *self.params.get(name)?;
        let i = self.params.keys().take_while(|k| k.as_str() < name).count();
        Some((i, p))
    }

    /// Sets an existing parameter (integers are rounded). Returns its index, or None if unknown
    /// or not finite.
    pub fn set(&mut self, name: &str, value: f32) -> Option<usize> {
        if !value.is_finite() {
            return None;
        }
        let (i, _) = self.by_name(name)?;
        let p = self.params.get_mut(name)?;
        p.value = if p.kind == ParamType::Real32 {
            value
        } else {
            value.round()
        };
        Some(i)
    }

    /// Applies the navigation parameters onto the vehicle's limits (values in ArduCopter units).
    pub fn apply(&self, v: &mut VehicleParams) {
        let get = |n: &str| self.params.get(n).map(|p| f64::from(p.value));
        let pos = |x: Option<f64>| x.filter(|x| *x > 0.0);
        if let Some(x) = pos(get("WPNAV_SPEED")) {
            v.speed_m_s = (x / 100.0).min(v.max_speed_m_s);
        }
        if let Some(x) = pos(get("WPNAV_SPEED_UP")) {
            v.climb_m_s = x / 100.0;
        }
        if let Some(x) = pos(get("WPNAV_SPEED_DN")) {
            v.descent_m_s = x / 100.0;
        }
        if let Some(x) = pos(get("WPNAV_ACCEL")) {
            v.accel_m_s2 = x / 100.0;
        }
        if let Some(x) = pos(get("WPNAV_RADIUS")) {
            v.wp_radius_m = x / 100.0;
        }
        if let Some(x) = pos(get("ATC_RATE_Y_MAX")) {
            v.yaw_rate_rad_s = x.to_radians();
        }
        if let Some(x) = pos(get("LAND_SPEED")) {
            v.land_speed_m_s = x / 100.0;
        }
        if let Some(x) = pos(get("LAND_ALT_LOW")) {
            v.land_alt_low_m = x / 100.0;
        }
        if let Some(x) = pos(get("RTL_ALT")) {
            v.rtl_alt_m = x / 100.0;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lookups_agree_and_set_drives_the_vehicle() {
        let mut t = ParamTable::arducopter(1.0);
        for i in 0..t.len() {
            let (name, p) = t.by_index(i).unwrap();
            let name = name.to_string();
            assert_eq!(t.by_name(&name), Some((i, p)));
        }
        assert!(t.by_index(t.len()).is_none());
        assert!(t.by_name("NOPE").is_none());
        assert!(t.set("NOPE", 1.0).is_none());
        assert!(t.set("WPNAV_SPEED", f32::NAN).is_none());
        t.set("WPNAV_SPEED", 1000.0).unwrap();
        t.set("LAND_SPEED", 30.4).unwrap();
        assert_eq!(t.by_name("LAND_SPEED").unwrap().1.value, 30.0);
        let mut v = VehicleParams::default();
        t.apply(&mut v);
        assert_eq!(v.speed_m_s, 10.0);
        assert!((v.land_speed_m_s - 0.3).abs() < 1e-9);
    }
}

//! Single mission items: the checks a vehicle applies, float ↔ int conversion for the legacy
//! messages, and the opaque id of a stored plan. Shared by the server and the downloader.

use crate::dialect::{
    DialectMessage, MISSION_ITEM_DATA, MISSION_ITEM_INT_DATA, MavFrame, MavMessage,
    MavMissionResult, MavMissionType,
};
use mavlink::{MavlinkVersion, Message};

/// Index of a plan store, `None` for `MAV_MISSION_TYPE_ALL`.
pub(super) fn slot(t: MavMissionType) -> Option<usize> {
    match t {
        MavMissionType::MAV_MISSION_TYPE_MISSION => Some(0),
        MavMissionType::MAV_MISSION_TYPE_FENCE => Some(1),
        MavMissionType::MAV_MISSION_TYPE_RALLY => Some(2),
        MavMissionType::MAV_MISSION_TYPE_ALL => None,
    }
}

pub(super) const TYPES: [MavMissionType; 3] = [
    MavMissionType::MAV_MISSION_TYPE_MISSION,
    MavMissionType::MAV_MISSION_TYPE_FENCE,
    MavMissionType::MAV_MISSION_TYPE_RALLY,
];

/// Frames whose x/y are latitude/longitude.
#[allow(deprecated)] // the *_INT frames are deprecated names but what missions carry in practice
pub(super) fn is_global_frame(f: MavFrame) -> bool {
    matches!(
        f,
        MavFrame::MAV_FRAME_GLOBAL
            | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
            | MavFrame::MAV_FRAME_GLOBAL_INT
            | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
            | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT
            | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT
    )
}

/// Checks one received item; the error is the MISSION_ACK result to answer with.
pub(super) fn check_item(item: &MISSION_ITEM_INT_DATA) -> Result<(), MavMissionResult> {
    // NaN means "unset" for a parameter (MAVLink's rule); an infinite one is an error.
    for (v, err) in [
        (item.param1, MavMissionResult::MAV_MISSION_INVALID_PARAM1),
        (item.param2, MavMissionResult::MAV_MISSION_INVALID_PARAM2),
        (item.param3, MavMissionResult::MAV_MISSION_INVALID_PARAM3),
        (item.param4, MavMissionResult::MAV_MISSION_INVALID_PARAM4),
    ] {
        if v.is_infinite() {
            return Err(err);
        }
    }
    if item.frame == MavFrame::MAV_FRAME_MISSION {
        // Commands that fly to a position need a global frame.
        use crate::dialect::MavCmd as C;
        if matches!(
            item.command,
            C::MAV_CMD_NAV_WAYPOINT
                | C::MAV_CMD_NAV_LOITER_UNLIM
                | C::MAV_CMD_NAV_LOITER_TURNS
                | C::MAV_CMD_NAV_LOITER_TIME
                | C::MAV_CMD_NAV_LAND
                | C::MAV_CMD_NAV_TAKEOFF
                | C::MAV_CMD_NAV_SPLINE_WAYPOINT
        ) {
            return Err(MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME);
        }
        if item.z.is_infinite() {
            return Err(MavMissionResult::MAV_MISSION_INVALID_PARAM7);
        }
        return Ok(());
    }
    if !is_global_frame(item.frame) {
        return Err(MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME);
    }
    if !(-900_000_000..=900_000_000).contains(&item.x) {
        return Err(MavMissionResult::MAV_MISSION_INVALID_PARAM5_X);
    }
    if !(-1_800_000_000..=1_800_000_000).contains(&item.y) {
        return Err(MavMissionResult::MAV_MISSION_INVALID_PARAM6_Y);
    }
    if !item.z.is_finite() {
        return Err(MavMissionResult::MAV_MISSION_INVALID_PARAM7);
    }
    Ok(())
}

/// MISSION_ITEM (float x/y: degrees in global frames) → MISSION_ITEM_INT (degE7).
pub(super) fn item_from_float(
    m: &MISSION_ITEM_DATA,
) -> Result<MISSION_ITEM_INT_DATA, MavMissionResult> {
    let scale = if is_global_frame(m.frame) { 1e7 } else { 1.0 };
    let to_int = |v: f32, err| {
        let s = f64::from(v) * scale;
        if s.is_finite() && s.abs() <= f64::from(i32::MAX) {
            Ok(s.round() as i32)
        } else {
            Err(err)
        }
    };
    Ok(MISSION_ITEM_INT_DATA {
        param1: m.param1,
        param2: m.param2,
        param3: m.param3,
        param4: m.param4,
        x: to_int(m.x, MavMissionResult::MAV_MISSION_INVALID_PARAM5_X)?,
        y: to_int(m.y, MavMissionResult::MAV_MISSION_INVALID_PARAM6_Y)?,
        z: m.z,
        seq: m.seq,
        command: m.command,
        target_system: m.target_system,
        target_component: m.target_component,
        frame: m.frame,
        current: m.current,
        autocontinue: m.autocontinue,
        mission_type: m.mission_type,
    })
}

/// MISSION_ITEM_INT → MISSION_ITEM for clients that download with the legacy request.
pub(super) fn item_to_float(m: &MISSION_ITEM_INT_DATA) -> MISSION_ITEM_DATA {
    let scale = if is_global_frame(m.frame) { 1e-7 } else { 1.0 };
    MISSION_ITEM_DATA {
        param1: m.param1,
        param2: m.param2,
        param3: m.param3,
        param4: m.param4,
        x: (f64::from(m.x) * scale) as f32,
        y: (f64::from(m.y) * scale) as f32,
        z: m.z,
        seq: m.seq,
        command: m.command,
        target_system: m.target_system,
        target_component: m.target_component,
        frame: m.frame,
        current: m.current,
        autocontinue: m.autocontinue,
        mission_type: m.mission_type,
    }
}

/// A stable id of a plan's content (FNV-1a over the encoded items; never 0, which means
/// "no id" in MAVLink). Identical plans get identical ids, so a client can skip a download.
pub(super) fn plan_id(t: MavMissionType, items: &[MISSION_ITEM_INT_DATA]) -> u32 {
    let mut h: u32 = 0x811C_9DC5;
    let mut eat = |b: u8| {
        h ^= u32::from(b);
        h = h.wrapping_mul(0x0100_0193);
    };
    eat(t as u8);
    let mut buf = [0u8; 64];
    for item in items {
        let mut canonical = item.clone();
        canonical.target_system = 0;
        canonical.target_component = 0;
        canonical.current = 0;
        let n = DialectMessage::from(MavMessage::MISSION_ITEM_INT(canonical))
            .ser(MavlinkVersion::V1, &mut buf);
        buf[..n].iter().for_each(|b| eat(*b));
    }
    if items.is_empty() { 0 } else { h.max(1) }
}

//! The messages the session composes: our heartbeat, STATUSTEXT, COMMAND_LONG, COMMAND_ACK.

use mavlink::types::CharArray;
use sightline_mavlink::dialect::{
    COMMAND_ACK_DATA, COMMAND_LONG_DATA, DialectMessage, HEARTBEAT_DATA, MavAutopilot, MavCmd,
    MavComponent, MavMessage, MavModeFlag, MavResult, MavSeverity, MavState, MavType,
    STATUSTEXT_DATA,
};

/// The autopilot's component id (MAV_COMP_ID_AUTOPILOT1).
pub(super) const AUTOPILOT_COMPID: u8 = MavComponent::MAV_COMP_ID_AUTOPILOT1 as u8;

/// STATUSTEXT carries 50 bytes; longer texts are cut (the log keeps them whole).
fn text50(s: &str) -> CharArray<50> {
    let mut b = [0u8; 50];
    for (d, c) in b.iter_mut().zip(s.bytes()) {
        *d = c;
    }
    CharArray::new(b)
}

/// A STATUSTEXT for the ground station.
pub(super) fn status(severity: MavSeverity, text: &str) -> DialectMessage {
    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity,
        text: text50(text),
        id: 0,
        chunk_seq: 0,
    })
    .into()
}

/// Our heartbeat: an onboard controller, not an autopilot.
pub(super) fn heartbeat() -> DialectMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
    .into()
}

/// COMMAND_LONG `command` with params `p` for (`target_system`, `target_component`).
pub(super) fn command(
    target_system: u8,
    target_component: u8,
    command: MavCmd,
    p: [f32; 7],
) -> COMMAND_LONG_DATA {
    COMMAND_LONG_DATA {
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        command,
        target_system,
        target_component,
        confirmation: 0,
    }
}

/// COMMAND_ACK of `command` to whoever sent it.
pub(super) fn ack(command: MavCmd, result: MavResult, to: (u8, u8)) -> DialectMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command,
        result,
        progress: 0,
        result_param2: 0,
        target_system: to.0,
        target_component: to.1,
    })
    .into()
}

//! Liveness: whose heartbeat we follow (the autopilot's, the camera's), whether each is current,
//! and when our own is due.

use sightline_mavlink::dialect::{HEARTBEAT_DATA, MavAutopilot, MavModeFlag, MavType};

use super::SessionStats;
use super::messages::AUTOPILOT_COMPID;

/// What a heartbeat told us.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Heard {
    /// Not one we follow.
    Other,
    /// The camera's: `back` after a loss, at a component id that `moved` from the last one.
    Camera {
        /// Heard again after it was lost, at the same component id.
        back: bool,
        /// Its component id is new (or first heard).
        moved: bool,
    },
    /// The autopilot's; `came_up` when the link was down before it.
    Autopilot {
        /// The link was down before this heartbeat.
        came_up: bool,
    },
}

/// What the clock did to the link.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Liveness {
    /// No autopilot heard yet.
    Unheard,
    /// The autopilot's heartbeat just timed out.
    Lost,
    /// Still down.
    Down,
    /// Up; `camera_lost` when the camera's heartbeat just timed out.
    Up {
        /// The camera's heartbeat just timed out.
        camera_lost: bool,
    },
}

/// The link's state.
#[derive(Debug, Default)]
pub(super) struct Link {
    sysid: Option<u8>,
    last_heartbeat_us: Option<u64>,
    up: bool,
    armed: bool,
    camera_compid: Option<u8>,
    camera_last_us: Option<u64>,
    camera_up: bool,
    next_heartbeat_us: u64,
}

impl Link {
    /// The autopilot's system id, once heard.
    pub(super) fn sysid(&self) -> Option<u8> {
        self.sysid
    }

    /// Where commands and missions go: the autopilot's sysid, or 1 before it is heard.
    pub(super) fn target_system(&self) -> u8 {
        self.sysid.unwrap_or(1)
    }

    /// Whether the autopilot's heartbeat is current.
    pub(super) fn up(&self) -> bool {
        self.up
    }

    /// Whether the autopilot reported itself armed in its last heartbeat.
    pub(super) fn armed(&self) -> bool {
        self.armed
    }

    /// The camera's component id, once heard.
    pub(super) fn camera_compid(&self) -> Option<u8> {
        self.camera_compid
    }

    /// Whether a frame from `sys` comes from our vehicle.
    pub(super) fn is_vehicle(&self, sys: u8) -> bool {
        self.sysid == Some(sys)
    }

    /// A heartbeat from (`sys`, `comp`); `target_system` is the configured one (0 = any).
    pub(super) fn on_heartbeat(
        &mut self,
        sys: u8,
        comp: u8,
        hb: &HEARTBEAT_DATA,
        now_us: u64,
        target_system: u8,
        stats: &SessionStats,
    ) -> Heard {
        if hb.mavtype == MavType::MAV_TYPE_CAMERA && self.sysid == Some(sys) {
            self.camera_last_us = Some(now_us);
            let mut back = false;
            if !self.camera_up {
                self.camera_up = true;
                back = stats.camera_losses > 0 && self.camera_compid == Some(comp);
            }
            let moved = self.camera_compid != Some(comp);
            if moved {
                self.camera_compid = Some(comp);
            }
            return Heard::Camera { back, moved };
        }
        let is_autopilot = comp == AUTOPILOT_COMPID
            && hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID
            && (target_system == 0 || target_system == sys);
        if !is_autopilot || self.sysid.is_some_and(|s| s != sys) {
            return Heard::Other;
        }
        if self.sysid.is_none() {
            tracing::info!(sysid = sys, "autopilot heard");
            self.sysid = Some(sys);
        }
        self.armed = hb
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
        self.last_heartbeat_us = Some(now_us);
        let came_up = !self.up;
        self.up = true;
        Heard::Autopilot { came_up }
    }

    /// Whether our heartbeat is due at `now_us` (at `hz`); the schedule keeps its phase unless
    /// the clock jumped past a whole period.
    pub(super) fn heartbeat_due(&mut self, now_us: u64, hz: f64) -> bool {
        if now_us < self.next_heartbeat_us {
            return false;
        }
        let period = (1e6 / hz) as u64;
        self.next_heartbeat_us =
            if self.next_heartbeat_us == 0 || now_us > self.next_heartbeat_us + period {
                now_us + period
            } else {
                self.next_heartbeat_us + period
            };
        true
    }

    /// Times out the autopilot's and then (while the link is up) the camera's heartbeat.
    pub(super) fn on_tick(
        &mut self,
        now_us: u64,
        timeout_s: f64,
        stats: &mut SessionStats,
    ) -> Liveness {
        if self.sysid.is_none() {
            return Liveness::Unheard;
        }
        let timeout_us = (timeout_s * 1e6) as u64;
        if self.up
            && self
                .last_heartbeat_us
                .is_some_and(|t| now_us > t + timeout_us)
        {
            self.up = false;
            stats.link_losses += 1;
            tracing::warn!("autopilot heartbeat lost: uploads paused, map kept");
            return Liveness::Lost;
        }
        if !self.up {
            return Liveness::Down;
        }
        let camera_lost =
            self.camera_up && self.camera_last_us.is_some_and(|t| now_us > t + timeout_us);
        if camera_lost {
            self.camera_up = false;
            stats.camera_losses += 1;
            tracing::warn!("camera heartbeat lost: keyframes go on from odometry alone");
        }
        Liveness::Up { camera_lost }
    }
}

//! What we ask the vehicle to stream (SET_MESSAGE_INTERVAL: ODOMETRY, or LOCAL_POSITION_NED +
//! ATTITUDE where ODOMETRY is refused; LANDMARK_OBSERVATION from the camera) and the origin
//! (asked for, or set from the configuration when the vehicle has none).

use mavlink::MessageData;
use sightline_mavlink::adapter::{
    AdapterError, GeodeticOrigin, origin_from_gps_global_origin, set_gps_global_origin_message,
};
use sightline_mavlink::dialect::{
    ATTITUDE_DATA, DialectMessage, GPS_GLOBAL_ORIGIN_DATA, LANDMARK_OBSERVATION_DATA,
    LOCAL_POSITION_NED_DATA, MavCmd, ODOMETRY_DATA,
};

use super::super::config::DaemonConfig;
use super::commands::{Commands, Done, Purpose};
use super::link::Link;
use super::messages::{AUTOPILOT_COMPID, command};

/// ODOMETRY's id, for matching its stream request.
const ODOMETRY_ID: u32 = ODOMETRY_DATA::ID;
/// Re-send SET_GPS_GLOBAL_ORIGIN this often until GPS_GLOBAL_ORIGIN comes (µs).
const ORIGIN_RETRY_US: u64 = 2_000_000;

/// The streams' and the origin's state.
#[derive(Debug, Default)]
pub(super) struct Streams {
    /// ODOMETRY was refused: LOCAL_POSITION_NED + ATTITUDE instead.
    fallback: bool,
    odometry_seen: bool,
    origin: Option<GeodeticOrigin>,
    origin_requested: bool,
    origin_set_sent_us: Option<u64>,
}

impl Streams {
    /// Whether odometry comes as LOCAL_POSITION_NED + ATTITUDE.
    pub(super) fn fallback(&self) -> bool {
        self.fallback
    }

    /// The vehicle's origin, once it reported one.
    pub(super) fn origin(&self) -> Option<GeodeticOrigin> {
        self.origin
    }

    /// ODOMETRY arrived: it streams after all.
    pub(super) fn on_odometry(&mut self) {
        if self.fallback {
            tracing::info!("ODOMETRY arrives after all: leaving the fallback");
            self.fallback = false;
        }
        self.odometry_seen = true;
    }

    /// The autopilot came up: ask for the streams, and for the origin once.
    pub(super) fn on_link_up(&mut self, commands: &mut Commands, link: &Link, cfg: &DaemonConfig) {
        self.queue_all(commands, link, cfg);
        if self.origin.is_none() && !self.origin_requested {
            self.origin_requested = true;
            let c = command(
                link.target_system(),
                AUTOPILOT_COMPID,
                MavCmd::MAV_CMD_REQUEST_MESSAGE,
                [
                    GPS_GLOBAL_ORIGIN_DATA::ID as f32,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                ],
            );
            commands.queue(Purpose::RequestOrigin, c);
        }
    }

    /// Asks for the odometry streams (unless asked already) and the landmark stream (again).
    pub(super) fn queue_all(&self, commands: &mut Commands, link: &Link, cfg: &DaemonConfig) {
        let odometry: &[u32] = if self.fallback {
            &[LOCAL_POSITION_NED_DATA::ID, ATTITUDE_DATA::ID]
        } else {
            &[ODOMETRY_ID]
        };
        let interval_us = (1e6 / cfg.link.odometry_hz) as f32;
        for &id in odometry {
            let c = command(
                link.target_system(),
                AUTOPILOT_COMPID,
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                [id as f32, interval_us, 0.0, 0.0, 0.0, 0.0, 0.0],
            );
            commands.queue(Purpose::Stream(id), c);
        }
        self.queue_landmarks(commands, link, cfg);
    }

    /// Asks for LANDMARK_OBSERVATION, from the camera once heard (the autopilot before), in
    /// place of any earlier request.
    pub(super) fn queue_landmarks(&self, commands: &mut Commands, link: &Link, cfg: &DaemonConfig) {
        let interval_us = if cfg.link.landmark_hz > 0.0 {
            (1e6 / cfg.link.landmark_hz) as f32
        } else {
            0.0
        };
        let c = command(
            link.target_system(),
            link.camera_compid().unwrap_or(AUTOPILOT_COMPID),
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [
                LANDMARK_OBSERVATION_DATA::ID as f32,
                interval_us,
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
        );
        commands.replace(Purpose::Stream(LANDMARK_OBSERVATION_DATA::ID), c);
    }

    /// A stream request or the origin request ended.
    pub(super) fn on_done(
        &mut self,
        done: Done,
        now_us: u64,
        commands: &mut Commands,
        link: &Link,
        cfg: &DaemonConfig,
        send: &mut Vec<DialectMessage>,
    ) {
        let Done {
            purpose,
            ok,
            result,
        } = done;
        match purpose {
            // Only a refusal means the vehicle will not stream it; a lost ACK does not.
            Purpose::Stream(ODOMETRY_ID) if !ok && result.is_some() && !self.odometry_seen => {
                tracing::warn!(
                    ?result,
                    "ODOMETRY refused: falling back to LOCAL_POSITION_NED + ATTITUDE"
                );
                self.fallback = true;
                self.queue_all(commands, link, cfg);
            }
            Purpose::Stream(id) if !ok => tracing::warn!(id, ?result, "stream request refused"),
            Purpose::RequestOrigin if !ok => self.send_origin(now_us, link, cfg, send),
            // Accepted: the answer should follow; set it if it does not.
            Purpose::RequestOrigin => self.origin_set_sent_us = Some(now_us),
            _ => {}
        }
    }

    /// GPS_GLOBAL_ORIGIN from the vehicle.
    pub(super) fn on_origin(&mut self, g: &GPS_GLOBAL_ORIGIN_DATA) -> Result<(), AdapterError> {
        let o = origin_from_gps_global_origin(g)?;
        if self.origin != Some(o) {
            tracing::info!(
                lat = o.lat_deg,
                lon = o.lon_deg,
                alt = o.alt_amsl_m,
                "vehicle origin"
            );
        }
        self.origin = Some(o);
        Ok(())
    }

    /// Sets the origin again if the vehicle did not report one in time.
    pub(super) fn on_tick(
        &mut self,
        now_us: u64,
        link: &Link,
        cfg: &DaemonConfig,
        send: &mut Vec<DialectMessage>,
    ) {
        if self.origin.is_none()
            && let Some(t) = self.origin_set_sent_us
            && now_us >= t + ORIGIN_RETRY_US
        {
            self.send_origin(now_us, link, cfg, send);
        }
    }

    fn send_origin(
        &mut self,
        now_us: u64,
        link: &Link,
        cfg: &DaemonConfig,
        send: &mut Vec<DialectMessage>,
    ) {
        if !cfg.origin.set_if_missing {
            return;
        }
        let o = &cfg.origin;
        match GeodeticOrigin::new(o.lat_deg, o.lon_deg, o.alt_m) {
            Ok(origin) => {
                tracing::info!("vehicle has no origin: sending SET_GPS_GLOBAL_ORIGIN");
                send.push(set_gps_global_origin_message(
                    &origin,
                    link.target_system(),
                    now_us,
                ));
                self.origin_set_sent_us = Some(now_us);
            }
            Err(e) => tracing::error!(error = %e, "configured origin invalid"),
        }
    }
}

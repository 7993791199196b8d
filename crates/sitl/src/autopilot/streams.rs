//! The telemetry scheduler, per channel as ArduPilot's SRx_ stream rates are: every channel the
//! vehicle has heard from gets its own copy of the default rates, and SET_MESSAGE_INTERVAL or
//! REQUEST_DATA_STREAM received on a channel change that channel only. Before any channel is
//! known (the in-process demo before its first frame), the default rates go to every peer.
//!
//! Requested rates are clamped: no message faster than [`MAX_RATE_HZ`], no channel above
//! [`MAX_CHANNEL_RATE_HZ`] messages per second in total, no interval longer than `i32::MAX` µs
//! (what MESSAGE_INTERVAL can report), so no request can flood a link or overflow the clock.

use std::collections::BTreeMap;

use mavlink::MessageData;
use mavlink::dialects::ardupilotmega as apm;

use super::Dest;
use crate::vehicle::Refusal;
use sightline_mavlink::dialect::LANDMARK_OBSERVATION_ID;

/// Message ids the autopilot streams, with default rates (Hz); 0 = event-driven only.
pub const STREAMS: [(u32, f64); 14] = [
    (apm::HEARTBEAT_DATA::ID, 1.0),
    (apm::SYS_STATUS_DATA::ID, 1.0),
    (apm::SYSTEM_TIME_DATA::ID, 1.0),
    (apm::GPS_RAW_INT_DATA::ID, 1.0),
    (apm::ATTITUDE_DATA::ID, 10.0),
    (apm::LOCAL_POSITION_NED_DATA::ID, 5.0),
    (apm::GLOBAL_POSITION_INT_DATA::ID, 5.0),
    (apm::MISSION_CURRENT_DATA::ID, 1.0),
    (apm::VFR_HUD_DATA::ID, 4.0),
    // Ground truth at the odometry rate (the truth file is written from it).
    (apm::SIM_STATE_DATA::ID, 30.0),
    (apm::HOME_POSITION_DATA::ID, 0.2),
    (apm::EXTENDED_SYS_STATE_DATA::ID, 1.0),
    (apm::ODOMETRY_DATA::ID, 30.0),
    // One per detection, from the camera component; its interval switches it on or off.
    (LANDMARK_OBSERVATION_ID, 0.0),
];

/// No message is streamed faster than this (ArduPilot caps stream rates at 50 Hz).
pub const MAX_RATE_HZ: f64 = 50.0;
/// No channel gets more periodic messages per second than this in total.
pub const MAX_CHANNEL_RATE_HZ: f64 = 250.0;
/// The longest interval accepted (µs): what MESSAGE_INTERVAL's i32 field can carry.
pub const MAX_INTERVAL_US: u64 = i32::MAX as u64;

/// One periodic message.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Stream {
    /// Interval (µs).
    pub interval_us: u64,
    /// Next due time (µs).
    pub next_us: u64,
}

/// The rates of one channel.
#[derive(Clone, Debug, PartialEq)]
pub struct StreamSet {
    streams: BTreeMap<u32, Stream>,
    landmarks: bool,
}

impl StreamSet {
    /// The default rates, first due at `now_us`.
    pub fn defaults(now_us: u64) -> Self {
        let streams = STREAMS
            .iter()
            .filter(|(_, hz)| *hz > 0.0)
            .map(|(id, hz)| {
                (
                    *id,
                    Stream {
                        interval_us: (1e6 / hz).round() as u64,
                        next_us: now_us,
                    },
                )
            })
            .collect();
        Self {
            streams,
            landmarks: true,
        }
    }

    /// The stream of message `id`, if it is streamed.
    pub fn get(&self, id: u32) -> Option<&Stream> {
        self.streams.get(&id)
    }

    /// Whether landmark detections are sent.
    pub fn landmarks(&self) -> bool {
        self.landmarks
    }

    fn total_hz_without(&self, id: u32) -> f64 {
        self.streams
            .iter()
            .filter(|(i, _)| **i != id)
            .map(|(_, s)| 1e6 / s.interval_us as f64)
            .sum()
    }

    /// Sets message `id`'s interval as SET_MESSAGE_INTERVAL does (−1 stop, 0 default, else µs),
    /// clamped; returns the interval now in effect (µs, 0 = stopped).
    pub fn set_interval(&mut self, id: u32, interval_us: f64, now_us: u64) -> Result<u64, Refusal> {
        if id == LANDMARK_OBSERVATION_ID {
            self.landmarks = interval_us >= 0.0;
            return Ok(0);
        }
        let Some(&(_, default_hz)) = STREAMS.iter().find(|(i, _)| *i == id) else {
            return Err(Refusal::Failed(format!("message {id} cannot be streamed")));
        };
        if !interval_us.is_finite() {
            return Err(Refusal::Failed(format!("interval {interval_us} µs")));
        }
        if interval_us < 0.0 {
            self.streams.remove(&id);
            return Ok(0);
        }
        let requested = if interval_us == 0.0 {
            if default_hz <= 0.0 {
                self.streams.remove(&id);
                return Ok(0);
            }
            1e6 / default_hz
        } else {
            interval_us
        };
        let room_hz = MAX_CHANNEL_RATE_HZ - self.total_hz_without(id);
        if room_hz < 0.1 {
            return Err(Refusal::Denied(format!(
                "this link already gets {MAX_CHANNEL_RATE_HZ} messages/s"
            )));
        }
        let min_us = 1e6 / MAX_RATE_HZ.min(room_hz);
        let us = requested.clamp(min_us, MAX_INTERVAL_US as f64).round() as u64;
        self.streams.insert(
            id,
            Stream {
                interval_us: us,
                next_us: now_us.saturating_add(us),
            },
        );
        Ok(us)
    }

    /// MESSAGE_INTERVAL's value for `id`: µs, −1 when not sent, 0 when not a message we send
    /// periodically (LANDMARK_OBSERVATION: 0 when on, as it is sent per detection).
    pub fn interval_field(&self, id: u32) -> i32 {
        if id == LANDMARK_OBSERVATION_ID {
            return if self.landmarks { 0 } else { -1 };
        }
        match self.streams.get(&id) {
            Some(s) => s.interval_us.min(MAX_INTERVAL_US) as i32,
            None if STREAMS.iter().any(|(i, _)| *i == id) => -1,
            None => 0,
        }
    }

    /// Applies REQUEST_DATA_STREAM: ArduPilot's stream groups, `hz` 0 or `start` false stops.
    pub fn request_data_stream(&mut self, stream_id: u8, hz: u16, start: bool, now_us: u64) {
        for id in data_stream_members(stream_id) {
            let interval = if start && hz > 0 {
                1e6 / f64::from(hz)
            } else {
                -1.0
            };
            let _ = self.set_interval(*id, interval, now_us);
        }
    }

    fn next_due_us(&self) -> u64 {
        self.streams
            .values()
            .map(|s| s.next_us)
            .min()
            .unwrap_or(u64::MAX)
    }

    fn take_due(&mut self, now_us: u64, out: &mut Vec<u32>) {
        for (id, s) in self.streams.iter_mut() {
            if s.next_us <= now_us {
                s.next_us = s.next_us.saturating_add(s.interval_us).max(now_us + 1);
                out.push(*id);
            }
        }
    }
}

/// ArduPilot's grouping of messages into MAV_DATA_STREAMs (`GCS_MAVLink` stream tables), for
/// the messages this vehicle sends.
pub fn data_stream_members(stream_id: u8) -> &'static [u32] {
    use apm::MavDataStream as S;
    const EXTENDED_STATUS: &[u32] = &[
        apm::SYS_STATUS_DATA::ID,
        apm::GPS_RAW_INT_DATA::ID,
        apm::MISSION_CURRENT_DATA::ID,
    ];
    const POSITION: &[u32] = &[
        apm::GLOBAL_POSITION_INT_DATA::ID,
        apm::LOCAL_POSITION_NED_DATA::ID,
    ];
    const EXTRA1: &[u32] = &[apm::ATTITUDE_DATA::ID, apm::SIM_STATE_DATA::ID];
    const EXTRA2: &[u32] = &[apm::VFR_HUD_DATA::ID];
    const EXTRA3: &[u32] = &[apm::SYSTEM_TIME_DATA::ID, apm::EXTENDED_SYS_STATE_DATA::ID];
    const ALL: &[u32] = &[
        apm::SYS_STATUS_DATA::ID,
        apm::GPS_RAW_INT_DATA::ID,
        apm::MISSION_CURRENT_DATA::ID,
        apm::GLOBAL_POSITION_INT_DATA::ID,
        apm::LOCAL_POSITION_NED_DATA::ID,
        apm::ATTITUDE_DATA::ID,
        apm::SIM_STATE_DATA::ID,
        apm::VFR_HUD_DATA::ID,
        apm::SYSTEM_TIME_DATA::ID,
        apm::EXTENDED_SYS_STATE_DATA::ID,
    ];
    match num_traits::FromPrimitive::from_u8(stream_id) {
        Some(S::MAV_DATA_STREAM_ALL) => ALL,
        Some(S::MAV_DATA_STREAM_EXTENDED_STATUS) => EXTENDED_STATUS,
        Some(S::MAV_DATA_STREAM_POSITION) => POSITION,
        Some(S::MAV_DATA_STREAM_EXTRA1) => EXTRA1,
        Some(S::MAV_DATA_STREAM_EXTRA2) => EXTRA2,
        Some(S::MAV_DATA_STREAM_EXTRA3) => EXTRA3,
        _ => &[],
    }
}

/// The rates of every channel.
#[derive(Clone, Debug, PartialEq)]
pub struct Scheduler {
    /// Used while no channel is known (sent to `Dest::All`).
    default: StreamSet,
    /// Per channel (the wiring's peer index): its rates and whether it is still listening.
    channels: BTreeMap<usize, (StreamSet, bool)>,
}

impl Scheduler {
    /// Default rates, first due at 0.
    pub fn new() -> Self {
        Self {
            default: StreamSet::defaults(0),
            channels: BTreeMap::new(),
        }
    }

    /// Starts streaming to `channel` with the default rates (no-op when known; reactivates it).
    pub fn open(&mut self, channel: usize, now_us: u64) {
        self.channels
            .entry(channel)
            .or_insert_with(|| (StreamSet::defaults(now_us), true))
            .1 = true;
    }

    /// Stops (false) or resumes (true) telemetry to `channel`, keeping its rates.
    pub fn set_active(&mut self, channel: usize, active: bool) {
        if let Some(c) = self.channels.get_mut(&channel) {
            c.1 = active;
        }
    }

    /// Forgets `channel` entirely.
    pub fn forget(&mut self, channel: usize) {
        self.channels.remove(&channel);
    }

    /// Channels known.
    pub fn channels(&self) -> impl Iterator<Item = usize> + '_ {
        self.channels.keys().copied()
    }

    /// The rates that apply to `dest` (the default set for `All` or an unknown peer).
    pub fn set_for(&self, dest: Dest) -> &StreamSet {
        match dest {
            Dest::Peer(i) => self.channels.get(&i).map_or(&self.default, |c| &c.0),
            Dest::All => &self.default,
        }
    }

    /// The rates of `dest`, for changing (a peer is opened first).
    pub fn set_for_mut(&mut self, dest: Dest, now_us: u64) -> &mut StreamSet {
        match dest {
            Dest::Peer(i) => {
                self.open(i, now_us);
                &mut self.channels.get_mut(&i).expect("just opened").0
            }
            Dest::All => &mut self.default,
        }
    }

    /// The earliest due time over the active channels.
    pub fn next_due_us(&self) -> u64 {
        if self.channels.is_empty() {
            return self.default.next_due_us();
        }
        self.channels
            .values()
            .filter(|c| c.1)
            .map(|c| c.0.next_due_us())
            .min()
            .unwrap_or(u64::MAX)
    }

    /// Messages due at `now_us`, per destination, in channel order.
    pub fn take_due(&mut self, now_us: u64) -> Vec<(Dest, Vec<u32>)> {
        let mut out = Vec::new();
        if self.channels.is_empty() {
            let mut ids = Vec::new();
            self.default.take_due(now_us, &mut ids);
            if !ids.is_empty() {
                out.push((Dest::All, ids));
            }
            return out;
        }
        for (ch, (set, active)) in self.channels.iter_mut() {
            if !*active {
                continue;
            }
            let mut ids = Vec::new();
            set.take_due(now_us, &mut ids);
            if !ids.is_empty() {
                out.push((Dest::Peer(*ch), ids));
            }
        }
        out
    }

    /// Where landmark detections go: every active channel that wants them.
    pub fn landmark_dests(&self) -> Vec<Dest> {
        if self.channels.is_empty() {
            return if self.default.landmarks {
                vec![Dest::All]
            } else {
                Vec::new()
            };
        }
        self.channels
            .iter()
            .filter(|(_, (s, active))| *active && s.landmarks)
            .map(|(ch, _)| Dest::Peer(*ch))
            .collect()
    }
}

impl Default for Scheduler {
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HB: u32 = apm::HEARTBEAT_DATA::ID;
    const ODO: u32 = apm::ODOMETRY_DATA::ID;

    #[test]
    fn a_tiny_interval_is_clamped_to_the_rate_cap() {
        let mut s = StreamSet::defaults(0);
        assert_eq!(s.set_interval(HB, 0.5, 0).unwrap(), 20_000);
        assert_eq!(s.interval_field(HB), 20_000);
    }

    #[test]
    fn a_huge_interval_does_not_overflow_the_clock() {
        let mut s = StreamSet::defaults(0);
        for v in [1e30, f64::from(f32::MAX), 5e9] {
            let us = s.set_interval(HB, v, u64::MAX - 10).unwrap();
            assert_eq!(us, MAX_INTERVAL_US);
            assert_eq!(s.get(HB).unwrap().next_us, u64::MAX);
        }
        let mut due = Vec::new();
        s.take_due(u64::MAX - 1, &mut due);
        assert!(!due.contains(&HB));
        assert!(s.set_interval(HB, f64::NAN, 0).is_err());
        assert!(s.set_interval(HB, f64::INFINITY, 0).is_err());
    }

    #[test]
    fn the_total_per_channel_is_capped() {
        let mut s = StreamSet::defaults(0);
        for (id, _) in STREAMS.iter().filter(|(_, hz)| *hz > 0.0) {
            let _ = s.set_interval(*id, 1.0, 0);
        }
        let total: f64 = STREAMS
            .iter()
            .filter_map(|(id, _)| s.get(*id))
            .map(|st| 1e6 / st.interval_us as f64)
            .sum();
        assert!(total <= MAX_CHANNEL_RATE_HZ + 1e-6, "{total}");
        assert!(total > MAX_CHANNEL_RATE_HZ * 0.9, "{total}");
    }

    #[test]
    fn rates_are_per_channel() {
        let mut sch = Scheduler::new();
        sch.open(0, 0);
        sch.open(1, 0);
        sch.set_for_mut(Dest::Peer(1), 0)
            .set_interval(ODO, -1.0, 0)
            .unwrap();
        let due = sch.take_due(0);
        assert_eq!(due.len(), 2);
        assert!(due[0].1.contains(&ODO));
        assert!(!due[1].1.contains(&ODO));
        assert_eq!(sch.set_for(Dest::Peer(1)).interval_field(ODO), -1);
        assert_eq!(sch.set_for(Dest::Peer(0)).interval_field(ODO), 33_333);
        sch.set_active(0, false);
        assert!(
            sch.take_due(1_000_000)
                .iter()
                .all(|(d, _)| *d == Dest::Peer(1))
        );
    }

    #[test]
    fn request_data_stream_sets_a_group() {
        let mut s = StreamSet::defaults(0);
        s.request_data_stream(
            apm::MavDataStream::MAV_DATA_STREAM_POSITION as u8,
            2,
            true,
            0,
        );
        assert_eq!(s.interval_field(apm::GLOBAL_POSITION_INT_DATA::ID), 500_000);
        assert_eq!(s.interval_field(ODO), 33_333, "not in any group");
        s.request_data_stream(apm::MavDataStream::MAV_DATA_STREAM_ALL as u8, 0, false, 0);
        assert_eq!(s.interval_field(apm::ATTITUDE_DATA::ID), -1);
        assert_eq!(s.interval_field(HB), 1_000_000, "heartbeats never stop");
    }
}

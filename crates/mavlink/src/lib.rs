//! The MAVLink adapter: our dialect, typed events/commands in SI units, protocol state machines.
//!
//! MAVLink types stop here: the core sees SI units in ENU/FLU only.
//!
//! # The dialect
//! `crates/mavlink/definitions/sightline.xml` includes `ardupilotmega.xml` (copied beside it from the mavlink 0.21.0
//! crate) and adds `LANDMARK_OBSERVATION`, **message id 43210**. That id lies in 43000–49999,
//! which no dialect in `all.xml` claims and which is not an announced allocation window (common
//! 300–10000 and its real ids up to 12920, uAvionix 10001–10999, ardupilotmega 11000–11999, test
//! 17000–17158, icarous 42000–42999, cubepilot 50000–50099, ras_a 51000–51999, csAirLink
//! 52000–52099, reserved 52100–52499, marsh, stemstudios, the next blocks 52610–52619 and
//! 54000–60000, reserved 53000–53999, storm32 60000–60049, AVSSUAS 60050–60099), and it fits in
//! 16 bits. It is MAVLink 2 only (ids above 255 cannot be sent in MAVLink 1 frames).
//!
//! Frame convention on the wire: the camera frame is FRD-style as usual in MAVLink (x along the
//! optical axis, y right, z down; azimuth = atan2(y, x) positive right, elevation positive up).
//! The adapter converts to the core's FLU camera frame (y left, z up; azimuth positive left).
//!
//! # Build cost, and why the dialect is split
//! The standard messages are the mavlink crate's precompiled `dialect-ardupilotmega`; `build.rs`
//! runs mavlink-bindgen only on the definitions `sightline.xml` adds (the includes stripped), so
//! sightline itself compiles ~10 kB of generated code instead of the 2.1 MB that ardupilotmega
//! generates. [`dialect::DialectMessage`] joins the two generated enums and dispatches on the
//! message id, so framing and transports see one dialect.
//!
//! Measured on this 2-core machine shared by ~8 builds (load ~16), dev profile (our crate at
//! opt-level 1), in scratch crates holding only the generated code plus one small file, timed
//! with `/usr/bin/time` (CPU seconds are the comparable figure; wall time depends on the load):
//!
//! | variant | rebuild of the crate's generated code | touching another file of the crate |
//! |---|---|---|
//! | whole dialect generated into the crate (2.1 MB) | 252 s wall, 49.5 s CPU | 29–32 s wall, 7.1–7.6 s CPU |
//! | split: prebuilt ardupilotmega + 10 kB generated | 1.6 s wall, 0.26 s CPU | 0.6 s wall, 0.11 s CPU |
//!
//! The split pays the mavlink crate's ardupilotmega module once per clean target (≈45 s wall
//! measured when it was added here); the whole-dialect variant would add ~7 s of CPU to every
//! incremental build of sightline, for every helper, so the split is used.
//!
//! # Layers (bytes → frames → messages → typed values)
//! - [`frame`]: [`frame::FrameDecoder`] (no I/O; any chunking; garbage, bad CRCs, truncation and
//!   unknown ids skipped with a counted [`frame::SkipReason`]) and [`frame::FrameEncoder`]
//!   (sequence numbers, sysid/compid). [`frame::Frame::raw_command`] reads a COMMAND_LONG/INT's
//!   command id even when the payload does not decode, so unknown commands can be NACKed.
//! - [`endpoint`]: the one grammar of `--connect`, `--out`, `--gcs` (`udpin:`, `udpout:`,
//!   `tcpin:`, `tcp:`, `serial:DEVICE:BAUD`), [`endpoint::Endpoint`].
//! - [`transport`]: [`transport::UdpLink`] (one socket, a peer table, `udpin:`/`udpout:`,
//!   per-peer sequence numbers, non-blocking sends) and [`transport::memory_pair`].
//! - [`mission`]: the mission protocol as pure state machines, [`mission::MissionServer`]
//!   (vehicle), [`mission::MissionUploader`] and [`mission::MissionDownloader`]
//!   (ground/companion), all timing out and retrying through one [`mission::Transfer`].
//! - [`ned_enu`]: every NED↔ENU and FRD↔FLU conversion, used by the adapter and the SITL.
//! - [`adapter`]: [`adapter::OdometrySample`], [`adapter::Detection`], [`adapter::Waypoint`] and
//!   [`adapter::GeodeticOrigin`] in SI units and ENU/FLU, converted from/to MAVLink.
//!
//! # For the SITL
//! ```text
//! let mut link = UdpLink::open("udpout:127.0.0.1:14550".parse()?, 1, 1).await?;
//! loop { select! {
//!     inc = link.recv() => for frame in inc?.frames() {          // inc.peer: who sent it
//!         let sender = Sender::new(frame.header.sysid, frame.header.compid);
//!         match &frame.message { Ok(msg) => for reply in server.on_message(sender, msg, now_s) {
//!             link.send_to(inc.peer, &reply)?; }, Err(_) => /* frame.raw_command() → NACK */ }
//!     },
//!     _ = tick.tick() => { for m in server.on_tick(now_s) { link.broadcast(&m)?; }
//!         link.broadcast(&odometry_to_mavlink(&sample)?)?;
//!         link.broadcast(&detection_to_mavlink(&detection)?)?; }
//! }}
//! ```
//! Standard messages are `dialect::MavMessage::X(dialect::X_DATA { .. })`, converted with
//! `.into()` into [`dialect::DialectMessage`]; ours is [`dialect::LANDMARK_OBSERVATION_DATA`].
pub mod adapter;
pub mod dialect;
pub mod endpoint;
pub mod frame;
pub mod mission;
pub mod ned_enu;
pub mod transport;

/// Every error of the MAVLink layer, for callers that handle them alike (the daemon's link task,
/// the SITL's wiring); each layer's own error stays the source.
#[derive(Debug, thiserror::Error)]
pub enum MavError {
    /// Framing.
    #[error(transparent)]
    Frame(#[from] frame::FrameError),
    /// An endpoint text.
    #[error(transparent)]
    Endpoint(#[from] endpoint::EndpointError),
    /// A link.
    #[error(transparent)]
    Transport(#[from] transport::TransportError),
    /// A mission state machine.
    #[error(transparent)]
    Mission(#[from] mission::MissionError),
    /// A conversion between MAVLink and the core's types.
    #[error(transparent)]
    Adapter(#[from] adapter::AdapterError),
}

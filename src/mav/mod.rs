//! The MAVLink adapter: our dialect, typed events/commands in SI units, protocol state machines.
//!
//! MAVLink types stop here: the core sees SI units in ENU/FLU only.
//!
//! # The dialect
//! `mavlink/sightline.xml` includes `ardupilotmega.xml` (copied beside it from the mavlink 0.21.0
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
//! sightline itself compiles ~10 kB of generated code. [`dialect::DialectMessage`] joins the two
//! generated enums and dispatches on the message id, so framing and transports see one dialect.
//! Measured figures are in the report of the `mav` helper and repeated in [`dialect`].
pub mod dialect;
pub mod frame;
pub mod mission;
pub mod transport;

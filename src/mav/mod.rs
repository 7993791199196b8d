//! The MAVLink adapter: our dialect, typed events/commands in SI units, protocol state machines.

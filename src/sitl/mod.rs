//! The SITL emulator (DESIGN §6): simulated world, vehicle and sensors, and its MAVLink wiring.

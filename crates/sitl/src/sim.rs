//! The whole simulation on a virtual clock: world, vehicle, camera. Pure and seeded.

use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::SitlError;
use super::camera::Detection;
use super::front_end::FrontEnd;
use super::vehicle::{Vehicle, VehicleEvent, VehicleParams};
use super::world::World;

/// Physics step (µs): 400 Hz.
pub const PHYSICS_DT_US: u64 = 2_500;

/// Independent random streams per subsystem, so one's draws never shift another's.
const STREAM_DRIFT: u64 = 1;
const STREAM_CAMERA: u64 = 2;

/// Ground truth at one instant.
#[derive(Clone, Debug, PartialEq)]
pub struct TruthSample {
    /// Virtual time (µs).
    pub time_us: u64,
    /// Position, world ENU (m).
    pub p_world: Vector3<f64>,
    /// Velocity, world ENU (m/s).
    pub v_world: Vector3<f64>,
    /// Yaw, ENU (rad).
    pub yaw_rad: f64,
    /// Roll (rad, FLU: positive = left wing up... right wing down) and pitch (rad, positive nose up)
    /// from the commanded acceleration.
    pub roll_rad: f64,
    /// See `roll_rad`.
    pub pitch_rad: f64,
}

/// The navigation estimate (what ODOMETRY reports), nav frame ENU.
#[derive(Clone, Debug, PartialEq)]
pub struct NavSample {
    /// Virtual time (µs).
    pub time_us: u64,
    /// Position, navigation frame ENU (m).
    pub p_nav: Vector3<f64>,
    /// Velocity, navigation frame ENU (m/s).
    pub v_nav: Vector3<f64>,
    /// Yaw (rad, ENU).
    pub yaw_rad: f64,
    /// Roll (rad, about the forward axis, positive right side down as in FRD).
    pub roll_rad: f64,
    /// Pitch (rad, positive nose up).
    pub pitch_rad: f64,
    /// Yaw rate (rad/s, counter-clockwise positive).
    pub yaw_rate_rad_s: f64,
    /// Position variance per horizontal axis (m²), vertical (m²), yaw (rad²).
    pub var_xy_m2: f64,
    /// See `var_xy_m2`.
    pub var_z_m2: f64,
    /// See `var_xy_m2`.
    pub var_yaw_rad2: f64,
}

/// Something the simulation produced while advancing.
#[derive(Clone, Debug, PartialEq)]
pub enum SimEvent {
    /// A camera detection.
    Detection(Detection),
    /// A vehicle event.
    Vehicle(VehicleEvent),
}

/// The simulation.
#[derive(Debug)]
pub struct Simulation {
    /// The world.
    pub world: World,
    /// The vehicle.
    pub vehicle: Vehicle,
    camera: FrontEnd,
    time_us: u64,
    next_frame_us: u64,
}

/// Attitude (roll, pitch) that produces horizontal acceleration `a` at heading `yaw` (ENU, FLU
/// body): pitch nose-down to accelerate forward, roll right-down (FRD roll positive) to go right.
fn tilt_for(a: &Vector3<f64>, yaw: f64) -> (f64, f64) {
    let (s, c) = yaw.sin_cos();
    let fwd = c * a.x + s * a.y;
    let left = -s * a.x + c * a.y;
    let g = 9.80665;
    let pitch = -(fwd / g).atan();
    let roll = -(left / g).atan();
    (roll, pitch)
}

impl Simulation {
    /// A simulation of `world` with random streams derived from `seed`; an error when its
    /// camera front end cannot be built (a texture file, the matcher's parameters, a build
    /// without `vision` asked for SIFT).
    pub fn new(world: World, params: VehicleParams, seed: u64) -> Result<Self, SitlError> {
        let mut drift_rng = ChaCha8Rng::seed_from_u64(seed);
        drift_rng.set_stream(STREAM_DRIFT);
        let mut cam_rng = ChaCha8Rng::seed_from_u64(seed);
        cam_rng.set_stream(STREAM_CAMERA);
        let vehicle = Vehicle::new(
            params,
            world.drift,
            drift_rng,
            world.start_world,
            world.start_yaw_rad,
            world.ground_z_m,
            world.airborne,
        );
        let camera = FrontEnd::new(&world, cam_rng, seed)?;
        Ok(Simulation {
            world,
            vehicle,
            camera,
            time_us: 0,
            next_frame_us: 0,
        })
    }

    /// Virtual time (µs).
    pub fn time_us(&self) -> u64 {
        self.time_us
    }

    /// The camera front end (for its identity bookkeeping).
    pub fn camera(&self) -> &FrontEnd {
        &self.camera
    }

    /// The camera front end, mutably (to save its frames).
    pub fn camera_mut(&mut self) -> &mut FrontEnd {
        &mut self.camera
    }

    /// Advances the clock to `t_us` (in physics steps; never backwards), returning what happened.
    pub fn advance_to(&mut self, t_us: u64) -> Vec<SimEvent> {
        let mut out = Vec::new();
        let frame_us = (1e6 / self.world.camera.rate_hz).round().max(1.0) as u64;
        while self.time_us + PHYSICS_DT_US <= t_us {
            self.time_us += PHYSICS_DT_US;
            self.vehicle.step(PHYSICS_DT_US as f64 * 1e-6, self.time_us);
            out.extend(
                self.vehicle
                    .take_events()
                    .into_iter()
                    .map(SimEvent::Vehicle),
            );
            if self.time_us >= self.next_frame_us {
                self.next_frame_us += frame_us;
                if self.next_frame_us <= self.time_us {
                    self.next_frame_us = self.time_us + frame_us;
                }
                if !self.vehicle.landed() {
                    let st = &self.vehicle.state;
                    let dets = self.camera.observe(
                        self.time_us,
                        &st.p_true,
                        st.yaw_true,
                        &self.world.landmarks,
                    );
                    out.extend(dets.into_iter().map(SimEvent::Detection));
                }
            }
        }
        // Events caused by commands between steps (mode changes, texts).
        out.extend(
            self.vehicle
                .take_events()
                .into_iter()
                .map(SimEvent::Vehicle),
        );
        out
    }

    /// Ground truth now.
    pub fn truth(&self) -> TruthSample {
        let st = &self.vehicle.state;
        let (roll, pitch) = tilt_for(&st.accel_nav, st.yaw_nav);
        TruthSample {
            time_us: self.time_us,
            p_world: st.p_true,
            v_world: st.v_true,
            yaw_rad: st.yaw_true,
            roll_rad: roll,
            pitch_rad: pitch,
        }
    }

    /// The navigation estimate now.
    pub fn nav(&self) -> NavSample {
        let st = &self.vehicle.state;
        let (roll, pitch) = tilt_for(&st.accel_nav, st.yaw_nav);
        NavSample {
            time_us: self.time_us,
            p_nav: st.p_nav,
            v_nav: st.v_nav,
            yaw_rad: st.yaw_nav,
            roll_rad: roll,
            pitch_rad: pitch,
            yaw_rate_rad_s: st.yaw_rate,
            var_xy_m2: st.var_xy,
            var_z_m2: st.var_z,
            var_yaw_rad2: st.var_yaw,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vehicle::{FlightMode, NavCommand};
    use nalgebra::Vector2;
    use std::path::Path;

    fn thesis_world(name: &str) -> World {
        World::load(
            &Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../../sitl/worlds")
                .join(name),
        )
        .unwrap()
    }

    /// Flies the SLAM leg of the thesis world east along y = −20 and records everything.
    fn fly(seed: u64, name: &str) -> (Vec<TruthSample>, Vec<NavSample>, Vec<Detection>) {
        let world = thesis_world(name);
        let mut sim = Simulation::new(world, VehicleParams::default(), seed).unwrap();
        let wp = |x: f64, y: f64| NavCommand::Waypoint {
            xy_nav: Some(Vector2::new(x, y)),
            z_nav: 10.0,
            hold_s: 0.0,
            accept_m: 0.0,
        };
        sim.vehicle.set_mission(
            vec![
                NavCommand::Home,
                NavCommand::Takeoff { z_nav: 10.0 },
                wp(100.0, -20.0),
                NavCommand::Land { xy_nav: None },
            ],
            0,
        );
        sim.vehicle.set_mode(FlightMode::Guided, 0).unwrap();
        sim.vehicle.arm().unwrap();
        sim.vehicle.start_mission(1, 0).unwrap();
        let (mut truth, mut nav, mut det) = (Vec::new(), Vec::new(), Vec::new());
        let mut t = 0;
        while sim.vehicle.armed() && t < 200_000_000 {
            t += 33_333;
            for e in sim.advance_to(t) {
                if let SimEvent::Detection(d) = e {
                    det.push(d);
                }
            }
            truth.push(sim.truth());
            nav.push(sim.nav());
        }
        assert!(!sim.vehicle.armed(), "mission did not finish");
        (truth, nav, det)
    }

    #[test]
    fn same_seed_bit_identical_streams() {
        let a = fly(11, "one-landmark.toml");
        let b = fly(11, "one-landmark.toml");
        // PartialEq on f64 fields: bit-identical up to signed zeros; compare bits to be exact.
        let bits = |s: &[TruthSample]| {
            s.iter()
                .flat_map(|x| x.p_world.iter().map(|v| v.to_bits()).collect::<Vec<_>>())
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(&a.0), bits(&b.0));
        assert_eq!(a, b);
        let c = fly(12, "one-landmark.toml");
        assert_ne!(a.0, c.0);
        assert!(!a.2.is_empty(), "the landmark is seen on the SLAM leg");
        // One track: the leg never turns away far enough to lose the identity.
        assert!(a.2.iter().all(|d| d.track_id == a.2[0].track_id));
    }

    #[test]
    fn multi_landmark_leg_sees_every_landmark() {
        let (truth, nav, det) = fly(3, "multi-landmark.toml");
        let mut seen: Vec<u32> = det.iter().map(|d| d.truth_id).collect();
        seen.sort_unstable();
        seen.dedup();
        assert_eq!(seen.len(), 4);
        // Drift: the estimate and the truth disagree at the end, by a plausible amount.
        let e = (truth.last().unwrap().p_world - nav.last().unwrap().p_nav).norm();
        assert!(e > 0.01 && e < 10.0, "{e}");
    }
}

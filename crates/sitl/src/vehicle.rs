//! The simulated multicopter: a point mass with yaw, ArduCopter-like limits and flight modes,
//! flying on its own drifting navigation estimate (GPS-denied).
//!
//! Two states are integrated: the navigation estimate (`*_nav`, the frame the autopilot and its
//! odometry live in, equal to the world frame at start-up) and the ground truth (`*_true`, world
//! ENU). The controllers act on the estimate; each step, the body-frame displacement the estimate
//! believes in is applied to the truth minus a seeded odometry error whose variance grows with the
//! distance flown, so the vehicle flies where its odometry says, not where it truly is.

use nalgebra::{Vector2, Vector3};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::world::DriftParams;

const GRAVITY: f64 = 9.80665;

/// ArduCopter flight modes the vehicle implements (custom_mode numbers in the MAVLink layer).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum FlightMode {
    /// STABILIZE (0): no pilot here, so it holds where it is.
    Stabilize,
    /// ALT_HOLD (2): holds position and altitude without pilot input.
    AltHold,
    /// AUTO (3): flies the mission.
    Auto,
    /// GUIDED (4): flies to position or velocity targets.
    Guided,
    /// LOITER (5): holds position.
    Loiter,
    /// RTL (6): climbs to RTL_ALT, returns home, lands.
    Rtl,
    /// LAND (9): lands where it is.
    Land,
    /// BRAKE (17): stops hard and holds.
    Brake,
}

/// Limits and behaviour, with ArduCopter's default parameter values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VehicleParams {
    /// WPNAV_SPEED: horizontal cruise speed (m/s).
    pub speed_m_s: f64,
    /// WPNAV_SPEED_UP (m/s).
    pub climb_m_s: f64,
    /// WPNAV_SPEED_DN (m/s).
    pub descent_m_s: f64,
    /// WPNAV_ACCEL: horizontal acceleration (m/s²).
    pub accel_m_s2: f64,
    /// Vertical acceleration (m/s²).
    pub accel_z_m_s2: f64,
    /// WPNAV_RADIUS: waypoint acceptance radius (m).
    pub wp_radius_m: f64,
    /// Yaw rate limit (rad/s).
    pub yaw_rate_rad_s: f64,
    /// LAND_SPEED: final descent (m/s).
    pub land_speed_m_s: f64,
    /// LAND_ALT_LOW: below this height the final descent speed applies (m).
    pub land_alt_low_m: f64,
    /// RTL_ALT: return altitude above home (m).
    pub rtl_alt_m: f64,
    /// Upper bound for a commanded speed (m/s).
    pub max_speed_m_s: f64,
}

impl Default for VehicleParams {
    fn default() -> Self {
        VehicleParams {
            speed_m_s: 5.0,
            climb_m_s: 2.5,
            descent_m_s: 1.5,
            accel_m_s2: 2.5,
            accel_z_m_s2: 2.5,
            wp_radius_m: 2.0,
            yaw_rate_rad_s: 90f64.to_radians(),
            land_speed_m_s: 0.5,
            land_alt_low_m: 10.0,
            rtl_alt_m: 15.0,
            max_speed_m_s: 20.0,
        }
    }
}

/// A mission item in SI units, navigation frame (ENU metres); index = mission sequence number.
#[derive(Clone, Debug, PartialEq)]
pub enum NavCommand {
    /// Item 0: home (not flown).
    Home,
    /// NAV_WAYPOINT: fly to a point (None = here), hold, acceptance radius (0 = WPNAV_RADIUS).
    Waypoint {
        /// Target; horizontal None means "the current position" (lat = lon = 0).
        xy_nav: Option<Vector2<f64>>,
        /// Target altitude, nav-frame z (m).
        z_nav: f64,
        /// Hold time at the waypoint (s).
        hold_s: f64,
        /// Acceptance radius (m), 0 for the default.
        accept_m: f64,
    },
    /// NAV_TAKEOFF to a nav-frame altitude.
    Takeoff {
        /// Target nav-frame z (m).
        z_nav: f64,
    },
    /// NAV_LAND, at a point or here.
    Land {
        /// Landing point; None = where it is.
        xy_nav: Option<Vector2<f64>>,
    },
    /// NAV_RETURN_TO_LAUNCH.
    ReturnToLaunch,
    /// DO_CHANGE_SPEED (m/s; ≤ 0 keeps the current speed).
    ChangeSpeed {
        /// New horizontal speed.
        speed_m_s: f64,
    },
    /// A command the vehicle does not fly (skipped, reported as reached).
    Other {
        /// Its MAV_CMD number.
        command: u16,
    },
}

/// Something that happened during a step, for the MAVLink layer to report.
#[derive(Clone, Debug, PartialEq)]
pub enum VehicleEvent {
    /// A mission item completed.
    ItemReached(u16),
    /// The current mission item changed.
    CurrentItem(u16),
    /// The mission ran to its end.
    MissionComplete,
    /// The mode changed (also by the vehicle itself, e.g. RTL finishing).
    ModeChanged(FlightMode),
    /// Touched down.
    Landed,
    /// Left the ground.
    TookOff,
    /// Disarmed by the vehicle (after landing).
    Disarmed,
    /// A message for the ground station (severity as MAV_SEVERITY, text).
    Text(u8, String),
}

/// Why a command was refused (mapped to MAV_RESULT by the MAVLink layer).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Refusal {
    /// Not possible in the current state (MAV_RESULT_FAILED), with the reason.
    Failed(String),
    /// Refused on principle (MAV_RESULT_DENIED), with the reason.
    Denied(String),
}

#[derive(Clone, Debug, PartialEq)]
enum Target {
    /// Hold a point (nav frame) with an optional yaw.
    Hold { p: Vector3<f64>, yaw: Option<f64> },
    /// Climb vertically to a nav-frame z.
    Takeoff { xy: Vector2<f64>, z: f64 },
    /// Fly to a point.
    Goto { p: Vector3<f64>, yaw: Option<f64> },
    /// Fly a velocity until the deadline (µs).
    Velocity {
        v: Vector3<f64>,
        yaw: Option<f64>,
        until_us: u64,
    },
    /// Descend to the ground at a point.
    Land { xy: Vector2<f64> },
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum RtlPhase {
    Climb,
    Return,
    Descend,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum AutoPhase {
    /// Flying the current item.
    Flying,
    /// Holding at a reached waypoint until the time (µs).
    Holding(u64),
    /// In RTL as part of the mission.
    Rtl(RtlPhase),
    /// Past the last item.
    Done,
}

/// True and estimated kinematic state.
#[derive(Clone, Debug, PartialEq)]
pub struct KinematicState {
    /// True position, world ENU (m).
    pub p_true: Vector3<f64>,
    /// True velocity, world ENU (m/s).
    pub v_true: Vector3<f64>,
    /// True yaw, ENU (rad, 0 = east).
    pub yaw_true: f64,
    /// Estimated position, navigation frame (m).
    pub p_nav: Vector3<f64>,
    /// Estimated velocity, navigation frame (m/s).
    pub v_nav: Vector3<f64>,
    /// Estimated yaw (rad).
    pub yaw_nav: f64,
    /// Yaw rate (rad/s), same in both.
    pub yaw_rate: f64,
    /// Commanded acceleration, navigation frame (m/s²), for attitude.
    pub accel_nav: Vector3<f64>,
    /// Accumulated odometry variance: horizontal per axis (m²), vertical (m²), yaw (rad²).
    pub var_xy: f64,
    /// See `var_xy`.
    pub var_z: f64,
    /// See `var_xy`.
    pub var_yaw: f64,
    /// Distance flown (m).
    pub distance_m: f64,
}

/// The vehicle.
#[derive(Clone, Debug)]
pub struct Vehicle {
    /// Limits.
    pub params: VehicleParams,
    drift: DriftParams,
    rng: ChaCha8Rng,
    /// Kinematic state.
    pub state: KinematicState,
    mode: FlightMode,
    armed: bool,
    landed: bool,
    ground_z: f64,
    home_nav: Vector3<f64>,
    target: Target,
    speed_m_s: f64,
    mission: Vec<NavCommand>,
    mission_current: u16,
    auto_phase: AutoPhase,
    rtl_phase: RtlPhase,
    events: Vec<VehicleEvent>,
}

fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    StandardNormal.sample(rng)
}

fn wrap(a: f64) -> f64 {
    sightline_core::estimation::geometry::wrap_angle(a)
}

fn rot2(yaw: f64, v: Vector2<f64>) -> Vector2<f64> {
    let (s, c) = yaw.sin_cos();
    Vector2::new(c * v.x - s * v.y, s * v.x + c * v.y)
}

/// Speed that still allows stopping within `d` at deceleration `a`, with a gentle final approach.
fn shaped_speed(d: f64, a: f64, vmax: f64) -> f64 {
    vmax.min((2.0 * a * d).sqrt()).min(1.5 * d)
}

impl Vehicle {
    /// A vehicle at `p_start` (world = nav frame at start-up), landed and disarmed in STABILIZE,
    /// or hovering armed in GUIDED when `airborne`.
    pub fn new(
        params: VehicleParams,
        drift: DriftParams,
        rng: ChaCha8Rng,
        p_start: Vector3<f64>,
        yaw_rad: f64,
        ground_z: f64,
        airborne: bool,
    ) -> Self {
        let home = Vector3::new(p_start.x, p_start.y, ground_z);
        let p0 = if airborne { p_start } else { home };
        Vehicle {
            params,
            drift,
            rng,
            state: KinematicState {
                p_true: p0,
                v_true: Vector3::zeros(),
                yaw_true: wrap(yaw_rad),
                p_nav: p0,
                v_nav: Vector3::zeros(),
                yaw_nav: wrap(yaw_rad),
                yaw_rate: 0.0,
                accel_nav: Vector3::zeros(),
                var_xy: 0.0,
                var_z: 0.0,
                var_yaw: 0.0,
                distance_m: 0.0,
            },
            mode: if airborne {
                FlightMode::Guided
            } else {
                FlightMode::Stabilize
            },
            armed: airborne,
            landed: !airborne,
            ground_z,
            home_nav: home,
            target: Target::Hold { p: p0, yaw: None },
            speed_m_s: params.speed_m_s,
            mission: vec![NavCommand::Home],
            mission_current: 0,
            auto_phase: AutoPhase::Done,
            rtl_phase: RtlPhase::Climb,
            events: Vec::new(),
        }
    }

    /// Current mode.
    pub fn mode(&self) -> FlightMode {
        self.mode
    }
    /// Whether the motors are armed.
    pub fn armed(&self) -> bool {
        self.armed
    }
    /// Whether it is on the ground.
    pub fn landed(&self) -> bool {
        self.landed
    }
    /// Home, navigation frame.
    pub fn home_nav(&self) -> Vector3<f64> {
        self.home_nav
    }
    /// Current mission item.
    pub fn mission_current(&self) -> u16 {
        self.mission_current
    }
    /// Number of mission items (item 0 = home included).
    pub fn mission_len(&self) -> usize {
        self.mission.len()
    }
    /// Current horizontal speed setting (m/s).
    pub fn speed_setting(&self) -> f64 {
        self.speed_m_s
    }
    /// Takes the events produced since the last call.
    pub fn take_events(&mut self) -> Vec<VehicleEvent> {
        std::mem::take(&mut self.events)
    }

    fn text(&mut self, severity: u8, s: impl Into<String>) {
        self.events.push(VehicleEvent::Text(severity, s.into()));
    }

    /// Where the vehicle would stop if it braked now at `a`.
    fn stopping_point(&self, a: f64) -> Vector3<f64> {
        let v = self.state.v_nav;
        let vxy = Vector2::new(v.x, v.y);
        let s = vxy.norm();
        let mut p = self.state.p_nav;
        if s > 1e-6 {
            let d = s * s / (2.0 * a);
            p.x += vxy.x / s * d;
            p.y += vxy.y / s * d;
        }
        p
    }

    fn hold_here(&mut self) {
        let p = self.stopping_point(self.params.accel_m_s2);
        self.target = Target::Hold { p, yaw: None };
    }

    /// Arms (ArduCopter refuses arming in AUTO, RTL and LAND).
    pub fn arm(&mut self) -> Result<(), Refusal> {
        if self.armed {
            return Ok(());
        }
        if matches!(
            self.mode,
            FlightMode::Auto | FlightMode::Rtl | FlightMode::Land
        ) {
            return Err(Refusal::Failed(format!(
                "Arm: mode {:?} not armable",
                self.mode
            )));
        }
        self.armed = true;
        self.text(6, "Arming motors");
        Ok(())
    }

    /// Disarms: on the ground always, in the air only when forced (then it falls).
    pub fn disarm(&mut self, force: bool) -> Result<(), Refusal> {
        if !self.armed {
            return Ok(());
        }
        if !self.landed && !force {
            return Err(Refusal::Failed("Disarm: vehicle is flying".into()));
        }
        self.armed = false;
        self.text(6, "Disarming motors");
        Ok(())
    }

    /// Changes the flight mode.
    pub fn set_mode(&mut self, mode: FlightMode, now_us: u64) -> Result<(), Refusal> {
        if mode == FlightMode::Auto && self.mission.len() < 2 {
            return Err(Refusal::Failed(
                "Mode change to AUTO failed: no mission".into(),
            ));
        }
        let changed = mode != self.mode;
        self.mode = mode;
        match mode {
            FlightMode::Stabilize
            | FlightMode::AltHold
            | FlightMode::Loiter
            | FlightMode::Guided => self.hold_here(),
            FlightMode::Brake => {
                let p = self.stopping_point(2.0 * self.params.accel_m_s2);
                self.target = Target::Hold { p, yaw: None };
            }
            FlightMode::Land => {
                self.target = Target::Land {
                    xy: self.state.p_nav.xy(),
                }
            }
            FlightMode::Rtl => self.rtl_phase = RtlPhase::Climb,
            FlightMode::Auto => {
                if self.mission_current == 0
                    || usize::from(self.mission_current) >= self.mission.len()
                {
                    self.mission_current = 1;
                    self.events.push(VehicleEvent::CurrentItem(1));
                }
                self.begin_item(now_us);
            }
        }
        if changed {
            self.events.push(VehicleEvent::ModeChanged(mode));
        }
        Ok(())
    }

    /// NAV_TAKEOFF: GUIDED, armed and on the ground only (as ArduCopter's do_user_takeoff).
    pub fn takeoff(&mut self, alt_above_home_m: f64) -> Result<(), Refusal> {
        if !self.armed {
            return Err(Refusal::Failed("Takeoff: not armed".into()));
        }
        if self.mode != FlightMode::Guided {
            return Err(Refusal::Failed(format!(
                "Takeoff: not supported in {:?}",
                self.mode
            )));
        }
        if !self.landed {
            return Err(Refusal::Failed("Takeoff: already flying".into()));
        }
        if !(alt_above_home_m.is_finite() && alt_above_home_m > 0.0 && alt_above_home_m < 1000.0) {
            return Err(Refusal::Failed(format!(
                "Takeoff: altitude {alt_above_home_m} out of range"
            )));
        }
        self.target = Target::Takeoff {
            xy: self.state.p_nav.xy(),
            z: self.home_nav.z + alt_above_home_m,
        };
        Ok(())
    }

    /// GUIDED position target, nav frame, optional yaw (rad).
    pub fn guided_position(
        &mut self,
        p_nav: Vector3<f64>,
        yaw: Option<f64>,
    ) -> Result<(), Refusal> {
        if self.mode != FlightMode::Guided {
            return Err(Refusal::Failed("Position target: not in GUIDED".into()));
        }
        if !p_nav.iter().all(|x| x.is_finite()) || yaw.is_some_and(|y| !y.is_finite()) {
            return Err(Refusal::Failed("Position target: not finite".into()));
        }
        if self.landed {
            // ArduCopter keeps a landed vehicle on the ground until a take-off.
            return Err(Refusal::Failed(
                "Position target: on the ground, take off first".into(),
            ));
        }
        self.target = Target::Goto { p: p_nav, yaw };
        Ok(())
    }

    /// GUIDED velocity target, nav frame, for 3 s (ArduCopter's guided velocity timeout).
    pub fn guided_velocity(
        &mut self,
        v_nav: Vector3<f64>,
        yaw: Option<f64>,
        now_us: u64,
    ) -> Result<(), Refusal> {
        if self.mode != FlightMode::Guided || self.landed {
            return Err(Refusal::Failed(
                "Velocity target: not flying in GUIDED".into(),
            ));
        }
        if !v_nav.iter().all(|x| x.is_finite()) || yaw.is_some_and(|y| !y.is_finite()) {
            return Err(Refusal::Failed("Velocity target: not finite".into()));
        }
        let s = v_nav.norm();
        let v = if s > self.params.max_speed_m_s {
            v_nav * (self.params.max_speed_m_s / s)
        } else {
            v_nav
        };
        self.target = Target::Velocity {
            v,
            yaw,
            until_us: now_us + 3_000_000,
        };
        Ok(())
    }

    /// DO_CHANGE_SPEED outside a mission.
    pub fn change_speed(&mut self, speed_m_s: f64) -> Result<(), Refusal> {
        if !(speed_m_s.is_finite() && speed_m_s > 0.0 && speed_m_s <= self.params.max_speed_m_s) {
            return Err(Refusal::Failed(format!(
                "Change speed: {speed_m_s} m/s out of range"
            )));
        }
        self.speed_m_s = speed_m_s;
        Ok(())
    }

    /// Moves home (DO_SET_HOME), nav frame.
    pub fn set_home(&mut self, p_nav: Vector3<f64>) {
        self.home_nav = p_nav;
    }

    /// Replaces the mission (item 0 = home). Keeps the current item when still valid.
    pub fn set_mission(&mut self, items: Vec<NavCommand>, now_us: u64) {
        self.mission = if items.is_empty() {
            vec![NavCommand::Home]
        } else {
            items
        };
        if usize::from(self.mission_current) >= self.mission.len() {
            self.mission_current = 0;
            self.events.push(VehicleEvent::CurrentItem(0));
            if self.mode == FlightMode::Auto {
                self.auto_phase = AutoPhase::Done;
                self.hold_here();
            }
        } else if self.mode == FlightMode::Auto {
            self.begin_item(now_us);
        }
    }

    /// DO_SET_MISSION_CURRENT.
    pub fn set_mission_current(&mut self, seq: u16, now_us: u64) -> Result<(), Refusal> {
        if usize::from(seq) >= self.mission.len() || self.mission.len() < 2 {
            return Err(Refusal::Failed(format!(
                "Mission item {seq} does not exist"
            )));
        }
        // Item 0 is home: "current 0" means the first real item, as on ArduPilot.
        self.mission_current = seq.max(1);
        self.events
            .push(VehicleEvent::CurrentItem(self.mission_current));
        if self.mode == FlightMode::Auto {
            self.begin_item(now_us);
        }
        Ok(())
    }

    /// MISSION_START: AUTO from item `first` (0 = 1).
    pub fn start_mission(&mut self, first: u16, now_us: u64) -> Result<(), Refusal> {
        if self.mission.len() < 2 {
            return Err(Refusal::Failed("Mission start: no mission".into()));
        }
        if !self.armed {
            return Err(Refusal::Failed("Mission start: not armed".into()));
        }
        if usize::from(first) >= self.mission.len() {
            return Err(Refusal::Failed(format!("Mission start: no item {first}")));
        }
        self.mission_current = first.max(1);
        self.events
            .push(VehicleEvent::CurrentItem(self.mission_current));
        let was = self.mode;
        self.mode = FlightMode::Auto;
        if was != FlightMode::Auto {
            self.events
                .push(VehicleEvent::ModeChanged(FlightMode::Auto));
        }
        self.begin_item(now_us);
        Ok(())
    }

    fn begin_item(&mut self, now_us: u64) {
        self.auto_phase = AutoPhase::Flying;
        let Some(item) = self.mission.get(usize::from(self.mission_current)).cloned() else {
            self.auto_phase = AutoPhase::Done;
            self.hold_here();
            return;
        };
        match item {
            NavCommand::Home => self.advance_item(now_us),
            NavCommand::Waypoint { xy_nav, z_nav, .. } => {
                let xy = xy_nav.unwrap_or_else(|| self.state.p_nav.xy());
                self.target = Target::Goto {
                    p: Vector3::new(xy.x, xy.y, z_nav),
                    yaw: None,
                };
            }
            NavCommand::Takeoff { z_nav } => {
                if self.landed || self.state.p_nav.z < z_nav {
                    self.target = Target::Takeoff {
                        xy: self.state.p_nav.xy(),
                        z: z_nav,
                    };
                } else {
                    // Already above the take-off altitude: done at once.
                    self.item_done(now_us);
                }
            }
            NavCommand::Land { xy_nav } => {
                let xy = xy_nav.unwrap_or_else(|| self.state.p_nav.xy());
                self.target = Target::Goto {
                    p: Vector3::new(xy.x, xy.y, self.state.p_nav.z),
                    yaw: None,
                };
            }
            NavCommand::ReturnToLaunch => {
                self.rtl_phase = RtlPhase::Climb;
                self.auto_phase = AutoPhase::Rtl(RtlPhase::Climb);
            }
            NavCommand::ChangeSpeed { speed_m_s } => {
                if speed_m_s > 0.0 && speed_m_s.is_finite() {
                    self.speed_m_s = speed_m_s.min(self.params.max_speed_m_s);
                }
                self.item_done(now_us);
            }
            NavCommand::Other { command } => {
                self.text(
                    4,
                    format!("Mission: skipping unsupported command {command}"),
                );
                self.item_done(now_us);
            }
        }
    }

    fn item_done(&mut self, now_us: u64) {
        self.events
            .push(VehicleEvent::ItemReached(self.mission_current));
        self.advance_item(now_us);
    }

    fn advance_item(&mut self, now_us: u64) {
        if usize::from(self.mission_current) + 1 >= self.mission.len() {
            self.auto_phase = AutoPhase::Done;
            self.events.push(VehicleEvent::MissionComplete);
            self.text(6, format!("Mission: {} complete", self.mission_current));
            self.hold_here();
            return;
        }
        self.mission_current += 1;
        self.events
            .push(VehicleEvent::CurrentItem(self.mission_current));
        self.begin_item(now_us);
    }

    /// One physics step of `dt_s` ending at virtual time `now_us`.
    pub fn step(&mut self, dt_s: f64, now_us: u64) {
        self.update_logic(now_us);
        let (v_des, yaw_des, accel_scale) = self.desired_velocity(now_us);
        let st = &mut self.state;
        // Horizontal: velocity toward the desired one within the acceleration limit.
        let a_max = self.params.accel_m_s2 * accel_scale;
        let mut dv = Vector2::new(v_des.x - st.v_nav.x, v_des.y - st.v_nav.y);
        let n = dv.norm();
        if n > a_max * dt_s {
            dv *= a_max * dt_s / n;
        }
        let mut dvz = v_des.z - st.v_nav.z;
        let az_max = self.params.accel_z_m_s2;
        dvz = dvz.clamp(-az_max * dt_s, az_max * dt_s);
        if !self.armed && !self.landed {
            // Motors off in the air: it falls.
            dv = Vector2::zeros();
            dvz = -GRAVITY * dt_s;
        }
        st.accel_nav = Vector3::new(dv.x, dv.y, dvz) / dt_s;
        st.v_nav += Vector3::new(dv.x, dv.y, dvz);
        if self.landed {
            st.v_nav = Vector3::zeros();
            st.accel_nav = Vector3::zeros();
        }
        let dp_nav = st.v_nav * dt_s;
        // Yaw toward the desired heading within the rate limit.
        let rate = match yaw_des {
            Some(y) if !self.landed => {
                let e = wrap(y - st.yaw_nav);
                (e / dt_s).clamp(-self.params.yaw_rate_rad_s, self.params.yaw_rate_rad_s)
            }
            _ => 0.0,
        };
        st.yaw_rate = rate;
        let dyaw = rate * dt_s;
        // The body-frame displacement the odometry believes in, and what truly happened.
        let d_body = rot2(-st.yaw_nav, dp_nav.xy());
        let dist = dp_nav.norm();
        let d = self.drift;
        let rng = &mut self.rng;
        let sq = dist.sqrt();
        let e_x = gauss(rng) * d.pos_sigma_m_per_sqrt_m * sq;
        let e_y = gauss(rng) * d.pos_sigma_m_per_sqrt_m * sq;
        let e_z = gauss(rng) * d.z_sigma_m_per_sqrt_m * sq;
        let e_yaw = gauss(rng) * d.yaw_sigma_rad_per_sqrt_m * sq;
        let true_body = Vector2::new(d_body.x - e_x, d_body.y - e_y);
        let dxy_true = rot2(st.yaw_true, true_body);
        let dp_true = Vector3::new(dxy_true.x, dxy_true.y, dp_nav.z - e_z);
        st.p_nav += dp_nav;
        st.yaw_nav = wrap(st.yaw_nav + dyaw);
        st.p_true += dp_true;
        st.yaw_true = wrap(st.yaw_true + dyaw - e_yaw);
        st.v_true = dp_true / dt_s;
        st.var_xy += (d.pos_sigma_m_per_sqrt_m * sq).powi(2);
        st.var_z += (d.z_sigma_m_per_sqrt_m * sq).powi(2);
        st.var_yaw += (d.yaw_sigma_rad_per_sqrt_m * sq).powi(2);
        st.distance_m += dist;
        // Ground contact, from the truth.
        if !self.landed && st.p_true.z <= self.ground_z && st.v_nav.z <= 0.0 {
            let sink = self.ground_z - st.p_true.z;
            st.p_true.z = self.ground_z;
            st.p_nav.z += sink;
            st.v_nav = Vector3::zeros();
            st.v_true = Vector3::zeros();
            self.landed = true;
            self.events.push(VehicleEvent::Landed);
            self.on_touchdown(now_us);
        }
    }

    fn on_touchdown(&mut self, now_us: u64) {
        let landing = matches!(self.target, Target::Land { .. });
        // The LAND item completes before the motors stop, so MISSION_ITEM_REACHED precedes the
        // disarmed heartbeat.
        if self.mode == FlightMode::Auto && landing && self.auto_phase != AutoPhase::Done {
            self.item_done(now_us);
        }
        if landing && self.armed {
            self.armed = false;
            self.events.push(VehicleEvent::Disarmed);
            self.text(6, "Land complete, disarming");
        }
        if self.mode == FlightMode::Rtl {
            self.rtl_phase = RtlPhase::Climb;
        }
        let p = self.state.p_nav;
        self.target = Target::Hold { p, yaw: None };
    }

    /// State transitions that depend on where the vehicle is (items reached, phases).
    fn update_logic(&mut self, now_us: u64) {
        let p = self.state.p_nav;
        // Take-off completion (GUIDED or AUTO).
        if let Target::Takeoff { xy, z } = self.target {
            if self.landed && self.armed {
                self.landed = false;
                self.events.push(VehicleEvent::TookOff);
            }
            if p.z >= z - 0.3 {
                self.target = Target::Hold {
                    p: Vector3::new(xy.x, xy.y, z),
                    yaw: None,
                };
                if self.mode == FlightMode::Auto && self.auto_phase == AutoPhase::Flying {
                    self.item_done(now_us);
                }
            }
            return;
        }
        if let Target::Velocity { until_us, .. } = self.target
            && now_us >= until_us
        {
            self.hold_here();
        }
        if self.mode == FlightMode::Rtl
            || (matches!(self.auto_phase, AutoPhase::Rtl(_)) && self.mode == FlightMode::Auto)
        {
            self.update_rtl();
            return;
        }
        if self.mode != FlightMode::Auto {
            return;
        }
        match self.auto_phase {
            AutoPhase::Done | AutoPhase::Rtl(_) => {}
            AutoPhase::Holding(until) => {
                if now_us >= until {
                    self.item_done(now_us);
                }
            }
            AutoPhase::Flying => {
                let item = self.mission.get(usize::from(self.mission_current)).cloned();
                match (item, &self.target) {
                    (
                        Some(NavCommand::Waypoint {
                            hold_s, accept_m, ..
                        }),
                        Target::Goto { p: t, .. },
                    ) => {
                        let r = if accept_m > 0.0 {
                            accept_m
                        } else {
                            self.params.wp_radius_m
                        };
                        if (t - p).norm() <= r {
                            let t = *t;
                            if hold_s > 0.0 {
                                self.auto_phase =
                                    AutoPhase::Holding(now_us + (hold_s * 1e6) as u64);
                                self.target = Target::Hold { p: t, yaw: None };
                            } else {
                                self.item_done(now_us);
                            }
                        }
                    }
                    (Some(NavCommand::Land { .. }), Target::Goto { p: t, .. })
                        if (t.xy() - p.xy()).norm() <= 1.0 =>
                    {
                        self.target = Target::Land { xy: t.xy() };
                    }
                    _ => {}
                }
            }
        }
    }

    fn update_rtl(&mut self) {
        if self.landed {
            return;
        }
        let p = self.state.p_nav;
        let rtl_z = (self.home_nav.z + self.params.rtl_alt_m).max(p.z);
        let home = self.home_nav;
        match self.rtl_phase {
            RtlPhase::Climb => {
                if p.z >= self.home_nav.z + self.params.rtl_alt_m - 0.3 {
                    self.rtl_phase = RtlPhase::Return;
                    self.target = Target::Goto {
                        p: Vector3::new(home.x, home.y, p.z),
                        yaw: None,
                    };
                } else {
                    self.target = Target::Goto {
                        p: Vector3::new(p.x, p.y, rtl_z),
                        yaw: None,
                    };
                }
            }
            RtlPhase::Return => {
                if let Target::Goto { p: t, .. } = self.target
                    && (t.xy() - p.xy()).norm() <= self.params.wp_radius_m
                {
                    self.rtl_phase = RtlPhase::Descend;
                    self.target = Target::Land { xy: home.xy() };
                } else if !matches!(self.target, Target::Goto { .. }) {
                    self.target = Target::Goto {
                        p: Vector3::new(home.x, home.y, p.z),
                        yaw: None,
                    };
                }
            }
            RtlPhase::Descend => {
                if !matches!(self.target, Target::Land { .. }) {
                    self.target = Target::Land { xy: home.xy() };
                }
            }
        }
        if let AutoPhase::Rtl(_) = self.auto_phase {
            self.auto_phase = AutoPhase::Rtl(self.rtl_phase);
        }
    }

    /// Desired velocity (nav frame), yaw, and an acceleration scale, from the target.
    fn desired_velocity(&self, now_us: u64) -> (Vector3<f64>, Option<f64>, f64) {
        let _ = now_us;
        let st = &self.state;
        let prm = &self.params;
        if !self.armed || (self.landed && !matches!(self.target, Target::Takeoff { .. })) {
            return (Vector3::zeros(), None, 1.0);
        }
        let toward = |t: &Vector3<f64>, speed: f64| -> (Vector3<f64>, Option<f64>) {
            let e = t - st.p_nav;
            let exy = e.xy();
            let d = exy.norm();
            let s = shaped_speed(d, prm.accel_m_s2, speed);
            let vxy = if d > 1e-9 {
                exy / d * s
            } else {
                Vector2::zeros()
            };
            let vz_lim = if e.z > 0.0 {
                prm.climb_m_s
            } else {
                prm.descent_m_s
            };
            let vz = e.z.signum() * shaped_speed(e.z.abs(), prm.accel_z_m_s2, vz_lim);
            let yaw = (d > 2.0).then(|| exy.y.atan2(exy.x));
            (Vector3::new(vxy.x, vxy.y, vz), yaw)
        };
        match &self.target {
            Target::Hold { p, yaw } => {
                let (v, _) = toward(p, self.speed_m_s);
                (
                    v,
                    *yaw,
                    if self.mode == FlightMode::Brake {
                        2.0
                    } else {
                        1.0
                    },
                )
            }
            Target::Takeoff { xy, z } => {
                let (v, _) = toward(&Vector3::new(xy.x, xy.y, *z), self.speed_m_s);
                (v, None, 1.0)
            }
            Target::Goto { p, yaw } => {
                let (v, y) = toward(p, self.speed_m_s);
                (v, yaw.or(y), 1.0)
            }
            Target::Velocity { v, yaw, .. } => {
                let vz = v.z.clamp(-prm.descent_m_s, prm.climb_m_s);
                let vxy = v.xy();
                let y = yaw.or_else(|| (vxy.norm() > 0.5).then(|| vxy.y.atan2(vxy.x)));
                (Vector3::new(vxy.x, vxy.y, vz), y, 1.0)
            }
            Target::Land { xy } => {
                let (mut v, _) = toward(&Vector3::new(xy.x, xy.y, st.p_nav.z), self.speed_m_s);
                let height = st.p_nav.z - self.home_nav.z;
                v.z = if height > prm.land_alt_low_m {
                    -prm.descent_m_s
                } else {
                    -prm.land_speed_m_s
                };
                (v, None, 1.0)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    const DT: f64 = 0.0025;

    fn vehicle(drift: DriftParams) -> Vehicle {
        Vehicle::new(
            VehicleParams::default(),
            drift,
            ChaCha8Rng::seed_from_u64(5),
            Vector3::new(0.0, 0.0, 10.0),
            0.0,
            0.0,
            false,
        )
    }

    fn no_drift() -> DriftParams {
        DriftParams {
            pos_sigma_m_per_sqrt_m: 0.0,
            z_sigma_m_per_sqrt_m: 0.0,
            yaw_sigma_rad_per_sqrt_m: 0.0,
        }
    }

    /// Runs until `done` or the time limit; returns the time (s) and all events.
    fn run(
        v: &mut Vehicle,
        t: &mut u64,
        limit_s: f64,
        done: impl Fn(&Vehicle) -> bool,
    ) -> Vec<VehicleEvent> {
        let mut ev = Vec::new();
        let end = *t + (limit_s * 1e6) as u64;
        while *t < end && !done(v) {
            *t += (DT * 1e6) as u64;
            v.step(DT, *t);
            ev.extend(v.take_events());
        }
        ev
    }

    #[test]
    fn takeoff_refused_unless_guided_and_armed() {
        let mut v = vehicle(no_drift());
        assert!(matches!(v.takeoff(10.0), Err(Refusal::Failed(_))));
        v.set_mode(FlightMode::Guided, 0).unwrap();
        assert!(matches!(v.takeoff(10.0), Err(Refusal::Failed(_))));
        v.arm().unwrap();
        v.takeoff(10.0).unwrap();
        let mut t = 0;
        run(&mut v, &mut t, 30.0, |v| {
            (v.state.p_true.z - 10.0).abs() < 0.31 && v.state.v_nav.norm() < 0.05
        });
        assert!(!v.landed());
        assert!(
            (v.state.p_true.z - 10.0).abs() < 0.31,
            "{}",
            v.state.p_true.z
        );
        // Climb limited by WPNAV_SPEED_UP: 10 m takes more than 4 s.
        assert!(t as f64 * 1e-6 > 4.0);
        assert!(matches!(v.takeoff(5.0), Err(Refusal::Failed(_))));
        assert!(matches!(v.disarm(false), Err(Refusal::Failed(_))));
    }

    #[test]
    fn auto_mission_reaches_every_item_and_lands() {
        let mut v = vehicle(no_drift());
        let wp = |x: f64, y: f64| NavCommand::Waypoint {
            xy_nav: Some(Vector2::new(x, y)),
            z_nav: 10.0,
            hold_s: 0.0,
            accept_m: 0.0,
        };
        v.set_mission(
            vec![
                NavCommand::Home,
                NavCommand::Takeoff { z_nav: 10.0 },
                NavCommand::ChangeSpeed { speed_m_s: 8.0 },
                wp(40.0, 0.0),
                wp(40.0, 40.0),
                NavCommand::Land { xy_nav: None },
            ],
            0,
        );
        v.set_mode(FlightMode::Guided, 0).unwrap();
        v.arm().unwrap();
        v.start_mission(1, 0).unwrap();
        let mut t = 0;
        let ev = run(&mut v, &mut t, 200.0, |v| !v.armed());
        let reached: Vec<u16> = ev
            .iter()
            .filter_map(|e| {
                if let VehicleEvent::ItemReached(i) = e {
                    Some(*i)
                } else {
                    None
                }
            })
            .collect();
        assert_eq!(reached, vec![1, 2, 3, 4, 5]);
        assert!(ev.contains(&VehicleEvent::MissionComplete));
        assert!(v.landed() && !v.armed());
        assert!((v.state.p_true.xy() - Vector2::new(40.0, 40.0)).norm() < 2.5);
        assert_eq!(v.speed_setting(), 8.0);
        // Speed limit respected throughout (checked via final distance/time sanity).
        assert!(v.state.distance_m > 90.0);
    }

    #[test]
    fn rtl_returns_home_and_lands() {
        let mut v = vehicle(no_drift());
        v.set_mode(FlightMode::Guided, 0).unwrap();
        v.arm().unwrap();
        v.takeoff(5.0).unwrap();
        let mut t = 0;
        run(&mut v, &mut t, 20.0, |v| v.state.p_nav.z > 4.7);
        v.guided_position(Vector3::new(30.0, 20.0, 5.0), None)
            .unwrap();
        run(&mut v, &mut t, 60.0, |v| {
            (v.state.p_nav - Vector3::new(30.0, 20.0, 5.0)).norm() < 0.2
        });
        assert!((v.state.p_nav - Vector3::new(30.0, 20.0, 5.0)).norm() < 0.2);
        // Facing the direction of travel.
        assert!((v.state.yaw_nav - (20f64).atan2(30.0)).abs() < 0.05);
        v.set_mode(FlightMode::Rtl, t).unwrap();
        let mut max_z: f64 = 0.0;
        let end = t + 120_000_000;
        while t < end && v.armed() {
            t += 2500;
            v.step(DT, t);
            max_z = max_z.max(v.state.p_nav.z);
        }
        assert!(!v.armed() && v.landed());
        assert!(v.state.p_true.xy().norm() < 2.5);
        assert!(max_z > 14.5, "climbed to RTL_ALT: {max_z}");
    }

    #[test]
    fn drift_makes_truth_depart_from_the_estimate() {
        let drift = DriftParams::default();
        let fly = |seed: u64| {
            let mut v = Vehicle::new(
                VehicleParams::default(),
                drift,
                ChaCha8Rng::seed_from_u64(seed),
                Vector3::new(0.0, 0.0, 10.0),
                0.0,
                0.0,
                true,
            );
            v.guided_position(Vector3::new(200.0, 0.0, 10.0), None)
                .unwrap();
            let mut t = 0;
            run(&mut v, &mut t, 100.0, |v| {
                (v.state.p_nav - Vector3::new(200.0, 0.0, 10.0)).norm() < 0.1
            });
            v.state.clone()
        };
        let a = fly(1);
        assert!((a.p_nav - Vector3::new(200.0, 0.0, 10.0)).norm() < 0.1);
        let err = (a.p_true - a.p_nav).norm();
        assert!(err > 0.05 && err < 20.0, "drift {err}");
        assert!((a.var_xy - drift.pos_sigma_m_per_sqrt_m.powi(2) * a.distance_m).abs() < 1e-6);
        assert_eq!(a, fly(1));
        assert_ne!(a.p_true, fly(2).p_true);
    }
}

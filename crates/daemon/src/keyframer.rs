//! Keyframes from odometry (docs/design.md §7): by distance, yaw or time; the relative motion
//! between consecutive keyframes with its noise; odometry resets start a new segment. Pure.

use std::collections::VecDeque;

use nalgebra::Vector3;

use super::config::{KeyframeConfig, NoiseConfig};
use sightline_core::estimation::UavPose;
use sightline_core::estimation::geometry::UavDelta;
use sightline_mavlink::adapter::OdometrySample;

/// A reset links the last keyframe before it to the first after it with this much extra
/// uncertainty per position axis (m) and in yaw (rad): the relocalisation's jump is unknown
/// beyond the vehicle's velocity over one sample period.
pub const RESET_BRIDGE_SIGMA_M: f64 = 0.5;
/// See [`RESET_BRIDGE_SIGMA_M`].
pub const RESET_BRIDGE_SIGMA_YAW_RAD: f64 = 0.035;

/// An odometry sample reduced to what the map uses: the pose (yaw estimated, roll and pitch
/// known) and the pose variances where ODOMETRY gives them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OdomPose {
    /// Vehicle time (s).
    pub time_s: f64,
    /// The pose in the odometry frame (ENU).
    pub pose: UavPose,
    /// Variances of (east, north, up, yaw), if reported.
    pub variances: Option<[f64; 4]>,
    /// Which odometry segment (increments at every reset).
    pub segment: u32,
}

/// The odometry factor's measurement between two keyframes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OdometryLink {
    /// The earlier keyframe's index.
    pub from: u64,
    /// Motion in the earlier keyframe's heading frame.
    pub delta: UavDelta,
    /// Sigmas of `[dx, dy, dz, dψ]` (m, m, m, rad).
    pub sigmas: [f64; 4],
    /// Whether the link crosses an odometry reset (its motion is a bridge, not a measurement).
    pub across_reset: bool,
}

/// A new keyframe.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Keyframe {
    /// Index (0, 1, …), the pose key's number.
    pub index: u64,
    /// Its odometry pose.
    pub odom: OdomPose,
    /// The odometry factor from the previous keyframe (`None` for the first).
    pub link: Option<OdometryLink>,
}

/// Why a sample was not used.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum SampleDrop {
    /// Its time is not after the previous sample's (a duplicate or a reordered frame).
    NotNewer,
    /// The estimator reports failure (quality −1).
    EstimatorFailed,
}

/// What one sample did.
#[derive(Clone, Debug, PartialEq)]
pub enum SampleOutcome {
    /// Used, no keyframe.
    Used,
    /// Dropped.
    Dropped(SampleDrop),
    /// One or two keyframes (two at a reset: the last sample before it, then the first after).
    Keyframes(Vec<Keyframe>),
}

/// Selects keyframes and computes their odometry links.
#[derive(Clone, Debug)]
pub struct Keyframer {
    cfg: KeyframeConfig,
    noise: NoiseConfig,
    stabilised: bool,
    last_kf: Option<(u64, OdomPose)>,
    last_sample: Option<OdomPose>,
    /// The last sample's reset counter.
    reset_counter: Option<u8>,
    segment: u32,
    /// Recent samples of the current segment, oldest first, for interpolation.
    recent: VecDeque<OdomPose>,
    next_index: u64,
    /// Added to the vehicle's clock so that the map's time runs on across reboots.
    clock_offset_s: f64,
    /// The last sample's time on the vehicle's clock.
    last_vehicle_time_s: Option<f64>,
}

/// The map's time after a reboot starts this long after the last sample before it (s).
const REBOOT_TIME_STEP_S: f64 = 1e-3;

fn wrap(a: f64) -> f64 {
    sightline_core::estimation::geometry::wrap_angle(a)
}

impl Keyframer {
    /// A keyframer; `stabilised` takes roll and pitch as zero (a gimballed camera).
    pub fn new(cfg: KeyframeConfig, noise: NoiseConfig, stabilised: bool) -> Self {
        Keyframer {
            cfg,
            noise,
            stabilised,
            last_kf: None,
            last_sample: None,
            reset_counter: None,
            segment: 0,
            recent: VecDeque::new(),
            next_index: 0,
            clock_offset_s: 0.0,
            last_vehicle_time_s: None,
        }
    }

    /// The map's time (s) of a vehicle timestamp: the vehicle's clock plus the offset that keeps
    /// the map's time running on across the vehicle's reboots. A detection stamped before a
    /// reboot but received after it is taken as after it.
    pub fn map_time(&self, vehicle_time_s: f64) -> f64 {
        vehicle_time_s + self.clock_offset_s
    }

    /// The odometry pose of a sample (its time on the map's clock).
    pub fn odom_pose(&self, s: &OdometrySample) -> OdomPose {
        let (roll, pitch, _) = s.r_world_body.euler_angles();
        let mut pose = UavPose::new(s.p_world_m, s.yaw_rad());
        if !self.stabilised {
            pose = pose.with_attitude(roll, pitch);
        }
        let variances = s
            .pose_covariance
            .map(|c| [c[(0, 0)], c[(1, 1)], c[(2, 2)], c[(5, 5)]]);
        OdomPose {
            time_s: self.map_time(s.time_s),
            pose,
            variances,
            segment: self.segment,
        }
    }

    /// The latest keyframe (index and odometry pose).
    pub fn last_keyframe(&self) -> Option<&(u64, OdomPose)> {
        self.last_kf.as_ref()
    }

    /// The current odometry segment.
    pub fn segment(&self) -> u32 {
        self.segment
    }

    /// The odometry pose at `time_s`, interpolated between the buffered samples of the current
    /// segment (`None` outside them).
    pub fn pose_at(&self, time_s: f64) -> Option<OdomPose> {
        let i = self.recent.partition_point(|p| p.time_s < time_s);
        let b = self.recent.get(i)?;
        if b.time_s == time_s || i == 0 {
            return (b.time_s == time_s).then_some(*b);
        }
        let a = self.recent[i - 1];
        let w = (time_s - a.time_s) / (b.time_s - a.time_s);
        let p = a.pose.p_world + (b.pose.p_world - a.pose.p_world) * w;
        let yaw = a.pose.yaw_rad + wrap(b.pose.yaw_rad - a.pose.yaw_rad) * w;
        let pose = UavPose::new(p, yaw).with_attitude(
            a.pose.roll_rad + (b.pose.roll_rad - a.pose.roll_rad) * w,
            a.pose.pitch_rad + (b.pose.pitch_rad - a.pose.pitch_rad) * w,
        );
        Some(OdomPose {
            time_s,
            pose,
            variances: a.variances,
            segment: a.segment,
        })
    }

    fn sigmas(&self, from: &OdomPose, to: &OdomPose) -> [f64; 4] {
        let n = &self.noise;
        let floor_m = n.odometry_floor_m;
        let floor_yaw = n.odometry_floor_yaw_deg.to_radians();
        if n.odometry_from_covariance
            && let (Some(a), Some(b)) = (from.variances, to.variances)
        {
            let grow = |i: usize| (b[i] - a[i]).max(0.0).sqrt();
            // Horizontal axes mix under the heading rotation: take the larger for both.
            let xy = grow(0).max(grow(1)).max(floor_m);
            return [xy, xy, grow(2).max(floor_m), grow(3).max(floor_yaw)];
        }
        let d = (to.pose.p_world - from.pose.p_world).norm().sqrt();
        let xy = (n.odometry_sigma_m_per_sqrt_m * d).max(floor_m);
        [
            xy,
            xy,
            (n.odometry_sigma_z_m_per_sqrt_m * d).max(floor_m),
            (n.odometry_sigma_yaw_deg_per_sqrt_m.to_radians() * d).max(floor_yaw),
        ]
    }

    fn make(&mut self, odom: OdomPose, across_reset: bool) -> Keyframe {
        let index = self.next_index;
        self.next_index += 1;
        let link = self.last_kf.map(|(from, prev)| {
            let mut sigmas = self.sigmas(&prev, &odom);
            let delta = if across_reset {
                for s in &mut sigmas[..3] {
                    *s = s.hypot(RESET_BRIDGE_SIGMA_M);
                }
                sigmas[3] = sigmas[3].hypot(RESET_BRIDGE_SIGMA_YAW_RAD);
                UavDelta::new(Vector3::zeros(), 0.0)
            } else {
                prev.pose.between(&odom.pose)
            };
            OdometryLink {
                from,
                delta,
                sigmas,
                across_reset,
            }
        });
        self.last_kf = Some((index, odom));
        Keyframe { index, odom, link }
    }

    /// Takes one odometry sample.
    pub fn push(&mut self, s: &OdometrySample) -> SampleOutcome {
        if s.quality == sightline_mavlink::adapter::OdometryQuality::Failed {
            return SampleOutcome::Dropped(SampleDrop::EstimatorFailed);
        }
        let reset = self.reset_counter.is_some_and(|r| r != s.reset_counter);
        // A clock that jumps back by more than a second is a reboot: a new segment as at a
        // reset; a smaller step back is a duplicate or reordered frame.
        let rebooted = self.last_vehicle_time_s.is_some_and(|l| s.time_s < l - 1.0);
        if !reset && !rebooted && self.last_vehicle_time_s.is_some_and(|l| s.time_s <= l) {
            return SampleOutcome::Dropped(SampleDrop::NotNewer);
        }
        if rebooted && let Some(last) = self.last_sample {
            // The map's clock runs on: detections attach by time, and the keyframes before
            // the reboot keep their times.
            self.clock_offset_s = last.time_s + REBOOT_TIME_STEP_S - s.time_s;
        }
        self.last_vehicle_time_s = Some(s.time_s);
        self.reset_counter = Some(s.reset_counter);
        let mut out = Vec::new();
        if reset || rebooted {
            // Close the old segment at its last sample, then bridge to the new one.
            if let Some(last) = self.last_sample
                && self.last_kf.is_some_and(|(_, k)| k.time_s != last.time_s)
            {
                out.push(self.make(last, false));
            }
            self.segment += 1;
            self.recent.clear();
        }
        let odom = self.odom_pose(s);
        self.recent.push_back(odom);
        while self
            .recent
            .front()
            .is_some_and(|f| f.time_s < odom.time_s - self.cfg.detection_max_age_s)
        {
            self.recent.pop_front();
        }
        self.last_sample = Some(odom);
        let due = match self.last_kf {
            None => true,
            Some(_) if reset || rebooted => true,
            Some((_, k)) => {
                let moved = (odom.pose.p_world - k.pose.p_world).norm();
                moved >= self.cfg.distance_m
                    || wrap(odom.pose.yaw_rad - k.pose.yaw_rad).abs()
                        >= self.cfg.yaw_deg.to_radians()
                    || (self.cfg.interval_s > 0.0
                        && odom.time_s - k.time_s >= self.cfg.interval_s
                        && moved > 0.01)
            }
        };
        if due {
            out.push(self.make(odom, reset || rebooted));
        }
        if out.is_empty() {
            SampleOutcome::Used
        } else {
            SampleOutcome::Keyframes(out)
        }
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use nalgebra::{Matrix6, Rotation3};
    use sightline_mavlink::adapter::OdometryQuality;

    pub(crate) fn sample(t: f64, x: f64, y: f64, yaw: f64, reset: u8) -> OdometrySample {
        OdometrySample {
            time_s: t,
            p_world_m: Vector3::new(x, y, 10.0),
            r_world_body: Rotation3::from_euler_angles(0.0, 0.0, yaw),
            v_body_mps: Vector3::zeros(),
            omega_body_radps: Vector3::zeros(),
            pose_covariance: None,
            reset_counter: reset,
            quality: OdometryQuality::Percent(100),
        }
    }

    fn kf() -> Keyframer {
        Keyframer::new(KeyframeConfig::default(), NoiseConfig::default(), true)
    }

    fn keyframes(o: SampleOutcome) -> Vec<Keyframe> {
        match o {
            SampleOutcome::Keyframes(k) => k,
            _ => Vec::new(),
        }
    }

    #[test]
    fn keyframes_every_two_metres_with_the_relative_motion() {
        let mut k = kf();
        let mut kfs = Vec::new();
        for i in 0..=100 {
            let t = f64::from(i) / 30.0;
            kfs.extend(keyframes(k.push(&sample(t, t * 5.0, 0.0, 0.0, 0))));
        }
        // 0 .. 16.7 m: the first sample, then one per 2 m.
        assert_eq!(
            kfs.len(),
            9,
            "{:?}",
            kfs.iter()
                .map(|k| k.odom.pose.p_world.x)
                .collect::<Vec<_>>()
        );
        let l = kfs[1].link.unwrap();
        assert_eq!(l.from, 0);
        assert!((l.delta.dp_heading_m.x - kfs[1].odom.pose.p_world.x).abs() < 1e-12);
        // Random-walk noise without a covariance: 0.0707 m per sqrt(m).
        let d = kfs[1].odom.pose.p_world.x.sqrt();
        assert!((l.sigmas[0] - 0.0707 * d).abs() < 1e-9);
    }

    #[test]
    fn noise_follows_the_covariance_growth() {
        let mut k = kf();
        let mut s0 = sample(0.0, 0.0, 0.0, 0.0, 0);
        let mut c = Matrix6::zeros();
        c[(0, 0)] = 0.01;
        c[(1, 1)] = 0.01;
        c[(2, 2)] = 0.0001;
        c[(5, 5)] = 1e-6;
        s0.pose_covariance = Some(c);
        k.push(&s0);
        let mut s1 = sample(1.0, 3.0, 0.0, 0.0, 0);
        c[(0, 0)] = 0.05;
        c[(1, 1)] = 0.04;
        c[(5, 5)] = 5e-6;
        s1.pose_covariance = Some(c);
        let l = keyframes(k.push(&s1))[0].link.unwrap();
        assert!((l.sigmas[0] - 0.04f64.sqrt()).abs() < 1e-12);
        assert!((l.sigmas[3] - 4e-6f64.sqrt()).abs() < 1e-12);
        assert_eq!(l.sigmas[2], NoiseConfig::default().odometry_floor_m);
    }

    #[test]
    fn a_reset_starts_a_new_segment_without_false_motion() {
        let mut k = kf();
        let mut kfs = Vec::new();
        for i in 0..30 {
            let t = f64::from(i) / 30.0;
            kfs.extend(keyframes(k.push(&sample(t, t * 5.0, 0.0, 0.0, 0))));
        }
        // The estimate jumps by 40 m at the reset.
        let out = keyframes(k.push(&sample(1.0, 45.0, 3.0, 0.3, 1)));
        assert_eq!(out.len(), 2, "closes the old segment, opens the new one");
        assert!(!out[0].link.unwrap().across_reset);
        let bridge = out[1].link.unwrap();
        assert!(bridge.across_reset);
        assert_eq!(bridge.delta.dp_heading_m, Vector3::zeros());
        assert!(bridge.sigmas[0] >= RESET_BRIDGE_SIGMA_M);
        assert_eq!(k.segment(), 1);
        assert!(
            k.pose_at(0.5).is_none(),
            "the old segment's samples are gone"
        );
    }

    #[test]
    fn old_and_duplicate_samples_are_dropped_and_a_reboot_is_a_reset() {
        let mut k = kf();
        k.push(&sample(5.0, 0.0, 0.0, 0.0, 0));
        k.push(&sample(5.1, 0.5, 0.0, 0.0, 0));
        assert_eq!(
            k.push(&sample(5.1, 0.5, 0.0, 0.0, 0)),
            SampleOutcome::Dropped(SampleDrop::NotNewer)
        );
        assert_eq!(
            k.push(&sample(5.05, 0.5, 0.0, 0.0, 0)),
            SampleOutcome::Dropped(SampleDrop::NotNewer)
        );
        let out = keyframes(k.push(&sample(0.1, 0.0, 0.0, 0.0, 0)));
        assert!(
            out.last().unwrap().link.unwrap().across_reset,
            "reboot bridged"
        );
        // The map's clock runs on through the reboot: 0.1 s after it is just after 5.1 s.
        let t = out.last().unwrap().odom.time_s;
        assert!(t > 5.1 && t < 5.11, "{t}");
        assert!((k.map_time(0.5) - (t + 0.4)).abs() < 1e-9);
        let mut failed = sample(0.2, 0.0, 0.0, 0.0, 0);
        failed.quality = OdometryQuality::Failed;
        assert_eq!(
            k.push(&failed),
            SampleOutcome::Dropped(SampleDrop::EstimatorFailed)
        );
    }

    #[test]
    fn interpolation_between_samples() {
        let mut k = kf();
        k.push(&sample(0.0, 0.0, 0.0, 3.1, 0));
        k.push(&sample(1.0, 2.0, 0.0, -3.1, 0));
        let p = k.pose_at(0.5).unwrap();
        assert!((p.pose.p_world.x - 1.0).abs() < 1e-12);
        // Yaw interpolates across ±π the short way.
        assert!((p.pose.yaw_rad.abs() - std::f64::consts::PI).abs() < 1e-9);
        assert!(k.pose_at(1.5).is_none());
        assert!(k.pose_at(-0.5).is_none());
    }
}

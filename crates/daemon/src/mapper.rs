//! The map: keyframes and detections become factors, the online smoother keeps the estimate, and
//! the map → odometry correction follows from the latest keyframe (docs/design.md §7). Pure: no
//! clock, no I/O; the caller times it and runs it off the link's task.

use std::collections::BTreeMap;

use nalgebra::{Matrix3, Vector3};

use super::DaemonError;
use super::config::{CameraConfig, KeyframeConfig, NoiseConfig};
use super::keyframer::{Keyframe, Keyframer, OdomPose, SampleDrop, SampleOutcome};
use sightline_core::estimation::factor::{Factor, NoiseModel};
use sightline_core::estimation::factors::{RangeAzEl, between_uav, prior, range_azimuth_elevation};
use sightline_core::estimation::geometry::{CameraExtrinsic, Rot3};
use sightline_core::estimation::smoother::{Smoother, SmootherParams, UpdateReport};
use sightline_core::estimation::{Key, Point3, UavPose, Values};
use sightline_core::perception::LosStore;
use sightline_core::planning::{
    Belief, Candidate, MarginalSource, PlanReport, Planner, PlannerParams,
};
use sightline_mavlink::adapter::{Detection, DetectionFrame, OdometrySample};

/// At most this many detections wait for their keyframe; a burst beyond it drops the oldest.
pub const MAX_PENDING_DETECTIONS: usize = 1024;

/// The farthest a candidate may start from the vehicle (m): its straight lead-in is planned
/// step by step, and a library is local to its map (found by fuzzing: an ODOMETRY 8,450 km out
/// made one planning cycle take seconds).
pub const MAX_LEAD_IN_M: f64 = 10_000.0;

/// Before planning, the map is settled one whole-graph Gauss-Newton iteration at a time until an
/// iteration lowers chi2 by less than this fraction of it. Near the optimum each iteration's
/// decrease is roughly the square of the last one's (at 5,000 keyframes: 4e-2, 5e-5, 3e-10), so
/// what is left after a step this small is far below anything a plan can tell apart, and the
/// iterations that would only confirm the optimum to
/// [`SETTLE_TOLERANCE`](sightline_core::estimation::smoother::SETTLE_TOLERANCE) (one factorisation of
/// the whole graph each) are not paid for while the vehicle waits for its mission. `bench
/// daemon` measures the chi2 left against a full settle.
pub const PLAN_SETTLE_DECREASE: f64 = 1e-4;

/// The smoother's joint marginals at its estimate, built when the planner asks for them (every
/// factor linearised in parallel, one block ordering): the planner asks once, side by side with
/// gathering the preserved lines of sight, so the two overlap.
struct OnDemand<'a>(&'a Smoother);

impl MarginalSource for OnDemand<'_> {
    fn joint_covariance(
        &self,
        keys: &[Key],
    ) -> Result<nalgebra::DMatrix<f64>, sightline_core::estimation::EstimationError> {
        self.0.marginals()?.joint_covariance(keys)
    }
}

/// Why a detection or a sample was not used.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DropReason {
    /// An odometry sample not newer than the previous one.
    OdometryNotNewer,
    /// An odometry sample whose estimator reports failure.
    OdometryFailed,
    /// A detection before the first keyframe.
    DetectionBeforeMap,
    /// A detection older than the oldest keyframe.
    DetectionOlderThanMap,
    /// A detection without a range (bearing-only detections cannot start a landmark here).
    DetectionWithoutRange,
    /// No odometry at the detection's time to bring it to its keyframe (outside the buffer).
    DetectionNoOdometry,
    /// The detection and its nearest keyframe lie in different odometry segments.
    DetectionAcrossReset,
    /// The detection puts the landmark at the camera centre or straight above or below it.
    DetectionDegenerate,
    /// More detections waited than [`MAX_PENDING_DETECTIONS`].
    DetectionBurst,
    /// The smoother refused the detections of a keyframe (they were dropped, the keyframe kept).
    DetectionRejectedBySmoother,
}

/// A map → odometry correction `T_odom_map` (yaw about up, then translation).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Correction {
    /// Rotation about up (rad).
    pub yaw_rad: f64,
    /// Translation (m).
    pub t_m: Vector3<f64>,
}

impl Correction {
    /// The identity.
    pub fn identity() -> Self {
        Correction {
            yaw_rad: 0.0,
            t_m: Vector3::zeros(),
        }
    }

    /// The correction that maps `estimated` (map frame) onto `odometry` (odometry frame).
    pub fn between(estimated: &UavPose, odometry: &UavPose) -> Self {
        let yaw_rad = sightline_core::estimation::wrap_angle(odometry.yaw_rad - estimated.yaw_rad);
        let t_m = odometry.p_world - rz_matrix(yaw_rad) * estimated.p_world;
        Correction { yaw_rad, t_m }
    }

    /// A map-frame point in the odometry frame.
    pub fn map_to_odom(&self, p_map: &Vector3<f64>) -> Vector3<f64> {
        rz_matrix(self.yaw_rad) * p_map + self.t_m
    }

    /// An odometry-frame point in the map frame.
    pub fn odom_to_map(&self, p_odom: &Vector3<f64>) -> Vector3<f64> {
        rz_matrix(self.yaw_rad).transpose() * (p_odom - self.t_m)
    }
}

/// What one keyframe did to the map.
#[derive(Clone, Debug, PartialEq)]
pub struct KeyframeUpdate {
    /// The keyframe's index.
    pub index: u64,
    /// Vehicle time (s).
    pub time_s: f64,
    /// Observations added with it.
    pub observations: usize,
    /// Landmarks it started.
    pub new_landmarks: usize,
    /// The smoother's report.
    pub report: UpdateReport,
    /// The settle slice run right after the update, when the smoother said one was due
    /// ([`Smoother::slice_due`]: deferred work, or periodically by work, so the estimate does
    /// not drift from the optimum between plans by what the bookkept remainder misses).
    pub slice: Option<UpdateReport>,
}

/// The map.
#[derive(Debug)]
pub struct Mapper {
    keyframer: Keyframer,
    smoother: Smoother,
    noise: NoiseConfig,
    extrinsic: CameraExtrinsic,
    max_age_s: f64,
    /// Odometry pose of each keyframe, by index.
    keyframes: Vec<OdomPose>,
    pending: Vec<Detection>,
    /// Track id → landmark key.
    landmarks: BTreeMap<u32, Key>,
    preserved: LosStore,
    drops: BTreeMap<DropReason, u64>,
}

/// Rotation about up by `yaw_rad`.
fn rz_matrix(yaw_rad: f64) -> Matrix3<f64> {
    let (s, c) = yaw_rad.sin_cos();
    Matrix3::new(c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
}

fn pose_key(index: u64) -> Key {
    Key::pose(index)
}

impl Mapper {
    /// An empty map.
    pub fn new(
        keyframes: KeyframeConfig,
        noise: NoiseConfig,
        camera: &CameraConfig,
        smoother: SmootherParams,
    ) -> Self {
        let extrinsic = CameraExtrinsic::forward_pitched_down(
            Vector3::from(camera.t_body_cam_m),
            camera.tilt_down_deg.to_radians(),
        );
        Mapper {
            max_age_s: keyframes.detection_max_age_s,
            keyframer: Keyframer::new(keyframes, noise.clone(), camera.stabilised),
            smoother: Smoother::new(smoother),
            noise,
            extrinsic,
            keyframes: Vec::new(),
            pending: Vec::new(),
            landmarks: BTreeMap::new(),
            preserved: LosStore::new(),
            drops: BTreeMap::new(),
        }
    }

    fn drop_one(&mut self, r: DropReason) {
        *self.drops.entry(r).or_insert(0) += 1;
    }

    /// Counts of everything dropped, by reason.
    pub fn drops(&self) -> &BTreeMap<DropReason, u64> {
        &self.drops
    }

    /// Keyframes so far.
    pub fn num_keyframes(&self) -> usize {
        self.keyframes.len()
    }

    /// Landmarks so far.
    pub fn num_landmarks(&self) -> usize {
        self.landmarks.len()
    }

    /// The smoother (estimate, factors, chi2).
    pub fn smoother(&self) -> &Smoother {
        &self.smoother
    }

    /// Every observation's (keyframe, landmark) pair: the preserved lines of sight.
    pub fn preserved(&self) -> &LosStore {
        &self.preserved
    }

    /// The latest keyframe's key.
    pub fn current_pose_key(&self) -> Option<Key> {
        self.keyframes
            .len()
            .checked_sub(1)
            .map(|i| pose_key(i as u64))
    }

    /// The latest keyframe's estimate and odometry pose.
    pub fn latest(&self) -> Option<(UavPose, OdomPose)> {
        let i = self.keyframes.len().checked_sub(1)?;
        let est = *self
            .smoother
            .estimate()
            .get::<UavPose>(pose_key(i as u64))
            .ok()?;
        Some((est, self.keyframes[i]))
    }

    /// `T_odom_map` from the latest keyframe (odometry pose ⊖ estimated pose); identity before
    /// the first keyframe.
    pub fn correction(&self) -> Correction {
        self.latest()
            .map(|(est, odom)| Correction::between(&est, &odom.pose))
            .unwrap_or_else(Correction::identity)
    }

    /// Position covariance (ENU, m²) of the latest keyframe.
    pub fn current_position_covariance(&mut self) -> Result<Matrix3<f64>, DaemonError> {
        let key = self.current_pose_key().ok_or(DaemonError::NoMap)?;
        self.position_covariance(key)
    }

    /// Position covariance (ENU, m²) of keyframe `key` from the smoother's marginals.
    pub fn position_covariance(&mut self, key: Key) -> Result<Matrix3<f64>, DaemonError> {
        let c = self.smoother.marginal_covariance(key)?;
        Ok(Matrix3::from_fn(|i, j| c[(i, j)]))
    }

    /// Takes one odometry sample; returns the keyframes it made, with the smoother's reports.
    pub fn on_odometry(&mut self, s: &OdometrySample) -> Result<Vec<KeyframeUpdate>, DaemonError> {
        let kfs = match self.keyframer.push(s) {
            SampleOutcome::Used => return Ok(Vec::new()),
            SampleOutcome::Dropped(SampleDrop::NotNewer) => {
                self.drop_one(DropReason::OdometryNotNewer);
                return Ok(Vec::new());
            }
            SampleOutcome::Dropped(SampleDrop::EstimatorFailed) => {
                self.drop_one(DropReason::OdometryFailed);
                return Ok(Vec::new());
            }
            SampleOutcome::Keyframes(k) => k,
        };
        let mut out = Vec::with_capacity(kfs.len());
        for kf in kfs {
            out.push(self.add_keyframe(kf)?);
        }
        Ok(out)
    }

    /// Takes one detection: attached now if its keyframe exists, else when the next keyframe
    /// comes. Returns the update when it was attached at once.
    pub fn on_detection(
        &mut self,
        mut d: Detection,
    ) -> Result<Option<KeyframeUpdate>, DaemonError> {
        d.time_s = self.keyframer.map_time(d.time_s);
        if d.range_m.is_none() {
            self.drop_one(DropReason::DetectionWithoutRange);
            return Ok(None);
        }
        let Some(first) = self.keyframes.first() else {
            self.drop_one(DropReason::DetectionBeforeMap);
            return Ok(None);
        };
        if d.time_s < first.time_s {
            self.drop_one(DropReason::DetectionOlderThanMap);
            return Ok(None);
        }
        let last = self.keyframes[self.keyframes.len() - 1];
        if d.time_s > last.time_s {
            if self.pending.len() >= MAX_PENDING_DETECTIONS {
                self.pending.remove(0);
                self.drop_one(DropReason::DetectionBurst);
            }
            self.pending.push(d);
            return Ok(None);
        }
        // A late detection: its keyframe is already in the map.
        let mut values = Values::new();
        let mut factors: Vec<Box<dyn Factor>> = Vec::new();
        let mut pairs = Vec::new();
        self.attach(&d, &mut factors, &mut values, &mut pairs);
        if factors.is_empty() {
            return Ok(None);
        }
        let n = factors.len();
        let new_landmarks = values.len();
        match self.smoother.update(factors, values) {
            Ok(report) => {
                self.commit(&pairs);
                Ok(Some(KeyframeUpdate {
                    index: (self.keyframes.len() - 1) as u64,
                    time_s: d.time_s,
                    observations: n,
                    new_landmarks,
                    report,
                    slice: self.slice_if_due(),
                }))
            }
            Err(_) => {
                self.drop_one(DropReason::DetectionRejectedBySmoother);
                Ok(None)
            }
        }
    }

    fn noise_for(&self, d: &Detection) -> Result<NoiseModel, DaemonError> {
        if let Some(c) = d.covariance
            && c.diagonal().iter().all(|v| v.is_finite() && *v > 0.0)
            && let Ok(n) =
                NoiseModel::from_covariance(nalgebra::DMatrix::from_fn(3, 3, |i, j| c[(i, j)]))
        {
            return Ok(n);
        }
        Ok(NoiseModel::diagonal(&[
            self.noise.range_sigma_m,
            self.noise.azimuth_sigma_deg.to_radians(),
            self.noise.elevation_sigma_deg.to_radians(),
        ])?)
    }

    /// The keyframe nearest in time to `t`.
    fn nearest_keyframe(&self, t: f64) -> usize {
        let i = self.keyframes.partition_point(|k| k.time_s < t);
        if i == 0 {
            return 0;
        }
        if i >= self.keyframes.len() {
            return self.keyframes.len() - 1;
        }
        if (self.keyframes[i].time_s - t) < (t - self.keyframes[i - 1].time_s) {
            i
        } else {
            i - 1
        }
    }

    fn pose_value(&self, key: Key, values: &Values) -> Option<UavPose> {
        values
            .get::<UavPose>(key)
            .or_else(|_| self.smoother.estimate().get::<UavPose>(key))
            .ok()
            .copied()
    }

    /// Turns `d` into an observation factor on its nearest keyframe (motion-compensated with the
    /// odometry between the detection's time and the keyframe's), plus the landmark's initial
    /// value when its track is new.
    fn attach(
        &mut self,
        d: &Detection,
        factors: &mut Vec<Box<dyn Factor>>,
        values: &mut Values,
        pairs: &mut Vec<(Key, u32)>,
    ) {
        let ki = self.nearest_keyframe(d.time_s);
        let kf = self.keyframes[ki];
        let at_det = if (kf.time_s - d.time_s).abs() < 1e-9 {
            Some(kf)
        } else {
            self.keyframer.pose_at(d.time_s)
        };
        let Some(at_det) = at_det else {
            self.drop_one(DropReason::DetectionNoOdometry);
            return;
        };
        if at_det.segment != kf.segment {
            self.drop_one(DropReason::DetectionAcrossReset);
            return;
        }
        let extrinsic = match d.frame {
            DetectionFrame::Camera => self.extrinsic,
            DetectionFrame::Body => CameraExtrinsic::identity(),
        };
        let range = d.range_m.unwrap_or(0.0);
        let (ce, se) = (d.elevation_rad.cos(), d.elevation_rad.sin());
        let p_cam = Vector3::new(ce * d.azimuth_rad.cos(), ce * d.azimuth_rad.sin(), se) * range;
        let p_body = extrinsic.r_body_cam * p_cam + extrinsic.t_body_cam;
        let r_det: Rot3 = at_det.pose.r_world_body();
        let p_odom = r_det * p_body + at_det.pose.p_world;
        let p_cam_kf = extrinsic.to_camera(&kf.pose.r_world_body(), &kf.pose.p_world, &p_odom);
        let Some(z) = RangeAzEl::of_point(&p_cam_kf) else {
            self.drop_one(DropReason::DetectionDegenerate);
            return;
        };
        let Ok(noise) = self.noise_for(d) else {
            self.drop_one(DropReason::DetectionDegenerate);
            return;
        };
        let pose = pose_key(ki as u64);
        let (landmark, is_new) = match self.landmarks.get(&d.track_id) {
            Some(k) => (*k, false),
            None => (Key::landmark(u64::from(d.track_id)), true),
        };
        if is_new && !values.contains(landmark) {
            let Some(est) = self.pose_value(pose, values) else {
                self.drop_one(DropReason::DetectionNoOdometry);
                return;
            };
            // The measurement in the keyframe's camera, through its estimated pose.
            let p_body_kf = extrinsic.r_body_cam * p_cam_kf + extrinsic.t_body_cam;
            values.insert(
                landmark,
                Point3(est.p_world + est.r_world_body() * p_body_kf),
            );
        }
        match range_azimuth_elevation(pose, landmark, z, extrinsic, noise) {
            Ok(f) => {
                factors.push(Box::new(f));
                pairs.push((pose, d.track_id));
            }
            Err(_) => self.drop_one(DropReason::DetectionDegenerate),
        }
    }

    fn commit(&mut self, pairs: &[(Key, u32)]) {
        for &(pose, track) in pairs {
            let landmark = *self
                .landmarks
                .entry(track)
                .or_insert(Key::landmark(u64::from(track)));
            self.preserved.add(pose, landmark);
        }
    }

    fn add_keyframe(&mut self, kf: Keyframe) -> Result<KeyframeUpdate, DaemonError> {
        let key = pose_key(kf.index);
        let init = match kf.link {
            None => kf.odom.pose,
            Some(link) => {
                let prev = *self
                    .smoother
                    .estimate()
                    .get::<UavPose>(pose_key(link.from))?;
                let mut init = prev.compose(&link.delta);
                init.roll_rad = kf.odom.pose.roll_rad;
                init.pitch_rad = kf.odom.pose.pitch_rad;
                init
            }
        };
        let mut values = Values::new();
        values.insert(key, init);
        let base = self.keyframe_factors(&kf)?;
        self.keyframes.push(kf.odom);
        // Detections up to this keyframe's time go to their nearest keyframe.
        let (ready, later): (Vec<_>, Vec<_>) = std::mem::take(&mut self.pending)
            .into_iter()
            .partition(|d| d.time_s <= kf.odom.time_s);
        self.pending = later;
        let pose_only = values.clone();
        let mut factors = base;
        let mut pairs = Vec::new();
        for d in &ready {
            if d.time_s < kf.odom.time_s - self.max_age_s {
                self.drop_one(DropReason::DetectionNoOdometry);
                continue;
            }
            self.attach(d, &mut factors, &mut values, &mut pairs);
        }
        let observations = factors.len() - 1;
        let new_landmarks = values.len() - 1;
        // Factors are boxed trait objects without Clone: on a refusal rebuild the keyframe's
        // own factor and retry without the detections.
        match self.smoother.update(factors, values) {
            Ok(report) => {
                self.commit(&pairs);
                Ok(KeyframeUpdate {
                    index: kf.index,
                    time_s: kf.odom.time_s,
                    observations,
                    new_landmarks,
                    report,
                    slice: self.slice_if_due(),
                })
            }
            Err(_) if observations > 0 => {
                for _ in 0..observations {
                    self.drop_one(DropReason::DetectionRejectedBySmoother);
                }
                let factors = self.keyframe_factors(&kf)?;
                let report = self.smoother.update(factors, pose_only).inspect_err(|_| {
                    self.keyframes.pop();
                })?;
                Ok(KeyframeUpdate {
                    index: kf.index,
                    time_s: kf.odom.time_s,
                    observations: 0,
                    new_landmarks: 0,
                    report,
                    slice: self.slice_if_due(),
                })
            }
            Err(e) => {
                self.keyframes.pop();
                Err(e.into())
            }
        }
    }

    fn keyframe_factors(&self, kf: &Keyframe) -> Result<Vec<Box<dyn Factor>>, DaemonError> {
        let key = pose_key(kf.index);
        Ok(match kf.link {
            None => {
                let n = &self.noise;
                let noise = NoiseModel::diagonal(&[
                    n.prior_sigma_m,
                    n.prior_sigma_m,
                    n.prior_sigma_m,
                    n.prior_sigma_yaw_deg.to_radians(),
                ])?;
                vec![Box::new(prior(key, kf.odom.pose, noise)?)]
            }
            Some(link) => {
                let noise = NoiseModel::diagonal(&link.sigmas)?;
                vec![Box::new(between_uav(
                    pose_key(link.from),
                    key,
                    link.delta,
                    noise,
                )?)]
            }
        })
    }

    /// One settle slice if the smoother says one is due. In the pipeline, right after the
    /// update (not when the input queue is idle): deterministic, so a replay of the same inputs
    /// slices at the same keyframes. A slice that fails leaves the map as it was; the smoother
    /// counts it as run, so the next one comes a period later, not after every keyframe.
    fn slice_if_due(&mut self) -> Option<UpdateReport> {
        if !self.smoother.slice_due() {
            return None;
        }
        self.smoother.settle_slice(1).ok().map(|p| p.report)
    }

    /// The full settle: the batch optimum to the smoother's tolerance.
    pub fn settle(&mut self) -> Result<UpdateReport, DaemonError> {
        Ok(self.smoother.settle()?)
    }

    /// The settle before planning: whole-graph Gauss-Newton iterations (settle slices) until
    /// one lowers chi2 by less than [`PLAN_SETTLE_DECREASE`] of it or the settle is done; a
    /// slice that does not lower chi2 (Gauss-Newton stalled), or more slices than the
    /// smoother's iteration limit, hand over to the full [`Smoother::settle`], which finishes
    /// with Levenberg-Marquardt.
    pub fn settle_for_planning(&mut self) -> Result<UpdateReport, DaemonError> {
        let limit = self.smoother.params().max_iterations.max(1);
        let mut total: Option<UpdateReport> = None;
        for _ in 0..limit {
            let slice = self.smoother.settle_slice(1)?;
            let r = slice.report;
            let decrease = r.chi2_before - r.chi2_after;
            let total = match &mut total {
                None => total.insert(r.clone()),
                Some(t) => {
                    t.absorb(&r);
                    t
                }
            };
            if slice.done {
                return Ok(total.clone());
            }
            if decrease.is_nan() || decrease <= 0.0 {
                break;
            }
            if decrease < PLAN_SETTLE_DECREASE * r.chi2_after.abs().max(f64::MIN_POSITIVE) {
                return Ok(total.clone());
            }
        }
        // Stalled or slow: the full settle.
        let full = self.smoother.settle()?;
        Ok(match total {
            None => full,
            Some(mut t) => {
                t.absorb(&full);
                t
            }
        })
    }

    /// The settle before planning ([`Self::settle_for_planning`]), then the planner over
    /// `candidates` from the latest keyframe towards `goal_map`, with the joint marginals of
    /// the settled map.
    pub fn plan(
        &mut self,
        candidates: &[Candidate],
        goal_map: Vector3<f64>,
        params: &PlannerParams,
    ) -> Result<(UpdateReport, PlanReport), DaemonError> {
        let current = self.current_pose_key().ok_or(DaemonError::NoMap)?;
        if self.landmarks.is_empty() {
            return Err(DaemonError::NoMap);
        }
        let settle = self.settle_for_planning()?;
        // From the settled estimate: the start the planner expands every candidate from.
        if let Ok(here) = self.smoother.estimate().get::<UavPose>(current) {
            for c in candidates {
                if let Some(w) = c.waypoints.first() {
                    let d = (Vector3::from(*w) - here.p_world).norm();
                    if d.is_nan() || d > MAX_LEAD_IN_M {
                        return Err(DaemonError::FarFromLibrary {
                            candidate: c.name.clone(),
                            distance_m: d,
                            max_m: MAX_LEAD_IN_M,
                        });
                    }
                }
            }
        }
        let values = self.smoother.estimate();
        let belief = Belief {
            estimate: values,
            current_pose: current,
            preserved: &self.preserved,
            marginals: &OnDemand(&self.smoother),
        };
        let report = Planner::plan(&belief, candidates, goal_map, params)?;
        Ok((settle, report))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{CameraConfig, KeyframeConfig, NoiseConfig};
    use crate::keyframer::tests::sample;

    fn mapper_with_keyframes() -> Mapper {
        let mut m = Mapper::new(
            KeyframeConfig::default(),
            NoiseConfig::default(),
            &CameraConfig::default(),
            SmootherParams::default(),
        );
        for i in 0..10 {
            m.on_odometry(&sample(f64::from(i), 2.0 * f64::from(i), 0.0, 0.0, 0))
                .unwrap();
        }
        m
    }

    fn detection(t: f64, covariance: Option<Matrix3<f64>>) -> Detection {
        Detection {
            time_s: t,
            track_id: 7,
            camera_id: 0,
            frame: DetectionFrame::Camera,
            range_m: Some(20.0),
            azimuth_rad: 0.1,
            elevation_rad: -0.3,
            covariance,
            p_frame_m: None,
            quality_percent: None,
        }
    }

    #[test]
    fn a_detection_at_the_camera_centre_is_dropped_and_the_map_is_kept() {
        let mut m = mapper_with_keyframes();
        m.on_detection(detection(3.0, None)).unwrap();
        let before = m.smoother().estimate().clone();
        // A new track at range 0: its landmark would sit at the camera centre, where bearing
        // and elevation have no derivative (an indefinite, rank-deficient system).
        let mut d = detection(4.0, None);
        d.track_id = 8;
        d.range_m = Some(0.0);
        assert_eq!(m.on_detection(d).unwrap().map(|u| u.observations), None);
        let dropped: u64 = [
            DropReason::DetectionDegenerate,
            DropReason::DetectionRejectedBySmoother,
        ]
        .iter()
        .filter_map(|r| m.drops().get(r))
        .sum();
        assert_eq!(dropped, 1, "{:?}", m.drops());
        assert_eq!(m.smoother().estimate(), &before, "the map is unchanged");
        assert!(!m.smoother().estimate().contains(Key::landmark(8)));
    }

    #[test]
    fn a_burst_of_detections_ahead_of_the_odometry_keeps_the_newest_and_counts_the_rest() {
        let mut m = mapper_with_keyframes();
        for i in 0..MAX_PENDING_DETECTIONS + 10 {
            let mut d = detection(20.0 + i as f64 * 1e-3, None);
            d.track_id = 100 + i as u32;
            assert!(
                m.on_detection(d).unwrap().is_none(),
                "waits for its keyframe"
            );
        }
        assert_eq!(m.drops().get(&DropReason::DetectionBurst), Some(&10));
        assert_eq!(m.pending.len(), MAX_PENDING_DETECTIONS);
        assert_eq!(m.pending[0].track_id, 110, "the oldest went first");
    }

    #[test]
    fn a_library_far_from_the_vehicle_is_refused_before_planning() {
        let mut m = mapper_with_keyframes();
        m.on_detection(detection(3.0, None)).unwrap();
        let params = sightline_core::planning::default_planner_params();
        let near = Candidate::from_waypoints("near", vec![[30.0, 0.0, 10.0]]);
        let far = Candidate::from_waypoints("far", vec![[8.45e6, 0.0, 10.0]]);
        let e = m
            .plan(&[near, far], Vector3::new(50.0, 0.0, 10.0), &params)
            .unwrap_err();
        assert!(
            matches!(&e, DaemonError::FarFromLibrary { candidate, .. } if candidate == "far"),
            "{e}"
        );
        assert!(e.to_string().contains("8449982 m"), "{e}");
    }

    #[test]
    fn an_indefinite_detection_covariance_falls_back_to_the_configured_sigmas() {
        let indefinite = Matrix3::new(0.25, 1.0, 0.0, 1.0, 0.25, 0.0, 0.0, 0.0, 1e-4);
        assert!(indefinite.symmetric_eigenvalues().min() < 0.0);
        let mut m = mapper_with_keyframes();
        let fallback = m.noise_for(&detection(3.0, Some(indefinite))).unwrap();
        let configured = m.noise_for(&detection(3.0, None)).unwrap();
        assert_eq!(fallback, configured);
        // And the detection is used, not dropped.
        let u = m.on_detection(detection(3.0, Some(indefinite))).unwrap();
        assert_eq!(u.map(|u| u.observations), Some(1));
        assert!(m.drops().is_empty(), "{:?}", m.drops());
        let l = m
            .smoother()
            .estimate()
            .get::<sightline_core::estimation::Point3>(Key::landmark(7))
            .unwrap();
        assert!(l.0.iter().all(|x| x.is_finite()), "{l:?}");
    }

    #[test]
    fn the_settle_before_planning_ends_where_the_full_settle_ends() {
        // A loop whose one landmark, seen at the start and again at the end from the same
        // relative place, disagrees with the drifting odometry: the online smoother leaves work
        // for the settle.
        let mut m = Mapper::new(
            KeyframeConfig::default(),
            NoiseConfig::default(),
            &CameraConfig::default(),
            SmootherParams::online_flight(),
        );
        let (mut t, mut x, mut y) = (0.0, 0.0, 0.0);
        let side = 20;
        for (dx, dy, yaw) in [
            (2.0, 0.0, 0.0),
            (0.0, 2.0, 1.5),
            (-2.0, 0.0, 3.1),
            (0.0, -2.0, -1.6),
        ] {
            for _ in 0..side {
                (x, y) = (x + dx * 1.01, y + dy);
                m.on_odometry(&sample(t, x, y, yaw, 0)).unwrap();
                if t < 3.5 || t > 4.0 * f64::from(side) - 3.5 {
                    m.on_detection(detection(t, None)).unwrap();
                }
                t += 1.0;
            }
        }
        let planned = m.settle_for_planning().unwrap();
        let chi2_planned = m.smoother().chi2();
        let full = m.settle().unwrap();
        assert!(planned.iterations >= 1, "{planned:?}");
        let left = (chi2_planned - full.chi2_after) / full.chi2_after;
        assert!(
            left.abs() < 1e-6,
            "left {left:e}: {planned:?} then {full:?}"
        );
    }
}

//! The γ decision of docs/design.md §3: in view, in range, and (viewpoint modes) re-identified.

use nalgebra::Vector3;

use super::camera::{Camera, CameraFrame, CameraMeasurement};
use super::los::{Los, LosDirection};
use super::{PerceptionError, check};
use crate::estimation::{UavPose, wrap_angle};

/// How γ is decided.
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum IdentificationMode {
    /// In view and in range only: classic BSP, the thesis' baseline.
    Ideal,
    /// In view, in range, and inside the hard cone of identification around a preserved LOS.
    Viewpoint,
    /// In view, in range, and re-identified with a probability that falls off smoothly with the
    /// angular distance to the nearest preserved LOS (beyond the thesis).
    ViewpointSoft,
}

impl std::str::FromStr for IdentificationMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "ideal" => Ok(Self::Ideal),
            "viewpoint" => Ok(Self::Viewpoint),
            "viewpoint-soft" => Ok(Self::ViewpointSoft),
            _ => Err(format!(
                "unknown identification mode {s:?}: expected ideal, viewpoint or viewpoint-soft"
            )),
        }
    }
}

/// The angular distance used by the cone test.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ConeMetric {
    /// The thesis' split test: `max(|wrap(λ_H − λ_H,s)|, |λ_V − λ_V,s|)` (inside iff both < r_IMP).
    Split,
    /// The angle between the two LOS unit vectors.
    Cone3d,
}

/// The optional scale-change term of the soft model: identification also fails when the range
/// ratio `max(r/r_s, r_s/r)` exceeds `max_ratio` (logistic of width `width` in the ratio).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RangeRatio {
    /// Largest range ratio at which a match is still likely (e.g. 2).
    pub max_ratio: f64,
    /// Width of the logistic in the ratio; 0 = a hard limit.
    pub width: f64,
}

/// Re-identification parameters. Defaults: `viewpoint`, split test, r_IMP 35°, τ 3°.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReidParams {
    /// Mode.
    pub mode: IdentificationMode,
    /// Angular distance of the cone test.
    pub metric: ConeMetric,
    /// Half-angle of the cone of identification, degrees.
    pub r_imp_deg: f64,
    /// Soft mode: width τ of the logistic around r_IMP, degrees (0 = the hard cone).
    pub soft_width_deg: f64,
    /// Soft mode: optional range-ratio (scale change) term.
    pub range_ratio: Option<RangeRatio>,
}

impl Default for ReidParams {
    fn default() -> Self {
        ReidParams {
            mode: IdentificationMode::Viewpoint,
            metric: ConeMetric::Split,
            r_imp_deg: 35.0,
            soft_width_deg: 3.0,
            range_ratio: None,
        }
    }
}

impl ReidParams {
    /// Checks every field; the error names the field and the value.
    pub fn validate(&self) -> Result<(), PerceptionError> {
        check(
            "reid.r_imp_deg",
            self.r_imp_deg,
            self.r_imp_deg > 0.0 && self.r_imp_deg <= 180.0,
            "must be in (0, 180]",
        )?;
        check(
            "reid.soft_width_deg",
            self.soft_width_deg,
            self.soft_width_deg >= 0.0,
            "must be >= 0",
        )?;
        if let Some(rr) = self.range_ratio {
            check(
                "reid.range_ratio.max_ratio",
                rr.max_ratio,
                rr.max_ratio >= 1.0,
                "must be >= 1",
            )?;
            check(
                "reid.range_ratio.width",
                rr.width,
                rr.width >= 0.0,
                "must be >= 0",
            )?;
        }
        Ok(())
    }

    /// The split cone of these parameters, for [`SplitCone::contains`].
    pub fn split_cone(&self) -> SplitCone {
        SplitCone::new(self.r_imp_deg)
    }

    /// Angular distance between two LOS under the configured metric, radians.
    pub fn angular_distance(&self, a: &Los, b: &Los) -> f64 {
        match self.metric {
            ConeMetric::Split => wrap_angle(a.horizontal_rad - b.horizontal_rad)
                .abs()
                .max((a.vertical_rad - b.vertical_rad).abs()),
            ConeMetric::Cone3d => {
                let (u, v) = (a.unit(), b.unit());
                // atan2 of |u×v| and u·v is accurate at small and large angles alike.
                u.cross(&v).norm().atan2(u.dot(&v))
            }
        }
    }

    /// The probability that an in-view, in-range observation along `los` is re-identified
    /// against `preserved`: 1 in `ideal`; 0 or 1 (strict cone) in `viewpoint`; the soft model's
    /// maximum over the preserved LOS in `viewpoint-soft`. No preserved LOS → 0 (except `ideal`).
    pub fn p_reidentified(&self, los: &Los, preserved: &[Los]) -> f64 {
        self.p_reidentified_in(los, &[preserved])
    }

    /// [`Self::p_reidentified`] against the union of several lists of preserved LOS (the SLAM
    /// history's and the plan's own).
    pub fn p_reidentified_in(&self, los: &Los, preserved: &[&[Los]]) -> f64 {
        let r_imp = self.r_imp_deg.to_radians();
        let all = || preserved.iter().flat_map(|s| s.iter());
        match self.mode {
            IdentificationMode::Ideal => 1.0,
            IdentificationMode::Viewpoint => {
                let hit = match self.metric {
                    // The hot loop of the γ pass: the split test without calls.
                    ConeMetric::Split => all().any(|s| {
                        let mut dh = los.horizontal_rad - s.horizontal_rad;
                        if dh > std::f64::consts::PI {
                            dh -= std::f64::consts::TAU;
                        } else if dh <= -std::f64::consts::PI {
                            dh += std::f64::consts::TAU;
                        }
                        dh.abs() < r_imp && (los.vertical_rad - s.vertical_rad).abs() < r_imp
                    }),
                    ConeMetric::Cone3d => all().any(|s| self.angular_distance(los, s) < r_imp),
                };
                if hit { 1.0 } else { 0.0 }
            }
            IdentificationMode::ViewpointSoft => {
                let tau = self.soft_width_deg.to_radians();
                all()
                    .map(|s| {
                        let pa = logistic(r_imp - self.angular_distance(los, s), tau);
                        let ps = match self.range_ratio {
                            Some(rr) => {
                                let ratio = (los.range_m / s.range_m).max(s.range_m / los.range_m);
                                logistic(rr.max_ratio - ratio, rr.width)
                            }
                            None => 1.0,
                        };
                        pa * ps
                    })
                    .fold(0.0, f64::max)
            }
        }
    }
}

/// How close (in cosine) a fast comparison may come to its threshold before the exact angle test
/// decides instead. Rounding moves the cosines and the angles by ~1e-15; the band is far wider, so
/// outside it both tests agree, and inside it the angle test is the answer.
pub(crate) const COSINE_BAND: f64 = 1e-12;

/// Decides `c > threshold` from `d = c − threshold` (scaled by `scale`), or `None` when `d` is
/// within the band or not a number.
#[inline]
pub(crate) fn decided(d: f64, scale: f64) -> Option<bool> {
    let band = COSINE_BAND * scale;
    if d > band {
        Some(true)
    } else if d < -band {
        Some(false)
    } else {
        None
    }
}

/// The split cone test of `viewpoint` mode (`|wrap(λ_H − λ_H,s)| < r_IMP` and
/// `|λ_V − λ_V,s| < r_IMP`) on [`LosDirection`]s, with `cos r_IMP` precomputed: since both
/// differences lie in [−π, π] and r_IMP in (0, π], `|Δ| < r_IMP ⟺ cos Δ > cos r_IMP`, and
/// `cos Δ` is a dot product of the two unit 2-vectors. Within 1e-12 (in cosine) of the threshold
/// (and for degenerate directions) the angles decide, so the answer is the angle test's exactly.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SplitCone {
    r_imp_rad: f64,
    cos_r_imp: f64,
}

impl SplitCone {
    /// The cone of half-angle `r_imp_deg`.
    pub fn new(r_imp_deg: f64) -> Self {
        let r_imp_rad = r_imp_deg.to_radians();
        SplitCone {
            r_imp_rad,
            cos_r_imp: r_imp_rad.cos(),
        }
    }

    /// Whether `los` lies inside the cone around `preserved`.
    #[inline]
    pub fn contains(&self, los: &LosDirection, preserved: &LosDirection) -> bool {
        let (a, b) = (los, preserved);
        let ch = a.horizontal[0] * b.horizontal[0] + a.horizontal[1] * b.horizontal[1];
        let h = match decided(ch - self.cos_r_imp, 1.0) {
            Some(h) => h,
            None => {
                let mut dh = a.angles().horizontal_rad - b.angles().horizontal_rad;
                if dh > std::f64::consts::PI {
                    dh -= std::f64::consts::TAU;
                } else if dh <= -std::f64::consts::PI {
                    dh += std::f64::consts::TAU;
                }
                dh.abs() < self.r_imp_rad
            }
        };
        if !h {
            return false;
        }
        let cv = a.vertical[0] * b.vertical[0] + a.vertical[1] * b.vertical[1];
        match decided(cv - self.cos_r_imp, 1.0) {
            Some(v) => v,
            None => (a.angles().vertical_rad - b.angles().vertical_rad).abs() < self.r_imp_rad,
        }
    }

    /// Whether `los` lies inside the cone around any of the `preserved` LOS.
    pub fn contains_any(&self, los: &LosDirection, preserved: &[&[LosDirection]]) -> bool {
        preserved
            .iter()
            .any(|s| s.iter().any(|p| self.contains(los, p)))
    }
}

/// `1 / (1 + exp(−x/τ))`, with τ = 0 the step "x > 0" (strict, as the hard cone).
fn logistic(x: f64, tau: f64) -> f64 {
    if tau == 0.0 {
        return if x > 0.0 { 1.0 } else { 0.0 };
    }
    let t = x / tau;
    if t >= 0.0 {
        1.0 / (1.0 + (-t).exp())
    } else {
        t.exp() / (1.0 + t.exp())
    }
}

/// Why an observation is not acquired (γ = 0).
#[derive(
    Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum NotAcquired {
    /// Outside the camera's field of view (including behind it).
    OutOfView,
    /// In view but beyond the detection range.
    OutOfRange,
    /// In view and range, but no preserved LOS within the cone of identification.
    NotReidentified,
}

/// Everything known about one potential observation of one landmark from one pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Assessment {
    /// The camera-frame measurement, if the landmark is in view and in range.
    pub visible: Result<CameraMeasurement, NotAcquired>,
    /// World-frame LOS from the pose position to the landmark.
    pub los: Los,
    /// Probability of re-identification given visibility (0 when not visible).
    pub p_reidentified: f64,
}

impl Assessment {
    /// γ with its reason: hard modes decide by `p == 1`; the soft mode by a uniform draw `u`
    /// (`u < p`), or with `None`, by the most likely outcome (`p ≥ 0.5`).
    pub fn gamma(&self, u: Option<f64>) -> Result<(), NotAcquired> {
        self.visible?;
        let hit = match u {
            Some(u) => u < self.p_reidentified,
            None => self.p_reidentified >= 0.5,
        };
        if hit {
            Ok(())
        } else {
            Err(NotAcquired::NotReidentified)
        }
    }
}

/// Assesses landmark `l_world` from `pose` against its `preserved` LOS: range first, then the
/// field of view, then re-identification.
pub fn assess(
    params: &ReidParams,
    camera: &Camera,
    pose: &UavPose,
    l_world: &Vector3<f64>,
    preserved: &[Los],
) -> Assessment {
    assess_in(
        params,
        camera,
        &camera.frame(pose),
        &pose.p_world,
        l_world,
        &[preserved],
    )
}

/// [`assess`] with the camera frame computed once per pose, against several preserved lists.
pub fn assess_in(
    params: &ReidParams,
    camera: &Camera,
    frame: &CameraFrame,
    p_world_body: &Vector3<f64>,
    l_world: &Vector3<f64>,
    preserved: &[&[Los]],
) -> Assessment {
    let los = Los::between(p_world_body, l_world);
    let m = Camera::measure(&frame.to_camera(l_world));
    let visible = if !camera.in_range(&m) {
        Err(NotAcquired::OutOfRange)
    } else if !camera.in_view(&m) {
        Err(NotAcquired::OutOfView)
    } else {
        Ok(m)
    };
    let p_reidentified = if visible.is_ok() {
        params.p_reidentified_in(&los, preserved)
    } else {
        0.0
    };
    Assessment {
        visible,
        los,
        p_reidentified,
    }
}

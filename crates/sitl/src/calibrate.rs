//! Calibration of the planner's re-identification model against the real matcher
//! (docs/design.md §10): render a landmark from a reference view and from views turned by
//! Δazimuth and Δelevation and scaled by a range ratio, let SIFT + RANSAC decide against the
//! reference views of the landmark and of look-alike distractors, and measure
//! P(re-identified | Δ). Then fit what the planner reads: the hard r_IMP (where P falls to ½)
//! and the soft model's logistic width.

use std::fmt::Write as _;

use nalgebra::Vector3;
use serde::Serialize;
use sightline_core::scenario::svg::{Line, Plot, VLine};
use sightline_render::{BoxObject, CameraPose, Intrinsics, Renderer, Scene, SensorParams};
pub use sightline_vision::MatcherParams;
use sightline_vision::{ImageView, Matcher, TrackId, ViewStore};

use super::SitlError;
use super::appearance::DEFAULT_BOX_M;
use super::sift::matcher_region;

/// The grid and the samples of a calibration run.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibrationGrid {
    /// Azimuth changes from the reference view (deg).
    pub d_azimuth_deg: Vec<f64>,
    /// Elevation changes from the reference view (deg; the camera rises).
    pub d_elevation_deg: Vec<f64>,
    /// Query range over reference range.
    pub range_ratio: Vec<f64>,
    /// Reference views' azimuths around the box (deg; 0 looks at a face square on, 45 at a
    /// corner).
    pub reference_azimuth_deg: Vec<f64>,
    /// Reference views' elevation above the box's middle (deg).
    pub reference_elevation_deg: f64,
    /// Reference range to the box's middle (m).
    pub reference_range_m: f64,
    /// Seeds: each a different landmark (textures) and sensor noise.
    pub seeds: Vec<u64>,
    /// Look-alike landmarks (the same texture family) whose reference views are stored too, so
    /// that wrong matches can happen and are counted.
    pub distractors: u32,
}

impl CalibrationGrid {
    /// The full grid of `sightline calibrate`: Δazimuth 0–90° by 10°, Δelevation 0–60° by 15°,
    /// range ratio 0.5–2, two reference views, four seeds.
    pub fn full() -> Self {
        CalibrationGrid {
            d_azimuth_deg: (0..=9).map(|k| f64::from(k) * 10.0).collect(),
            d_elevation_deg: vec![0.0, 15.0, 30.0, 45.0, 60.0],
            range_ratio: vec![0.5, 0.75, 1.0, 1.5, 2.0],
            reference_azimuth_deg: vec![0.0, 30.0],
            reference_elevation_deg: 10.0,
            reference_range_m: 25.0,
            seeds: vec![1, 2, 3, 4],
            distractors: 3,
        }
    }

    /// Queries the grid makes.
    pub fn queries(&self) -> usize {
        self.seeds.len()
            * self.reference_azimuth_deg.len()
            * self.d_azimuth_deg.len()
            * self.d_elevation_deg.len()
            * self.range_ratio.len()
    }

    /// A small grid for tests: Δazimuth 0–90° by 10°, Δelevation 0 and 30°, range ratio 1,
    /// the full grid's two reference views, two seeds (80 queries, a few seconds).
    pub fn small() -> Self {
        CalibrationGrid {
            d_azimuth_deg: (0..=9).map(|k| f64::from(k) * 10.0).collect(),
            d_elevation_deg: vec![0.0, 30.0],
            range_ratio: vec![1.0],
            reference_azimuth_deg: vec![0.0, 30.0],
            reference_elevation_deg: 10.0,
            reference_range_m: 25.0,
            seeds: vec![5, 6],
            distractors: 2,
        }
    }
}

/// What the matcher said of one query view.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// Re-identified as its own landmark.
    Reidentified,
    /// Taken for a distractor.
    WrongMatch,
    /// Not recognised (a new landmark).
    New,
    /// Not in view, or too few pixels to look at.
    NotVisible,
}

/// One query of the grid.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Sample {
    /// The seed (landmark and noise).
    pub seed: u64,
    /// Reference view azimuth (deg).
    pub reference_azimuth_deg: f64,
    /// Δazimuth (deg).
    pub d_azimuth_deg: f64,
    /// Δelevation (deg).
    pub d_elevation_deg: f64,
    /// Range ratio.
    pub range_ratio: f64,
    /// Angle between the reference and the query lines of sight (deg).
    pub angle_deg: f64,
    /// Verified inliers of the best track.
    pub inliers: u32,
    /// The decision.
    pub outcome: Outcome,
}

/// P(re-identified) and the wrong-match rate in one bin of angle, for one range ratio.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Bin {
    /// Range ratio.
    pub range_ratio: f64,
    /// The bin's centre (deg).
    pub angle_deg: f64,
    /// Queries in the bin (visible ones).
    pub n: u32,
    /// Share re-identified as their own landmark.
    pub p_reidentified: f64,
    /// Share taken for a distractor.
    pub p_wrong: f64,
}

/// The fitted model: `P(θ) = 1 / (1 + exp((θ − r_IMP) / width))`, θ the angle between lines of
/// sight, by maximum likelihood over every visible query.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Fit {
    /// The angle where P = ½ (deg): the hard cone's r_IMP.
    pub r_imp_deg: f64,
    /// The logistic width (deg): the soft model's τ.
    pub soft_width_deg: f64,
    /// Queries the fit used.
    pub samples: u32,
}

/// A calibration's result.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Calibration {
    /// Every query.
    pub samples: Vec<Sample>,
    /// Binned rates, by range ratio then angle.
    pub bins: Vec<Bin>,
    /// The fit over queries at range ratio 1 (the viewpoint change alone).
    pub fit: Fit,
    /// The fit over every range ratio.
    pub fit_all_ranges: Fit,
    /// Share of visible queries taken for a distractor.
    pub wrong_match_rate: f64,
    /// The matcher's parameters.
    pub matcher: MatcherParams,
}

/// Angle bins (deg).
const BIN_DEG: f64 = 10.0;

/// Camera `range_m` from `target`, at `az_deg` around it and `el_deg` above it, looking at it.
fn view(target: Vector3<f64>, range_m: f64, az_deg: f64, el_deg: f64) -> CameraPose {
    let (a, e) = (az_deg.to_radians(), el_deg.to_radians());
    let p = target + range_m * Vector3::new(e.cos() * a.cos(), e.cos() * a.sin(), e.sin());
    CameraPose::look_at(p, target)
}

/// Runs the grid with `matcher` on images of `intrinsics`. `progress` is called after each
/// query with (done, total).
pub fn run(
    grid: &CalibrationGrid,
    intrinsics: &Intrinsics,
    matcher_params: &MatcherParams,
    progress: &mut dyn FnMut(usize, usize),
) -> Result<Calibration, SitlError> {
    let mut matcher = Matcher::new(matcher_params.clone())?;
    let mut renderer = Renderer::new();
    let sensor = SensorParams::default();
    let min_visible_px = 64;
    let total = grid.queries();
    let mut done = 0;
    let mut samples = Vec::with_capacity(total);
    for &seed in &grid.seeds {
        // The landmark alone on the ground (id 1), and look-alikes (ids 2..) of the same family
        // seen from the same reference view, each rendered alone.
        let target = Vector3::new(0.0, 0.0, DEFAULT_BOX_M[2] / 2.0);
        let scene_of = |id: u32| -> Result<Scene, SitlError> {
            let mut s = Scene::new(seed, 0.0)?;
            s.boxes.push(BoxObject::landmark(
                seed,
                id,
                Vector3::zeros(),
                DEFAULT_BOX_M,
                0.0,
                256,
            )?);
            Ok(s)
        };
        let scenes: Vec<Scene> = (1..=1 + grid.distractors)
            .map(scene_of)
            .collect::<Result<_, _>>()?;
        for &ref_az in &grid.reference_azimuth_deg {
            let ref_el = grid.reference_elevation_deg;
            let ref_pose = view(target, grid.reference_range_m, ref_az, ref_el);
            let ref_los = (target - ref_pose.t_world_cam).normalize();
            let mut store = ViewStore::with_cap(matcher_params.max_views_per_track as usize);
            for (k, scene) in scenes.iter().enumerate() {
                let f = renderer.render(
                    scene,
                    intrinsics,
                    &ref_pose,
                    &sensor,
                    seed * 1000 + k as u64,
                )?;
                let Some(b) = f.objects.first().and_then(|o| o.pixel_box) else {
                    continue;
                };
                let img = ImageView::new(f.image.width, f.image.height, &f.image.data)?;
                let feats = matcher.extract(img, matcher_region(b))?;
                store.insert(
                    TrackId(k as u32 + 1),
                    [ref_los.x, ref_los.y, ref_los.z],
                    feats,
                )?;
            }
            for &d_az in &grid.d_azimuth_deg {
                for &d_el in &grid.d_elevation_deg {
                    for &ratio in &grid.range_ratio {
                        let pose = view(
                            target,
                            grid.reference_range_m * ratio,
                            ref_az + d_az,
                            ref_el + d_el,
                        );
                        let los = (target - pose.t_world_cam).normalize();
                        let angle_deg = ref_los.dot(&los).clamp(-1.0, 1.0).acos().to_degrees();
                        let noise_seed = seed * 1_000_003
                            + (d_az * 7.0 + d_el * 131.0 + ratio * 1009.0 + ref_az * 17.0) as u64;
                        let f =
                            renderer.render(&scenes[0], intrinsics, &pose, &sensor, noise_seed)?;
                        let obj = f.objects.first().filter(|o| o.visible_px >= min_visible_px);
                        let (inliers, outcome) = match obj.and_then(|o| o.pixel_box) {
                            None => (0, Outcome::NotVisible),
                            Some(b) => {
                                let img =
                                    ImageView::new(f.image.width, f.image.height, &f.image.data)?;
                                let feats = matcher.extract(img, matcher_region(b))?;
                                let id = matcher.identify(&feats, &store)?;
                                match id.best {
                                    Some(m) if m.track_id == TrackId(1) => {
                                        (m.inliers, Outcome::Reidentified)
                                    }
                                    Some(m) => (m.inliers, Outcome::WrongMatch),
                                    None => (
                                        id.scores.iter().map(|s| s.inliers).max().unwrap_or(0),
                                        Outcome::New,
                                    ),
                                }
                            }
                        };
                        samples.push(Sample {
                            seed,
                            reference_azimuth_deg: ref_az,
                            d_azimuth_deg: d_az,
                            d_elevation_deg: d_el,
                            range_ratio: ratio,
                            angle_deg,
                            inliers,
                            outcome,
                        });
                        done += 1;
                        progress(done, total);
                    }
                }
            }
        }
    }
    let visible: Vec<&Sample> = samples
        .iter()
        .filter(|s| s.outcome != Outcome::NotVisible)
        .collect();
    let wrong = visible
        .iter()
        .filter(|s| s.outcome == Outcome::WrongMatch)
        .count();
    let wrong_match_rate = if visible.is_empty() {
        0.0
    } else {
        wrong as f64 / visible.len() as f64
    };
    let at_one: Vec<&Sample> = visible
        .iter()
        .copied()
        .filter(|s| (s.range_ratio - 1.0).abs() < 1e-9)
        .collect();
    let fit = fit_logistic(if at_one.is_empty() { &visible } else { &at_one });
    let fit_all_ranges = fit_logistic(&visible);
    Ok(Calibration {
        bins: bins(&samples),
        samples,
        fit,
        fit_all_ranges,
        wrong_match_rate,
        matcher: matcher_params.clone(),
    })
}

/// Binned rates per range ratio.
pub fn bins(samples: &[Sample]) -> Vec<Bin> {
    let mut map: std::collections::BTreeMap<(i64, i64), (u32, u32, u32)> = Default::default();
    for s in samples.iter().filter(|s| s.outcome != Outcome::NotVisible) {
        let key = (
            (s.range_ratio * 1000.0).round() as i64,
            (s.angle_deg / BIN_DEG).round() as i64,
        );
        let e = map.entry(key).or_default();
        e.0 += 1;
        e.1 += u32::from(s.outcome == Outcome::Reidentified);
        e.2 += u32::from(s.outcome == Outcome::WrongMatch);
    }
    map.into_iter()
        .map(|((r, a), (n, ok, wrong))| Bin {
            range_ratio: r as f64 / 1000.0,
            angle_deg: a as f64 * BIN_DEG,
            n,
            p_reidentified: f64::from(ok) / f64::from(n),
            p_wrong: f64::from(wrong) / f64::from(n),
        })
        .collect()
}

/// Maximum-likelihood logistic `P(θ) = 1/(1 + exp((θ − r)/w))` over the samples' outcomes
/// (re-identified or not), by a grid search then a finer one around the best: two parameters
/// and a few hundred samples, so a search is exact enough and cannot diverge.
pub fn fit_logistic(samples: &[&Sample]) -> Fit {
    let nll = |r: f64, w: f64| -> f64 {
        samples
            .iter()
            .map(|s| {
                let p = 1.0 / (1.0 + ((s.angle_deg - r) / w).exp());
                let p = p.clamp(1e-9, 1.0 - 1e-9);
                if s.outcome == Outcome::Reidentified {
                    -p.ln()
                } else {
                    -(1.0 - p).ln()
                }
            })
            .sum()
    };
    let mut best = (f64::INFINITY, 35.0, 5.0);
    for ri in 0..=180 {
        let r = f64::from(ri) * 0.5;
        for wi in 1..=60 {
            let w = f64::from(wi) * 0.5;
            let v = nll(r, w);
            if v < best.0 {
                best = (v, r, w);
            }
        }
    }
    let (_, r0, w0) = best;
    for ri in -50..=50 {
        let r = r0 + f64::from(ri) * 0.01;
        for wi in -50..=50 {
            let w = (w0 + f64::from(wi) * 0.01).max(0.05);
            let v = nll(r, w);
            if v < best.0 {
                best = (v, r, w);
            }
        }
    }
    Fit {
        r_imp_deg: best.1,
        soft_width_deg: best.2,
        samples: samples.len() as u32,
    }
}

/// The binned table as CSV.
pub fn bins_csv(c: &Calibration) -> String {
    let mut s = String::from("range_ratio,angle_deg,n,p_reidentified,p_wrong\n");
    for b in &c.bins {
        let _ = writeln!(
            s,
            "{},{},{},{:.4},{:.4}",
            b.range_ratio, b.angle_deg, b.n, b.p_reidentified, b.p_wrong
        );
    }
    s
}

/// The calibration file the planner config names: what `sightline calibrate` wrote, and how.
pub fn calibration_toml(c: &Calibration, command: &str) -> String {
    format!(
        "# P(re-identified | viewpoint change) of sightline's renderer + OpenCV SIFT + RANSAC,\n\
         # fitted as 1 / (1 + exp((angle - r_imp_deg) / soft_width_deg)).\n\
         # Regenerate with: {command}\n\
         [reid]\n\
         r_imp_deg = {:.2}\n\
         soft_width_deg = {:.2}\n\
         \n\
         [measured]\n\
         samples = {}\n\
         r_imp_deg_all_ranges = {:.2}\n\
         soft_width_deg_all_ranges = {:.2}\n\
         wrong_match_rate = {:.4}\n\
         min_inliers = {}\n",
        c.fit.r_imp_deg,
        c.fit.soft_width_deg,
        c.fit.samples,
        c.fit_all_ranges.r_imp_deg,
        c.fit_all_ranges.soft_width_deg,
        c.wrong_match_rate,
        c.matcher.min_inliers,
    )
}

/// P(re-identified) against the angle between lines of sight, one curve per range ratio, with
/// the wrong-match rate and the fitted model.
pub fn figure(c: &Calibration) -> String {
    let mut plot = Plot::new(
        "P(re-identified | viewpoint change): renderer + OpenCV SIFT + RANSAC",
        "angle between the reference and the query line of sight (deg)",
        "probability",
    );
    plot.subtitle = Some(format!(
        "fit at range ratio 1: r_IMP = {:.1}°, width = {:.1}° (the thesis: 30–40°); wrong-match rate {:.1} %; {} queries",
        c.fit.r_imp_deg,
        c.fit.soft_width_deg,
        100.0 * c.wrong_match_rate,
        c.samples.len()
    ));
    plot.y_from_zero = true;
    let colors = [
        "#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b",
    ];
    let mut ratios: Vec<f64> = c.bins.iter().map(|b| b.range_ratio).collect();
    ratios.dedup();
    for (i, r) in ratios.iter().enumerate() {
        let pts: Vec<(f64, f64)> = c
            .bins
            .iter()
            .filter(|b| b.range_ratio == *r)
            .map(|b| (b.angle_deg, b.p_reidentified))
            .collect();
        let wrong: Vec<(f64, f64)> = c
            .bins
            .iter()
            .filter(|b| b.range_ratio == *r)
            .map(|b| (b.angle_deg, b.p_wrong))
            .collect();
        let color = colors[i % colors.len()].to_string();
        plot.lines.push(Line {
            label: Some(format!("re-identified, range ratio {r}")),
            points: pts,
            color: color.clone(),
            width: 2.0,
            dash: None,
        });
        plot.lines.push(Line {
            label: Some(format!("wrong match, range ratio {r}")),
            points: wrong,
            color,
            width: 1.0,
            dash: Some("3 3".into()),
        });
    }
    let f = c.fit;
    plot.lines.push(Line {
        label: Some("fitted logistic (range ratio 1)".into()),
        points: (0..=90)
            .map(|a| {
                let a = f64::from(a);
                (
                    a,
                    1.0 / (1.0 + ((a - f.r_imp_deg) / f.soft_width_deg).exp()),
                )
            })
            .collect(),
        color: "#000000".into(),
        width: 1.5,
        dash: Some("8 4".into()),
    });
    plot.vlines.push(VLine {
        x: f.r_imp_deg,
        caption: format!("r_IMP {:.1}°", f.r_imp_deg),
        color: "#000000".into(),
    });
    plot.render()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(angle_deg: f64, ok: bool) -> Sample {
        Sample {
            seed: 1,
            reference_azimuth_deg: 0.0,
            d_azimuth_deg: angle_deg,
            d_elevation_deg: 0.0,
            range_ratio: 1.0,
            angle_deg,
            inliers: 0,
            outcome: if ok {
                Outcome::Reidentified
            } else {
                Outcome::New
            },
        }
    }

    #[test]
    fn the_fit_recovers_a_known_threshold() {
        // Deterministic draws from P(θ) = logistic((40 − θ)/4): outcome = (quantile < P).
        let mut s = Vec::new();
        for k in 0..400 {
            let a = f64::from(k % 90);
            let u = (f64::from(k) * 0.618_034).fract();
            let p = 1.0 / (1.0 + ((a - 40.0) / 4.0).exp());
            s.push(sample(a, u < p));
        }
        let refs: Vec<&Sample> = s.iter().collect();
        let f = fit_logistic(&refs);
        assert!((f.r_imp_deg - 40.0).abs() < 2.0, "{f:?}");
        assert!(f.soft_width_deg > 1.0 && f.soft_width_deg < 8.0, "{f:?}");
    }

    #[test]
    fn the_small_grid_falls_with_the_angle_and_its_fit_lies_inside_the_curve() {
        let c = run(
            &CalibrationGrid::small(),
            &Intrinsics::from_fov(90f64.to_radians(), 640, 480),
            &MatcherParams::default(),
            &mut |_, _| {},
        )
        .unwrap();
        let p: Vec<(f64, f64)> = c
            .bins
            .iter()
            .map(|b| (b.angle_deg, b.p_reidentified))
            .collect();
        // The same view is re-identified; 90° around (another face) is not.
        assert_eq!(p.first().unwrap().1, 1.0, "{p:?}");
        assert_eq!(p.last().unwrap().1, 0.0, "{p:?}");
        // Monotone within noise: no bin above an earlier one by more than one sample's share.
        for w in p.windows(2) {
            assert!(w[1].1 <= w[0].1 + 0.51, "{p:?}");
        }
        // The fitted r_IMP lies where the measured curve crosses ½.
        let above = p
            .iter()
            .filter(|(_, q)| *q >= 0.5)
            .map(|(a, _)| *a)
            .fold(0.0, f64::max);
        let below = p
            .iter()
            .filter(|(_, q)| *q < 0.5)
            .map(|(a, _)| *a)
            .fold(f64::INFINITY, f64::min);
        assert!(
            c.fit.r_imp_deg >= above - 15.0 && c.fit.r_imp_deg <= below + 15.0,
            "{c:?}"
        );
        assert!(figure(&c).contains("<svg"));
        // The shipped calibration (the full grid) agrees with this small one.
        let shipped: toml::Table =
            toml::from_str(include_str!("../../../config/calibration/sift.toml")).unwrap();
        let r = shipped["reid"]["r_imp_deg"].as_float().unwrap();
        assert!(
            (c.fit.r_imp_deg - r).abs() < 10.0,
            "small grid {:?}, shipped {r}",
            c.fit
        );
        assert!(calibration_toml(&c, "test").contains("r_imp_deg = "));
    }
}

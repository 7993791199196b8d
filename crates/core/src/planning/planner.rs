//! `Planner::plan`: the γ pass per candidate, one joint-marginal recovery for the union of
//! involved old variables, then the exact fast path per candidate, in parallel.

use std::collections::BTreeMap;

use nalgebra::{DMatrix, Matrix3, Vector3};
use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use super::candidate::Candidate;
use super::error::PlanError;
use super::fast::{Scratch, forward_pass};
use super::marginal::{MarginalSource, SparseInformation};
use super::naive::naive_pass;
use super::params::{Objective, PlannerParams};
use super::predict::{
    Directions, GammaOracle, MapLandmark, MostLikely, Prediction, in_reach, predict,
};
use super::report::{CandidateReport, CostTerms, PlanReport, StepReport};
use crate::estimation::{Key, KeyKind, UavPose, Values, Variable};
use crate::perception::{IdentificationMode, LosStore};

/// The belief at planning time: the MAP estimate, the current keyframe, the preserved LOS of the
/// SLAM history and a source of joint marginal covariances.
#[derive(Clone, Copy)]
pub struct Belief<'a> {
    /// MAP estimate: `UavPose` keyframes and `Point3` landmarks (every landmark is a candidate
    /// for observation).
    pub estimate: &'a Values,
    /// The current keyframe, where every candidate starts.
    pub current_pose: Key,
    /// Preserved LOS of the SLAM history.
    pub preserved: &'a LosStore,
    /// Joint marginals of the estimate.
    pub marginals: &'a dyn MarginalSource,
}

/// The viewpoint-aware belief space planner (stateless; everything comes in as arguments).
#[derive(Clone, Copy, Debug, Default)]
pub struct Planner;

/// Decisions with a probability this close to 0 or 1 are taken as certain when enumerating Γ
/// (the remaining outcomes' weights are renormalised).
const ENUMERATION_PRUNE: f64 = 1e-6;

struct Enumerator {
    prefix: Vec<bool>,
    choices: Vec<bool>,
    weight: f64,
    branches: Vec<Vec<bool>>,
}

impl GammaOracle for Enumerator {
    fn decide(&mut self, _: usize, _: usize, _: bool, p: f64) -> bool {
        if p < ENUMERATION_PRUNE {
            return false;
        }
        if p > 1.0 - ENUMERATION_PRUNE {
            return true;
        }
        let pos = self.choices.len();
        let c = if pos < self.prefix.len() {
            self.prefix[pos]
        } else {
            let mut alt = self.choices.clone();
            alt.push(false);
            self.branches.push(alt);
            true
        };
        self.choices.push(c);
        self.weight *= if c { p } else { 1.0 - p };
        c
    }
}

/// Common random numbers: the same uniform for (sample, step, landmark, instance?) in every
/// candidate, so that candidates are compared on the same Γ draws.
struct Draws {
    steps: usize,
    landmarks: usize,
    table: Vec<f64>,
}

struct Sampler<'a> {
    draws: &'a Draws,
    sample: usize,
}

impl GammaOracle for Sampler<'_> {
    fn decide(&mut self, step: usize, landmark: usize, instance: bool, p: f64) -> bool {
        let d = self.draws;
        let i = ((self.sample * d.steps + step.min(d.steps - 1)) * d.landmarks + landmark) * 2
            + usize::from(instance);
        d.table[i] < p
    }
}

struct Work {
    poses: Vec<UavPose>,
    nominal: Prediction,
    /// (weight, prediction) over Γ; empty means "the nominal one, weight 1".
    outcomes: Vec<(f64, Prediction)>,
}

enum Backend<'a> {
    Fast(DMatrix<f64>),
    Naive(&'a SparseInformation),
}

enum Numerics<'a> {
    Fast,
    Naive(&'a SparseInformation),
}

impl Planner {
    /// Ranks `candidates` by cost from `belief` towards `goal` (docs/design.md §4). Deterministic.
    pub fn plan(
        belief: &Belief<'_>,
        candidates: &[Candidate],
        goal: Vector3<f64>,
        params: &PlannerParams,
    ) -> Result<PlanReport, PlanError> {
        Self::run(belief, candidates, goal, params, Numerics::Fast)
    }

    /// The same plan, with every step's covariance computed by re-factorising the whole augmented
    /// information matrix `information` (the full SLAM information of `belief`). A reference
    /// for tests and benchmarks; its cost grows with the graph.
    pub fn plan_naive(
        belief: &Belief<'_>,
        information: &SparseInformation,
        candidates: &[Candidate],
        goal: Vector3<f64>,
        params: &PlannerParams,
    ) -> Result<PlanReport, PlanError> {
        Self::run(
            belief,
            candidates,
            goal,
            params,
            Numerics::Naive(information),
        )
    }

    fn run(
        belief: &Belief<'_>,
        candidates: &[Candidate],
        goal: Vector3<f64>,
        params: &PlannerParams,
        numerics: Numerics<'_>,
    ) -> Result<PlanReport, PlanError> {
        params.validate()?;
        if candidates.is_empty() {
            return Err(PlanError::NoCandidates);
        }
        if !goal.iter().all(|v| v.is_finite()) {
            return Err(PlanError::InvalidParam {
                field: "goal",
                value: format!("{goal:?}"),
                why: "must be finite",
            });
        }
        let start = *belief.estimate.get::<UavPose>(belief.current_pose)?;
        let expanded: Vec<Vec<UavPose>> = candidates
            .iter()
            .map(|c| c.expand(&start, params.step_length_m))
            .collect::<Result<_, _>>()?;
        let mut map: Vec<MapLandmark> = belief
            .estimate
            .iter()
            .filter_map(|(k, v)| match (k.kind, v) {
                (KeyKind::Landmark, Variable::Point3(p)) => Some(MapLandmark {
                    key: k,
                    p_world: p.0,
                    preserved: Vec::new(),
                    directions: Vec::new(),
                }),
                _ => None,
            })
            .collect();
        let reaches: Vec<Vec<usize>> = expanded
            .par_iter()
            .map(|poses| in_reach(&map, poses, params.camera.max_range_m))
            .collect();
        // Preserved LOS only for landmarks some candidate can reach: the rest are never asked
        // about, and their LOS would cost time in proportion to the SLAM history.
        let mut wanted = vec![false; map.len()];
        for &j in reaches.iter().flatten() {
            wanted[j] = true;
        }
        // One joint-marginal recovery for every old variable a candidate could involve: the
        // landmarks in some candidate's reach that can be re-identified at all (in the viewpoint
        // modes, only those with a preserved LOS: without one, p = 0 and the plan's own LOS
        // only follow a re-identification). Known before any γ pass, so that each candidate's
        // γ pass and evaluation run back to back, its predicted factors never leaving the cache.
        let ideal = params.reid.mode == IdentificationMode::Ideal;
        let union: Vec<Key> = map
            .iter()
            .zip(&wanted)
            .filter(|(lm, w)| **w && (ideal || !belief.preserved.poses(lm.key).is_empty()))
            .map(|(lm, _)| lm.key)
            .collect();
        let mut involved = vec![belief.current_pose];
        involved.extend_from_slice(&union);
        let offset: BTreeMap<Key, usize> = union
            .iter()
            .enumerate()
            .map(|(i, &k)| (k, 4 + 3 * i))
            .collect();
        let directions = Directions::for_params(&params.reid).is_some();
        // The marginal recovery and the preserved LOS do not depend on each other: side by side.
        let (backend, preserved) = rayon::join(
            || match numerics {
                Numerics::Fast => belief
                    .marginals
                    .joint_covariance(&involved)
                    .map(Backend::Fast),
                Numerics::Naive(info) => Ok(Backend::Naive(info)),
            },
            || {
                map.par_iter_mut()
                    .zip(wanted.par_iter())
                    .filter(|(_, w)| **w)
                    .try_for_each(|(lm, _)| {
                        if directions {
                            let mut d = belief
                                .preserved
                                .preserved_directions(lm.key, belief.estimate)?;
                            // Identical LOS (a pass flown again over the same keyframe
                            // positions) answer every cone test alike: keep one of each.
                            d.sort_unstable_by_key(|x| {
                                let o = &x.offset_m;
                                [o.x.to_bits(), o.y.to_bits(), o.z.to_bits()]
                            });
                            d.dedup_by_key(|x| {
                                let o = &x.offset_m;
                                [o.x.to_bits(), o.y.to_bits(), o.z.to_bits()]
                            });
                            lm.directions = d;
                        } else {
                            lm.preserved = belief.preserved.preserved(lm.key, belief.estimate)?;
                        }
                        Ok::<(), crate::estimation::EstimationError>(())
                    })
            },
        );
        let backend = backend?;
        preserved?;

        let soft = params.reid.mode == IdentificationMode::ViewpointSoft;
        let draws = soft.then(|| {
            let steps = expanded.iter().map(Vec::len).max().unwrap_or(1).max(1);
            let per = steps * map.len().max(1) * 2;
            let mut table = Vec::with_capacity(params.soft.samples * per);
            for s in 0..params.soft.samples {
                let mut rng = ChaCha8Rng::seed_from_u64(params.soft.seed.wrapping_add(s as u64));
                table.extend((0..per).map(|_| rng.random::<f64>()));
            }
            Draws {
                steps,
                landmarks: map.len().max(1),
                table,
            }
        });

        // Per candidate, in parallel: the γ pass (geometry only), then its evaluation.
        let reports: Vec<CandidateReport> = expanded
            .into_par_iter()
            .zip(reaches.into_par_iter())
            .enumerate()
            .map_init(Scratch::default, |scratch, (index, (poses, reach))| {
                let name = &candidates[index].name;
                let nominal = predict(&start, &poses, &map, &reach, params, &mut MostLikely);
                let sampled = match &draws {
                    None => Vec::new(),
                    Some(d) => {
                        enumerate(&start, &poses, &map, &reach, params).unwrap_or_else(|| {
                            let w = 1.0 / params.soft.samples as f64;
                            (0..params.soft.samples)
                                .map(|sample| {
                                    (
                                        w,
                                        predict(
                                            &start,
                                            &poses,
                                            &map,
                                            &reach,
                                            params,
                                            &mut Sampler { draws: d, sample },
                                        ),
                                    )
                                })
                                .collect()
                        })
                    }
                };
                let w = Work {
                    poses,
                    nominal,
                    outcomes: sampled,
                };
                let outcomes: Vec<(f64, &Prediction)> = if w.outcomes.is_empty() {
                    vec![(1.0, &w.nominal)]
                } else {
                    w.outcomes.iter().map(|(p, o)| (*p, o)).collect()
                };
                let mut cov = vec![Matrix3::zeros(); w.poses.len()];
                let mut sqrt_tr = vec![0.0; w.poses.len()];
                for &(weight, pred) in &outcomes {
                    let covs = match &backend {
                        Backend::Fast(joint) => {
                            let idx: Vec<usize> = (0..4)
                                .chain(pred.old.iter().flat_map(|k| offset[k]..offset[k] + 3))
                                .collect();
                            let prior = DMatrix::from_fn(idx.len(), idx.len(), |i, j| {
                                joint[(idx[i], idx[j])]
                            });
                            forward_pass(pred, &prior, scratch).map_err(|step| {
                                PlanError::NotPositiveDefinite {
                                    candidate: name.clone(),
                                    step,
                                }
                            })?
                        }
                        Backend::Naive(info) => naive_pass(info, belief.current_pose, pred)?,
                    };
                    for (t, c) in covs.iter().enumerate() {
                        cov[t] += c * weight;
                        sqrt_tr[t] += weight * c.trace().max(0.0).sqrt();
                    }
                }
                let n_outcomes = outcomes.len();
                drop(outcomes);
                Ok(report(
                    name, index, &start, w, &cov, &sqrt_tr, goal, params, n_outcomes,
                ))
            })
            .collect::<Result<_, PlanError>>()?;
        let mut ranked = reports;
        ranked.sort_by(|a, b| {
            a.cost
                .total
                .total_cmp(&b.cost.total)
                .then(a.index.cmp(&b.index))
        });
        Ok(PlanReport {
            mode: params.reid.mode,
            ranked,
            involved,
        })
    }
}

/// Every Γ outcome with its probability, or `None` when there are more than allowed.
fn enumerate(
    start: &UavPose,
    poses: &[UavPose],
    map: &[MapLandmark],
    reach: &[usize],
    params: &PlannerParams,
) -> Option<Vec<(f64, Prediction)>> {
    let max = params.soft.max_enumerated_outcomes;
    if max == 0 {
        return None;
    }
    let mut stack = vec![Vec::new()];
    let mut out = Vec::new();
    while let Some(prefix) = stack.pop() {
        let mut e = Enumerator {
            prefix,
            choices: Vec::new(),
            weight: 1.0,
            branches: Vec::new(),
        };
        let pred = predict(start, poses, map, reach, params, &mut e);
        out.push((e.weight, pred));
        stack.extend(e.branches);
        if out.len() + stack.len() > max {
            return None;
        }
    }
    let total: f64 = out.iter().map(|o| o.0).sum();
    for o in &mut out {
        o.0 /= total;
    }
    Some(out)
}

#[allow(clippy::too_many_arguments)]
fn report(
    name: &str,
    index: usize,
    start: &UavPose,
    w: Work,
    cov: &[Matrix3<f64>],
    sqrt_tr: &[f64],
    goal: Vector3<f64>,
    params: &PlannerParams,
    outcomes: usize,
) -> CandidateReport {
    let last = w.poses.last().map(|p| p.p_world).unwrap_or(start.p_world);
    let mut effort = 0.0;
    let mut prev = *start;
    for x in &w.poses {
        let dyaw = crate::estimation::wrap_angle(x.yaw_rad - prev.yaw_rad);
        effort += (x.p_world - prev.p_world).norm_squared() + dyaw * dyaw;
        prev = *x;
    }
    let final_sqrt_trace = sqrt_tr.last().copied().unwrap_or(0.0);
    let wt = &params.weights;
    let (goal_term, ctrl_term) = (wt.w_goal * (last - goal).norm(), wt.w_ctrl * effort);
    let cost = match params.objective {
        Objective::Weighted => {
            let unc = wt.w_unc * final_sqrt_trace;
            CostTerms {
                total: goal_term + unc + ctrl_term,
                goal: goal_term,
                uncertainty: unc,
                control: ctrl_term,
            }
        }
        Objective::FinalSqrtTrace => CostTerms {
            total: final_sqrt_trace,
            goal: goal_term,
            uncertainty: final_sqrt_trace,
            control: ctrl_term,
        },
    };
    let mut gammas = w.nominal.gammas;
    let steps: Vec<StepReport> = w
        .poses
        .iter()
        .enumerate()
        .map(|(t, x)| StepReport {
            step: t + 1,
            position: [x.p_world.x, x.p_world.y, x.p_world.z],
            yaw_rad: x.yaw_rad,
            sqrt_trace_pos: sqrt_tr[t],
            covariance_pos: [0, 1, 2].map(|i| [0, 1, 2].map(|j| cov[t][(i, j)])),
            observations: std::mem::take(&mut gammas[t]),
        })
        .collect();
    let reidentified_steps = steps
        .iter()
        .filter(|s| s.observations.iter().any(|o| o.gamma))
        .map(|s| s.step)
        .collect();
    CandidateReport {
        name: name.to_string(),
        index,
        cost,
        final_sqrt_trace,
        reidentified_steps,
        new_instances: w.nominal.n_instances,
        gamma_outcomes: outcomes,
        steps,
    }
}

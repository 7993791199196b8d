use std::collections::BTreeSet;

use nalgebra::{DMatrix, DVector};

use super::*;
use crate::estimation::geometry::UavPose;
use crate::estimation::synthetic::{OnlineSequence, SyntheticParams};

/// A short sequence with two laps, so loops close through landmarks.
fn small_params(keyframes: usize) -> SyntheticParams {
    SyntheticParams {
        keyframes,
        lap_keyframes: 30,
        corridor_half_width_m: 15.0,
        landmark_density_per_m2: 0.05,
        ..SyntheticParams::default()
    }
}

/// Dense normal equations of the whole graph at `values` (the test's independent reference).
fn dense_normal(
    factors: &[Box<dyn Factor>],
    values: &Values,
) -> (Layout, DMatrix<f64>, DVector<f64>) {
    let layout = Layout::of(values);
    let mut h = DMatrix::zeros(layout.dim, layout.dim);
    let mut g = DVector::zeros(layout.dim);
    for f in factors {
        let lf = f.linearize(values).unwrap();
        for (a, ja) in lf.jacobians.iter().enumerate() {
            let (oa, da) = layout.slots[&lf.keys[a]];
            let mut ga = g.rows_mut(oa, da);
            ga += ja.transpose() * &lf.b;
            for (b, jb) in lf.jacobians.iter().enumerate() {
                let (ob, db) = layout.slots[&lf.keys[b]];
                let mut blk = h.view_mut((oa, ob), (da, db));
                blk += ja.transpose() * jb;
            }
        }
    }
    (layout, h, g)
}

/// Batch Gauss-Newton with dense Cholesky, iterated far past the smoother's tolerance.
fn dense_batch(factors: &[Box<dyn Factor>], start: &Values) -> (Values, f64) {
    let mut values = start.clone();
    for _ in 0..50 {
        let (layout, h, g) = dense_normal(factors, &values);
        let delta = h
            .cholesky()
            .expect("batch system is positive definite")
            .solve(&(-g));
        values = refactor::retract_all(&values, &layout, delta.as_slice(), 1.0);
        if delta.amax() < 1e-10 {
            break;
        }
    }
    let chi2 = total_chi2(factors, &values).unwrap();
    (values, chi2)
}

fn run(engine: Engine, seq: &OnlineSequence, upto: usize) -> Smoother {
    run_with(engine_params(engine), seq, upto)
}

fn run_with(params: SmootherParams, seq: &OnlineSequence, upto: usize) -> Smoother {
    let mut s = Smoother::new(params);
    for step in &seq.steps[..upto] {
        let init = step.initial_values_from(s.estimate(), &seq.camera);
        s.update(step.factors(), init).unwrap();
    }
    s
}

/// Returns the variables re-solved, summed over the updates.
fn check_matches_batch_every_step(params: SmootherParams) -> usize {
    let seq = OnlineSequence::generate(&small_params(70)).unwrap();
    let mut s = Smoother::new(params);
    let mut resolved = 0;
    let mut all: Vec<Box<dyn Factor>> = Vec::new();
    let mut batch_start = Values::new();
    for step in &seq.steps {
        let init = step.initial_values_from(s.estimate(), &seq.camera);
        for (k, v) in init.iter() {
            batch_start.insert_variable(k, v.clone());
        }
        all.extend(step.factors());
        let report = s.update(step.factors(), init).unwrap();
        resolved += report.reeliminated_variables;
        // The batch solve starts from its own previous optimum plus the new initial values.
        let (batch, batch_chi2) = dense_batch(&all, &batch_start);
        batch_start = batch;
        // Relative, with an absolute floor for the first steps where chi2 is round-off (~1e-28).
        let rel = (report.chi2_after - batch_chi2).abs() / batch_chi2.max(1e-9);
        assert!(
            rel < 1e-6,
            "step {}: smoother chi2 {} batch {} (rel {rel:e})",
            step.index,
            report.chi2_after,
            batch_chi2
        );
        let exact = total_chi2(&all, s.estimate()).unwrap();
        assert!(
            (s.chi2() - exact).abs() <= 1e-9 * s.chi2() + 1e-12,
            "step {}: reported chi2 {} but the factors give {exact}",
            step.index,
            s.chi2()
        );
    }
    // And at the end from a cold start: dead reckoning for every variable.
    let mut cold = Values::new();
    for step in &seq.steps {
        for (k, v) in step.new_values.iter() {
            cold.insert_variable(k, v.clone());
        }
    }
    let (_, cold_chi2) = dense_batch(&all, &cold);
    assert!(
        (s.chi2() - cold_chi2).abs() / cold_chi2 < 1e-6,
        "final {} vs cold batch {}",
        s.chi2(),
        cold_chi2
    );
    resolved
}

fn engine_params(engine: Engine) -> SmootherParams {
    SmootherParams {
        engine,
        ..SmootherParams::exact()
    }
}

#[test]
fn refactor_engine_matches_dense_batch_after_every_step() {
    check_matches_batch_every_step(engine_params(Engine::Refactor));
}

fn check_deterministic(engine: Engine) {
    let seq = OnlineSequence::generate(&small_params(60)).unwrap();
    let a = run(engine, &seq, 60);
    let b = run(engine, &seq, 60);
    // Bit-identical, not merely close.
    assert_eq!(a.estimate(), b.estimate());
    assert_eq!(a.chi2().to_bits(), b.chi2().to_bits());
}

#[test]
fn refactor_engine_is_deterministic() {
    check_deterministic(Engine::Refactor);
}

fn check_failed_update_keeps_state(params: SmootherParams) -> Smoother {
    let seq = OnlineSequence::generate(&small_params(45)).unwrap();
    let mut s = run_with(params.clone(), &seq, 40);
    let summarized = s.local.summarized_factors();
    let before_values = s.estimate().clone();
    let before_chi2 = s.chi2();
    let before_factors = s.num_factors();
    // A new pose that no factor constrains: the system is singular at that pose.
    let mut lonely = Values::new();
    lonely.insert(
        Key::pose(999),
        UavPose::new(nalgebra::Vector3::new(1.0, 2.0, 3.0), 0.1),
    );
    let step = &seq.steps[40];
    let init = step.initial_values_from(s.estimate(), &seq.camera);
    let mut bad_values = init.clone();
    bad_values.insert_variable(
        Key::pose(999),
        lonely.variable(Key::pose(999)).unwrap().clone(),
    );
    let err = s.update(step.factors(), bad_values).unwrap_err();
    assert_eq!(
        err,
        EstimationError::NotPositiveDefinite {
            near: Some(Key::pose(999))
        },
        "{err}"
    );
    assert!(err.to_string().contains("x999"));
    assert_eq!(s.estimate(), &before_values);
    assert_eq!(s.chi2().to_bits(), before_chi2.to_bits());
    assert_eq!(s.num_factors(), before_factors);
    // A factor on a key with no value is rejected up front, state untouched too.
    let err = s.update(step.factors(), Values::new());
    assert!(err.is_err());
    assert_eq!(s.estimate(), &before_values);
    // The same step without the bad variable then gives exactly what a smoother that never saw
    // the failures gives.
    assert_eq!(s.local.summarized_factors(), summarized);
    s.update(step.factors(), init).unwrap();
    let reference = run_with(params, &seq, 41);
    assert_eq!(s.estimate(), reference.estimate());
    s
}

#[test]
fn refactor_engine_failed_update_keeps_state() {
    check_failed_update_keeps_state(engine_params(Engine::Refactor));
}

fn check_marginals_match_dense_inverse(engine: Engine) {
    let seq = OnlineSequence::generate(&small_params(50)).unwrap();
    let mut s = run(engine, &seq, 50);
    let all: Vec<Box<dyn Factor>> = seq.steps.iter().flat_map(|st| st.factors()).collect();
    let (layout, h, _) = dense_normal(&all, s.estimate());
    let cov = h.try_inverse().unwrap();
    let last = Key::pose(49);
    let lm = s.estimate().keys().filter(|k| !k.is_pose()).nth(3).unwrap();
    let first = Key::pose(0);
    let keys = [last, lm, first];
    let joint = s.joint_marginal(&keys).unwrap();
    let idx: Vec<usize> = keys
        .iter()
        .flat_map(|k| {
            let (o, d) = layout.slots[k];
            o..o + d
        })
        .collect();
    let expect = DMatrix::from_fn(idx.len(), idx.len(), |r, c| cov[(idx[r], idx[c])]);
    let rel = (&joint - &expect).norm() / expect.norm();
    assert!(
        rel < 1e-8,
        "joint marginal differs from the dense inverse by {rel:e}"
    );
    let single = s.marginal_covariance(last).unwrap();
    let expect1 = expect.view((0, 0), (4, 4)).into_owned();
    assert!((&single - &expect1).norm() / expect1.norm() < 1e-8);
    assert!(s.joint_marginal(&[Key::landmark(123_456)]).is_err());
}

#[test]
fn refactor_engine_marginals_match_dense_inverse() {
    check_marginals_match_dense_inverse(Engine::Refactor);
}

#[test]
fn local_engine_matches_dense_batch_after_every_step() {
    check_matches_batch_every_step(engine_params(Engine::Local));
}

/// Rings cut to each variable's two newest factors: what they leave out is bookkept and joins
/// when it matters, so exact updates still end at the batch optimum every step, and fewer
/// variables are re-solved.
#[test]
fn local_engine_with_short_rings_matches_dense_batch_after_every_step() {
    let short = check_matches_batch_every_step(SmootherParams {
        ring_factors: Some(2),
        ..SmootherParams::exact()
    });
    let full = check_matches_batch_every_step(SmootherParams::exact());
    assert!(
        short < full,
        "re-solved: short rings {short}, full rings {full}"
    );
}

#[test]
fn local_engine_is_deterministic() {
    check_deterministic(Engine::Local);
}

#[test]
fn local_engine_failed_update_keeps_state() {
    check_failed_update_keeps_state(engine_params(Engine::Local));
}

/// Lazy updates, whose landmarks keep summaries: a failed update restores those too (the next
/// update then gives bit for bit what a smoother that never saw the failure gives).
#[test]
fn lazy_failed_update_keeps_state_and_summaries() {
    let s = check_failed_update_keeps_state(lazy_params(1e-5));
    assert!(s.local.summarized_factors() > 0);
}

fn lazy_params(decrease_tolerance: f64) -> SmootherParams {
    SmootherParams {
        decrease_tolerance,
        relinearize_threshold: 0.1,
        lazy_relinearization: true,
        ..SmootherParams::exact()
    }
}

/// Landmark summaries change how updates compute, not where they end: with and without them
/// lazy updates stay within a hair of each other step by step, and settle at the same batch
/// optimum.
#[test]
fn landmark_summaries_change_the_arithmetic_not_the_outcome() {
    let seq = OnlineSequence::generate(&small_params(70)).unwrap();
    let mut on = Smoother::new(lazy_params(1e-9));
    let mut off = Smoother::new(SmootherParams {
        landmark_summaries: false,
        ..lazy_params(1e-9)
    });
    let mut all: Vec<Box<dyn Factor>> = Vec::new();
    let mut most = 0;
    for step in &seq.steps {
        all.extend(step.factors());
        for s in [&mut on, &mut off] {
            let init = step.initial_values_from(s.estimate(), &seq.camera);
            s.update(step.factors(), init).unwrap();
        }
        most = most.max(on.local.summarized_factors());
        let (a, b) = (
            total_chi2(&all, on.estimate()).unwrap(),
            total_chi2(&all, off.estimate()).unwrap(),
        );
        assert!(
            (a - b).abs() <= 1e-6 * b,
            "step {}: chi2 {a} with summaries, {b} without",
            step.index
        );
    }
    assert_eq!(off.local.summarized_factors(), 0);
    assert!(
        most > all.len() / 4,
        "at most {most} of {} summarised",
        all.len()
    );
    let (_, batch_chi2) = dense_batch(&all, on.estimate());
    for s in [&mut on, &mut off] {
        s.settle().unwrap();
        let settled = total_chi2(&all, s.estimate()).unwrap();
        assert!(
            (settled - batch_chi2).abs() / batch_chi2 < 1e-9,
            "settled at {settled}, batch {batch_chi2}"
        );
    }
    // A settle dissolves every summary.
    assert_eq!(on.local.summarized_factors(), 0);
}

/// Rings that reach only the last two updates' factors: what they leave out is bookkept and
/// joins when it matters, so exact updates still end at the batch optimum every step. (On this
/// short run that costs more growth rounds, not less work: the window pays on long revisits.)
#[test]
fn local_engine_with_a_ring_window_matches_dense_batch_after_every_step() {
    check_matches_batch_every_step(SmootherParams {
        ring_window: Some(2),
        ..SmootherParams::exact()
    });
}

/// The online-flight preset (bounded, lazy, summaries, short windowed rings) over three laps:
/// every update's estimate stays close to the batch optimum of the graph so far, and one
/// settle reaches it.
#[test]
fn online_flight_preset_stays_near_the_optimum_and_settles_onto_it() {
    let seq = OnlineSequence::generate(&small_params(90)).unwrap();
    let mut s = Smoother::new(SmootherParams::online_flight());
    let mut all: Vec<Box<dyn Factor>> = Vec::new();
    let mut batch_start = Values::new();
    let (mut worst, mut summarised) = (0.0f64, 0);
    for step in &seq.steps {
        let init = step.initial_values_from(s.estimate(), &seq.camera);
        for (k, v) in init.iter() {
            batch_start.insert_variable(k, v.clone());
        }
        all.extend(step.factors());
        s.update(step.factors(), init).unwrap();
        summarised = summarised.max(s.local.summarized_factors());
        let (batch, batch_chi2) = dense_batch(&all, &batch_start);
        batch_start = batch;
        let online = total_chi2(&all, s.estimate()).unwrap();
        let gap = (online - batch_chi2) / batch_chi2.max(1e-9);
        worst = worst.max(gap);
        assert!(
            gap < GAP_BOUND,
            "step {}: chi2 {online} against the batch optimum {batch_chi2} (gap {gap:e})",
            step.index
        );
    }
    assert!(summarised > 0, "no landmark was ever summarised");
    let end = total_chi2(&all, s.estimate()).unwrap();
    let (_, batch_chi2) = dense_batch(&all, &batch_start);
    s.settle().unwrap();
    let settled = total_chi2(&all, s.estimate()).unwrap();
    assert!(
        (settled - batch_chi2).abs() / batch_chi2 < 1e-9,
        "settled at {settled} from {end}, batch {batch_chi2} (worst gap on the way {worst:e})"
    );
}

/// How far above the optimum (relative chi2) the online-flight preset may be between settles on
/// the short test flight; the worst step measured 1.1e-5.
const GAP_BOUND: f64 = 1e-4;

#[test]
fn local_engine_marginals_match_dense_inverse() {
    check_marginals_match_dense_inverse(Engine::Local);
}

#[test]
fn online_run_reports_its_distance_from_the_batch_optimum() {
    // Two laps of 30 keyframes: the checkpoints fall before and after the loop closes.
    let params = small_params(70);
    let mut tick = 0.0;
    let mut clock = || {
        tick += 0.5;
        tick
    };
    let run = bench::run_online(&params, SmootherParams::exact(), &[25, 70], &mut clock).unwrap();
    // Exact updates are at the optimum right after the loop closes.
    assert_eq!(run.recovery_updates, Some(1));
    // The injected clock is read once before and once after every update.
    assert_eq!(run.step_s.len(), 70);
    assert!(run.step_s.iter().all(|s| *s == 0.5));
    assert_eq!(
        run.checkpoints
            .iter()
            .map(|c| c.keyframes)
            .collect::<Vec<_>>(),
        vec![25, 70]
    );
    for c in &run.checkpoints {
        assert!(
            c.gap_rel().abs() < 1e-6,
            "{} keyframes: online chi2 {} vs batch {}",
            c.keyframes,
            c.chi2_online,
            c.chi2_batch
        );
    }
}

#[test]
fn detached_marginals_match_the_smoothers_own() {
    let seq = OnlineSequence::generate(&small_params(50)).unwrap();
    let mut s = run(Engine::Local, &seq, 50);
    let lm = s.estimate().keys().filter(|k| !k.is_pose()).nth(2).unwrap();
    let keys = [Key::pose(49), lm, Key::pose(10)];
    let own = s.joint_marginal(&keys).unwrap();
    let detached = s.marginals().unwrap().joint_covariance(&keys).unwrap();
    let rel = (&own - &detached).norm() / own.norm();
    assert!(rel < 1e-9, "detached marginals differ by {rel:e}");
    assert!(
        s.marginals()
            .unwrap()
            .joint_covariance(&[Key::landmark(987_654)])
            .is_err()
    );
}

/// Bounded updates re-solve at most about `max_region_variables` variables, leave the rest
/// pending, and `settle` then reaches the same optimum as a batch solve.
#[test]
fn bounded_updates_stay_small_and_settle_reaches_the_batch_optimum() {
    let seq = OnlineSequence::generate(&small_params(70)).unwrap();
    let cap = 12;
    let unbounded_params = SmootherParams {
        decrease_tolerance: 1e-12,
        ..SmootherParams::exact()
    };
    let mut s = Smoother::new(SmootherParams {
        max_region_variables: Some(cap),
        ..unbounded_params.clone()
    });
    // The same updates without the budget, to show the bound binds.
    let mut unbounded = Smoother::new(unbounded_params);
    let mut bound_binds = false;
    let mut all: Vec<Box<dyn Factor>> = Vec::new();
    let mut start = Values::new();
    let mut left_pending = false;
    for step in &seq.steps {
        let init = step.initial_values_from(s.estimate(), &seq.camera);
        for (k, v) in init.iter() {
            start.insert_variable(k, v.clone());
        }
        // Seeds (the new variables and those the new factors touch) always join; beyond them
        // a round stays within the budget, and a region that reached it is not grown again.
        let mut seeds: BTreeSet<Key> = init.keys().collect();
        for f in step.factors() {
            seeds.extend(f.keys().iter().copied());
        }
        let per_round = cap.max(seeds.len());
        let unbounded_init = step.initial_values_from(unbounded.estimate(), &seq.camera);
        all.extend(step.factors());
        let report = s.update(step.factors(), init).unwrap();
        let free = unbounded.update(step.factors(), unbounded_init).unwrap();
        assert!(
            report.reeliminated_variables <= 2 * per_round,
            "step {}: {} variables re-solved with a budget of {cap} and {} seeds",
            step.index,
            report.reeliminated_variables,
            seeds.len()
        );
        bound_binds |= free.reeliminated_variables > 2 * per_round;
        left_pending |= report.remainder_chi2 > 1e-12 * report.chi2_after;
        // The reported chi2 is still that of the factors at the estimate.
        let exact = total_chi2(&all, s.estimate()).unwrap();
        assert!((s.chi2() - exact).abs() <= 1e-9 * exact + 1e-12);
    }
    assert!(
        left_pending,
        "a budget this small must leave remainders pending"
    );
    assert!(
        bound_binds,
        "without the budget some update must re-solve more than the bound allows"
    );
    let (_, batch_chi2) = dense_batch(&all, &start);
    let before = s.chi2();
    assert!(
        (before - batch_chi2) / batch_chi2 > 1e-9,
        "bounded updates should not reach the optimum on their own ({before} vs {batch_chi2})"
    );
    let settled = s.settle().unwrap();
    assert_eq!(settled.remainder_chi2, 0.0);
    let rel = (s.chi2() - batch_chi2).abs() / batch_chi2;
    assert!(
        rel < 1e-9,
        "settled {} vs batch {batch_chi2} (rel {rel:e})",
        s.chi2()
    );
    let exact = total_chi2(&all, s.estimate()).unwrap();
    assert!((s.chi2() - exact).abs() <= 1e-9 * exact);
    // Settling again has nothing left to do.
    let again = s.settle().unwrap();
    assert!((again.chi2_after - again.chi2_before).abs() <= 1e-9 * exact);
}

/// A work budget bounds each update's work (beyond the one iteration the first round always
/// gets), the update says when it deferred work, and settle slices run when due (after every
/// deferring update among others, as an online caller runs them) with a closing settle end at
/// the batch optimum.
#[test]
fn work_budget_bounds_each_update_and_slices_finish_the_deferred_work() {
    let seq = OnlineSequence::generate(&small_params(70)).unwrap();
    // Jacobian entries: about 400 factor-iterations of this flight's factors.
    let budget = 12_000;
    let unbounded_params = SmootherParams {
        max_update_work: None,
        ..SmootherParams::default()
    };
    let mut s = Smoother::new(SmootherParams {
        max_update_work: Some(budget),
        ..unbounded_params.clone()
    });
    let mut unbounded = Smoother::new(unbounded_params);
    let mut all: Vec<Box<dyn Factor>> = Vec::new();
    let mut start = Values::new();
    let (mut deferred, mut unbounded_over, mut slices) = (0, 0, 0);
    for step in &seq.steps {
        let init = step.initial_values_from(s.estimate(), &seq.camera);
        for (k, v) in init.iter() {
            start.insert_variable(k, v.clone());
        }
        let free_init = step.initial_values_from(unbounded.estimate(), &seq.camera);
        all.extend(step.factors());
        let report = s.update(step.factors(), init).unwrap();
        let free = unbounded.update(step.factors(), free_init).unwrap();
        assert!(
            report.work <= budget || report.iterations == 1,
            "step {}: work {} over the budget {budget} in {} iterations",
            step.index,
            report.work,
            report.iterations
        );
        unbounded_over += usize::from(free.work > budget);
        deferred += usize::from(report.deferred);
        if report.deferred {
            assert!(
                s.slice_due(),
                "step {}: deferred, yet no slice due",
                step.index
            );
        }
        if s.slice_due() {
            s.settle_slice(1).unwrap();
            slices += 1;
        }
        let exact = total_chi2(&all, s.estimate()).unwrap();
        assert!(exact.is_finite());
    }
    assert!(
        unbounded_over > 0,
        "without the budget some update must spend more than {budget}"
    );
    assert!(
        deferred > 0 && slices >= deferred,
        "{deferred} deferred, {slices} slices"
    );
    let (_, batch_chi2) = dense_batch(&all, &start);
    s.settle().unwrap();
    let exact = total_chi2(&all, s.estimate()).unwrap();
    let rel = (exact - batch_chi2).abs() / batch_chi2;
    assert!(
        rel < 1e-9,
        "settled {exact} vs batch {batch_chi2} (rel {rel:e})"
    );
}

/// Lazy relinearisation relinearises less than exact updates, its bookkept chi2 stays that of
/// its linear models (the sum over factors, no drift), and `settle` still ends at the batch
/// optimum with the factors' own chi2.
#[test]
fn lazy_relinearization_relinearizes_less_and_settles_at_the_batch_optimum() {
    let seq = OnlineSequence::generate(&small_params(70)).unwrap();
    let go = |lazy: bool| {
        let mut s = Smoother::new(SmootherParams {
            relinearize_threshold: if lazy { 0.1 } else { 1e-4 },
            lazy_relinearization: lazy,
            ..SmootherParams::exact()
        });
        let mut relinearized = 0;
        for step in &seq.steps {
            let init = step.initial_values_from(s.estimate(), &seq.camera);
            relinearized += s.update(step.factors(), init).unwrap().relinearized_factors;
        }
        (s, relinearized)
    };
    let (mut lazy, lazy_count) = go(true);
    let (_, exact_count) = go(false);
    assert!(
        2 * lazy_count < exact_count,
        "lazy relinearised {lazy_count} factors, exact {exact_count}"
    );
    let mut all: Vec<Box<dyn Factor>> = Vec::new();
    for step in &seq.steps {
        all.extend(step.factors());
    }
    // Lazy updates end at the optimum of linear models, so at or above the batch optimum.
    let (_, batch_chi2) = dense_batch(&all, lazy.estimate());
    let own = total_chi2(&all, lazy.estimate()).unwrap();
    assert!(own >= batch_chi2 * (1.0 - 1e-12));
    lazy.settle().unwrap();
    let exact = total_chi2(&all, lazy.estimate()).unwrap();
    assert!(
        (exact - batch_chi2).abs() / batch_chi2 < 1e-9,
        "settled at {exact}, batch {batch_chi2}"
    );
    assert!((lazy.chi2() - exact).abs() <= 1e-9 * exact);
}

/// `settle` after unbounded updates changes nothing that matters: they are at the optimum.
#[test]
fn settle_after_exact_updates_is_a_no_op() {
    let seq = OnlineSequence::generate(&small_params(40)).unwrap();
    let mut s = run(Engine::Local, &seq, 40);
    let before = s.chi2();
    let r = s.settle().unwrap();
    assert!(r.chi2_after <= before * (1.0 + 1e-12));
    assert!((before - r.chi2_after) / before < 1e-6);
}

/// When the whole-graph Gauss-Newton round stops short (here: one iteration allowed), `settle`
/// finishes with Levenberg-Marquardt and relinearises everything at its result, so the reported
/// chi2 is the factors' own and the next update starts from a consistent cache.
#[test]
fn settle_falls_back_to_levenberg_marquardt_when_gauss_newton_stops_short() {
    let seq = OnlineSequence::generate(&small_params(60)).unwrap();
    let mut s = Smoother::new(SmootherParams {
        max_iterations: 1,
        decrease_tolerance: 1e-3,
        max_region_variables: Some(10),
        ..SmootherParams::exact()
    });
    let mut all: Vec<Box<dyn Factor>> = Vec::new();
    let mut start = Values::new();
    for step in &seq.steps[..50] {
        let init = step.initial_values_from(s.estimate(), &seq.camera);
        for (k, v) in init.iter() {
            start.insert_variable(k, v.clone());
        }
        all.extend(step.factors());
        s.update(step.factors(), init).unwrap();
    }
    let (_, batch_chi2) = dense_batch(&all, &start);
    let r = s.settle().unwrap();
    assert!(
        r.iterations > 1,
        "LM must have run after the one GN iteration"
    );
    let rel = (s.chi2() - batch_chi2).abs() / batch_chi2;
    assert!(
        rel < 1e-8,
        "settled {} vs batch {batch_chi2} (rel {rel:e})",
        s.chi2()
    );
    let exact = total_chi2(&all, s.estimate()).unwrap();
    assert!((s.chi2() - exact).abs() <= 1e-9 * exact);
    // The engine goes on from the resynchronised state.
    for step in &seq.steps[50..] {
        let init = step.initial_values_from(s.estimate(), &seq.camera);
        all.extend(step.factors());
        s.update(step.factors(), init).unwrap();
        let exact = total_chi2(&all, s.estimate()).unwrap();
        assert!((s.chi2() - exact).abs() <= 1e-9 * exact + 1e-12);
    }
}

/// Bounded updates and the settle after them are bit-for-bit repeatable too.
#[test]
fn bounded_updates_and_settle_are_deterministic() {
    let seq = OnlineSequence::generate(&small_params(60)).unwrap();
    let bounded = SmootherParams {
        decrease_tolerance: 1e-5,
        max_region_variables: Some(15),
        ..SmootherParams::exact()
    };
    // Lazy, with landmark summaries and short, windowed rings.
    let lazy = SmootherParams {
        ring_factors: Some(8),
        ring_window: Some(5),
        ..lazy_params(1e-6)
    };
    for params in [bounded, lazy] {
        check_deterministic_with(&seq, params);
    }
}

/// Two runs of the same updates and settle give bit-identical results.
fn check_deterministic_with(seq: &OnlineSequence, params: SmootherParams) {
    let go = || {
        let mut s = Smoother::new(params.clone());
        let mut remainders = Vec::new();
        for step in &seq.steps {
            let init = step.initial_values_from(s.estimate(), &seq.camera);
            remainders.push(
                s.update(step.factors(), init)
                    .unwrap()
                    .remainder_chi2
                    .to_bits(),
            );
        }
        s.settle().unwrap();
        (s.estimate().clone(), s.chi2().to_bits(), remainders)
    };
    assert_eq!(go(), go());
}

/// Feeds `seq` through a smoother and returns it with every factor and the initial values
/// the updates were given (for a batch reference).
fn feed(params: SmootherParams, seq: &OnlineSequence) -> (Smoother, Vec<Box<dyn Factor>>, Values) {
    let mut s = Smoother::new(params);
    let mut all: Vec<Box<dyn Factor>> = Vec::new();
    let mut start = Values::new();
    for step in &seq.steps {
        let init = step.initial_values_from(s.estimate(), &seq.camera);
        for (k, v) in init.iter() {
            start.insert_variable(k, v.clone());
        }
        all.extend(step.factors());
        s.update(step.factors(), init).unwrap();
    }
    (s, all, start)
}

/// The default on flights of other seeds and sizes than the benchmark's: loose between
/// settles, and the closing settle ends at the batch optimum.
#[test]
fn the_default_settles_at_the_batch_optimum_on_other_seeds_and_sizes() {
    for (seed, keyframes) in [(3, 70), (11, 95)] {
        let seq = OnlineSequence::generate(&SyntheticParams {
            seed,
            ..small_params(keyframes)
        })
        .unwrap();
        let (mut s, all, start) = feed(SmootherParams::default(), &seq);
        let (_, batch_chi2) = dense_batch(&all, &start);
        s.settle().unwrap();
        let rel = (s.chi2() - batch_chi2).abs() / batch_chi2;
        assert!(
            rel < 1e-9,
            "seed {seed}: settled at {} vs batch {batch_chi2} ({rel:e})",
            s.chi2()
        );
        let exact = total_chi2(&all, s.estimate()).unwrap();
        assert!((s.chi2() - exact).abs() <= 1e-9 * exact);
    }
}

/// An anytime settle: slices of one iteration each, with an update between two of them, end
/// where one settle of the same smoother ends.
#[test]
fn settle_slices_end_where_one_settle_ends() {
    let seq = OnlineSequence::generate(&small_params(70)).unwrap();
    let (head, tail) = seq.steps.split_at(69);
    let bounded = SmootherParams {
        decrease_tolerance: 1e-3,
        routine_decrease_tolerance: None,
        ..SmootherParams::exact()
    };
    let mut whole = Smoother::new(bounded.clone());
    let mut sliced = Smoother::new(bounded);
    for s in [&mut whole, &mut sliced] {
        for step in head {
            let init = step.initial_values_from(s.estimate(), &seq.camera);
            s.update(step.factors(), init).unwrap();
        }
    }
    // One slice, then the last update, then slices until done.
    let first = sliced.settle_slice(1).unwrap();
    assert!(!first.done, "one iteration cannot settle this: {first:?}");
    assert_eq!(first.report.iterations, 1);
    for s in [&mut whole, &mut sliced] {
        let init = tail[0].initial_values_from(s.estimate(), &seq.camera);
        s.update(tail[0].factors(), init).unwrap();
    }
    let mut slices = 0;
    loop {
        let p = sliced.settle_slice(1).unwrap();
        assert!(p.report.iterations <= 1, "{p:?}");
        slices += 1;
        if p.done {
            assert_eq!(p.report.remainder_chi2, 0.0);
            break;
        }
        assert!(slices < 100, "slices do not finish");
    }
    assert!(slices > 1, "the settle took one slice: nothing was sliced");
    whole.settle().unwrap();
    let rel = (sliced.chi2() - whole.chi2()).abs() / whole.chi2();
    assert!(
        rel < 1e-9,
        "slices end at {}, one settle at {} ({rel:e})",
        sliced.chi2(),
        whole.chi2()
    );
    // Done means done: another slice changes nothing.
    let again = sliced.settle_slice(1).unwrap();
    assert!(again.done);
    assert!((again.report.chi2_after - again.report.chi2_before).abs() <= 1e-9 * whole.chi2());
}

/// `settle_until` asks its closure between slices and stops when told, or when done.
#[test]
fn settle_until_stops_when_the_caller_says() {
    let seq = OnlineSequence::generate(&small_params(70)).unwrap();
    let bounded = SmootherParams {
        decrease_tolerance: 1e-3,
        routine_decrease_tolerance: None,
        ..SmootherParams::exact()
    };
    let (mut s, _, _) = feed(bounded.clone(), &seq);
    let mut asked = 0;
    let p = s
        .settle_until(|| {
            asked += 1;
            asked < 2
        })
        .unwrap();
    assert!(!p.done, "{p:?}");
    assert_eq!(p.slices, 2);
    assert_eq!(asked, 2);
    let p = s.settle_until(|| true).unwrap();
    assert!(p.done, "{p:?}");
    let (mut once, _, _) = feed(bounded, &seq);
    once.settle().unwrap();
    assert!((s.chi2() - once.chi2()).abs() <= 1e-9 * once.chi2());
}

/// The bookkept remainder is block-diagonal and misses the drift a long loop closes through
/// many landmark re-observations (none surprising alone): without settle slices the default
/// drifts 0.4–1.7 % above the optimum on these flights (laps of 200 keyframes, seeds other
/// than the benchmark's among them). Running a slice whenever `slice_due` says so keeps it
/// within a small fraction of that, and the slices come periodically, not after every update.
#[test]
fn slices_when_due_catch_what_the_bookkeeping_misses() {
    use crate::estimation::factor::Graph;
    for seed in [1u64, 2, 7] {
        let seq = OnlineSequence::generate(&SyntheticParams {
            seed,
            keyframes: 420,
            lap_keyframes: 200,
            ..SyntheticParams::default()
        })
        .unwrap();
        let mut gaps = Vec::new();
        for with_slices in [false, true] {
            let mut s = Smoother::new(SmootherParams::default());
            let mut graph = Graph::new();
            let mut slices = 0;
            for step in &seq.steps {
                let init = step.initial_values_from(s.estimate(), &seq.camera);
                let report = s.update(step.factors(), init).unwrap();
                for f in step.factors() {
                    graph.add_boxed(f);
                }
                if report.deferred {
                    assert!(s.slice_due(), "seed {seed}: deferred work, no slice due");
                }
                if with_slices && s.slice_due() {
                    s.settle_slice(1).unwrap();
                    slices += 1;
                }
            }
            if with_slices {
                assert!(
                    slices > 5 && slices * 3 < seq.steps.len(),
                    "seed {seed}: {slices} slices over {} updates",
                    seq.steps.len()
                );
            }
            gaps.push(
                super::bench::Checkpoint::against_batch(&graph, s.estimate(), seq.steps.len())
                    .unwrap()
                    .gap_rel(),
            );
        }
        let (without, with) = (gaps[0], gaps[1]);
        assert!(
            without > 2e-3,
            "seed {seed}: the flight should drift without slices ({without:e})"
        );
        assert!(
            with < 0.1 * without && with < 1e-3,
            "seed {seed}: {with:e} above the optimum with slices, {without:e} without"
        );
    }
}

/// A round is priced at the factors it holds: a landmark's summary stands in for its
/// observations from earlier laps, so they cost a revisit nothing. Pricing them (every pass of
/// every lap) made routine revisits afford a single iteration and defer, lap after lap more
/// of them (from 8,300 keyframes on at the benchmark's budget).
#[test]
fn a_round_is_priced_at_the_factors_it_holds_not_at_a_landmarks_history() {
    let seq = OnlineSequence::generate(&small_params(300)).unwrap();
    let params = SmootherParams::default();
    let mut s = run_with(params.clone(), &seq, seq.steps.len());
    assert!(s.local.summarized_factors() > 0);
    let Smoother {
        local,
        factors,
        values,
        ..
    } = &mut s;
    // The landmark most observed, which holds a summary of its earlier laps.
    let mut count: BTreeMap<Key, usize> = BTreeMap::new();
    for f in factors.iter() {
        if let [_, l] = f.keys()
            && l.kind == crate::estimation::key::KeyKind::Landmark
        {
            *count.entry(*l).or_default() += 1;
        }
    }
    let (&landmark, &n) = count
        .iter()
        .max_by_key(|(k, n)| (**n, std::cmp::Reverse(**k)))
        .unwrap();
    assert!(n >= 16, "{n} observations");
    let (price, held, all) = local
        .price_of_a_round_at(factors, values, landmark, 5, params.relinearize_threshold)
        .unwrap();
    assert_eq!(price, held, "priced {price}, the round holds {held}");
    assert!(
        2 * held < all,
        "the summary should hold most of it: the round holds {held} of {all}"
    );
}

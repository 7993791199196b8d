//! `sightline bench planner`: 1,000 candidates × 30 steps on a seeded map of 200 landmarks and
//! 5,000 keyframes; the fast path against naive re-factorisation, and its flatness in graph size.
//!
//! Timed as a planning cycle is: the belief's sparse factor (what the smoother holds, with the
//! landmarks and the newest pose ordered last) is built beforehand and reported apart; the
//! planning time covers the γ pass, the joint-marginal recovery from that factor and every
//! candidate's evaluation. Each figure is the best of `--repeats` runs.

use std::collections::BTreeMap;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use nalgebra::Vector3;
use sightline::estimation::{Key, UavPose};
use sightline::planning::synthetic::{MapSpec, SyntheticMap, generate_map, random_candidates};
use sightline::planning::{
    Belief, Candidate, FactoredInformation, MarginalSource, PlanReport, Planner, PlannerParams,
};

/// Arguments.
#[derive(clap::Args, Debug)]
pub struct BenchPlannerArgs {
    /// Print the figures as JSON.
    #[arg(long)]
    json: bool,
    /// Number of candidates.
    #[arg(long, default_value_t = 1000)]
    candidates: usize,
    /// Look-ahead steps per candidate.
    #[arg(long, default_value_t = 30)]
    steps: usize,
    /// Keyframes of the main map.
    #[arg(long, default_value_t = 5000)]
    keyframes: usize,
    /// Landmarks of every map.
    #[arg(long, default_value_t = 200)]
    landmarks: usize,
    /// Keyframe counts of the flatness sweep, comma separated.
    #[arg(long, value_delimiter = ',', default_value = "1000,5000,20000")]
    sweep: Vec<usize>,
    /// Candidates evaluated by naive re-factorisation (it is slow).
    #[arg(long, default_value_t = 3)]
    naive_subset: usize,
    /// Runs per timing (the best is reported).
    #[arg(long, default_value_t = 3)]
    repeats: usize,
    /// Seed of the map and the candidates.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

struct Setup {
    map: SyntheticMap,
    factored: FactoredInformation,
    candidates: Vec<Candidate>,
    factorization_ms: f64,
}

fn setup(
    args: &BenchPlannerArgs,
    params: &PlannerParams,
    keyframes: usize,
) -> anyhow::Result<Setup> {
    let spec = MapSpec {
        keyframes,
        landmarks: args.landmarks,
        ..MapSpec::default()
    };
    let map = generate_map(&spec, params, args.seed).context("generating the map")?;
    let mut trailing = vec![map.current_pose];
    trailing.extend((0..args.landmarks as u64).map(Key::landmark));
    let t = Instant::now();
    let factored = map
        .information
        .factor_with_trailing(&trailing)
        .context("factorising the map")?;
    let factorization_ms = t.elapsed().as_secs_f64() * 1e3;
    let start = *map.estimate.get::<UavPose>(map.current_pose)?;
    let candidates = random_candidates(
        &start,
        args.candidates,
        args.steps,
        params.step_length_m,
        args.seed + 1,
    );
    Ok(Setup {
        map,
        factored,
        candidates,
        factorization_ms,
    })
}

fn plan_timed(
    s: &Setup,
    params: &PlannerParams,
    goal: Vector3<f64>,
    repeats: usize,
) -> anyhow::Result<(f64, PlanReport)> {
    let belief = Belief {
        estimate: &s.map.estimate,
        current_pose: s.map.current_pose,
        preserved: &s.map.preserved,
        marginals: &s.factored,
    };
    let mut best = f64::INFINITY;
    let mut report = None;
    for _ in 0..repeats.max(1) {
        let t = Instant::now();
        let r = Planner::plan(&belief, &s.candidates, goal, params)?;
        best = best.min(t.elapsed().as_secs_f64() * 1e3);
        report = Some(r);
    }
    Ok((best, report.expect("at least one run")))
}

/// Runs the subcommand.
pub fn run(args: BenchPlannerArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(
        args.candidates >= 1 && args.steps >= 1,
        "--candidates and --steps must be >= 1"
    );
    let params = PlannerParams::default();
    let goal = Vector3::new(0.0, 0.0, 10.0);
    let threads = rayon::current_num_threads();

    let main = setup(&args, &params, args.keyframes)?;
    let (total_ms, report) = plan_timed(&main, &params, goal, args.repeats)?;
    // The marginal recovery alone (also inside total_ms).
    let t = Instant::now();
    main.factored.joint_covariance(&report.involved)?;
    let marginal_ms = t.elapsed().as_secs_f64() * 1e3;
    let per_candidate_us = total_ms * 1e3 / args.candidates as f64;
    let n = args.candidates as f64;
    let reach = report
        .ranked
        .iter()
        .map(|c| c.steps[0].observations.len() as f64)
        .sum::<f64>()
        / n;
    let reid = report
        .ranked
        .iter()
        .map(|c| {
            c.steps
                .iter()
                .flat_map(|s| &s.observations)
                .filter(|o| o.gamma)
                .count() as f64
        })
        .sum::<f64>()
        / n;
    let inst = report
        .ranked
        .iter()
        .map(|c| {
            c.steps
                .iter()
                .flat_map(|s| &s.observations)
                .filter(|o| o.instance.is_some())
                .count() as f64
        })
        .sum::<f64>()
        / n;

    // Naive re-factorisation on a subset.
    let subset: Vec<Candidate> = main
        .candidates
        .iter()
        .take(args.naive_subset.max(1))
        .cloned()
        .collect();
    let belief = Belief {
        estimate: &main.map.estimate,
        current_pose: main.map.current_pose,
        preserved: &main.map.preserved,
        marginals: &main.factored,
    };
    let t = Instant::now();
    let naive = Planner::plan_naive(&belief, &main.map.information, &subset, goal, &params)?;
    let naive_per_candidate_us = t.elapsed().as_secs_f64() * 1e6 / subset.len() as f64;
    let naive_ratio = naive_per_candidate_us / per_candidate_us;
    let mut max_rel_diff: f64 = 0.0;
    for c in &naive.ranked {
        let f = report
            .candidate(&c.name)
            .context("candidate missing from the fast report")?;
        for (a, b) in f.steps.iter().zip(&c.steps) {
            max_rel_diff =
                max_rel_diff.max((a.sqrt_trace_pos - b.sqrt_trace_pos).abs() / b.sqrt_trace_pos);
        }
    }

    let mut by_kf: BTreeMap<String, f64> = BTreeMap::new();
    let mut fact_by_kf: BTreeMap<String, f64> = BTreeMap::new();
    for &kf in &args.sweep {
        let (ms, fact) = if kf == args.keyframes {
            (total_ms, main.factorization_ms)
        } else {
            let s = setup(&args, &params, kf)?;
            (
                plan_timed(&s, &params, goal, args.repeats)?.0,
                s.factorization_ms,
            )
        };
        by_kf.insert(kf.to_string(), ms);
        fact_by_kf.insert(kf.to_string(), fact);
    }
    let sweep: Vec<f64> = by_kf.values().copied().collect();
    let flatness = sweep.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
        / sweep.iter().cloned().fold(f64::INFINITY, f64::min);

    if args.json {
        let out = serde_json::json!({
            "total_ms": total_ms,
            "per_candidate_us": per_candidate_us,
            "naive_ratio": naive_ratio,
            "max_rel_diff": max_rel_diff,
            "total_ms_by_keyframes": by_kf,
            "marginal_ms": marginal_ms,
            "naive_per_candidate_us": naive_per_candidate_us,
            "naive_candidates": subset.len(),
            "factorization_ms_by_keyframes": fact_by_kf,
            "flatness_ratio": flatness,
            "candidates": args.candidates,
            "steps": args.steps,
            "keyframes": args.keyframes,
            "landmarks": args.landmarks,
            "involved_landmarks": report.involved.len() - 1,
            "landmarks_in_reach_mean": reach,
            "reidentifications_per_candidate": reid,
            "new_instance_observations_per_candidate": inst,
            "threads": threads,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "sightline bench planner: {} candidates × {} steps, {} landmarks, {} keyframes, {} threads",
            args.candidates, args.steps, args.landmarks, args.keyframes, threads
        );
        println!(
            "  mode {:?}, new instances {}, r_IMP {}°",
            params.reid.mode, params.model_new_instances, params.reid.r_imp_deg
        );
        println!(
            "  landmarks in reach per candidate   {reach:.1} (union over all candidates: {})",
            report.involved.len() - 1
        );
        println!(
            "  re-identifications per candidate   {reid:.1}, new-instance observations {inst:.1}"
        );
        println!(
            "  total planning time                {total_ms:.2} ms (marginal recovery {marginal_ms:.2} ms)"
        );
        println!("  per candidate                      {per_candidate_us:.2} µs");
        println!(
            "  naive re-factorisation             {:.0} µs per candidate on {} candidates: {naive_ratio:.0}× slower",
            naive_per_candidate_us,
            subset.len()
        );
        println!("  largest relative difference        {max_rel_diff:.2e}");
        for (k, v) in &by_kf {
            println!(
                "  total at {k:>6} keyframes          {v:.2} ms (smoother's factorisation, not timed above: {:.0} ms)",
                fact_by_kf[k]
            );
        }
        println!("  flatness (slowest / fastest)       {flatness:.2}");
    }
    Ok(ExitCode::SUCCESS)
}

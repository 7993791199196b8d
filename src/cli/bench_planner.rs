//! `sightline bench planner`: 1,000 candidates × 30 steps on a seeded map of 200 landmarks and
//! 5,000 keyframes; the fast path against naive re-factorisation, and its flatness in graph size.
//!
//! Timed as a planning cycle is: the belief's sparse factor (what the smoother holds, with the
//! landmarks and the newest pose ordered last) is built beforehand and reported apart; the
//! planning time covers the γ pass, the joint-marginal recovery from that factor and every
//! candidate's evaluation. Each figure is the best of `--repeats` runs.
//!
//! The maps (`--survey laps`, the default) are [`MapSpec::bench`]: 200 landmarks on a 420 m
//! square (about 20 in reach of a candidate), surveyed by identical laps over its central 160 m
//! (rows and columns 40 m apart, 960 keyframes a lap) that end at the same planning point, the
//! centre. Every map of at least one lap (all of the sweep's) thus holds the same recent
//! history, and has seen every landmark from every direction it will ever see it from: the
//! candidates, their γ pass and their fast-path work are the same, and a bigger map only adds
//! earlier laps (a longer odometry chain, more observations and loop closures, more preserved LOS
//! per landmark, a bigger factor). The flatness sweep thus changes the graph and nothing else; the
//! per-map counts of landmarks in reach, re-identifications, new-instance observations and
//! involved landmarks are printed (and in the JSON, `work_by_keyframes`) to show it.
//! `--survey lawnmower` is the earlier layout (310 m square, a lawnmower cut wherever the
//! keyframes run out): there the maps of the sweep pose different planning problems.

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
    /// Survey of the maps: `laps` (the default: every map ends at the same planning point with the
    /// same recent history) or `lawnmower` (the earlier layout, cut wherever the keyframes run
    /// out, so maps of different sizes pose different planning problems).
    #[arg(long, default_value = "laps", value_parser = ["laps", "lawnmower"])]
    survey: String,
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
    let spec = if args.survey == "lawnmower" {
        MapSpec {
            keyframes,
            landmarks: args.landmarks,
            ..MapSpec::default()
        }
    } else {
        MapSpec::bench(keyframes, args.landmarks)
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

/// What the candidates of one plan do, averaged per candidate: the work the timing covers.
#[derive(Clone, Copy, Debug, serde::Serialize)]
struct Work {
    landmarks_in_reach: f64,
    reidentifications: f64,
    new_instance_observations: f64,
    involved_landmarks: usize,
}

fn work(report: &PlanReport) -> Work {
    let n = report.ranked.len().max(1) as f64;
    let per = |f: &dyn Fn(&sightline::planning::ObservationReport) -> bool| {
        report
            .ranked
            .iter()
            .map(|c| {
                c.steps
                    .iter()
                    .flat_map(|s| &s.observations)
                    .filter(|o| f(o))
                    .count() as f64
            })
            .sum::<f64>()
            / n
    };
    Work {
        landmarks_in_reach: report
            .ranked
            .iter()
            .map(|c| c.steps.first().map_or(0, |s| s.observations.len()) as f64)
            .sum::<f64>()
            / n,
        reidentifications: per(&|o| o.gamma),
        new_instance_observations: per(&|o| o.instance.is_some()),
        involved_landmarks: report.involved.len().saturating_sub(1),
    }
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
    let main_work = work(&report);
    let (reach, reid, inst) = (
        main_work.landmarks_in_reach,
        main_work.reidentifications,
        main_work.new_instance_observations,
    );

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
    let mut work_by_kf: BTreeMap<String, Work> = BTreeMap::new();
    let mut sweep_rows = Vec::new();
    for &kf in &args.sweep {
        let (ms, fact, w) = if kf == args.keyframes {
            (total_ms, main.factorization_ms, main_work)
        } else {
            let s = setup(&args, &params, kf)?;
            let (ms, r) = plan_timed(&s, &params, goal, args.repeats)?;
            (ms, s.factorization_ms, work(&r))
        };
        by_kf.insert(kf.to_string(), ms);
        fact_by_kf.insert(kf.to_string(), fact);
        work_by_kf.insert(kf.to_string(), w);
        sweep_rows.push((kf, ms, fact, w));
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
            "work_by_keyframes": work_by_kf,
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
            "survey": args.survey,
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        println!(
            "sightline bench planner: {} candidates × {} steps, {} landmarks, {} keyframes, {} threads",
            args.candidates, args.steps, args.landmarks, args.keyframes, threads
        );
        println!(
            "  mode {:?}, new instances {}, r_IMP {}°, survey {}",
            params.reid.mode, params.model_new_instances, params.reid.r_imp_deg, args.survey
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
        if args.survey == "lawnmower" {
            println!("  flatness sweep (lawnmower: each map ends elsewhere, so the work differs):");
        } else {
            println!(
                "  flatness sweep (same planning point and recent history; bigger maps add earlier laps):"
            );
        }
        println!(
            "    keyframes   total ms   in reach   re-identified   new-instance obs   involved   factorisation ms (not timed)"
        );
        for (kf, ms, fact, w) in &sweep_rows {
            println!(
                "    {kf:>9}   {ms:>8.2}   {:>8.1}   {:>13.1}   {:>16.1}   {:>8}   {fact:>8.0}",
                w.landmarks_in_reach,
                w.reidentifications,
                w.new_instance_observations,
                w.involved_landmarks
            );
        }
        println!("  flatness (slowest / fastest)       {flatness:.2}");
    }
    Ok(ExitCode::SUCCESS)
}

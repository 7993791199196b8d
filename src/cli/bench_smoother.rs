//! `sightline bench smoother`: batch solves on the standard datasets and the 5,000-keyframe
//! online landmark sequence.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;

use sightline::estimation::smoother::SmootherParams;
use sightline::estimation::smoother::bench::run_online;
use sightline::estimation::synthetic::SyntheticParams;
use sightline::io::Dataset;
use sightline::io::pipeline::{InitMode, SolveOptions, run_incremental, solve_dataset};
use sightline::stats::percentile;

use super::smoother_args::{Preset, SmootherArgs};
use super::solve::WallClock;

/// Datasets shipped in `tests/data`, smallest first.
const SHIPPED: &[&str] = &[
    "w100.graph",
    "example.graph",
    "known_landmark_localization_20.g2o",
    "M3500.g2o",
    "sphere2500.g2o",
    "victoria_park.txt",
];

/// Large datasets looked up outside the repository.
const LARGE: &[&str] = &["w10000.graph", "parking-garage.g2o"];

/// Arguments of `sightline bench smoother`.
#[derive(clap::Args, Debug)]
#[command(after_long_help = "\
For each dataset: LM from the file's initial values (staged for dead-reckoned files such as \
victoria_park.txt) with the gauge prior sigma 0.01 on the first pose, the median over --repeats \
runs of the solve time, the time per iteration and the final-pose marginal time, the peak RSS \
while it ran (what was resident before included), and chi2_final; 'GTSAM ref' is the LM time of \
GTSAM's reference run in tests/data/reference (another machine; benches/gtsam_compare.py times \
GTSAM on this one); then the file fed pose by pose through Smoother::update with the smoother's \
options, as solve --incremental does: incremental_p99_ms and incremental_max_ms (the worst \
update; settle slices timed apart, the longest as incremental_max_slice_ms) and the closing \
settle. Datasets come from tests/data; the large ones (w10000.graph, \
parking-garage.g2o) from $SIGHTLINE_DATA, ../shared/data next to the repository, or \
/work/shared/data, and are reported as skipped when absent. Then the seeded synthetic online sequence (5,000 UAV keyframes, ~10 \
range-azimuth-elevation observations each, a lap every 1,000 keyframes) fed through \
Smoother::update: median and p99 update time over the 200 updates ending at keyframe 1,000 and \
5,000 (and at the end of every lap), with the online chi2 against a batch Gauss-Newton solve of \
the same graph at the end of every lap and at the end (chi2_gap_rel = (online - batch) / batch), \
and recovery_updates: from the first loop closure (keyframe 1,000), the updates until the \
estimate is within 1e-4 of the batch optimum of the graph so far (a batch solve after each, \
untimed; absent if not within 100). \
After the last update one Smoother::settle runs, timed, and its distance from the batch \
optimum is reported. The online sequence runs with SmootherParams::default() unless told \
--preset exact (the batch optimum after every update; about 7 minutes) or --preset online; the \
other smoother flags adjust the preset. --online-keyframes shortens the run; the 5,000-keyframe figures are \
then absent. Peak memory is the process's VmHWM. Build with --release for meaningful figures.")]
pub struct BenchSmootherArgs {
    /// Print one JSON object instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Runs per dataset (the median is reported).
    #[arg(long, value_name = "N", default_value_t = 3)]
    pub repeats: usize,
    /// Skip the online sequence.
    #[arg(long)]
    pub skip_online: bool,
    /// Only the datasets whose file name contains this.
    #[arg(long, value_name = "TEXT")]
    pub only: Option<String>,
    /// Keyframes of the online sequence.
    #[arg(long, value_name = "N", default_value_t = 5000)]
    pub online_keyframes: usize,
    /// Seed of the online sequence (its landmarks, lap offsets and noise) [default: the
    /// benchmark's, 7]. Other seeds check the default on flights it was not tuned on.
    #[arg(long, value_name = "N")]
    pub online_seed: Option<u64>,
    /// The online smoother's options (bounded updates, lazy relinearisation, short rings).
    #[command(flatten)]
    pub smoother: SmootherArgs,
}

#[derive(serde::Serialize)]
struct DatasetRow {
    solve_s: f64,
    per_iteration_s: f64,
    marginal_s: f64,
    chi2_final: f64,
    iterations: usize,
    init: &'static str,
    /// Peak RSS while this dataset ran (loaded, solved, marginal, fed incrementally), what was
    /// resident before included.
    peak_rss_mb: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    gtsam_lm_time_s: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    gtsam_chi2_final: Option<f64>,
    /// The same file fed pose by pose through `Smoother::update` with the smoother's options
    /// (`solve --incremental --prior-sigma 0.01`): p99 and largest update, ms (settle slices
    /// timed apart), the longest slice and the closing settle, ms.
    incremental_p99_ms: f64,
    incremental_max_ms: f64,
    incremental_max_slice_ms: f64,
    incremental_settle_ms: f64,
}

#[derive(serde::Serialize)]
struct WindowRow {
    keyframes: usize,
    median_ms: f64,
    p99_ms: f64,
    max_ms: f64,
    /// (online − batch) / batch chi2 after the window's last update (the batch solve of the
    /// graph so far, untimed).
    chi2_gap_rel: f64,
}

#[derive(serde::Serialize)]
struct OnlineRow {
    median_ms_1000: f64,
    p99_ms_1000: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    median_ms_5000: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    p99_ms_5000: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    max_ms_5000: Option<f64>,
    /// For a run of another length N than 5,000: `median_ms_N`, `p99_ms_N` and `max_ms_N` of
    /// the 200 updates ending at its last keyframe.
    #[serde(flatten)]
    at_end: BTreeMap<String, f64>,
    /// The 200 updates ending at each lap (every 1,000 keyframes) and at the end.
    windows: Vec<WindowRow>,
    /// Largest update of the whole run.
    max_ms: f64,
    /// (online − batch) / batch chi2 at 1,000 keyframes and at the end.
    chi2_gap_rel_1000: f64,
    chi2_gap_rel_end: f64,
    decrease_tolerance: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    routine_decrease_tolerance: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    max_region_variables: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    max_update_work: Option<usize>,
    /// Updates that stopped at their budget and left work to settle slices.
    deferred_updates: usize,
    /// `Smoother::settle_slice(1)` calls run between updates (one after an update whenever
    /// `Smoother::slice_due` says so), and the longest, ms.
    settle_slices: usize,
    max_slice_ms: f64,
    /// Set when relinearisation was lazy, with this threshold.
    #[serde(skip_serializing_if = "Option::is_none")]
    lazy_relinearize_threshold: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    ring_factors: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    ring_window: Option<usize>,
    /// Lazy updates that kept landmark summaries.
    landmark_summaries: bool,
    /// Updates from the first loop closure (keyframe 1,000) until the estimate was within
    /// 1e-4 relative chi2 of the batch optimum of the graph so far; absent if not within 100.
    #[serde(skip_serializing_if = "Option::is_none")]
    recovery_updates: Option<usize>,
    /// Settle slices run between those updates.
    recovery_slices: usize,
    /// The relative chi2 gap to the batch optimum after the closing update, and after the
    /// last update checked (the one that recovered, or the 100th).
    recovery_gap_rel_first: f64,
    recovery_gap_rel_last: f64,
    /// That gap after each update checked, in order.
    recovery_gaps_rel: Vec<f64>,
    /// One `Smoother::settle` after the last update: its time and where it ends.
    settle_ms: f64,
    /// Iterations of that settle (whole-graph factorisations, each).
    settle_iterations: usize,
    chi2_gap_rel_settled: f64,
    total_s: f64,
    keyframes: usize,
    factors: usize,
    /// VmHWM right after the online run (it runs first, so this is its own peak).
    peak_rss_mb: Option<f64>,
}

#[derive(serde::Serialize)]
struct Report {
    datasets: BTreeMap<String, DatasetRow>,
    skipped: Vec<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    online: Option<OnlineRow>,
    peak_rss_mb: Option<f64>,
}

/// Where the shipped datasets are: `tests/data` under the working directory, else under the
/// source tree the binary was built from.
fn shipped_dir() -> PathBuf {
    let local = PathBuf::from("tests/data");
    if local.is_dir() {
        local
    } else {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data")
    }
}

/// Candidate directories for the large datasets, in search order.
fn large_dirs() -> Vec<PathBuf> {
    let mut dirs = Vec::new();
    if let Some(d) = std::env::var_os("SIGHTLINE_DATA") {
        dirs.push(PathBuf::from(d));
    }
    dirs.push(PathBuf::from("../shared/data"));
    dirs.push(Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data"));
    dirs.push(PathBuf::from("/work/shared/data"));
    dirs
}

/// Resets the process's peak RSS (VmHWM) to its current RSS, so the next [`peak_rss_mb`] is the
/// peak since now (Linux: `5` to `/proc/self/clear_refs`). Where that is refused, peaks stay
/// cumulative.
fn reset_peak_rss() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// Peak resident set size of this process (VmHWM), MB.
fn peak_rss_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// GTSAM's reference LM time and chi2 for a dataset, when `reference/<stem>.json` exists.
fn gtsam_reference(dir: &Path, file: &str) -> (Option<f64>, Option<f64>) {
    let stem = file.rsplit_once('.').map_or(file, |(s, _)| s);
    let path = dir.join("reference").join(format!("{stem}.json"));
    let Ok(text) = std::fs::read_to_string(path) else {
        return (None, None);
    };
    let Ok(json) = serde_json::from_str::<serde_json::Value>(&text) else {
        return (None, None);
    };
    (
        json["lm"]["time_s"].as_f64(),
        json["lm"]["chi2_final"].as_f64(),
    )
}

fn bench_dataset(
    path: &Path,
    repeats: usize,
    reference_dir: &Path,
    smoother: &SmootherParams,
) -> anyhow::Result<DatasetRow> {
    let ds = Dataset::load(path)?;
    let last = ds.last_pose().context("the file has no pose")?;
    let options = SolveOptions {
        prior_sigma: Some(0.01),
        marginal: Some(last),
        init: InitMode::Auto,
        ..SolveOptions::default()
    };
    let mut solve_s = Vec::new();
    let mut marginal_s = Vec::new();
    let mut last_outcome = None;
    for _ in 0..repeats.max(1) {
        let clock = WallClock::new();
        let outcome = solve_dataset(&ds, &options, &clock)?;
        solve_s.push(outcome.time_s);
        marginal_s.push(outcome.marginal_time_s);
        last_outcome = Some(outcome);
    }
    let outcome = last_outcome.context("no run")?;
    let solve = percentile(&solve_s, 0.5);
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default();
    let (gtsam_time, gtsam_chi2) = gtsam_reference(reference_dir, &name);
    let incremental =
        run_incremental(&ds, Some(0.01), smoother, &WallClock::new()).context("incremental run")?;
    let step_ms: Vec<f64> = incremental.step_s.iter().map(|s| s * 1e3).collect();
    Ok(DatasetRow {
        incremental_p99_ms: percentile(&step_ms, 0.99),
        incremental_max_ms: step_ms.iter().copied().fold(0.0, f64::max),
        incremental_max_slice_ms: incremental.slice_s.iter().copied().fold(0.0, f64::max) * 1e3,
        incremental_settle_ms: incremental.settle_s * 1e3,
        solve_s: solve,
        per_iteration_s: solve / outcome.iterations.max(1) as f64,
        marginal_s: percentile(&marginal_s, 0.5),
        chi2_final: outcome.chi2_final,
        iterations: outcome.iterations,
        init: if outcome.init == InitMode::Staged {
            "staged"
        } else {
            "file"
        },
        peak_rss_mb: None,
        gtsam_lm_time_s: gtsam_time,
        gtsam_chi2_final: gtsam_chi2,
    })
}

/// Runs `sightline bench smoother`.
pub fn run(args: BenchSmootherArgs) -> anyhow::Result<ExitCode> {
    let shipped = shipped_dir();
    let mut files: Vec<PathBuf> = SHIPPED.iter().map(|f| shipped.join(f)).collect();
    let mut skipped = Vec::new();
    for name in LARGE {
        match large_dirs()
            .into_iter()
            .map(|d| d.join(name))
            .find(|p| p.is_file())
        {
            Some(p) => files.push(p),
            None => skipped.push(format!(
                "{name} (not found in $SIGHTLINE_DATA, ../shared/data or /work/shared/data)"
            )),
        }
    }
    let smoother = args.smoother.params(Preset::Default)?;
    let online = if args.skip_online {
        None
    } else {
        let n = args.online_keyframes;
        anyhow::ensure!(n >= 1000, "--online-keyframes must be >= 1000, got {n}");
        if !args.json {
            eprintln!("bench smoother: online sequence ({n} keyframes) ...");
        }
        let defaults = SyntheticParams::default();
        let params = SyntheticParams {
            keyframes: n,
            seed: args.online_seed.unwrap_or(defaults.seed),
            ..defaults
        };
        let start = Instant::now();
        let mut clock = || start.elapsed().as_secs_f64();
        // The gap to the batch optimum is checked at the end of every lap (and at the end).
        let mut ends: Vec<usize> = (1000..=n).step_by(1000).collect();
        if ends.last() != Some(&n) {
            ends.push(n);
        }
        let run =
            run_online(&params, smoother.clone(), &ends, &mut clock).context("online sequence")?;
        let total_s = start.elapsed().as_secs_f64();
        let w1000 = run
            .window(1000)
            .context("the online run is shorter than 1,000 keyframes")?;
        let w5000 = run.window(5000);
        let gap = |k: usize| {
            run.checkpoints
                .iter()
                .find(|c| c.keyframes == k)
                .map(|c| c.gap_rel())
                .unwrap_or(f64::NAN)
        };
        let windows = ends
            .iter()
            .filter_map(|&k| run.window(k))
            .map(|w| WindowRow {
                keyframes: w.keyframes,
                median_ms: w.median_ms,
                p99_ms: w.p99_ms,
                max_ms: w.max_ms,
                chi2_gap_rel: gap(w.keyframes),
            })
            .collect();
        Some(OnlineRow {
            median_ms_1000: w1000.median_ms,
            p99_ms_1000: w1000.p99_ms,
            median_ms_5000: w5000.map(|w| w.median_ms),
            p99_ms_5000: w5000.map(|w| w.p99_ms),
            max_ms_5000: w5000.map(|w| w.max_ms),
            at_end: match run.window(n) {
                Some(w) if n != 5000 && n != 1000 => BTreeMap::from([
                    (format!("median_ms_{n}"), w.median_ms),
                    (format!("p99_ms_{n}"), w.p99_ms),
                    (format!("max_ms_{n}"), w.max_ms),
                ]),
                _ => BTreeMap::new(),
            },
            windows,
            max_ms: run.step_s.iter().fold(0.0f64, |m, s| m.max(s * 1e3)),
            chi2_gap_rel_1000: gap(1000),
            chi2_gap_rel_end: gap(n),
            decrease_tolerance: smoother.decrease_tolerance,
            routine_decrease_tolerance: smoother.routine_decrease_tolerance,
            max_region_variables: smoother.max_region_variables,
            max_update_work: smoother.max_update_work,
            deferred_updates: run.deferred,
            settle_slices: run.slice_s.len(),
            max_slice_ms: run.slice_s.iter().fold(0.0f64, |m, s| m.max(s * 1e3)),
            lazy_relinearize_threshold: smoother
                .lazy_relinearization
                .then_some(smoother.relinearize_threshold),
            ring_factors: smoother.ring_factors,
            ring_window: smoother.ring_window,
            landmark_summaries: smoother.landmark_summaries_active(),
            recovery_updates: run.recovery_updates,
            recovery_slices: run.recovery_slices,
            recovery_gap_rel_first: run.recovery_gaps.first().copied().unwrap_or(f64::NAN),
            recovery_gap_rel_last: run.recovery_gaps.last().copied().unwrap_or(f64::NAN),
            recovery_gaps_rel: run.recovery_gaps.clone(),
            settle_ms: run.settle.map_or(f64::NAN, |(s, _)| s * 1e3),
            settle_iterations: run.settle_iterations,
            chi2_gap_rel_settled: match (run.settle, run.checkpoints.last()) {
                (Some((_, chi2)), Some(c)) if c.keyframes == n => {
                    (chi2 - c.chi2_batch) / c.chi2_batch
                }
                _ => f64::NAN,
            },
            total_s,
            keyframes: run.step_s.len(),
            factors: run.factors,
            peak_rss_mb: peak_rss_mb(),
        })
    };
    let mut datasets = BTreeMap::new();
    for path in files {
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_default();
        if args.only.as_deref().is_some_and(|o| !name.contains(o)) {
            continue;
        }
        if !path.is_file() {
            skipped.push(format!("{name} (not found at {})", path.display()));
            continue;
        }
        if !args.json {
            eprintln!("bench smoother: {name} ...");
        }
        reset_peak_rss();
        let mut row = bench_dataset(&path, args.repeats, &shipped, &smoother)
            .with_context(|| format!("{}", path.display()))?;
        row.peak_rss_mb = peak_rss_mb();
        datasets.insert(name, row);
    }
    let report = Report {
        datasets,
        skipped,
        online,
        peak_rss_mb: peak_rss_mb(),
    };
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    if args.json {
        serde_json::to_writer_pretty(&mut out, &report)?;
        writeln!(out)?;
    } else {
        print_table(&mut out, &report)?;
    }
    Ok(ExitCode::SUCCESS)
}

fn print_table(out: &mut impl Write, r: &Report) -> std::io::Result<()> {
    writeln!(
        out,
        "{:<36} {:>6} {:>5} {:>10} {:>12} {:>11} {:>9} {:>16} {:>13} {:>8} {:>22}",
        "dataset",
        "init",
        "iters",
        "solve (s)",
        "per iter (s)",
        "marg. (s)",
        "peak (MB)",
        "chi2_final",
        "GTSAM ref (s)",
        "ratio",
        "incremental p99 / max"
    )?;
    for (name, d) in &r.datasets {
        let (gtsam, ratio) = match d.gtsam_lm_time_s {
            Some(t) => (format!("{t:.4}"), format!("{:.2}", d.solve_s / t)),
            None => ("-".to_string(), "-".to_string()),
        };
        writeln!(
            out,
            "{:<36} {:>6} {:>5} {:>10.4} {:>12.5} {:>11.5} {:>9} {:>16.9e} {:>13} {:>8} {:>10.2} / {:>6.2} ms",
            name,
            d.init,
            d.iterations,
            d.solve_s,
            d.per_iteration_s,
            d.marginal_s,
            d.peak_rss_mb.map_or("-".into(), |m| format!("{m:.0}")),
            d.chi2_final,
            gtsam,
            ratio,
            d.incremental_p99_ms,
            d.incremental_max_ms
        )?;
    }
    for s in &r.skipped {
        writeln!(out, "skipped: {s}")?;
    }
    if let Some(o) = &r.online {
        writeln!(
            out,
            "online sequence ({} keyframes, {} factors, decrease tolerance {:e}{}{}, {:.1} s total, largest update {:.1} ms):",
            o.keyframes,
            o.factors,
            o.decrease_tolerance,
            o.max_region_variables
                .map(|m| format!(", at most ~{m} variables an update"))
                .unwrap_or_default()
                + &o.max_update_work
                    .map(|m| format!(", at most ~{m} Jacobian entries of work an update"))
                    .unwrap_or_default(),
            o.lazy_relinearize_threshold
                .map(|t| format!(", lazy relinearisation past {t}"))
                .unwrap_or_default()
                + &o.ring_factors
                    .map(|n| format!(", rings through the newest {n} factors"))
                    .unwrap_or_default()
                + &o.ring_window
                    .map(|n| format!(", rings through the last {n} updates' factors"))
                    .unwrap_or_default()
                + if o.lazy_relinearize_threshold.is_some() && !o.landmark_summaries {
                    ", no landmark summaries"
                } else {
                    ""
                },
            o.total_s,
            o.max_ms
        )?;
        writeln!(
            out,
            "  {:>9} {:>12} {:>10} {:>10} {:>14}",
            "keyframes", "median (ms)", "p99 (ms)", "max (ms)", "chi2 gap (rel)"
        )?;
        for w in &o.windows {
            writeln!(
                out,
                "  {:>9} {:>12.2} {:>10.2} {:>10.2} {:>14.1e}",
                w.keyframes, w.median_ms, w.p99_ms, w.max_ms, w.chi2_gap_rel
            )?;
        }
        writeln!(
            out,
            "  chi2 above the batch optimum: {:.1e} relative at 1,000 keyframes, {:.1e} at {}",
            o.chi2_gap_rel_1000, o.chi2_gap_rel_end, o.keyframes
        )?;
        writeln!(
            out,
            "  {} updates deferred work; {} settle slices between updates, the longest {:.1} ms",
            o.deferred_updates, o.settle_slices, o.max_slice_ms
        )?;
        writeln!(
            out,
            "  after the first loop closure (keyframe 1,000): within 1e-4 of the batch optimum {}",
            o.recovery_updates
                .map(|n| format!(
                    "after {n} updates (and {} settle slices between them)",
                    o.recovery_slices
                ))
                .unwrap_or_else(|| "not within 100 updates".to_string())
        )?;
        writeln!(
            out,
            "  (relative gap {:.1e} after the closing update, {:.1e} after the last checked)",
            o.recovery_gap_rel_first, o.recovery_gap_rel_last
        )?;
        writeln!(
            out,
            "  then one settle (whole graph): {:.1} ms in {} iterations, ending {:.1e} relative above the batch optimum",
            o.settle_ms, o.settle_iterations, o.chi2_gap_rel_settled
        )?;
    }
    if let Some(m) = r.online.as_ref().and_then(|o| o.peak_rss_mb) {
        writeln!(out, "peak RSS after the online sequence (VmHWM): {m:.1} MB")?;
    }
    if let Some(m) = r.peak_rss_mb {
        writeln!(out, "peak RSS of the whole benchmark (VmHWM): {m:.1} MB")?;
    }
    Ok(())
}

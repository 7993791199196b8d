//! `sightline solve`: batch or incremental smoothing of a graph file.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, bail};

use sightline::estimation::smoother::{Engine, SmootherParams};
use sightline::estimation::solver::{Clock, Method};
use sightline::estimation::{Key, Values, Variable};
use sightline::io::pipeline::{InitMode, SolveOptions, SolveOutcome, solve_dataset};
use sightline::io::{Dataset, with_values, write_g2o, write_tum};
use sightline::stats::percentile;

use super::smoother_args::{Preset, SmootherArgs};

/// Batch method.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum MethodArg {
    /// Gauss-Newton.
    Gn,
    /// Levenberg-Marquardt (GTSAM's schedule).
    Lm,
}

/// Linear-algebra engine of the incremental smoother.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum EngineArg {
    /// Gauss-Newton on the disturbed region, grown until the outside gradient is negligible.
    Local,
    /// Relinearise and refactorise the whole graph every iteration.
    Refactor,
}

/// Initialisation of a batch solve.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum InitArg {
    /// `staged` when some pose has no vertex line (dead-reckoned initial values), else `file`.
    Auto,
    /// Start from the file's initial values (as GTSAM's reference runs do).
    File,
    /// Solve growing prefixes of the trajectory with warm starts, then the whole graph.
    Staged,
}

/// Arguments of `sightline solve`.
#[derive(clap::Args, Debug)]
#[command(after_long_help = "\
FILES: g2o (VERTEX_SE2, EDGE_SE2, VERTEX_SE3:QUAT, EDGE_SE3:QUAT, VERTEX_TRACKXYZ, \
EDGE_SE3_TRACKXYZ with PARAMS_SE3OFFSET, VERTEX_XY) and GTSAM's plain formats (VERTEX2, EDGE2, \
BR, ODOMETRY, LANDMARK), read with GTSAM's conventions.

CHI2 is the sum of squared whitened residuals over all factors, the prior included (twice \
GTSAM's graph.error()).

MARGINAL: the covariance of the variable in GTSAM's tangent order, body frame, right \
perturbation: Pose2 [x, y, theta]; Pose3 [rx, ry, rz, tx, ty, tz] (rotation first); points \
[x, y(, z)].

INITIALISATION: with --init auto (the default) a file whose poses are all given by vertex lines \
is solved from those values, like GTSAM. A file without vertex lines (victoria_park.txt: poses \
from composing odometry, landmarks from first sightings) is dead reckoning, from which batch \
LM stalls (GTSAM: chi2 2.1e5 after 100 iterations). It is initialised in stages instead: the \
trajectory is fed --stage-poses poses at a time, new poses predicted by odometry from the \
current estimate and new landmarks from their first sighting; whenever the factors added since \
the last solve disagree with that prediction (mean whitened chi2 per component above \
--stage-chi2, i.e. at a loop closure) the graph so far gets --stage-iterations LM iterations; \
then the whole graph is solved to convergence. On victoria_park.txt this reaches chi2 4678.439. \
--init file forces the raw start; --init staged forces staging.

INCREMENTAL: step i adds pose i with every factor whose largest pose index is i (the prior with \
the first pose), through Smoother::update; new variables are predicted from the current estimate.

EXAMPLES:
  sightline solve tests/data/M3500.g2o --prior-sigma 0.01 --marginal last
  sightline solve tests/data/victoria_park.txt --prior-sigma 0.01 --json
  sightline solve tests/data/w100.graph --prior-sigma 0.01 --incremental --json")]
pub struct SolveArgs {
    /// Graph file (g2o, or GTSAM's .graph/.txt formats).
    pub file: PathBuf,
    /// Batch method.
    #[arg(long, value_enum, default_value = "lm")]
    pub method: MethodArg,
    /// Feed the graph pose by pose through the incremental smoother (reports step times).
    #[arg(long)]
    pub incremental: bool,
    /// Engine of the incremental smoother (with --incremental).
    #[arg(long, value_enum, default_value = "local")]
    pub engine: EngineArg,
    /// Local engine: how each update trades latency for a bookkept remainder.
    #[command(flatten)]
    pub smoother: SmootherArgs,
    /// Gauge prior on the first pose at its initial value, this sigma on every tangent component.
    #[arg(long, value_name = "S")]
    pub prior_sigma: Option<f64>,
    /// Report the marginal covariance of this variable: x<N>, l<N>, <N> (a pose) or `last`.
    #[arg(long, value_name = "KEY")]
    pub marginal: Option<String>,
    /// Write the optimised graph as g2o.
    #[arg(long, value_name = "FILE.g2o")]
    pub out: Option<PathBuf>,
    /// Write the optimised trajectory in TUM format (t x y z qx qy qz qw, t = pose index).
    #[arg(long, value_name = "FILE")]
    pub tum: Option<PathBuf>,
    /// Print one JSON object instead of the human-readable summary.
    #[arg(long)]
    pub json: bool,
    /// Initialisation of a batch solve (see below).
    #[arg(long, value_enum, default_value = "auto")]
    pub init: InitArg,
    /// Poses per stage of the staged initialisation.
    #[arg(long, value_name = "N", default_value_t = 25)]
    pub stage_poses: usize,
    /// Solve a stage only when the factors added since the last solve have a mean whitened chi2
    /// per residual component above this at the predicted values (0: solve every stage).
    #[arg(long, value_name = "T", default_value_t = 16.0)]
    pub stage_chi2: f64,
    /// Iteration limit of each stage's solve.
    #[arg(long, value_name = "N", default_value_t = 2)]
    pub stage_iterations: usize,
    /// Iteration limit of each batch solve.
    #[arg(long, value_name = "N", default_value_t = 100)]
    pub max_iterations: usize,
}

/// Wall time for the library's injected clock.
pub struct WallClock(Instant);

impl WallClock {
    /// A clock reading seconds since now.
    pub fn new() -> Self {
        WallClock(Instant::now())
    }
}

impl Clock for WallClock {
    fn now_s(&self) -> f64 {
        self.0.elapsed().as_secs_f64()
    }
}

/// Runs `sightline solve`.
pub fn run(args: SolveArgs) -> anyhow::Result<ExitCode> {
    if let Some(s) = args.prior_sigma
        && !(s.is_finite() && s > 0.0)
    {
        bail!("--prior-sigma must be a finite number > 0, got {s}");
    }
    if !(args.stage_chi2.is_finite() && args.stage_chi2 >= 0.0) {
        bail!(
            "--stage-chi2 must be a finite number >= 0, got {}",
            args.stage_chi2
        );
    }
    if args.stage_poses == 0 {
        bail!("--stage-poses must be at least 1");
    }
    let smoother = SmootherParams {
        engine: match args.engine {
            EngineArg::Local => Engine::Local,
            EngineArg::Refactor => Engine::Refactor,
        },
        ..args.smoother.params(Preset::Default)?
    };
    let dataset = Dataset::load(&args.file)?;
    let marginal = match args.marginal.as_deref() {
        None => None,
        Some("last") => Some(
            dataset
                .last_pose()
                .context("--marginal last: the file has no pose")?,
        ),
        Some(text) => {
            let key: Key = text
                .parse()
                .map_err(|e: String| anyhow::anyhow!("--marginal: {e}"))?;
            if !dataset.values.contains(key) {
                bail!("--marginal {text}: the file has no variable {key}");
            }
            Some(key)
        }
    };
    let options = SolveOptions {
        method: match args.method {
            MethodArg::Gn => Method::GaussNewton,
            MethodArg::Lm => Method::LevenbergMarquardt,
        },
        prior_sigma: args.prior_sigma,
        incremental: args.incremental,
        init: match args.init {
            InitArg::Auto => InitMode::Auto,
            InitArg::File => InitMode::File,
            InitArg::Staged => InitMode::Staged,
        },
        stage_poses: args.stage_poses,
        stage_chi2: args.stage_chi2,
        stage_iterations: args.stage_iterations,
        marginal,
        max_iterations: args.max_iterations,
        smoother,
    };
    let clock = WallClock::new();
    let outcome = solve_dataset(&dataset, &options, &clock).with_context(|| {
        if args.prior_sigma.is_none() {
            "solve failed (a pose graph without a prior has a free gauge: try --prior-sigma 0.01)"
                .to_string()
        } else {
            "solve failed".to_string()
        }
    })?;

    if let Some(path) = &args.out {
        let graph = with_values(&dataset.file, &outcome.values)?;
        write_file(path, |w| write_g2o(w, &graph))?;
    }
    if let Some(path) = &args.tum {
        write_file(path, |w| write_tum(w, &outcome.values))?;
    }
    let summary = Summary::new(&args, &dataset, &options, &outcome);
    let stdout = std::io::stdout();
    let mut out = stdout.lock();
    if args.json {
        serde_json::to_writer_pretty(&mut out, &summary)?;
        writeln!(out)?;
    } else {
        summary.print(&mut out)?;
    }
    Ok(ExitCode::SUCCESS)
}

fn write_file(
    path: &PathBuf,
    f: impl FnOnce(&mut std::io::BufWriter<std::fs::File>) -> std::io::Result<()>,
) -> anyhow::Result<()> {
    let file =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut w = std::io::BufWriter::new(file);
    f(&mut w)
        .and_then(|_| w.flush())
        .with_context(|| format!("cannot write {}", path.display()))
}

/// The JSON object `--json` prints (and the data of the printout).
#[derive(serde::Serialize)]
struct Summary {
    file: String,
    method: &'static str,
    mode: &'static str,
    init: &'static str,
    poses: usize,
    landmarks: usize,
    factors: usize,
    iterations: usize,
    chi2_initial: f64,
    chi2_final: f64,
    time_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    stages: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    converged: Option<bool>,
    #[serde(skip_serializing_if = "Option::is_none")]
    marginal_key: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    marginal_tangent_order: Option<&'static str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    marginal: Option<Vec<Vec<f64>>>,
    #[serde(skip_serializing_if = "Option::is_none")]
    marginal_time_s: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    steps: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    step_ms_median: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    step_ms_p99: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    step_ms_max: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    settle_ms: Option<f64>,
    /// With --incremental: settle slices run between updates (after updates that deferred
    /// work past their budget), and the longest, ms.
    #[serde(skip_serializing_if = "Option::is_none")]
    settle_slices: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    slice_ms_max: Option<f64>,
    /// With --incremental: the smoother settings the run used, so a figure can be reproduced.
    #[serde(skip_serializing_if = "Option::is_none")]
    smoother: Option<SmootherSummary>,
}

#[derive(serde::Serialize)]
struct SmootherSummary {
    engine: &'static str,
    decrease_tolerance: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    routine_decrease_tolerance: Option<f64>,
    relinearize_threshold: f64,
    lazy_relinearization: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    ring_factors: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    ring_window: Option<usize>,
    landmark_summaries: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    max_region_variables: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    max_update_work: Option<usize>,
}

fn tangent_order(values: &Values, key: Key) -> &'static str {
    match values.variable(key) {
        Some(Variable::Pose2(_)) => "[x, y, theta]",
        Some(Variable::Pose3(_)) => "[rx, ry, rz, tx, ty, tz]",
        Some(Variable::UavPose(_)) => "[dx, dy, dz, dyaw]",
        Some(Variable::Point2(_)) => "[x, y]",
        Some(Variable::Point3(_)) | None => "[x, y, z]",
    }
}

impl Summary {
    fn new(args: &SolveArgs, ds: &Dataset, options: &SolveOptions, o: &SolveOutcome) -> Self {
        let step_ms: Vec<f64> = o.step_s.iter().map(|s| s * 1e3).collect();
        let incremental = options.incremental;
        Summary {
            file: args.file.display().to_string(),
            method: match options.method {
                Method::GaussNewton => "gn",
                Method::LevenbergMarquardt => "lm",
            },
            mode: if incremental { "incremental" } else { "batch" },
            init: match o.init {
                InitMode::Staged => "staged",
                _ => "file",
            },
            poses: ds.poses.len(),
            landmarks: ds.landmarks.len(),
            factors: o.factors,
            iterations: o.iterations,
            chi2_initial: o.chi2_initial,
            chi2_final: o.chi2_final,
            time_s: o.time_s,
            stages: (o.init == InitMode::Staged).then_some(o.stages),
            converged: o.report.as_ref().map(|r| r.converged),
            marginal_key: o.marginal.as_ref().map(|(k, _)| k.to_string()),
            marginal_tangent_order: o
                .marginal
                .as_ref()
                .map(|(k, _)| tangent_order(&o.values, *k)),
            marginal: o.marginal.as_ref().map(|(_, m)| {
                (0..m.nrows())
                    .map(|r| (0..m.ncols()).map(|c| m[(r, c)]).collect())
                    .collect()
            }),
            marginal_time_s: o.marginal.as_ref().map(|_| o.marginal_time_s),
            steps: incremental.then_some(step_ms.len()),
            step_ms_median: incremental.then(|| percentile(&step_ms, 0.5)),
            step_ms_p99: incremental.then(|| percentile(&step_ms, 0.99)),
            step_ms_max: incremental.then(|| step_ms.iter().copied().fold(0.0, f64::max)),
            settle_ms: incremental.then_some(o.settle_s * 1e3),
            settle_slices: incremental.then_some(o.slice_s.len()),
            slice_ms_max: incremental.then(|| o.slice_s.iter().fold(0.0f64, |m, s| m.max(s * 1e3))),
            smoother: incremental.then(|| {
                let p = &options.smoother;
                SmootherSummary {
                    engine: match p.engine {
                        Engine::Local => "local",
                        Engine::Refactor => "refactor",
                    },
                    decrease_tolerance: p.decrease_tolerance,
                    routine_decrease_tolerance: p.routine_decrease_tolerance,
                    relinearize_threshold: p.relinearize_threshold,
                    lazy_relinearization: p.lazy_relinearization,
                    ring_factors: p.ring_factors,
                    ring_window: p.ring_window,
                    landmark_summaries: p.landmark_summaries_active(),
                    max_region_variables: p.max_region_variables,
                    max_update_work: p.max_update_work,
                }
            }),
        }
    }

    fn print(&self, out: &mut impl Write) -> std::io::Result<()> {
        writeln!(out, "{}", self.file)?;
        writeln!(
            out,
            "  {} poses, {} landmarks, {} factors",
            self.poses, self.landmarks, self.factors
        )?;
        let how = if self.mode == "incremental" {
            "incremental (Smoother::update, pose by pose)".to_string()
        } else if self.init == "staged" {
            format!(
                "{} batch, staged initialisation ({} stages)",
                self.method,
                self.stages.unwrap_or(0)
            )
        } else {
            format!("{} batch from the file's initial values", self.method)
        };
        writeln!(out, "  {how}")?;
        writeln!(out, "  chi2 initial {:.10e}", self.chi2_initial)?;
        writeln!(out, "  chi2 final   {:.10e}", self.chi2_final)?;
        let converged = match self.converged {
            Some(true) => ", converged",
            Some(false) => ", NOT converged",
            None => "",
        };
        writeln!(
            out,
            "  {} iterations in {:.4} s{converged}",
            self.iterations, self.time_s
        )?;
        if let (Some(med), Some(p99), Some(max)) =
            (self.step_ms_median, self.step_ms_p99, self.step_ms_max)
        {
            writeln!(
                out,
                "  update time: median {med:.3} ms, p99 {p99:.3} ms, max {max:.3} ms"
            )?;
        }
        if let (Some(n), Some(max)) = (self.settle_slices, self.slice_ms_max)
            && n > 0
        {
            writeln!(
                out,
                "  settle slices between updates (when due): {n}, the longest {max:.3} ms"
            )?;
        }
        if let Some(settle) = self.settle_ms {
            writeln!(out, "  closing settle (whole graph): {settle:.3} ms")?;
        }
        if let (Some(key), Some(m), Some(order)) = (
            &self.marginal_key,
            &self.marginal,
            self.marginal_tangent_order,
        ) {
            writeln!(
                out,
                "  marginal covariance of {key}, tangent order {order}:"
            )?;
            for row in m {
                let cells: Vec<String> = row.iter().map(|v| format!("{v:>14.6e}")).collect();
                writeln!(out, "    {}", cells.join(" "))?;
            }
        }
        Ok(())
    }
}

//! `sightline evaluate`: the Monte Carlo evaluation over seeded worlds, its shards and their merge.

use std::io::{BufWriter, IsTerminal as _, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context as _, bail};
use indicatif::{ProgressBar, ProgressStyle};
use sightline::evaluate::{
    self, Header, ReadReport, Report, Settings, ShardInfo, Tally, WorldSettings, figures,
};
use sightline::perception::IdentificationMode;
use sightline::scenario::experiment::{default_planner_params, planner_params_from_toml};

/// Arguments.
#[derive(clap::Args, Debug)]
#[command(args_conflicts_with_subcommands = true)]
pub struct EvaluateArgs {
    #[command(subcommand)]
    pub merge: Option<MergeCommand>,
    /// Number of worlds.
    #[arg(long, default_value_t = 100)]
    pub worlds: u64,
    /// Seed of the run (world i has seed `world_seed(seed, i)`).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Landmarks per world, `A..B` (inclusive).
    #[arg(long, default_value = "1..5", value_parser = parse_range)]
    pub landmarks: (usize, usize),
    /// Candidates generated per world.
    #[arg(long, default_value_t = 12)]
    pub candidates: usize,
    /// Planners to compare.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "ideal,viewpoint,viewpoint-soft"
    )]
    pub planners: Vec<IdentificationMode>,
    /// Planner parameters (TOML, as `config/planner.toml`; default: that file).
    #[arg(long, value_name = "FILE")]
    pub planner_config: Option<PathBuf>,
    /// Run only shard `I` of `N` (0-based): worlds `I·W/N .. (I+1)·W/N`.
    #[arg(long, value_name = "I/N", value_parser = parse_shard)]
    pub shard: Option<(u64, u64)>,
    /// Re-run one world alone by its seed (from a report's `per_world[].world_seed`).
    #[arg(long, value_name = "S")]
    pub world_seed: Option<u64>,
    /// Write the JSON report here (streamed, world by world).
    #[arg(long, value_name = "FILE.json")]
    pub out: Option<PathBuf>,
    /// Write the figures (SVG) into this directory.
    #[arg(long, value_name = "DIR")]
    pub figures: Option<PathBuf>,
}

/// `sightline evaluate merge`
#[derive(clap::Subcommand, Debug)]
pub enum MergeCommand {
    /// Merge shard reports into the report of the whole run.
    Merge(MergeArgs),
}

/// Arguments of `merge`.
#[derive(clap::Args, Debug)]
pub struct MergeArgs {
    /// Shard reports, in any order.
    #[arg(required = true)]
    pub shards: Vec<PathBuf>,
    /// Where to write the merged report.
    #[arg(long, value_name = "FILE.json")]
    pub out: PathBuf,
    /// Write the figures (SVG) into this directory.
    #[arg(long, value_name = "DIR")]
    pub figures: Option<PathBuf>,
}

fn parse_range(s: &str) -> Result<(usize, usize), String> {
    let (a, b) = s.split_once("..").unwrap_or((s, s));
    let a: usize = a.trim().parse().map_err(|e| format!("{s:?}: {e}"))?;
    let b: usize = b
        .trim()
        .trim_start_matches('=')
        .parse()
        .map_err(|e| format!("{s:?}: {e}"))?;
    if a == 0 || b < a {
        return Err(format!("{s:?}: expected A..B with 1 <= A <= B"));
    }
    Ok((a, b))
}

fn parse_shard(s: &str) -> Result<(u64, u64), String> {
    let (i, n) = s
        .split_once('/')
        .ok_or_else(|| format!("{s:?}: expected I/N"))?;
    let i: u64 = i.trim().parse().map_err(|e| format!("{s:?}: {e}"))?;
    let n: u64 = n.trim().parse().map_err(|e| format!("{s:?}: {e}"))?;
    if n == 0 || i >= n {
        return Err(format!("{s:?}: I must be in 0..N (0-based)"));
    }
    Ok((i, n))
}

fn settings(args: &EvaluateArgs) -> anyhow::Result<Settings> {
    let planner = match &args.planner_config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            planner_params_from_toml(&text).with_context(|| format!("loading {}", p.display()))?
        }
        None => default_planner_params(),
    };
    if args.candidates == 0 {
        bail!("--candidates 0: need at least one");
    }
    let mut planners = args.planners.clone();
    planners.dedup();
    Ok(Settings {
        world: WorldSettings {
            landmarks_min: args.landmarks.0,
            landmarks_max: args.landmarks.1,
            ..WorldSettings::default()
        },
        candidates: args.candidates,
        planners,
        planner,
    })
}

fn progress(n: u64) -> ProgressBar {
    if !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(n);
    bar.set_style(
        ProgressStyle::with_template(
            "{bar:40} {pos}/{len} worlds  {per_sec}  {elapsed_precise} elapsed, {eta} left",
        )
        .expect("a valid template"),
    );
    bar
}

fn writer(out: Option<&Path>) -> anyhow::Result<Box<dyn Write>> {
    Ok(match out {
        Some(p) => Box::new(BufWriter::new(
            std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?,
        )),
        None => Box::new(std::io::sink()),
    })
}

fn write_figures(
    dir: &Path,
    tally: &Tally,
    settings: &Settings,
    quiet: bool,
) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut out = vec![
        (
            "regret-cdf.svg".to_string(),
            figures::regret_cdf(tally).render(),
        ),
        (
            "predicted-vs-realised.svg".to_string(),
            figures::predicted_vs_realised(tally).render(),
        ),
    ];
    if let Some((_, index, seed)) = tally.worst_world("ideal") {
        // Worlds are not held: the one to draw is built again from its seed.
        let record = evaluate::evaluate_world(index, seed, settings)?;
        let prepared = evaluate::prepare(seed, settings)?;
        out.push((
            "ideal-worst-world.svg".to_string(),
            figures::world_map(&prepared, &record, "ideal").render(),
        ));
    }
    for (name, svg) in out {
        let p = dir.join(name);
        std::fs::write(&p, svg).with_context(|| format!("writing {}", p.display()))?;
        if !quiet {
            eprintln!("wrote {}", p.display());
        }
    }
    Ok(())
}

fn one_world(args: &EvaluateArgs, settings: &Settings, seed: u64) -> anyhow::Result<ExitCode> {
    let r = evaluate::evaluate_world(0, seed, settings)?;
    println!(
        "world seed {seed}: {:?} layout, {} landmarks ({} mapped), best {}, {}",
        r.layout,
        r.landmarks,
        r.mapped,
        r.candidates.get(r.best).map_or("-", |c| c.name.as_str()),
        if r.decisive {
            "decisive"
        } else {
            "not decisive"
        }
    );
    let names: Vec<&String> = r.choices.keys().collect();
    print!(
        "{:<18}{:<9}{:>8}{:>10}{:>9}",
        "candidate", "family", "length", "realised", "closures"
    );
    for n in &names {
        print!("{:>16}", format!("{n}"));
    }
    println!();
    for (i, c) in r.candidates.iter().enumerate() {
        print!(
            "{:<18}{:<9}{:>6.0} m{:>8.3} m{:>9}",
            c.name,
            c.family,
            c.length_m,
            c.realised,
            c.closures.len()
        );
        for n in &names {
            let p = &c.predicted[*n];
            let mark = if r.choices[*n] == i { "*" } else { " " };
            print!("{:>15.3}{mark}", p.sqrt_trace);
        }
        println!();
    }
    println!("(* = the planner's choice; costs are sqrt(tr Σ_pos) at the goal in metres)");
    if let Some(p) = &args.out {
        std::fs::write(p, serde_json::to_string_pretty(&r)? + "\n")
            .with_context(|| format!("writing {}", p.display()))?;
    }
    if let Some(dir) = &args.figures {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let prepared = evaluate::prepare(seed, settings)?;
        for planner in r.choices.keys() {
            let p = dir.join(format!("world-{seed}-{planner}.svg"));
            std::fs::write(&p, figures::world_map(&prepared, &r, planner).render())
                .with_context(|| format!("writing {}", p.display()))?;
            eprintln!("wrote {}", p.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn tau(settings: &Settings) -> f64 {
    settings.planner.reid.soft_width_deg
}

fn merge(args: MergeArgs) -> anyhow::Result<ExitCode> {
    let read = |p: &Path| -> anyhow::Result<ReadReport> {
        let text =
            std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
        ReadReport::parse(&text).with_context(|| format!("loading {}", p.display()))
    };
    // Headers first (each file read and dropped), then the worlds shard by shard, so that only
    // one shard is in memory at a time.
    let mut headers = Vec::new();
    let mut wall_s = 0.0;
    for p in &args.shards {
        let r = read(p)?;
        wall_s += r.wall_s;
        headers.push(r.header);
    }
    let (header, order) = evaluate::plan_merge(&headers)?;
    let mut report = Report::begin(writer(Some(&args.out))?, &header)?;
    for i in order {
        for w in read(&args.shards[i])?.per_world {
            report.world(&w)?;
        }
    }
    let (summary, tally) = report.finish(tau(&header.settings), wall_s)?;
    print!("{}", summary.table(header.seed, wall_s));
    println!("(wall time: the sum of the shards' wall times)");
    if let Some(dir) = &args.figures {
        write_figures(dir, &tally, &header.settings, false)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// Runs the subcommand.
pub fn run(args: EvaluateArgs) -> anyhow::Result<ExitCode> {
    if let Some(MergeCommand::Merge(m)) = args.merge {
        return merge(m);
    }
    let settings = settings(&args)?;
    if let Some(seed) = args.world_seed {
        return one_world(&args, &settings, seed);
    }
    let shard = match args.shard {
        Some((i, n)) => Some(ShardInfo::new(i, n, args.worlds)?),
        None => None,
    };
    let range = shard.map_or(0..args.worlds, |s| s.first_world..s.end_world);
    let header = Header {
        worlds: range.end - range.start,
        seed: args.seed,
        settings: settings.clone(),
        shard,
    };
    let start = Instant::now();
    let bar = progress(header.worlds);
    let mut report = Report::begin(writer(args.out.as_deref())?, &header)?;
    evaluate::run_range(&settings, args.seed, range, &|| bar.inc(1), |w| {
        report.world(&w)
    })?;
    bar.finish_and_clear();
    let wall_s = start.elapsed().as_secs_f64();
    let (summary, tally) = report.finish(tau(&settings), wall_s)?;
    print!("{}", summary.table(args.seed, wall_s));
    if let Some(dir) = &args.figures {
        write_figures(dir, &tally, &settings, false)?;
    }
    Ok(ExitCode::SUCCESS)
}

//! `sightline scenario`: the thesis experiment (docs/design.md §5) — table, JSON and figures.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use sightline::scenario::{self, Options, ScenarioConfig, figures};

/// Arguments.
#[derive(clap::Args, Debug)]
pub struct ScenarioArgs {
    /// `one-landmark`, `multi-landmark`, or the path of a scenario file (TOML).
    pub scenario: String,
    /// Print the JSON report instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Write the figures (SVG) into this directory (created if missing).
    #[arg(long, value_name = "DIR")]
    pub figures: Option<PathBuf>,
    /// Turn off the planner's new-instance modelling, as in the thesis.
    #[arg(long)]
    pub thesis_faithful: bool,
    /// Seed of the measurement noise (default: the scenario file's).
    #[arg(long, value_name = "N")]
    pub seed: Option<u64>,
    /// Write the map at the planning point (landmark estimates and the positions they were seen
    /// from), the input of `sightline candidates generate --map`.
    #[arg(long, value_name = "FILE")]
    pub map_out: Option<PathBuf>,
}

fn load(name: &str) -> anyhow::Result<ScenarioConfig> {
    if let Some(cfg) = ScenarioConfig::builtin(name) {
        return Ok(cfg);
    }
    let text = std::fs::read_to_string(name).with_context(|| {
        format!("{name:?} is neither a built-in scenario (one-landmark, multi-landmark) nor a readable file")
    })?;
    ScenarioConfig::from_toml(&text).with_context(|| format!("loading {name}"))
}

/// Runs the subcommand.
pub fn run(args: ScenarioArgs) -> anyhow::Result<ExitCode> {
    let cfg = load(&args.scenario)?;
    let mut opts = Options::defaults_for(&cfg);
    opts.thesis_faithful = args.thesis_faithful;
    if let Some(seed) = args.seed {
        opts.seed = seed;
    }
    let report = scenario::run(&cfg, &opts)?;
    if let Some(path) = &args.map_out {
        let map = scenario::experiment::scenario_planning_map(&cfg, opts.seed)?;
        std::fs::write(path, serde_json::to_string_pretty(&map)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
        if !args.json {
            eprintln!("wrote {}", path.display());
        }
    }
    if let Some(dir) = &args.figures {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for (file, svg) in figures::render_all(&report) {
            let path = dir.join(file);
            std::fs::write(&path, svg).with_context(|| format!("writing {}", path.display()))?;
            if !args.json {
                eprintln!("wrote {}", path.display());
            }
        }
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report.to_json())?);
    } else {
        print!("{}", report.table());
    }
    Ok(ExitCode::SUCCESS)
}

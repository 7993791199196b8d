//! The `sightline` command line: parse, validate, call one library function per subcommand.

mod cli;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Viewpoint-aware belief space planning for GPS-denied drones.
#[derive(Parser, Debug)]
#[command(name = "sightline", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Batch or incremental smoothing of a graph file (g2o or GTSAM formats).
    Solve(cli::solve::SolveArgs),
    /// Benchmarks: the smoother and the planner.
    #[command(subcommand)]
    Bench(cli::BenchCommand),
    /// The thesis experiment: SLAM, then BSP with ideal and viewpoint-aware identification.
    Scenario(cli::scenario::ScenarioArgs),
    /// The built-in SITL: a simulated copter and world that speak MAVLink 2 like ArduPilot.
    Sitl(cli::sitl::SitlArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Solve(args) => cli::solve::run(args),
        Command::Bench(cli::BenchCommand::Smoother(args)) => cli::bench_smoother::run(args),
        Command::Bench(cli::BenchCommand::Planner(args)) => cli::bench_planner::run(args),
        Command::Scenario(args) => cli::scenario::run(args),
        Command::Sitl(args) => cli::sitl::run(args),
    };
    match result {
        Ok(code) => code,
        Err(err) => {
            eprintln!("sightline: error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

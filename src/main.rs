//! The `sightline` command line: parse, validate, call one library function per subcommand.

mod cli;

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use stats_alloc::{INSTRUMENTED_SYSTEM, StatsAlloc};

/// The system allocator, counting the bytes it hands out and gets back (two atomic additions
/// per call), so that `soak` can tell live heap from resident memory the allocator keeps.
#[global_allocator]
static GLOBAL: &StatsAlloc<std::alloc::System> = &INSTRUMENTED_SYSTEM;

/// Viewpoint-aware belief space planning for GPS-denied drones.
#[derive(Parser, Debug)]
#[command(name = "sightline", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// The built-in demo: the SITL and the daemon in one process fly survey, plan and goal.
    Demo(cli::daemon::DemoArgs),
    /// The companion-computer daemon on a MAVLink link (docs/design.md §7).
    Run(cli::daemon::RunArgs),
    /// A recorded flight (.tlog) through the daemon's pipeline again.
    Replay(cli::daemon::ReplayArgs),
    /// A long flight under a bad link: survey, plan and goal cycles for hours of simulated time.
    Soak(cli::soak::SoakArgs),
    /// Batch or incremental smoothing of a graph file (g2o or GTSAM formats).
    Solve(cli::solve::SolveArgs),
    /// Benchmarks: the smoother and the planner.
    #[command(subcommand)]
    Bench(cli::BenchCommand),
    /// The thesis experiment: SLAM, then BSP with ideal and viewpoint-aware identification.
    Scenario(cli::scenario::ScenarioArgs),
    /// The built-in SITL: a simulated copter and world that speak MAVLink 2 like ArduPilot.
    Sitl(cli::sitl::SitlArgs),
    /// Offline candidate generation: a library of trajectories in named families.
    #[command(subcommand)]
    Candidates(cli::candidates::CandidatesCommand),
    /// Monte Carlo evaluation of the planners over seeded random worlds (sharded, mergeable).
    Evaluate(cli::evaluate::EvaluateArgs),
    /// P(re-identified | viewpoint change) of the rendered camera and SIFT + RANSAC, and the
    /// planner's r_IMP fitted to it (a build with `--features vision`).
    Calibrate(cli::calibrate::CalibrateArgs),
}

fn main() -> ExitCode {
    // glibc's fastbins keep every small block freed (a whole-graph settle of the smoother frees
    // hundreds of thousands of Jacobians at 20,000 keyframes) until the next large allocation,
    // which then consolidates them all at once: 30–115 ms landing on the smoother update after
    // each settle slice (issue 14). Without fastbins frees coalesce as they happen; tcache
    // still serves small allocations. Before any thread starts.
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets a parameter of glibc's allocator; no allocation is in flight.
    unsafe {
        libc::mallopt(libc::M_MXFAST, 0);
    }
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(args) => cli::daemon::demo(args),
        Command::Run(args) => cli::daemon::run(args),
        Command::Replay(args) => cli::daemon::replay(args),
        Command::Soak(args) => cli::soak::run(args),
        Command::Solve(args) => cli::solve::run(args),
        Command::Bench(cli::BenchCommand::Smoother(args)) => cli::bench_smoother::run(args),
        Command::Bench(cli::BenchCommand::Planner(args)) => cli::bench_planner::run(args),
        Command::Bench(cli::BenchCommand::Daemon(args)) => cli::bench_daemon::run(args),
        Command::Scenario(args) => cli::scenario::run(args),
        Command::Sitl(args) => cli::sitl::run(args),
        Command::Candidates(cmd) => cli::candidates::run(cmd),
        Command::Evaluate(args) => cli::evaluate::run(args),
        Command::Calibrate(args) => cli::calibrate::run(args),
    };
    match result {
        Ok(code) => code,
        Err(err) => {
            eprintln!("sightline: error: {}", error_chain(&err));
            ExitCode::FAILURE
        }
    }
}

/// The error and its causes joined by ": ", skipping a cause whose text the message so far
/// already ends with (our error types print their source, and anyhow's `{:#}` would repeat it).
fn error_chain(err: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in err.chain() {
        let part = cause.to_string();
        if text.ends_with(&part) {
            continue;
        }
        if !text.is_empty() {
            text.push_str(": ");
        }
        text.push_str(&part);
    }
    text
}

#[cfg(test)]
mod tests {
    use super::error_chain;

    #[test]
    fn error_chain_names_each_cause_once() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let err = anyhow::Error::new(sightline::io::IoError::Read {
            path: "a.g2o".into(),
            source: io,
        })
        .context("loading the graph");
        assert_eq!(
            error_chain(&err),
            "loading the graph: a.g2o: cannot read: no such file"
        );
    }
}

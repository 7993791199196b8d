//! `sightline bench planner`: arguments and wiring. (Being built; see the issue tracker.)

use std::process::ExitCode;

/// Arguments.
#[derive(clap::Args, Debug)]
pub struct BenchPlannerArgs {}

/// Runs the subcommand.
pub fn run(_args: BenchPlannerArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("this subcommand is not built yet")
}

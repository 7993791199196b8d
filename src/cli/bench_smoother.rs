//! `sightline bench smoother`: arguments and wiring. (Being built; see the issue tracker.)

use std::process::ExitCode;

/// Arguments.
#[derive(clap::Args, Debug)]
pub struct BenchSmootherArgs {}

/// Runs the subcommand.
pub fn run(_args: BenchSmootherArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("this subcommand is not built yet")
}

//! `sightline solve`: arguments and wiring. (Being built; see the issue tracker.)

use std::process::ExitCode;

/// Arguments.
#[derive(clap::Args, Debug)]
pub struct SolveArgs {}

/// Runs the subcommand.
pub fn run(_args: SolveArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("this subcommand is not built yet")
}

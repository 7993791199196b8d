//! `sightline sitl`: arguments and wiring. (Being built; see the issue tracker.)

use std::process::ExitCode;

/// Arguments.
#[derive(clap::Args, Debug)]
pub struct SitlArgs {}

/// Runs the subcommand.
pub fn run(_args: SitlArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("this subcommand is not built yet")
}

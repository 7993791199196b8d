//! One module per subcommand: clap arguments, validation, and the call into the library.

pub mod bench_daemon;
pub mod bench_planner;
pub mod bench_smoother;
pub mod calibrate;
pub mod candidates;
pub mod daemon;
pub mod evaluate;
pub mod procfs;
pub mod scenario;
pub mod sitl;
pub mod smoother_args;
pub mod soak;
pub mod solve;

use clap::Subcommand;

/// `sightline bench ...`
#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// Batch solves on the standard datasets and a 5,000-keyframe online landmark sequence.
    Smoother(bench_smoother::BenchSmootherArgs),
    /// 1,000 candidates × 30 steps on a seeded map; fast path against naive re-factorisation.
    Planner(bench_planner::BenchPlannerArgs),
    /// Demo flights on both worlds: odometry → estimate latency, planning, CPU, memory.
    Daemon(bench_daemon::BenchDaemonArgs),
}

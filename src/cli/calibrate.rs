//! `sightline calibrate`: P(re-identified | viewpoint change) of the renderer and the OpenCV
//! matcher, and the planner's r_IMP and soft width fitted to it (docs/design.md §10).

use std::path::PathBuf;
use std::process::ExitCode;

use clap::Args;

/// `sightline calibrate`.
#[derive(Args, Debug)]
pub struct CalibrateArgs {
    /// Folder for calibration.csv (binned rates), samples.csv (every query), calibration.svg
    /// and the fitted calibration.toml.
    #[arg(long, default_value = "calibration")]
    out: PathBuf,
    /// The small grid (Δazimuth by 10°, Δelevation 0 and 30°, range ratio 1, two seeds, both reference views) instead
    /// of the full one.
    #[arg(long)]
    small: bool,
    /// Seeds (landmarks and sensor noise), comma-separated (default: the grid's).
    #[arg(long, value_delimiter = ',')]
    seeds: Vec<u64>,
    /// Matcher parameters (a TOML table like a world's `[matcher]`); default: the matcher's.
    #[arg(long)]
    matcher: Option<PathBuf>,
}

#[cfg(not(feature = "vision"))]
/// Runs the subcommand: without the matcher there is nothing to calibrate.
pub fn run(_args: CalibrateArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!(
        "calibrate needs the OpenCV matcher: install libopencv-dev clang libclang-dev, then build with `cargo build --release --features vision`"
    )
}

#[cfg(feature = "vision")]
/// Runs the subcommand.
pub fn run(args: CalibrateArgs) -> anyhow::Result<ExitCode> {
    use anyhow::Context;
    use sightline::sitl::calibrate::{self, CalibrationGrid};
    use sightline::sitl::world::CameraParams;

    let mut grid = if args.small {
        CalibrationGrid::small()
    } else {
        CalibrationGrid::full()
    };
    if !args.seeds.is_empty() {
        grid.seeds = args.seeds.clone();
    }
    let params: calibrate::MatcherParams = match &args.matcher {
        None => Default::default(),
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("--matcher {}", p.display()))?;
            toml::from_str(&text).with_context(|| format!("--matcher {}", p.display()))?
        }
    };
    let camera = CameraParams::default();
    let intrinsics = sightline::sitl::appearance::ImageParams::for_camera(&camera).intrinsics;
    let bar = indicatif::ProgressBar::new(grid.queries() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "calibrate {bar:40} {pos}/{len} queries, {eta} left",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let t0 = std::time::Instant::now();
    let c = calibrate::run(&grid, &intrinsics, &params, &mut |done, _| {
        bar.set_position(done as u64)
    })?;
    bar.finish_and_clear();
    let wall_s = t0.elapsed().as_secs_f64();
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let write = |name: &str, text: String| -> anyhow::Result<()> {
        let p = args.out.join(name);
        std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))
    };
    let mut samples = String::from(
        "seed,reference_azimuth_deg,d_azimuth_deg,d_elevation_deg,range_ratio,angle_deg,inliers,outcome\n",
    );
    for s in &c.samples {
        samples.push_str(&format!(
            "{},{},{},{},{},{:.3},{},{}\n",
            s.seed,
            s.reference_azimuth_deg,
            s.d_azimuth_deg,
            s.d_elevation_deg,
            s.range_ratio,
            s.angle_deg,
            s.inliers,
            serde_json::to_value(s.outcome)?.as_str().unwrap_or("?")
        ));
    }
    let command = if args.small {
        "sightline calibrate --small".to_string()
    } else {
        "sightline calibrate".to_string()
    };
    write("samples.csv", samples)?;
    write("calibration.csv", calibrate::bins_csv(&c))?;
    write("calibration.svg", calibrate::figure(&c))?;
    write(
        "calibration.toml",
        calibrate::calibration_toml(&c, &command),
    )?;
    println!(
        "sightline calibrate: {} queries in {:.1} s ({:.1} ms each)",
        c.samples.len(),
        wall_s,
        1e3 * wall_s / c.samples.len().max(1) as f64
    );
    println!();
    println!(
        "{:>11} {:>9} {:>5} {:>14} {:>11}",
        "range ratio", "angle", "n", "P(re-identified)", "P(wrong)"
    );
    for b in &c.bins {
        println!(
            "{:>11} {:>7.0} ° {:>5} {:>16.2} {:>11.2}",
            b.range_ratio, b.angle_deg, b.n, b.p_reidentified, b.p_wrong
        );
    }
    println!();
    println!(
        "fit at range ratio 1: r_IMP {:.1}°, soft width {:.1}° ({} queries); over every range: {:.1}° / {:.1}°",
        c.fit.r_imp_deg,
        c.fit.soft_width_deg,
        c.fit.samples,
        c.fit_all_ranges.r_imp_deg,
        c.fit_all_ranges.soft_width_deg
    );
    println!(
        "wrong-match rate {:.2} % of visible queries",
        100.0 * c.wrong_match_rate
    );
    println!(
        "wrote {}/calibration.{{csv,svg,toml}} and samples.csv",
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

//! The online smoother's options, shared by `solve --incremental` and `bench smoother`.

use anyhow::ensure;
use sightline::estimation::smoother::SmootherParams;

/// A named set of smoother settings that the other flags then adjust.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Preset {
    /// `SmootherParams::default()`: updates within a work budget of 150,000 Jacobian entries
    /// (what does not fit, and periodically the whole graph, goes to settle slices between
    /// updates), at 1e-6 of chi2 where a landmark is
    /// re-observed with a surprising error and 1e-3 otherwise, lazy relinearisation past 0.1,
    /// landmark summaries, rings through a much-observed landmark's newest 20 factors of the
    /// last 20 updates; a settle removes the remainder.
    Default,
    /// Exact updates: the estimate is the batch optimum after every update.
    Exact,
    /// `SmootherParams::online_flight()`: the default with 1e-6 for every update, routine ones
    /// included (the online benchmark's settings before the default chose per update).
    Online,
}

impl Preset {
    /// The settings this preset names.
    pub fn params(self) -> SmootherParams {
        match self {
            Preset::Default => SmootherParams::default(),
            Preset::Exact => SmootherParams::exact(),
            Preset::Online => SmootherParams::online_flight(),
        }
    }
}

/// Flags that tune `Smoother::update`; each adjusts the preset's value.
#[derive(clap::Args, Clone, Debug)]
pub struct SmootherArgs {
    /// The settings the other flags adjust [default: default].
    #[arg(long, value_enum, value_name = "NAME")]
    pub preset: Option<Preset>,
    /// The solved region grows until the chi2 decrease still available outside it is at most
    /// this fraction of chi2 [default and online: 1e-6, exact: 1e-9]. Looser is faster per
    /// update, and leaves a bookkept remainder for a settle.
    #[arg(long, value_name = "F")]
    pub decrease_tolerance: Option<f64>,
    /// The tolerance of routine updates: those that re-observe no landmark, or whose new
    /// factors' chi2 is at most --surprise-chi2 per residual component [default: 1e-3; exact
    /// and online: --decrease-tolerance]. Without this flag a given --decrease-tolerance
    /// applies to those updates too.
    #[arg(long, value_name = "F")]
    pub routine_decrease_tolerance: Option<f64>,
    /// A landmark re-observation whose new factors' chi2 exceeds this per residual component
    /// is a surprise (a loop closed after drift), solved to --decrease-tolerance [default: 9].
    #[arg(long, value_name = "X")]
    pub surprise_chi2: Option<f64>,
    /// Bounded updates: re-solve at most about N variables per update (what is left waits for
    /// later updates or a settle).
    #[arg(long, value_name = "N")]
    pub max_region: Option<usize>,
    /// Bounded updates by work: at most about N Jacobian entries per update, summed over its
    /// Gauss-Newton iterations (each iteration costs the Jacobian entries of its region's
    /// factors: 27 for a landmark observation, 72 for a 3-D odometry factor); what does not
    /// fit is finished by settle slices between the next updates.
    #[arg(long, value_name = "N")]
    pub max_work: Option<usize>,
    /// Unbounded updates (no work budget).
    #[arg(long, conflicts_with = "max_work")]
    pub unbounded: bool,
    /// Lazy relinearisation, as iSAM2's (whose default is 0.1): a variable is relinearised only
    /// once it has moved this far (tangent ∞-norm) from its linearisation point, so updates end
    /// at the optimum of the linear models, and a settle at the batch optimum of their basin.
    /// Without it every update relinearises whatever moved.
    #[arg(long, value_name = "F")]
    pub relinearize_threshold: Option<f64>,
    /// A ring of neighbours follows at most N of each variable's newest factors (a landmark's
    /// latest observers; the rest are bookkept like any remainder).
    #[arg(long, value_name = "N")]
    pub ring_factors: Option<usize>,
    /// A ring of neighbours follows only factors the last N updates added (a landmark's
    /// observers from the current pass, not from earlier laps).
    #[arg(long, value_name = "N")]
    pub ring_window: Option<usize>,
    /// With lazy relinearisation: read every observation of a landmark in an update instead
    /// of its summary of those from outside the region (for comparison; same outcome).
    #[arg(long)]
    pub no_landmark_summaries: bool,
}

impl SmootherArgs {
    /// The preset (`--preset`, else `default`) with these flags applied; a bad value is an
    /// error naming its flag.
    pub fn params(&self, default: Preset) -> anyhow::Result<SmootherParams> {
        let base = self.preset.unwrap_or(default).params();
        for (flag, value) in [
            ("--decrease-tolerance", self.decrease_tolerance),
            ("--relinearize-threshold", self.relinearize_threshold),
            (
                "--routine-decrease-tolerance",
                self.routine_decrease_tolerance,
            ),
            ("--surprise-chi2", self.surprise_chi2),
        ] {
            if let Some(v) = value {
                ensure!(
                    v.is_finite() && v > 0.0,
                    "{flag} must be a finite number > 0, got {v}"
                );
            }
        }
        ensure!(
            self.max_region != Some(0),
            "--max-region must be at least 1"
        );
        ensure!(self.max_work != Some(0), "--max-work must be at least 1");
        ensure!(
            self.ring_factors != Some(0),
            "--ring-factors must be at least 1"
        );
        ensure!(
            self.ring_window != Some(0),
            "--ring-window must be at least 1"
        );
        Ok(SmootherParams {
            decrease_tolerance: self.decrease_tolerance.unwrap_or(base.decrease_tolerance),
            routine_decrease_tolerance: match (
                self.routine_decrease_tolerance,
                self.decrease_tolerance,
            ) {
                (Some(t), _) => Some(t),
                (None, Some(_)) => None,
                (None, None) => base.routine_decrease_tolerance,
            },
            surprise_chi2_per_dim: self.surprise_chi2.unwrap_or(base.surprise_chi2_per_dim),
            max_region_variables: self.max_region.or(base.max_region_variables),
            max_update_work: if self.unbounded {
                None
            } else {
                self.max_work.or(base.max_update_work)
            },
            relinearize_threshold: self
                .relinearize_threshold
                .unwrap_or(base.relinearize_threshold),
            lazy_relinearization: self.relinearize_threshold.is_some() || base.lazy_relinearization,
            ring_factors: self.ring_factors.or(base.ring_factors),
            ring_window: self.ring_window.or(base.ring_window),
            landmark_summaries: base.landmark_summaries && !self.no_landmark_summaries,
            ..base
        })
    }
}

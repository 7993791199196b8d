//! The JSON report, streamed: the header, then one world per line as it completes (in world
//! order), then the summary and the wall time. Shards carry their seed range and merge into
//! exactly the bytes the unsharded run writes (all but `wall_s`, which is the shards' sum).

use std::io::Write;

use super::EvaluateError;
use super::run::{Settings, WorldRecord};
use super::summary::{Summary, Tally};

/// Which part of the run a file holds: worlds `first_world..end_world` of `total_worlds`, shard
/// `index` of `count` (0-based, so a Slurm array `--array=0-(N-1)` passes its task id as is).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShardInfo {
    /// Shard number, 0-based.
    pub index: u64,
    /// Number of shards.
    pub count: u64,
    /// First world index.
    pub first_world: u64,
    /// One past the last world index.
    pub end_world: u64,
    /// Worlds in the whole run.
    pub total_worlds: u64,
}

impl ShardInfo {
    /// Shard `index` of `count` over `total` worlds: contiguous seed ranges of near-equal size.
    pub fn new(index: u64, count: u64, total: u64) -> Result<Self, EvaluateError> {
        if count == 0 || index >= count {
            return Err(EvaluateError::Invalid(format!(
                "--shard {index}/{count}: the shard number must be in 0..{count} (0-based)"
            )));
        }
        let at = |i: u64| ((u128::from(i) * u128::from(total)) / u128::from(count)) as u64;
        Ok(ShardInfo {
            index,
            count,
            first_world: at(index),
            end_world: at(index + 1),
            total_worlds: total,
        })
    }
}

/// The part of a report before the worlds.
#[derive(Clone, Debug, PartialEq)]
pub struct Header {
    /// Worlds in this file.
    pub worlds: u64,
    /// The run's seed.
    pub seed: u64,
    /// The run's settings.
    pub settings: Settings,
    /// Set in a shard's file.
    pub shard: Option<ShardInfo>,
}

fn json<T: serde::Serialize>(v: &T) -> Result<String, EvaluateError> {
    serde_json::to_string(v).map_err(|e| EvaluateError::Parse(e.to_string()))
}

/// A report being written.
pub struct Report<W: Write> {
    out: W,
    first: bool,
    tally: Tally,
}

impl<W: Write> Report<W> {
    /// Writes the header and opens the list of worlds.
    pub fn begin(mut out: W, header: &Header) -> Result<Self, EvaluateError> {
        write!(
            out,
            "{{\n\"worlds\": {},\n\"seed\": {},\n\"settings\": {},\n",
            header.worlds,
            header.seed,
            json(&header.settings)?
        )?;
        if let Some(s) = &header.shard {
            writeln!(out, "\"shard\": {},", json(s)?)?;
        }
        write!(out, "\"per_world\": [")?;
        Ok(Report {
            out,
            first: true,
            tally: Tally::default(),
        })
    }

    /// Appends one world (in world order).
    pub fn world(&mut self, w: &WorldRecord) -> Result<(), EvaluateError> {
        let sep = if self.first { "\n" } else { ",\n" };
        self.first = false;
        write!(self.out, "{sep}{}", json(w)?)?;
        self.tally.add(w);
        Ok(())
    }

    /// The totals so far.
    pub fn tally(&self) -> &Tally {
        &self.tally
    }

    /// Writes the summary and `wall_s` (the last line, so that comparisons can cut it) and
    /// returns the summary and the totals.
    pub fn finish(mut self, tau_deg: f64, wall_s: f64) -> Result<(Summary, Tally), EvaluateError> {
        let summary = self.tally.summary(tau_deg);
        write!(
            self.out,
            "\n],\n\"planners\": {},\n\"decisive_fraction\": {},\n\"wall_s\": {}\n}}\n",
            json(&summary.planners)?,
            json(&summary.decisive_fraction)?,
            json(&wall_s)?
        )?;
        self.out.flush()?;
        Ok((summary, self.tally))
    }
}

/// A report read back (a shard, for merging).
#[derive(Clone, Debug)]
pub struct ReadReport {
    /// Its header.
    pub header: Header,
    /// Its worlds, in order.
    pub per_world: Vec<WorldRecord>,
    /// Its wall time, seconds.
    pub wall_s: f64,
}

#[derive(serde::Deserialize)]
struct RawReport {
    worlds: u64,
    seed: u64,
    settings: Settings,
    #[serde(default)]
    shard: Option<ShardInfo>,
    per_world: Vec<WorldRecord>,
    wall_s: f64,
}

impl ReadReport {
    /// Parses a report written by [`Report`].
    pub fn parse(text: &str) -> Result<Self, EvaluateError> {
        let r: RawReport =
            serde_json::from_str(text).map_err(|e| EvaluateError::Parse(e.to_string()))?;
        Ok(ReadReport {
            header: Header {
                worlds: r.worlds,
                seed: r.seed,
                settings: r.settings,
                shard: r.shard,
            },
            per_world: r.per_world,
            wall_s: r.wall_s,
        })
    }
}

/// Checks that shard headers (in any order) come from one run and tile its worlds without gap or
/// overlap; returns the merged header and the order to read them in.
pub fn plan_merge(headers: &[Header]) -> Result<(Header, Vec<usize>), EvaluateError> {
    let bad = |m: String| Err(EvaluateError::Merge(m));
    let Some(first) = headers.first() else {
        return bad("no shard files given".into());
    };
    let mut order: Vec<usize> = (0..headers.len()).collect();
    let mut infos = Vec::with_capacity(headers.len());
    for (i, h) in headers.iter().enumerate() {
        let Some(s) = h.shard else {
            return bad(format!(
                "file {} is not a shard (it has no \"shard\" key)",
                i + 1
            ));
        };
        if h.seed != first.seed || h.settings != first.settings {
            return bad(format!(
                "file {} comes from another run (seed or settings differ from file 1)",
                i + 1
            ));
        }
        infos.push(s);
    }
    order.sort_by_key(|&i| infos[i].first_world);
    let total = infos[0].total_worlds;
    let mut next = 0;
    for &i in &order {
        let s = infos[i];
        if s.total_worlds != total {
            return bad(format!("file {} belongs to a run of another size", i + 1));
        }
        if s.first_world != next {
            return bad(format!(
                "worlds {next}..{} are {}",
                s.first_world.max(next),
                if s.first_world > next {
                    "missing"
                } else {
                    "in two files"
                }
            ));
        }
        next = s.end_world;
    }
    if next != total {
        return bad(format!("worlds {next}..{total} are missing"));
    }
    Ok((
        Header {
            worlds: total,
            seed: first.seed,
            settings: first.settings.clone(),
            shard: None,
        },
        order,
    ))
}

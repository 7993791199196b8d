//! One recorded demo flight through every driver of the daemon: `sightline replay`, the rig's
//! daemon side (what the demo and the soak fly), the fuzz harness's daemon path and the runtime
//! of `sightline run` — its own event handlers and its pipeline thread, fed the tlog's frames on
//! the tlog's clock (its socket and `tokio::select!` are not in the loop: a live thread answers
//! whenever it is done, so the test waits for each answer, as `Runtime::settle` does). Each
//! runs the same [`Daemon`](sightline::daemon::Daemon), and each must reach the live flight's
//! decisions: the chosen candidate with every predicted figure, the uploads' waypoints (and the
//! mission items on the wire), the decision STATUSTEXTs.

use std::path::{Path, PathBuf};

use sightline::daemon::Out;
use sightline::daemon::config::DaemonConfig;
use sightline::daemon::pipeline::{Decision, Output, Upload};
use sightline::daemon::replay;
use sightline::daemon::runtime::{RunOptions, Runtime, Stamp};
use sightline::daemon::tlog::{self, TlogRecord};
use sightline::estimation::smoother::SmootherParams;
use sightline::mav::dialect::{DialectMessage, MavMessage};
use sightline::mav::frame::{DecodeEvent, FrameDecoder};
use sightline::perception::IdentificationMode;
use sightline::rig::demo::{self, DaemonSide, DemoOptions};
use sightline::sitl::world::World;

#[allow(dead_code)]
#[path = "../fuzz/harness/mod.rs"]
mod harness;

const MODE: IdentificationMode = IdentificationMode::Viewpoint;

/// What one driver did with the flight.
#[derive(Debug, Default)]
struct Run {
    /// The decisions, as the runtime's JSON log writes them.
    decisions: Vec<serde_json::Value>,
    /// The uploads the pipeline asked for (the runtime reports them only on the wire).
    uploads: Option<Vec<Upload>>,
    /// Every distinct mission item sent, in the order first sent (resends are repeats), as
    /// printed: exact, and equal to itself where a yaw is NaN ("keep the heading").
    items: Vec<String>,
    /// Every STATUSTEXT sent, in order.
    texts: Vec<String>,
}

impl Run {
    fn sent(&mut self, m: &DialectMessage) {
        match m.as_standard() {
            Some(MavMessage::MISSION_ITEM_INT(it)) => {
                let it = format!("{it:?}");
                if !self.items.contains(&it) {
                    self.items.push(it);
                }
            }
            Some(MavMessage::STATUSTEXT(t)) => {
                self.texts
                    .push(t.text.to_str().unwrap_or_default().to_string());
            }
            _ => {}
        }
    }

    fn frames(&mut self, dec: &mut FrameDecoder, frames: &[Vec<u8>]) {
        for b in frames {
            for e in dec.decode_datagram(b) {
                if let DecodeEvent::Frame(f) = e
                    && let Ok(m) = &f.message
                {
                    self.sent(m);
                }
            }
        }
    }

    fn outs(&mut self, outs: Vec<Out>) {
        for o in outs {
            match o {
                Out::Send(m) => self.sent(&m),
                Out::Answer(Output::Decision(d)) => self.decision(&d),
                Out::Answer(Output::Upload(u)) => self.uploads.get_or_insert_default().push(u),
                Out::Answer(_) => {}
            }
        }
    }

    fn decision(&mut self, d: &Decision) {
        self.decisions.push(serde_json::to_value(d).unwrap());
    }

    /// The STATUSTEXTs that announce a decision.
    fn decision_texts(&self) -> Vec<&String> {
        self.texts
            .iter()
            .filter(|t| t.contains(" chosen "))
            .collect()
    }
}

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The inbound records of `records` on the daemon's clock (µs from the first record), as
/// replay feeds them: a tick whenever the time moves, then the frame. The daemon's own frames
/// (1, 195) are what it sent, not input.
fn inbound(records: &[TlogRecord]) -> impl Iterator<Item = (u64, bool, &TlogRecord)> {
    let t0 = records.first().map_or(0, |r| r.time_us);
    let mut last = None;
    records
        .iter()
        .filter(|r| r.frame.sender() != (1, 195))
        .map(move |r| {
            let now = r.time_us.saturating_sub(t0);
            let tick = last != Some(now);
            last = Some(now);
            (now, tick, r)
        })
}

fn rig(cfg: &DaemonConfig, records: &[TlogRecord]) -> Run {
    let mut side = DaemonSide::new(cfg, MODE, SmootherParams::default(), None).unwrap();
    let (mut run, mut dec) = (Run::default(), FrameDecoder::new());
    for (now, tick, r) in inbound(records) {
        if tick {
            let frames = side.tick(now).unwrap();
            run.frames(&mut dec, &frames);
        }
        let frames = side.receive(&r.frame.to_bytes(), now).unwrap();
        run.frames(&mut dec, &frames);
    }
    side.decisions.iter().for_each(|d| run.decision(d));
    run.uploads = Some(side.uploads.clone());
    run
}

fn fuzz_harness(records: &[TlogRecord]) -> Run {
    let mut h = harness::daemon::Harness::new();
    let mut run = Run::default();
    for (now, tick, r) in inbound(records) {
        if tick {
            run.outs(h.tick(now));
        }
        run.outs(h.frame(&r.frame, now));
        h.check();
    }
    run
}

fn runtime(cfg: &DaemonConfig, records: &[TlogRecord], dir: &Path) -> Run {
    let json_log = dir.join("decisions.jsonl");
    let mut rt = Runtime::start(&RunOptions {
        config: cfg.clone(),
        mode: MODE,
        tlog: None,
        json_log: Some(json_log.clone()),
        smoother: SmootherParams::default(),
    })
    .unwrap();
    let (mut run, mut dec) = (Run::default(), FrameDecoder::new());
    for (now, tick, r) in inbound(records) {
        let at = Stamp {
            now_us: now,
            tlog_us: now,
        };
        if tick {
            let frames = rt.on_tick(at).unwrap();
            run.frames(&mut dec, &frames);
            let frames = rt.settle(at).unwrap();
            run.frames(&mut dec, &frames);
        }
        let events = vec![DecodeEvent::Frame(Box::new(r.frame.clone()))];
        let frames = rt.on_events(at, events).unwrap();
        run.frames(&mut dec, &frames);
        let frames = rt.settle(at).unwrap();
        run.frames(&mut dec, &frames);
    }
    let summary = rt.finish().unwrap();
    let log = std::fs::read_to_string(&json_log).unwrap();
    run.decisions = log
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["decision"].clone())
        .collect();
    assert_eq!(summary.decisions as usize, run.decisions.len());
    run
}

#[test]
fn one_flight_reaches_the_same_decisions_through_every_driver() {
    let dir = std::env::temp_dir().join(format!("sightline-every-driver-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let tlog_path = dir.join("flight.tlog");
    let world_path: PathBuf = root().join("sitl/worlds/one-landmark.toml");
    let live = demo::run(&DemoOptions {
        world: world_path.clone(),
        planner: MODE,
        seed: None,
        speed: None,
        tlog: Some(tlog_path.clone()),
        config: None,
        smoother: SmootherParams::default(),
        camera: None,
        save_frames: None,
    })
    .unwrap();
    assert_eq!(live.chosen, "T2");
    let cfg = demo::demo_config(&World::load(&world_path).unwrap(), None).unwrap();
    let (records, skipped) = tlog::load(&tlog_path).unwrap();
    assert_eq!(skipped, 0);

    // What the live flight sent, from its own frames in the tlog.
    let mut flown = Run::default();
    for r in records.iter().filter(|r| r.frame.sender() == (1, 195)) {
        if let Ok(m) = &r.frame.message {
            flown.sent(m);
        }
    }

    let mut replayed = Run::default();
    let report = replay::run(&tlog_path, &cfg, MODE, SmootherParams::default()).unwrap();
    report.decisions.iter().for_each(|d| replayed.decision(d));
    replayed.uploads = Some(report.uploads.clone());
    replayed.texts = report.status_texts.clone();
    assert!(report.inbound > 1000, "{} inbound frames", report.inbound);
    assert_eq!(report.decisions.first(), Some(&live.decision));
    assert_eq!(report.uploads, live.uploads, "uploaded waypoints identical");
    assert!(!live.uploads.is_empty());

    let drivers = [
        ("rig daemon side", rig(&cfg, &records)),
        ("fuzz harness", fuzz_harness(&records)),
        ("runtime", runtime(&cfg, &records, &dir)),
    ];
    assert_eq!(
        replayed.decision_texts(),
        flown.decision_texts(),
        "replay: the decision STATUSTEXTs the live flight sent"
    );
    assert!(!flown.decision_texts().is_empty());
    assert!(flown.items.len() > 5, "the survey's and the plan's items");
    for (name, run) in &drivers {
        assert_eq!(run.decisions, replayed.decisions, "{name}: decisions");
        if let Some(uploads) = &run.uploads {
            assert_eq!(uploads, &live.uploads, "{name}: uploads");
        }
        assert_eq!(run.texts, replayed.texts, "{name}: STATUSTEXTs");
        assert_eq!(
            run.decision_texts(),
            flown.decision_texts(),
            "{name}: decision STATUSTEXTs"
        );
        assert_eq!(run.items, flown.items, "{name}: mission items on the wire");
        eprintln!(
            "{name}: {} decisions, {} STATUSTEXTs, {} mission items as flown",
            run.decisions.len(),
            run.texts.len(),
            run.items.len()
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

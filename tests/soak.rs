//! `sightline soak` in short: a few simulated minutes of survey → plan → goal cycles under a
//! lossy, duplicating, reordering link with odometry resets and feed dropouts, seeded, on the
//! virtual clock (no wall-clock bound is asserted).

use std::path::{Path, PathBuf};

use sightline::rig::soak::{self, Rss, SoakOptions, SoakReport};
use sightline::sitl::impair::ImpairParams;

fn world() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("sitl/worlds/one-landmark.toml")
}

fn short(minutes: f64, seed: u64) -> SoakOptions {
    let mut o = SoakOptions::new(world());
    o.minutes = minutes;
    o.seed = seed;
    // Faults often enough to happen in a few minutes.
    o.reset_every_s = 100.0;
    o.dropout_every_s = 80.0;
    o.dropout_s = 20.0;
    o
}

fn run(o: &SoakOptions) -> SoakReport {
    // A stand-in for /proc: counts the samples, so each simulated minute must ask once.
    let mut n = 0.0;
    soak::run(o, &mut |which| {
        if which == Rss::Peak {
            n += 1.0;
        }
        Some(n)
    })
    .unwrap()
}

#[test]
fn a_short_soak_under_loss_flies_cycles_counts_what_it_dropped_and_keeps_the_heartbeat() {
    // The configuration's 1 Hz heartbeat, as MAVLink and the daemon's issue ask.
    let o = short(6.0, 11);
    let r = run(&o);
    let d = &r.details;
    assert_eq!(r.panics, 0, "{:?}", d.panic_messages);
    assert!(r.cycles >= 1, "{r:?}");
    assert!(r.decisions >= r.cycles, "{r:?}");
    assert!(r.uploads.completed >= 1 && r.uploads.attempted >= r.uploads.completed);
    // As emitted: one period, to the 10 ms virtual step, through uploads, resets and dropouts.
    assert!(
        r.heartbeat_gap_max_s <= 1.0 + 0.011,
        "longest heartbeat gap as emitted {} s",
        r.heartbeat_gap_max_s
    );
    // As received: ~360 heartbeats at 5 % loss lose some, and a lost one doubles the gap.
    assert!(
        r.heartbeat_gap_received_max_s >= 1.99,
        "longest heartbeat gap as received {} s",
        r.heartbeat_gap_received_max_s
    );
    assert!(d.heartbeats_sent >= 359, "{d:?}");
    assert!(d.heartbeats_received < d.heartbeats_sent * 11 / 10, "{d:?}");
    assert!(d.heartbeats_received > 0);
    for key in [
        "link_lost_to_daemon",
        "link_lost_to_sitl",
        "feed_dropout_landmark",
        // Duplicated and reordered ODOMETRY reaches the keyframer out of order.
        "odometry_not_newer",
    ] {
        assert!(
            r.frames_dropped.get(key).is_some_and(|n| *n > 0),
            "{key} missing from {:?}",
            r.frames_dropped
        );
    }
    assert!(d.odometry_resets >= 1 && d.feed_dropouts >= 1, "{d:?}");
    assert!((r.simulated_s - 360.0).abs() < 0.1, "{}", r.simulated_s);
    let minutes: Vec<u64> = r.rss_mb.iter().map(|m| m.0).collect();
    assert_eq!(minutes, (1..=6).collect::<Vec<_>>());
    assert!(d.keyframes > 0 && d.landmarks >= 1);
}

#[test]
fn without_impairment_nothing_is_lost_and_the_heartbeat_keeps_its_rate() {
    let mut o = short(4.0, 5);
    o.link = ImpairParams::default();
    let r = run(&o);
    assert_eq!(r.panics, 0);
    assert!(r.cycles >= 1, "{r:?}");
    for k in r.frames_dropped.keys() {
        assert!(!k.starts_with("link_"), "{:?}", r.frames_dropped);
    }
    assert_eq!(r.uploads.attempted, r.uploads.completed);
    assert_eq!(
        r.uploads.retried, 0,
        "no loss, no duplicate: nothing asked twice"
    );
    // 1 Hz on a 10 ms virtual step, emitted and received alike.
    for gap in [r.heartbeat_gap_max_s, r.heartbeat_gap_received_max_s] {
        assert!(gap <= 1.0 + 0.011, "{r:?}");
    }
    assert_eq!(r.details.heartbeats_sent, r.details.heartbeats_received);
}

#[test]
fn the_soak_repeats_exactly_from_its_seed_and_json_has_the_issues_keys() {
    let o = short(3.0, 21);
    let (mut a, mut b) = (run(&o), run(&o));
    assert!(a.uploads.retried > 0 || a.frames_dropped.contains_key("link_lost_to_daemon"));
    for r in [&mut a, &mut b] {
        r.wall_s = 0.0;
        r.details.speed_factor = 0.0;
    }
    assert_eq!(a, b);
    let v = serde_json::to_value(&a).unwrap();
    let keys: Vec<&str> = v.as_object().unwrap().keys().map(|k| k.as_str()).collect();
    let mut want = vec![
        "cycles",
        "uploads",
        "frames_dropped",
        "decisions",
        "rss_mb",
        "rss_growth_kb_per_keyframe",
        "heap_mb",
        "memory_growth",
        "panics",
        "heartbeat_gap_max_s",
        "heartbeat_gap_received_max_s",
        "simulated_s",
        "wall_s",
    ];
    want.sort_unstable();
    let mut got = keys.clone();
    got.sort_unstable();
    assert_eq!(got, want);
    let up: Vec<&str> = v["uploads"]
        .as_object()
        .unwrap()
        .keys()
        .map(|k| k.as_str())
        .collect();
    assert_eq!(up, ["attempted", "completed", "retried"]);
    assert!(v["rss_mb"][0].as_array().is_some_and(|m| m.len() == 2));
}

/// The soak's heartbeat figure is the session's own output, so it must show a session that
/// stops heartbeating. The states where one might: the autopilot lost (the session returns
/// early from its timers), an upload in flight and cancelled by the loss, the autopilot back.
#[test]
fn the_daemon_heartbeats_at_1_hz_while_the_autopilot_is_lost_mid_upload_and_after() {
    use sightline::estimation::smoother::SmootherParams;
    use sightline::mav::dialect::MavMessage;
    use sightline::perception::IdentificationMode;
    use sightline::rig::demo::{Flight, HeartbeatWatch, demo_config};
    use sightline::sitl::autopilot::Out;
    use sightline::sitl::world::World;

    let w = World::load(&world()).unwrap();
    let cfg = demo_config(&w, None).unwrap();
    let mut f = Flight::new(
        &w,
        3,
        &cfg,
        IdentificationMode::Viewpoint,
        SmootherParams::default(),
        None,
    )
    .unwrap();
    // Silent for 8 s (the time-out is 3 s) from the vehicle's first MISSION_REQUEST on: the
    // daemon's upload then waits on a request that never comes when the link is declared lost.
    let silent_from = std::cell::Cell::new(None::<u64>);
    // The SITL asks with the deprecated MISSION_REQUEST, as ArduPilot does.
    #[allow(deprecated)]
    let mut hook = |o: &mut Out, now: u64| {
        if silent_from.get().is_none()
            && matches!(
                o,
                Out::Msg(MavMessage::MISSION_REQUEST_INT(_) | MavMessage::MISSION_REQUEST(_))
            )
        {
            silent_from.set(Some(now));
        }
        silent_from.get().is_none_or(|t| now >= t + 8_000_000)
    };
    let mut lost_mid_upload = false;
    let mut during_silence = HeartbeatWatch::default();
    while f.now_us < 40_000_000 {
        let sent_before = f.daemon.heartbeats_sent.count;
        let uploading = f.daemon.session().uploading();
        f.step(&mut hook).unwrap();
        if uploading && !f.daemon.session().link_up() {
            lost_mid_upload = true;
        }
        if silent_from
            .get()
            .is_some_and(|t| (t..t + 8_000_000).contains(&f.now_us))
            && f.daemon.heartbeats_sent.count > sent_before
        {
            during_silence.record(f.now_us);
        }
    }
    let st = f.daemon.session().stats();
    assert!(lost_mid_upload, "the loss caught an upload: {st:?}");
    assert_eq!(st.link_losses, 1, "{st:?}");
    assert!(f.daemon.session().link_up(), "back after the silence");
    assert!(during_silence.count >= 7, "{during_silence:?}");
    let gap = f.daemon.heartbeats_sent.max_gap_s(f.now_us);
    assert!(gap <= 1.0 + 0.011, "longest gap as emitted {gap} s");
}

//! Replays the committed fuzz corpus (`fuzz/corpus/<target>/`) through the fuzz targets' own
//! bodies (`fuzz/harness/`, included here as in `fuzz/fuzz_targets/`), on stable: whatever the
//! fuzzer found and minimised stays fixed, and CI, which has no nightly, checks it on every run.
//! `write_seed_corpus` (ignored) writes the seed inputs taken from the repository's own files
//! and from a simulated flight's tlog; `fuzz/README.md` says how to fuzz.

use std::path::{Path, PathBuf};

#[allow(dead_code)]
#[path = "../fuzz/harness/mod.rs"]
mod harness;

fn corpus_dir(target: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz/corpus")
        .join(target)
}

fn replay(target: &str) {
    let (_, body) = harness::TARGETS
        .iter()
        .find(|(name, _)| *name == target)
        .expect("a known target");
    let dir = corpus_dir(target);
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("a directory entry").path())
        .collect();
    files.sort();
    assert!(!files.is_empty(), "{}: no corpus", dir.display());
    for f in &files {
        let data = std::fs::read(f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
        let r = std::panic::catch_unwind(|| body(&data));
        assert!(r.is_ok(), "{}: the target panicked (above)", f.display());
    }
    eprintln!("{target}: {} inputs replayed", files.len());
}

#[test]
fn corpus_frame_decoder() {
    replay("frame_decoder");
}

#[test]
fn corpus_mission_server() {
    replay("mission_server");
}

#[test]
fn corpus_mission_client() {
    replay("mission_client");
}

#[test]
fn corpus_daemon_inbound() {
    replay("daemon_inbound");
}

#[test]
fn corpus_graph_reader() {
    replay("graph_reader");
}

#[test]
fn corpus_config_files() {
    replay("config_files");
}

#[test]
fn corpus_tlog_reader() {
    replay("tlog_reader");
}

#[test]
fn every_target_has_a_corpus_folder() {
    for (name, _) in harness::TARGETS {
        assert!(corpus_dir(name).is_dir(), "fuzz/corpus/{name} is missing");
    }
}

// Regression tests: each crash the fuzzer found, by its input and by what it broke.

/// fuzz `mission_client`: a vehicle asked for items 0 and 2 of 3, then accepted; the uploader
/// counted "items sent" as the last seq + 1 and reported `Success` for a plan whose item 1 the
/// vehicle never received. It now counts the items sent.
#[test]
#[allow(deprecated)] // MAV_FRAME_GLOBAL_RELATIVE_ALT_INT is what the missions carry.
fn fuzz_uploader_accepted_with_an_item_never_sent_is_a_protocol_error() {
    use sightline::mav::dialect::{
        MISSION_ACK_DATA, MISSION_ITEM_INT_DATA, MISSION_REQUEST_INT_DATA, MavCmd, MavFrame,
        MavMessage, MavMissionResult, MavMissionType,
    };
    use sightline::mav::mission::{
        MissionUploader, ProtocolViolation, Sender, UploadResult, UploaderConfig,
    };
    harness::mission_client(include_bytes!(
        "../fuzz/corpus/mission_client/crash-accepted-with-item-1-never-sent"
    ));
    let t = MavMissionType::MAV_MISSION_TYPE_MISSION;
    let item = MISSION_ITEM_INT_DATA {
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        ..Default::default()
    };
    let mut up = MissionUploader::new(UploaderConfig::default(), t, vec![item; 3]).unwrap();
    up.start(0.0);
    let vehicle = Sender::new(1, 1);
    for seq in [0, 2] {
        let req = MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
            seq,
            target_system: 255,
            target_component: 190,
            mission_type: t,
        });
        assert_eq!(up.on_message(vehicle, &req.into(), 0.1).len(), 1);
    }
    let ack = MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: 255,
        target_component: 190,
        mavtype: MavMissionResult::MAV_MISSION_ACCEPTED,
        mission_type: t,
        opaque_id: 0,
    });
    up.on_message(vehicle, &ack.into(), 0.2);
    assert_eq!(
        up.result(),
        Some(&UploadResult::ProtocolError(
            ProtocolViolation::AcceptedEarly {
                items_sent: 2,
                count: 3
            }
        ))
    );
}

/// fuzz `tlog_reader`: a record whose span did not start with a valid frame, but held one
/// further in, got that inner frame under its own timestamp, and the reader then jumped past
/// the span. A record's frame must now start right after its timestamp.
#[test]
fn fuzz_tlog_record_takes_only_a_frame_right_after_its_timestamp() {
    use sightline::daemon::tlog::read;
    use sightline::mav::dialect::{DialectMessage, HEARTBEAT_DATA, MavMessage};
    use sightline::mav::frame::FrameEncoder;
    harness::tlog_reader(include_bytes!(
        "../fuzz/corpus/tlog_reader/crash-frame-inside-a-record-span"
    ));
    let hb: DialectMessage = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()).into();
    let frame = FrameEncoder::new(1, 1).encode(&hb).unwrap();
    // Record 1: a start byte claiming 20 payload bytes (a 32-byte span) holding a whole valid
    // heartbeat 2 bytes in. Record 2: a heartbeat.
    let mut bytes = 1000u64.to_be_bytes().to_vec();
    bytes.extend_from_slice(&[0xFD, 20]);
    bytes.extend_from_slice(&frame);
    bytes.resize(8 + 32, 0x55);
    bytes.extend_from_slice(&2000u64.to_be_bytes());
    bytes.extend_from_slice(&frame);
    let (records, skipped) = read(&bytes);
    assert!(skipped > 0, "the broken record is counted as skipped");
    assert!(
        records.iter().all(|r| r.time_us != 1000),
        "the broken record's timestamp went to a frame that does not follow it"
    );
    assert_eq!(records.last().map(|r| r.time_us), Some(2000));
}

/// fuzz `daemon_inbound`: an ODOMETRY at x = -1.6e38 m put a keyframe there; planning then
/// expanded the candidates from that start every 2 m — a loop that never ends once the step no
/// longer changes the arc length. The expansion is now bounded and planning is denied.
#[test]
fn fuzz_planning_from_a_far_start_is_refused_not_a_hang() {
    use nalgebra::Vector3;
    use sightline::estimation::UavPose;
    use sightline::planning::{Candidate, PlanError};
    harness::daemon_inbound(include_bytes!(
        "../fuzz/corpus/daemon_inbound/crash-timeout-planning-from-a-far-start"
    ));
    let c = Candidate::from_waypoints("back", vec![[0.0, 0.0, 10.0]]);
    let far = UavPose::new(Vector3::new(-1.626_684_8e38, 22.0, -10.0), 0.0);
    match c.expand(&far, 2.0) {
        Err(PlanError::InvalidCandidate { name, why }) => {
            assert_eq!(name, "back");
            assert!(why.contains("poses"), "{why}");
        }
        other => panic!("expected a refusal, got {:?}", other.map(|p| p.len())),
    }
    // A start a kilometre away still expands.
    let near = UavPose::new(Vector3::new(-1000.0, 0.0, 10.0), 0.0);
    assert_eq!(c.expand(&near, 2.0).unwrap().len(), 500);
}

/// fuzz `config_files`: the harness's own check was too strict — an empty mission file's error
/// (no `QGC WPL` header) names line 1; the input stays in the corpus.
#[test]
fn fuzz_an_empty_mission_file_is_refused_on_line_1() {
    harness::config_files(include_bytes!(
        "../fuzz/corpus/config_files/crash-empty-mission-file"
    ));
    match sightline::daemon::qgc_wpl::parse("m.waypoints", "") {
        Err(sightline::daemon::DaemonError::Mission { line, .. }) => assert_eq!(line, 1),
        other => panic!("expected a mission error, got {other:?}"),
    }
}

/// Seeds: what the repository holds and what a flight sends.
mod seeds {
    use super::harness::{self, ops};
    use sightline::daemon::tlog;
    use sightline::estimation::smoother::SmootherParams;
    use sightline::mav::dialect::{DialectMessage, MavMissionType};
    use sightline::mav::mission::{
        MissionDownloader, MissionServer, MissionServerConfig, MissionUploader, Sender,
        UploaderConfig,
    };
    use sightline::perception::IdentificationMode;
    use sightline::rig::demo::{Flight, demo_config};
    use sightline::sitl::world::World;
    use std::path::Path;

    fn root() -> &'static Path {
        Path::new(env!("CARGO_MANIFEST_DIR"))
    }

    fn write(target: &str, name: &str, data: &[u8]) {
        let dir = super::corpus_dir(target);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(format!("seed-{name}")), data).unwrap();
    }

    fn files(dir: &str, ext: &str) -> Vec<std::path::PathBuf> {
        let mut v: Vec<_> = std::fs::read_dir(root().join(dir))
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == ext))
            .collect();
        v.sort();
        v
    }

    fn stem(p: &Path) -> String {
        p.file_name().unwrap().to_string_lossy().into_owned()
    }

    fn config_seeds() {
        let kind = |k: &str| harness::config::KINDS.iter().position(|x| *x == k).unwrap() as u8;
        let add = |k: &str, p: &Path| {
            let mut d = vec![kind(k)];
            d.extend(std::fs::read(p).unwrap());
            write("config_files", &format!("{k}-{}", stem(p)), &d);
        };
        for p in files("sitl/worlds", "toml") {
            add("world", &p);
        }
        add("planner", &root().join("config/planner.toml"));
        add("daemon", &root().join("config/sightline.toml"));
        for p in files("config/scenarios", "toml") {
            add("scenario", &p);
        }
        for p in files("config/candidates", "toml") {
            add("candidates", &p);
            add("library", &p);
        }
        for p in files("config/missions", "waypoints") {
            add("mission", &p);
        }
        let generator =
            toml::to_string(&sightline::candidates::GeneratorParams::default()).unwrap();
        let mut d = vec![kind("generator")];
        d.extend(generator.as_bytes());
        write("config_files", "generator-default", &d);
    }

    fn graph_seeds() {
        for p in std::fs::read_dir(root().join("tests/data")).unwrap() {
            let p = p.unwrap().path();
            if !p.is_file() || stem(&p) == "README.md" {
                continue;
            }
            let text = std::fs::read_to_string(&p).unwrap();
            // The head of each file: every record type it has, small enough to mutate fast.
            let head: String = text.lines().take(40).map(|l| format!("{l}\n")).collect();
            write("graph_reader", &stem(&p), head.as_bytes());
        }
    }

    /// An upload and a download between the uploader and the server, as each side's seeds.
    #[allow(deprecated)] // MAV_FRAME_GLOBAL_RELATIVE_ALT_INT is what the missions carry.
    fn mission_seeds() {
        use harness::mission::{CLIENT_KINDS, SERVER_KINDS};
        let items: Vec<_> = (0..3)
            .map(|i| sightline::mav::dialect::MISSION_ITEM_INT_DATA {
                x: 473_977_420 + i * 100,
                y: 85_455_940,
                z: 10.0,
                command: sightline::mav::dialect::MavCmd::MAV_CMD_NAV_WAYPOINT,
                frame: sightline::mav::dialect::MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                autocontinue: 1,
                ..Default::default()
            })
            .collect();
        for exact in [false, true] {
            let mut server = MissionServer::new(MissionServerConfig {
                ardupilot_exact: exact,
                ..MissionServerConfig::default()
            });
            let cfg = UploaderConfig {
                own: Sender::new(1, 191),
                target: Sender::new(1, 1),
                ..UploaderConfig::default()
            };
            let mut up = MissionUploader::new(
                cfg.clone(),
                MavMissionType::MAV_MISSION_TYPE_MISSION,
                items.clone(),
            )
            .unwrap();
            let mut to_server = vec![if exact { 3 } else { 2 }];
            let mut to_client = vec![6u8];
            let mut msgs: Vec<DialectMessage> = up.start(0.0);
            while !msgs.is_empty() {
                let mut replies = Vec::new();
                for m in &msgs {
                    ops::write_op(&mut to_server, 1, 1, SERVER_KINDS, m);
                    replies.extend(server.on_message(Sender::new(1, 191), m, 0.0));
                }
                let mut next = Vec::new();
                for m in &replies {
                    ops::write_op(&mut to_client, 0, 1, CLIENT_KINDS, m);
                    next.extend(up.on_message(Sender::new(1, 1), m, 0.0));
                }
                msgs = next;
            }
            assert_eq!(
                server.plan(MavMissionType::MAV_MISSION_TYPE_MISSION).len(),
                3
            );
            // Then a download of what was stored (server side only), and a time-out.
            let mut down = MissionDownloader::new(cfg, MavMissionType::MAV_MISSION_TYPE_MISSION);
            let mut to_down = vec![1u8];
            let mut msgs = down.start(0.0);
            while !msgs.is_empty() {
                let mut replies = Vec::new();
                for m in &msgs {
                    ops::write_op(&mut to_server, 1, 1, SERVER_KINDS, m);
                    replies.extend(server.on_message(Sender::new(1, 191), m, 0.0));
                }
                let mut next = Vec::new();
                for m in &replies {
                    ops::write_op(&mut to_down, 0, 1, CLIENT_KINDS, m);
                    next.extend(down.on_message(Sender::new(1, 1), m, 0.0));
                }
                msgs = next;
            }
            ops::write_wait(&mut to_server, 210);
            ops::write_wait(&mut to_client, 210);
            write(
                "mission_server",
                &format!("upload-download-exact{exact}"),
                &to_server,
            );
            write(
                "mission_client",
                &format!("upload-exact{exact}"),
                &to_client,
            );
            write(
                "mission_client",
                &format!("download-exact{exact}"),
                &to_down,
            );
        }
    }

    /// A simulated flight's tlog: the tlog and frame seeds, and its inbound frames as
    /// daemon sequences.
    fn flight_seeds() {
        let w = World::load(&root().join("sitl/worlds/one-landmark.toml")).unwrap();
        let cfg = demo_config(&w, None).unwrap();
        let path = std::env::temp_dir().join(format!("sightline-seed-{}.tlog", std::process::id()));
        {
            let mut f = Flight::new(
                &w,
                1,
                &cfg,
                IdentificationMode::Viewpoint,
                SmootherParams::default(),
                Some(&path),
            )
            .unwrap();
            while f.now_us < 400_000_000 && f.daemon.uploads.len() < 2 {
                f.step(&mut |_, _| true).unwrap();
            }
            f.daemon.finish().unwrap();
        }
        let bytes = std::fs::read(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        let (records, skipped) = tlog::read(&bytes);
        assert_eq!(skipped, 0);
        // tlog: the first records, cut on a record boundary.
        let mut off = 0;
        let mut ends = Vec::new();
        for r in &records {
            off += 8 + r.frame.to_bytes().len();
            ends.push(off);
        }
        let cut = |max: usize| *ends.iter().rev().find(|e| **e <= max).unwrap();
        write("tlog_reader", "flight-head", &bytes[..cut(4096)]);
        // frame_decoder: the first frames as one datagram, v1 and v2 accepted.
        let mut dgram = vec![0x11u8];
        for r in records.iter().take(30) {
            dgram.extend(r.frame.to_bytes());
        }
        write("frame_decoder", "flight-frames", &dgram);
        // One frame of each message id of the flight.
        let mut seen = std::collections::BTreeSet::new();
        for r in &records {
            if seen.insert(r.frame.header.msg_id) {
                let mut d = vec![0x05u8];
                d.extend(r.frame.to_bytes());
                write(
                    "frame_decoder",
                    &format!("msg-{}", r.frame.header.msg_id),
                    &d,
                );
            }
        }
        // daemon_inbound: the vehicle's frames (not the daemon's own), odometry thinned.
        let own = (1u8, cfg.link.compid);
        let kinds = harness::daemon::KINDS;
        let senders = harness::daemon::SENDERS;
        let mut seqs: Vec<Vec<u8>> = vec![Vec::new()];
        let mut last_us = records.first().map(|r| r.time_us).unwrap_or(0);
        let mut odo = 0u64;
        for r in &records {
            let f = &r.frame;
            if f.sender() == own {
                continue;
            }
            let Some(kind) = kinds.iter().position(|k| *k == f.header.msg_id) else {
                continue;
            };
            let Some(sender) = senders.iter().position(|s| *s == f.sender()) else {
                continue;
            };
            if f.header.msg_id == 331 {
                odo += 1;
                if !odo.is_multiple_of(4) {
                    continue;
                }
            }
            if matches!(f.header.msg_id, 30 | 32 | 2) {
                continue;
            }
            let dt_us = r.time_us.saturating_sub(last_us);
            last_us = r.time_us;
            let dt = if dt_us <= 2_000_000 {
                (dt_us / 10_000) as u8
            } else {
                200 + (dt_us / 1_000_000).min(55) as u8
            };
            let cur = seqs.last_mut().unwrap();
            cur.extend_from_slice(&[sender as u8, dt, kind as u8, f.payload.len() as u8]);
            cur.extend_from_slice(&f.payload);
            if cur.len() > 12_000 {
                seqs.push(Vec::new());
            }
        }
        for (i, s) in seqs.iter().enumerate().take(12) {
            write("daemon_inbound", &format!("flight-{i:02}"), s);
        }
    }

    #[allow(deprecated)] // MAV_FRAME_GLOBAL_RELATIVE_ALT_INT is what the missions carry.
    #[test]
    #[ignore = "writes fuzz/corpus seeds; run by hand (see fuzz/README.md)"]
    fn write_seed_corpus() {
        config_seeds();
        graph_seeds();
        mission_seeds();
        flight_seeds();
    }
}

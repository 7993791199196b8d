//! `sightline run`'s runtime on a real UDP socket: a fake autopilot on loopback hears the
//! daemon's heartbeat (it speaks first, so a vehicle's udpin port learns it), answers with its
//! own, is asked for its streams; cancelling (what SIGINT and SIGTERM do) ends the run with
//! the tlog flushed. No sleeping: every wait is on a socket or the task, bounded by a time-out.

use std::path::Path;
use std::time::Duration;

use sightline::daemon::config::DaemonConfig;
use sightline::daemon::runtime::{RunOptions, run};
use sightline::daemon::tlog;
use sightline::estimation::smoother::SmootherParams;
use sightline::mav::dialect::{
    DialectMessage, HEARTBEAT_DATA, MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavState,
    MavType,
};
use sightline::mav::frame::{DecodeEvent, FrameDecoder, FrameEncoder};
use sightline::perception::IdentificationMode;
use tokio::net::UdpSocket;
use tokio_util::sync::CancellationToken;

async fn next_message(
    sock: &UdpSocket,
    dec: &mut FrameDecoder,
) -> (MavMessage, (u8, u8), std::net::SocketAddr) {
    let mut buf = [0u8; 2048];
    loop {
        let (n, from) = tokio::time::timeout(Duration::from_secs(10), sock.recv_from(&mut buf))
            .await
            .expect("the daemon speaks within 10 s")
            .unwrap();
        for e in dec.decode_datagram(&buf[..n]) {
            if let DecodeEvent::Frame(f) = e
                && let Ok(DialectMessage::Standard(m)) = &f.message
            {
                return (m.clone(), f.sender(), from);
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn heartbeat_first_streams_asked_and_a_clean_stop_flushes_the_tlog() {
    let vehicle = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let port = vehicle.local_addr().unwrap().port();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut config = DaemonConfig::load(&root.join("config/sightline.toml")).unwrap();
    config.link.connect = format!("udpout:127.0.0.1:{port}");
    let dir = std::env::temp_dir().join(format!("sightline-runtime-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let tlog_path = dir.join("run.tlog");
    let shutdown = CancellationToken::new();
    let task = tokio::spawn(run(
        RunOptions {
            config,
            mode: IdentificationMode::Viewpoint,
            tlog: Some(tlog_path.clone()),
            json_log: None,
            smoother: SmootherParams::default(),
        },
        shutdown.clone(),
    ));
    let mut dec = FrameDecoder::new();
    // The daemon heartbeats first, as (1, 195), an onboard controller.
    let (m, from, daemon_addr) = next_message(&vehicle, &mut dec).await;
    assert_eq!(from, (1, 195));
    let MavMessage::HEARTBEAT(hb) = m else {
        panic!("{m:?}")
    };
    assert_eq!(hb.mavtype, MavType::MAV_TYPE_ONBOARD_CONTROLLER);
    // The autopilot answers; the daemon asks for ODOMETRY with SET_MESSAGE_INTERVAL.
    let mut enc = FrameEncoder::new(1, 1);
    let ours: DialectMessage = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    })
    .into();
    vehicle
        .send_to(&enc.encode(&ours).unwrap(), daemon_addr)
        .await
        .unwrap();
    let asked = loop {
        let (m, _, _) = next_message(&vehicle, &mut dec).await;
        if let MavMessage::COMMAND_LONG(c) = m
            && c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL
        {
            break c;
        }
    };
    assert_eq!(asked.param1, 331.0, "ODOMETRY first");
    assert!((asked.param2 - 1e6 / 30.0).abs() < 1.0, "at 30 Hz");
    assert_eq!((asked.target_system, asked.target_component), (1, 1));
    shutdown.cancel();
    let summary = tokio::time::timeout(Duration::from_secs(10), task)
        .await
        .expect("stops when cancelled")
        .unwrap()
        .unwrap();
    assert_eq!(summary.frames_in, 1);
    let (records, skipped) = tlog::load(&tlog_path).unwrap();
    assert_eq!(skipped, 0);
    assert!(
        records.iter().any(|r| r.frame.sender() == (1, 1)),
        "the inbound heartbeat is logged"
    );
    assert!(
        records
            .iter()
            .filter(|r| r.frame.sender() == (1, 195))
            .count()
            >= 2,
        "and our frames"
    );
    std::fs::remove_dir_all(&dir).ok();
}

//! `mission_server` (the SITL's vehicle side) fed frame sequences, and `mission_client` (the
//! companion's uploader and downloader) fed the vehicle's replies. Input format: [`super::ops`].

// The protocol has deprecated messages (MISSION_REQUEST, MISSION_ITEM) a vehicle still gets.
#![allow(deprecated)]

use super::ops::{Reader, dt_us, frame, next_op};
use sightline::mav::dialect::{
    DialectMessage, MISSION_ITEM_INT_DATA, MavCmd, MavFrame, MavMessage, MavMissionResult,
    MavMissionType,
};
use sightline::mav::mission::{
    DownloadStep, MissionDownloader, MissionServer, MissionServerConfig, MissionServerEvent,
    MissionUploader, Sender, Step, UploadResult, UploaderConfig,
};

/// Messages a mission server is fed (ids; index = the op's kind).
pub const SERVER_KINDS: &[u32] = &[44, 73, 39, 43, 51, 40, 45, 41, 47, 0];
/// Who talks to it: a ground station, the companion, another system.
pub const SERVER_SENDERS: &[(u8, u8)] = &[(255, 190), (1, 191), (2, 1)];
/// Messages an uploader or downloader is fed: requests, ACK, COUNT, items, heartbeat.
pub const CLIENT_KINDS: &[u32] = &[51, 40, 47, 44, 73, 39, 0];
/// Who answers: the vehicle's autopilot, another of its components, another system.
pub const CLIENT_SENDERS: &[(u8, u8)] = &[(1, 1), (1, 2), (2, 1)];

const TYPES: [MavMissionType; 3] = [
    MavMissionType::MAV_MISSION_TYPE_MISSION,
    MavMissionType::MAV_MISSION_TYPE_FENCE,
    MavMissionType::MAV_MISSION_TYPE_RALLY,
];

/// The stored plans as bytes (items compare by their serialisation: a NaN parameter, which the
/// spec allows, is unequal to itself).
fn plans(s: &MissionServer) -> [Vec<Vec<u8>>; 3] {
    TYPES.map(|t| {
        s.plan(t)
            .iter()
            .map(|it| {
                let mut buf = [0u8; 255];
                let m = DialectMessage::from(MavMessage::MISSION_ITEM_INT(it.clone()));
                let n = mavlink::Message::ser(&m, mavlink::MavlinkVersion::V2, &mut buf);
                buf[..n].to_vec()
            })
            .collect()
    })
}

/// The MISSION_ACKs among `replies`: (mission type, result).
fn acks(replies: &[DialectMessage]) -> Vec<(MavMissionType, MavMissionResult)> {
    replies
        .iter()
        .filter_map(|m| match m.as_standard() {
            Some(MavMessage::MISSION_ACK(a)) => Some((a.mission_type, a.mavtype)),
            _ => None,
        })
        .collect()
}

/// The target `mission_server`. Invariants, after every operation:
/// - a plan changes only with an ACCEPTED MISSION_ACK for its type (an upload's end, or a clear)
///   and a `PlanChanged` event; a rejected or aborted upload (an error ACK, a give-up) leaves
///   every previous plan as it was;
/// - no plan holds more than `max_items`; the current item lies inside the mission (or is 0);
/// - every reply is addressed to the sender, or (on a tick) to the upload's partner.
pub fn mission_server(data: &[u8]) {
    let mut r = Reader::new(data);
    let flags = r.u8();
    let cfg = MissionServerConfig {
        ardupilot_exact: flags & 1 != 0,
        max_items: if flags & 2 != 0 {
            724
        } else {
            1 + u16::from(flags >> 4)
        },
        ..MissionServerConfig::default()
    };
    let max_items = usize::from(cfg.max_items);
    let mut server = MissionServer::new(cfg);
    let mut now_us = 0u64;
    let mut seq = 0u8;
    while let Some(op) = next_op(&mut r) {
        now_us += dt_us(op.dt);
        let now_s = now_us as f64 * 1e-6;
        let before = plans(&server);
        let partner_before = server.upload_in_progress();
        let mut replies = Vec::new();
        if let Some(&msg_id) = SERVER_KINDS.get(usize::from(op.kind)) {
            let (sys, comp) = SERVER_SENDERS[usize::from(op.sender) % SERVER_SENDERS.len()];
            let sender = Sender::new(sys, comp);
            let f = frame(sys, comp, seq, msg_id, op.payload);
            seq = seq.wrapping_add(1);
            match &f.message {
                Ok(m) => replies.extend(server.on_message(sender, m, now_s)),
                // As the SITL's glue does: an item the dialect cannot decode is refused.
                Err(_) => {
                    if let Some(item) = f.raw_mission_item()
                        && (item.target_system == 1 || item.target_system == 0)
                    {
                        let result =
                            if <MavCmd as num_traits::FromPrimitive>::from_u16(item.command)
                                .is_none()
                            {
                                MavMissionResult::MAV_MISSION_UNSUPPORTED
                            } else {
                                MavMissionResult::MAV_MISSION_UNSUPPORTED_FRAME
                            };
                        replies.extend(server.on_refused_item(
                            sender,
                            item.seq,
                            item.mission_type,
                            result,
                            now_s,
                        ));
                    }
                }
            }
            for m in &replies {
                let to = match m.as_standard() {
                    Some(MavMessage::MISSION_ACK(a)) => Some((a.target_system, a.target_component)),
                    Some(MavMessage::MISSION_COUNT(a)) => {
                        Some((a.target_system, a.target_component))
                    }
                    Some(MavMessage::MISSION_REQUEST_INT(a)) => {
                        Some((a.target_system, a.target_component))
                    }
                    Some(MavMessage::MISSION_REQUEST(a)) => {
                        Some((a.target_system, a.target_component))
                    }
                    Some(MavMessage::MISSION_ITEM_INT(a)) => {
                        Some((a.target_system, a.target_component))
                    }
                    Some(MavMessage::MISSION_ITEM(a)) => {
                        Some((a.target_system, a.target_component))
                    }
                    _ => None,
                };
                if let Some(to) = to {
                    assert_eq!(
                        to,
                        (sys, comp),
                        "a reply to {sender:?} addressed to {to:?}: {m:?}"
                    );
                }
            }
        }
        let ticked = server.on_tick(now_s);
        if !ticked.is_empty() {
            assert!(partner_before || server.upload_in_progress() || !acks(&ticked).is_empty());
        }
        replies.extend(ticked);
        let events = server.take_events();
        let after = plans(&server);
        let acks = acks(&replies);
        for (i, t) in TYPES.iter().enumerate() {
            assert!(
                after[i].len() <= max_items,
                "{t:?} holds {} items, more than max_items {max_items}",
                after[i].len()
            );
            if after[i] != before[i] {
                assert!(
                    acks.iter().any(|(at, res)| (at == t
                        || *at == MavMissionType::MAV_MISSION_TYPE_ALL)
                        && *res == MavMissionResult::MAV_MISSION_ACCEPTED),
                    "the {t:?} plan changed ({} → {} items) without an accepting ACK; replies {replies:?}",
                    before[i].len(),
                    after[i].len()
                );
                assert!(
                    events.contains(&MissionServerEvent::PlanChanged(*t))
                        || events.contains(&MissionServerEvent::PlanChanged(
                            MavMissionType::MAV_MISSION_TYPE_ALL
                        )),
                    "the {t:?} plan changed without a PlanChanged event: {events:?}"
                );
            }
        }
        if acks
            .iter()
            .all(|(_, res)| *res != MavMissionResult::MAV_MISSION_ACCEPTED)
        {
            assert_eq!(
                before, after,
                "a rejected or aborted upload changed a plan; replies {replies:?}"
            );
        }
        let n = server.plan(MavMissionType::MAV_MISSION_TYPE_MISSION).len();
        assert!(
            usize::from(server.current_seq()) < n.max(1),
            "current item {} outside a mission of {n} items",
            server.current_seq()
        );
    }
}

fn waypoint(i: u16) -> MISSION_ITEM_INT_DATA {
    MISSION_ITEM_INT_DATA {
        x: 473_977_420 + i32::from(i) * 100,
        y: 85_455_940,
        z: 10.0 + f32::from(i),
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        frame: MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        autocontinue: 1,
        ..Default::default()
    }
}

/// The target `mission_client`: the first byte picks an upload (even) or a download (odd) and
/// the upload's size; then the vehicle's replies. Invariants:
/// - an upload sends only MISSION_COUNT, the items it holds (each exactly as given, seq in
///   range) and a cancelling ACK; it reports `Success` only after every item was sent;
/// - a download sends only MISSION_REQUEST_LIST, requests below the announced count and ACKs;
///   `Success` holds the items 0..count in order;
/// - once finished, neither sends anything again.
pub fn mission_client(data: &[u8]) {
    let mut r = Reader::new(data);
    let head = r.u8();
    let config = UploaderConfig {
        own: Sender::new(1, 191),
        target: Sender::new(1, if head & 0x80 != 0 { 0 } else { 1 }),
        ..UploaderConfig::default()
    };
    if head & 1 == 0 {
        upload(&mut r, config, (head >> 1) & 0x0f);
    } else {
        download(&mut r, config);
    }
}

fn upload(r: &mut Reader<'_>, config: UploaderConfig, n: u8) {
    let n = u16::from(n);
    let items: Vec<_> = (0..n).map(waypoint).collect();
    let mut up = MissionUploader::new(
        config.clone(),
        MavMissionType::MAV_MISSION_TYPE_MISSION,
        items.clone(),
    )
    .expect("fewer than 65536 items");
    let mut sent = vec![false; usize::from(n)];
    let mut now_us = 0u64;
    let mut out = up.start(0.0);
    let mut seq = 0u8;
    loop {
        let finished_before = up.result().is_some();
        for m in &out {
            match m.as_standard() {
                Some(MavMessage::MISSION_COUNT(c)) => assert_eq!(c.count, n, "wrong count"),
                Some(MavMessage::MISSION_ITEM_INT(it)) => {
                    let i = usize::from(it.seq);
                    assert!(i < items.len(), "item {} of an upload of {n}", it.seq);
                    let mut want = items[i].clone();
                    want.seq = it.seq;
                    want.target_system = config.target.sysid;
                    want.target_component = config.target.compid;
                    assert_eq!(*it, want, "item {i} sent altered"); // no NaN in these items
                    sent[i] = true;
                }
                Some(MavMessage::MISSION_ACK(a)) => assert_eq!(
                    a.mavtype,
                    MavMissionResult::MAV_MISSION_OPERATION_CANCELLED,
                    "an uploader only ACKs to cancel"
                ),
                _ => panic!("an uploader sent {m:?}"),
            }
        }
        if let Some(res) = up.result()
            && *res == UploadResult::Success
        {
            assert!(
                sent.iter().all(|s| *s),
                "upload reported Success but items {:?} were never sent",
                sent.iter()
                    .enumerate()
                    .filter(|(_, s)| !**s)
                    .map(|(i, _)| i)
                    .collect::<Vec<_>>()
            );
        }
        let Some(op) = next_op(r) else { break };
        now_us += dt_us(op.dt);
        let now_s = now_us as f64 * 1e-6;
        out = match CLIENT_KINDS.get(usize::from(op.kind)) {
            Some(&msg_id) => {
                let (sys, comp) = CLIENT_SENDERS[usize::from(op.sender) % CLIENT_SENDERS.len()];
                let f = frame(sys, comp, seq, msg_id, op.payload);
                seq = seq.wrapping_add(1);
                match &f.message {
                    Ok(m) => up.on_message(Sender::new(sys, comp), m, now_s),
                    Err(_) => Vec::new(),
                }
            }
            None if op.kind == 254 => up.cancel(),
            None => Vec::new(),
        };
        out.extend(up.on_tick(now_s));
        if finished_before {
            assert!(out.is_empty(), "a finished upload sent {out:?}");
        }
        if let Step::SendingItems { last_sent } = up.step() {
            assert!(*last_sent < n.max(1), "last_sent {last_sent} of {n}");
        }
    }
}

fn download(r: &mut Reader<'_>, config: UploaderConfig) {
    let mut down = MissionDownloader::new(config, MavMissionType::MAV_MISSION_TYPE_MISSION);
    let mut out = down.start(0.0);
    let mut now_us = 0u64;
    let mut seq = 0u8;
    let mut announced: Option<u16> = None;
    loop {
        let finished_before = down.result().is_some();
        if let DownloadStep::RequestingItems { count, .. } = down.step() {
            announced = Some(*count);
        }
        for m in &out {
            match m.as_standard() {
                Some(MavMessage::MISSION_REQUEST_LIST(_)) => {}
                Some(MavMessage::MISSION_REQUEST_INT(q)) => {
                    let count = announced.expect("a request before any MISSION_COUNT");
                    assert!(q.seq < count, "request {} of {count} items", q.seq);
                }
                Some(MavMessage::MISSION_ACK(_)) => {}
                _ => panic!("a downloader sent {m:?}"),
            }
        }
        if down.result() == Some(&UploadResult::Success) {
            let items = down.items();
            for (i, it) in items.iter().enumerate() {
                assert_eq!(usize::from(it.seq), i, "item {i} holds seq {}", it.seq);
            }
            if let Some(c) = announced {
                assert_eq!(
                    items.len(),
                    usize::from(c),
                    "a download of {c} holds {}",
                    items.len()
                );
            }
        }
        let Some(op) = next_op(r) else { break };
        now_us += dt_us(op.dt);
        let now_s = now_us as f64 * 1e-6;
        out = match CLIENT_KINDS.get(usize::from(op.kind)) {
            Some(&msg_id) => {
                let (sys, comp) = CLIENT_SENDERS[usize::from(op.sender) % CLIENT_SENDERS.len()];
                let f = frame(sys, comp, seq, msg_id, op.payload);
                seq = seq.wrapping_add(1);
                match &f.message {
                    Ok(m) => down.on_message(Sender::new(sys, comp), m, now_s),
                    Err(_) => Vec::new(),
                }
            }
            None if op.kind == 254 => down.cancel(),
            None => Vec::new(),
        };
        if let DownloadStep::RequestingItems { count, .. } = down.step() {
            announced = Some(*count);
        }
        out.extend(down.on_tick(now_s));
        if finished_before {
            assert!(out.is_empty(), "a finished download sent {out:?}");
        }
    }
}

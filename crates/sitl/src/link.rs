//! Thin tokio wiring around the [`Autopilot`]: any number of endpoints (`udpin:`, `udpout:`,
//! `tcpin:`), one peer table over all of them, ArduPilot-style routing between the peers
//! ([`super::routing`]), optional MAVLink 2 signing and link impairment, the virtual clock paced
//! by a speed factor, and the ground-truth file. Nothing here decides vehicle behaviour.
//!
//! Every peer is a channel (`Dest::Peer(i)`): a UDP address that sent a frame with a good CRC
//! (or the target of a `udpout:`), or one TCP connection. Endpoint tasks only read sockets and
//! queue what they read on one channel, so the main loop serves the peers in arrival order
//! (no link is polled first), answers what it read before it sends telemetry, and never waits
//! on a send: UDP sends are non-blocking, and a TCP client gets a queue whose replies go ahead
//! of its telemetry.

use std::collections::BTreeMap;
use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use mavlink::Message;
use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

use super::SitlError;
use super::autopilot::{Autopilot, AutopilotOptions, CAMERA_COMPID, COMPID, Dest, Out, SYSID};
use super::camera::Detection;
use super::impair::{Datagram, ImpairParams, Impairer};
use super::routing::RouteTable;
use super::sim::TruthSample;
use super::world::World;
use sightline_mavlink::adapter;
use sightline_mavlink::dialect::{self, DialectMessage, MavCmd, MavMessage, MavResult};
use sightline_mavlink::frame::{DecodeEvent, Frame, FrameDecoder, FrameEncoder, Signer, crc_x25};
use sightline_mavlink::transport::Endpoint;

/// A peer silent this long (wall seconds) stops getting telemetry until it speaks again.
pub const PEER_SILENCE_S: f64 = 10.0;
/// At most this many peers at once; a new one replaces the longest-silent unpinned peer.
pub const MAX_PEERS: usize = 32;
/// Bytes queued to one TCP client before its telemetry is dropped.
const TCP_TELEMETRY_QUEUE: usize = 256;
/// Garbage and rejected frames are summarised in the log at most this often (s).
const LOG_EVERY_S: f64 = 5.0;

/// How the SITL runs.
#[derive(Clone, Debug)]
pub struct SitlConfig {
    /// The world.
    pub world: World,
    /// Seed of every random stream.
    pub seed: u64,
    /// Virtual seconds per wall second; None = as fast as possible.
    pub speed: Option<f64>,
    /// Endpoints (any number).
    pub endpoints: Vec<Endpoint>,
    /// Ground-truth TUM file.
    pub truth: Option<PathBuf>,
    /// Request mission items with MISSION_REQUEST (#40) as ArduPilot does.
    pub ardupilot_exact: bool,
    /// Stop after this much virtual time (s).
    pub max_time_s: Option<f64>,
    /// MAVLink 2 signing key (SHA-256 of the passphrase); None = no signing.
    pub signing_key: Option<[u8; 32]>,
    /// Impairment of frames the vehicle receives.
    pub impair_in: ImpairParams,
    /// Impairment of frames the vehicle sends.
    pub impair_out: ImpairParams,
    /// Virtual time of an odometry reset (overrides the world's).
    pub odometry_reset_at_s: Option<f64>,
    /// A link cut: (start, duration) in wall seconds after start, every frame lost both ways.
    pub blackout_s: Option<(f64, f64)>,
    /// Write every camera frame as PNG plus a JSON line into this folder (`--camera sift`).
    pub save_frames: Option<PathBuf>,
}

impl SitlConfig {
    /// A configuration with the defaults of `sightline sitl` for `world` and `endpoints`.
    pub fn new(world: World, endpoints: Vec<Endpoint>) -> Self {
        Self {
            seed: world.seed,
            world,
            speed: Some(1.0),
            endpoints,
            truth: None,
            ardupilot_exact: true,
            max_time_s: None,
            signing_key: None,
            impair_in: ImpairParams::default(),
            impair_out: ImpairParams::default(),
            odometry_reset_at_s: None,
            blackout_s: None,
            save_frames: None,
        }
    }
}

/// What a run did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunReport {
    /// Virtual time flown (s).
    pub virtual_s: f64,
    /// Wall time (s).
    pub wall_s: f64,
    /// Frames sent.
    pub frames_out: u64,
    /// Valid frames received.
    pub frames_in: u64,
    /// Byte spans dropped by the decoders (garbage, bad CRC, truncated, unknown).
    pub skipped_in: u64,
    /// Frames forwarded between peers.
    pub forwarded: u64,
    /// Frames refused for a missing or bad signature (with a key).
    pub unsigned_rejected: u64,
    /// Datagrams the impairment lost (both directions).
    pub impaired_lost: u64,
}

/// Encodes one detection as LANDMARK_OBSERVATION with the adapter (FRD-style on the wire).
pub fn landmark_message(d: &Detection) -> Option<DialectMessage> {
    let det = adapter::Detection {
        time_s: d.time_us as f64 * 1e-6,
        track_id: d.track_id,
        camera_id: 0,
        frame: adapter::DetectionFrame::Camera,
        range_m: Some(d.range_m),
        azimuth_rad: d.azimuth_rad,
        elevation_rad: d.elevation_rad,
        covariance: Some(Matrix3::from_diagonal(&Vector3::new(
            d.range_sigma_m * d.range_sigma_m,
            d.azimuth_sigma_rad * d.azimuth_sigma_rad,
            d.elevation_sigma_rad * d.elevation_sigma_rad,
        ))),
        p_frame_m: None,
        quality_percent: Some(100),
    };
    match adapter::detection_to_mavlink(&det) {
        Ok(m) => Some(m),
        Err(e) => {
            tracing::warn!(error = %e, "detection not encodable");
            None
        }
    }
}

/// A COMMAND_ACK frame for a command id the dialect cannot express: a typed ACK is encoded,
/// then its command field (payload bytes 0–1) is replaced and the checksum recomputed.
pub fn raw_command_ack(
    enc: &mut FrameEncoder,
    command: u16,
    result: u8,
    target: (u8, u8),
) -> Option<Vec<u8>> {
    let msg: DialectMessage = MavMessage::COMMAND_ACK(dialect::COMMAND_ACK_DATA {
        command: MavCmd::MAV_CMD_NAV_WAYPOINT,
        result: MavResult::MAV_RESULT_UNSUPPORTED,
        progress: 0,
        result_param2: 0,
        target_system: target.0,
        target_component: target.1,
    })
    .into();
    let mut bytes = enc.encode(&msg).ok()?;
    // MAVLink 2 header is 10 bytes; the payload holds at least command and result (3 bytes).
    if bytes.len() < 10 + 3 + 2 || bytes[0] != sightline_mavlink::frame::STX_V2 {
        return None;
    }
    let c = command.to_le_bytes();
    bytes[10] = c[0];
    bytes[11] = c[1];
    bytes[12] = result;
    let n = bytes.len();
    let crc = crc_x25(
        &bytes[1..n - 2],
        dialect::crc_extra(<dialect::COMMAND_ACK_DATA as mavlink::MessageData>::ID)?,
    );
    bytes[n - 2..].copy_from_slice(&crc.to_le_bytes());
    Some(bytes)
}

/// Encodes what the autopilot emits, with one sequence counter per sending component, as the
/// wiring of any link (UDP, TCP, in-process) needs it.
#[derive(Debug)]
pub struct OutEncoder {
    autopilot: FrameEncoder,
    camera: FrameEncoder,
}

impl Default for OutEncoder {
    fn default() -> Self {
        Self::new()
    }
}

impl OutEncoder {
    /// Encoders for the autopilot (1, 1) and the camera (1, 100).
    pub fn new() -> Self {
        Self {
            autopilot: FrameEncoder::new(SYSID, COMPID),
            camera: FrameEncoder::new(SYSID, CAMERA_COMPID),
        }
    }

    /// The frame bytes of `out`, or None if it cannot be encoded (logged).
    pub fn encode(&mut self, out: &Out) -> Option<Vec<u8>> {
        let r = match out {
            Out::Msg(m) => self.autopilot.encode(&m.clone().into()),
            Out::Camera(m) => self.camera.encode(&m.clone().into()),
            Out::Landmark(d) => self.camera.encode(&landmark_message(d)?),
            Out::RawCommandAck {
                command,
                result,
                target_system,
                target_component,
            } => {
                return raw_command_ack(
                    &mut self.autopilot,
                    *command,
                    *result,
                    (*target_system, *target_component),
                );
            }
        };
        match r {
            Ok(b) => Some(b),
            Err(e) => {
                tracing::warn!(error = %e, "message not encodable");
                None
            }
        }
    }
}

fn tum_line(t: &TruthSample) -> String {
    // FLU attitude: roll as FRD roll, pitch negated (FRD pitch up = FLU rotation about y down).
    let q = UnitQuaternion::from_euler_angles(t.roll_rad, -t.pitch_rad, t.yaw_rad);
    format!(
        "{:.6} {:.6} {:.6} {:.6} {:.9} {:.9} {:.9} {:.9}\n",
        t.time_us as f64 * 1e-6,
        t.p_world.x,
        t.p_world.y,
        t.p_world.z,
        q.i,
        q.j,
        q.k,
        q.w
    )
}

/// A datagram received on UDP endpoint `ep` from `from`.
#[derive(Clone)]
struct InDatagram {
    ep: usize,
    from: SocketAddr,
    bytes: Vec<u8>,
}

impl Datagram for InDatagram {
    fn bytes_mut(&mut self) -> &mut [u8] {
        &mut self.bytes
    }
}

/// What the endpoint tasks report to the main loop.
enum NetEvent {
    Datagram {
        ep: usize,
        from: SocketAddr,
        bytes: Vec<u8>,
    },
    TcpOpen {
        conn: u64,
        from: SocketAddr,
        tx: TcpTx,
    },
    TcpData {
        conn: u64,
        bytes: Vec<u8>,
    },
    TcpClosed {
        conn: u64,
    },
}

/// The two queues of a TCP client's writer: replies first, telemetry when there is room.
#[derive(Clone)]
struct TcpTx {
    replies: mpsc::UnboundedSender<Vec<u8>>,
    telemetry: mpsc::Sender<Vec<u8>>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
enum PeerKey {
    Udp { ep: usize, addr: SocketAddr },
    Tcp { conn: u64 },
}

struct Peer {
    key: PeerKey,
    decoder: FrameDecoder,
    last_heard: Instant,
    /// A udpout target: never evicted, never silenced.
    pinned: bool,
    silenced: bool,
    tcp: Option<TcpTx>,
}

/// Per-peer counters summarised in the log.
#[derive(Default)]
struct Counters {
    frames_out: u64,
    frames_in: u64,
    skipped_in: u64,
    forwarded: u64,
    unsigned_rejected: u64,
    skipped_since_log: u64,
    rejected_since_log: u64,
    last_log_s: f64,
}

struct Net {
    udp: Vec<Option<std::net::UdpSocket>>,
    peers: BTreeMap<usize, Peer>,
    next_channel: usize,
    routes: RouteTable,
    encoder: OutEncoder,
    signer: Option<Signer>,
    impair_in: Impairer<InDatagram>,
    impair_out: Impairer<(usize, Vec<u8>)>,
    c: Counters,
}

impl Net {
    fn channel_of(&self, key: PeerKey) -> Option<usize> {
        self.peers
            .iter()
            .find(|(_, p)| p.key == key)
            .map(|(i, _)| *i)
    }

    /// Adds a peer (evicting the longest-silent unpinned one when the table is full).
    fn add_peer(
        &mut self,
        ap: &mut Autopilot,
        key: PeerKey,
        pinned: bool,
        tcp: Option<TcpTx>,
    ) -> usize {
        if self.peers.len() >= MAX_PEERS
            && let Some(victim) = self
                .peers
                .iter()
                .filter(|(_, p)| !p.pinned)
                .min_by_key(|(i, p)| (p.last_heard, **i))
                .map(|(i, _)| *i)
        {
            tracing::info!(
                channel = victim,
                "peer table full: dropping the longest-silent peer"
            );
            self.remove_peer(ap, victim);
        }
        let ch = self.next_channel;
        self.next_channel += 1;
        self.peers.insert(
            ch,
            Peer {
                key,
                decoder: FrameDecoder::new(),
                last_heard: Instant::now(),
                pinned,
                silenced: false,
                tcp,
            },
        );
        ap.open_channel(ch);
        ch
    }

    fn remove_peer(&mut self, ap: &mut Autopilot, ch: usize) {
        self.peers.remove(&ch);
        self.routes.forget_channel(ch);
        ap.forget_channel(ch);
    }

    /// Queues bytes for one peer through the outgoing impairment (or sends them at once).
    fn send_bytes(&mut self, ch: usize, bytes: Vec<u8>, reply: bool, now_s: f64) {
        if self.impair_out.is_active() {
            // Replies and telemetry share the impaired path: a lossy link loses both.
            let _ = reply;
            self.impair_out.push((ch, bytes), now_s);
            return;
        }
        self.deliver(ch, &bytes, reply);
    }

    fn deliver(&mut self, ch: usize, bytes: &[u8], reply: bool) {
        let Some(p) = self.peers.get(&ch) else { return };
        let sent = match (&p.key, &p.tcp) {
            (PeerKey::Udp { ep, addr }, _) => self.udp[*ep]
                .as_ref()
                .is_some_and(|s| s.send_to(bytes, addr).is_ok()),
            (PeerKey::Tcp { .. }, Some(tx)) => {
                if reply {
                    tx.replies.send(bytes.to_vec()).is_ok()
                } else {
                    tx.telemetry.try_send(bytes.to_vec()).is_ok()
                }
            }
            (PeerKey::Tcp { .. }, None) => false,
        };
        if sent {
            self.c.frames_out += 1;
        }
    }

    /// Sends one autopilot output: `All` to every listening peer, `Peer(i)` to that one.
    fn send_out(&mut self, dest: Dest, out: &Out, reply: bool, now_s: f64) {
        let targets: Vec<usize> = match dest {
            Dest::All => self
                .peers
                .iter()
                .filter(|(_, p)| !p.silenced)
                .map(|(i, _)| *i)
                .collect(),
            Dest::Peer(i) => vec![i],
        };
        if targets.is_empty() {
            return;
        }
        // One encoding for every peer: one sequence per sending component, as ArduPilot
        // numbers a component's frames across its links.
        let Some(mut bytes) = self.encoder.encode(out) else {
            return;
        };
        if let Some(s) = &self.signer {
            bytes = s.sign(&bytes);
        }
        for ch in targets {
            self.send_bytes(ch, bytes.clone(), reply, now_s);
        }
    }

    fn flush_impaired(&mut self, now_s: f64) {
        for (ch, bytes) in self.impair_out.pop_due(now_s) {
            self.deliver(ch, &bytes, true);
        }
    }

    fn maybe_log(&mut self, now_s: f64) {
        if now_s - self.c.last_log_s < LOG_EVERY_S {
            return;
        }
        if self.c.skipped_since_log > 0 || self.c.rejected_since_log > 0 {
            tracing::info!(
                dropped_spans = self.c.skipped_since_log,
                unsigned_or_bad_signature = self.c.rejected_since_log,
                "bad input in the last {LOG_EVERY_S} s (garbage, bad CRC, truncated, unknown id)"
            );
        }
        self.c.skipped_since_log = 0;
        self.c.rejected_since_log = 0;
        self.c.last_log_s = now_s;
    }
}

async fn udp_reader(ep: usize, socket: tokio::net::UdpSocket, tx: mpsc::Sender<NetEvent>) {
    let mut buf = vec![0u8; 65536];
    loop {
        match socket.recv_from(&mut buf).await {
            Ok((n, from)) => {
                let ev = NetEvent::Datagram {
                    ep,
                    from,
                    bytes: buf[..n].to_vec(),
                };
                if tx.send(ev).await.is_err() {
                    return;
                }
            }
            // ICMP port-unreachable from a peer that went away shows up here on Linux.
            Err(e) => tracing::debug!(error = %e, "udp receive"),
        }
    }
}

async fn tcp_acceptor(
    listener: tokio::net::TcpListener,
    tx: mpsc::Sender<NetEvent>,
    next_conn: std::sync::Arc<std::sync::atomic::AtomicU64>,
) {
    loop {
        let Ok((stream, from)) = listener.accept().await else {
            continue;
        };
        let _ = stream.set_nodelay(true);
        let conn = next_conn.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let (mut rd, mut wr) = stream.into_split();
        let (rtx, mut rrx) = mpsc::unbounded_channel::<Vec<u8>>();
        let (ttx, mut trx) = mpsc::channel::<Vec<u8>>(TCP_TELEMETRY_QUEUE);
        tokio::spawn(async move {
            loop {
                let bytes = tokio::select! {
                    biased;
                    r = rrx.recv() => r,
                    t = trx.recv() => t,
                };
                let Some(bytes) = bytes else { return };
                if wr.write_all(&bytes).await.is_err() {
                    return;
                }
            }
        });
        let open = NetEvent::TcpOpen {
            conn,
            from,
            tx: TcpTx {
                replies: rtx,
                telemetry: ttx,
            },
        };
        if tx.send(open).await.is_err() {
            return;
        }
        let tx2 = tx.clone();
        tokio::spawn(async move {
            let mut buf = vec![0u8; 4096];
            loop {
                match rd.read(&mut buf).await {
                    Ok(0) | Err(_) => {
                        let _ = tx2.send(NetEvent::TcpClosed { conn }).await;
                        return;
                    }
                    Ok(n) => {
                        let ev = NetEvent::TcpData {
                            conn,
                            bytes: buf[..n].to_vec(),
                        };
                        if tx2.send(ev).await.is_err() {
                            return;
                        }
                    }
                }
            }
        });
    }
}

/// The target of a frame for routing: from the decoded message, or read from a command's raw
/// payload when it does not decode.
fn frame_target(f: &Frame) -> Option<(u8, Option<u8>)> {
    match &f.message {
        Ok(m) => m.target_system_id().map(|s| (s, m.target_component_id())),
        Err(_) => f
            .raw_command()
            .map(|c| (c.target_system, Some(c.target_component)))
            .or_else(|| {
                f.raw_mission_item()
                    .map(|i| (i.target_system, Some(i.target_component)))
            }),
    }
}

/// Runs the SITL until `shutdown` fires or `max_time_s` of virtual time has passed.
pub async fn run(config: SitlConfig, shutdown: CancellationToken) -> Result<RunReport, SitlError> {
    if config.endpoints.is_empty() {
        return Err(SitlError::NoEndpoint);
    }
    // Refused before any socket opens, so a bad list leaves nothing half-started.
    if let Some(e) = config
        .endpoints
        .iter()
        .find(|e| matches!(e, Endpoint::TcpOut(_) | Endpoint::Serial { .. }))
    {
        return Err(SitlError::UnsupportedEndpoint {
            endpoint: e.clone(),
        });
    }
    let speed = config.speed;
    let mut ap = Autopilot::new(
        config.world.clone(),
        config.seed,
        AutopilotOptions {
            ardupilot_exact: config.ardupilot_exact,
            speedup: speed.unwrap_or(0.0),
        },
    )?;
    if let Some(dir) = &config.save_frames {
        ap.camera_mut().save_frames(dir.clone())?;
    }
    if let Some(t) = config.odometry_reset_at_s {
        let mut f = ap.odometry_faults();
        f.reset_at_s = Some(t);
        ap.set_odometry_faults(f);
    }
    let (tx, mut rx) = mpsc::channel::<NetEvent>(1024);
    let mut net = Net {
        udp: Vec::new(),
        peers: BTreeMap::new(),
        next_channel: 0,
        routes: RouteTable::new(SYSID, &[COMPID, CAMERA_COMPID]),
        encoder: OutEncoder::new(),
        signer: config.signing_key.map(|k| Signer::new(k, 0)),
        impair_in: Impairer::new(config.impair_in, config.seed ^ 0x1111),
        impair_out: Impairer::new(config.impair_out, config.seed ^ 0x2222),
        c: Counters::default(),
    };
    let next_conn = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let mut tasks = Vec::new();
    for (ep, e) in config.endpoints.iter().enumerate() {
        let link_err = |op: &'static str| {
            move |source: std::io::Error| SitlError::Link {
                endpoint: e.to_string(),
                op,
                source,
            }
        };
        match e {
            Endpoint::UdpIn(_) | Endpoint::UdpOut(_) => {
                let bind: SocketAddr = match e {
                    Endpoint::UdpIn(a) => *a,
                    Endpoint::UdpOut(t) if t.is_ipv4() => SocketAddr::from(([0, 0, 0, 0], 0)),
                    _ => SocketAddr::from(([0u16; 8], 0)),
                };
                let s = std::net::UdpSocket::bind(bind).map_err(link_err("bind"))?;
                s.set_nonblocking(true)
                    .map_err(link_err("set_nonblocking"))?;
                let send = s.try_clone().map_err(link_err("clone"))?;
                let local = s.local_addr().map(|a| a.to_string()).unwrap_or_default();
                let sock = tokio::net::UdpSocket::from_std(s).map_err(link_err("register"))?;
                tasks.push(tokio::spawn(udp_reader(ep, sock, tx.clone())));
                net.udp.push(Some(send));
                tracing::info!(endpoint = %e, local = %local, "sitl endpoint open");
                if let Endpoint::UdpOut(target) = e {
                    net.add_peer(&mut ap, PeerKey::Udp { ep, addr: *target }, true, None);
                }
            }
            Endpoint::TcpIn(a) => {
                let l = tokio::net::TcpListener::bind(a)
                    .await
                    .map_err(link_err("bind"))?;
                let local = l.local_addr().map(|a| a.to_string()).unwrap_or_default();
                tracing::info!(endpoint = %e, local = %local, "sitl endpoint open");
                tasks.push(tokio::spawn(tcp_acceptor(l, tx.clone(), next_conn.clone())));
                net.udp.push(None);
            }
            Endpoint::TcpOut(_) | Endpoint::Serial { .. } => {
                return Err(SitlError::UnsupportedEndpoint {
                    endpoint: e.clone(),
                });
            }
        }
    }
    drop(tx);
    let mut truth_file = match &config.truth {
        Some(p) => Some(std::io::BufWriter::new(std::fs::File::create(p).map_err(
            |source| SitlError::Io {
                path: p.clone(),
                op: "create",
                source,
            },
        )?)),
        None => None,
    };
    let max_us = config
        .max_time_s
        .map(|s| (s * 1e6).min(u64::MAX as f64) as u64)
        .unwrap_or(u64::MAX);
    let start = Instant::now();
    let mut paced_origin_us = 0u64;
    let mut paced_origin_wall = start;
    let mut tcp_conns: BTreeMap<u64, usize> = BTreeMap::new();
    let mut last_silence_check = start;
    let mut blackout = config.blackout_s;
    loop {
        let now_s = start.elapsed().as_secs_f64();
        if let Some((at, len)) = blackout
            && now_s >= at
        {
            tracing::info!(seconds = len, "link blackout: every frame lost both ways");
            net.impair_in.blackout_until(at + len);
            net.impair_out.blackout_until(at + len);
            blackout = None;
        }
        // 1. Everything received so far (bounded per turn), in arrival order over all links.
        let mut handled = 0;
        while handled < 512 {
            let ev = match rx.try_recv() {
                Ok(ev) => ev,
                Err(_) => break,
            };
            handled += 1;
            match ev {
                NetEvent::Datagram { ep, from, bytes } => {
                    net.impair_in.push(InDatagram { ep, from, bytes }, now_s);
                }
                NetEvent::TcpOpen { conn, from, tx } => {
                    let ch = net.add_peer(&mut ap, PeerKey::Tcp { conn }, false, Some(tx));
                    tcp_conns.insert(conn, ch);
                    tracing::info!(%from, channel = ch, "tcp client connected");
                }
                NetEvent::TcpData { conn, bytes } => {
                    if let Some(&ch) = tcp_conns.get(&conn) {
                        receive(&mut net, &mut ap, ch, &bytes, false, now_s);
                    }
                }
                NetEvent::TcpClosed { conn } => {
                    if let Some(ch) = tcp_conns.remove(&conn) {
                        tracing::info!(channel = ch, "tcp client gone");
                        net.remove_peer(&mut ap, ch);
                    }
                }
            }
        }
        // Datagrams pass the incoming impairment (a bypass when none is configured).
        for InDatagram { ep, from, bytes } in net.impair_in.pop_due(now_s) {
            let bytes = &bytes[..];
            let key = PeerKey::Udp { ep, addr: from };
            match net.channel_of(key) {
                Some(ch) => receive(&mut net, &mut ap, ch, bytes, true, now_s),
                None => {
                    // A new address becomes a peer only with a frame whose CRC is good.
                    let mut dec = FrameDecoder::new();
                    let good = dec
                        .decode_datagram(bytes)
                        .iter()
                        .any(|e| matches!(e, DecodeEvent::Frame(_)));
                    if good {
                        let ch = net.add_peer(&mut ap, key, false, None);
                        tracing::info!(peer = %from, channel = ch, "new udp peer");
                        receive(&mut net, &mut ap, ch, bytes, true, now_s);
                    } else {
                        net.c.skipped_in += 1;
                        net.c.skipped_since_log += 1;
                    }
                }
            }
        }
        // 2. Replies to what was received go out before any telemetry.
        for (dest, o) in ap.take_out() {
            net.send_out(dest, &o, true, now_s);
        }
        for (dest, o) in ap.tick_link(now_s) {
            net.send_out(dest, &o, true, now_s);
        }
        // 3. Virtual time, telemetry.
        let target_us = match speed {
            Some(s) => {
                paced_origin_us + (paced_origin_wall.elapsed().as_secs_f64() * s * 1e6) as u64
            }
            None => ap.time_us() + 10_000,
        }
        .min(max_us);
        if target_us > ap.time_us() {
            let (out, truths) = ap.advance_to(target_us);
            for (dest, o) in &out {
                net.send_out(*dest, o, false, now_s);
            }
            if let Some(f) = truth_file.as_mut() {
                for t in &truths {
                    let _ = f.write_all(tum_line(t).as_bytes());
                }
            }
        }
        net.flush_impaired(now_s);
        // 4. Housekeeping: silent peers stop getting telemetry; bounded logging.
        if last_silence_check.elapsed() > Duration::from_millis(500) {
            last_silence_check = Instant::now();
            for (ch, p) in net.peers.iter_mut() {
                let silent = !p.pinned
                    && p.tcp.is_none()
                    && p.last_heard.elapsed().as_secs_f64() > PEER_SILENCE_S;
                if silent != p.silenced {
                    p.silenced = silent;
                    ap.set_channel_active(*ch, !silent);
                    tracing::info!(channel = ch, silent, "peer silence changed");
                }
            }
        }
        net.maybe_log(now_s);
        if ap.time_us() + super::sim::PHYSICS_DT_US > max_us {
            break;
        }
        // 5. Wait for traffic, the next slice of virtual time, or a delayed datagram.
        let mut wait = match speed {
            Some(_) => Duration::from_millis(1),
            None => Duration::ZERO,
        };
        for due in [net.impair_in.next_due_s(), net.impair_out.next_due_s()]
            .into_iter()
            .flatten()
        {
            wait = wait.min(Duration::from_secs_f64((due - now_s).max(0.0)));
        }
        if wait.is_zero() {
            if shutdown.is_cancelled() {
                break;
            }
            tokio::task::yield_now().await;
        } else {
            tokio::select! {
                _ = shutdown.cancelled() => break,
                _ = tokio::time::sleep(wait) => {}
            }
        }
        // Keep pacing exact after long stalls: never try to catch up more than 0.5 s of virtual
        // time at once (a suspended process should not fly a minute in one step).
        if let Some(s) = speed {
            let behind =
                paced_origin_us + (paced_origin_wall.elapsed().as_secs_f64() * s * 1e6) as u64;
            if behind > ap.time_us() + 500_000 {
                paced_origin_us = ap.time_us();
                paced_origin_wall = Instant::now();
            }
        }
    }
    for t in tasks {
        t.abort();
    }
    if let Some(mut f) = truth_file {
        let _ = f.flush();
    }
    Ok(RunReport {
        virtual_s: ap.time_us() as f64 * 1e-6,
        wall_s: start.elapsed().as_secs_f64(),
        frames_out: net.c.frames_out,
        frames_in: net.c.frames_in,
        skipped_in: net.c.skipped_in,
        forwarded: net.c.forwarded,
        unsigned_rejected: net.c.unsigned_rejected,
        impaired_lost: net.impair_in.lost + net.impair_out.lost,
    })
}

/// Decodes bytes from channel `ch`, checks signatures, routes each frame: to the autopilot
/// and/or to the other peers.
fn receive(net: &mut Net, ap: &mut Autopilot, ch: usize, bytes: &[u8], datagram: bool, now_s: f64) {
    let Some(p) = net.peers.get_mut(&ch) else {
        return;
    };
    p.last_heard = Instant::now();
    if p.silenced {
        p.silenced = false;
        ap.set_channel_active(ch, true);
    }
    let events = if datagram {
        p.decoder.decode_datagram(bytes)
    } else {
        p.decoder.push(bytes);
        p.decoder.drain_events()
    };
    let channels: Vec<usize> = net
        .peers
        .iter()
        .filter(|(_, p)| !p.silenced)
        .map(|(i, _)| *i)
        .collect();
    for ev in events {
        let f = match ev {
            DecodeEvent::Frame(f) => f,
            DecodeEvent::Skipped { .. } => {
                net.c.skipped_in += 1;
                net.c.skipped_since_log += 1;
                continue;
            }
        };
        if let Some(s) = &net.signer
            && !s.accept(&f, ch as u8)
        {
            net.c.unsigned_rejected += 1;
            net.c.rejected_since_log += 1;
            continue;
        }
        net.c.frames_in += 1;
        // SETUP_SIGNING as ArduPilot handles it: a key of zeros turns signing off, any other key
        // replaces the current one (with a key, only a correctly signed SETUP_SIGNING gets here).
        if let Ok(DialectMessage::Standard(MavMessage::SETUP_SIGNING(s))) = &f.message
            && (s.target_system == SYSID || s.target_system == 0)
        {
            if s.secret_key.iter().all(|b| *b == 0) {
                net.signer = None;
                tracing::info!("SETUP_SIGNING: signing off");
            } else {
                net.signer = Some(Signer::new(s.secret_key, 0));
                tracing::info!("SETUP_SIGNING: new key");
            }
            continue;
        }
        net.routes.learn(f.header.sysid, f.header.compid, ch);
        let decision = net.routes.decide(ch, frame_target(&f), &channels);
        if !decision.forward_to.is_empty() {
            let raw = f.to_bytes();
            for to in decision.forward_to {
                net.c.forwarded += 1;
                net.send_bytes(to, raw.clone(), true, now_s);
            }
        }
        if decision.handle_locally {
            ap.on_frame(Dest::Peer(ch), &f, now_s);
        }
    }
}

//! Links that carry MAVLink frames: one UDP socket serving several peers, and an in-memory pair.
//!
//! The mavlink crate's `udpin` answers only the last sender; a vehicle talking to a ground
//! station, a companion and scripts at once needs a peer table. Here every peer has its own
//! decoder (datagrams are decoded independently) and its own outgoing sequence numbers, as a
//! MAVLink channel per peer. Sending never blocks: UDP is lossy anyway, so a full socket buffer
//! drops the frame and counts it. Nothing here decides vehicle behaviour.

use super::dialect::DialectMessage;
pub use super::endpoint::{Endpoint, EndpointError};
use super::frame::{DecodeEvent, DecodeStats, Frame, FrameDecoder, FrameEncoder, FrameError};
use std::collections::BTreeMap;
use std::fmt;
use std::net::SocketAddr;
use tokio::net::UdpSocket;
use tokio::sync::mpsc;

/// Errors of the transport layer.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// A well-formed endpoint of a kind this link cannot serve (a UDP link given `tcp:`).
    #[error("endpoint {endpoint}: {reason}")]
    UnsupportedEndpoint {
        /// The endpoint given.
        endpoint: Endpoint,
        /// What this link serves instead.
        reason: &'static str,
    },
    /// A socket operation failed.
    #[error("{op} on {addr}: {source}")]
    Io {
        /// What was attempted.
        op: &'static str,
        /// The address involved.
        addr: String,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The message could not be framed.
    #[error(transparent)]
    Frame(#[from] FrameError),
    /// The other end of an in-memory link is gone.
    #[error("in-memory link closed")]
    Closed,
}

/// Identity of the peer a frame came from or goes to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum PeerId {
    /// A UDP peer, by its address.
    Udp(SocketAddr),
    /// The other end of an in-memory link.
    Memory,
}

impl fmt::Display for PeerId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Udp(a) => write!(f, "{a}"),
            Self::Memory => write!(f, "memory"),
        }
    }
}

/// What one received datagram held.
#[derive(Debug)]
pub struct Incoming {
    /// Who sent it.
    pub peer: PeerId,
    /// Frames and skipped spans, in stream order.
    pub events: Vec<DecodeEvent>,
}

impl Incoming {
    /// The valid frames only.
    pub fn frames(self) -> impl Iterator<Item = Frame> {
        self.events.into_iter().filter_map(|e| match e {
            DecodeEvent::Frame(f) => Some(*f),
            DecodeEvent::Skipped { .. } => None,
        })
    }
}

/// Counters of a link.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Datagrams received.
    pub datagrams_in: u64,
    /// Frames sent (one per peer for a broadcast).
    pub frames_out: u64,
    /// Frames dropped because the socket would have blocked or failed.
    pub frames_dropped: u64,
    /// Peers evicted because the table was full.
    pub peers_evicted: u64,
    /// Decoder counters summed over peers (evicted peers included).
    pub decode: DecodeStats,
}

fn add_stats(total: &mut DecodeStats, s: &DecodeStats) {
    total.frames += s.frames;
    total.undecodable += s.undecodable;
    total.garbage_bytes += s.garbage_bytes;
    total.bad_crc += s.bad_crc;
    total.truncated += s.truncated;
    total.unknown_message += s.unknown_message;
    total.incompatible_flags += s.incompatible_flags;
}

#[derive(Debug)]
struct UdpPeer {
    decoder: FrameDecoder,
    encoder: FrameEncoder,
    /// Value of the link's receive counter when this peer was last heard (for eviction order).
    last_heard: u64,
    /// The configured udpout target is never evicted.
    pinned: bool,
}

/// At most this many peers are remembered; the least recently heard one makes room.
pub const MAX_PEERS: usize = 32;

/// One UDP socket serving several peers (see the module docs).
#[derive(Debug)]
pub struct UdpLink {
    socket: UdpSocket,
    send_socket: std::net::UdpSocket,
    endpoint: Endpoint,
    sysid: u8,
    compid: u8,
    peers: BTreeMap<SocketAddr, UdpPeer>,
    recv_counter: u64,
    evicted_decode: DecodeStats,
    stats: LinkStats,
    buf: Vec<u8>,
}

impl UdpLink {
    /// Opens the socket for `endpoint`, sending as `sysid`/`compid` (inside a tokio runtime).
    pub async fn open(endpoint: Endpoint, sysid: u8, compid: u8) -> Result<Self, TransportError> {
        let (bind_addr, target) = match &endpoint {
            Endpoint::UdpIn(a) => (*a, None),
            Endpoint::UdpOut(t) if t.is_ipv4() => (SocketAddr::from(([0, 0, 0, 0], 0)), Some(*t)),
            Endpoint::UdpOut(t) => (SocketAddr::from(([0u16; 8], 0)), Some(*t)),
            other => {
                return Err(TransportError::UnsupportedEndpoint {
                    endpoint: other.clone(),
                    reason: "a UDP link serves udpin: and udpout: only",
                });
            }
        };
        let io_err = |op: &'static str| {
            move |source| TransportError::Io {
                op,
                addr: bind_addr.to_string(),
                source,
            }
        };
        let std_socket = std::net::UdpSocket::bind(bind_addr).map_err(io_err("bind"))?;
        std_socket
            .set_nonblocking(true)
            .map_err(io_err("set_nonblocking"))?;
        // Sends go through a plain non-blocking clone: they never wait, and unlike tokio's
        // `try_send_to` they do not depend on the reactor having seen the socket writable.
        let send_socket = std_socket.try_clone().map_err(io_err("try_clone"))?;
        let socket = UdpSocket::from_std(std_socket).map_err(io_err("register"))?;
        let mut link = Self {
            socket,
            send_socket,
            endpoint,
            sysid,
            compid,
            peers: BTreeMap::new(),
            recv_counter: 0,
            evicted_decode: DecodeStats::default(),
            stats: LinkStats::default(),
            buf: vec![0u8; 65536],
        };
        if let Some(target) = target {
            link.add_peer(target, true);
        }
        Ok(link)
    }

    /// The endpoint this link was opened with.
    pub fn endpoint(&self) -> &Endpoint {
        &self.endpoint
    }

    /// The local address of the socket (useful when bound to port 0).
    pub fn local_addr(&self) -> Result<SocketAddr, TransportError> {
        self.socket
            .local_addr()
            .map_err(|source| TransportError::Io {
                op: "local_addr",
                addr: self.endpoint.to_string(),
                source,
            })
    }

    /// Peers currently known, in address order.
    pub fn peers(&self) -> Vec<PeerId> {
        self.peers.keys().map(|a| PeerId::Udp(*a)).collect()
    }

    /// Counters so far.
    pub fn stats(&self) -> LinkStats {
        let mut s = self.stats;
        s.decode = self.evicted_decode;
        for p in self.peers.values() {
            add_stats(&mut s.decode, p.decoder.stats());
        }
        s
    }

    fn add_peer(&mut self, addr: SocketAddr, pinned: bool) {
        if self.peers.contains_key(&addr) {
            return;
        }
        if self.peers.len() >= MAX_PEERS {
            let oldest = self
                .peers
                .iter()
                .filter(|(_, p)| !p.pinned)
                .min_by_key(|(a, p)| (p.last_heard, **a))
                .map(|(a, _)| *a);
            if let Some(a) = oldest
                && let Some(p) = self.peers.remove(&a)
            {
                add_stats(&mut self.evicted_decode, p.decoder.stats());
                self.stats.peers_evicted += 1;
            }
        }
        self.peers.insert(
            addr,
            UdpPeer {
                decoder: FrameDecoder::new(),
                encoder: FrameEncoder::new(self.sysid, self.compid),
                last_heard: self.recv_counter,
                pinned,
            },
        );
    }

    /// Waits for the next datagram from any peer and decodes it. Cancel-safe.
    pub async fn recv(&mut self) -> Result<Incoming, TransportError> {
        let (n, from) = self
            .socket
            .recv_from(&mut self.buf)
            .await
            .map_err(|source| TransportError::Io {
                op: "recv_from",
                addr: self.endpoint.to_string(),
                source,
            })?;
        self.recv_counter += 1;
        self.stats.datagrams_in += 1;
        self.add_peer(from, false);
        let counter = self.recv_counter;
        let peer = self.peers.get_mut(&from).expect("peer just added");
        peer.last_heard = counter;
        let events = peer.decoder.decode_datagram(&self.buf[..n]);
        Ok(Incoming {
            peer: PeerId::Udp(from),
            events,
        })
    }

    /// Sends `msg` to every known peer. Returns how many peers it went to.
    pub fn broadcast(&mut self, msg: &DialectMessage) -> Result<usize, TransportError> {
        let addrs: Vec<SocketAddr> = self.peers.keys().copied().collect();
        let mut sent = 0;
        for a in addrs {
            if self.send_udp(a, msg)? {
                sent += 1;
            }
        }
        Ok(sent)
    }

    /// Sends `msg` to one peer (added to the table if new). Returns whether it left the socket.
    pub fn send_to(&mut self, peer: PeerId, msg: &DialectMessage) -> Result<bool, TransportError> {
        match peer {
            PeerId::Udp(a) => {
                self.add_peer(a, false);
                self.send_udp(a, msg)
            }
            PeerId::Memory => Ok(false),
        }
    }

    /// Sends raw bytes to one address (tests and fault injection).
    pub fn send_raw(&mut self, addr: SocketAddr, bytes: &[u8]) -> bool {
        self.send_socket.send_to(bytes, addr).is_ok()
    }

    fn send_udp(&mut self, addr: SocketAddr, msg: &DialectMessage) -> Result<bool, TransportError> {
        let peer = self.peers.get_mut(&addr).expect("caller adds the peer");
        let bytes = peer.encoder.encode(msg)?;
        match self.send_socket.send_to(&bytes, addr) {
            Ok(_) => {
                self.stats.frames_out += 1;
                Ok(true)
            }
            Err(e) => {
                tracing::debug!(peer = %addr, error = %e, "dropping outgoing frame");
                self.stats.frames_dropped += 1;
                Ok(false)
            }
        }
    }
}

/// What the SITL and the daemon need from a link, so their wiring runs the same over UDP and
/// over an in-memory pair.
pub trait Link {
    /// Waits for the next datagram. Cancel-safe.
    fn recv(
        &mut self,
    ) -> impl std::future::Future<Output = Result<Incoming, TransportError>> + Send;
    /// Sends to one peer; `Ok(false)` when the frame was dropped (UDP buffer full).
    fn send_to(&mut self, peer: PeerId, msg: &DialectMessage) -> Result<bool, TransportError>;
    /// Sends to every known peer; returns how many it went to.
    fn broadcast(&mut self, msg: &DialectMessage) -> Result<usize, TransportError>;
}

impl Link for UdpLink {
    fn recv(
        &mut self,
    ) -> impl std::future::Future<Output = Result<Incoming, TransportError>> + Send {
        UdpLink::recv(self)
    }
    fn send_to(&mut self, peer: PeerId, msg: &DialectMessage) -> Result<bool, TransportError> {
        UdpLink::send_to(self, peer, msg)
    }
    fn broadcast(&mut self, msg: &DialectMessage) -> Result<usize, TransportError> {
        UdpLink::broadcast(self, msg)
    }
}

impl Link for MemoryLink {
    fn recv(
        &mut self,
    ) -> impl std::future::Future<Output = Result<Incoming, TransportError>> + Send {
        MemoryLink::recv(self)
    }
    fn send_to(&mut self, peer: PeerId, msg: &DialectMessage) -> Result<bool, TransportError> {
        match peer {
            PeerId::Memory => self.send(msg).map(|()| true),
            PeerId::Udp(_) => Ok(false),
        }
    }
    fn broadcast(&mut self, msg: &DialectMessage) -> Result<usize, TransportError> {
        self.send(msg).map(|()| 1)
    }
}

/// One end of an in-memory link: datagrams of framed bytes over unbounded channels, so the
/// framing is exercised as on UDP. Usable without a runtime (`send`, `try_recv`) and with one.
#[derive(Debug)]
pub struct MemoryLink {
    tx: mpsc::UnboundedSender<Vec<u8>>,
    rx: mpsc::UnboundedReceiver<Vec<u8>>,
    encoder: FrameEncoder,
    decoder: FrameDecoder,
}

/// Two connected in-memory link ends, sending as `a` = (sysid, compid) and `b` respectively.
pub fn memory_pair(a: (u8, u8), b: (u8, u8)) -> (MemoryLink, MemoryLink) {
    let (tx_ab, rx_ab) = mpsc::unbounded_channel();
    let (tx_ba, rx_ba) = mpsc::unbounded_channel();
    (
        MemoryLink {
            tx: tx_ab,
            rx: rx_ba,
            encoder: FrameEncoder::new(a.0, a.1),
            decoder: FrameDecoder::new(),
        },
        MemoryLink {
            tx: tx_ba,
            rx: rx_ab,
            encoder: FrameEncoder::new(b.0, b.1),
            decoder: FrameDecoder::new(),
        },
    )
}

impl MemoryLink {
    /// Frames and sends `msg` to the other end.
    pub fn send(&mut self, msg: &DialectMessage) -> Result<(), TransportError> {
        let bytes = self.encoder.encode(msg)?;
        self.send_raw(bytes)
    }

    /// Sends raw bytes as one datagram (fault injection).
    pub fn send_raw(&mut self, bytes: Vec<u8>) -> Result<(), TransportError> {
        self.tx.send(bytes).map_err(|_| TransportError::Closed)
    }

    /// The next datagram if one is waiting.
    pub fn try_recv(&mut self) -> Option<Incoming> {
        let bytes = self.rx.try_recv().ok()?;
        Some(self.decode(&bytes))
    }

    /// Waits for the next datagram; `Err(Closed)` once the other end is dropped. Cancel-safe.
    pub async fn recv(&mut self) -> Result<Incoming, TransportError> {
        let bytes = self.rx.recv().await.ok_or(TransportError::Closed)?;
        Ok(self.decode(&bytes))
    }

    /// Decoder counters.
    pub fn decode_stats(&self) -> &DecodeStats {
        self.decoder.stats()
    }

    fn decode(&mut self, bytes: &[u8]) -> Incoming {
        Incoming {
            peer: PeerId::Memory,
            events: self.decoder.decode_datagram(bytes),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dialect::*;

    fn heartbeat(custom_mode: u32) -> DialectMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode,
            mavlink_version: 3,
            ..Default::default()
        })
        .into()
    }

    #[tokio::test]
    async fn a_udp_link_refuses_other_kinds_naming_the_endpoint() {
        let e = UdpLink::open("tcp:127.0.0.1:5760".parse().unwrap(), 1, 1)
            .await
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("tcp:127.0.0.1:5760") && e.contains("udpin"),
            "{e}"
        );
    }

    #[test]
    fn memory_pair_carries_frames_both_ways() {
        let (mut a, mut b) = memory_pair((1, 1), (255, 190));
        a.send(&heartbeat(3)).unwrap();
        a.send_raw(vec![0xFD, 1, 2, 3]).unwrap();
        b.send(&heartbeat(4)).unwrap();
        let got: Vec<Frame> = b.try_recv().unwrap().frames().collect();
        assert_eq!(got.len(), 1);
        assert_eq!((got[0].header.sysid, got[0].header.compid), (1, 1));
        assert_eq!(got[0].message.as_ref().unwrap(), &heartbeat(3));
        assert_eq!(b.try_recv().unwrap().frames().count(), 0);
        assert_eq!(b.decode_stats().truncated, 1);
        let back: Vec<Frame> = a.try_recv().unwrap().frames().collect();
        assert_eq!(back[0].header.sysid, 255);
        assert!(a.try_recv().is_none());
        drop(a);
        assert!(matches!(b.send(&heartbeat(0)), Err(TransportError::Closed)));
    }

    #[tokio::test]
    async fn udpin_answers_every_peer_with_its_own_sequence() {
        let mut vehicle = UdpLink::open("udpin:127.0.0.1:0".parse().unwrap(), 1, 1)
            .await
            .unwrap();
        let vehicle_addr = vehicle.local_addr().unwrap();
        assert_eq!(
            vehicle.broadcast(&heartbeat(0)).unwrap(),
            0,
            "nobody known yet"
        );
        let gcs = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let companion = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let mut enc = FrameEncoder::new(255, 190);
        for s in [&gcs, &companion] {
            s.send_to(&enc.encode(&heartbeat(9)).unwrap(), vehicle_addr)
                .await
                .unwrap();
            let inc = vehicle.recv().await.unwrap();
            assert_eq!(inc.peer, PeerId::Udp(s.local_addr().unwrap()));
            assert_eq!(inc.frames().count(), 1);
        }
        assert_eq!(vehicle.peers().len(), 2);
        assert_eq!(vehicle.broadcast(&heartbeat(1)).unwrap(), 2);
        vehicle
            .send_to(PeerId::Udp(companion.local_addr().unwrap()), &heartbeat(2))
            .unwrap();
        let mut buf = [0u8; 300];
        for (s, expect) in [(&gcs, vec![0u8]), (&companion, vec![0u8, 1])] {
            for seq in expect {
                let (n, from) = s.recv_from(&mut buf).await.unwrap();
                assert_eq!(from, vehicle_addr);
                let mut dec = FrameDecoder::new();
                let ev = dec.decode_datagram(&buf[..n]);
                let DecodeEvent::Frame(f) = &ev[0] else {
                    panic!("{ev:?}")
                };
                assert_eq!((f.header.sysid, f.header.compid, f.header.seq), (1, 1, seq));
            }
        }
        // Garbage from a peer is counted, not fatal.
        gcs.send_to(&[0xFD, 9, 0, 0, 0, 0, 0, 0, 0, 0, 1, 2], vehicle_addr)
            .await
            .unwrap();
        let inc = vehicle.recv().await.unwrap();
        assert_eq!(inc.frames().count(), 0);
        assert_eq!(vehicle.stats().decode.truncated, 1);
        assert_eq!(vehicle.stats().decode.frames, 2);
    }

    /// Answers every heartbeat with a heartbeat one mode higher, over any link.
    async fn echo_once<L: Link>(link: &mut L) -> Result<usize, TransportError> {
        let inc = link.recv().await?;
        let peer = inc.peer;
        let mut n = 0;
        for f in inc.frames() {
            if let Ok(DialectMessage::Standard(MavMessage::HEARTBEAT(h))) = f.message {
                link.send_to(peer, &heartbeat(h.custom_mode + 1))?;
                n += 1;
            }
        }
        Ok(n)
    }

    #[tokio::test]
    async fn the_same_wiring_runs_over_memory_and_udp() {
        let (mut vehicle, mut gcs) = memory_pair((1, 1), (255, 190));
        gcs.send(&heartbeat(4)).unwrap();
        assert_eq!(echo_once(&mut vehicle).await.unwrap(), 1);
        let reply: Vec<Frame> = gcs.recv().await.unwrap().frames().collect();
        assert_eq!(reply[0].message.as_ref().unwrap(), &heartbeat(5));

        let mut vehicle = UdpLink::open("udpin:127.0.0.1:0".parse().unwrap(), 1, 1)
            .await
            .unwrap();
        let addr = vehicle.local_addr().unwrap();
        let mut gcs = UdpLink::open(Endpoint::UdpOut(addr), 255, 190)
            .await
            .unwrap();
        assert_eq!(Link::broadcast(&mut gcs, &heartbeat(7)).unwrap(), 1);
        assert_eq!(echo_once(&mut vehicle).await.unwrap(), 1);
        let reply: Vec<Frame> = gcs.recv().await.unwrap().frames().collect();
        assert_eq!(reply[0].message.as_ref().unwrap(), &heartbeat(8));
        assert_eq!(reply[0].header.sysid, 1);
    }

    #[tokio::test]
    async fn a_full_peer_table_evicts_the_least_recently_heard_but_never_the_target() {
        let target = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let target_addr = target.local_addr().unwrap();
        let mut vehicle = UdpLink::open(Endpoint::UdpOut(target_addr), 1, 1)
            .await
            .unwrap();
        let addr = vehicle.local_addr().unwrap();
        let local = SocketAddr::from(([127, 0, 0, 1], addr.port()));
        let mut enc = FrameEncoder::new(255, 190);
        let mut clients = Vec::new();
        for _ in 0..MAX_PEERS {
            let c = UdpSocket::bind("127.0.0.1:0").await.unwrap();
            c.send_to(&enc.encode(&heartbeat(0)).unwrap(), local)
                .await
                .unwrap();
            vehicle.recv().await.unwrap();
            clients.push(c);
        }
        let peers = vehicle.peers();
        assert_eq!(peers.len(), MAX_PEERS);
        assert!(peers.contains(&PeerId::Udp(target_addr)));
        assert!(!peers.contains(&PeerId::Udp(clients[0].local_addr().unwrap())));
        assert!(peers.contains(&PeerId::Udp(clients[1].local_addr().unwrap())));
        assert_eq!(vehicle.stats().peers_evicted, 1);
        assert_eq!(
            vehicle.stats().decode.frames,
            MAX_PEERS as u64,
            "evicted peers still count"
        );
    }

    #[tokio::test]
    async fn udpout_sends_to_its_target_and_answers_it() {
        let client = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let client_addr = client.local_addr().unwrap();
        let mut vehicle = UdpLink::open(Endpoint::UdpOut(client_addr), 1, 1)
            .await
            .unwrap();
        assert_eq!(vehicle.broadcast(&heartbeat(5)).unwrap(), 1);
        let mut buf = [0u8; 300];
        let (n, from) = client.recv_from(&mut buf).await.unwrap();
        assert!(n > 10);
        let mut enc = FrameEncoder::new(255, 190);
        client
            .send_to(&enc.encode(&heartbeat(7)).unwrap(), from)
            .await
            .unwrap();
        let inc = vehicle.recv().await.unwrap();
        assert_eq!(inc.peer, PeerId::Udp(client_addr));
        assert_eq!(vehicle.peers(), vec![PeerId::Udp(client_addr)]);
    }
}

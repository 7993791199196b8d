//! `sightline run`: the daemon on a real link. The link task owns the socket, the session and
//! the tlog; the pipeline (smoother and planner) runs on its own thread
//! ([`PipelineThread`]), so a slow update or a plan never stalls the link or the heartbeat.
//! [`Runtime`] is the link task's state and its three events (frames in, a pipeline answer, a
//! tick); [`run`] only waits for them and sends what they return.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_util::sync::CancellationToken;

use super::DaemonError;
use super::config::DaemonConfig;
use super::engine::{Daemon, Framer, Out, load};
use super::pipeline::Output;
use super::pipeline_thread::{Answer, PipelineThread};
use super::session::SessionStats;
use super::tlog::TlogWriter;
use sightline_core::estimation::smoother::SmootherParams;
use sightline_core::perception::IdentificationMode;
use sightline_mavlink::frame::{DecodeEvent, FrameDecoder};
use sightline_mavlink::transport::{Endpoint, PeerId, UdpLink};

/// How to run.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// The configuration (its `link.connect` already overridden by `--connect`).
    pub config: DaemonConfig,
    /// Planner mode (the configuration's unless overridden).
    pub mode: IdentificationMode,
    /// Record every frame in and out.
    pub tlog: Option<PathBuf>,
    /// Decisions as JSON lines.
    pub json_log: Option<PathBuf>,
    /// Smoother parameters.
    pub smoother: SmootherParams,
}

/// What a run did.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RunSummary {
    /// Frames received with a good checksum.
    pub frames_in: u64,
    /// Frames sent.
    pub frames_out: u64,
    /// Byte spans the decoder dropped.
    pub skipped_in: u64,
    /// The session's counters.
    pub session: SessionStats,
    /// Decisions taken.
    pub decisions: u64,
}

enum Conn {
    Udp(UdpLink),
    Stream {
        reader: Box<dyn tokio::io::AsyncRead + Unpin + Send>,
        writer: Box<dyn tokio::io::AsyncWrite + Unpin + Send>,
        decoder: FrameDecoder,
        buf: Vec<u8>,
    },
}

fn link_err(endpoint: &str, e: impl std::fmt::Display) -> DaemonError {
    DaemonError::Link {
        endpoint: endpoint.to_string(),
        message: e.to_string(),
    }
}

impl Conn {
    /// Opens `connect` as the shared endpoint grammar parses it (`sightline_mavlink::endpoint`);
    /// a companion dials out or listens on UDP, dials TCP, or opens a serial port.
    async fn open(connect: &str) -> Result<Self, DaemonError> {
        let ep: Endpoint = connect.parse().map_err(|e| link_err(connect, e))?;
        match ep {
            Endpoint::UdpIn(_) | Endpoint::UdpOut(_) => {
                // The link's own encoder is unused: frames are encoded with our learned sysid.
                let l = UdpLink::open(ep, 0, 0)
                    .await
                    .map_err(|e| link_err(connect, e))?;
                Ok(Conn::Udp(l))
            }
            Endpoint::TcpOut(addr) => {
                let s = tokio::net::TcpStream::connect(addr)
                    .await
                    .map_err(|e| link_err(connect, e))?;
                s.set_nodelay(true).ok();
                let (r, w) = s.into_split();
                Ok(Self::stream(Box::new(r), Box::new(w)))
            }
            Endpoint::Serial { device, baud } => {
                let port = tokio_serial::SerialStream::open(&tokio_serial::new(&device, baud))
                    .map_err(|e| link_err(connect, e))?;
                let (r, w) = tokio::io::split(port);
                Ok(Self::stream(Box::new(r), Box::new(w)))
            }
            Endpoint::TcpIn(_) => Err(link_err(
                connect,
                "a companion dials its flight controller: use tcp:HOST:PORT, udpin:, udpout: or serial:",
            )),
        }
    }

    fn stream(
        reader: Box<dyn tokio::io::AsyncRead + Unpin + Send>,
        writer: Box<dyn tokio::io::AsyncWrite + Unpin + Send>,
    ) -> Self {
        let mut decoder = FrameDecoder::new();
        decoder.set_accept_v1(true);
        Conn::Stream {
            reader,
            writer,
            decoder,
            buf: vec![0u8; 4096],
        }
    }

    /// The next batch of decoded events. Cancel-safe.
    async fn recv(&mut self) -> Result<Vec<DecodeEvent>, DaemonError> {
        match self {
            Conn::Udp(l) => Ok(l.recv().await.map_err(|e| link_err("udp", e))?.events),
            Conn::Stream {
                reader,
                decoder,
                buf,
                ..
            } => {
                let n = reader.read(buf).await.map_err(|e| link_err("stream", e))?;
                if n == 0 {
                    return Err(link_err("stream", "closed by the other end"));
                }
                decoder.push(&buf[..n]);
                Ok(decoder.drain_events())
            }
        }
    }

    async fn send(&mut self, bytes: &[u8]) -> u64 {
        match self {
            Conn::Udp(l) => {
                let peers: Vec<SocketAddr> = l
                    .peers()
                    .into_iter()
                    .filter_map(|p| match p {
                        PeerId::Udp(a) => Some(a),
                        PeerId::Memory => None,
                    })
                    .collect();
                peers.iter().filter(|a| l.send_raw(**a, bytes)).count() as u64
            }
            Conn::Stream { writer, .. } => u64::from(writer.write_all(bytes).await.is_ok()),
        }
    }
}

fn epoch_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}

/// When an event happens: on the daemon's clock (what the session times with) and on the
/// tlog's (µs since the Unix epoch, as pymavlink expects).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Stamp {
    /// µs since the daemon started.
    pub now_us: u64,
    /// µs since the Unix epoch.
    pub tlog_us: u64,
}

/// The link task's state: the daemon with its pipeline thread, the framer, the logs, the
/// counters. Each event returns the frames to send.
pub struct Runtime {
    daemon: Daemon<PipelineThread>,
    framer: Framer,
    tlog: Option<TlogWriter>,
    json_log: Option<BufWriter<File>>,
    summary: RunSummary,
}

impl Runtime {
    /// Loads what `opts` names (library, survey), creates the logs, starts the pipeline thread.
    pub fn start(opts: &RunOptions) -> Result<Self, DaemonError> {
        let (session, pipeline) = load(&opts.config, opts.mode, opts.smoother.clone())?;
        tracing::info!(
            candidates = pipeline.planning_inputs().0.len(),
            "library loaded"
        );
        let tlog = opts.tlog.as_deref().map(TlogWriter::create).transpose()?;
        let json_log = match &opts.json_log {
            Some(p) => Some(BufWriter::new(File::create(p).map_err(|source| {
                DaemonError::Tlog {
                    path: p.display().to_string(),
                    source,
                }
            })?)),
            None => None,
        };
        Ok(Runtime {
            daemon: Daemon::new(session, PipelineThread::spawn(pipeline)?),
            framer: Framer::default(),
            tlog,
            json_log,
            summary: RunSummary {
                frames_in: 0,
                frames_out: 0,
                skipped_in: 0,
                session: SessionStats::default(),
                decisions: 0,
            },
        })
    }

    /// Decoded frames (and skipped spans) from the link.
    pub fn on_events(
        &mut self,
        at: Stamp,
        events: Vec<DecodeEvent>,
    ) -> Result<Vec<Vec<u8>>, DaemonError> {
        let mut outs = Vec::new();
        for ev in events {
            match ev {
                DecodeEvent::Frame(f) => {
                    self.summary.frames_in += 1;
                    if let Some(t) = self.tlog.as_mut() {
                        t.write(at.tlog_us, &f.to_bytes())?;
                    }
                    outs.extend(self.daemon.on_frame(at.now_us, &f));
                }
                DecodeEvent::Skipped { .. } => self.summary.skipped_in += 1,
            }
        }
        self.emit(at, outs, None)
    }

    /// The pipeline answered one input.
    pub fn on_answer(&mut self, at: Stamp, answer: Answer) -> Result<Vec<Vec<u8>>, DaemonError> {
        let outs = self.daemon.on_answers(at.now_us, answer.outputs);
        self.emit(at, outs, Some(answer.ms))
    }

    /// The timers.
    pub fn on_tick(&mut self, at: Stamp) -> Result<Vec<Vec<u8>>, DaemonError> {
        let outs = self.daemon.on_tick(at.now_us);
        self.emit(at, outs, None)
    }

    /// Waits (blocking, outside an async task) until the pipeline answered every input handed
    /// to it, answering in turn what follows: a driver on a recorded clock calls it after each
    /// event, so the pipeline sees what a live run's saw, in the same order.
    pub fn settle(&mut self, at: Stamp) -> Result<Vec<Vec<u8>>, DaemonError> {
        let mut frames = Vec::new();
        while self.daemon.host().in_flight() > 0 {
            let Some(answer) = self.daemon.host_mut().wait_answer() else {
                return Err(stopped());
            };
            frames.extend(self.on_answer(at, answer)?);
        }
        Ok(frames)
    }

    /// The pipeline's thread, whose answers the link task waits for.
    pub fn pipeline(&mut self) -> &mut PipelineThread {
        self.daemon.host_mut()
    }

    /// Counts `frames` sent.
    pub fn sent(&mut self, frames: u64) {
        self.summary.frames_out += frames;
    }

    /// Stops the pipeline thread, flushes the tlog, returns what the run did.
    pub fn finish(self) -> Result<RunSummary, DaemonError> {
        let Runtime {
            daemon,
            tlog,
            mut summary,
            ..
        } = self;
        let (session, host) = daemon.into_parts();
        let _ = host.join();
        if let Some(mut t) = tlog {
            t.flush()?;
        }
        summary.session = session.stats().clone();
        Ok(summary)
    }

    /// Frames the messages among `outs` (logging them) and logs the decisions (`plan_ms`: what
    /// the pipeline took on the input they answer).
    fn emit(
        &mut self,
        at: Stamp,
        outs: Vec<Out>,
        plan_ms: Option<f64>,
    ) -> Result<Vec<Vec<u8>>, DaemonError> {
        if self.daemon.host().stopped() {
            return Err(stopped());
        }
        let own = self.daemon.own();
        let mut frames = Vec::new();
        for o in outs {
            match o {
                Out::Send(m) => {
                    let b = self
                        .framer
                        .encode(own, &m)
                        .map_err(|e| link_err("encode", e))?;
                    if let Some(t) = self.tlog.as_mut() {
                        t.write(at.tlog_us, &b)?;
                    }
                    frames.push(b);
                }
                Out::Answer(Output::Decision(d)) => {
                    self.summary.decisions += 1;
                    if let Some(j) = self.json_log.as_mut() {
                        let line = serde_json::json!({"decision": d, "plan_ms": plan_ms});
                        let _ = writeln!(j, "{line}");
                        let _ = j.flush();
                    }
                }
                Out::Answer(_) => {}
            }
        }
        Ok(frames)
    }
}

fn stopped() -> DaemonError {
    link_err("pipeline thread", "stopped")
}

/// Runs the daemon until `shutdown` fires.
pub async fn run(opts: RunOptions, shutdown: CancellationToken) -> Result<RunSummary, DaemonError> {
    let mut rt = Runtime::start(&opts)?;
    let mut conn = Conn::open(&opts.config.link.connect).await?;
    tracing::info!(connect = %opts.config.link.connect, mode = ?opts.mode, "sightline daemon up");
    let start = Instant::now();
    let stamp = || Stamp {
        now_us: start.elapsed().as_micros() as u64,
        tlog_us: epoch_us(),
    };
    let mut tick = tokio::time::interval(Duration::from_millis(10));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        let frames = tokio::select! {
            _ = shutdown.cancelled() => break,
            r = conn.recv() => match r {
                Ok(events) => rt.on_events(stamp(), events)?,
                Err(e) => {
                    tracing::warn!(error = %e, "receive failed");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                    continue;
                }
            },
            Some(answer) = rt.pipeline().answer() => rt.on_answer(stamp(), answer)?,
            _ = tick.tick() => rt.on_tick(stamp())?,
        };
        for b in &frames {
            let n = conn.send(b).await;
            rt.sent(n);
        }
    }
    let summary = rt.finish()?;
    tracing::info!(
        frames_in = summary.frames_in,
        frames_out = summary.frames_out,
        decisions = summary.decisions,
        "sightline daemon stopped"
    );
    Ok(summary)
}

//! `sightline run`: the daemon on a real link. The link task owns the socket, the session and
//! the tlog; the pipeline (smoother and planner) runs on its own thread, fed in order through a
//! channel, so a slow update or a plan never stalls the link or the heartbeat.

use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::mpsc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_util::sync::CancellationToken;

use super::DaemonError;
use super::config::DaemonConfig;
use super::library::{load_library, planner_params};
use super::pipeline::{Input, Output, Pipeline};
use super::qgc_wpl;
use super::session::{Actions, Session, SessionStats};
use super::tlog::TlogWriter;
use sightline_core::estimation::smoother::SmootherParams;
use sightline_core::perception::IdentificationMode;
use sightline_mavlink::dialect::DialectMessage;
use sightline_mavlink::frame::{DecodeEvent, FrameDecoder, FrameEncoder};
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
    async fn open(connect: &str) -> Result<Self, DaemonError> {
        let (scheme, rest) = connect
            .split_once(':')
            .ok_or_else(|| link_err(connect, "expected udpin:, udpout:, tcp: or serial:"))?;
        let rest = rest.strip_prefix("//").unwrap_or(rest);
        match scheme {
            "udpin" | "udpout" => {
                let ep: Endpoint = connect.parse().map_err(|e| link_err(connect, e))?;
                // The link's own encoder is unused: frames are encoded with our learned sysid.
                let l = UdpLink::open(ep, 0, 0)
                    .await
                    .map_err(|e| link_err(connect, e))?;
                Ok(Conn::Udp(l))
            }
            "tcp" | "tcpout" => {
                let s = tokio::net::TcpStream::connect(rest)
                    .await
                    .map_err(|e| link_err(connect, e))?;
                s.set_nodelay(true).ok();
                let (r, w) = s.into_split();
                Ok(Self::stream(Box::new(r), Box::new(w)))
            }
            "serial" => {
                let (dev, baud) = rest
                    .rsplit_once(':')
                    .ok_or_else(|| link_err(connect, "expected serial:DEVICE:BAUD"))?;
                let baud: u32 = baud
                    .parse()
                    .map_err(|_| link_err(connect, format!("baud {baud:?} is not a number")))?;
                let port = tokio_serial::SerialStream::open(&tokio_serial::new(dev, baud))
                    .map_err(|e| link_err(connect, e))?;
                let (r, w) = tokio::io::split(port);
                Ok(Self::stream(Box::new(r), Box::new(w)))
            }
            other => Err(link_err(
                connect,
                format!("unknown scheme {other:?} (udpin, udpout, tcp, serial)"),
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

/// Runs the daemon until `shutdown` fires.
pub async fn run(opts: RunOptions, shutdown: CancellationToken) -> Result<RunSummary, DaemonError> {
    let cfg = &opts.config;
    let candidates = load_library(&cfg.resolve(&cfg.planning.library))?;
    let params = planner_params(cfg, opts.mode)?;
    let survey = match &cfg.survey.mission {
        Some(p) => Some(qgc_wpl::load(&cfg.resolve(p))?),
        None => None,
    };
    let mut tlog = opts.tlog.as_deref().map(TlogWriter::create).transpose()?;
    let mut json_log = match &opts.json_log {
        Some(p) => Some(std::io::BufWriter::new(std::fs::File::create(p).map_err(
            |source| DaemonError::Tlog {
                path: p.display().to_string(),
                source,
            },
        )?)),
        None => None,
    };
    let mut conn = Conn::open(&cfg.link.connect).await?;
    tracing::info!(connect = %cfg.link.connect, mode = ?opts.mode, candidates = candidates.len(), "sightline daemon up");
    let mut session = Session::new(cfg.clone(), survey);

    // The pipeline's thread: inputs in order, outputs back with the wall time each took.
    let (in_tx, in_rx) = mpsc::channel::<Input>();
    let (out_tx, mut out_rx) = tokio::sync::mpsc::unbounded_channel::<(Output, f64)>();
    let mut pipeline = Pipeline::new(cfg, candidates, params, opts.smoother.clone());
    let worker = std::thread::Builder::new()
        .name("sightline-pipeline".into())
        .spawn(move || {
            for input in in_rx {
                let t0 = Instant::now();
                let outs = pipeline.handle(input);
                let ms = t0.elapsed().as_secs_f64() * 1e3;
                for o in outs {
                    if out_tx.send((o, ms)).is_err() {
                        return;
                    }
                }
            }
        })
        .map_err(|e| link_err("pipeline thread", e))?;

    let start = Instant::now();
    let now_us = || start.elapsed().as_micros() as u64;
    let mut enc: Option<FrameEncoder> = None;
    let mut summary = RunSummary {
        frames_in: 0,
        frames_out: 0,
        skipped_in: 0,
        session: SessionStats::default(),
        decisions: 0,
    };
    let mut tick = tokio::time::interval(Duration::from_millis(10));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    loop {
        let actions: Actions = tokio::select! {
            _ = shutdown.cancelled() => break,
            r = conn.recv() => {
                let events = match r {
                    Ok(e) => e,
                    Err(e) => {
                        tracing::warn!(error = %e, "receive failed");
                        tokio::time::sleep(Duration::from_millis(100)).await;
                        continue;
                    }
                };
                let mut all = Actions::default();
                for ev in events {
                    match ev {
                        DecodeEvent::Frame(f) => {
                            summary.frames_in += 1;
                            if let Some(t) = tlog.as_mut() {
                                t.write(epoch_us(), &f.to_bytes())?;
                            }
                            let a = session.on_frame(&f, now_us());
                            all.send.extend(a.send);
                            all.inputs.extend(a.inputs);
                        }
                        DecodeEvent::Skipped { .. } => summary.skipped_in += 1,
                    }
                }
                all
            }
            Some((out, ms)) = out_rx.recv() => {
                if let Output::Decision(d) = &out {
                    summary.decisions += 1;
                    if let Some(j) = json_log.as_mut() {
                        let line = serde_json::json!({"decision": d, "plan_ms": ms});
                        let _ = writeln!(j, "{line}");
                        let _ = j.flush();
                    }
                }
                session.on_output(&out, now_us())
            }
            _ = tick.tick() => session.on_tick(now_us()),
        };
        for i in actions.inputs {
            if in_tx.send(i).is_err() {
                return Err(link_err("pipeline thread", "stopped"));
            }
        }
        let (sys, comp) = session.own();
        if enc
            .as_ref()
            .is_some_and(|e| (e.sysid(), e.compid()) != (sys, comp))
        {
            enc = None;
        }
        let e = enc.get_or_insert_with(|| FrameEncoder::new(sys, comp));
        for m in &actions.send {
            send_one(&mut conn, e, m, &mut tlog, &mut summary).await?;
        }
    }
    drop(in_tx);
    let _ = worker.join();
    if let Some(t) = tlog.as_mut() {
        t.flush()?;
    }
    summary.session = session.stats().clone();
    tracing::info!(
        frames_in = summary.frames_in,
        frames_out = summary.frames_out,
        decisions = summary.decisions,
        "sightline daemon stopped"
    );
    Ok(summary)
}

async fn send_one(
    conn: &mut Conn,
    enc: &mut FrameEncoder,
    m: &DialectMessage,
    tlog: &mut Option<TlogWriter>,
    summary: &mut RunSummary,
) -> Result<(), DaemonError> {
    let b = enc.encode(m).map_err(|e| link_err("encode", e))?;
    if let Some(t) = tlog.as_mut() {
        t.write(epoch_us(), &b)?;
    }
    summary.frames_out += conn.send(&b).await;
    Ok(())
}

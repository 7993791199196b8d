//! The daemon as one I/O-free state machine: the [`Session`] (the MAVLink side) and the
//! [`Pipeline`] (estimation and planning) wired together. Frames and the clock go in; messages
//! to send and the pipeline's answers come out. The feedback between the two — session →
//! inputs → pipeline → outputs → session → more inputs … — is written here once, and every
//! driver runs it: `sightline run` (the pipeline on its own thread), the demo and the soak (on a
//! virtual clock), `sightline replay` and the fuzz harness.

use std::collections::VecDeque;

use sightline_core::estimation::smoother::SmootherParams;
use sightline_core::perception::IdentificationMode;
use sightline_mavlink::dialect::DialectMessage;
use sightline_mavlink::frame::{Frame, FrameEncoder, FrameError};

use super::DaemonError;
use super::config::DaemonConfig;
use super::library::{load_library, planner_params};
use super::pipeline::{Input, Output, Pipeline};
use super::qgc_wpl;
use super::session::{Actions, Session, SessionStats};

/// What the daemon does in answer to a frame, a tick or the pipeline, in the order it happened.
#[derive(Clone, Debug, PartialEq)]
pub enum Out {
    /// A message to send, framed with [`Daemon::own`]'s ids.
    Send(DialectMessage),
    /// An answer of the pipeline, after the session took it (for logs and reports).
    Answer(Output),
}

/// Where the pipeline runs. Inline (the [`Pipeline`] itself, or a wrapper that times it) it
/// answers each input at once; on another thread it answers later, and the driver hands those
/// answers to [`Daemon::on_answers`]. Either way the pipeline sees the inputs in the order the
/// session produced them, which is what its answers depend on.
pub trait PipelineHost {
    /// Hands `input` to the pipeline; returns its outputs when it answers at once.
    fn submit(&mut self, input: Input) -> Vec<Output>;
}

impl PipelineHost for Pipeline {
    fn submit(&mut self, input: Input) -> Vec<Output> {
        self.handle(input)
    }
}

/// The session and the pipeline `cfg` describes: its candidate library, the planner's
/// parameters for `mode` and its survey mission, read from their files.
pub fn load(
    cfg: &DaemonConfig,
    mode: IdentificationMode,
    smoother: SmootherParams,
) -> Result<(Session, Pipeline), DaemonError> {
    let candidates = load_library(&cfg.resolve(&cfg.planning.library))?;
    let params = planner_params(cfg, mode)?;
    let survey = match &cfg.survey.mission {
        Some(p) => Some(qgc_wpl::load(&cfg.resolve(p))?),
        None => None,
    };
    let pipeline = Pipeline::new(cfg, candidates, params, smoother);
    Ok((Session::new(cfg.clone(), survey), pipeline))
}

/// The daemon: the session and a host running the pipeline.
pub struct Daemon<H = Pipeline> {
    session: Session,
    host: H,
}

impl Daemon<Pipeline> {
    /// The daemon `cfg` describes (see [`load`]), its pipeline inline.
    pub fn from_config(
        cfg: &DaemonConfig,
        mode: IdentificationMode,
        smoother: SmootherParams,
    ) -> Result<Self, DaemonError> {
        let (session, pipeline) = load(cfg, mode, smoother)?;
        Ok(Daemon::new(session, pipeline))
    }

    /// The pipeline (the map, the last plan).
    pub fn pipeline(&self) -> &Pipeline {
        &self.host
    }

    /// The pipeline, mutably (marginals for reports).
    pub fn pipeline_mut(&mut self) -> &mut Pipeline {
        &mut self.host
    }
}

impl<H: PipelineHost> Daemon<H> {
    /// Wires `session` to the pipeline in `host`.
    pub fn new(session: Session, host: H) -> Self {
        Daemon { session, host }
    }

    /// Handles one received frame at `now_us` (the daemon's clock).
    pub fn on_frame(&mut self, now_us: u64, frame: &Frame) -> Vec<Out> {
        let a = self.session.on_frame(frame, now_us);
        self.run(now_us, a, Vec::new())
    }

    /// Advances the timers to `now_us`.
    pub fn on_tick(&mut self, now_us: u64) -> Vec<Out> {
        let a = self.session.on_tick(now_us);
        self.run(now_us, a, Vec::new())
    }

    /// Outputs a host on another thread answered, in the order it answered them.
    pub fn on_answers(&mut self, now_us: u64, outputs: Vec<Output>) -> Vec<Out> {
        let mut out = Vec::new();
        let mut pending = VecDeque::new();
        for o in outputs {
            self.take(now_us, o, &mut pending, &mut out);
        }
        self.drain(now_us, pending, out)
    }

    /// The session's actions: its messages out, its inputs through the pipeline until nothing
    /// more follows.
    fn run(&mut self, now_us: u64, a: Actions, mut out: Vec<Out>) -> Vec<Out> {
        out.extend(a.send.into_iter().map(Out::Send));
        self.drain(now_us, a.inputs.into(), out)
    }

    /// Inputs are handled first in, first out — the order a pipeline on its own thread sees
    /// them in — including those the session returns for an output, at any depth.
    fn drain(&mut self, now_us: u64, mut pending: VecDeque<Input>, mut out: Vec<Out>) -> Vec<Out> {
        while let Some(input) = pending.pop_front() {
            for o in self.host.submit(input) {
                self.take(now_us, o, &mut pending, &mut out);
            }
        }
        out
    }

    /// One output through the session: its answer, the messages it sends, the inputs it
    /// queues.
    fn take(&mut self, now_us: u64, o: Output, pending: &mut VecDeque<Input>, out: &mut Vec<Out>) {
        let a = self.session.on_output(&o, now_us);
        out.push(Out::Answer(o));
        out.extend(a.send.into_iter().map(Out::Send));
        pending.extend(a.inputs);
    }

    /// Our (sysid, compid), to frame what we send (see [`Session::own`]).
    pub fn own(&self) -> (u8, u8) {
        self.session.own()
    }

    /// The session's counters.
    pub fn stats(&self) -> &SessionStats {
        self.session.stats()
    }

    /// The session.
    pub fn session(&self) -> &Session {
        &self.session
    }

    /// The session, mutably (a soak restarts the survey).
    pub fn session_mut(&mut self) -> &mut Session {
        &mut self.session
    }

    /// The pipeline's host.
    pub fn host(&self) -> &H {
        &self.host
    }

    /// The pipeline's host, mutably.
    pub fn host_mut(&mut self) -> &mut H {
        &mut self.host
    }

    /// The two halves (a soak measures what each holds).
    pub fn into_parts(self) -> (Session, H) {
        (self.session, self.host)
    }
}

/// Frames the daemon's messages with its ids as they are when sent (the autopilot's sysid once
/// heard), the sequence number starting again when they change.
#[derive(Default)]
pub struct Framer {
    enc: Option<FrameEncoder>,
}

impl Framer {
    /// `m` as a frame from `own`.
    pub fn encode(&mut self, own: (u8, u8), m: &DialectMessage) -> Result<Vec<u8>, FrameError> {
        if self
            .enc
            .as_ref()
            .is_some_and(|e| (e.sysid(), e.compid()) != own)
        {
            self.enc = None;
        }
        self.enc
            .get_or_insert_with(|| FrameEncoder::new(own.0, own.1))
            .encode(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pipeline::Upload;
    use sightline_mavlink::adapter::Waypoint;

    /// A pipeline that answers every input with an upload the session cannot start (no origin
    /// yet), so each answer makes the session queue an `UploadDone` that is answered the same
    /// way: a chain of feedback as deep as `depth`.
    struct Echo {
        depth: u64,
        seen: Vec<Input>,
    }

    impl PipelineHost for Echo {
        fn submit(&mut self, input: Input) -> Vec<Output> {
            self.seen.push(input.clone());
            let next = self.seen.len() as u64;
            if next > self.depth {
                return Vec::new();
            }
            vec![Output::Upload(Upload {
                revision: next,
                waypoints: vec![Waypoint::at(nalgebra::Vector3::zeros())],
                first: 0,
                reason: crate::pipeline::UploadReason::Decision,
            })]
        }
    }

    fn heartbeat_frame() -> Frame {
        use sightline_mavlink::dialect::{
            HEARTBEAT_DATA, MavAutopilot, MavMessage, MavModeFlag, MavState, MavType,
        };
        let hb: DialectMessage = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
        .into();
        let bytes = FrameEncoder::new(1, 1).encode(&hb).unwrap();
        let mut dec = sightline_mavlink::frame::FrameDecoder::new();
        match dec.decode_datagram(&bytes).pop() {
            Some(sightline_mavlink::frame::DecodeEvent::Frame(f)) => *f,
            other => panic!("{other:?}"),
        }
    }

    /// Every input an output makes the session return reaches the pipeline, however deep the
    /// chain (the demo once dropped the third level).
    #[test]
    fn feedback_reaches_the_pipeline_at_any_depth() {
        let session = Session::new(DaemonConfig::default(), None);
        let mut d = Daemon::new(
            session,
            Echo {
                depth: 4,
                seen: Vec::new(),
            },
        );
        d.on_frame(0, &heartbeat_frame());
        // The chain starts from an answer, as a threaded host delivers them.
        let first = Output::Upload(Upload {
            revision: 100,
            waypoints: Vec::new(),
            first: 0,
            reason: crate::pipeline::UploadReason::Decision,
        });
        let out = d.on_answers(0, vec![first]);
        let revisions: Vec<u64> = d
            .host()
            .seen
            .iter()
            .map(|i| match i {
                Input::UploadDone {
                    revision,
                    ok: false,
                } => *revision,
                other => panic!("{other:?}"),
            })
            .collect();
        assert_eq!(revisions, [100, 1, 2, 3, 4]);
        let answers = out.iter().filter(|o| matches!(o, Out::Answer(_))).count();
        assert_eq!(answers, 5, "{out:?}");
        let warnings = out.iter().filter(|o| matches!(o, Out::Send(_))).count();
        assert_eq!(warnings, 5, "one 'no origin' STATUSTEXT per refused upload");
    }
}

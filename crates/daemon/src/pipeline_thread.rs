//! The pipeline on its own thread, so a slow smoother update or a plan never stalls the link or
//! the heartbeat: inputs go in through a channel in the order the session produced them, and
//! each comes back answered, with the wall time it took, for [`Daemon::on_answers`].
//!
//! [`Daemon::on_answers`]: super::engine::Daemon::on_answers

use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::Instant;

use super::DaemonError;
use super::engine::PipelineHost;
use super::pipeline::{Input, Output, Pipeline};

/// The pipeline's answer to one input.
#[derive(Debug)]
pub struct Answer {
    /// Its outputs, in order (often none).
    pub outputs: Vec<Output>,
    /// Wall time the pipeline took on it (ms).
    pub ms: f64,
}

/// The host: the channel to the pipeline's thread and back.
pub struct PipelineThread {
    inputs: Option<mpsc::Sender<Input>>,
    answers: tokio::sync::mpsc::UnboundedReceiver<Answer>,
    worker: Option<JoinHandle<Pipeline>>,
    in_flight: usize,
    stopped: bool,
}

impl PipelineThread {
    /// Moves `pipeline` onto a thread of its own.
    pub fn spawn(mut pipeline: Pipeline) -> Result<Self, DaemonError> {
        let (in_tx, in_rx) = mpsc::channel::<Input>();
        let (out_tx, out_rx) = tokio::sync::mpsc::unbounded_channel::<Answer>();
        let worker = std::thread::Builder::new()
            .name("sightline-pipeline".into())
            .spawn(move || {
                for input in in_rx {
                    let t0 = Instant::now();
                    let outputs = pipeline.handle(input);
                    let ms = t0.elapsed().as_secs_f64() * 1e3;
                    if out_tx.send(Answer { outputs, ms }).is_err() {
                        break;
                    }
                }
                pipeline
            })
            .map_err(|e| DaemonError::Link {
                endpoint: "pipeline thread".into(),
                message: e.to_string(),
            })?;
        Ok(PipelineThread {
            inputs: Some(in_tx),
            answers: out_rx,
            worker: Some(worker),
            in_flight: 0,
            stopped: false,
        })
    }

    /// The next answer; `None` once the thread stopped. Cancel-safe (for `tokio::select!`).
    pub async fn answer(&mut self) -> Option<Answer> {
        let a = self.answers.recv().await;
        self.count(a.is_some());
        a
    }

    /// The next answer, blocking the calling thread (not for use inside an async task): a
    /// driver on a recorded clock waits for each input to be answered before the next frame.
    pub fn wait_answer(&mut self) -> Option<Answer> {
        let a = self.answers.blocking_recv();
        self.count(a.is_some());
        a
    }

    fn count(&mut self, answered: bool) {
        if answered {
            self.in_flight = self.in_flight.saturating_sub(1);
        } else {
            self.stopped = true;
        }
    }

    /// Inputs handed over and not answered yet.
    pub fn in_flight(&self) -> usize {
        self.in_flight
    }

    /// Whether the thread stopped (it panicked): the daemon cannot go on.
    pub fn stopped(&self) -> bool {
        self.stopped
    }

    /// Lets the thread finish the inputs it has and hands the pipeline back; `None` when it
    /// panicked.
    pub fn join(mut self) -> Option<Pipeline> {
        self.inputs = None;
        self.worker.take()?.join().ok()
    }
}

impl PipelineHost for PipelineThread {
    /// Hands `input` over; its outputs come back through [`PipelineThread::answer`].
    fn submit(&mut self, input: Input) -> Vec<Output> {
        match &self.inputs {
            Some(tx) if tx.send(input).is_ok() => self.in_flight += 1,
            _ => self.stopped = true,
        }
        Vec::new()
    }
}

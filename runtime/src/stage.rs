//! The loop every stage process runs: wake on input events (or a tick), process, count, time,
//! heartbeat; stop on SIGINT/SIGTERM.

use core::time::Duration;
use std::time::Instant;

use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use swarm_schemas::StageStatus;

use crate::{ipc, topics, LatencyHistogram, Publisher, Runtime, RuntimeError};

/// Why a stage woke up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Event {
    /// Input `i` (index into the listeners given to [`Stage::run`]) has new messages.
    Input(usize),
    /// The periodic tick elapsed.
    Tick,
    /// The instant the stage asked for in [`StageCounters::wake_at`] has come.
    Deadline,
}

/// What the stage wants after handling an event.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Keep running.
    Continue,
    /// Stop the loop.
    Stop,
}

/// Why [`Stage::run`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// SIGINT or SIGTERM.
    Signal,
    /// The stage returned [`Flow::Stop`].
    Requested,
}

/// Counters a stage updates while it works; published with every heartbeat.
#[derive(Clone, Default)]
pub struct StageCounters {
    /// Messages received.
    pub messages_in: u64,
    /// Messages published.
    pub messages_out: u64,
    /// Inputs dropped.
    pub dropped: u64,
    /// Inputs rejected as invalid.
    pub rejected: u64,
    /// Stage-specific counters (see [`StageStatus::counters`]).
    pub counters: [u64; 8],
    /// Processing latency.
    pub latency: LatencyHistogram,
    /// Set by the stage to be woken with [`Event::Deadline`] at that instant (cleared when it
    /// fires): a computed timeout, not a poll.
    pub wake_at: Option<Instant>,
}

impl StageCounters {
    /// Records one processed input that started at `start`.
    pub fn processed(&mut self, start: Instant) {
        self.latency.record(start.elapsed().as_nanos() as u64);
    }

    /// Records one message published for an input that started at `start`.
    pub fn published(&mut self, start: Instant) {
        self.messages_out += 1;
        self.processed(start);
    }
}

/// A stage process: its runtime node, heartbeat publisher and counters.
pub struct Stage {
    runtime: Runtime,
    name: String,
    status: Publisher<StageStatus>,
    counters: StageCounters,
    beat: u32,
    started: Instant,
}

/// Heartbeat period; the supervisor declares a stage hung after several missed beats.
pub const HEARTBEAT: Duration = Duration::from_millis(200);

impl Stage {
    /// A stage named `name` in the runtime instance given by the environment.
    pub fn new(name: &str) -> Result<Self, RuntimeError> {
        let runtime = Runtime::from_env(name)?;
        let status = runtime.publisher::<StageStatus>(&topics::status(name))?;
        Ok(Self { runtime, name: name.to_string(), status, counters: StageCounters::default(), beat: 0, started: Instant::now() })
    }

    /// The runtime node, to create publishers and subscribers.
    pub fn runtime(&self) -> &Runtime {
        &self.runtime
    }

    /// Stage name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The counters, for stages that run their own loop.
    pub fn counters_mut(&mut self) -> &mut StageCounters {
        &mut self.counters
    }

    /// True once SIGINT or SIGTERM arrived (for stages that run their own loop).
    pub fn termination_requested(&self) -> bool {
        self.runtime.node().wait(Duration::ZERO).is_err()
    }

    /// Publishes a heartbeat with the current counters now.
    pub fn heartbeat(&mut self) -> Result<(), RuntimeError> {
        publish_status(&self.status, &self.name, &mut self.beat, self.started, &self.counters)
    }

    /// Runs until a signal, [`Flow::Stop`] or an error from `on` (returned): `on` is called with [`Event::Input`]`(i)` when
    /// `inputs[i]` woke (its events are consumed first), with [`Event::Tick`] every `tick`, and
    /// with [`Event::Deadline`] at the instant it set in [`StageCounters::wake_at`].
    pub fn run(
        &mut self,
        inputs: &[&Listener<ipc::Service>],
        tick: Option<Duration>,
        mut on: impl FnMut(Event, &mut StageCounters) -> Result<Flow, RuntimeError>,
    ) -> Result<StopReason, RuntimeError> {
        let waitset = WaitSetBuilder::new().create::<ipc::Service>().map_err(ipc("create waitset"))?;
        let mut guards = Vec::with_capacity(inputs.len());
        for l in inputs {
            guards.push(waitset.attach_notification(*l).map_err(ipc("attach input"))?);
        }
        let heartbeat = waitset.attach_interval(HEARTBEAT).map_err(ipc("attach heartbeat"))?;
        let ticker = match tick {
            Some(period) => Some(waitset.attach_interval(period).map_err(ipc("attach tick"))?),
            None => None,
        };
        self.heartbeat()?;
        let (status, name, beat, started, counters) =
            (&self.status, &self.name, &mut self.beat, self.started, &mut self.counters);
        let mut stopped = false;
        let mut failure = None;
        let result = loop {
            let timeout = counters.wake_at.map_or(Duration::from_secs(3600), |t| t.saturating_duration_since(Instant::now()));
            let r = waitset.wait_and_process_once_with_timeout(
                |id| {
                    for (i, g) in guards.iter().enumerate() {
                        if id.has_event_from(g) {
                            let _ = inputs[i].try_wait(|_| {});
                            if !proceed(on(Event::Input(i), counters), &mut stopped, &mut failure) {
                                return CallbackProgression::Stop;
                            }
                        }
                    }
                    if ticker.as_ref().is_some_and(|t| id.has_event_from(t))
                        && !proceed(on(Event::Tick, counters), &mut stopped, &mut failure)
                    {
                        return CallbackProgression::Stop;
                    }
                    if id.has_event_from(&heartbeat) {
                        if let Err(e) = publish_status(status, name, beat, started, counters) {
                            failure = Some(e);
                            return CallbackProgression::Stop;
                        }
                    }
                    CallbackProgression::Continue
                },
                timeout,
            );
            match r {
                Ok(WaitSetRunResult::AllEventsHandled) if !stopped && failure.is_none() => {}
                other => break other,
            }
            if counters.wake_at.is_some_and(|t| Instant::now() >= t) {
                counters.wake_at = None;
                match on(Event::Deadline, counters) {
                    Ok(Flow::Continue) => {}
                    Ok(Flow::Stop) => {
                        stopped = true;
                        break Ok(WaitSetRunResult::StopRequest);
                    }
                    Err(e) => return Err(e),
                }
            }
        };
        if let Some(e) = failure {
            return Err(e);
        }
        let _ = self.heartbeat();
        match result.map_err(ipc("wait"))? {
            WaitSetRunResult::TerminationRequest | WaitSetRunResult::Interrupt => Ok(StopReason::Signal),
            _ => {
                debug_assert!(stopped);
                Ok(StopReason::Requested)
            }
        }
    }
}

/// Records the stage's answer; false when the loop has to end.
fn proceed(answer: Result<Flow, RuntimeError>, stopped: &mut bool, failure: &mut Option<RuntimeError>) -> bool {
    match answer {
        Ok(Flow::Continue) => true,
        Ok(Flow::Stop) => {
            *stopped = true;
            false
        }
        Err(e) => {
            *failure = Some(e);
            false
        }
    }
}

fn publish_status(
    status: &Publisher<StageStatus>,
    name: &str,
    beat: &mut u32,
    started: Instant,
    c: &StageCounters,
) -> Result<(), RuntimeError> {
    *beat = beat.wrapping_add(1);
    status.publish(|s| {
        s.set_name(name);
        s.pid = std::process::id();
        s.beat = *beat;
        s.monotonic_ns = started.elapsed().as_nanos() as i64;
        s.messages_in = c.messages_in;
        s.messages_out = c.messages_out;
        s.dropped = c.dropped;
        s.rejected = c.rejected;
        s.latency_ns = [c.latency.percentile_ns(50.0), c.latency.percentile_ns(99.0), c.latency.max_ns()];
        s.counters = c.counters;
        true
    })?;
    Ok(())
}

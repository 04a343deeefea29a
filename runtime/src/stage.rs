//! The loop every stage process runs: wake on input events (or a tick), process, count, time,
//! heartbeat; stop on SIGINT/SIGTERM.

use core::time::Duration;
use std::time::Instant;

use iceoryx2_bb_posix::signal::SignalHandler;
use swarm_schemas::{host_now_ns, Header, StageStatus, StageTrace, TraceStage};

use crate::doorbell::{self, Doorbell, MAX_BELLS};
use crate::{topics, LatencyHistogram, Publisher, Runtime, RuntimeError};

/// Why a stage woke up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Event {
    /// Input `i` (index into the doorbells given to [`Stage::run`]) rang.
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
    /// When the stage's last wait for events returned (host clock, Unix ns): the wake-up that a
    /// [`Passage`] of a scan taken now follows.
    pub woken_ns: i64,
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

/// The instants of one scan's passage through a stage (host clock, Unix ns), for its
/// [`StageTrace`]: start it when the scan is taken, publish the output with
/// [`Publisher::publish_passing`](crate::Publisher::publish_passing), which marks the rest.
#[derive(Debug, Clone, Copy)]
pub struct Passage {
    /// The wake-up before the scan was taken.
    pub woken_ns: i64,
    /// The scan taken from the queue.
    pub taken_ns: i64,
    /// Everything the output needs is in.
    pub ready_ns: i64,
    /// The output written, not yet sent.
    pub computed_ns: i64,
    /// The output sent, its doorbell not yet rung.
    pub sent_ns: i64,
}

impl Passage {
    /// A scan taken now, after the wake-up `c` last recorded; ready at once.
    pub fn taken(c: &StageCounters) -> Self {
        let now = host_now_ns();
        Self { woken_ns: c.woken_ns, taken_ns: now, ready_ns: now, computed_ns: now, sent_ns: now }
    }

    /// Marks the output written (and, for an output that is kept, not sent: done).
    pub fn computed(&mut self) {
        self.computed_ns = host_now_ns();
        self.sent_ns = self.computed_ns;
    }
}

/// Publishes a stage's [`StageTrace`]s on `trace/<stage>`: one 72-byte sample per scan, loaned
/// and sent like any message (no allocation; nobody is woken, the readers drain it).
pub struct Tracer {
    out: Publisher<StageTrace>,
    stage: TraceStage,
}

impl Tracer {
    /// Records that the scan of `header` passed as `p`: its output sent
    /// ([`Publisher::publish_passing`](crate::Publisher::publish_passing)), or kept
    /// ([`Passage::computed`]; a foreign frame the detect stage keeps to merge).
    pub fn passed(&self, header: &Header, p: &Passage) -> Result<(), RuntimeError> {
        self.record(header, p, p.sent_ns)
    }

    fn record(&self, h: &Header, p: &Passage, published_ns: i64) -> Result<(), RuntimeError> {
        self.out.publish(|t| {
            *t = StageTrace {
                stage: self.stage as u32,
                vehicle_id: h.vehicle_id,
                sensor_id: h.sensor_id,
                reserved: 0,
                sequence: h.sequence,
                stamp_ns: h.stamp.ns,
                woken_ns: p.woken_ns,
                taken_ns: p.taken_ns,
                ready_ns: p.ready_ns,
                computed_ns: p.computed_ns,
                published_ns,
            };
            true
        })?;
        Ok(())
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

static ALLOCATIONS: std::sync::OnceLock<fn() -> u64> = std::sync::OnceLock::new();

/// Lets heartbeats report the process's heap allocations (`StageStatus::allocations`), read by
/// `count` — e.g. from a counting global allocator. Set once; later calls are ignored.
pub fn set_allocation_counter(count: fn() -> u64) {
    let _ = ALLOCATIONS.set(count);
}

/// Heartbeat period; the supervisor declares a stage hung after several missed beats.
pub const HEARTBEAT: Duration = Duration::from_millis(200);

impl Stage {
    /// A stage named `name` in the runtime instance given by the environment.
    pub fn new(name: &str) -> Result<Self, RuntimeError> {
        let runtime = Runtime::from_env(name)?;
        let _ = SignalHandler::termination_requested(); // installs the SIGINT/SIGTERM handlers
                                                        // A stage's timed wake-ups are deadlines (a simulated scan's instant, a held frame's
                                                        // end): the default 50 µs timer slack of SCHED_OTHER would add up to that much to each.
                                                        // SAFETY: prctl with an integer argument, on this thread.
        unsafe {
            libc::prctl(libc::PR_SET_TIMERSLACK, 1_000 as libc::c_ulong);
        }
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

    /// The publisher of this stage's [`StageTrace`]s, as pipeline stage `stage`.
    pub fn tracer(&self, stage: TraceStage) -> Result<Tracer, RuntimeError> {
        Ok(Tracer { out: self.runtime.publisher(&topics::trace(&self.name))?, stage })
    }

    /// The counters, for stages that run their own loop.
    pub fn counters_mut(&mut self) -> &mut StageCounters {
        &mut self.counters
    }

    /// True once SIGINT or SIGTERM arrived (for stages that run their own loop).
    pub fn termination_requested(&self) -> bool {
        SignalHandler::termination_requested()
    }

    /// Publishes a heartbeat with the current counters now.
    pub fn heartbeat(&mut self) -> Result<(), RuntimeError> {
        publish_status(&self.status, &self.name, &mut self.beat, self.started, &self.counters)
    }

    /// Runs until a signal, [`Flow::Stop`] or an error from `on` (returned): `on` is called with
    /// [`Event::Input`]`(i)` when `inputs[i]` rang (drain its subscriber then), with
    /// [`Event::Tick`] every `tick`, and with [`Event::Deadline`] at the instant it set in
    /// [`StageCounters::wake_at`]. Between events the process sleeps in one `futex_waitv` on all
    /// inputs with the nearest of heartbeat, tick and deadline as its timeout.
    pub fn run(
        &mut self,
        inputs: &[&Doorbell],
        tick: Option<Duration>,
        mut on: impl FnMut(Event, &mut StageCounters) -> Result<Flow, RuntimeError>,
    ) -> Result<StopReason, RuntimeError> {
        if inputs.len() > MAX_BELLS {
            return Err(RuntimeError::InvalidName(format!("{} inputs: at most {MAX_BELLS}", inputs.len())));
        }
        self.heartbeat()?;
        let (status, name, beat, started, counters) =
            (&self.status, &self.name, &mut self.beat, self.started, &mut self.counters);
        let mut seen = [0u32; MAX_BELLS];
        for (s, bell) in seen.iter_mut().zip(inputs) {
            *s = bell.rings();
        }
        let mut waits: Vec<(&Doorbell, u32)> = Vec::with_capacity(inputs.len()); // reused: no allocation per wake-up
        counters.woken_ns = host_now_ns();
        let mut next_beat = Instant::now() + HEARTBEAT;
        let mut next_tick = tick.map(|t| Instant::now() + t);
        loop {
            if SignalHandler::termination_requested() {
                let _ = publish_status(status, name, beat, started, counters);
                return Ok(StopReason::Signal);
            }
            let mut woke = false;
            for (i, bell) in inputs.iter().enumerate() {
                let rings = bell.rings();
                if rings != seen[i] {
                    seen[i] = rings;
                    woke = true;
                    if on(Event::Input(i), counters)? == Flow::Stop {
                        return stopped(status, name, beat, started, counters);
                    }
                }
            }
            let now = Instant::now();
            if let (Some(period), Some(at)) = (tick, next_tick) {
                if now >= at {
                    // Late ticks are not made up for with a burst.
                    next_tick = Some(if now - at > period { now + period } else { at + period });
                    woke = true;
                    if on(Event::Tick, counters)? == Flow::Stop {
                        return stopped(status, name, beat, started, counters);
                    }
                }
            }
            if counters.wake_at.is_some_and(|t| now >= t) {
                counters.wake_at = None;
                woke = true;
                if on(Event::Deadline, counters)? == Flow::Stop {
                    return stopped(status, name, beat, started, counters);
                }
            }
            if now >= next_beat {
                next_beat = if now - next_beat > HEARTBEAT { now + HEARTBEAT } else { next_beat + HEARTBEAT };
                publish_status(status, name, beat, started, counters)?;
            }
            if woke {
                continue; // handle whatever rang meanwhile before sleeping
            }
            let deadline = [Some(next_beat), next_tick, counters.wake_at].into_iter().flatten().min();
            waits.clear();
            waits.extend(inputs.iter().copied().zip(seen));
            doorbell::wait_any(&waits, deadline)
                .map_err(|e| RuntimeError::Ipc { operation: "wait for doorbells".into(), detail: e.to_string() })?;
            counters.woken_ns = host_now_ns();
        }
    }
}

fn stopped(
    status: &Publisher<StageStatus>,
    name: &str,
    beat: &mut u32,
    started: Instant,
    counters: &StageCounters,
) -> Result<StopReason, RuntimeError> {
    publish_status(status, name, beat, started, counters)?;
    Ok(StopReason::Requested)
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
        s.allocations = ALLOCATIONS.get().map_or(0, |count| count());
        s.max_resident_bytes = max_resident_bytes();
        true
    })?;
    Ok(())
}

/// Peak resident set size of this process (bytes), `VmHWM` of /proc/self/status, read into a
/// stack buffer (no allocation); 0 when unreadable. (`getrusage`'s `ru_maxrss` would not do: it
/// keeps the supervisor's peak across fork and exec.)
fn max_resident_bytes() -> u64 {
    let mut buf = [0u8; 4096];
    // SAFETY: plain open/read/close into a local buffer.
    let len = unsafe {
        let fd = libc::open(c"/proc/self/status".as_ptr(), libc::O_RDONLY | libc::O_CLOEXEC);
        if fd < 0 {
            return 0;
        }
        let n = libc::read(fd, buf.as_mut_ptr().cast(), buf.len());
        libc::close(fd);
        n.max(0) as usize
    };
    vm_hwm_bytes(&buf[..len]).unwrap_or(0)
}

/// The `VmHWM:   1234 kB` line of a /proc/PID/status text, in bytes.
fn vm_hwm_bytes(status: &[u8]) -> Option<u64> {
    let text = std::str::from_utf8(status).ok()?;
    let line = text.lines().find_map(|l| l.strip_prefix("VmHWM:"))?;
    let kib: u64 = line.trim().strip_suffix("kB")?.trim().parse().ok()?;
    Some(kib * 1024)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn peak_resident_memory_is_read_from_proc_status() {
        assert_eq!(vm_hwm_bytes(b"Name:\tx\nVmPeak:\t  9000 kB\nVmHWM:\t    7224 kB\nVmRSS:\t 7000 kB\n"), Some(7224 * 1024));
        assert_eq!(vm_hwm_bytes(b"Name:\tx\n"), None);
        assert_eq!(vm_hwm_bytes(b"VmHWM:\tlots\n"), None);
        let own = max_resident_bytes();
        assert!(own > 100 * 1024 && own < 1 << 34, "{own}");
    }
}

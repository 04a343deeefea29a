//! Joining a running instance read-only: its topics, and a subscriber per topic that hands out
//! each message as CDR bytes (for `swarm record`, `echo`, `hz`, `topics`).
//!
//! A tap is one more iceoryx2 subscriber. The pipeline never waits for it: topics are created
//! with safe overflow, so a publisher overwrites a slow subscriber's oldest sample instead of
//! blocking, and the doorbell costs a publisher one atomic add whether or not anyone listens.
//! What a slow tap misses shows as sequence gaps ([`Tapped::sequence`]).

use serde::Serialize;
use swarm_runtime::{Doorbell, Runtime, RuntimeError, Subscriber, ZeroInit};
use swarm_schemas::topics::MessageKind;
use swarm_schemas::*;

/// What a tap learns of one received message besides its bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tapped {
    /// Fleet stamp of a sensor-derived message (its header), `None` for status messages.
    pub stamp_ns: Option<i64>,
    /// Header sequence of a raw scan (one stream per topic, so a gap is a missed scan).
    pub sequence: Option<u64>,
}

/// Messages whose header, if they have one, gives the log time.
trait Stamped {
    fn tapped(&self) -> Tapped;
}

macro_rules! stamped {
    (header: $($t:ty),*; none: $($u:ty),*) => {
        $(impl Stamped for $t {
            fn tapped(&self) -> Tapped { Tapped { stamp_ns: Some(self.header.stamp.ns), sequence: None } }
        })*
        $(impl Stamped for $u {
            fn tapped(&self) -> Tapped { Tapped { stamp_ns: None, sequence: None } }
        })*
    };
}
stamped!(header: PointScan, LineScan, CandidateSet, DetectionSet, swarm_schemas::TrackSet, swarm_schemas::CollisionWarning; none: ClockState, LinkStatus, GateStatus, StageStatus);
impl Stamped for swarm_schemas::Odometry {
    fn tapped(&self) -> Tapped {
        Tapped { stamp_ns: Some(self.stamp.ns), sequence: Some(self.sequence) }
    }
}
impl Stamped for swarm_schemas::VehiclePose {
    fn tapped(&self) -> Tapped {
        Tapped { stamp_ns: Some(self.stamp.ns), sequence: Some(self.scan_sequence) }
    }
}
impl Stamped for LaserScan {
    fn tapped(&self) -> Tapped {
        Tapped { stamp_ns: Some(self.header.stamp.ns), sequence: Some(self.header.sequence) }
    }
}

trait Receive {
    fn doorbell(&self) -> &Doorbell;
    fn next_cdr(&mut self, out: &mut Vec<u8>) -> Result<Option<Tapped>, String>;
}

struct Typed<T: ZeroInit>(Subscriber<T>);

impl<T: ZeroInit + Serialize + Stamped> Receive for Typed<T> {
    fn doorbell(&self) -> &Doorbell {
        self.0.doorbell()
    }
    fn next_cdr(&mut self, out: &mut Vec<u8>) -> Result<Option<Tapped>, String> {
        let Some(sample) = self.0.receive().map_err(|e| e.to_string())? else { return Ok(None) };
        let message: &T = &sample;
        swarm_record::encode(message, out).map_err(|e| e.to_string())?;
        Ok(Some(message.tapped()))
    }
}

/// A subscriber to one topic of a running instance.
pub struct Tap {
    /// The topic.
    pub topic: String,
    /// What it carries.
    pub kind: MessageKind,
    inner: Box<dyn Receive>,
}

/// Calls `$body` with `$T` bound to the schema type of `$kind`.
macro_rules! with_type {
    ($kind:expr, $T:ident => $body:expr) => {
        match $kind {
            MessageKind::LaserScan => {
                type $T = LaserScan;
                $body
            }
            MessageKind::PointScan => {
                type $T = PointScan;
                $body
            }
            MessageKind::LineScan => {
                type $T = LineScan;
                $body
            }
            MessageKind::CandidateSet => {
                type $T = CandidateSet;
                $body
            }
            MessageKind::DetectionSet => {
                type $T = DetectionSet;
                $body
            }
            MessageKind::ClockState => {
                type $T = ClockState;
                $body
            }
            MessageKind::LinkStatus => {
                type $T = LinkStatus;
                $body
            }
            MessageKind::GateStatus => {
                type $T = GateStatus;
                $body
            }
            MessageKind::StageStatus => {
                type $T = StageStatus;
                $body
            }
            MessageKind::Odometry => {
                type $T = swarm_schemas::Odometry;
                $body
            }
            MessageKind::VehiclePose => {
                type $T = swarm_schemas::VehiclePose;
                $body
            }
            MessageKind::TrackSet => {
                type $T = swarm_schemas::TrackSet;
                $body
            }
            MessageKind::CollisionWarning => {
                type $T = swarm_schemas::CollisionWarning;
                $body
            }
        }
    };
}

impl Tap {
    /// Subscribes to `topic` (its kind from its name).
    pub fn open(runtime: &Runtime, topic: &str) -> Result<Self, String> {
        let kind = MessageKind::of_topic(topic).ok_or_else(|| format!("topic {topic:?} carries no known message type"))?;
        let inner: Box<dyn Receive> =
            with_type!(kind, T => Box::new(Typed(runtime.subscriber::<T>(topic).map_err(|e| e.to_string())?)));
        Ok(Self { topic: topic.to_string(), kind, inner })
    }

    /// The doorbell its publishers ring.
    pub fn doorbell(&self) -> &Doorbell {
        self.inner.doorbell()
    }

    /// The next message as CDR into `out` (replacing its contents), if one is waiting.
    pub fn next_cdr(&mut self, out: &mut Vec<u8>) -> Result<Option<Tapped>, String> {
        self.inner.next_cdr(out)
    }
}

/// Publishers and subscribers of `topic` now.
pub fn port_counts(runtime: &Runtime, topic: &str, kind: MessageKind) -> Result<(usize, usize), RuntimeError> {
    with_type!(kind, T => runtime.port_counts::<T>(topic))
}

/// A CDR message of `kind` as one line of JSON.
pub fn cdr_to_json(kind: MessageKind, cdr: &[u8]) -> Result<String, String> {
    with_type!(kind, T => {
        let message: T = swarm_record::decode(cdr).map_err(|e| e.to_string())?;
        serde_json::to_string(&message).map_err(|e| e.to_string())
    })
}

/// The pipeline topics of an instance (topics of unknown types are left out), sorted.
pub fn pipeline_topics(runtime: &Runtime) -> Result<Vec<(String, MessageKind)>, String> {
    Ok(runtime
        .list_topics()
        .map_err(|e| e.to_string())?
        .into_iter()
        .filter_map(|(topic, _)| MessageKind::of_topic(&topic).map(|k| (topic, k)))
        .collect())
}

/// Joins instance `prefix` as node `tool-<pid>`, runs `f`, leaves, and cleans up after the
/// instance if it ended meanwhile: a tool that outlives the supervisor holds the instance's
/// files (the supervisor leaves them to the last live node), so the tool removes them.
pub fn joined<R>(prefix: &str, tool: &str, f: impl FnOnce(&Runtime) -> Result<R, String>) -> Result<R, String> {
    let runtime = Runtime::new(prefix, &format!("{tool}-{}", std::process::id())).map_err(|e| e.to_string())?;
    let result = f(&runtime);
    drop(runtime);
    swarm_runtime::cleanup_instance(prefix).map_err(|e| e.to_string())?;
    result
}

/// Publishers connected to any of `taps` now (0 once every stage of the instance is gone).
pub fn publishers(runtime: &Runtime, taps: &[Tap]) -> Result<usize, String> {
    let mut n = 0;
    for t in taps {
        n += port_counts(runtime, &t.topic, t.kind).map_err(|e| e.to_string())?.0;
    }
    Ok(n)
}

/// Follows every topic of the instance that matches `patterns` (all when empty), picking up new
/// topics once a second, and calls `on` with each message as CDR, until `end`, a signal, or the
/// instance ends (no publisher left on any followed topic).
pub fn follow_all(
    runtime: &Runtime,
    patterns: &[String],
    end: Option<std::time::Instant>,
    signals: Option<&crate::TerminationSignals>,
    mut on: impl FnMut(&Tap, &[u8], Tapped) -> Result<(), String>,
) -> Result<(), String> {
    use std::time::{Duration, Instant};
    let mut taps: Vec<Tap> = Vec::new();
    let mut buffer = Vec::with_capacity(8 * 1024);
    let mut next_scan = Instant::now();
    let mut seen_publishers = false;
    loop {
        let now = Instant::now();
        if end.is_some_and(|e| now >= e) || signals.is_some_and(|s| s.pending()) {
            return Ok(());
        }
        if now >= next_scan {
            next_scan = now + Duration::from_secs(1);
            for (topic, _) in pipeline_topics(runtime)? {
                let wanted = patterns.is_empty() || patterns.iter().any(|p| topic_matches(p, &topic));
                if wanted && !taps.iter().any(|t| t.topic == topic) {
                    taps.push(Tap::open(runtime, &topic)?);
                }
            }
            // The instance has ended when no stage publishes on any topic any more (a restarting
            // stage leaves its topics for a moment, never all of them).
            let publishing = publishers(runtime, &taps)? > 0;
            if seen_publishers && !publishing {
                return Ok(());
            }
            seen_publishers |= publishing;
        }
        // Remember the rings before draining: a message sent after the drain rings again.
        let seen: Vec<u32> = taps.iter().map(|t| t.doorbell().rings()).collect();
        let over = || end.is_some_and(|e| Instant::now() >= e) || signals.is_some_and(|s| s.pending());
        drain_in_turn(&mut taps, &mut buffer, over, |_, t, cdr, tapped| on(t, cdr, tapped))?;
        // Woken by a message, the next topic scan or the end; at least every 200 ms for signals.
        let deadline =
            [Some(next_scan), end, Some(Instant::now() + Duration::from_millis(200))].into_iter().flatten().min().unwrap();
        wait(&taps, &seen, deadline)?;
    }
}

/// Hands `on` every waiting message of `taps` (with the tap's index), one of each topic per
/// round until a round finds none or `stop` says so: a topic that arrives faster than a slow tool
/// handles it cannot starve the others (draining a topic whole could), and a tool behind for good
/// still stops on time.
pub fn drain_in_turn(
    taps: &mut [Tap],
    buffer: &mut Vec<u8>,
    stop: impl Fn() -> bool,
    mut on: impl FnMut(usize, &Tap, &[u8], Tapped) -> Result<(), String>,
) -> Result<(), String> {
    loop {
        let mut any = false;
        for (i, t) in taps.iter_mut().enumerate() {
            if let Some(tapped) = t.next_cdr(buffer).map_err(|e| format!("{}: {e}", t.topic))? {
                on(i, t, buffer, tapped)?;
                any = true;
            }
        }
        if !any || stop() {
            return Ok(());
        }
    }
}

/// `pattern` matches `topic`: equal, or a prefix when it ends with `*` (`v*`, `status/*`).
pub fn topic_matches(pattern: &str, topic: &str) -> bool {
    match pattern.strip_suffix('*') {
        Some(prefix) => topic.starts_with(prefix),
        None => pattern == topic,
    }
}

/// Waits until a message may be waiting on one of `taps`, or until `deadline`.
pub fn wait(taps: &[Tap], seen: &[u32], deadline: std::time::Instant) -> Result<(), String> {
    let bells: Vec<(&Doorbell, u32)> = taps.iter().zip(seen).map(|(t, &s)| (t.doorbell(), s)).collect();
    swarm_runtime::doorbell::wait_any(&bells, Some(deadline)).map_err(|e| format!("wait on the topics: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topic_patterns_match_exactly_or_by_prefix() {
        assert!(topic_matches("ego/detections", "ego/detections"));
        assert!(!topic_matches("ego/detections", "ego/detections2"));
        assert!(topic_matches("v*", "v1/s0/scan"));
        assert!(topic_matches("status/*", "status/detect"));
        assert!(!topic_matches("status/*", "ego/points"));
    }

    /// A tool slower than one topic's rate still gets every other topic's messages, and stops at
    /// its end: a follower that drained each topic whole got stuck on the fast one.
    #[test]
    fn a_slow_follower_is_not_starved_by_a_fast_topic() {
        use std::time::{Duration, Instant};
        let prefix = format!("taptest{}_", std::process::id());
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (ready_tx, ready_rx) = std::sync::mpsc::channel();
        let publisher = {
            let (prefix, stop) = (prefix.clone(), stop.clone());
            std::thread::spawn(move || {
                let runtime = Runtime::new(&prefix, "tap-test-publisher").unwrap();
                let scans = runtime.publisher::<LaserScan>("v0/s0/scan").unwrap();
                let status = runtime.publisher::<StageStatus>("status/slow").unwrap();
                ready_tx.send(()).unwrap();
                let mut next_status = Instant::now();
                // About 5000 scans/s, against a follower that handles 1000 messages/s; for 10 s at
                // most, so that a follower stuck on the scans ends too.
                let give_up = Instant::now() + Duration::from_secs(10);
                while !stop.load(std::sync::atomic::Ordering::Relaxed) && Instant::now() < give_up {
                    scans.publish(|_| true).unwrap();
                    if Instant::now() >= next_status {
                        status
                            .publish(|s| {
                                s.pid = 1;
                                true
                            })
                            .unwrap();
                        next_status += Duration::from_millis(50);
                    }
                    std::thread::sleep(Duration::from_micros(200));
                }
            })
        };
        ready_rx.recv().unwrap();
        let runtime = Runtime::new(&prefix, "tap-test-follower").unwrap();
        let started = Instant::now();
        let end = started + Duration::from_secs(2);
        let mut statuses = 0;
        follow_all(&runtime, &[], Some(end), None, |tap, _, _| {
            statuses += (tap.kind == MessageKind::StageStatus) as u32;
            std::thread::sleep(Duration::from_millis(1));
            Ok(())
        })
        .unwrap();
        let took = started.elapsed();
        stop.store(true, std::sync::atomic::Ordering::Relaxed);
        publisher.join().unwrap();
        drop(runtime);
        swarm_runtime::cleanup_instance(&prefix).unwrap();
        // About 40 statuses were sent in the 2 s; one stuck on the scans saw none (margins: this
        // VM freezes for up to 2 s).
        assert!(statuses >= 5, "{statuses} statuses reached the follower");
        assert!(took < Duration::from_secs(6), "the follower ran {took:?} past its 2 s end");
    }

    #[test]
    fn cdr_to_json_decodes_what_the_tap_encodes() {
        let mut d = DetectionSet::default();
        d.merged_scans = 3;
        let mut buf = Vec::new();
        swarm_record::encode(&d, &mut buf).unwrap();
        let json = cdr_to_json(MessageKind::DetectionSet, &buf).unwrap();
        assert!(json.contains("\"merged_scans\":3"), "{json}");
        assert!(cdr_to_json(MessageKind::LaserScan, &buf).is_err());
    }
}

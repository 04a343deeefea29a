//! `swarm topics`, `swarm echo`, `swarm hz`: what flows in a running instance, like `ros2 topic`.
//! They join read-only, as extra subscribers the pipeline does not wait for ([`crate::tap`]).

use std::time::{Duration, Instant};

use swarm_runtime::Runtime;

use crate::tap::{self, Tap};

/// One row of `swarm topics`.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TopicRow {
    /// The topic.
    pub topic: String,
    /// The schema type.
    pub kind: String,
    /// Publishers connected.
    pub publishers: usize,
    /// Subscribers connected, not counting this tool.
    pub subscribers: usize,
    /// Messages per second over the window.
    pub rate_hz: f64,
}

/// The pipeline topics of instance `prefix`, with their rates over `window`.
pub fn topics(prefix: &str, window: Duration) -> Result<Vec<TopicRow>, String> {
    tap::joined(prefix, "topics", |runtime| topics_in(runtime, prefix, window))
}

fn topics_in(runtime: &Runtime, prefix: &str, window: Duration) -> Result<Vec<TopicRow>, String> {
    let listed = tap::pipeline_topics(runtime)?;
    if listed.is_empty() {
        return Err(format!("no topics with prefix {prefix:?}: is an instance running (`swarm status --prefix {prefix}`)?"));
    }
    let mut rows = Vec::new();
    for (topic, kind) in &listed {
        let (publishers, subscribers) = tap::port_counts(runtime, topic, *kind).map_err(|e| e.to_string())?;
        rows.push(TopicRow { topic: topic.clone(), kind: kind.name().into(), publishers, subscribers, rate_hz: 0.0 });
    }
    let mut taps: Vec<Tap> = listed.iter().map(|(t, _)| Tap::open(runtime, t)).collect::<Result<_, _>>()?;
    let counts = count_messages(&mut taps, window)?;
    for (row, n) in rows.iter_mut().zip(counts) {
        row.rate_hz = n as f64 / window.as_secs_f64();
    }
    Ok(rows)
}

fn count_messages(taps: &mut [Tap], window: Duration) -> Result<Vec<u64>, String> {
    let end = Instant::now() + window;
    let mut counts = vec![0u64; taps.len()];
    let mut scratch = Vec::new();
    loop {
        let seen: Vec<u32> = taps.iter().map(|t| t.doorbell().rings()).collect();
        tap::drain_in_turn(
            taps,
            &mut scratch,
            || Instant::now() >= end,
            |i, _, _, _| {
                counts[i] += 1;
                Ok(())
            },
        )?;
        if Instant::now() >= end {
            return Ok(counts);
        }
        tap::wait(taps, &seen, end)?;
    }
}

/// Prints the rows of [`topics`].
pub fn print_topics(rows: &[TopicRow]) {
    println!("{:<22} {:<13} {:>10} {:>11} {:>9}", "topic", "type", "publishers", "subscribers", "rate Hz");
    for r in rows {
        println!("{:<22} {:<13} {:>10} {:>11} {:>9.1}", r.topic, r.kind, r.publishers, r.subscribers, r.rate_hz);
    }
}

/// When a tool that follows one topic stops.
#[derive(Debug, Clone, Copy, Default)]
pub struct Until {
    /// After this many messages.
    pub count: Option<u64>,
    /// After this long.
    pub duration: Option<Duration>,
}

fn follow(
    prefix: &str,
    tool: &str,
    topic: &str,
    until: Until,
    signals: Option<&crate::TerminationSignals>,
    mut on: impl FnMut(&Tap, &[u8], Instant) -> Result<(), String>,
    mut every_second: impl FnMut(),
) -> Result<u64, String> {
    tap::joined(prefix, tool, |runtime| {
        if !tap::pipeline_topics(runtime)?.iter().any(|(t, _)| t == topic) {
            return Err(format!("no topic {topic:?} in the instance with prefix {prefix:?} (see `swarm topics`)"));
        }
        let mut taps = vec![Tap::open(runtime, topic)?];
        let end = until.duration.map(|d| Instant::now() + d);
        let mut next_report = Instant::now() + Duration::from_secs(1);
        let mut received = 0u64;
        let mut buf = Vec::new();
        loop {
            let seen = [taps[0].doorbell().rings()];
            while taps[0].next_cdr(&mut buf)?.is_some() {
                received += 1;
                on(&taps[0], &buf, Instant::now())?;
                if until.count.is_some_and(|c| received >= c) {
                    return Ok(received);
                }
            }
            let now = Instant::now();
            if now >= next_report {
                every_second();
                next_report += Duration::from_secs(1);
                if tap::publishers(runtime, &taps)? == 0 {
                    return Ok(received); // the instance ended (or the topic's publisher is gone)
                }
            }
            if end.is_some_and(|e| now >= e) || signals.is_some_and(|s| s.pending()) {
                return Ok(received);
            }
            let deadline = [Some(next_report), end, Some(now + Duration::from_millis(200))].into_iter().flatten().min().unwrap();
            tap::wait(&taps, &seen, deadline)?;
        }
    })
}

/// `swarm echo`: every message of `topic`, as JSON lines (`json`) or one summary line each.
pub fn echo(
    prefix: &str,
    topic: &str,
    json: bool,
    until: Until,
    signals: Option<&crate::TerminationSignals>,
) -> Result<u64, String> {
    use std::io::Write;
    let stdout = std::io::stdout();
    follow(
        prefix,
        "echo",
        topic,
        until,
        signals,
        |tap, cdr, _| {
            let line = tap::cdr_to_json(tap.kind, cdr)?;
            let mut out = stdout.lock();
            let written = if json { writeln!(out, "{line}") } else { writeln!(out, "{}", summary(tap.kind, &line)) };
            // A closed pipe (`swarm echo … | head`) ends the tool quietly.
            written.map_err(|e| format!("stdout: {e}"))
        },
        || {},
    )
}

/// One human-readable line of a message given as JSON: header fields first, sequences counted.
fn summary(kind: swarm_schemas::topics::MessageKind, json: &str) -> String {
    let value: serde_json::Value = serde_json::from_str(json).unwrap_or_default();
    let Some(object) = value.as_object() else { return json.to_string() };
    let mut parts = vec![kind.name().to_string()];
    if let Some(h) = object.get("header") {
        parts.push(format!(
            "v{} s{} seq {} stamp {:.6} s ±{:.3} ms",
            h["vehicle_id"],
            h["sensor_id"],
            h["sequence"],
            h["stamp"]["ns"].as_i64().unwrap_or(0) as f64 / 1e9,
            h["stamp"]["error_bound_ns"].as_i64().unwrap_or(0) as f64 / 1e6
        ));
    }
    for (key, v) in object {
        match v {
            // Long arrays and arrays of structs are counted, nested structs (the header) skipped.
            serde_json::Value::Array(items) if items.len() > 8 || items.first().is_some_and(|x| x.is_object()) => {
                parts.push(format!("{key}: {}", items.len()))
            }
            serde_json::Value::Object(_) => {}
            other => parts.push(format!("{key}={other}")),
        }
    }
    parts.join(" | ")
}

/// Rate statistics of `swarm hz` over the messages seen so far.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RateStats {
    /// Messages.
    pub count: u64,
    /// Mean rate (Hz).
    pub rate_hz: f64,
    /// Shortest, longest and standard deviation of the period (s).
    pub min_s: f64,
    /// Longest period (s).
    pub max_s: f64,
    /// Standard deviation of the period (s).
    pub std_dev_s: f64,
}

/// Period statistics of arrival instants.
pub fn rate_stats(arrivals: &[Instant]) -> RateStats {
    let periods: Vec<f64> = arrivals.windows(2).map(|w| (w[1] - w[0]).as_secs_f64()).collect();
    if periods.is_empty() {
        return RateStats { count: arrivals.len() as u64, ..Default::default() };
    }
    let mean = periods.iter().sum::<f64>() / periods.len() as f64;
    let var = periods.iter().map(|p| (p - mean).powi(2)).sum::<f64>() / periods.len() as f64;
    RateStats {
        count: arrivals.len() as u64,
        rate_hz: 1.0 / mean,
        min_s: periods.iter().copied().fold(f64::INFINITY, f64::min),
        max_s: periods.iter().copied().fold(0.0, f64::max),
        std_dev_s: var.sqrt(),
    }
}

/// `swarm hz`: the rate of `topic` every second over the last `window` messages, and at the end.
pub fn hz(
    prefix: &str,
    topic: &str,
    window: usize,
    until: Until,
    signals: Option<&crate::TerminationSignals>,
) -> Result<RateStats, String> {
    let arrivals = std::cell::RefCell::new(std::collections::VecDeque::<Instant>::with_capacity(window + 1));
    let print = |a: &mut std::collections::VecDeque<Instant>| {
        let s = rate_stats(a.make_contiguous());
        println!(
            "average rate: {:.3} Hz  min: {:.4} s max: {:.4} s std dev: {:.5} s window: {}",
            s.rate_hz, s.min_s, s.max_s, s.std_dev_s, s.count
        );
    };
    follow(
        prefix,
        "hz",
        topic,
        until,
        signals,
        |_, _, at| {
            let mut a = arrivals.borrow_mut();
            a.push_back(at);
            if a.len() > window.max(2) {
                a.pop_front();
            }
            Ok(())
        },
        || print(&mut arrivals.borrow_mut()),
    )?;
    let mut a = arrivals.borrow_mut();
    Ok(rate_stats(a.make_contiguous()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rate_of_regular_arrivals() {
        let t0 = Instant::now();
        let a: Vec<Instant> = (0..26).map(|k| t0 + Duration::from_millis(40 * k)).collect();
        let s = rate_stats(&a);
        assert_eq!(s.count, 26);
        assert!((s.rate_hz - 25.0).abs() < 1e-9, "{s:?}");
        assert!(s.std_dev_s < 1e-12 && (s.min_s - 0.04).abs() < 1e-12 && (s.max_s - 0.04).abs() < 1e-12);
        assert_eq!(rate_stats(&a[..1]).rate_hz, 0.0);
    }

    #[test]
    fn summary_shows_the_header_and_counts_sequences() {
        let mut d = swarm_schemas::DetectionSet::default();
        d.header.vehicle_id = 3;
        d.header.sequence = 17;
        d.detections.push(Default::default()).unwrap();
        let json = serde_json::to_string(&d).unwrap();
        let line = summary(swarm_schemas::topics::MessageKind::DetectionSet, &json);
        assert!(line.starts_with("DetectionSet | v3 s0 seq 17 stamp"), "{line}");
        assert!(line.contains("detections: 1"), "{line}");
    }
}

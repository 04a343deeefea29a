//! The latency breakdown: every scan's end-to-end latency split along its path through the
//! stages, from the [`StageTrace`]s each stage publishes on `trace/<stage>`.
//!
//! A scan's path is a chain of host-clock instants: its stamp, then per stage woken, taken, ready,
//! computed and published, then (ego scans) the detections received by the reader. The parts are
//! the differences of consecutive instants, so they add up to the end-to-end latency exactly:
//!
//! | part | from → to | what it is |
//! |---|---|---|
//! | wake-up | upstream sent → stage woken | the doorbell's ring (a futex wake) and the scheduler; for the scanner a timer: the scan's instant → its tick (sweep and wire for a real S300) |
//! | queued | woken → taken | the stage was busy with earlier messages (other streams' scans) |
//! | waited | taken → ready | the detect stage holding an ego frame for foreign frames |
//! | compute | ready → computed | the stage's work, written in place into the loaned sample |
//! | send | computed → sent | iceoryx2's send |
//! | delivery | detect sent → received | the reader's ring and wake-up (ego scans) |
//!
//! A stage awake anyway when the upstream published (its last wake-up came earlier) has no
//! wake-up for that scan: the instants are made monotone along the chain (each at least the one
//! before it, none past the end), and such clamps of more than [`DISORDER_NS`] are counted, since
//! on one host clock they only come from a reader taking a sample before its publisher took the
//! time after sending it.
//!
//! Percentile figures of parts do not add (the median scan's parts are not the parts' medians),
//! so the table shows, at p50 and at p99, the mean of each part over the scans whose end-to-end
//! latency lies in a band around that percentile: ±5 percentile points at the median, 98.5–99.5
//! at p99. Those means add up to the band's mean latency, which is next to the percentile.

use std::collections::HashMap;

use swarm_schemas::{StageTrace, TraceStage};

/// Clamps of the instant chain larger than this are counted as disorder (ns).
pub const DISORDER_NS: i64 = 5_000;

/// The parts of one stage, in order.
pub const STAGE_PARTS: [&str; 5] = ["wake-up", "queued", "waited", "compute", "send"];

/// One part of a path: `stage` and what (`wake-up`, …), its mean at the median and at p99.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Part {
    /// The stage (`scanner`, `transform`, …; `reader` for the delivery).
    pub stage: String,
    /// What part of it ([`STAGE_PARTS`], or `delivery`).
    pub what: String,
    /// Mean over the scans around the median end-to-end latency (µs).
    pub at_p50_us: f64,
    /// Mean over the scans around the 99th percentile (µs).
    pub at_p99_us: f64,
    /// Mean over every scan (µs).
    pub mean_us: f64,
}

/// One stream's breakdown.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Breakdown {
    /// `ego v0/s0 → detections`, or a foreign stream's `v1/s0 → detect`.
    pub path: String,
    /// Scans joined.
    pub scans: usize,
    /// Scans missing the record of some stage (their time is in the next stage's wake-up).
    pub incomplete: usize,
    /// Clamps of the instant chain over [`DISORDER_NS`].
    pub disorder: usize,
    /// End-to-end percentiles (µs): p50, p99.
    pub end_to_end_p50_us: f64,
    /// See `end_to_end_p50_us`.
    pub end_to_end_p99_us: f64,
    /// Mean end-to-end latency of the median band and of the p99 band (µs): what the parts add
    /// up to.
    pub band_p50_us: f64,
    /// See `band_p50_us`.
    pub band_p99_us: f64,
    /// The parts, in path order.
    pub parts: Vec<Part>,
}

/// Collects traces and the reader's receptions, then joins them per scan.
#[derive(Default)]
pub struct TraceJoin {
    /// Per scan key: each stage's record.
    records: HashMap<(u32, u32, u64), [Option<StageTrace>; 5]>,
    /// Ego scans: key and stamp → when their detections were received.
    received: Vec<((u32, u32, u64), i64, i64)>,
}

/// Subscribers of every `trace/*` topic of a running instance.
pub struct TraceReader {
    inputs: Vec<swarm_runtime::Subscriber<StageTrace>>,
    /// Records drained.
    pub records: u64,
}

impl TraceReader {
    /// Subscribes to the trace topics the stages of `runtime`'s instance publish now (records
    /// published before are not seen: a topic keeps no history).
    pub fn open(runtime: &swarm_runtime::Runtime) -> Result<Self, swarm_runtime::RuntimeError> {
        let inputs = runtime
            .list_topics()?
            .into_iter()
            .filter(|(topic, _)| topic.starts_with("trace/"))
            .map(|(topic, _)| runtime.subscriber::<StageTrace>(&topic))
            .collect::<Result<_, _>>()?;
        Ok(Self { inputs, records: 0 })
    }

    /// Topics read.
    pub fn topics(&self) -> usize {
        self.inputs.len()
    }

    /// Moves every record queued into `join`. Call it more often than a topic's buffer (128
    /// records) fills: at the scan rate, every few seconds at least.
    pub fn drain(&mut self, join: &mut TraceJoin) -> Result<(), swarm_runtime::RuntimeError> {
        for input in &self.inputs {
            while let Some(t) = input.receive()? {
                join.add(&t);
                self.records += 1;
            }
        }
        Ok(())
    }
}

/// Watches a running instance (`prefix`) for `duration`: its detection sets and every stage's
/// traces, joined into breakdowns (`swarm status --latency`). The path starts at each scan's
/// stamp in fleet time: on a vehicle that follows another's fleet clock, the scanner's first part
/// also holds the offset of fleet time from this host's clock.
pub fn watch(prefix: &str, duration: std::time::Duration) -> Result<Vec<Breakdown>, Box<dyn std::error::Error>> {
    let watched = watch_running(prefix, duration);
    // Nothing of this reader stays behind; an instance still running keeps its files.
    let _ = swarm_runtime::cleanup_instance(prefix);
    watched
}

fn watch_running(prefix: &str, duration: std::time::Duration) -> Result<Vec<Breakdown>, Box<dyn std::error::Error>> {
    let runtime = swarm_runtime::Runtime::new(prefix, &format!("latency{}", std::process::id()))?;
    let mut traces = TraceReader::open(&runtime)?;
    if traces.topics() == 0 {
        return Err(format!("no stage of instance {prefix:?} publishes traces (is it running?)").into());
    }
    let detections = runtime.subscriber::<swarm_schemas::DetectionSet>(swarm_runtime::topics::DETECTIONS)?;
    let mut join = TraceJoin::default();
    let started = std::time::Instant::now();
    while started.elapsed() < duration {
        let next = detections.receive_timeout(std::time::Duration::from_millis(200))?;
        traces.drain(&mut join)?;
        if let Some(d) = next {
            join.received(&d.header, swarm_schemas::host_now_ns());
        }
    }
    std::thread::sleep(std::time::Duration::from_millis(50)); // the last scans' records
    traces.drain(&mut join)?;
    Ok(join.breakdowns())
}

/// One scan's path: its instants, and how many of its stages left a record.
struct Path {
    parts: Vec<f64>, // µs, STAGE_PARTS per stage then (ego) the delivery
    end_to_end_us: f64,
    complete: bool,
    disorder: usize,
}

impl TraceJoin {
    /// A record taken from a `trace/*` topic; unknown stages are ignored.
    pub fn add(&mut self, t: &StageTrace) {
        let Some(stage) = TraceStage::from_u32(t.stage) else { return };
        let slot = self.records.entry((t.vehicle_id, t.sensor_id, t.sequence)).or_default();
        slot[stage as usize] = Some(*t);
    }

    /// The detections of the ego scan of header `h` were received at `received_ns`.
    pub fn received(&mut self, h: &swarm_schemas::Header, received_ns: i64) {
        self.received.push(((h.vehicle_id, h.sensor_id, h.sequence), h.stamp.ns, received_ns));
    }

    /// The instants of a path through `records` from `stamp` to `end` (ego: the reception), or
    /// to the detect stage's keeping (foreign: `end` = `None`).
    fn path(stamp: i64, records: &[Option<StageTrace>; 5], end: Option<i64>) -> Option<Path> {
        let mut instants = Vec::with_capacity(5 * 5 + 2);
        instants.push(stamp);
        let mut complete = true;
        for r in records {
            match r {
                Some(r) => instants.extend([r.woken_ns, r.taken_ns, r.ready_ns, r.computed_ns, r.published_ns]),
                None => {
                    complete = false;
                    // No record: its parts are empty and its time falls to the next stage.
                    let last = *instants.last().unwrap_or(&stamp);
                    instants.extend([last; 5]);
                }
            }
        }
        let end = match end {
            Some(e) => {
                instants.push(e);
                e
            }
            None => records[TraceStage::Detect as usize]?.published_ns,
        };
        if end < stamp {
            return None;
        }
        // Monotone, none past the end: the first instant of a woken-anyway stage becomes the
        // upstream's publishing; a reader faster than its publisher's clock reading, the reading.
        let mut disorder = 0;
        let mut previous = stamp;
        for (i, t) in instants.iter_mut().enumerate() {
            let clamped = (*t).max(previous).min(end);
            // A stage's wake-up before the upstream published is no disorder: it was awake anyway.
            let awake_anyway = i % 5 == 1 && *t < previous;
            if (clamped - *t).abs() > DISORDER_NS && !awake_anyway {
                disorder += 1;
            }
            *t = clamped;
            previous = clamped;
        }
        let parts = instants.windows(2).map(|w| (w[1] - w[0]) as f64 / 1e3).collect();
        Some(Path { parts, end_to_end_us: (end - stamp) as f64 / 1e3, complete, disorder })
    }

    /// The breakdowns: the ego's path first, then each foreign stream's path into the detect
    /// stage.
    pub fn breakdowns(&self) -> Vec<Breakdown> {
        let mut out = Vec::new();
        let mut ego_keys: Vec<(u32, u32)> = self.received.iter().map(|(k, ..)| (k.0, k.1)).collect();
        ego_keys.sort_unstable();
        ego_keys.dedup();
        let none = [None; 5];
        for &(v, s) in &ego_keys {
            let paths: Vec<Path> = self
                .received
                .iter()
                .filter(|(k, ..)| (k.0, k.1) == (v, s))
                .filter_map(|(k, stamp, at)| Self::path(*stamp, self.records.get(k).unwrap_or(&none), Some(*at)))
                .collect();
            out.push(summarise(format!("ego v{v}/s{s} → detections"), &paths, true));
        }
        let mut foreign: Vec<(u32, u32)> = self
            .records
            .iter()
            .filter(|(k, r)| r[TraceStage::Detect as usize].is_some() && !ego_keys.contains(&(k.0, k.1)))
            .map(|(k, _)| (k.0, k.1))
            .collect();
        foreign.sort_unstable();
        foreign.dedup();
        for (v, s) in foreign {
            let mut keys: Vec<_> = self.records.keys().filter(|k| (k.0, k.1) == (v, s)).collect();
            keys.sort_unstable();
            let paths: Vec<Path> = keys
                .into_iter()
                .filter_map(|k| {
                    let records = &self.records[k];
                    let stamp = records.iter().flatten().next()?.stamp_ns;
                    Self::path(stamp, records, None)
                })
                .collect();
            if !paths.is_empty() {
                out.push(summarise(format!("v{v}/s{s} → detect"), &paths, false));
            }
        }
        out
    }
}

/// The mean of each part over the scans ranked (by end-to-end latency) in `lo..=hi` percent.
fn band(sorted: &[&Path], lo: f64, hi: f64, parts: usize) -> (Vec<f64>, f64) {
    let n = sorted.len();
    let rank = |p: f64| ((p / 100.0) * (n - 1) as f64).round() as usize;
    let chosen = &sorted[rank(lo).min(n - 1)..=rank(hi).min(n - 1)];
    let mut mean = vec![0.0; parts];
    for p in chosen {
        for (m, v) in mean.iter_mut().zip(&p.parts) {
            *m += v / chosen.len() as f64;
        }
    }
    let e2e = chosen.iter().map(|p| p.end_to_end_us).sum::<f64>() / chosen.len() as f64;
    (mean, e2e)
}

fn summarise(path: String, paths: &[Path], ego: bool) -> Breakdown {
    let parts_len = 5 * 5 + ego as usize;
    let mut names: Vec<(String, String)> = Vec::with_capacity(parts_len);
    for stage in TraceStage::ALL {
        for what in STAGE_PARTS {
            names.push((stage.name().to_string(), what.to_string()));
        }
    }
    if ego {
        names.push(("reader".to_string(), "delivery".to_string()));
    }
    if paths.is_empty() {
        return Breakdown {
            path,
            scans: 0,
            incomplete: 0,
            disorder: 0,
            end_to_end_p50_us: f64::NAN,
            end_to_end_p99_us: f64::NAN,
            band_p50_us: f64::NAN,
            band_p99_us: f64::NAN,
            parts: Vec::new(),
        };
    }
    let mut sorted: Vec<&Path> = paths.iter().collect();
    sorted.sort_by(|a, b| a.end_to_end_us.total_cmp(&b.end_to_end_us));
    let (at_p50, band_p50_us) = band(&sorted, 45.0, 55.0, parts_len);
    let (at_p99, band_p99_us) = band(&sorted, 98.5, 99.5, parts_len);
    let (mean, _) = band(&sorted, 0.0, 100.0, parts_len);
    let mut e2e: Vec<f64> = paths.iter().map(|p| p.end_to_end_us).collect();
    let parts = names
        .into_iter()
        .enumerate()
        .map(|(i, (stage, what))| Part { stage, what, at_p50_us: at_p50[i], at_p99_us: at_p99[i], mean_us: mean[i] })
        .collect();
    Breakdown {
        path,
        scans: paths.len(),
        incomplete: paths.iter().filter(|p| !p.complete).count(),
        disorder: paths.iter().map(|p| p.disorder).sum(),
        end_to_end_p50_us: crate::stats::percentile(&mut e2e, 50.0),
        end_to_end_p99_us: crate::stats::percentile(&mut e2e, 99.0),
        band_p50_us,
        band_p99_us,
        parts,
    }
}

impl Breakdown {
    /// The parts that took time somewhere (a part under 0.5 µs at both p50 and p99 is left out:
    /// the "waited" of a stage that never waits).
    pub fn shown_parts(&self) -> impl Iterator<Item = &Part> {
        self.parts.iter().filter(|p| p.at_p50_us >= 0.5 || p.at_p99_us >= 0.5)
    }

    /// Per stage: its total at p50 and at p99 (µs), in path order.
    pub fn per_stage(&self) -> Vec<(String, f64, f64)> {
        let mut out: Vec<(String, f64, f64)> = Vec::new();
        for p in &self.parts {
            match out.last_mut() {
                Some(last) if last.0 == p.stage => {
                    last.1 += p.at_p50_us;
                    last.2 += p.at_p99_us;
                }
                _ => out.push((p.stage.clone(), p.at_p50_us, p.at_p99_us)),
            }
        }
        out
    }

    /// As a Markdown table.
    pub fn markdown(&self) -> String {
        let mut t = format!(
            "**{}** ({} scans; {} incomplete, {} out of order)\n\n| stage | part | at p50 µs | at p99 µs | mean µs |\n|---|---|---|---|---|\n",
            self.path, self.scans, self.incomplete, self.disorder
        );
        for p in self.shown_parts() {
            t.push_str(&format!("| {} | {} | {:.0} | {:.0} | {:.0} |\n", p.stage, p.what, p.at_p50_us, p.at_p99_us, p.mean_us));
        }
        t.push_str(&format!(
            "| **sum** (the band's mean) | | {:.0} | {:.0} | |\n| end-to-end percentile | | {:.0} | {:.0} | |\n",
            self.band_p50_us, self.band_p99_us, self.end_to_end_p50_us, self.end_to_end_p99_us
        ));
        t
    }

    /// Prints it as a text table.
    pub fn print(&self) {
        println!("{} ({} scans; {} incomplete, {} out of order), µs:", self.path, self.scans, self.incomplete, self.disorder);
        println!("  {:<10} {:<9} {:>9} {:>9} {:>9}", "stage", "part", "at p50", "at p99", "mean");
        for p in self.shown_parts() {
            println!("  {:<10} {:<9} {:>9.0} {:>9.0} {:>9.0}", p.stage, p.what, p.at_p50_us, p.at_p99_us, p.mean_us);
        }
        println!("  {:<20} {:>9.0} {:>9.0}", "sum (band mean)", self.band_p50_us, self.band_p99_us);
        println!("  {:<20} {:>9.0} {:>9.0}", "end-to-end", self.end_to_end_p50_us, self.end_to_end_p99_us);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use swarm_schemas::Header;

    fn trace(stage: TraceStage, seq: u64, instants: [i64; 5]) -> StageTrace {
        StageTrace {
            stage: stage as u32,
            vehicle_id: 0,
            sensor_id: 0,
            reserved: 0,
            sequence: seq,
            stamp_ns: 0,
            woken_ns: instants[0],
            taken_ns: instants[1],
            ready_ns: instants[2],
            computed_ns: instants[3],
            published_ns: instants[4],
        }
    }

    fn header(seq: u64, stamp: i64) -> Header {
        let mut h = Header { sequence: seq, ..Default::default() };
        h.stamp.ns = stamp;
        h
    }

    #[test]
    fn the_parts_of_a_scan_add_up_to_its_latency() {
        let mut join = TraceJoin::default();
        for seq in 0..100u64 {
            let t0 = seq as i64 * 40_000_000;
            let slow = (seq as i64 % 10) * 1000; // latencies differ from scan to scan
                                                 // Scanner woken 10 µs after the stamp, then each stage 20 µs after the one before
                                                 // published; transform woke before the scanner published (awake anyway).
            join.add(&trace(TraceStage::Scanner, seq, [t0 + 10_000, t0 + 10_000, t0 + 10_000, t0 + 50_000, t0 + 52_000]));
            join.add(&trace(TraceStage::Transform, seq, [t0 + 1_000, t0 + 60_000, t0 + 60_000, t0 + 100_000, t0 + 101_000]));
            join.add(&trace(TraceStage::Segment, seq, [t0 + 121_000, t0 + 121_000, t0 + 121_000, t0 + 200_000, t0 + 201_000]));
            join.add(&trace(TraceStage::Classify, seq, [t0 + 221_000, t0 + 222_000, t0 + 222_000, t0 + 300_000, t0 + 301_000]));
            let d = t0 + 321_000;
            join.add(&trace(TraceStage::Detect, seq, [d, d, d + 500 + slow, d + 100_000 + slow, d + 101_000 + slow]));
            // The reader took the set before the detect stage read its clock after sending.
            join.received(&header(seq, t0), d + 100_500 + slow);
        }
        let b = &join.breakdowns()[0];
        assert_eq!((b.scans, b.incomplete, b.disorder), (100, 0, 0), "{b:?}");
        let sum = |f: fn(&Part) -> f64| b.parts.iter().map(f).sum::<f64>();
        assert!((sum(|p| p.at_p50_us) - b.band_p50_us).abs() < 1e-6, "{b:?}");
        assert!((sum(|p| p.at_p99_us) - b.band_p99_us).abs() < 1e-6);
        let part = |stage: &str, what: &str| {
            let mean = b.parts.iter().find(|p| p.stage == stage && p.what == what).unwrap().mean_us;
            (mean * 1e6).round() / 1e6 // a mean of 100: rounding, not the figure
        };
        assert_eq!(part("scanner", "wake-up"), 10.0);
        assert_eq!(part("transform", "wake-up"), 0.0); // awake anyway
        assert_eq!(part("transform", "queued"), 8.0); // 52 → 60 µs
        assert_eq!(part("classify", "queued"), 1.0);
        assert_eq!(part("detect", "waited"), 5.0);
        // The set received before the send's clock reading: the send ends at the reception.
        assert_eq!(part("detect", "send"), 0.5);
        assert_eq!(part("reader", "delivery"), 0.0);
        // Band means straddle the percentiles.
        assert!((b.band_p50_us - b.end_to_end_p50_us).abs() / b.end_to_end_p50_us < 0.05, "{b:?}");
    }

    #[test]
    fn a_stage_without_records_gives_its_time_to_the_next_and_foreign_paths_end_in_detect() {
        let mut join = TraceJoin::default();
        let mut foreign = trace(TraceStage::Detect, 7, [300, 310, 310, 320, 320]);
        let mut scan = trace(TraceStage::Transform, 7, [100, 110, 110, 150, 160]);
        for t in [&mut foreign, &mut scan] {
            (t.vehicle_id, t.stamp_ns) = (1, 50);
            join.add(t);
        }
        let all = join.breakdowns();
        assert_eq!(all.len(), 1);
        let b = &all[0];
        assert_eq!(b.path, "v1/s0 → detect");
        assert_eq!((b.scans, b.incomplete), (1, 1));
        assert!((b.end_to_end_p50_us - 0.27).abs() < 1e-9); // 50 → 320 ns
        let total: f64 = b.parts.iter().map(|p| p.mean_us).sum();
        assert!((total - 0.27).abs() < 1e-9);
        assert!(b.parts.iter().all(|p| p.stage != "reader"));
    }
}

//! `swarm record`: joins a running instance read-only and writes its topics into MCAP.
//!
//! Two threads: this one waits on the topics' doorbells, takes every message out of shared
//! memory at once and encodes it as CDR into a buffer from a fixed pool; a writer thread puts
//! the buffers into the file and hands them back. When the writer falls behind and the pool is
//! empty, the message is dropped and counted (`overflow`) — the recorder never blocks on the
//! disk, and the pipeline never waits for the recorder (see [`crate::tap`]). Missed raw scans
//! (sequence gaps) are counted as `lost`. New topics are picked up once a second.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::mpsc;
use std::sync::Arc;
use std::time::{Duration, Instant};

use swarm_record::{RecordingWriter, WriterOptions};
use swarm_runtime::{FleetClock, Runtime};

use crate::tap;

/// What to record.
#[derive(Debug, Clone)]
pub struct RecordOptions {
    /// The instance's iceoryx2 prefix.
    pub prefix: String,
    /// The MCAP file (with rotation: `<stem>_000.mcap`, … beside it).
    pub output: PathBuf,
    /// Stop after this long; `None`: until SIGINT/SIGTERM or the instance ends.
    pub duration: Option<Duration>,
    /// Topic patterns ([`tap::topic_matches`]); empty: every pipeline topic.
    pub topics: Vec<String>,
    /// Rotate at this file size (bytes).
    pub max_file_bytes: Option<u64>,
    /// Rotate when a file spans this long.
    pub max_file_duration: Option<Duration>,
    /// Buffers between receiving and writing (messages).
    pub queue: usize,
    /// Nice value of the recorder's threads (0–19): the stages come first on a busy CPU; the
    /// recorder's lag is absorbed by its queue (iceoryx2's per-subscriber buffer and `queue`).
    pub nice: i32,
}

/// Per-topic figures of a recording session.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct TopicReport {
    /// Taken out of shared memory.
    pub received: u64,
    /// In the file.
    pub written: u64,
    /// Dropped because the writer was behind (pool empty).
    pub overflow: u64,
    /// Raw scans never seen (header sequence gaps).
    pub lost: u64,
    /// Message bytes written.
    pub bytes: u64,
}

/// What a recording session did.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct RecordReport {
    /// The files written.
    pub files: Vec<PathBuf>,
    /// Wall time recorded (s).
    pub seconds: f64,
    /// Per topic.
    pub topics: BTreeMap<String, TopicReport>,
}

impl RecordReport {
    /// Prints the per-topic table.
    pub fn print(&self) {
        let bytes: u64 = self.topics.values().map(|t| t.bytes).sum();
        println!(
            "recorded {:.1} s into {} ({} file{}), {:.0} kB/s",
            self.seconds,
            self.files.first().map_or("nothing".into(), |f| f.display().to_string()),
            self.files.len(),
            if self.files.len() == 1 { "" } else { "s" },
            bytes as f64 / self.seconds.max(1e-9) / 1e3
        );
        println!("{:<22} {:>9} {:>9} {:>9} {:>7} {:>12}", "topic", "received", "written", "overflow", "lost", "bytes");
        for (topic, t) in &self.topics {
            println!("{topic:<22} {:>9} {:>9} {:>9} {:>7} {:>12}", t.received, t.written, t.overflow, t.lost, t.bytes);
        }
    }
}

struct Filled {
    topic: Arc<str>,
    log_time_ns: u64,
    publish_time_ns: u64,
    data: Vec<u8>,
}

/// Records until the duration is over, a signal arrives (`signals`), or the instance ends.
pub fn record(options: &RecordOptions, signals: Option<&crate::TerminationSignals>) -> Result<RecordReport, String> {
    tap::joined(&options.prefix, "record", |runtime| record_in(runtime, options, signals))
}

fn record_in(
    runtime: &Runtime,
    options: &RecordOptions,
    signals: Option<&crate::TerminationSignals>,
) -> Result<RecordReport, String> {
    let mut clock = FleetClock::new(runtime, 1_000_000).map_err(|e| e.to_string())?;
    let mut metadata = BTreeMap::new();
    metadata.insert("prefix".to_string(), options.prefix.clone());
    metadata.insert("recorder".to_string(), format!("swarm {}", env!("CARGO_PKG_VERSION")));
    let writer_options = WriterOptions {
        max_file_bytes: options.max_file_bytes,
        max_file_ns: options.max_file_duration.map(|d| d.as_nanos() as u64),
        metadata,
        ..Default::default()
    };
    let mut writer = RecordingWriter::create(&options.output, writer_options).map_err(|e| e.to_string())?;

    let queue = options.queue.max(1);
    let (to_writer, from_recorder) = mpsc::sync_channel::<Filled>(queue);
    let (to_pool, pool) = mpsc::channel::<Vec<u8>>();
    for _ in 0..queue {
        to_pool.send(Vec::with_capacity(8 * 1024)).expect("the pool's receiver is alive");
    }
    let writer_thread = std::thread::Builder::new()
        .name("record-writer".into())
        .spawn(move || -> Result<RecordingWriter, String> {
            for m in from_recorder {
                writer.write(&m.topic, m.log_time_ns, m.publish_time_ns, &m.data).map_err(|e| e.to_string())?;
                let _ = to_pool.send(m.data);
            }
            Ok(writer)
        })
        .map_err(|e| format!("start the writer thread: {e}"))?;

    let started = Instant::now();
    let end = options.duration.map(|d| started + d);
    let mut names: BTreeMap<String, Arc<str>> = BTreeMap::new();
    let mut report = RecordReport::default();
    let mut last_sequence: BTreeMap<String, u64> = BTreeMap::new();
    let result = tap::follow_all(runtime, &options.topics, end, signals, |t, cdr, tapped| {
        let counts = match report.topics.get_mut(&t.topic) {
            Some(c) => c,
            None => report.topics.entry(t.topic.clone()).or_default(),
        };
        counts.received += 1;
        if let Some(seq) = tapped.sequence {
            if let Some(last) = last_sequence.get(&t.topic) {
                counts.lost += seq.saturating_sub(last + 1);
            }
            last_sequence.insert(t.topic.clone(), seq);
        }
        let Ok(mut data) = pool.try_recv() else {
            counts.overflow += 1;
            return Ok(());
        };
        data.clear();
        data.extend_from_slice(cdr); // into a pool buffer of the same size: no allocation
        let name = match names.get(&t.topic) {
            Some(n) => n.clone(),
            None => names.entry(t.topic.clone()).or_insert_with(|| Arc::from(t.topic.as_str())).clone(),
        };
        let log_time_ns = tapped.stamp_ns.unwrap_or_else(|| clock.now().stamp.ns).max(0) as u64;
        let publish_time_ns = swarm_schemas::host_now_ns().max(0) as u64;
        to_writer.send(Filled { topic: name, log_time_ns, publish_time_ns, data }).map_err(|_| "the writer stopped".to_string())
    });
    let failure = result.err();
    drop(to_writer);
    let writer = writer_thread.join().map_err(|_| "the writer thread panicked".to_string())??;
    let written = writer.counts().clone();
    report.files = writer.finish().map_err(|e| e.to_string())?;
    report.seconds = started.elapsed().as_secs_f64();
    for (topic, counts) in written {
        let t = report.topics.entry(topic).or_default();
        t.written = counts.written;
        t.bytes = counts.bytes;
    }
    match failure {
        Some(e) => Err(format!("recording stopped: {e} (the file holds what came before)")),
        None => Ok(report),
    }
}

//! `swarm bench`: the full process pipeline at the S300 scan rate, end-to-end latency from a
//! scan's acquisition stamp to the detections arriving at a subscriber, next to the same chain
//! called in one process.
//!
//! The simulated scanners publish each scan at its acquisition instant and stamp it with fleet
//! time = Unix time (error bound 0 for the benchmark), so `receive time − stamp` is the pipeline
//! latency: transform, segment, classify, detect and four iceoryx2 hops, plus the bench's own
//! hop. The in-process baseline runs transform + segment + classify for the ego and both peer
//! scans and then detection, back to back, on the same simulated scans.

use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use swarm_runtime::{topics, Runtime};
use swarm_schemas::{DetectionSet, LaserScan};
use swarm_sim::{ScanTruth, Scenario, Simulator};

use crate::chain::Chain;
use crate::latency::{Breakdown, TraceJoin, TraceReader};
use crate::stats::percentile;

/// Options of a benchmark run.
#[derive(Debug, Clone)]
pub struct BenchOptions {
    /// Measured time.
    pub duration: Duration,
    /// Run `stress-ng --cpu 2` alongside.
    pub stress: bool,
    /// Vehicle configuration (default: the built-in one); its scheduling section applies.
    pub config: Option<String>,
    /// Measure the pipeline a second time with `swarm record` recording every topic.
    pub record: bool,
    /// What the configuration is called in the report (its file name; "built-in").
    pub config_name: String,
}

/// Where and how a run was made, so that a saved report says it of itself.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct RunContext {
    /// Measured seconds.
    pub duration_s: f64,
    /// The vehicle configuration's name.
    pub config: String,
    /// The 1-minute load average when the run started.
    pub load_at_start: f64,
    /// CPUs online.
    pub cpus: usize,
    /// The CPU's model name (`/proc/cpuinfo`).
    pub cpu_model: String,
}

impl RunContext {
    /// This machine now, for a run of `duration_s` seconds under configuration `config`.
    fn now(duration_s: f64, config: &str) -> Self {
        let load = std::fs::read_to_string("/proc/loadavg").ok();
        let load_at_start = load.as_deref().and_then(|l| l.split_whitespace().next()?.parse().ok()).unwrap_or(f64::NAN);
        let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
        let model =
            cpuinfo.lines().find_map(|l| l.strip_prefix("model name")?.split_once(':').map(|(_, m)| m.trim().to_string()));
        Self {
            duration_s,
            config: config.to_string(),
            load_at_start,
            cpus: std::thread::available_parallelism().map_or(0, |n| n.get()),
            cpu_model: model.unwrap_or_default(),
        }
    }
}

/// The pipeline measured with the recorder attached.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct RecordedRun {
    /// Stamp → detections received, with the recorder running.
    pub processes: Latency,
    /// Ego scans without a detection set.
    pub dropped_scans: u64,
    /// Ego scans expected.
    pub expected_scans: u64,
    /// Recording size per second of the run.
    pub bytes_per_s: f64,
    /// Messages the recorder dropped or missed (overflow + lost).
    pub recorder_dropped: u64,
}

/// Latency summary (µs).
#[derive(Debug, Clone, Copy, serde::Serialize, serde::Deserialize)]
pub struct Latency {
    /// Samples.
    pub count: usize,
    /// Median.
    pub p50_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// 99.9th percentile.
    pub p999_us: f64,
    /// Largest.
    pub max_us: f64,
}

impl Latency {
    fn of(mut v: Vec<f64>) -> Self {
        let count = v.len();
        let p50_us = percentile(&mut v, 50.0);
        let p99_us = percentile(&mut v, 99.0);
        let p999_us = percentile(&mut v, 99.9);
        let max_us = v.last().copied().unwrap_or(f64::NAN);
        Self { count, p50_us, p99_us, p999_us, max_us }
    }
}

/// One stage's time in the in-process chain, per frame.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct StageTime {
    /// The stage.
    pub stage: String,
    /// Scans it works on per frame (the detect stage: one frame of them).
    pub scans: usize,
    /// Its time per frame (µs).
    pub time: Latency,
}

/// The chain the pipeline's stages run, in one process: transform, segment and classify of
/// every scan, then what the detect stage does with the frame (verify, remember, track, warn).
struct InProcess {
    chain: Chain,
    frame_end: crate::chain::FrameEnd,
}

impl InProcess {
    fn new(cfg: &crate::supervisor::config::VehicleConfig) -> Result<Self, String> {
        Ok(Self { chain: cfg.chain()?, frame_end: crate::chain::FrameEnd::new(&cfg.chain_config()) })
    }

    /// One frame of `scans` (the ego's first): each stage's time (µs).
    fn run(&mut self, ego: u32, scans: &[Box<LaserScan>]) -> Result<[f64; 4], crate::chain::ChainError> {
        let chain = &mut self.chain;
        let reported = scans[0].header.vehicle_pose;
        let mut lap = Instant::now();
        let mut took = [0.0; 4];
        let mut next = |took: &mut f64| {
            *took = lap.elapsed().as_secs_f64() * 1e6;
            lap = Instant::now();
        };
        chain.reset();
        for s in scans {
            chain.transform(s, ego, &reported)?;
        }
        next(&mut took[0]);
        (0..scans.len()).for_each(|i| chain.segment(i));
        next(&mut took[1]);
        (0..scans.len()).for_each(|i| chain.classify(i));
        next(&mut took[2]);
        let pose = chain.frame_pose().unwrap_or(reported);
        self.frame_end.run(chain, &pose, &scans[0].header);
        next(&mut took[3]);
        Ok(took)
    }
}

/// What `swarm bench` measured.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct BenchReport {
    /// Where and how it was measured.
    #[serde(default)]
    pub context: RunContext,
    /// Pipeline of processes: stamp → detections received.
    pub processes: Latency,
    /// The same chain in one process.
    pub in_process: Latency,
    /// Ego scans without a detection set (gaps in the sequence numbers).
    pub dropped_scans: u64,
    /// Ego scans expected in the measured time.
    pub expected_scans: u64,
    /// Whether stress-ng ran.
    pub stressed: bool,
    /// The same pipeline again with the recorder (`--record`).
    pub recorded: Option<RecordedRun>,
    /// Where the time went: the ego's path, then each foreign stream's (see [`crate::latency`]).
    #[serde(default)]
    pub breakdown: Vec<Breakdown>,
    /// The in-process chain's time per stage (all scans of a frame).
    #[serde(default)]
    pub in_process_stages: Vec<StageTime>,
    /// CPU time of the pipeline's processes (the supervisor and every stage) per ego scan, over
    /// the measured time (µs); each ego scan's frame holds the peers' scans too.
    #[serde(default)]
    pub cpu_per_scan_us: Option<f64>,
    /// CPU time the hypervisor took from this VM over the measured time (ms, summed over the
    /// CPUs; [`crate::cpu::steal_ns`]): a tail that comes with steal is the host's.
    #[serde(default)]
    pub steal_ms: Option<f64>,
    /// Every latency sample (µs) per series: for `--plot`, and for pooling windows of several
    /// runs (`benches/dora/run.sh`).
    #[serde(default)]
    pub samples: Vec<(String, Vec<f64>)>,
}

struct KillOnDrop(Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        // SAFETY: signalling our own child.
        unsafe {
            libc::kill(self.0.id() as i32, libc::SIGTERM);
        }
        let _ = self.0.wait();
    }
}

/// Runs the benchmark.
pub fn run(options: &BenchOptions) -> Result<BenchReport, Box<dyn std::error::Error>> {
    let prefix = format!("bench{}_", std::process::id());
    let context = RunContext::now(options.duration.as_secs_f64(), &options.config_name);
    let base = options.config.clone().unwrap_or_else(|| crate::supervisor::config::DEFAULT_VEHICLE_TOML.to_string());
    // Exact stamps: a zero error bound, so receive time − stamp is the pipeline's latency.
    let text =
        base.replace("source = \"sim\"", "source = \"sim\"\nerror_bound_ms = 0.0").replace("print_every = 5", "print_every = 0");
    let cfg = crate::supervisor::config::VehicleConfig::from_toml(&text)?;

    let dir = std::env::temp_dir().join(&prefix);
    std::fs::create_dir_all(&dir)?;
    let path = dir.join("vehicle.toml");
    std::fs::write(&path, &text)?;

    let warmup = Duration::from_secs(3);
    let total = options.duration + warmup + Duration::from_secs(1);
    let runs = 1 + options.record as u64; // stress-ng covers both runs with --record
    let stress = if options.stress {
        Some(KillOnDrop(
            Command::new("stress-ng")
                .args(["--cpu", "2", "--timeout", &format!("{}s", runs * total.as_secs() + 4)])
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .map_err(|e| format!("stress-ng: {e} (install it: apt-get install stress-ng)"))?,
        ))
    } else {
        None
    };
    let measured = measure_pipeline(&prefix, &path, &cfg, warmup, options.duration, None)?;
    let recorded = if options.record {
        let file = dir.join("bench.mcap");
        let with = measure_pipeline(&format!("{prefix}r_"), &path, &cfg, warmup, options.duration, Some(&file))?;
        Some(with)
    } else {
        None
    };
    let _ = std::fs::remove_dir_all(&dir);
    let (latencies, received, expected) = (measured.latencies, measured.received, measured.expected);
    let (breakdown, cpu_per_scan_us, steal_ms) = (measured.breakdown, measured.cpu_per_scan_us, measured.steal_ms);

    // The baseline runs under the same load (stress-ng keeps running until it is done).

    // In-process baseline on the same scenario: the stages' work on the same three scans, set
    // up from the same configuration, back to back.
    let scenario = Scenario::livinglab();
    let (ego, peers) = (scenario.ego, scenario.peers.clone());
    let mut sim = Simulator::new(scenario);
    let frames = (expected.max(100)) as usize;
    let mut chain = InProcess::new(&cfg)?;
    let mut truth = ScanTruth::default();
    let mut scans: Vec<Box<LaserScan>> = (0..1 + peers.len()).map(|_| Box::default()).collect();
    let mut baseline = Vec::with_capacity(frames);
    let mut stage_us: [Vec<f64>; 4] = std::array::from_fn(|_| Vec::with_capacity(frames));
    for k in 0..frames as u64 {
        sim.scan(ego, k, &mut scans[0], &mut truth);
        let t = truth.time_s;
        for (i, &p) in peers.iter().enumerate() {
            sim.scan(p, sim.nearest_scan(p, t), &mut scans[i + 1], &mut truth);
        }
        let took = chain.run(ego, &scans)?;
        baseline.push(took.iter().sum::<f64>());
        for (v, t) in stage_us.iter_mut().zip(took) {
            v.push(t);
        }
    }
    let in_process_stages = ["transform", "segment", "classify", "detect"]
        .iter()
        .zip(stage_us)
        .map(|(stage, us)| StageTime {
            stage: stage.to_string(),
            scans: if *stage == "detect" { 1 } else { scans.len() },
            time: Latency::of(us),
        })
        .collect();
    drop(stress);
    let mut samples = vec![("processes".to_string(), latencies.clone()), ("in one process".to_string(), baseline.clone())];
    if let Some(r) = &recorded {
        samples.push(("processes + recorder".to_string(), r.latencies.clone()));
    }
    Ok(BenchReport {
        context,
        samples,
        processes: Latency::of(latencies),
        in_process: Latency::of(baseline),
        dropped_scans: expected.saturating_sub(received),
        expected_scans: expected,
        stressed: options.stress,
        breakdown,
        in_process_stages,
        cpu_per_scan_us: Some(cpu_per_scan_us).filter(|c| c.is_finite()),
        steal_ms,
        recorded: recorded.map(|r| RecordedRun {
            dropped_scans: r.expected.saturating_sub(r.received),
            expected_scans: r.expected,
            bytes_per_s: r.recording_bytes as f64 / r.seconds,
            recorder_dropped: r.recorder_dropped,
            processes: Latency::of(r.latencies),
        }),
    })
}

struct Measured {
    latencies: Vec<f64>,
    cpu_per_scan_us: f64,
    steal_ms: Option<f64>,
    breakdown: Vec<Breakdown>,
    received: u64,
    expected: u64,
    recording_bytes: u64,
    recorder_dropped: u64,
    seconds: f64,
}

/// One `swarm run` of the pipeline in instance `prefix`, with `swarm record` into `record` if given.
fn measure_pipeline(
    prefix: &str,
    path: &std::path::Path,
    cfg: &crate::supervisor::config::VehicleConfig,
    warmup: Duration,
    duration: Duration,
    record: Option<&std::path::Path>,
) -> Result<Measured, Box<dyn std::error::Error>> {
    let total = duration + warmup + Duration::from_secs(1);
    let exe = std::env::current_exe()?;
    let supervisor = KillOnDrop(
        Command::new(exe)
            .args(["run", "--prefix", prefix, "--duration", &total.as_secs_f64().to_string(), "--config"])
            .arg(&path)
            .stdout(Stdio::null())
            .spawn()?,
    );
    let recorder = match record {
        Some(file) => Some((
            Command::new(std::env::current_exe()?)
                .args(["record", "--prefix", prefix, "-o"])
                .arg(file)
                .stdout(Stdio::piped())
                .spawn()?,
            file.to_path_buf(),
        )),
        None => None,
    };
    let runtime = Runtime::new(prefix, "bench")?;
    let detections = runtime.subscriber::<DetectionSet>(topics::DETECTIONS)?;
    let started = Instant::now();
    let mut latencies = Vec::new();
    let (mut first, mut last) = (None::<u64>, 0u64);
    let mut received = 0u64;
    let mut realtime = false;
    let mut traces: Option<TraceReader> = None;
    let mut join = TraceJoin::default();
    let mut cpu = None;
    while started.elapsed() < warmup + duration {
        let next = detections.receive_timeout(Duration::from_millis(200))?;
        if let Some(t) = &mut traces {
            t.drain(&mut join)?;
        }
        let Some(d) = next else { continue };
        if started.elapsed() < warmup {
            if !realtime {
                // The bench's own subscriber is the last hop: it runs with the detect stage's
                // scheduling (once the pipeline is up), or under load its wake-up would be
                // measured instead of the pipeline's.
                crate::supervisor::apply_scheduling("bench", 0, &cfg.scheduling_of("detect"));
                realtime = true;
            }
            continue;
        }
        let now = swarm_schemas::host_now_ns();
        if traces.is_none() {
            // Every stage is up after the warm-up: its trace topic exists.
            traces = Some(TraceReader::open(&runtime)?);
            cpu = Some(crate::cpu::TreeCpu::start(supervisor.0.id()));
            continue;
        }
        join.received(&d.header, now);
        latencies.push((now - d.header.stamp.ns) as f64 / 1e3);
        first.get_or_insert(d.header.sequence);
        last = last.max(d.header.sequence);
        received += 1;
    }
    let cpu_seconds = cpu.map_or(f64::NAN, |c| c.seconds());
    let steal_ms = cpu.and_then(|c| c.steal_ms());
    // The last scans' records come after their detections.
    std::thread::sleep(Duration::from_millis(50));
    if let Some(t) = &mut traces {
        t.drain(&mut join)?;
    }
    drop(traces);
    drop(detections);
    drop(runtime);
    drop(supervisor);
    let (recording_bytes, recorder_dropped) = match recorder {
        Some(r) => finish_recorder(r)?,
        None => (0, 0),
    };
    let _ = swarm_runtime::cleanup_instance(prefix);
    let expected = first.map_or(0, |f| last - f + 1);
    if received == 0 {
        return Err("no detections arrived from the pipeline (its log is on stderr)".into());
    }

    Ok(Measured {
        latencies,
        cpu_per_scan_us: cpu_seconds * 1e6 / received.max(1) as f64,
        steal_ms,
        received,
        expected,
        recording_bytes,
        recorder_dropped,
        seconds: duration.as_secs_f64(),
        breakdown: join.breakdowns(),
    })
}

/// Stops the recorder (SIGTERM), returns the recording's size and what it dropped.
fn finish_recorder((child, file): (Child, std::path::PathBuf)) -> Result<(u64, u64), Box<dyn std::error::Error>> {
    // SAFETY: signalling our own child.
    unsafe {
        libc::kill(child.id() as i32, libc::SIGTERM);
    }
    let out = child.wait_with_output()?;
    if !out.status.success() {
        return Err(format!("the recorder failed: {}", String::from_utf8_lossy(&out.stdout)).into());
    }
    // Its table: topic received written overflow lost bytes.
    let dropped = String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            Some(f.get(3)?.parse::<u64>().ok()? + f.get(4)?.parse::<u64>().ok()?)
        })
        .sum();
    Ok((std::fs::metadata(&file)?.len(), dropped))
}

impl BenchReport {
    /// The runs as one Markdown table, a row per run (and one more for its recorder run): what
    /// the docs include verbatim, so that a figure there is the figure of a saved run.
    pub fn markdown(reports: &[BenchReport]) -> String {
        let mut t = String::from(
            "| run | n | p50 µs | p99 µs | p99.9 µs | max µs | in one process p50 / p99 µs | p50 ratio | dropped | load at start |\n\
             |---|---|---|---|---|---|---|---|---|---|\n",
        );
        for r in reports {
            let c = &r.context;
            let run = r.run_name();
            let row = |t: &mut String, name: &str, l: &Latency, dropped: u64, expected: u64| {
                t.push_str(&format!(
                    "| {name} | {} | {:.0} | {:.0} | {:.0} | {:.0} | {:.0} / {:.0} | {:.2} | {dropped} of {expected} | {:.2} |\n",
                    l.count,
                    l.p50_us,
                    l.p99_us,
                    l.p999_us,
                    l.max_us,
                    r.in_process.p50_us,
                    r.in_process.p99_us,
                    l.p50_us / r.in_process.p50_us,
                    c.load_at_start,
                ));
            };
            row(&mut t, &run, &r.processes, r.dropped_scans, r.expected_scans);
            if let Some(rec) = &r.recorded {
                let name =
                    format!("{run}, + recorder ({:.0} kB/s, {} dropped by it)", rec.bytes_per_s / 1e3, rec.recorder_dropped);
                row(&mut t, &name, &rec.processes, rec.dropped_scans, rec.expected_scans);
            }
        }
        let machines: std::collections::BTreeSet<String> =
            reports.iter().map(|r| format!("{} × {}", r.context.cpus, r.context.cpu_model)).collect();
        let machines: Vec<String> = machines.into_iter().collect();
        t.push_str(&format!("\nMachine: {}.\n", machines.join("; ")));
        t
    }

    /// What the run is called in tables: load, configuration, duration.
    fn run_name(&self) -> String {
        let c = &self.context;
        let load = if self.stressed { "`stress-ng --cpu 2`" } else { "idle" };
        let config = if c.config.is_empty() { "built-in".to_string() } else { format!("`{}`", c.config) };
        format!("{load}, {config}, {:.0} s", c.duration_s)
    }

    /// The ego paths' breakdowns of the runs side by side as one Markdown table (a column pair,
    /// at p50 and at p99, per run), then each run's foreign streams into the detect stage.
    pub fn breakdown_markdown(reports: &[BenchReport]) -> String {
        let ego: Vec<Option<&Breakdown>> = reports.iter().map(|r| r.breakdown.first()).collect();
        let mut rows: Vec<(String, String)> = Vec::new();
        for b in ego.iter().flatten() {
            for p in b.shown_parts() {
                let key = (p.stage.clone(), p.what.clone());
                if !rows.contains(&key) {
                    rows.push(key);
                }
            }
        }
        // Path order: the order of the first breakdown's parts.
        let order = |k: &(String, String)| {
            ego.iter().flatten().next().and_then(|b| b.parts.iter().position(|p| (&p.stage, &p.what) == (&k.0, &k.1)))
        };
        rows.sort_by_key(|k| order(k).unwrap_or(usize::MAX));
        let mut t = String::from("| stage | part |");
        let mut rule = String::from("|---|---|");
        for r in reports {
            t.push_str(&format!(" {} at p50 µs | at p99 µs |", r.run_name()));
            rule.push_str("---|---|");
        }
        t.push('\n');
        t.push_str(&rule);
        t.push('\n');
        let cell = |b: Option<&Breakdown>, f: &dyn Fn(&Breakdown) -> (f64, f64)| match b {
            Some(b) => {
                let (p50, p99) = f(b);
                format!(" {p50:.0} | {p99:.0} |")
            }
            None => " – | – |".to_string(),
        };
        for (stage, what) in &rows {
            t.push_str(&format!("| {stage} | {what} |"));
            for b in &ego {
                t.push_str(&cell(*b, &|b| {
                    let p = b.parts.iter().find(|p| (&p.stage, &p.what) == (stage, what));
                    p.map_or((0.0, 0.0), |p| (p.at_p50_us, p.at_p99_us))
                }));
            }
            t.push('\n');
        }
        t.push_str("| **sum** (the band's mean) | |");
        for b in &ego {
            t.push_str(&cell(*b, &|b| (b.band_p50_us, b.band_p99_us)));
        }
        t.push_str("\n| end-to-end percentile | |");
        for b in &ego {
            t.push_str(&cell(*b, &|b| (b.end_to_end_p50_us, b.end_to_end_p99_us)));
        }
        t.push_str("\n\n| run | path | scans | p50 µs | p99 µs |\n|---|---|---|---|---|\n");
        for r in reports {
            for b in &r.breakdown {
                t.push_str(&format!(
                    "| {} | {} | {} | {:.0} | {:.0} |\n",
                    r.run_name(),
                    b.path,
                    b.scans,
                    b.end_to_end_p50_us,
                    b.end_to_end_p99_us
                ));
            }
        }
        t
    }

    /// Draws the ego paths' breakdowns of the runs as stacked bars (p50 and p99 of each run).
    pub fn plot_breakdown(reports: &[BenchReport], path: &std::path::Path) -> Result<(), Box<dyn std::error::Error>> {
        let mut bars = Vec::new();
        for r in reports {
            let Some(b) = r.breakdown.first() else { continue };
            let name = r.run_name().replace('`', "");
            for (label, at_p99) in [("p50", false), ("p99", true)] {
                let segments = b
                    .parts
                    .iter()
                    .map(|p| (p.stage.clone(), p.what.clone(), if at_p99 { p.at_p99_us } else { p.at_p50_us }))
                    .collect();
                bars.push((format!("{name}: {label}"), segments));
            }
        }
        if bars.is_empty() {
            return Err("no run holds a breakdown".into());
        }
        let path_name = reports.iter().find_map(|r| r.breakdown.first()).map_or(String::new(), |b| b.path.clone());
        crate::plot::breakdown_svg(&format!("where the time goes: {path_name}"), &bars, path)
    }

    /// Draws the latency distributions into an SVG file.
    pub fn plot(&self, path: &std::path::Path) -> Result<(), Box<dyn std::error::Error>> {
        let series: Vec<(&str, &[f64])> = self.samples.iter().map(|(n, v)| (n.as_str(), v.as_slice())).collect();
        let load = if self.stressed { "under stress-ng --cpu 2" } else { "idle" };
        crate::plot::latency_svg(&format!("end-to-end latency, scan stamp → detections ({load})"), &series, path)
    }

    /// Prints the report.
    pub fn print(&self) {
        let row = |name: &str, l: &Latency| {
            println!("{name:<22} {:>7} {:>9.0} {:>9.0} {:>9.0} {:>9.0}", l.count, l.p50_us, l.p99_us, l.p999_us, l.max_us);
        };
        println!("end-to-end latency, µs ({}):", if self.stressed { "under stress-ng --cpu 2" } else { "idle" });
        println!("{:<22} {:>7} {:>9} {:>9} {:>9} {:>9}", "", "n", "p50", "p99", "p99.9", "max");
        row("processes (iceoryx2)", &self.processes);
        row("in one process", &self.in_process);
        println!(
            "p50 ratio processes / in-process: {:.2}; dropped scans: {} of {}",
            self.processes.p50_us / self.in_process.p50_us,
            self.dropped_scans,
            self.expected_scans
        );
        if !self.in_process_stages.is_empty() {
            let parts: Vec<String> = self
                .in_process_stages
                .iter()
                .map(|s| format!("{} {:.0} ({} scan{})", s.stage, s.time.p50_us, s.scans, if s.scans == 1 { "" } else { "s" }))
                .collect();
            println!("in one process, p50 per stage, µs: {}", parts.join(", "));
        }
        if let Some(cpu) = self.cpu_per_scan_us {
            println!("CPU of the pipeline's processes per ego scan: {cpu:.0} µs");
        }
        if let Some(steal) = self.steal_ms {
            println!("CPU time the hypervisor took from this VM while measuring (steal): {steal:.0} ms");
        }
        for b in &self.breakdown {
            b.print();
        }
        if let Some(r) = &self.recorded {
            row("processes + recorder", &r.processes);
            println!(
                "p50 with / without the recorder: {:.3}; dropped scans: {} of {}; recording {:.0} kB/s, {} messages dropped by the recorder",
                r.processes.p50_us / self.processes.p50_us,
                r.dropped_scans,
                r.expected_scans,
                r.bytes_per_s / 1e3,
                r.recorder_dropped
            );
        }
    }
}

/// What `cargo bench` measured, from criterion's own estimates (`target/criterion`): each
/// bench's time per iteration as criterion prints it (the slope of its linear sampling, else the
/// mean) and its 95 % interval, with the machine.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct CriterionSummary {
    /// Where it was summarised (the machine; the benches ran there before).
    pub context: RunContext,
    /// The benches, by id.
    pub benches: Vec<CriterionBench>,
}

/// One criterion bench's estimate.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct CriterionBench {
    /// Criterion's id (group and function).
    pub id: String,
    /// Time per iteration (ns): criterion's slope estimate, else its mean.
    pub time_ns: f64,
    /// Its 95 % confidence interval (ns).
    pub interval_ns: (f64, f64),
}

impl CriterionSummary {
    /// The benches under criterion's directory `dir` whose id contains one of `matching` (all
    /// when empty), by id.
    pub fn read(dir: &std::path::Path, matching: &[String]) -> Result<Self, Box<dyn std::error::Error>> {
        fn walk(dir: &std::path::Path, found: &mut Vec<std::path::PathBuf>) -> std::io::Result<()> {
            for entry in std::fs::read_dir(dir)? {
                let path = entry?.path();
                if path.ends_with("new") && path.join("estimates.json").is_file() {
                    found.push(path);
                } else if path.is_dir() {
                    walk(&path, found)?;
                }
            }
            Ok(())
        }
        let mut found = Vec::new();
        walk(dir, &mut found).map_err(|e| format!("{}: {e}", dir.display()))?;
        let mut benches = Vec::new();
        for new in found {
            let read = |name: &str| -> Result<serde_json::Value, Box<dyn std::error::Error>> {
                let path = new.join(name);
                let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
                Ok(serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?)
            };
            let (bench, estimates) = (read("benchmark.json")?, read("estimates.json")?);
            let id = bench["full_id"].as_str().ok_or_else(|| format!("{}: no full_id", new.display()))?.to_string();
            if !matching.is_empty() && !matching.iter().any(|m| id.contains(m.as_str())) {
                continue;
            }
            let estimate = if estimates["slope"].is_object() { &estimates["slope"] } else { &estimates["mean"] };
            let number = |v: &serde_json::Value| v.as_f64().ok_or_else(|| format!("{}: no estimate", new.display()));
            let interval = &estimate["confidence_interval"];
            benches.push(CriterionBench {
                id,
                time_ns: number(&estimate["point_estimate"])?,
                interval_ns: (number(&interval["lower_bound"])?, number(&interval["upper_bound"])?),
            });
        }
        if benches.is_empty() {
            return Err(format!("no criterion estimates under {} match", dir.display()).into());
        }
        benches.sort_by(|a, b| a.id.cmp(&b.id));
        Ok(Self { context: RunContext::now(0.0, ""), benches })
    }

    /// The benches as one Markdown table (µs), what the docs include verbatim.
    pub fn markdown(&self) -> String {
        let mut t = String::from("| bench | µs per iteration | 95 % interval µs |\n|---|---|---|\n");
        for b in &self.benches {
            let us = |ns: f64| if ns < 10_000.0 { format!("{:.2}", ns / 1e3) } else { format!("{:.1}", ns / 1e3) };
            let (lo, hi) = b.interval_ns;
            t.push_str(&format!("| {} | {} | {} – {} |\n", b.id, us(b.time_ns), us(lo), us(hi)));
        }
        let c = &self.context;
        t.push_str(&format!("\nMachine: {} × {} (where criterion's estimates were read).\n", c.cpus, c.cpu_model));
        t
    }
}

/// A report saved by `swarm bench --json`: a pipeline run or a criterion summary.
#[derive(Debug, Clone, serde::Deserialize)]
#[serde(untagged)]
pub enum SavedBench {
    /// `swarm bench` of the pipeline.
    Pipeline(BenchReport),
    /// `swarm bench --criterion`.
    Criterion(CriterionSummary),
}

impl SavedBench {
    /// Reads a saved report.
    pub fn load(path: &std::path::Path) -> Result<Self, Box<dyn std::error::Error>> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        Ok(serde_json::from_str(&text).map_err(|_| format!("{}: not a `swarm bench --json` report", path.display()))?)
    }
}

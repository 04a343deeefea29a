//! The perception chain as a dora-rs dataflow (`dataflow.yml`), measured beside the process
//! pipeline by `run.sh`: the pipeline's stages — three simulated scanners, transform, segment,
//! classify, detect — each a dora node calling the project's libraries as its stage process does,
//! set up from the same vehicle configuration, and a sink that measures what `swarm bench`
//! measures: a scan's acquisition stamp → its detection set received.
//!
//! Messages are the project's fixed-size message types as raw bytes (dora `UInt8` arrays, passed
//! in shared memory from dora's zero-copy threshold up). A message is read in place where dora's
//! buffer is aligned for its type and copied once where it is not (the sink reports how often);
//! a result is computed into the node's own buffer and copied into dora's sample, so that a
//! refused input sends nothing (dora takes a payload through a closure that cannot decline).
//!
//! What differs from the stage processes, and why it does not favour either side: the scans carry
//! the simulator's pose (no localise stage; it is off the scan's path in the pipeline too), and
//! the detect node does not hold an ego frame for late foreign frames (the peers' scans come
//! 3 and 6 ms before the ego's; the pipeline's detect waited 4 µs at p50 for them).

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use dora_node_api::dora_core::config::DataId;
use dora_node_api::{DoraArray, DoraNode, Event, MetadataParameters};
use swarm::supervisor::config::VehicleConfig;
use swarm_schemas::{CandidateSet, DetectionSet, FleetStamp, Header, LaserScan, LineScan, PointScan, Zeroable};

type Error = Box<dyn std::error::Error>;

fn main() -> Result<(), Error> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let role = args.first().map(String::as_str).unwrap_or("");
    let cfg = vehicle_config()?;
    // The stage's scheduling from the same configuration as the pipeline's stages get it (set
    // before dora's threads start, so they inherit it).
    let stage = match role {
        "scanner" => cfg.scanners.iter().find(|s| Some(s.vehicle.to_string()) == args.get(1).cloned()).map(|s| s.name.clone()),
        "sink" => Some("detect".to_string()), // as the bench's own subscriber
        "compare" => None,
        other => Some(other.to_string()),
    };
    if std::env::var_os("SWARM_DORA_SCHEDULING").is_some() {
        if let Some(stage) = &stage {
            swarm::supervisor::apply_scheduling(stage, 0, &cfg.scheduling_of(stage));
        }
    }
    match role {
        "scanner" => scanner(args.get(1).ok_or("scanner VEHICLE")?.parse()?),
        "transform" => transform(&cfg),
        "segment" => segment(&cfg),
        "classify" => classify(&cfg),
        "detect" => detect(&cfg),
        "sink" => sink(),
        "compare" => compare(args.get(1).ok_or("compare DIR")?),
        _ => Err("usage: swarm-dora scanner VEHICLE | transform | segment | classify | detect | sink | compare DIR".into()),
    }
}

/// The configuration `swarm bench` runs: the built-in one (or `SWARM_CONFIG`) with exact stamps.
fn vehicle_config() -> Result<VehicleConfig, Error> {
    let text = match std::env::var("SWARM_CONFIG") {
        Ok(path) => std::fs::read_to_string(&path).map_err(|e| format!("{path}: {e}"))?,
        Err(_) => swarm::supervisor::config::DEFAULT_VEHICLE_TOML.to_string(),
    };
    Ok(VehicleConfig::from_toml(&text)?)
}

fn env_f64(key: &str) -> Result<f64, Error> {
    Ok(std::env::var(key).map_err(|_| format!("{key} is not set (run.sh sets it)"))?.parse()?)
}

/// `data` as a `T` written by another node of this build: in place when dora's buffer is aligned
/// for it, else copied into `scratch`. `None`: not a `T` (wrong size).
fn view<'a, T: Zeroable>(data: &'a DoraArray, scratch: &'a mut T, copies: &mut u64) -> Option<&'a T> {
    let bytes: &[u8] = data.try_into().ok()?;
    if bytes.len() != std::mem::size_of::<T>() {
        return None;
    }
    if (bytes.as_ptr() as usize) % std::mem::align_of::<T>() == 0 {
        // SAFETY: size and alignment checked; the bytes are a `T` another node of this build wrote.
        return Some(unsafe { &*(bytes.as_ptr() as *const T) });
    }
    *copies += 1;
    // SAFETY: as above; `scratch` is a `T` of that size.
    unsafe { std::ptr::copy_nonoverlapping(bytes.as_ptr(), scratch as *mut T as *mut u8, bytes.len()) };
    Some(scratch)
}

/// Sends `value` on output `id` (its bytes copied into dora's sample).
fn send<T: Zeroable>(node: &mut DoraNode, id: &str, value: &T) -> Result<(), Error> {
    // SAFETY: a `T` is `size_of::<T>()` initialised bytes (the schemas' types have no padding
    // holes that matter to a byte copy between processes of one build).
    let bytes = unsafe { std::slice::from_raw_parts(value as *const T as *const u8, std::mem::size_of::<T>()) };
    node.send_output_raw(DataId::from(id.to_owned()), MetadataParameters::default(), bytes.len(), |out| {
        out.copy_from_slice(bytes)
    })?;
    Ok(())
}

/// A simulated scanner: scan k of `vehicle` cast half a period ahead and sent at its instant
/// `start + phase + k / rate`, stamped with that instant (error bound 0, as in `swarm bench`).
fn scanner(vehicle: u32) -> Result<(), Error> {
    let start_unix_ns = env_f64("SWARM_START_UNIX_NS")? as i64;
    let seconds = env_f64("SWARM_DORA_SECONDS")?;
    let (mut node, _events) = DoraNode::init_from_env()?;
    let mut scenario = swarm_sim::Scenario::livinglab();
    scenario.clock.epoch_ns = start_unix_ns;
    let spec = scenario.vehicle(vehicle).ok_or("vehicle not in the scenario")?.clone();
    let rate = scenario.sensor.scan_rate_hz;
    let mut sim = swarm_sim::Simulator::new(scenario);
    let mut truth = swarm_sim::ScanTruth::default();
    let mut scan: Box<LaserScan> = Box::default();
    let sim_time = || (swarm_schemas::host_now_ns() - start_unix_ns) as f64 / 1e9;
    let mut seq = swarm_sim::pacing(sim_time(), spec.scan_phase_s, rate).0.map_or(0, |k| k + 1);
    // Cast half a period before the instant, as the stage does: while the chain is idle.
    let lead_ns = (0.5e9 / rate) as i64;
    while sim_time() < seconds {
        let t = sim.scan_time(vehicle, seq);
        sleep_until(start_unix_ns + (t * 1e9).round() as i64 - lead_ns);
        sim.scan_from(vehicle, 0, &spec.mount, seq, t, &mut scan, &mut truth);
        let instant_ns = start_unix_ns + (t * 1e9).round() as i64;
        scan.header.stamp = FleetStamp { ns: instant_ns, error_bound_ns: 0, master_bound_ns: 0, master_reign: 0 };
        sleep_until(instant_ns);
        send(&mut node, "scan", &*scan)?;
        seq += 1;
    }
    Ok(())
}

/// Sleeps until host time `unix_ns` (an absolute deadline: no drift, no slack beyond the timer's).
fn sleep_until(unix_ns: i64) {
    let ts = libc::timespec { tv_sec: unix_ns.div_euclid(1_000_000_000), tv_nsec: unix_ns.rem_euclid(1_000_000_000) };
    // SAFETY: a plain syscall with a valid timespec; EINTR just returns early.
    unsafe { libc::clock_nanosleep(libc::CLOCK_REALTIME, libc::TIMER_ABSTIME, &ts, std::ptr::null_mut()) };
}

/// The transform stage: every scan into the ego's frame (aligned to the map, as the stage does).
fn transform(cfg: &VehicleConfig) -> Result<(), Error> {
    let ego = cfg.vehicle.id;
    let mut transformer = cfg.chain()?.transformer;
    let (mut node, mut events) = DoraNode::init_from_env()?;
    let (mut scratch, mut out): (Box<LaserScan>, Box<PointScan>) = (Box::default(), Box::default());
    let (mut copies, mut refused) = (0u64, 0u64);
    let mut ego_pose = None;
    while let Some(event) = events.recv() {
        let Event::Input { data, .. } = event else { continue };
        let Some(scan) = view(&data, &mut *scratch, &mut copies) else {
            refused += 1;
            continue;
        };
        if scan.header.vehicle_id == ego {
            ego_pose = Some(transformer.vehicle_pose(scan));
        }
        let Some(pose) = ego_pose else { continue };
        if transformer.transform(scan, ego, &pose, &mut out).is_err() {
            refused += 1;
            continue;
        }
        send(&mut node, "points", &*out)?;
    }
    eprintln!("transform: {copies} inputs copied, {refused} refused");
    Ok(())
}

/// The segment stage: points → lines.
fn segment(cfg: &VehicleConfig) -> Result<(), Error> {
    let mut extractor = cfg.chain()?.extractor;
    let (mut node, mut events) = DoraNode::init_from_env()?;
    let (mut scratch, mut out): (Box<PointScan>, Box<LineScan>) = (Box::default(), Box::default());
    let mut copies = 0;
    while let Some(event) = events.recv() {
        let Event::Input { data, .. } = event else { continue };
        let Some(points) = view(&data, &mut *scratch, &mut copies) else { continue };
        if !points.points.is_consistent() {
            continue;
        }
        extractor.extract(points, &mut out);
        send(&mut node, "lines", &*out)?;
    }
    eprintln!("segment: {copies} inputs copied");
    Ok(())
}

/// Received messages kept by their scan's key until their partner comes (the stages' `Pairing`;
/// dora delivers a node's inputs in one stream, in the order they arrive, so either may be first).
struct Pending {
    kept: VecDeque<((u32, u32, u64), DoraArray)>,
    capacity: usize,
    /// Messages dropped unpaired (their partner never came in time).
    unpaired: u64,
}

impl Pending {
    fn new(capacity: usize) -> Self {
        Self { kept: VecDeque::with_capacity(capacity + 1), capacity, unpaired: 0 }
    }

    fn keep(&mut self, h: &Header, data: DoraArray) {
        if self.kept.len() == self.capacity {
            self.kept.pop_front();
            self.unpaired += 1;
        }
        self.kept.push_back((key_of(h), data));
    }

    /// The partner of `data` (header `h`) if it is kept; else `data` is kept for it.
    fn pair(&mut self, partners: &mut Pending, h: &Header, data: DoraArray) -> Option<DoraArray> {
        let found = partners.take(h);
        if found.is_none() {
            self.keep(h, data);
        }
        found
    }

    fn take(&mut self, h: &Header) -> Option<DoraArray> {
        let at = self.kept.iter().position(|(k, _)| *k == key_of(h))?;
        self.kept.remove(at).map(|(_, d)| d)
    }
}

fn key_of(h: &Header) -> (u32, u32, u64) {
    (h.vehicle_id, h.sensor_id, h.sequence)
}

/// The header of a message of type `T` (every message type starts with its header).
fn header_of<T: Zeroable>(data: &DoraArray, scratch: &mut T, copies: &mut u64, header: impl Fn(&T) -> Header) -> Option<Header> {
    view(data, scratch, copies).map(header)
}

/// The classify stage: lines paired with their points → candidates.
fn classify(cfg: &VehicleConfig) -> Result<(), Error> {
    let mut classifier = cfg.chain()?.classifier;
    let (mut node, mut events) = DoraNode::init_from_env()?;
    let (mut p_scratch, mut l_scratch, mut out): (Box<PointScan>, Box<LineScan>, Box<CandidateSet>) =
        (Box::default(), Box::default(), Box::default());
    let mut copies = 0;
    let (mut points, mut lines) = (Pending::new(6), Pending::new(6));
    while let Some(event) = events.recv() {
        let Event::Input { id, data, .. } = event else { continue };
        let (p, l) = if id.as_str() == "points" {
            let Some(h) = header_of(&data, &mut *p_scratch, &mut copies, |p: &PointScan| p.header) else { continue };
            let Some(l) = points.pair(&mut lines, &h, data.clone()) else { continue };
            (data, l)
        } else {
            let Some(h) = header_of(&data, &mut *l_scratch, &mut copies, |l: &LineScan| l.header) else { continue };
            let Some(p) = lines.pair(&mut points, &h, data.clone()) else { continue };
            (p, data)
        };
        let (Some(p), Some(l)) = (view(&p, &mut *p_scratch, &mut copies), view(&l, &mut *l_scratch, &mut copies)) else {
            continue;
        };
        let stats = classifier.classify(p, l, &mut out);
        if !stats.invalid_input {
            send(&mut node, "candidates", &*out)?;
        }
    }
    eprintln!("classify: {copies} inputs copied, {} points and {} lines unpaired", points.unpaired, lines.unpaired);
    Ok(())
}

/// The detect stage: candidates paired with their points; the latest frame of each foreign
/// stream kept, and with each ego frame those the merge gate admits fused into its frame,
/// verified, tracked and judged for the collision warning.
fn detect(cfg: &VehicleConfig) -> Result<(), Error> {
    let ego = cfg.vehicle.id;
    let mut chain = cfg.chain()?;
    let mut frame_end = swarm::chain::FrameEnd::new(&cfg.chain_config());
    let peers: Vec<u32> = cfg.scanners.iter().map(|s| s.vehicle).filter(|&v| v != ego).collect();
    let mut gate = swarm_detect::gate::MergeGate::new((cfg.runtime.merge_tolerance_ms * 1e6) as i64, peers.clone());
    gate.peers.push(ego);
    let (mut node, mut events) = DoraNode::init_from_env()?;
    let (mut p_scratch, mut c_scratch): (Box<PointScan>, Box<CandidateSet>) = (Box::default(), Box::default());
    let (mut f_points, mut f_candidates): (Box<PointScan>, Box<CandidateSet>) = (Box::default(), Box::default());
    let mut copies = 0;
    let (mut points, mut candidates) = (Pending::new(7), Pending::new(7));
    // Per peer: its latest points and candidates, as received.
    let mut latest: Vec<Option<(DoraArray, DoraArray)>> = peers.iter().map(|_| None).collect();
    while let Some(event) = events.recv() {
        let Event::Input { id, data, .. } = event else { continue };
        let (h, p, data) = if id.as_str() == "points" {
            let Some(h) = header_of(&data, &mut *p_scratch, &mut copies, |p: &PointScan| p.header) else { continue };
            let Some(c) = points.pair(&mut candidates, &h, data.clone()) else { continue };
            (h, data, c)
        } else {
            let Some(h) = header_of(&data, &mut *c_scratch, &mut copies, |c: &CandidateSet| c.header) else { continue };
            let Some(p) = candidates.pair(&mut points, &h, data.clone()) else { continue };
            (h, p, data)
        };
        if h.vehicle_id != ego {
            if let Some(i) = peers.iter().position(|&v| v == h.vehicle_id) {
                latest[i] = Some((p, data));
            }
            continue;
        }
        let (Some(ego_points), Some(ego_candidates)) =
            (view(&p, &mut *p_scratch, &mut copies), view(&data, &mut *c_scratch, &mut copies))
        else {
            continue;
        };
        chain.reset();
        chain.put(ego_points, ego_candidates, None)?;
        let frame = ego_points.frame_pose;
        for (fp, fc) in latest.iter().flatten() {
            let (Some(fp), Some(fc)) = (view(fp, &mut *f_points, &mut copies), view(fc, &mut *f_candidates, &mut copies)) else {
                continue;
            };
            if gate.check_scan(&h, &fp.header).is_ok() {
                chain.put(fp, fc, Some(&frame))?;
            }
        }
        frame_end.run(&mut chain, &frame, &h);
        send(&mut node, "detections", &*frame_end.detections)?;
        send(&mut node, "tracks", &*frame_end.tracks)?;
        send(&mut node, "warning", &*frame_end.warning)?;
    }
    eprintln!("detect: {copies} inputs copied, {} points and {} candidate sets unpaired", points.unpaired, candidates.unpaired);
    Ok(())
}

/// The measuring end: receive time − acquisition stamp of every detection set after a warm-up,
/// the sequence gaps, and the CPU time of the dataflow's processes (the `dora run` process, its
/// daemon and every node but this one) per ego scan; written as JSON to `SWARM_DORA_OUT`.
fn sink() -> Result<(), Error> {
    let warmup = env_f64("SWARM_DORA_WARMUP")?;
    let measured = env_f64("SWARM_DORA_MEASURED")?;
    let out_path = std::env::var("SWARM_DORA_OUT").map_err(|_| "SWARM_DORA_OUT is not set")?;
    let (_node, mut events) = DoraNode::init_from_env()?;
    let started = Instant::now();
    let mut latencies = Vec::with_capacity((measured * 30.0) as usize);
    let (mut first, mut last, mut received, mut copies) = (None::<u64>, 0u64, 0u64, 0u64);
    let mut scratch: Box<DetectionSet> = Box::default();
    // The tree's CPU from the first measured set, this process's own at that moment, the others.
    let mut cpu: Option<(swarm::cpu::TreeCpu, u64, usize)> = None;
    let end = Duration::from_secs_f64(warmup + measured);
    while started.elapsed() < end {
        let Some(event) = events.recv_timeout(Duration::from_millis(200)) else { continue };
        let Event::Input { data, .. } = event else {
            if matches!(event, Event::Stop(_)) {
                break;
            }
            continue;
        };
        let now = swarm_schemas::host_now_ns();
        let Some(d) = view(&data, &mut *scratch, &mut copies) else { continue };
        if started.elapsed() < Duration::from_secs_f64(warmup) {
            continue;
        }
        if cpu.is_none() {
            // Measured from here: the dataflow's processes but this one.
            let root = std::os::unix::process::parent_id();
            let me = std::process::id();
            let others = swarm::cpu::tree(root).len() - 1;
            cpu = Some((swarm::cpu::TreeCpu::start(root), swarm::cpu::cpu_ns(&[me]), others));
            continue;
        }
        latencies.push((now - d.header.stamp.ns) as f64 / 1e3);
        first.get_or_insert(d.header.sequence);
        last = last.max(d.header.sequence);
        received += 1;
    }
    // Less this process's own: the pipeline's figure does not count the bench's reader either.
    let (cpu_s, processes) = match &cpu {
        Some((c, own_ns, others)) => (c.seconds() - (swarm::cpu::cpu_ns(&[std::process::id()]) - own_ns) as f64 / 1e9, *others),
        None => (f64::NAN, 0),
    };
    let steal_ms = cpu.as_ref().and_then(|(c, ..)| c.steal_ms());
    let expected = first.map_or(0, |f| last - f + 1);
    let mut sorted = latencies.clone();
    let mut p = |q: f64| swarm::stats::percentile(&mut sorted, q);
    let report = serde_json::json!({
        "count": latencies.len(),
        "p50_us": p(50.0),
        "p99_us": p(99.0),
        "p999_us": p(99.9),
        "max_us": latencies.iter().copied().fold(f64::NAN, f64::max),
        "dropped_scans": expected.saturating_sub(received),
        "expected_scans": expected,
        "cpu_per_scan_us": cpu_s * 1e6 / received.max(1) as f64,
        "processes": processes,
        "copied_inputs": copies,
        "steal_ms": steal_ms,
        "samples_us": latencies,
    });
    std::fs::write(&out_path, serde_json::to_string(&report)?)?;
    eprintln!("sink: {received} detection sets, written to {out_path}");
    Ok(())
}

/// The comparison of the windows `run.sh` wrote to `dir` (`{swarm,dora}-{idle,stress}-R.json`,
/// R = 1, 2, …), as a Markdown table: per side and load every window's samples pooled, CPU per
/// scan over all of them; below it each window's p99 and the host's steal in it, in the order
/// they ran, and the median of those p99s (one window the host stalled moves it little).
fn compare(dir: &str) -> Result<(), Error> {
    let read = |name: &str| -> Result<Option<serde_json::Value>, Error> {
        let path = format!("{dir}/{name}.json");
        match std::fs::read_to_string(&path) {
            Ok(text) => Ok(Some(serde_json::from_str(&text).map_err(|e| format!("{path}: {e}"))?)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(format!("{path}: {e}").into()),
        }
    };
    println!("| load | chain | windows | n | p50 µs | p99 µs | p99.9 µs | max µs | CPU per ego scan µs | dropped |");
    println!("|---|---|---|---|---|---|---|---|---|---|");
    let mut per_window = Vec::new();
    for load in ["idle", "stress"] {
        let label = if load == "idle" { "idle" } else { "`stress-ng --cpu 2`" };
        for (side, name) in [("swarm", "processes (iceoryx2)"), ("dora", "dora-rs 1.1 dataflow")] {
            let (mut pooled, mut cpu_us, mut dropped, mut windows, mut p99s) = (Vec::new(), 0.0, 0u64, 0, Vec::new());
            let mut steals = Vec::new();
            while let Some(report) = read(&format!("{side}-{load}-{}", windows + 1))? {
                windows += 1;
                // `swarm bench --json`: the "processes" series of `samples`; the sink: `samples_us`.
                let samples = if side == "swarm" {
                    report["samples"].as_array().and_then(|series| {
                        series.iter().find(|s| s[0] == "processes").and_then(|s| s[1].as_array().cloned())
                    })
                } else {
                    report["samples_us"].as_array().cloned()
                }
                .ok_or_else(|| format!("{dir}/{side}-{load}-{windows}.json: no latency samples"))?;
                let samples: Vec<f64> = samples.iter().filter_map(|v| v.as_f64()).collect();
                let cpu = report["cpu_per_scan_us"].as_f64().unwrap_or(f64::NAN);
                cpu_us += cpu * samples.len() as f64;
                dropped += report["dropped_scans"].as_u64().unwrap_or(0);
                p99s.push(swarm::stats::percentile(&mut samples.clone(), 99.0));
                steals.push(report["steal_ms"].as_f64());
                pooled.extend(samples);
            }
            if windows == 0 {
                return Err(format!("{dir}: no {side}-{load}-1.json").into());
            }
            let count = pooled.len();
            let mut p = |q: f64| swarm::stats::percentile(&mut pooled, q);
            let (p50, p99, p999, max) = (p(50.0), p(99.0), p(99.9), p(100.0));
            println!(
                "| {label} | {name} | {windows} | {count} | {p50:.0} | {p99:.0} | {p999:.0} | {max:.0} | {:.0} | {dropped} |",
                cpu_us / count.max(1) as f64
            );
            per_window.push((label, name, p99s, steals));
        }
    }
    println!();
    // With the host's steal over each window: a tail that comes with steal is the host's.
    for (label, name, p99s, steals) in per_window {
        let windows: Vec<String> = p99s
            .iter()
            .zip(&steals)
            .map(|(p, s)| match s {
                Some(s) => format!("{p:.0} ({s:.0} ms steal)"),
                None => format!("{p:.0}"),
            })
            .collect();
        let mut sorted = p99s.clone();
        let median = swarm::stats::percentile(&mut sorted, 50.0);
        println!("p99 per window, {label}, {name}: {} µs; median {median:.0} µs", windows.join(", "));
    }
    Ok(())
}

//! `swarm link-bench`: what the vehicle-to-vehicle link costs.
//!
//! 1. **Link age** — a fleet of two vehicles (namespaces as root, loopback otherwise); vehicle 1's
//!    scans as vehicle 0's local instance receives them, age = arrival here − the scan's fleet
//!    stamp (the simulated scanners stamp with the host clock, error 0). Beside it, in the same
//!    run, a plain UDP socket pair carries datagrams of the same size at the same rate over the
//!    same path (vehicle 1's namespace → vehicle 0's, through the same emulator profile), stamped
//!    when sent. On-the-wire bytes per second come from vehicle 1's interface counters.
//! 2. **Peers** — an ego vehicle whose roster holds N peers of which 3 stand within range (the
//!    rest 1 km away, in zones it does not subscribe to), all published by one generator
//!    session at 25 Hz: CPU time of the ego's link and detect processes per ego scan
//!    (`/proc/PID/schedstat`), for N = 1, 3, 5, 10, 20.

use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use swarm_link::auth::{fleet_id, FleetKey};
use swarm_link::wire::{encode_scan, Sender, MAX_FRAME};
use swarm_runtime::clock::host_now_ns;
use swarm_schemas::LaserScan;
use zenoh::Wait;

use crate::fleet::{Emulation, Fleet, FleetOptions, Network};

/// Percentiles of one series (ms).
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct Ages {
    /// Samples.
    pub count: usize,
    /// Median (ms).
    pub p50_ms: f64,
    /// 99th percentile (ms).
    pub p99_ms: f64,
    /// Largest (ms).
    pub max_ms: f64,
}

impl Ages {
    fn of(mut ns: Vec<i64>) -> Self {
        if ns.is_empty() {
            return Self::default();
        }
        ns.sort_unstable();
        let at = |p: f64| ns[((p / 100.0 * ns.len() as f64).ceil() as usize).clamp(1, ns.len()) - 1] as f64 / 1e6;
        Self { count: ns.len(), p50_ms: at(50.0), p99_ms: at(99.0), max_ms: *ns.last().unwrap_or(&0) as f64 / 1e6 }
    }
}

/// One link-age run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct AgeRun {
    /// `loopback`/`namespaces`, and the emulator profile if any.
    pub path: String,
    /// Vehicle 1's scans arriving in vehicle 0's instance.
    pub link: Ages,
    /// Plain UDP datagrams of the same size on the same path.
    pub udp: Ages,
    /// Bytes of one scan's frame (541 beams).
    pub frame_bytes: usize,
    /// Bytes per second vehicle 1 sent on its interface (Zenoh, TCP/UDP, IP, Ethernet; both
    /// directions' traffic of the link, the clock and the baseline excluded); none on loopback.
    pub wire_bytes_per_s: Option<f64>,
}

/// One peer-scaling run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct PeerRun {
    /// Peers in the roster.
    pub peers: usize,
    /// Of which within range.
    pub in_range: usize,
    /// Ego scans in the measured window.
    pub ego_scans: u64,
    /// CPU of the link stage per ego scan (µs).
    pub link_us_per_scan: f64,
    /// CPU of the detect stage per ego scan (µs).
    pub detect_us_per_scan: f64,
    /// Both.
    pub total_us_per_scan: f64,
    /// Frames the link republished per second.
    pub republished_per_s: f64,
}

/// Everything.
#[derive(Debug, Clone, serde::Serialize)]
pub struct LinkBenchReport {
    /// Link age runs.
    pub ages: Vec<AgeRun>,
    /// Peer scaling runs.
    pub peers: Vec<PeerRun>,
}

/// Options.
#[derive(Debug, Clone)]
pub struct LinkBenchOptions {
    /// Measured seconds per run.
    pub duration: Duration,
    /// Emulator profiles to run the age measurement through (besides the direct path).
    pub profiles: Vec<String>,
    /// Roster sizes of the peer runs (empty: none).
    pub peer_counts: Vec<usize>,
}

const UDP_PORT: u16 = 7460;
const UDP_EMULATOR_PORT: u16 = 7461;

/// Runs the benchmark.
pub fn run(exe: &Path, o: &LinkBenchOptions) -> Result<LinkBenchReport, String> {
    let network = Network::detect();
    let mut ages = vec![age_run(exe, network, None, o.duration)?];
    for p in &o.profiles {
        ages.push(age_run(exe, network, Some(p.clone()), o.duration)?);
    }
    let mut peers = Vec::new();
    for &n in &o.peer_counts {
        peers.push(peer_run(exe, n, o.duration)?);
    }
    Ok(LinkBenchReport { ages, peers })
}

/// Enters network namespace `ns` in this thread (sockets made afterwards live there).
fn enter_namespace(ns: &str) -> Result<(), String> {
    use std::os::fd::AsRawFd;
    let f = std::fs::File::open(format!("/var/run/netns/{ns}")).map_err(|e| format!("netns {ns}: {e}"))?;
    // SAFETY: setns on an open namespace file descriptor, for this thread only.
    if unsafe { libc::setns(f.as_raw_fd(), libc::CLONE_NEWNET) } != 0 {
        return Err(format!("setns {ns}: {}", std::io::Error::last_os_error()));
    }
    Ok(())
}

fn frame_bytes() -> usize {
    let mut scan = LaserScan::default();
    for _ in 0..541 {
        let _ = scan.ranges.push(5.0);
    }
    let mut out = Vec::with_capacity(MAX_FRAME);
    encode_scan(&Sender { fleet_id: [0; 8], vehicle: 1, epoch: 0 }, 0, &scan, &mut out);
    out.len() + swarm_link::wire::TAG_LEN
}

fn tx_bytes(ns: &str, dev: &str) -> Option<u64> {
    let out = std::process::Command::new("ip").args(["-n", ns, "-s", "-j", "link", "show", "dev", dev]).output().ok()?;
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).ok()?;
    v[0]["stats64"]["tx"]["bytes"].as_u64()
}

fn age_run(exe: &Path, network: Network, profile: Option<String>, duration: Duration) -> Result<AgeRun, String> {
    let o = FleetOptions {
        emulator: profile.clone().map(Emulation::Profile),
        scanner_extra: "error_bound_ms = 0.0\n".into(),
        ..FleetOptions::new(2, network, format!("lb{}_", std::process::id()))
    };
    let fleet = Fleet::start(exe, &o)?;
    let spaces: Vec<String> = fleet.vehicle_namespaces.clone();
    let (v0_ns, v1_ns) = (spaces.first().cloned(), spaces.get(1).cloned());
    let address0 = if v0_ns.is_some() { "10.213.9.1" } else { "127.0.0.1" };
    let size = frame_bytes();

    // Plain UDP: receiver in vehicle 0's namespace, sender in vehicle 1's, through the same
    // emulator profile (a proxy of its own in vehicle 0's namespace).
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), String>>();
    let rx_ns = v0_ns.clone();
    let stop_rx = stop.clone();
    let receiver = std::thread::spawn(move || -> Result<Vec<i64>, String> {
        if let Some(ns) = &rx_ns {
            enter_namespace(ns)?;
        }
        let socket = UdpSocket::bind((address0, UDP_PORT)).map_err(|e| format!("udp bind: {e}"))?;
        socket.set_read_timeout(Some(Duration::from_millis(200))).map_err(|e| e.to_string())?;
        let _proxy = match &profile {
            Some(p) => {
                let mut prof = swarm_netem::Profile::named(p).ok_or("unknown profile")?;
                prof.up.in_order = true;
                prof.down.in_order = true;
                let listen = format!("{address0}:{UDP_EMULATOR_PORT}").parse().map_err(|_| "address")?;
                let upstream = format!("{address0}:{UDP_PORT}").parse().map_err(|_| "address")?;
                Some(swarm_netem::Proxy::start(listen, upstream, prof, 7).map_err(|e| e.to_string())?)
            }
            None => None,
        };
        let _ = ready_tx.send(Ok(()));
        let mut ages = Vec::new();
        let mut buf = vec![0u8; 65_536];
        while !stop_rx.load(std::sync::atomic::Ordering::Relaxed) {
            if let Ok(n) = socket.recv(&mut buf) {
                if n >= 8 {
                    let sent = i64::from_le_bytes(buf[..8].try_into().unwrap_or([0; 8]));
                    ages.push(host_now_ns() - sent);
                }
            }
        }
        Ok(ages)
    });
    ready_rx.recv().map_err(|_| "udp receiver died".to_string())??;
    let tx_ns = v1_ns.clone();
    let stop_tx = stop.clone();
    let target_port = if o.emulator.is_some() { UDP_EMULATOR_PORT } else { UDP_PORT };
    let sender = std::thread::spawn(move || -> Result<(), String> {
        if let Some(ns) = &tx_ns {
            enter_namespace(ns)?;
        }
        let socket = UdpSocket::bind("0.0.0.0:0").map_err(|e| e.to_string())?;
        let mut payload = vec![0u8; size];
        let start = Instant::now();
        let mut k = 0u32;
        while !stop_tx.load(std::sync::atomic::Ordering::Relaxed) {
            k += 1;
            let at = start + Duration::from_millis(40) * k;
            // A paced sender, like a scanner: sleeps to its next scan instant.
            std::thread::sleep(at.saturating_duration_since(Instant::now()));
            payload[..8].copy_from_slice(&host_now_ns().to_le_bytes());
            let _ = socket.send_to(&payload, (address0, target_port));
        }
        Ok(())
    });

    // The link: vehicle 1's scans in vehicle 0's instance.
    let local = swarm_runtime::Runtime::new(&fleet.prefixes[0], "link-bench").map_err(|e| e.to_string())?;
    let scans = local.subscriber::<LaserScan>(&swarm_runtime::topics::scan(1, 0)).map_err(|e| e.to_string())?;
    // Warm-up: until the link delivers, plus 2 s.
    let warm = Instant::now() + Duration::from_secs(30);
    while scans.receive_timeout(Duration::from_millis(500)).map_err(|e| e.to_string())?.is_none() {
        if Instant::now() > warm {
            return Err("vehicle 1's scans never arrived".into());
        }
    }
    let measure_from = Instant::now() + Duration::from_secs(2);
    let end = measure_from + duration;
    let dev = v1_ns.as_ref().map(|ns| (ns.clone(), ns.replacen('v', "a", 1)));
    let mut tx0 = None;
    let mut link = Vec::new();
    loop {
        let now = Instant::now();
        if now >= end {
            break;
        }
        if let Some(s) = scans.receive_timeout(end - now).map_err(|e| e.to_string())? {
            let age = host_now_ns() - s.header.stamp.ns;
            if Instant::now() >= measure_from {
                if tx0.is_none() {
                    tx0 = Some((Instant::now(), dev.as_ref().and_then(|(ns, d)| tx_bytes(ns, d))));
                }
                link.push(age);
            }
        }
    }
    let wire_bytes_per_s = match (tx0, &dev) {
        (Some((t0, Some(b0))), Some((ns, d))) => {
            tx_bytes(ns, d).map(|b1| b1.saturating_sub(b0) as f64 / t0.elapsed().as_secs_f64())
        }
        _ => None,
    };
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let _ = sender.join();
    let mut udp = receiver.join().map_err(|_| "udp receiver panicked")??;
    // Only the measured window's datagrams: drop the first 2 s' worth (50 per second).
    let skip = udp.len().saturating_sub((duration.as_secs_f64() * 25.0) as usize);
    udp.drain(..skip);
    drop(scans);
    drop(local);
    drop(fleet);
    let path = format!(
        "{}{}",
        if v0_ns.is_some() { "namespaces" } else { "loopback" },
        o.emulator.as_ref().map_or(String::new(), |e| format!(" + {e:?}"))
    );
    // The wire counter includes the UDP baseline's datagrams: subtract them (same size + 42 B of
    // UDP/IP/Ethernet headers, 25 per second).
    let wire_bytes_per_s = wire_bytes_per_s.map(|b| b - 25.0 * (size + 42) as f64);
    Ok(AgeRun { path, link: Ages::of(link), udp: Ages::of(udp), frame_bytes: size, wire_bytes_per_s })
}

/// CPU time of process `pid` so far (ns), from /proc/PID/schedstat.
fn cpu_ns(pid: u32) -> Option<u64> {
    std::fs::read_to_string(format!("/proc/{pid}/schedstat")).ok()?.split_whitespace().next()?.parse().ok()
}

fn peer_run(exe: &Path, peers: usize, duration: Duration) -> Result<PeerRun, String> {
    let in_range = peers.min(3);
    let dir = std::env::temp_dir().join(format!("swarm-link-bench-{}-{peers}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    let key_file = dir.join("fleet.key");
    crate::fleet::write_key(&key_file)?;
    let port = 21_000 + (std::process::id() % 1000) as u16 * 8;
    let prefix = format!("lbp{}_{peers}_", std::process::id());
    let start_unix_ns = host_now_ns() + 1_000_000_000;
    let roster: Vec<String> = (1..=peers).map(|v| format!("{{ vehicle = {v} }}")).collect();
    let text = format!(
        "[runtime]\nprefix = \"{prefix}\"\nmerge_tolerance_ms = 10.0\nheartbeat_timeout_ms = 600\n\n[vehicle]\nid = 0\n\n\
         [map]\nscenario = \"livinglab\"\n\n[[scanners]]\nname = \"scanner-v0\"\nvehicle = 0\nsensor = 0\nsource = \"sim\"\n\
         start_unix_ns = {start_unix_ns}\nerror_bound_ms = 0.0\n\n\
         [link]\nfleet = \"bench\"\nkey_file = {key:?}\nlisten = [\"tcp/127.0.0.1:{port}\"]\nrange_m = 40.0\npeers = [{roster}]\n",
        key = key_file.display().to_string(),
        roster = roster.join(", "),
    );
    crate::supervisor::config::VehicleConfig::from_toml(&text).map_err(|e| format!("bench config: {e}"))?;
    let config = dir.join("ego.toml");
    std::fs::write(&config, &text).map_err(|e| e.to_string())?;
    let mut ego = std::process::Command::new(exe)
        .args(["run", "--config"])
        .arg(&config)
        .stdout(std::process::Stdio::null())
        .stderr(std::fs::File::create(dir.join("ego.log")).map_err(|e| e.to_string())?)
        .spawn()
        .map_err(|e| format!("ego: {e}"))?;
    let result = generate_and_measure(&prefix, &key_file, port, peers, in_range, start_unix_ns, duration);
    // SAFETY: kill(2) on our own child.
    unsafe {
        libc::kill(ego.id() as i32, libc::SIGTERM);
    }
    let _ = ego.wait();
    let _ = std::fs::remove_dir_all(&dir);
    result
}

/// Publishes `peers` vehicles' scans (the first `in_range` the LivingLab's vehicles 1–3 as
/// simulated, the rest the same scans 1 km away) and measures the ego's stages.
fn generate_and_measure(
    prefix: &str,
    key_file: &PathBuf,
    port: u16,
    peers: usize,
    in_range: usize,
    start_unix_ns: i64,
    duration: Duration,
) -> Result<PeerRun, String> {
    let key = FleetKey::from_file(key_file).map_err(|e| e.to_string())?;
    let mut zc = zenoh::Config::default();
    let set = |zc: &mut zenoh::Config, k: &str, v: &str| zc.insert_json5(k, v).map_err(|e| format!("{k}: {e}"));
    set(&mut zc, "mode", "\"peer\"")?;
    set(&mut zc, "connect/endpoints", &format!("[\"tcp/127.0.0.1:{port}\"]"))?;
    set(&mut zc, "scouting/multicast/enabled", "false")?;
    let session = zenoh::open(zc).wait().map_err(|e| e.to_string())?;
    let scenario = swarm_sim::Scenario::livinglab();
    let rate = scenario.sensor.scan_rate_hz;
    let mut scenario_clock = scenario.clone();
    scenario_clock.clock.epoch_ns = start_unix_ns;
    scenario_clock.clock.sync_sigma_s = 0.0;
    let mut sim = swarm_sim::Simulator::new(scenario_clock);
    let fleet = fleet_id("bench");
    let epoch = host_now_ns() as u64;
    let mut sequences = vec![0u64; peers];
    let mut scan = Box::<LaserScan>::default();
    let mut truth = swarm_sim::ScanTruth::default();
    let mut frame = Vec::with_capacity(MAX_FRAME);
    let status_path = crate::supervisor::status_path(prefix);
    let read_status = || {
        std::fs::read_to_string(&status_path).ok().and_then(|t| serde_json::from_str::<crate::supervisor::StatusReport>(&t).ok())
    };
    let mut measure: Option<(Instant, u64, u64, u64, u64)> = None; // start, link cpu, detect cpu, ego scans, republished
    let warm_until = Instant::now() + Duration::from_secs(5);
    let mut end = None;
    let mut k = 0u64;
    let mut publishers: Vec<Option<(String, zenoh::pubsub::Publisher<'static>)>> = (0..peers).map(|_| None).collect();
    loop {
        // Scan k of every peer at its instant (sim time k / rate from the shared epoch).
        let due_ns = start_unix_ns + (k as f64 / rate * 1e9) as i64;
        let wait = due_ns - host_now_ns();
        if wait > 0 {
            std::thread::sleep(Duration::from_nanos(wait as u64));
        }
        for (p, seq) in sequences.iter_mut().enumerate() {
            let sim_vehicle = (p % 3) as u32 + 1;
            let t = (host_now_ns() - start_unix_ns) as f64 / 1e9;
            let mount = scenario.vehicle(sim_vehicle).map(|v| v.mount).unwrap_or_default();
            sim.scan_from(sim_vehicle, 0, &mount, k, t.max(0.0), &mut scan, &mut truth);
            let vehicle = p as u32 + 1;
            scan.header.vehicle_id = vehicle;
            if p >= in_range {
                scan.header.vehicle_pose.x += 1000.0;
            }
            *seq += 1;
            let zone = swarm_link::zone::Zone::of(scan.header.vehicle_pose.x, scan.header.vehicle_pose.y, 40.0);
            let key_expr = swarm_link::scan_key("bench", zone, vehicle, 0);
            if publishers[p].as_ref().is_none_or(|(k, _)| *k != key_expr) {
                let publisher = session.declare_publisher(key_expr.clone()).wait().map_err(|e| e.to_string())?;
                publishers[p] = Some((key_expr, publisher));
            }
            encode_scan(&Sender { fleet_id: fleet, vehicle, epoch }, *seq, &scan, &mut frame);
            key.sign_into(&mut frame);
            if let Some((_, publisher)) = &publishers[p] {
                let _ = publisher.put(&frame[..]).wait();
            }
        }
        k += 1;
        let now = Instant::now();
        if measure.is_none() && now >= warm_until {
            if let Some(r) = read_status() {
                let pid = |name: &str| r.stages.iter().find(|s| s.name == name).map(|s| s.pid);
                let (Some(l), Some(d)) = (pid("link"), pid("detect")) else { continue };
                let republished: u64 = r.stages.iter().find(|s| s.name == "link").map_or(0, |s| s.counters[2]);
                let ego_scans = r.detection_sets;
                measure = Some((now, cpu_ns(l).unwrap_or(0), cpu_ns(d).unwrap_or(0), ego_scans, republished));
                end = Some(now + duration);
            }
        }
        if end.is_some_and(|e| now >= e) {
            break;
        }
    }
    let (t0, link0, detect0, scans0, rep0) = measure.ok_or("no status from the ego")?;
    // The status file is written every 0.5 s: wait for one written after the window.
    std::thread::sleep(Duration::from_millis(600));
    let r = read_status().ok_or("no status from the ego")?;
    let pid = |name: &str| r.stages.iter().find(|s| s.name == name).map(|s| s.pid).unwrap_or(0);
    let secs = t0.elapsed().as_secs_f64();
    let scans = r.detection_sets.saturating_sub(scans0).max(1);
    let link_ns = cpu_ns(pid("link")).unwrap_or(0).saturating_sub(link0);
    let detect_ns = cpu_ns(pid("detect")).unwrap_or(0).saturating_sub(detect0);
    let republished = r.stages.iter().find(|s| s.name == "link").map_or(0, |s| s.counters[2]).saturating_sub(rep0);
    drop(publishers);
    let _ = session.close().wait();
    Ok(PeerRun {
        peers,
        in_range,
        ego_scans: scans,
        link_us_per_scan: link_ns as f64 / scans as f64 / 1e3,
        detect_us_per_scan: detect_ns as f64 / scans as f64 / 1e3,
        total_us_per_scan: (link_ns + detect_ns) as f64 / scans as f64 / 1e3,
        republished_per_s: republished as f64 / secs,
    })
}

impl LinkBenchReport {
    /// Prints the tables.
    pub fn print(&self) {
        println!("link age (ms): vehicle 1's scans in vehicle 0's instance vs plain UDP, same bytes, same path, same run");
        println!(
            "{:<34} {:>7} {:>7} {:>7} {:>7} | {:>7} {:>7} {:>7} {:>7} | {:>6} {:>10}",
            "path", "n", "p50", "p99", "max", "udp n", "p50", "p99", "max", "B/scan", "wire B/s"
        );
        for a in &self.ages {
            println!(
                "{:<34} {:>7} {:>7.3} {:>7.3} {:>7.3} | {:>7} {:>7.3} {:>7.3} {:>7.3} | {:>6} {:>10}",
                a.path,
                a.link.count,
                a.link.p50_ms,
                a.link.p99_ms,
                a.link.max_ms,
                a.udp.count,
                a.udp.p50_ms,
                a.udp.p99_ms,
                a.udp.max_ms,
                a.frame_bytes,
                a.wire_bytes_per_s.map_or("-".into(), |b| format!("{b:.0}"))
            );
        }
        if !self.peers.is_empty() {
            println!("ego CPU per ego scan (µs), 25 Hz, roster of N peers of which `in range` within range_m:");
            println!(
                "{:>6} {:>9} {:>10} {:>10} {:>10} {:>10} {:>14}",
                "peers", "in range", "ego scans", "link", "detect", "total", "republished/s"
            );
            for p in &self.peers {
                println!(
                    "{:>6} {:>9} {:>10} {:>10.1} {:>10.1} {:>10.1} {:>14.1}",
                    p.peers,
                    p.in_range,
                    p.ego_scans,
                    p.link_us_per_scan,
                    p.detect_us_per_scan,
                    p.total_us_per_scan,
                    p.republished_per_s
                );
            }
        }
    }
}

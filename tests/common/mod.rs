//! Shared helpers of the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

/// A test that cannot run on this machine (a missing tool, package or privilege): it prints
/// SKIPPED and the caller returns — unless `require` is set in the environment, as `.ci/run`
/// sets every `SWARM_REQUIRE_*`: there the test fails instead, so CI cannot pass by skipping.
pub fn skip_unless_required(require: &str, why: &str) {
    assert!(std::env::var_os(require).is_none(), "{why}, and {require} is set: this test must run here");
    eprintln!("SKIPPED: {why} ({require}=1 makes this a failure)");
}

/// The network of a simulated fleet under test: network namespaces as root (with `ip`), else
/// loopback — where `SWARM_REQUIRE_ROOT` is set (CI), loopback is a failure, not a fallback.
pub fn fleet_network() -> swarm::fleet::Network {
    let network = swarm::fleet::Network::detect();
    if network == swarm::fleet::Network::Loopback {
        skip_unless_required("SWARM_REQUIRE_ROOT", "network namespaces need root and iproute2: the fleet runs on loopback");
    }
    network
}

/// Folder of the recorded real scans shipped with the repository (copied from shared/fixtures,
/// licences kept beside them).
pub fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/real-scans")
}

/// The six LMS111 scans.
pub fn lms111_scans() -> Vec<(String, swarm_schemas::LaserScan)> {
    let dir = fixtures().join("lms111-kam3k");
    (1..=6)
        .map(|i| {
            let name = format!("laser_scan_{i}.json");
            let text = std::fs::read_to_string(dir.join(&name)).expect("fixture readable");
            (name, swarm_scan_file::parse_json(&text, 20.0).expect("fixture parses"))
        })
        .collect()
}

/// All scans of the CARMEN log.
pub fn carmen_scans() -> Vec<swarm_scan_file::CarmenScan> {
    let text = std::fs::read_to_string(fixtures().join("carmen-laserazos/laserazosSM3.log")).expect("fixture readable");
    swarm_scan_file::parse_carmen(&text).expect("fixture parses")
}

use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

static INSTANCE: AtomicUsize = AtomicUsize::new(0);

/// A unique iceoryx2 prefix for one test.
pub fn unique_prefix(tag: &str) -> String {
    format!("t{}{}{}_", tag, std::process::id(), INSTANCE.fetch_add(1, Ordering::SeqCst))
}

/// Files in /dev/shm (and the iceoryx2 root) belonging to `prefix`.
pub fn leftovers(prefix: &str) -> Vec<String> {
    let mut out = Vec::new();
    for dir in ["/dev/shm".into(), std::env::temp_dir().join("iceoryx2/nodes"), std::env::temp_dir().join("iceoryx2/services")] {
        if let Ok(entries) = std::fs::read_dir(&dir) {
            for e in entries.flatten() {
                let n = e.file_name().to_string_lossy().to_string();
                if n.starts_with(prefix) {
                    out.push(format!("{}/{n}", dir.display()));
                }
            }
        }
    }
    out
}

/// A running `swarm run` in its own prefix; stopped (SIGTERM, then SIGKILL) and cleaned when dropped.
pub struct Instance {
    pub child: Child,
    pub prefix: String,
}

impl Instance {
    pub fn start(prefix: &str, config: Option<&std::path::Path>, duration_s: f64) -> Self {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_swarm"));
        cmd.args(["run", "--prefix", prefix, "--duration", &duration_s.to_string()]);
        if let Some(c) = config {
            cmd.arg("--config").arg(c);
        }
        let child = cmd.stdout(Stdio::null()).stderr(Stdio::null()).spawn().expect("swarm run starts");
        Self { child, prefix: prefix.to_string() }
    }

    /// The supervisor's status report, once every stage is running.
    pub fn wait_running(&self, timeout: Duration) -> swarm::supervisor::StatusReport {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(r) = self.status() {
                if r.stages.iter().all(|s| s.state == "running") {
                    return r;
                }
            }
            assert!(Instant::now() < deadline, "stages not running within {timeout:?}: {:?}", self.status());
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    pub fn status(&self) -> Option<swarm::supervisor::StatusReport> {
        let text = std::fs::read_to_string(swarm::supervisor::status_path(&self.prefix)).ok()?;
        serde_json::from_str(&text).ok()
    }

    /// SIGTERM and wait; returns whether it exited successfully.
    pub fn stop(&mut self) -> bool {
        unsafe {
            libc::kill(self.child.id() as i32, libc::SIGTERM);
        }
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            if let Ok(Some(status)) = self.child.try_wait() {
                return status.success();
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                let _ = self.child.wait();
                return false;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for Instance {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            self.stop();
        }
        let _ = swarm_runtime::cleanup_instance(&self.prefix);
    }
}

/// True while a process with `pid` exists.
pub fn alive(pid: u32) -> bool {
    pid != 0 && unsafe { libc::kill(pid as i32, 0) } == 0
}

/// Watches for whole-machine freezes while a timing measurement runs: a thread that sleeps 10 ms
/// at a time and notes every wake-up more than 100 ms late. This project's VMs freeze nearly as a
/// whole (the two cores up to ~0.45 s apart) for up to 2.2 s, about every 12 s when it happens; a measurement of sub-millisecond timing
/// across such a freeze measures the hypervisor, so a timing test that fails during one may
/// measure again ([`retry_if_frozen`]).
pub struct FreezeWatch {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    seen: std::sync::Arc<std::sync::Mutex<Vec<(Instant, Duration)>>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl FreezeWatch {
    pub fn start() -> Self {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
        let (s, v) = (stop.clone(), seen.clone());
        let thread = std::thread::spawn(move || {
            let mut last = Instant::now();
            while !s.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(10));
                let now = Instant::now();
                let late = now.duration_since(last).saturating_sub(Duration::from_millis(10));
                if late > Duration::from_millis(100) {
                    v.lock().unwrap().push((now, late));
                }
                last = now;
            }
        });
        Self { stop, seen, thread: Some(thread) }
    }

    /// The freezes seen so far (how late).
    pub fn freezes(&self) -> Vec<Duration> {
        self.seen.lock().unwrap().iter().map(|f| f.1).collect()
    }

    /// How long the machine was frozen within `from..to` (the freezes that overlap it, whole).
    pub fn frozen_within(&self, from: Instant, to: Instant) -> Duration {
        self.seen.lock().unwrap().iter().filter(|(end, late)| *end > from && *end - *late < to).map(|f| f.1).sum()
    }
}

impl Drop for FreezeWatch {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Runs `measure` (a measurement and its checks) up to `attempts` times: again only when it
/// failed while the machine froze; a failure without a freeze, or the last one, panics.
pub fn retry_if_frozen<T>(attempts: u32, mut measure: impl FnMut() -> Result<T, String>) -> T {
    for attempt in 1..=attempts {
        let watch = FreezeWatch::start();
        let result = measure();
        let freezes = watch.freezes();
        match result {
            Ok(v) => return v,
            Err(e) if attempt < attempts && !freezes.is_empty() => {
                let longest = freezes.iter().max().unwrap();
                eprintln!(
                    "attempt {attempt} failed while the machine froze {} times (longest {longest:?}): {e}; measuring again",
                    freezes.len()
                );
            }
            Err(e) => panic!("{e} (attempt {attempt} of {attempts}; machine freezes meanwhile: {freezes:?})"),
        }
    }
    unreachable!("attempts >= 1")
}

/// `assert!` for a check inside [`retry_if_frozen`]: returns the message as an error.
#[macro_export]
macro_rules! ensure {
    ($cond:expr, $($fmt:tt)+) => {
        if !$cond {
            return Err(format!($($fmt)+));
        }
    };
    ($cond:expr) => {
        if !$cond {
            return Err(format!("check failed: {}", stringify!($cond)));
        }
    };
}

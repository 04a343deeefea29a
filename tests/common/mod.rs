//! Shared helpers of the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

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

//! `swarm soak`: the supervisor under fire. Runs an instance, SIGKILLs a random stage every few
//! seconds (and, at the end, the supervisor itself), and reports how fast each stage was back,
//! the longest gap between detection sets, the stages' resident memory over time, and whether
//! anything was left behind.
//!
//! A stage is *back* when a heartbeat from a new process of it arrives on `status/<name>` (the
//! soak subscribes to every stage's heartbeat topic). After the supervisor is killed, its
//! children die with it (`PR_SET_PDEATHSIG`), and a new `swarm run` on the same prefix removes
//! what the dead instance left.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use swarm_runtime::{topics, Runtime, Subscriber};
use swarm_schemas::{DetectionSet, StageStatus};

/// What to do.
#[derive(Debug, Clone)]
pub struct SoakOptions {
    /// iceoryx2 prefix of the instance the soak starts.
    pub prefix: String,
    /// How long to keep killing.
    pub duration: Duration,
    /// Time between kills.
    pub kill_every: Duration,
    /// Seed of the stage choice.
    pub seed: u64,
    /// Vehicle configuration file (default: the built-in one).
    pub config: Option<std::path::PathBuf>,
}

/// One kill.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Kill {
    /// The stage.
    pub stage: String,
    /// Seconds into the soak.
    pub at_s: f64,
    /// Until a new process of it heartbeated (ms); `None`: not back before the next kill.
    pub back_ms: Option<f64>,
}

/// What the soak saw.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct SoakReport {
    /// Every kill.
    pub kills: Vec<Kill>,
    /// Longest time without a detection set (ms), kills included.
    pub longest_gap_ms: f64,
    /// Detection sets received.
    pub detection_sets: u64,
    /// Resident memory of all stages together (MiB), sampled every 10 s: (s, MiB).
    pub rss_mib: Vec<(f64, f64)>,
    /// Stage processes still alive 1 s after the supervisor was killed.
    pub orphans: usize,
    /// Files of the instance left after the next `swarm run` on its prefix.
    pub files_left: Vec<String>,
}

impl SoakReport {
    /// The slowest return (ms), counting a stage not back as infinite.
    pub fn slowest_back_ms(&self) -> f64 {
        self.kills.iter().map(|k| k.back_ms.unwrap_or(f64::INFINITY)).fold(0.0, f64::max)
    }

    /// Prints the summary.
    pub fn print(&self) {
        let back: Vec<f64> = self.kills.iter().filter_map(|k| k.back_ms).collect();
        let mut sorted = back.clone();
        println!(
            "{} kills, {} back; back within p50 {:.0} ms, max {:.0} ms; longest gap between detection sets {:.0} ms ({} sets)",
            self.kills.len(),
            back.len(),
            crate::stats::percentile(&mut sorted, 50.0),
            self.slowest_back_ms(),
            self.longest_gap_ms,
            self.detection_sets
        );
        let rss: Vec<String> = self.rss_mib.iter().map(|(t, m)| format!("{t:.0} s {m:.1}")).collect();
        println!("resident memory of all stages (MiB): {}", rss.join(", "));
        if let (Some(first), Some(last)) = (self.rss_mib.first(), self.rss_mib.last()) {
            println!("resident memory change first → last sample: {:+.1} %", (last.1 / first.1 - 1.0) * 100.0);
        }
        println!("after killing the supervisor: {} stage processes left; {} files left", self.orphans, self.files_left.len());
    }
}

fn status_of(prefix: &str) -> Option<crate::supervisor::StatusReport> {
    serde_json::from_str(&std::fs::read_to_string(crate::supervisor::status_path(prefix)).ok()?).ok()
}

fn resident_mib(pid: u32) -> Option<f64> {
    let statm = std::fs::read_to_string(format!("/proc/{pid}/statm")).ok()?;
    let pages: f64 = statm.split_whitespace().nth(1)?.parse().ok()?;
    Some(pages * 4096.0 / (1024.0 * 1024.0))
}

/// A process that runs (a zombie — dead, not yet reaped by whoever inherited it — does not).
fn alive(pid: u32) -> bool {
    let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else { return false };
    // The state follows the parenthesised command name, which may itself hold parentheses.
    stat.rsplit_once(')').and_then(|(_, rest)| rest.trim_start().chars().next()).is_some_and(|state| state != 'Z')
}

/// Runs the soak with the `swarm` binary `exe`.
pub fn run(options: &SoakOptions, exe: &Path) -> Result<SoakReport, String> {
    let prefix = &options.prefix;
    let start = |duration: f64| {
        let mut c = Command::new(exe);
        c.args(["run", "--prefix", prefix, "--duration", &duration.to_string()]);
        if let Some(cfg) = &options.config {
            c.arg("--config").arg(cfg);
        }
        c.stdout(Stdio::null()).stderr(Stdio::null()).spawn().map_err(|e| format!("swarm run: {e}"))
    };
    let mut supervisor = start(options.duration.as_secs_f64() + 60.0)?;
    let deadline = Instant::now() + Duration::from_secs(15);
    let stages = loop {
        if let Some(r) = status_of(prefix) {
            if !r.stages.is_empty() && r.stages.iter().all(|s| s.state == "running") {
                break r.stages;
            }
        }
        if Instant::now() > deadline {
            let _ = supervisor.kill();
            return Err("the instance did not come up within 15 s".into());
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut report = SoakReport::default();
    let result = (|| -> Result<(), String> {
        let runtime = Runtime::new(prefix, &format!("soak-{}", std::process::id())).map_err(|e| e.to_string())?;
        let heartbeats: Vec<(String, Subscriber<StageStatus>)> = stages
            .iter()
            .map(|s| {
                Ok((s.name.clone(), runtime.subscriber::<StageStatus>(&topics::status(&s.name)).map_err(|e| e.to_string())?))
            })
            .collect::<Result<_, String>>()?;
        let detections = runtime.subscriber::<DetectionSet>(topics::DETECTIONS).map_err(|e| e.to_string())?;
        let mut pids: BTreeMap<String, u32> = stages.iter().map(|s| (s.name.clone(), s.pid)).collect();
        let mut rng = rand::rngs::StdRng::seed_from_u64(options.seed);
        let started = Instant::now();
        let mut last_set = Instant::now();
        let mut next_kill = started + options.kill_every;
        let mut next_rss = started;
        let mut waiting: Option<(String, u32, Instant)> = None;
        while started.elapsed() < options.duration {
            let now = Instant::now();
            while let Ok(Some(_)) = detections.receive() {
                report.longest_gap_ms = report.longest_gap_ms.max(now.duration_since(last_set).as_secs_f64() * 1e3);
                last_set = now;
                report.detection_sets += 1;
            }
            for (name, sub) in &heartbeats {
                while let Ok(Some(beat)) = sub.receive() {
                    pids.insert(name.clone(), beat.pid);
                    if let Some((stage, old, killed)) = &waiting {
                        if stage == name && beat.pid != *old {
                            report.kills.last_mut().expect("a kill is waited for").back_ms =
                                Some(now.duration_since(*killed).as_secs_f64() * 1e3);
                            waiting = None;
                        }
                    }
                }
            }
            if now >= next_rss {
                next_rss += Duration::from_secs(10);
                let total: f64 = pids.values().filter_map(|&p| resident_mib(p)).sum();
                report.rss_mib.push((started.elapsed().as_secs_f64(), total));
            }
            if now >= next_kill && waiting.is_none() {
                next_kill = now + options.kill_every;
                let names: Vec<&String> = pids.keys().collect();
                let name = names[rng.random_range(0..names.len())].clone();
                let pid = pids[&name];
                // SAFETY: SIGKILL to a child process of our supervisor.
                unsafe {
                    libc::kill(pid as i32, libc::SIGKILL);
                }
                report.kills.push(Kill { stage: name.clone(), at_s: started.elapsed().as_secs_f64(), back_ms: None });
                waiting = Some((name, pid, now));
            } else if let Some((_, _, killed)) = &waiting {
                if now.duration_since(*killed) > Duration::from_secs(10) {
                    waiting = None; // not back: stays None in the report
                }
            }
            // A tool's 10 ms look at its subscribers (the stages themselves wake on events).
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(())
    })();
    // The supervisor last: its children must die with it.
    let last_pids: Vec<u32> = status_of(prefix).map(|r| r.stages.iter().map(|s| s.pid).collect()).unwrap_or_default();
    let _ = supervisor.kill();
    let _ = supervisor.wait();
    std::thread::sleep(Duration::from_secs(1));
    report.orphans = last_pids.iter().filter(|&&p| alive(p)).count();
    // The next run on the prefix cleans up after the dead instance.
    let mut next = start(2.0)?;
    let _ = next.wait();
    report.files_left = std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten().map(|e| e.file_name().to_string_lossy().into_owned()).filter(|n| n.starts_with(prefix.as_str())).collect()
        })
        .unwrap_or_default();
    if crate::supervisor::status_path(prefix).exists() {
        report.files_left.push(crate::supervisor::status_path(prefix).display().to_string());
    }
    result.map(|()| report)
}

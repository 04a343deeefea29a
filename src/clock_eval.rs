//! `swarm clock-eval`: a master and a client through the link emulator, with a simulated vehicle
//! clock whose offset and drift are known, so every estimate's true error is known. Prints the
//! seed's Table 1–3 statistics of |error| per filter.

use std::collections::BTreeMap;
use std::io::IsTerminal;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use serde::Serialize;
use swarm_clock::filter::{Ema, FilterConfig};
use swarm_clock::service::{ClientConfig, ClientEvent, ClientLoop, ServerThread};
use swarm_clock::soft_clock::SoftClock;
use swarm_netem::{Profile, Proxy};

/// What to run.
#[derive(Debug, Clone)]
pub struct ClockEvalOptions {
    /// Samples measured per profile (after the warm-up).
    pub samples: usize,
    /// Samples fed to the filters before measuring.
    pub warmup: usize,
    /// Client poll interval.
    pub poll_interval: Duration,
    /// Emulator seed.
    pub seed: u64,
    /// Injected vehicle clock offset (ms) and drift (ppm).
    pub offset_ms: f64,
    /// Injected drift (ppm).
    pub drift_ppm: f64,
    /// An external master (e.g. in another network namespace) instead of one started here; it
    /// must serve the host clock.
    pub server: Option<SocketAddr>,
    /// Show a progress bar.
    pub progress: bool,
    /// Also run chronyd (`-x`: it never touches the clock) as a client of the same master
    /// through the same emulator, and report its |error| beside ours.
    pub chrony: bool,
}

impl Default for ClockEvalOptions {
    fn default() -> Self {
        Self {
            samples: 600,
            warmup: 400,
            poll_interval: Duration::from_millis(50),
            seed: 1,
            offset_ms: 250.0,
            drift_ppm: 20.0,
            server: None,
            progress: std::io::stderr().is_terminal(),
            chrony: false,
        }
    }
}

/// Statistics of |error| of one filter (ms), as in the seed's tables.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct ErrorStats {
    /// Largest |error|.
    pub max_ms: f64,
    /// Smallest |error|.
    pub min_ms: f64,
    /// Mean |error|.
    pub mean_ms: f64,
    /// Standard deviation of |error|.
    pub std_ms: f64,
    /// 3 × `std_ms`.
    pub three_sigma_ms: f64,
    /// Median |error|.
    pub median_ms: f64,
    /// Median of the signed error (estimate − truth): the estimator's bias. Two profiles whose
    /// exchanges differ only by a constant one-way shift show the same bias difference for every
    /// estimator (see the `asym-mirror` profile).
    pub bias_ms: f64,
    /// Share of samples whose true error lies within the published error bound.
    pub bound_coverage: f64,
}

/// Filters in report order: raw samples, the seed's exponential smoothing, ours.
pub const FILTERS: [&str; 5] = ["raw", "ema-0.1", "ema-0.01", "ema-0.001", "min-delay"];

impl ErrorStats {
    /// Statistics of `(|error| ns, within bound)` pairs.
    pub fn of(errors: &[(i64, bool)]) -> Self {
        let mut ms: Vec<f64> = errors.iter().map(|(e, _)| e.unsigned_abs() as f64 / 1e6).collect();
        if ms.is_empty() {
            return Self {
                max_ms: f64::NAN,
                min_ms: f64::NAN,
                mean_ms: f64::NAN,
                std_ms: f64::NAN,
                three_sigma_ms: f64::NAN,
                median_ms: f64::NAN,
                bias_ms: f64::NAN,
                bound_coverage: 0.0,
            };
        }
        ms.sort_by(f64::total_cmp);
        let n = ms.len() as f64;
        let mean = ms.iter().sum::<f64>() / n;
        let std = (ms.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
        let median_of = |sorted: &[f64]| {
            let n = sorted.len();
            if n % 2 == 1 {
                sorted[n / 2]
            } else {
                (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0
            }
        };
        let mut signed: Vec<f64> = errors.iter().map(|(e, _)| *e as f64 / 1e6).collect();
        signed.sort_by(f64::total_cmp);
        Self {
            max_ms: ms[ms.len() - 1],
            min_ms: ms[0],
            mean_ms: mean,
            std_ms: std,
            three_sigma_ms: 3.0 * std,
            median_ms: median_of(&ms),
            bias_ms: median_of(&signed),
            bound_coverage: errors.iter().filter(|(_, ok)| *ok).count() as f64 / n,
        }
    }
}

/// One profile's result.
#[derive(Debug, Clone, Serialize)]
pub struct ProfileReport {
    /// Per filter (see [`FILTERS`]).
    pub filters: BTreeMap<String, ErrorStats>,
    /// Requests sent, replies used, requests lost, datagrams dropped by the client.
    pub sent: u64,
    /// Replies used.
    pub accepted: u64,
    /// Requests unanswered.
    pub lost: u64,
    /// Datagrams the client dropped.
    pub dropped: u64,
}

/// Runs `profile` and measures every filter against the injected truth.
pub fn run_profile(name: &str, profile: Profile, opts: &ClockEvalOptions) -> Result<ProfileReport, Box<dyn std::error::Error>> {
    let master_clock = SoftClock::HOST;
    let (server, master_addr) = match opts.server {
        Some(addr) => (None, addr),
        None => {
            let s = ServerThread::start("127.0.0.1:0".parse()?, master_clock)?;
            let a = s.addr();
            (Some(s), a)
        }
    };
    let listen: SocketAddr = if master_addr.is_ipv4() { "127.0.0.1:0" } else { "[::1]:0" }.parse()?;
    let proxy = Proxy::start(listen, master_addr, profile, opts.seed)?;
    let local_clock = SoftClock::with_error((opts.offset_ms * 1e6) as i64, opts.drift_ppm);
    let mut client = ClientLoop::new(ClientConfig {
        server: proxy.front_addr(),
        poll_interval: opts.poll_interval,
        max_delay: Duration::from_secs(1),
        local_clock,
        filter: FilterConfig::default(),
    })?;
    let chrony = if opts.chrony { Some(ChronyClient::start(proxy.front_addr(), opts.poll_interval)?) } else { None };
    let mut chrony_errors: Vec<(i64, bool)> = Vec::new();
    let mut emas = [Ema::new(0.1, 100.0), Ema::new(0.01, 100.0), Ema::new(0.001, 100.0)];
    let mut errors: Vec<Vec<(i64, bool)>> = vec![Vec::with_capacity(opts.samples); FILTERS.len()];
    let total = opts.warmup + opts.samples;
    let bar = opts.progress.then(|| {
        let b = indicatif::ProgressBar::new(total as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} samples ({eta})")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b.set_message(name.to_string());
        b
    });
    // Give up when the link delivers nothing for long (e.g. a wrong --server).
    let patience = opts.poll_interval * 200 + Duration::from_secs(5);
    let mut last_sample = Instant::now();
    let mut seen = 0;
    while seen < total {
        match client.step(Instant::now() + opts.poll_interval)? {
            ClientEvent::Sample { exchange, host_rx_ns } => {
                last_sample = Instant::now();
                seen += 1;
                let smoothed: Vec<(i64, i64)> = emas.iter_mut().map(|f| (f.add(&exchange), f.bound_ns(exchange.t4))).collect();
                if seen <= opts.warmup {
                    continue;
                }
                let truth = master_clock.at(host_rx_ns) - local_clock.at(host_rx_ns);
                let est = client.filter.estimate(exchange.t4);
                let rows = [(exchange.offset_ns(), exchange.bound_ns())]
                    .into_iter()
                    .chain(smoothed)
                    .chain([(est.offset_ns, est.error_bound_ns)]);
                for (k, (value, bound)) in rows.enumerate() {
                    let err = value - truth;
                    errors[k].push((err, err.abs() <= bound));
                }
                // chronyd's estimate, read every 10th sample (a chronyc call costs a few ms):
                // the master serves this host's clock, so its true offset is 0.
                if let Some(c) = &chrony {
                    if seen % 10 == 0 {
                        if let Some(offset_ns) = c.offset_ns() {
                            chrony_errors.push((offset_ns, true));
                        }
                    }
                }
                if let Some(b) = &bar {
                    b.set_position(seen as u64);
                }
            }
            ClientEvent::Dropped(_) | ClientEvent::Timeout => {
                if last_sample.elapsed() > patience {
                    return Err(format!("{name}: no reply from {master_addr} through the emulator for {patience:?}").into());
                }
            }
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    drop(chrony);
    drop(proxy);
    if let Some(s) = server {
        s.stop()?;
    }
    let c = client.client.counters;
    let mut filters: BTreeMap<String, ErrorStats> =
        FILTERS.iter().zip(&errors).map(|(f, e)| (f.to_string(), ErrorStats::of(e))).collect();
    if opts.chrony {
        if chrony_errors.is_empty() {
            return Err(format!("{name}: chronyd gave no estimate").into());
        }
        filters.insert("chrony".into(), ErrorStats::of(&chrony_errors));
    }
    Ok(ProfileReport { filters, sent: c.sent, accepted: c.accepted, lost: c.lost, dropped: c.dropped() })
}

/// chronyd as an NTP client of `server`, polling about every `poll` (as a power of two),
/// never touching the clock (`-x`), queried through its command socket.
struct ChronyClient {
    child: std::process::Child,
    dir: std::path::PathBuf,
}

impl ChronyClient {
    fn start(server: SocketAddr, poll: Duration) -> Result<Self, Box<dyn std::error::Error>> {
        use std::os::unix::fs::PermissionsExt;
        let chronyd = ["/usr/sbin/chronyd", "/usr/bin/chronyd", "/sbin/chronyd"]
            .iter()
            .find(|p| std::path::Path::new(p).exists())
            .ok_or("chronyd is not installed (apt-get install chrony)")?;
        let dir = std::env::temp_dir().join(format!("swarm-clock-eval-chrony-{}-{}", std::process::id(), server.port()));
        std::fs::create_dir_all(&dir)?;
        // chronyd refuses a command socket in a directory others may write.
        std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700))?;
        let poll_log2 = (poll.as_secs_f64().log2().round() as i32).clamp(-6, 10);
        let conf = dir.join("chrony.conf");
        std::fs::write(
            &conf,
            format!(
                "server {} port {} minpoll {poll_log2} maxpoll {poll_log2} iburst\nport 0\ncmdport 0\nbindcmdaddress {d}/chronyd.sock\npidfile {d}/chronyd.pid\n",
                server.ip(),
                server.port(),
                d = dir.display()
            ),
        )?;
        let child = std::process::Command::new(chronyd)
            .args(["-x", "-d", "-u", "root", "-f"])
            .arg(&conf)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()?;
        Ok(Self { child, dir })
    }

    /// chronyd's current estimate of this host clock's offset from the master (ns): the
    /// "System time" of `tracking`. (`sourcestats`' offset is a residual after that, not an
    /// estimate of its own.)
    fn offset_ns(&self) -> Option<i64> {
        let out = std::process::Command::new("chronyc")
            .args(["-c", "-h"])
            .arg(self.dir.join("chronyd.sock"))
            .arg("tracking")
            .output()
            .ok()?;
        // CSV: reference id, name, stratum, reference time, system time (s), …
        let text = String::from_utf8_lossy(&out.stdout);
        let seconds: f64 = text.lines().next()?.trim().split(',').nth(4)?.parse().ok()?;
        Some((seconds * 1e9) as i64)
    }
}

impl Drop for ChronyClient {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// The report as a table.
pub fn render(name: &str, r: &ProfileReport, opts: &ClockEvalOptions) -> String {
    let mut s = format!(
        "profile {name}: {} samples after {} warm-up, poll {:?}, vehicle clock {:+} ms {:+} ppm; requests {} used {} lost {} dropped {}\n",
        opts.samples, opts.warmup, opts.poll_interval, opts.offset_ms, opts.drift_ppm, r.sent, r.accepted, r.lost, r.dropped
    );
    s += &format!(
        "  {:<10} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}\n",
        "|error| ms", "max", "min", "mean", "std", "3σ", "median", "bias", "in bound"
    );
    // chronyd has no published bound here: its "in bound" column reads 1.
    for f in FILTERS.iter().copied().chain(r.filters.contains_key("chrony").then_some("chrony")) {
        let e = &r.filters[f];
        s += &format!(
            "  {:<10} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>9.3}\n",
            f, e.max_ms, e.min_ms, e.mean_ms, e.std_ms, e.three_sigma_ms, e.median_ms, e.bias_ms, e.bound_coverage
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statistics_of_absolute_errors() {
        let s = ErrorStats::of(&[(-3_000_000, true), (1_000_000, true), (2_000_000, false)]);
        assert_eq!((s.max_ms, s.min_ms, s.median_ms, s.bias_ms), (3.0, 1.0, 2.0, 1.0));
        assert!((s.mean_ms - 2.0).abs() < 1e-12 && (s.three_sigma_ms - 3.0 * s.std_ms).abs() < 1e-12);
        assert!((s.std_ms - (2.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert!((s.bound_coverage - 2.0 / 3.0).abs() < 1e-12);
    }
}

//! CPU time of a process tree, from `/proc`: what a pipeline costs per scan (`swarm bench`, and
//! the dora-rs dataflow beside it in `benches/dora`), and the host's steal over the same time.
//! Read twice per run, never per scan.

/// The processes under `root` (itself included): `/proc/<pid>/stat`'s parent links.
pub fn tree(root: u32) -> Vec<u32> {
    let mut parent_of = Vec::new();
    if let Ok(dir) = std::fs::read_dir("/proc") {
        for entry in dir.flatten() {
            let Some(pid) = entry.file_name().to_str().and_then(|n| n.parse::<u32>().ok()) else { continue };
            let Ok(stat) = std::fs::read_to_string(format!("/proc/{pid}/stat")) else { continue };
            // "pid (comm) state ppid …": the name may hold spaces and parentheses.
            let Some(ppid) = stat.rsplit_once(')').and_then(|(_, rest)| rest.split_whitespace().nth(1)?.parse::<u32>().ok())
            else {
                continue;
            };
            parent_of.push((pid, ppid));
        }
    }
    let mut found = vec![root];
    let mut i = 0;
    while i < found.len() {
        let p = found[i];
        found.extend(parent_of.iter().filter(|&&(_, pp)| pp == p).map(|&(c, _)| c));
        i += 1;
    }
    found
}

/// Nanoseconds on a CPU of every thread of `pids` so far (`/proc/<pid>/task/<tid>/schedstat`);
/// threads that ended are not counted.
pub fn cpu_ns(pids: &[u32]) -> u64 {
    let mut total = 0;
    for pid in pids {
        let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else { continue };
        for task in tasks.flatten() {
            let Ok(s) = std::fs::read_to_string(task.path().join("schedstat")) else { continue };
            total += s.split_whitespace().next().and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
        }
    }
    total
}

/// CPU time of a process tree between two readings, and the host's steal over the same time.
#[derive(Debug, Clone, Copy)]
pub struct TreeCpu {
    root: u32,
    start_ns: u64,
    steal_start_ns: Option<u64>,
}

impl TreeCpu {
    /// Starts counting the tree under `root` (its processes now and later).
    pub fn start(root: u32) -> Self {
        Self { root, start_ns: cpu_ns(&tree(root)), steal_start_ns: steal_ns() }
    }

    /// CPU seconds the tree spent since [`TreeCpu::start`] (processes that ended in between
    /// are not counted: the pipelines measured keep theirs).
    pub fn seconds(&self) -> f64 {
        cpu_ns(&tree(self.root)).saturating_sub(self.start_ns) as f64 / 1e9
    }

    /// Milliseconds of steal ([`steal_ns`]) since [`TreeCpu::start`]; `None` where the kernel
    /// does not count it.
    pub fn steal_ms(&self) -> Option<f64> {
        Some(steal_ns()?.saturating_sub(self.steal_start_ns?) as f64 / 1e6)
    }
}

/// CPU time the hypervisor gave to others while this machine's CPUs wanted it (steal, summed
/// over the CPUs, `/proc/stat`), in ns since boot: read before and after a measured window, it
/// tells a window the host stalled from one the pipeline was slow in. `None` where the kernel
/// does not count it.
pub fn steal_ns() -> Option<u64> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    // "cpu user nice system idle iowait irq softirq steal …", in clock ticks.
    let ticks: u64 = stat.lines().next()?.split_whitespace().nth(8)?.parse().ok()?;
    // SAFETY: sysconf has no preconditions.
    let per_s = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    (per_s > 0).then(|| ticks * 1_000_000_000 / per_s as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steal_is_read_from_proc_stat_and_never_goes_back() {
        let first = steal_ns().expect("/proc/stat has a steal column on Linux ≥ 2.6.11");
        let second = steal_ns().unwrap();
        assert!(second >= first);
    }

    #[test]
    fn a_busy_child_shows_in_its_parents_tree() {
        let me = std::process::id();
        let cpu = TreeCpu::start(me);
        let mut child = std::process::Command::new("sh").args(["-c", "while :; do :; done"]).spawn().unwrap();
        assert!(tree(me).contains(&child.id()));
        // Within 5 s even on a loaded machine the spinning child gets 50 ms.
        let started = std::time::Instant::now();
        let mut spent = 0.0;
        while spent < 0.05 && started.elapsed() < std::time::Duration::from_secs(5) {
            std::thread::sleep(std::time::Duration::from_millis(10));
            spent = cpu.seconds();
        }
        child.kill().unwrap();
        child.wait().unwrap();
        assert!(spent >= 0.05, "the child spun, counted {spent} s");
    }
}

//! Per-stage scheduling: policy, priority and CPU set applied to a running child, and the PM QoS
//! request that keeps CPU idle exit latency low while the vehicle runs.

use super::config::{Policy, Scheduling};

/// Applies a scheduling policy, priority and CPU set to process `pid` (0: this process).
pub fn apply_scheduling(name: &str, pid: u32, s: &Scheduling) {
    if s.policy != Policy::Other {
        let policy = if s.policy == Policy::Fifo { libc::SCHED_FIFO } else { libc::SCHED_RR };
        let param = libc::sched_param { sched_priority: s.priority };
        // SAFETY: plain syscall on a child pid with a valid parameter struct.
        if unsafe { libc::sched_setscheduler(pid as i32, policy, &param) } != 0 {
            tracing::warn!(
                "{name}: cannot set {:?} priority {}: {} (needs root or CAP_SYS_NICE)",
                s.policy,
                s.priority,
                std::io::Error::last_os_error()
            );
        }
    }
    if s.policy == Policy::Other && (s.nice.is_some() || s.slice_us.is_some()) {
        match set_fair_attributes(pid, s.nice, s.slice_us) {
            Ok(()) => {}
            // A nice below 0 needs root or CAP_SYS_NICE; the slice does not.
            Err(e) if e.raw_os_error() == Some(libc::EPERM) && s.nice.is_some() => {
                let slice = if s.slice_us.is_some() { set_fair_attributes(pid, None, s.slice_us).err() } else { None };
                tracing::info!(
                    "{name}: nice {} refused (needs root or CAP_SYS_NICE){}",
                    s.nice.unwrap_or(0),
                    slice.map_or(String::new(), |e| format!("; slice {:?} µs refused too: {e}", s.slice_us))
                );
            }
            Err(e) => tracing::warn!("{name}: cannot set nice {:?}, slice {:?} µs: {e}", s.nice, s.slice_us),
        }
    }
    if !s.cpus.is_empty() {
        // SAFETY: cpu_set_t is plain data; CPU_SET indexes within it.
        unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            for &c in &s.cpus {
                libc::CPU_SET(c, &mut set);
            }
            if libc::sched_setaffinity(pid as i32, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
                tracing::warn!("{name}: cannot set CPU affinity {:?}: {}", s.cpus, std::io::Error::last_os_error());
            }
        }
    }
}

/// Asks the kernel (PM QoS, `/dev/cpu_dma_latency`) to keep every CPU's idle exit latency within
/// `us`; the request lasts while the returned file is open. A failure is logged, not fatal.
pub(super) fn request_cpu_dma_latency(us: i32) -> Option<std::fs::File> {
    use std::io::Write;
    let result = std::fs::OpenOptions::new()
        .write(true)
        .open("/dev/cpu_dma_latency")
        .and_then(|mut f| f.write_all(&us.to_ne_bytes()).map(|()| f));
    match result {
        Ok(f) => {
            tracing::info!("holding a PM QoS request: CPU idle exit latency ≤ {us} µs");
            Some(f)
        }
        Err(e) => {
            tracing::warn!("cannot request a CPU idle latency of {us} µs (/dev/cpu_dma_latency: {e}; needs root)");
            None
        }
    }
}

/// `struct sched_attr` of the kernel ABI (`sched_setattr(2)`), its first version's fields.
#[repr(C)]
#[derive(Default)]
struct SchedAttr {
    size: u32,
    sched_policy: u32,
    sched_flags: u64,
    sched_nice: i32,
    sched_priority: u32,
    sched_runtime: u64,
    sched_deadline: u64,
    sched_period: u64,
}

/// SCHED_OTHER with nice `nice` (or the current one) and EEVDF's custom slice `slice_us`.
fn set_fair_attributes(pid: u32, nice: Option<i32>, slice_us: Option<u64>) -> std::io::Result<()> {
    let nice = match nice {
        Some(n) => n,
        None => {
            // SAFETY: plain syscall; -1 is a valid nice, so errno tells a failure.
            unsafe {
                *libc::__errno_location() = 0;
                let n = libc::getpriority(libc::PRIO_PROCESS, pid as libc::id_t);
                if n == -1 && *libc::__errno_location() != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                n
            }
        }
    };
    let attr = SchedAttr {
        size: std::mem::size_of::<SchedAttr>() as u32,
        sched_policy: libc::SCHED_OTHER as u32,
        sched_nice: nice,
        sched_runtime: slice_us.map_or(0, |us| us * 1000),
        ..Default::default()
    };
    // SAFETY: sched_setattr on a child pid with a valid, sized attribute struct.
    if unsafe { libc::syscall(libc::SYS_sched_setattr, pid as libc::pid_t, &attr as *const SchedAttr, 0u32) } != 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(())
}

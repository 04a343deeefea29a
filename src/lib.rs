//! The top floor of the swarm runtime, behind the `swarm` binary: the supervisor, the
//! in-process chain, recording, replay, the live views and the topic tools — what runs on a
//! vehicle — and, with the `tools` feature (default), the developer's tools: evaluation,
//! benchmarks, the simulated fleet, soak, the clock evaluation, fuzz drivers and plots.
#![deny(missing_docs)]

#[cfg(feature = "tools")]
pub mod bench;
pub mod calibrate;
pub mod chain;
#[cfg(feature = "tools")]
pub mod clock_eval;
pub mod cpu;
#[cfg(feature = "tools")]
pub mod eval;
#[cfg(feature = "tools")]
pub mod eval_localise;
#[cfg(feature = "tools")]
pub mod eval_track;
#[cfg(feature = "tools")]
pub mod eval_warning;
#[cfg(feature = "tools")]
pub mod fleet;
pub mod fleet_view;
#[cfg(feature = "tools")]
pub mod fuzz;
pub mod install;
pub mod latency;
#[cfg(feature = "tools")]
pub mod link_bench;
pub mod map_build;
#[cfg(feature = "tools")]
pub mod map_localise;
#[cfg(feature = "tools")]
pub mod plot;
pub mod record;
pub mod replay;
#[cfg(feature = "tools")]
pub mod soak;
pub mod stats;
pub mod supervisor;
pub mod tap;
pub mod topic_tools;
pub mod view;

/// `[x0, y0, x1, y1]` segments as the verifier's map type.
pub fn map_segments(segments: &[[f64; 4]]) -> Vec<swarm_detect::MapSegment> {
    segments.iter().map(|&[x0, y0, x1, y1]| swarm_detect::MapSegment { x0, y0, x1, y1 }).collect()
}

/// SIGINT and SIGTERM, blocked in this thread (and the threads it starts afterwards) so that
/// [`TerminationSignals::wait`] receives them: a tool's clean stop without signal handlers.
pub struct TerminationSignals(libc::sigset_t);

impl TerminationSignals {
    /// Blocks SIGINT and SIGTERM; call before starting threads.
    pub fn block() -> std::io::Result<Self> {
        // SAFETY: a zeroed sigset_t is initialised by sigemptyset before use.
        unsafe {
            let mut set: libc::sigset_t = std::mem::zeroed();
            libc::sigemptyset(&mut set);
            libc::sigaddset(&mut set, libc::SIGINT);
            libc::sigaddset(&mut set, libc::SIGTERM);
            let r = libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
            if r != 0 {
                return Err(std::io::Error::from_raw_os_error(r));
            }
            Ok(Self(set))
        }
    }

    /// Waits for one of them; returns its number.
    pub fn wait(&self) -> std::io::Result<i32> {
        let mut sig = 0;
        // SAFETY: the set was initialised in `block`.
        let r = unsafe { libc::sigwait(&self.0, &mut sig) };
        if r != 0 {
            return Err(std::io::Error::from_raw_os_error(r));
        }
        Ok(sig)
    }

    /// True if one of them is pending (taken from the queue), without waiting.
    pub fn pending(&self) -> bool {
        let zero = libc::timespec { tv_sec: 0, tv_nsec: 0 };
        // SAFETY: the set was initialised in `block`; a null siginfo pointer is allowed.
        unsafe { libc::sigtimedwait(&self.0, std::ptr::null_mut(), &zero) > 0 }
    }
}

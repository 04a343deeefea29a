//! Wake-up between processes: a doorbell per topic — a 32-bit ring counter in a small shared
//! memory file — rung by the publisher after each send and waited on by subscribers with
//! `futex_waitv` (Linux ≥ 5.16), several doorbells at once with one deadline.
//!
//! Why not iceoryx2's event service: in 0.10 its inter-process event is a Unix datagram per
//! notification plus, per wait, three `fcntl`s, a `setsockopt` and a second `recvfrom` (seen with
//! strace), and its WaitSet allocates per wake-up. A futex wait is one system call, a ring with
//! nobody waiting none; nothing allocates.

use std::ffi::CString;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::Instant;

use crate::RuntimeError;

#[repr(C)]
struct Bell {
    /// Rings so far (wraps).
    rings: AtomicU32,
    /// Processes waiting on this bell right now; a ring skips the wake-up call when 0.
    waiters: AtomicU32,
}

const MAP_LEN: usize = 64;

/// One topic's doorbell, mapped into this process.
pub struct Doorbell {
    bell: *mut Bell,
}

// SAFETY: the mapping is process-wide and only accessed through atomics.
unsafe impl Send for Doorbell {}
// SAFETY: as above; `&Doorbell` only rings or reads atomics (e.g. a network thread ringing the
// stage thread's inbox bell).
unsafe impl Sync for Doorbell {}

impl Doorbell {
    /// File name (in /dev/shm) of the doorbell of `topic` in the instance with `prefix`.
    pub fn file_name(prefix: &str, topic: &str) -> String {
        format!("{prefix}bell.{}", topic.replace('/', "."))
    }

    /// Opens (creating if needed) the doorbell of `topic`.
    pub fn open(prefix: &str, topic: &str) -> Result<Self, RuntimeError> {
        let name = Self::file_name(prefix, topic);
        let err = |what: &str| RuntimeError::Ipc {
            operation: format!("{what} doorbell {name}"),
            detail: std::io::Error::last_os_error().to_string(),
        };
        let c_name = CString::new(format!("/{name}")).map_err(|_| RuntimeError::InvalidName(name.clone()))?;
        // SAFETY: plain POSIX calls on a name we own; the mapping is checked before use.
        unsafe {
            let fd = libc::shm_open(c_name.as_ptr(), libc::O_CREAT | libc::O_RDWR, 0o600);
            if fd < 0 {
                return Err(err("open"));
            }
            // Creating and sizing race harmlessly: ftruncate to the same length, zero-filled.
            if libc::ftruncate(fd, MAP_LEN as libc::off_t) != 0 {
                libc::close(fd);
                return Err(err("size"));
            }
            let p = libc::mmap(std::ptr::null_mut(), MAP_LEN, libc::PROT_READ | libc::PROT_WRITE, libc::MAP_SHARED, fd, 0);
            libc::close(fd);
            if p == libc::MAP_FAILED {
                return Err(err("map"));
            }
            Ok(Self { bell: p.cast() })
        }
    }

    fn bell(&self) -> &Bell {
        // SAFETY: mapped for the lifetime of self; all-zero is a valid Bell.
        unsafe { &*self.bell }
    }

    /// The ring count now: pass it to [`wait_any`] to sleep until the next ring.
    pub fn rings(&self) -> u32 {
        self.bell().rings.load(Ordering::SeqCst)
    }

    /// Rings: wakes every process waiting on this bell.
    pub fn ring(&self) {
        let b = self.bell();
        b.rings.fetch_add(1, Ordering::SeqCst);
        // Dekker with `wait_any`: either we see its waiter count or it sees our ring.
        if b.waiters.load(Ordering::SeqCst) > 0 {
            // SAFETY: a shared (not private) futex word in our mapping.
            unsafe {
                libc::syscall(libc::SYS_futex, &b.rings as *const AtomicU32, libc::FUTEX_WAKE, i32::MAX);
            }
        }
    }
}

impl Drop for Doorbell {
    fn drop(&mut self) {
        // SAFETY: unmapping our own mapping once.
        unsafe {
            libc::munmap(self.bell.cast(), MAP_LEN);
        }
    }
}

/// `struct futex_waitv` of the kernel ABI.
#[repr(C)]
struct FutexWaitv {
    val: u64,
    uaddr: u64,
    flags: u32,
    reserved: u32,
}

const FUTEX2_SIZE_U32: u32 = 0x02;
/// Most doorbells one wait covers (the kernel's limit).
pub const MAX_BELLS: usize = 128;

/// Checks that this kernel lets a process wait on doorbells: `futex_waitv` exists (Linux ≥ 5.16)
/// and no seccomp filter refuses it. Without it every wait would return at once and a stage would
/// spin at 100 % CPU, so [`Runtime::new`](crate::Runtime::new) refuses to start instead.
pub fn ensure_supported() -> std::io::Result<()> {
    let word = AtomicU32::new(1);
    // Expecting 0 where the word holds 1: a kernel that has the call returns EAGAIN at once.
    let w = FutexWaitv { val: 0, uaddr: &word as *const AtomicU32 as u64, flags: FUTEX2_SIZE_U32, reserved: 0 };
    // SAFETY: one valid entry pointing at a live local word; no timeout.
    let r = unsafe {
        libc::syscall(
            libc::SYS_futex_waitv,
            &w as *const FutexWaitv,
            1 as libc::c_uint,
            0 as libc::c_uint,
            std::ptr::null::<libc::timespec>(),
            libc::CLOCK_MONOTONIC,
        )
    };
    let e = std::io::Error::last_os_error();
    match (r, e.raw_os_error()) {
        (-1, Some(libc::EAGAIN)) => Ok(()),
        (-1, Some(libc::ENOSYS)) | (-1, Some(libc::EPERM)) => Err(std::io::Error::new(
            std::io::ErrorKind::Unsupported,
            format!("futex_waitv is not available ({e}): doorbells need Linux ≥ 5.16 and no seccomp filter refusing the call"),
        )),
        (-1, _) => Err(e),
        _ => Err(std::io::Error::other(format!("futex_waitv returned {r} for a word that does not match"))),
    }
}

/// Sleeps until one of `bells` rings past the count given with it, or until `deadline`; returns
/// at once when one already has. Spurious returns (signals) are possible: callers re-check.
/// An error is the kernel refusing the wait itself (see [`ensure_supported`]), never a ring or
/// a timeout.
pub fn wait_any(bells: &[(&Doorbell, u32)], deadline: Option<Instant>) -> std::io::Result<()> {
    let n = bells.len().min(MAX_BELLS);
    let mut waitv: [FutexWaitv; MAX_BELLS] = std::array::from_fn(|_| FutexWaitv { val: 0, uaddr: 0, flags: 0, reserved: 0 });
    for (w, (bell, seen)) in waitv.iter_mut().zip(bells) {
        *w = FutexWaitv {
            val: u64::from(*seen),
            uaddr: &bell.bell().rings as *const AtomicU32 as u64,
            flags: FUTEX2_SIZE_U32,
            reserved: 0,
        };
    }
    let timeout = deadline.map(|d| {
        // futex_waitv takes an absolute CLOCK_MONOTONIC instant. `Instant` is read first, so the
        // instant computed is never before `d` (at worst a microsecond after).
        let left = d.saturating_duration_since(Instant::now());
        let mut now = libc::timespec { tv_sec: 0, tv_nsec: 0 };
        // SAFETY: writing into a local timespec.
        unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut now) };
        let total = now.tv_nsec as u64 + u64::from(left.subsec_nanos());
        libc::timespec {
            tv_sec: now.tv_sec + left.as_secs() as libc::time_t + (total / 1_000_000_000) as libc::time_t,
            tv_nsec: (total % 1_000_000_000) as _,
        }
    });
    if n == 0 {
        // Nothing to wait on (a stage driven by its tick alone): sleep until the deadline.
        // (futex_waitv would refuse an empty list at once.)
        let t = timeout.unwrap_or(libc::timespec { tv_sec: libc::time_t::MAX / 2, tv_nsec: 0 });
        // SAFETY: a valid absolute timespec.
        unsafe { libc::clock_nanosleep(libc::CLOCK_MONOTONIC, libc::TIMER_ABSTIME, &t, std::ptr::null_mut()) };
        return Ok(());
    }
    for (bell, _) in &bells[..n] {
        bell.bell().waiters.fetch_add(1, Ordering::SeqCst);
    }
    // SAFETY: waitv holds n valid entries pointing into live mappings; timeout lives across the call.
    let r = unsafe {
        libc::syscall(
            libc::SYS_futex_waitv,
            waitv.as_ptr(),
            n as libc::c_uint,
            0 as libc::c_uint,
            timeout.as_ref().map_or(std::ptr::null(), |t| t as *const libc::timespec),
            libc::CLOCK_MONOTONIC,
        )
    };
    // Read before anything else can overwrite errno.
    let error = (r < 0).then(std::io::Error::last_os_error);
    for (bell, _) in &bells[..n] {
        bell.bell().waiters.fetch_sub(1, Ordering::SeqCst);
    }
    match error.as_ref().and_then(|e| e.raw_os_error()) {
        // Woken by a ring (r ≥ 0), a count that already moved, the deadline, or a signal.
        None | Some(libc::EAGAIN) | Some(libc::ETIMEDOUT) | Some(libc::EINTR) => Ok(()),
        Some(_) => Err(error.expect("r < 0")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn a_ring_through_another_mapping_wakes_a_waiter_and_a_deadline_ends_a_wait() {
        let prefix = format!("dbtest{}_", std::process::id());
        let a = Doorbell::open(&prefix, "x/a").unwrap();
        let b = Doorbell::open(&prefix, "x/b").unwrap();
        let start = Instant::now();
        ensure_supported().unwrap();
        wait_any(&[(&a, a.rings()), (&b, b.rings())], Some(start + Duration::from_millis(50))).unwrap();
        assert!(start.elapsed() >= Duration::from_millis(45), "{:?}", start.elapsed());
        // Rung through a second mapping of the same file, as another process would.
        let p = prefix.clone();
        let ringer = std::thread::spawn(move || {
            let other = Doorbell::open(&p, "x/b").unwrap();
            std::thread::sleep(Duration::from_millis(30));
            other.ring();
        });
        let (seen_a, seen_b) = (a.rings(), b.rings());
        let start = Instant::now();
        while b.rings() == seen_b && start.elapsed() < Duration::from_secs(5) {
            wait_any(&[(&a, seen_a), (&b, seen_b)], Some(start + Duration::from_secs(5))).unwrap();
        }
        ringer.join().unwrap();
        assert_eq!(b.rings(), seen_b.wrapping_add(1));
        // Woken by the ring, not by the 5 s deadline (the margin: this project's VMs freeze for
        // up to 2.2 s at a time; 1.94 s was seen here).
        assert!(start.elapsed() < Duration::from_secs(4), "{:?}", start.elapsed());
        // Nothing to wait on: sleeps until the deadline.
        let t = Instant::now();
        wait_any(&[], Some(t + Duration::from_millis(30))).unwrap();
        assert!(t.elapsed() >= Duration::from_millis(25));
        // A ring since the count given: no sleep.
        let t = Instant::now();
        wait_any(&[(&b, seen_b)], Some(t + Duration::from_secs(5))).unwrap();
        assert!(t.elapsed() < Duration::from_secs(4), "slept toward the 5 s deadline: {:?}", t.elapsed());
        drop((a, b));
        for t in ["x/a", "x/b"] {
            std::fs::remove_file(format!("/dev/shm/{}", Doorbell::file_name(&prefix, t))).unwrap();
        }
    }

    /// A kernel without `futex_waitv` (here: a seccomp filter answering ENOSYS, as an old kernel
    /// would) is refused with a clear error instead of letting every wait return at once.
    #[test]
    fn a_kernel_without_futex_waitv_is_refused() {
        // SAFETY: the child only makes system calls and leaves with _exit.
        let pid = unsafe { libc::fork() };
        assert!(pid >= 0);
        if pid == 0 {
            const LD_NR: u16 = 0x20; // BPF_LD | BPF_W | BPF_ABS: seccomp_data.nr
            const JEQ: u16 = 0x15; // BPF_JMP | BPF_JEQ | BPF_K
            const RET: u16 = 0x06; // BPF_RET | BPF_K
            let filter = [
                libc::sock_filter { code: LD_NR, jt: 0, jf: 0, k: 0 },
                libc::sock_filter { code: JEQ, jt: 0, jf: 1, k: libc::SYS_futex_waitv as u32 },
                libc::sock_filter { code: RET, jt: 0, jf: 0, k: libc::SECCOMP_RET_ERRNO | libc::ENOSYS as u32 },
                libc::sock_filter { code: RET, jt: 0, jf: 0, k: libc::SECCOMP_RET_ALLOW },
            ];
            let prog = libc::sock_fprog { len: filter.len() as u16, filter: filter.as_ptr() as *mut _ };
            // SAFETY: a valid filter program that outlives the call; this process only.
            let ok = unsafe {
                libc::prctl(libc::PR_SET_NO_NEW_PRIVS, 1, 0, 0, 0) == 0
                    && libc::prctl(libc::PR_SET_SECCOMP, libc::SECCOMP_MODE_FILTER, &prog as *const libc::sock_fprog) == 0
            };
            let refused = ok && ensure_supported().is_err_and(|e| e.kind() == std::io::ErrorKind::Unsupported);
            // SAFETY: leaving the forked child without running the parent's destructors.
            unsafe { libc::_exit(if refused { 0 } else { 1 }) };
        }
        let mut status = 0;
        // SAFETY: waiting for our own child.
        assert_eq!(unsafe { libc::waitpid(pid, &mut status, 0) }, pid);
        assert!(libc::WIFEXITED(status) && libc::WEXITSTATUS(status) == 0, "child status {status}");
        ensure_supported().unwrap();
    }
}

//! One hop with wake-up for a 541-beam scan: publish → subscriber woken → sample read, between
//! two threads of this process with separate iceoryx2 nodes (the same shared-memory path as
//! between processes), next to a Unix-domain datagram socket carrying the scan as postcard.
//!
//! Measured as a pipeline stage sees it: one scan every [`SPACING`], the subscriber asleep in
//! between, the time from the publisher's stamp (taken before it loans or serialises) to the
//! subscriber holding the sample. Criterion reports the mean one-way hop; after each benchmark
//! the percentiles of every hop it timed (warm-up included) are printed. Compare the two lines of
//! one condition in one run.

use std::os::unix::net::UnixDatagram;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, Criterion, SamplingMode};
use swarm_runtime::doorbell::wait_any;
use swarm_runtime::{Runtime, Subscriber, ZeroInit};
use swarm_schemas::LaserScan;

/// Time between scans: long enough for the subscriber to go to sleep (and its CPU to idle), as
/// between two S300 scans, short enough for thousands of hops per benchmark.
const SPACING: Duration = Duration::from_micros(500);

fn scan() -> LaserScan {
    let mut s = LaserScan { angle_min: -2.356, angle_increment: 0.0087, range_max: 30.0, ..Default::default() };
    for i in 0..541 {
        s.ranges.push(1.0 + (i % 50) as f32 * 0.1).unwrap();
    }
    s
}

/// CLOCK_MONOTONIC in ns: one clock for both threads.
fn monotonic_ns() -> i64 {
    let mut t = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: writing into a local timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut t) };
    t.tv_sec * 1_000_000_000 + t.tv_nsec
}

/// Waits like a stage: sleeps on the topic's doorbell until a sample is there.
fn next<T: ZeroInit>(sub: &Subscriber<T>) -> swarm_runtime::Received<T> {
    loop {
        let seen = sub.doorbell().rings();
        if let Some(s) = sub.receive().unwrap() {
            return s;
        }
        wait_any(&[(sub.doorbell(), seen)], Some(Instant::now() + Duration::from_secs(1))).unwrap();
    }
}

/// Where and how both ends run: the wake-up across CPUs of a VM costs far more than either
/// transport, so each condition is measured for both.
#[derive(Clone, Copy)]
enum Condition {
    /// As the scheduler places them.
    Default,
    /// Both threads on CPU 1 (as `config/vehicle-realtime.toml` places the stages).
    Pinned,
    /// A PM QoS request of 0 µs held (idle CPUs poll instead of halting; needs root).
    PmQos,
}

impl Condition {
    fn label(self) -> &'static str {
        match self {
            Condition::Default => "default",
            Condition::Pinned => "pinned to one CPU",
            Condition::PmQos => "PM QoS 0 µs",
        }
    }

    fn enter_thread(self) {
        if let Condition::Pinned = self {
            pin_to(Some(1));
        }
    }
}

/// Pins the calling thread to `cpu`, or lets it run anywhere.
fn pin_to(cpu: Option<usize>) {
    // SAFETY: a zeroed cpu_set_t filled by CPU_SET, applied to the calling thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        match cpu {
            Some(c) => libc::CPU_SET(c, &mut set),
            None => (0..libc::CPU_SETSIZE as usize).for_each(|c| libc::CPU_SET(c, &mut set)),
        }
        libc::sched_setaffinity(0, size_of::<libc::cpu_set_t>(), &set);
    }
}

/// What the subscriber thread has measured so far: the sum and count of hop latencies, shared
/// with the publishing side, and every latency for the percentiles.
#[derive(Default)]
struct Hops {
    total_ns: AtomicU64,
    count: AtomicU64,
}

impl Hops {
    fn record(&self, all: &mut Vec<u64>, published_ns: i64) {
        let ns = (monotonic_ns() - published_ns).max(0) as u64;
        all.push(ns);
        self.total_ns.fetch_add(ns, Ordering::SeqCst);
        self.count.fetch_add(1, Ordering::SeqCst);
    }
}

/// Runs one benchmark: `publish(stamp)` once per [`SPACING`], the subscriber thread recording
/// each hop into `hops`; returns criterion's figure (the summed hop latencies).
fn spaced_hops(c: &mut Criterion, name: &str, hops: &Hops, mut publish: impl FnMut(i64)) {
    let mut group = c.benchmark_group("hop");
    group
        .sampling_mode(SamplingMode::Flat)
        .sample_size(20)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(6));
    group.bench_function(name, |b| {
        b.iter_custom(|iters| {
            let (count0, total0) = (hops.count.load(Ordering::SeqCst), hops.total_ns.load(Ordering::SeqCst));
            // Waits for the hop before: a VM stall of the subscriber must not overflow its
            // buffer (16 samples) and lose hops.
            let received = |n: u64| {
                while hops.count.load(Ordering::SeqCst) < count0 + n {
                    std::thread::sleep(Duration::from_micros(100));
                }
            };
            let mut slot = Instant::now();
            for i in 0..iters {
                slot += SPACING;
                std::thread::sleep(slot.saturating_duration_since(Instant::now()));
                received(i);
                publish(monotonic_ns());
            }
            received(iters);
            Duration::from_nanos(hops.total_ns.load(Ordering::SeqCst) - total0)
        })
    });
    group.finish();
}

fn print_percentiles(name: &str, mut all: Vec<u64>) {
    all.sort_unstable();
    let q = |p: f64| all[((all.len() - 1) as f64 * p) as usize] as f64 / 1e3;
    eprintln!("{name}: {} hops, one-way µs p50 {:.2} p90 {:.2} p99 {:.2} max {:.2}", all.len(), q(0.5), q(0.9), q(0.99), q(1.0));
}

fn iceoryx2_hop(c: &mut Criterion, cond: Condition) {
    let prefix = format!("hop{}_", std::process::id());
    let hops = Arc::new(Hops::default());
    let (ready_tx, ready_rx) = mpsc::channel();
    let (sub_prefix, sub_hops) = (prefix.clone(), hops.clone());
    let subscriber = std::thread::spawn(move || {
        cond.enter_thread();
        let rt = Runtime::new(&sub_prefix, "subscriber").unwrap();
        let input = rt.subscriber::<LaserScan>("bench/scan").unwrap();
        ready_tx.send(()).unwrap();
        let mut all = Vec::with_capacity(1 << 16);
        loop {
            let s = next(&input);
            if s.ranges.is_empty() {
                return all; // the stop message
            }
            sub_hops.record(&mut all, s.header.stamp.ns);
        }
    });
    ready_rx.recv().unwrap();
    let rt = Runtime::new(&prefix, "publisher").unwrap();
    let out = rt.publisher::<LaserScan>("bench/scan").unwrap();
    std::thread::sleep(Duration::from_millis(100)); // let both ends connect
    let template = scan();
    cond.enter_thread();
    let name = format!("{}: iceoryx2 loan/write/send + doorbell (541 beams)", cond.label());
    spaced_hops(c, &name, &hops, |stamp| {
        out.publish(|s| {
            *s = template; // written in place into the loaned sample
            s.header.stamp.ns = stamp;
            true
        })
        .unwrap();
    });
    out.publish(|s| {
        s.ranges.clear();
        true
    })
    .unwrap();
    print_percentiles(&name, subscriber.join().unwrap());
    pin_to(None);
    drop((out, rt));
    swarm_runtime::cleanup_instance(&prefix).unwrap();
}

fn uds_hop(c: &mut Criterion, cond: Condition) {
    let (tx, rx) = UnixDatagram::pair().unwrap();
    let hops = Arc::new(Hops::default());
    let sub_hops = hops.clone();
    let subscriber = std::thread::spawn(move || {
        cond.enter_thread();
        let mut buf = vec![0u8; 64 * 1024];
        let mut all = Vec::with_capacity(1 << 16);
        loop {
            let n = rx.recv(&mut buf).unwrap();
            let s: LaserScan = postcard::from_bytes(&buf[..n]).unwrap();
            if s.ranges.is_empty() {
                return all;
            }
            sub_hops.record(&mut all, s.header.stamp.ns);
        }
    });
    let mut template = scan();
    let mut buf = vec![0u8; 64 * 1024];
    cond.enter_thread();
    let name = format!("{}: Unix datagram socket + postcard (541 beams)", cond.label());
    spaced_hops(c, &name, &hops, |stamp| {
        template.header.stamp.ns = stamp;
        let bytes = postcard::to_slice(&template, &mut buf).unwrap();
        tx.send(bytes).unwrap();
    });
    let stop = postcard::to_slice(&LaserScan::default(), &mut buf).unwrap();
    tx.send(stop).unwrap();
    print_percentiles(&name, subscriber.join().unwrap());
    pin_to(None);
}

fn hops(c: &mut Criterion) {
    for cond in [Condition::Default, Condition::Pinned] {
        iceoryx2_hop(c, cond);
        uds_hop(c, cond);
    }
    // Held while the file is open; skipped without root.
    match std::fs::OpenOptions::new().write(true).open("/dev/cpu_dma_latency") {
        Ok(mut qos) => {
            use std::io::Write;
            qos.write_all(&0i32.to_ne_bytes()).unwrap();
            iceoryx2_hop(c, Condition::PmQos);
            uds_hop(c, Condition::PmQos);
        }
        Err(e) => eprintln!("PM QoS condition skipped: /dev/cpu_dma_latency: {e} (needs root)"),
    }
}

criterion_group!(benches, hops);
criterion_main!(benches);

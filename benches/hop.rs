//! One hop with wake-up for a 541-beam scan: publish → subscriber woken → sample read, between
//! two threads of this process with separate iceoryx2 nodes (the same shared-memory path as
//! between processes), next to a Unix-domain datagram socket carrying the scan as postcard.
//! Each iteration is a round trip (scan out, 8-byte acknowledgement back), so the per-hop cost
//! is about half; compare the two lines of one condition in one run.

use std::os::unix::net::UnixDatagram;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, Criterion};
use swarm_runtime::doorbell::wait_any;
use swarm_runtime::{Runtime, Subscriber, ZeroInit};
use swarm_schemas::{LaserScan, StageStatus};

fn scan() -> LaserScan {
    let mut s = LaserScan { angle_min: -2.356, angle_increment: 0.0087, range_max: 30.0, ..Default::default() };
    for i in 0..541 {
        s.ranges.push(1.0 + (i % 50) as f32 * 0.1).unwrap();
    }
    s
}

/// Waits like a stage: sleeps on the topic's doorbell until a sample is there.
fn next<T: ZeroInit>(sub: &Subscriber<T>) -> swarm_runtime::Received<T> {
    loop {
        let seen = sub.doorbell().rings();
        if let Some(s) = sub.receive().unwrap() {
            return s;
        }
        wait_any(&[(sub.doorbell(), seen)], Some(Instant::now() + Duration::from_secs(1)));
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

fn iceoryx2_round_trip(c: &mut Criterion, cond: Condition) {
    let prefix = format!("hop{}_", std::process::id());
    let (ready_tx, ready_rx) = mpsc::channel();
    let echo_prefix = prefix.clone();
    let echo = std::thread::spawn(move || {
        cond.enter_thread();
        let rt = Runtime::new(&echo_prefix, "echo").unwrap();
        let input = rt.subscriber::<LaserScan>("bench/scan").unwrap();
        let ack = rt.publisher::<StageStatus>("bench/ack").unwrap();
        ready_tx.send(()).unwrap();
        loop {
            let beams = next(&input).ranges.len() as u32;
            if beams == 0 {
                return; // the stop message
            }
            ack.publish(|a| {
                a.beat = beams;
                true
            })
            .unwrap();
        }
    });
    ready_rx.recv().unwrap();
    let rt = Runtime::new(&prefix, "bench").unwrap();
    let out = rt.publisher::<LaserScan>("bench/scan").unwrap();
    let acks = rt.subscriber::<StageStatus>("bench/ack").unwrap();
    std::thread::sleep(Duration::from_millis(100)); // let both ends connect
    let template = scan();
    cond.enter_thread();
    c.bench_function(&format!("hop round trip, {}: iceoryx2 loan/write/send + doorbell (541 beams)", cond.label()), |b| {
        b.iter(|| {
            out.publish(|s| {
                *s = template; // written in place into the loaned sample
                true
            })
            .unwrap();
            drop(next(&acks));
        })
    });
    out.publish(|s| {
        s.ranges.clear();
        true
    })
    .unwrap();
    echo.join().unwrap();
    pin_to(None);
    drop((out, acks, rt));
    swarm_runtime::cleanup_instance(&prefix).unwrap();
}

fn uds_round_trip(c: &mut Criterion, cond: Condition) {
    let (a, b) = UnixDatagram::pair().unwrap();
    let echo = std::thread::spawn(move || {
        cond.enter_thread();
        let mut buf = vec![0u8; 64 * 1024];
        loop {
            let n = b.recv(&mut buf).unwrap();
            let s: LaserScan = postcard::from_bytes(&buf[..n]).unwrap();
            if s.ranges.is_empty() {
                break;
            }
            b.send(&(s.ranges.len() as u64).to_le_bytes()).unwrap();
        }
    });
    let template = scan();
    let mut buf = vec![0u8; 64 * 1024];
    let mut ack = [0u8; 8];
    cond.enter_thread();
    c.bench_function(&format!("hop round trip, {}: Unix datagram socket + postcard (541 beams)", cond.label()), |bench| {
        bench.iter(|| {
            let bytes = postcard::to_slice(&template, &mut buf).unwrap();
            a.send(bytes).unwrap();
            a.recv(&mut ack).unwrap();
        })
    });
    let stop = postcard::to_slice(&LaserScan::default(), &mut buf).unwrap();
    a.send(stop).unwrap();
    echo.join().unwrap();
    pin_to(None);
}

fn hops(c: &mut Criterion) {
    for cond in [Condition::Default, Condition::Pinned] {
        iceoryx2_round_trip(c, cond);
        uds_round_trip(c, cond);
    }
    // Held while the file is open; skipped without root.
    match std::fs::OpenOptions::new().write(true).open("/dev/cpu_dma_latency") {
        Ok(mut qos) => {
            use std::io::Write;
            qos.write_all(&0i32.to_ne_bytes()).unwrap();
            iceoryx2_round_trip(c, Condition::PmQos);
            uds_round_trip(c, Condition::PmQos);
        }
        Err(e) => eprintln!("PM QoS condition skipped: /dev/cpu_dma_latency: {e} (needs root)"),
    }
}

criterion_group!(benches, hops);
criterion_main!(benches);

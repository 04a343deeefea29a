//! One hop with wake-up for a 541-beam scan: publish → subscriber woken → sample read, between
//! two threads of this process with separate iceoryx2 nodes (the same shared-memory path as
//! between processes), next to a Unix-domain datagram socket carrying the scan as postcard.
//! Each iteration is a round trip (scan out, 8-byte acknowledgement back), so the per-hop cost
//! is about half; compare the two lines of one run.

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

fn iceoryx2_round_trip(c: &mut Criterion) {
    let prefix = format!("hop{}_", std::process::id());
    let (ready_tx, ready_rx) = mpsc::channel();
    let echo_prefix = prefix.clone();
    let echo = std::thread::spawn(move || {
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
    c.bench_function("hop round trip: iceoryx2 loan/write/send + doorbell (541 beams)", |b| {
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
    drop((out, acks, rt));
    swarm_runtime::cleanup_instance(&prefix).unwrap();
}

fn uds_round_trip(c: &mut Criterion) {
    let (a, b) = UnixDatagram::pair().unwrap();
    let echo = std::thread::spawn(move || {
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
    c.bench_function("hop round trip: Unix datagram socket + postcard (541 beams)", |bench| {
        bench.iter(|| {
            let bytes = postcard::to_slice(&template, &mut buf).unwrap();
            a.send(bytes).unwrap();
            a.recv(&mut ack).unwrap();
        })
    });
    let stop = postcard::to_slice(&LaserScan::default(), &mut buf).unwrap();
    a.send(stop).unwrap();
    echo.join().unwrap();
}

criterion_group!(benches, iceoryx2_round_trip, uds_round_trip);
criterion_main!(benches);

//! Per-scan compute of localisation and motion compensation beside segmentation + lines +
//! candidates of the same scan (issue 33: localisation per scan ≤ 3 × the latter). Scans and
//! odometry are the built-in LivingLab ego's, consecutive, with the default odometry error.

use std::time::{Duration, Instant};

use criterion::{criterion_group, Criterion};
use swarm::chain::{Chain, ChainConfig};
use swarm_localise::{LocaliseConfig, Localiser};
use swarm_schemas::{FleetStamp, LaserScan, Odometry};
use swarm_sim::{ScanTruth, Scenario, Simulator};

/// `n` consecutive ego scans, each with the odometry a 50 Hz source delivered up to it.
fn sequence(n: u64) -> Vec<(Vec<Odometry>, LaserScan)> {
    let scenario = Scenario::livinglab();
    let ego = scenario.ego;
    let mut sim = Simulator::new(scenario);
    let mut odometer = sim.odometer(ego).unwrap();
    let mut truth = ScanTruth::default();
    let mut out = Vec::new();
    let mut pending = vec![sim.odometry(ego, &mut odometer, 0.0)];
    for seq in 0..n {
        let t = sim.scan_time(ego, seq);
        while odometer.time_s() + 0.02 <= t + 0.03 {
            let at = odometer.time_s() + 0.02;
            pending.push(sim.odometry(ego, &mut odometer, at));
        }
        let mut scan = LaserScan::default();
        sim.scan(ego, seq, &mut scan, &mut truth);
        out.push((std::mem::take(&mut pending), scan));
    }
    out
}

fn localiser(map: &[[f64; 4]]) -> Localiser {
    let sc = Scenario::livinglab();
    let sim = Simulator::new(sc.clone());
    let mut l = Localiser::new(sc.ego, map, LocaliseConfig::default());
    l.set_initial_pose(sim.pose_of(sc.ego, 0.0).unwrap(), FleetStamp::new(sc.clock.epoch_ns, 0), 0.05, 0.02);
    l
}

fn localise(c: &mut Criterion) {
    let map = Scenario::livinglab().static_segments();
    let scans = sequence(1500);
    let mut l = localiser(&map);
    let mut k = 0;
    c.bench_function("localisation per scan (541 beams)", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                if k == scans.len() {
                    (k, l) = (0, localiser(&map));
                }
                let (odometry, scan) = &scans[k];
                for o in odometry {
                    let _ = l.add_odometry(o, i64::MAX);
                }
                let t = Instant::now();
                std::hint::black_box(l.localise(scan));
                total += t.elapsed();
                k += 1;
            }
            total
        })
    });
    // Deskew: the transform of a scan taken while turning and driving, with and without its twist.
    let moving: Vec<&LaserScan> = scans
        .iter()
        .map(|(_, s)| s)
        .filter(|s| s.header.vehicle_twist.vx.abs() + s.header.vehicle_twist.omega.abs() > 0.3)
        .take(16)
        .collect();
    let mut chain = Chain::new(&ChainConfig::default());
    let mut j = 0;
    for (name, deskew) in [("transform with deskew (541 beams)", true), ("transform without deskew (541 beams)", false)] {
        c.bench_function(name, |b| {
            b.iter(|| {
                j = (j + 1) % moving.len();
                let mut scan = *moving[j];
                if !deskew {
                    scan.header.vehicle_twist = Default::default();
                }
                chain.reset();
                chain.transform(&scan, 0, &scan.header.vehicle_pose).unwrap()
            })
        });
    }
}

/// Localisation ÷ segmentation + lines + candidates of the same scan, in alternating rounds so
/// that a noisy machine slows both alike.
fn interleaved_ratio() {
    let map = Scenario::livinglab().static_segments();
    let scans = sequence(500);
    let mut chain = Chain::new(&ChainConfig::default());
    let (mut loc, mut earlier, mut ratio) = (Vec::new(), Vec::new(), Vec::new());
    for _round in 0..6 {
        let mut l = localiser(&map);
        for (odometry, scan) in &scans {
            for o in odometry {
                let _ = l.add_odometry(o, i64::MAX);
            }
            let t = Instant::now();
            std::hint::black_box(l.localise(scan));
            let t_loc = t.elapsed().as_secs_f64();
            chain.reset();
            let i = chain.transform(scan, 0, &scan.header.vehicle_pose).unwrap();
            let t = Instant::now();
            chain.segment(i);
            chain.classify(i);
            let t_earlier = t.elapsed().as_secs_f64();
            loc.push(t_loc);
            earlier.push(t_earlier);
            ratio.push(t_loc / t_earlier);
        }
    }
    let q = |v: &mut Vec<f64>, q: f64| {
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * q).round() as usize]
    };
    println!(
        "interleaved, {} scans: localisation {:.1} µs, segmentation + lines + candidates {:.1} µs (medians); ratio median {:.2} (p10 {:.2}, p90 {:.2})",
        ratio.len(),
        q(&mut loc, 0.5) * 1e6,
        q(&mut earlier, 0.5) * 1e6,
        q(&mut ratio, 0.5),
        q(&mut ratio, 0.1),
        q(&mut ratio, 0.9)
    );
}

criterion_group!(benches, localise);

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
    interleaved_ratio();
}

//! Per-scan compute of the perception stages on one core (issue targets: segmentation + lines +
//! candidates ≤ 50 µs median for a 541-beam scan; grid fusion + verification of 3 scans ≤ 1 ms).
//! Scans come from the built-in LivingLab scenario: ego + 2 peers at the same instant.

use std::time::{Duration, Instant};

use criterion::{criterion_group, Criterion};
use swarm::chain::{Chain, ChainConfig};
use swarm_schemas::{DetectionSet, LaserScan};
use swarm_sim::{ScanTruth, Scenario, Simulator};

/// The ego's scan at `step` and, at the same instant, the scans of up to `peers` other vehicles
/// (the scenario's peers first, then its other vehicles).
fn scans_with(step: u64, peers: usize) -> Vec<LaserScan> {
    let scenario = Scenario::livinglab();
    let ego = scenario.ego;
    let mut others: Vec<u32> = scenario.peers.clone();
    others.extend(scenario.vehicles.iter().map(|v| v.id).filter(|id| *id != ego && !scenario.peers.contains(id)));
    others.truncate(peers);
    let peers = others;
    let mut sim = Simulator::new(scenario);
    let mut truth = ScanTruth::default();
    let mut out = vec![LaserScan::default()];
    sim.scan(ego, step, &mut out[0], &mut truth);
    let t = truth.time_s;
    for p in peers {
        let mut s = LaserScan::default();
        sim.scan(p, sim.nearest_scan(p, t), &mut s, &mut truth);
        out.push(s);
    }
    out
}

fn scans(step: u64) -> Vec<LaserScan> {
    scans_with(step, 2)
}

fn perception(c: &mut Criterion) {
    let steps: Vec<Vec<LaserScan>> = (0..16).map(|k| scans(k * 97)).collect();
    let mut chain = Chain::new(&ChainConfig::default());
    // With the static map (prior and alignment) and the track prior, as `swarm run` and
    // `swarm eval` verify.
    chain.set_map(&Scenario::livinglab().static_segments());

    // Setup (simulation, earlier stages) stays outside the timed region.
    let mut k = 0;
    c.bench_function("segment+lines+candidates (541 beams)", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                k = (k + 1) % steps.len();
                let ego = &steps[k][0];
                chain.reset();
                let i = chain.transform(ego, 0, &ego.header.vehicle_pose).unwrap();
                let t = Instant::now();
                chain.segment(i);
                chain.classify(i);
                total += t.elapsed();
            }
            total
        })
    });

    let mut plain = Chain::new(&ChainConfig::default());
    for (name, chain) in [("transform with alignment to the map (541 beams)", &mut chain), ("transform (541 beams)", &mut plain)]
    {
        c.bench_function(name, |b| {
            b.iter(|| {
                k = (k + 1) % steps.len();
                let ego = &steps[k][0];
                chain.reset();
                chain.transform(ego, 0, &ego.header.vehicle_pose).unwrap()
            })
        });
    }

    c.bench_function("grid fusion + verification (3 scans)", |b| {
        b.iter_custom(|iters| time_fusion(&mut chain, &steps, 3, &mut k, iters))
    });
}

/// `iters` fusions + verifications of the first `count` scans of successive steps, only those
/// timed (the earlier stages run outside).
fn time_fusion(chain: &mut Chain, steps: &[Vec<LaserScan>], count: usize, k: &mut usize, iters: u64) -> Duration {
    let mut out = DetectionSet::default();
    let mut total = Duration::ZERO;
    for _ in 0..iters {
        *k = (*k + 1) % steps.len();
        let pose = steps[*k][0].header.vehicle_pose;
        chain.reset();
        for scan in &steps[*k][..count] {
            chain.add_scan(scan, 0, &pose).unwrap();
        }
        let pose = chain.frame_pose().unwrap_or(pose);
        let t = Instant::now();
        chain.detect(&pose, count, &mut out);
        chain.verifier.remember(&pose, &out);
        total += t.elapsed();
    }
    total
}

/// Cost of fusion + verification against the number of fused scans (issue 10: linear in it).
fn fusion_by_scans(c: &mut Criterion) {
    let steps: Vec<Vec<LaserScan>> = (0..16).map(|k| scans_with(k * 97, 4)).collect();
    assert!(steps.iter().all(|s| s.len() == 5), "the scenario has 5 vehicles");
    let mut chain = Chain::new(&ChainConfig::default());
    chain.set_map(&Scenario::livinglab().static_segments());
    let mut k = 0;
    for count in [1usize, 3, 5] {
        c.bench_function(&format!("fusion + verification by scans: {count}"), |b| {
            b.iter_custom(|iters| time_fusion(&mut chain, &steps, count, &mut k, iters))
        });
    }
}

/// The issue-10 target as one figure: fusion + verification of 3 scans ÷ segmentation + lines +
/// candidates of the same 3 scans, measured in alternating rounds so that a noisy machine slows
/// both alike (the criterion figures above are taken minutes apart).
fn interleaved_ratio() {
    let steps: Vec<Vec<LaserScan>> = (0..16).map(|k| scans(k * 97)).collect();
    let mut chain = Chain::new(&ChainConfig::default());
    chain.set_map(&Scenario::livinglab().static_segments());
    let mut out = DetectionSet::default();
    let (mut earlier, mut fusion, mut ratio) = (Vec::new(), Vec::new(), Vec::new());
    for round in 0..300 {
        let (mut t_earlier, mut t_fusion) = (Duration::ZERO, Duration::ZERO);
        for step in &steps {
            let pose = step[0].header.vehicle_pose;
            chain.reset();
            for (s, scan) in step.iter().enumerate() {
                let i = chain.transform(scan, 0, &pose).unwrap();
                let t = Instant::now();
                chain.segment(i);
                chain.classify(i);
                t_earlier += t.elapsed();
                debug_assert_eq!(i, s);
            }
            let pose = chain.frame_pose().unwrap_or(pose);
            let t = Instant::now();
            chain.detect(&pose, step.len(), &mut out);
            chain.verifier.remember(&pose, &out);
            t_fusion += t.elapsed();
        }
        if round >= 20 {
            earlier.push(t_earlier.as_secs_f64() / steps.len() as f64);
            fusion.push(t_fusion.as_secs_f64() / steps.len() as f64);
            ratio.push(t_fusion.as_secs_f64() / t_earlier.as_secs_f64());
        }
    }
    let median = |v: &mut Vec<f64>, q: f64| {
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * q).round() as usize]
    };
    println!(
        "interleaved, 3 scans per frame, {} rounds: segmentation + lines + candidates {:.1} µs, fusion + verification {:.1} µs (medians); ratio median {:.2} (p10 {:.2}, p90 {:.2})",
        ratio.len(),
        median(&mut earlier, 0.5) * 1e6,
        median(&mut fusion, 0.5) * 1e6,
        median(&mut ratio, 0.5),
        median(&mut ratio, 0.1),
        median(&mut ratio, 0.9)
    );
}

criterion_group!(benches, perception, fusion_by_scans);

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
    // With a name filter (`cargo bench --bench perception -- NAME`), only when it asks for it.
    let args: Vec<String> = std::env::args().skip(1).collect();
    let takes_value = |flag: &str| {
        flag.starts_with("--")
            && !matches!(flag, "--bench" | "--test" | "--list" | "--exact" | "--quiet" | "--verbose" | "--noplot")
    };
    let filter =
        args.iter().enumerate().find(|(i, a)| !a.starts_with('-') && !(*i > 0 && takes_value(&args[i - 1]))).map(|(_, a)| a);
    if filter.is_none_or(|f| "interleaved ratio".contains(f.as_str())) {
        interleaved_ratio();
    }
}

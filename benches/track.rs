//! Per-frame compute of the tracker and the collision warning with 20 vehicles in view (issue
//! 34: ≤ 50 µs per frame, no allocation). Twenty vehicles drive a 10 × 10 m square of the hall
//! at 1 m/s in a grid of lanes, detected every frame with 1 cm of noise; four of them are fleet
//! members whose own pose reports come with every frame; the tracker has settled on them before
//! measuring.

use criterion::{criterion_group, criterion_main, Criterion};
use rand::{Rng, SeedableRng};
use swarm_schemas::{CollisionWarning, Detection, DetectionSet, FleetStamp, Header, Pose2, TrackSet};
use swarm_track::warning::{warn, EgoMotion, WarningConfig};
use swarm_track::{TrackConfig, Tracker};

const VEHICLES: usize = 20;
const MEMBERS: usize = 4;

fn frame(k: i64, rng: &mut impl Rng) -> (DetectionSet, [Header; MEMBERS]) {
    let mut set = DetectionSet::default();
    let mut reports = [Header::default(); MEMBERS];
    set.header.stamp = FleetStamp::new(1_000_000_000 + k * 40_000_000, 0);
    let t = k as f64 * 0.04;
    for v in 0..VEHICLES {
        // Lanes 1 m apart, half driving along x and half along y, wrapping around the square.
        let lane = (v / 2) as f64;
        let along = (t + v as f64 * 0.37).rem_euclid(10.0);
        let (x, y, theta) = if v % 2 == 0 { (along, lane, 0.0) } else { (lane + 0.5, along, std::f64::consts::FRAC_PI_2) };
        let noise = |rng: &mut dyn rand::RngCore| (rng.random::<f64>() - 0.5) * 0.02;
        if let Some(r) = reports.get_mut(v) {
            // A member's own report, 20 ms before the ego scan: its localised pose.
            let stamp = FleetStamp::new(set.header.stamp.ns - 20_000_000, 0);
            let pose_covariance = [1e-6, 0.0, 0.0, 0.0, 1e-6, 0.0, 0.0, 0.0, 1e-5];
            *r = Header {
                vehicle_id: 100 + v as u32,
                stamp,
                vehicle_pose: Pose2::new(x - 0.02, y, theta),
                pose_covariance,
                ..Default::default()
            };
        }
        let _ = set.detections.push(Detection {
            map_pose: Pose2::new(x + noise(rng), y + noise(rng), theta),
            position_sigma: 0.01,
            heading_sigma: 0.02,
            ..Default::default()
        });
    }
    (set, reports)
}

fn track(c: &mut Criterion) {
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let frames: Vec<(DetectionSet, [Header; MEMBERS])> = (0..2000).map(|k| frame(k, &mut rng)).collect();
    let mut tracker = Tracker::new(TrackConfig::default());
    let mut tracks = Box::<TrackSet>::default();
    let step = |tracker: &mut Tracker, tracks: &mut TrackSet, (set, reports): &(DetectionSet, [Header; MEMBERS])| {
        tracker.update(set, |_| 1.0, tracks);
        tracker.observe_peers(reports.iter(), tracks);
    };
    for f in &frames[..50] {
        step(&mut tracker, &mut tracks, f);
    }
    assert!(tracks.tracks.len() >= VEHICLES - 2, "settled on the vehicles: {}", tracks.tracks.len());
    let config = WarningConfig::default();
    let ego = EgoMotion { pose: Pose2::new(-2.0, 5.0, 0.0), velocity: (1.0, 0.0) };
    let mut warning = CollisionWarning::default();
    let mut k = 50;
    assert_eq!(tracks.tracks.iter().filter(|t| t.vehicle != swarm_schemas::UNKNOWN_VEHICLE).count(), MEMBERS, "members labelled");
    c.bench_function("tracker + warning per frame (20 vehicles, 4 reporting)", |b| {
        b.iter(|| {
            // The sequence wraps: a jump back in time is refused as stale, so restart the tracker.
            if k == frames.len() {
                k = 50;
                tracker = Tracker::new(TrackConfig::default());
                for f in &frames[..50] {
                    step(&mut tracker, &mut tracks, f);
                }
            }
            step(&mut tracker, &mut tracks, &frames[k]);
            warn(&config, &ego, tracks.tracks.as_slice(), &mut warning);
            k += 1;
            std::hint::black_box(&warning);
        })
    });
    let mut k = 50;
    c.bench_function("warning alone per frame (20 tracks)", |b| {
        b.iter(|| {
            k = if k + 1 == frames.len() { 50 } else { k + 1 };
            warn(&config, &ego, tracks.tracks.as_slice(), &mut warning);
            std::hint::black_box(&warning);
        })
    });
}

criterion_group!(benches, track);
criterion_main!(benches);

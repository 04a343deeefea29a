//! Bad input never panics the chain: invalid beams are skipped and counted, bad geometry is an
//! error value.

use rand::{Rng, SeedableRng};
use swarm::chain::{Chain, ChainConfig};
use swarm_schemas::{DetectionSet, LaserScan, Pose2, MAX_BEAMS};

fn garbage_value<R: Rng>(rng: &mut R) -> f32 {
    match rng.random_range(0..8) {
        0 => f32::NAN,
        1 => f32::INFINITY,
        2 => f32::NEG_INFINITY,
        3 => -rng.random::<f32>() * 10.0,
        4 => 0.0,
        5 => 1e30,
        6 => rng.random::<f32>() * 0.02,
        _ => rng.random::<f32>() * 12.0,
    }
}

#[test]
fn random_garbage_scans_never_panic_and_are_counted() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(99);
    let mut chain = Chain::new(&ChainConfig::default());
    let mut out = DetectionSet::default();
    for round in 0..300 {
        let beams = match round % 4 {
            0 => 0,
            1 => 1,
            2 => MAX_BEAMS,
            _ => rng.random_range(2..MAX_BEAMS),
        };
        let mut scan = LaserScan {
            angle_min: rng.random_range(-4.0..0.0),
            // Up to one turn over all beams, as any scanner (transform refuses more).
            angle_increment: rng.random_range(0.0005..std::f32::consts::TAU / MAX_BEAMS as f32),
            range_min: 0.05,
            range_max: 30.0,
            ..Default::default()
        };
        scan.header.vehicle_pose =
            Pose2::new(rng.random_range(-50.0..50.0), rng.random_range(-50.0..50.0), rng.random_range(-7.0..7.0));
        for _ in 0..beams {
            scan.ranges.push(garbage_value(&mut rng)).unwrap();
        }
        chain.reset();
        let i = chain.add_scan(&scan, 0, &Pose2::default()).expect("geometry is valid");
        let slot = &chain.slots()[i];
        assert_eq!(slot.points.points.len() + slot.points.invalid.total() as usize, beams);
        chain.detect(&Pose2::default(), 1, &mut out);
    }
}

#[test]
fn unusable_geometry_is_an_error_not_a_panic() {
    let mut chain = Chain::new(&ChainConfig::default());
    for (min, inc, rmin, rmax) in [
        (f32::NAN, 0.01, 0.0, 30.0),
        (0.0, 0.0, 0.0, 30.0),
        (0.0, f32::INFINITY, 0.0, 30.0),
        (0.0, 0.01, 5.0, 1.0),
        (0.0, 0.01, -1.0, 30.0),
    ] {
        let mut scan = LaserScan { angle_min: min, angle_increment: inc, range_min: rmin, range_max: rmax, ..Default::default() };
        scan.ranges.push(1.0).unwrap();
        chain.reset();
        assert!(chain.add_scan(&scan, 0, &Pose2::default()).is_err());
    }
    let mut scan = LaserScan { angle_increment: 0.01, range_max: 30.0, ..Default::default() };
    scan.header.vehicle_pose.theta = f64::NAN;
    chain.reset();
    assert!(chain.add_scan(&scan, 0, &Pose2::default()).is_err());
}

use super::*;
use swarm_sim::{PoseEvent, Scenario, Simulator};

/// Localises vehicle `id` of `scenario` over `scans` of its scans; per scan the position and
/// heading error and the state.
fn run(scenario: Scenario, id: u32, scans: u64, initial: bool) -> Vec<(f64, f64, LocalisationState)> {
    let map = scenario.static_segments();
    run_in(scenario, &map, id, scans, initial).into_iter().map(|((dx, dy), h, s)| (dx.hypot(dy), h, s)).collect()
}

/// [`run`] in the map `map` (segments, map frame = the scenario's world frame), with the
/// position error as a vector (estimate − truth).
type Errors = Vec<((f64, f64), f64, LocalisationState)>;
fn run_in(scenario: Scenario, map: &[[f64; 4]], id: u32, scans: u64, initial: bool) -> Errors {
    let epoch = scenario.clock.epoch_ns;
    let mut sim = Simulator::new(scenario);
    let mut odometer = sim.odometer(id).unwrap();
    let mut loc = Localiser::new(id, map, LocaliseConfig::default());
    if initial {
        let stamp = FleetStamp::new(epoch, 0);
        loc.set_initial_pose(sim.pose_of(id, 0.0).unwrap(), stamp, 0.05, 0.02);
    }
    let first = sim.odometry(id, &mut odometer, 0.0);
    loc.add_odometry(&first, i64::MAX).unwrap();
    let (mut scan, mut truth) = (LaserScan::default(), swarm_sim::ScanTruth::default());
    let mut out = Vec::new();
    for seq in 0..scans {
        let t = sim.scan_time(id, seq);
        // Odometry up to one odometry period past the scan's first beam, as a 50 Hz source has
        // delivered by the time the sweep is done.
        for k in 1..=2 {
            let at = t + k as f64 * 0.02;
            if at > odometer.time_s() {
                let o = sim.odometry(id, &mut odometer, at);
                loc.add_odometry(&o, i64::MAX).unwrap();
            }
        }
        sim.scan(id, seq, &mut scan, &mut truth);
        let est = loc.localise(&scan);
        let real = truth.vehicle(id).unwrap().pose;
        let heading = swarm_schemas::wrap_angle(est.pose.theta - real.theta).abs();
        if std::env::var_os("LOCALISE_TRACE").is_some() {
            eprintln!(
                "{seq} t {t:.2} err {:.3} share {:.2} state {} matched {}",
                (est.pose.x - real.x).hypot(est.pose.y - real.y),
                est.match_share,
                est.state,
                est.matched
            );
        }
        out.push(((est.pose.x - real.x, est.pose.y - real.y), heading, LocalisationState::from_u8(est.state).unwrap()));
    }
    out
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn a_livinglab_vehicle_is_tracked_to_a_centimetre_on_its_odometry() {
    let r = run(Scenario::livinglab(), 0, 400, true);
    assert!(r[10..].iter().all(|x| x.2 == LocalisationState::Tracking), "{:?}", r.iter().map(|x| x.2).collect::<Vec<_>>());
    let (pos, head) = (median(r.iter().map(|x| x.0).collect()), median(r.iter().map(|x| x.1).collect()));
    let worst = r.iter().map(|x| x.0).fold(0.0, f64::max);
    eprintln!("position median {pos:.4} m, worst {worst:.4} m, heading median {:.3}°", head.to_degrees());
    assert!(pos < 0.015 && worst < 0.05 && head < 0.3f64.to_radians(), "{pos} {worst} {head}");
}

#[test]
fn without_an_initial_pose_the_global_search_finds_the_vehicle() {
    let r = run(Scenario::livinglab(), 2, 100, false);
    let tracking = r.iter().position(|x| x.2 == LocalisationState::Tracking).expect("found and confirmed");
    eprintln!("tracking from scan {tracking}, then error {:.4} m", r[tracking].0);
    assert!(tracking < 25, "{tracking}");
    assert!(r[tracking..].iter().all(|x| x.0 < 0.05 && x.2 == LocalisationState::Tracking));
}

#[test]
fn a_kidnapped_vehicle_is_lost_at_once_and_found_again() {
    let mut sc = Scenario::livinglab();
    sc.events.push(PoseEvent::Kidnap { vehicle: 0, at_s: 4.0, distance_m: 5.0 });
    let rate = sc.sensor.scan_rate_hz;
    let r = run(sc, 0, 250, true);
    let kidnapped = (4.0 * rate) as usize;
    assert!(r[..kidnapped].iter().skip(10).all(|x| x.2 == LocalisationState::Tracking && x.0 < 0.05));
    let lost = r[kidnapped..].iter().position(|x| x.2 == LocalisationState::Lost).expect("lost");
    let back = r[kidnapped + lost..].iter().position(|x| x.2 == LocalisationState::Tracking).expect("found again");
    eprintln!("lost after {lost} scans, tracking again {back} scans later");
    assert!((lost as f64) < rate, "lost within 1 s: {lost} scans");
    assert!((back as f64) < 3.0 * rate, "relocalised within 3 s: {back} scans");
    // Not a single pose between the kidnapping and the loss is claimed as tracking and wrong by
    // more than the match gate: the bad matches are flagged as dead reckoning.
    assert!(r[kidnapped + lost + back..].iter().all(|x| x.0 < 0.05));
}

#[test]
fn a_scan_it_cannot_use_is_refused_and_counted() {
    let sc = Scenario::livinglab();
    let map = sc.static_segments();
    let mut loc = Localiser::new(0, &map, LocaliseConfig::default());
    let mut scan = LaserScan::default();
    scan.header.sensor_mount.x = f64::NAN;
    let out = loc.localise(&scan);
    assert_eq!(loc.counters().refused, 1);
    assert!(swarm_schemas::position_sigma(&out.covariance) > 1e5);
    // Another vehicle's scan and a map that is empty.
    scan.header.sensor_mount.x = 0.0;
    scan.header.vehicle_id = 3;
    loc.localise(&scan);
    let mut empty = Localiser::new(0, &[], LocaliseConfig::default());
    scan.header.vehicle_id = 0;
    empty.localise(&scan);
    assert_eq!((loc.counters().refused, empty.counters().refused), (2, 1));
    assert!(LocaliseConfig { min_match_share: 1.5, ..Default::default() }.validate().unwrap_err().contains("min_match_share"));
}

/// A `map_server` map, as `swarm map build` makes from a drive through the hall, serves as the
/// localisation's map: its occupied cells as short walls.
#[test]
fn a_vehicle_is_tracked_in_an_occupancy_map_built_from_scans() {
    let scenario = Scenario::livinglab();
    let mut sim = Simulator::new(scenario.clone());
    let mut builder = swarm_map::MapBuilder::new(0.05);
    let (mut scan, mut truth) = (LaserScan::default(), swarm_sim::ScanTruth::default());
    // Vehicle 1 drives the hall for 60 s (every 4th scan), with its true poses.
    for seq in (0..1500).step_by(4) {
        sim.scan(1, seq, &mut scan, &mut truth);
        builder.add(truth.vehicle(1).unwrap().pose, &scan);
    }
    let walls = builder.build().unwrap().wall_segments();
    // Two vehicles in the same map, each within the 1.5 cm of the truth, and of each
    // other (a map's cells mis-placing walls by half a cell would show here: 2.5–7 cm before
    // the walls were put on their bands' centre lines).
    let errors = |id: u32| {
        let r = run_in(scenario.clone(), &walls, id, 300, true);
        assert!(r[10..].iter().all(|x| x.2 == LocalisationState::Tracking), "vehicle {id}");
        r
    };
    let (a, b) = (errors(0), errors(2));
    let (pos, head) = (median(a.iter().map(|x| x.0 .0.hypot(x.0 .1)).collect()), median(a.iter().map(|x| x.1).collect()));
    let relative: Vec<f64> = a.iter().zip(&b).skip(10).map(|(p, q)| (p.0 .0 - q.0 .0).hypot(p.0 .1 - q.0 .1)).collect();
    let (relative_median, relative_worst) = (median(relative.clone()), relative.iter().copied().fold(0.0, f64::max));
    eprintln!(
        "occupancy map of {} walls: vehicle 0 off by median {pos:.4} m, heading {:.3}°; vehicles 0 and 2 relative median {relative_median:.4} m, worst {relative_worst:.4} m",
        walls.len(),
        head.to_degrees()
    );
    assert!(pos < 0.015 && head < 0.3f64.to_radians(), "{pos} {head}");
    assert!(relative_median < 0.01 && relative_worst < 0.03, "{relative_median} {relative_worst}");
}

/// A map that does not fit the hall (another hall's: narrow-aisles' for a LivingLab vehicle):
/// the vehicle is lost at once and stays lost — the global search finds no pose that fits as
/// it must — instead of tracking a wrong pose.
#[test]
fn in_a_map_of_another_hall_the_vehicle_is_lost_not_wrong() {
    let wrong = Scenario::builtin("narrow-aisles").unwrap().static_segments();
    let r = run_in(Scenario::livinglab(), &wrong, 0, 150, true);
    let states: Vec<LocalisationState> = r.iter().map(|x| x.2).collect();
    assert!(states[10..].iter().all(|&s| s == LocalisationState::Lost), "{states:?}");
    assert!(!states.contains(&LocalisationState::Tracking), "{states:?}");
}

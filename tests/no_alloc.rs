//! No heap allocation per scan in steady state: a counting allocator watches the whole chain
//! (transform, segment, classify for ego + 2 peers, then fusion and verification).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use swarm::chain::{Chain, ChainConfig};
use swarm_schemas::{DetectionSet, LaserScan};
use swarm_sim::{ScanTruth, Scenario, Simulator};

struct Counting;
static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if COUNTING.load(Ordering::Relaxed) {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// The counter is global: the tests of this file take turns.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn steady_state_chain_does_not_allocate() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let scenario = Scenario::livinglab();
    let (ego, peers) = (scenario.ego, scenario.peers.clone());
    let map = scenario.static_segments();
    let mut sim = Simulator::new(scenario);
    // Scans are simulated up front: the simulator is not part of the vehicle's hot path.
    let mut steps: Vec<Vec<Box<LaserScan>>> = Vec::new();
    let mut truth = ScanTruth::default();
    for k in 0..120u64 {
        let mut step = Vec::new();
        let mut s = Box::<LaserScan>::default();
        sim.scan(ego, k, &mut s, &mut truth);
        let t = truth.time_s;
        step.push(s);
        for &p in &peers {
            let mut s = Box::<LaserScan>::default();
            sim.scan(p, sim.nearest_scan(p, t), &mut s, &mut truth);
            step.push(s);
        }
        steps.push(step);
    }
    let mut chain = Chain::new(&ChainConfig::default());
    chain.set_map(&map); // the static map prior and the alignment to it, as `swarm run` and `swarm eval` use them
    let mut out = Box::<DetectionSet>::default();
    let mut detections = 0;
    // The detect stage's tracker and collision warning, on each detection set.
    let mut tracker = swarm_track::Tracker::new(Default::default());
    let (mut tracks, mut warning) = (Box::<swarm_schemas::TrackSet>::default(), swarm_schemas::CollisionWarning::default());
    let mut reported = 0;
    // The ego's velocity filter, the object lists' generation (the link stage) and the fusion of
    // a peer's list (here the tracks themselves, sent back) into the tracks.
    let mut ego_filter = swarm_track::ego::EgoFilter::new(Default::default());
    let mut generation = swarm_track::share::Generation::new(Default::default());
    let mut selected = Box::<swarm_schemas::FixedVec<swarm_schemas::Track, { swarm_schemas::MAX_TRACKS }>>::default();
    let mut shared = Box::<swarm_schemas::TrackSet>::default();
    let mut lists = 0;
    for (k, step) in steps.iter().enumerate() {
        if k == 20 {
            ALLOCATIONS.store(0, Ordering::SeqCst);
            COUNTING.store(true, Ordering::SeqCst); // warm-up done
        }
        let ego_pose = step[0].header.vehicle_pose;
        chain.reset();
        for scan in step {
            chain.add_scan(scan, ego, &ego_pose).unwrap();
        }
        let ego_pose = chain.frame_pose().expect("the ego scan was added"); // aligned to the map
        chain.detect(&ego_pose, step.len(), &mut out);
        chain.verifier.remember(&ego_pose, &out); // the track prior, as the detect stage does
        detections += out.detections.len();
        let ego_points = &chain.slots()[0].points;
        tracker.update(&out, |at| swarm_track::visibility(ego_points, at, 0.35, 6.0), &mut tracks);
        tracker.observe_peers(step[1..].iter().map(|s| &s.header), &mut tracks); // the peers' own poses
        tracker.label(&mut out);
        let ego = ego_filter.update(ego_pose, &step[0].header);
        swarm_track::warning::warn(&Default::default(), &ego, tracks.tracks.as_slice(), &mut warning);
        reported += tracks.tracks.len();
        lists += generation.select(tracks.header.stamp.ns, tracks.tracks.as_slice(), &mut selected) as usize;
        *shared = *tracks;
        let far = swarm_schemas::Pose2::new(-100.0, -100.0, 0.0);
        tracker.fuse_shared(9, shared.header.stamp.ns, shared.tracks.as_slice(), &far, 0.7, &mut tracks);
    }
    COUNTING.store(false, Ordering::SeqCst);
    assert!(detections > 0 && reported > 0, "the chain did real work");
    assert!(lists > 0 && tracker.counters().shared_fused > 0, "lists generated and fused");
    assert!(tracker.counters().peer_reports > 0, "the peers' reports taken");
    assert_eq!(ALLOCATIONS.load(Ordering::SeqCst), 0, "heap allocations in 100 steady-state steps");
}

/// The runtime's per-message path — loan, write in place, send, ring; doorbell wait; receive —
/// allocates nothing once the topic is connected. (With iceoryx2's own `ipc::Service` each loan
/// would allocate a 48-byte `Rc`; the runtime's service variant pools it.)
#[test]
fn steady_state_publish_and_receive_allocate_nothing() {
    let _one_at_a_time = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let prefix = format!("tnoalloc{}_", std::process::id());
    let rt = swarm_runtime::Runtime::new(&prefix, "noalloc").unwrap();
    let out = rt.publisher::<swarm_schemas::PointScan>("t/points").unwrap();
    let sub = rt.subscriber::<swarm_schemas::PointScan>("t/points").unwrap();
    let step = |k: u64| {
        out.publish(|p| {
            p.header.sequence = k;
            true
        })
        .unwrap();
        let seen = sub.doorbell().rings().wrapping_sub(1);
        swarm_runtime::doorbell::wait_any(&[(sub.doorbell(), seen)], Some(std::time::Instant::now())).unwrap();
        let got = sub.receive().unwrap().expect("a sample");
        assert_eq!(got.header.sequence, k);
    };
    for k in 0..20 {
        step(k); // connections, first loans
    }
    ALLOCATIONS.store(0, Ordering::SeqCst);
    COUNTING.store(true, Ordering::SeqCst);
    for k in 20..220 {
        step(k);
    }
    COUNTING.store(false, Ordering::SeqCst);
    let n = ALLOCATIONS.load(Ordering::SeqCst);
    drop((out, sub, rt));
    swarm_runtime::cleanup_instance(&prefix).unwrap();
    assert_eq!(n, 0, "{n} allocations in 200 publish/receive steps");
}

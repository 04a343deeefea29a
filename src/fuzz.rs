//! Fuzz targets: every decoder of outside data, and every stage's handling of a shared-memory
//! sample whose bytes are arbitrary. Each takes raw bytes and must neither panic nor loop; what
//! it decodes must hold the invariants stated here.
//!
//! They run in two ways:
//! - bounded, inside `cargo test` (`tests/fuzz.rs`): random and mutated inputs, a fixed number
//!   per target, seeded, so a failure reproduces;
//! - long, with libFuzzer on nightly: `cd fuzz && cargo +nightly fuzz run <target>` (the targets
//!   in `fuzz/fuzz_targets/` call these functions; see docs/hardening.md).

use std::sync::OnceLock;

use swarm_schemas::{CandidateSet, LaserScan, LineScan, PointScan, Pose2, MAX_BEAMS};

/// Names of the targets, for the test driver and the fuzz crate.
pub const TARGETS: [&str; 13] = [
    "s300_stream",
    "ntp_packet",
    "link_frame",
    "scan_json",
    "carmen_log",
    "vehicle_toml",
    "scenario_toml",
    "laser_scan_sample",
    "line_scan_sample",
    "candidate_set_sample",
    "calibration_readings",
    "mcap_recording",
    "cdr_message",
];

/// Runs target `name` on `data`; false for an unknown name.
pub fn run(name: &str, data: &[u8]) -> bool {
    match name {
        "s300_stream" => s300_stream(data),
        "ntp_packet" => ntp_packet(data),
        "link_frame" => link_frame(data),
        "scan_json" => scan_json(data),
        "carmen_log" => carmen_log(data),
        "vehicle_toml" => vehicle_toml(data),
        "scenario_toml" => scenario_toml(data),
        "laser_scan_sample" => laser_scan_sample(data),
        "line_scan_sample" => line_scan_sample(data),
        "candidate_set_sample" => candidate_set_sample(data),
        "calibration_readings" => calibration_readings(data),
        "mcap_recording" => mcap_recording(data),
        "cdr_message" => cdr_message(data),
        _ => return false,
    }
    true
}

/// A recording file (`swarm replay`, `export-foxglove` read them): every message it yields is
/// one the file holds whole; the CDR of each is decoded as its topic's type, which may fail but
/// not panic.
pub fn mcap_recording(data: &[u8]) {
    let Ok(recording) = swarm_record::Recording::parse(data) else { return };
    for m in &recording.messages {
        assert!(m.data.len() <= data.len(), "a message longer than its file");
        if let Some(kind) = swarm_schemas::topics::MessageKind::of_topic(&m.topic) {
            let _ = crate::tap::cdr_to_json(kind, &m.data);
        }
    }
}

/// CDR bytes decoded as every message type, never panicking; a decoded `LaserScan` re-encodes
/// to bytes that decode to the same value, bit for bit.
pub fn cdr_message(data: &[u8]) {
    use swarm_schemas::topics::MessageKind;
    for kind in MessageKind::ALL {
        let _ = crate::tap::cdr_to_json(kind, data);
    }
    if let Ok(scan) = swarm_record::decode::<LaserScan>(data) {
        let mut again = Vec::new();
        swarm_record::encode(&scan, &mut again).expect("a decoded scan encodes");
        let back: LaserScan = swarm_record::decode(&again).expect("its encoding decodes");
        // Bit for bit (NaN ≠ NaN, so compare the encodings, not the values).
        let mut twice = Vec::new();
        swarm_record::encode(&back, &mut twice).expect("encodes");
        assert_eq!(twice, again);
    }
}

/// A byte stream from the S300's serial line, in pieces of the sizes the bytes themselves give.
pub fn s300_stream(data: &[u8]) {
    let mut parser = swarm_s300::StreamParser::new();
    let mut telegram = swarm_s300::Telegram::default();
    let mut scan = LaserScan::default();
    let mut rest = data;
    while !rest.is_empty() {
        let piece = 1 + rest[0] as usize * 7;
        let (now, later) = rest.split_at(piece.min(rest.len()));
        let mut fed = 0;
        while fed < now.len() {
            fed += parser.push(&now[fed..]);
            while parser.next(&mut telegram).is_some() {
                telegram.to_laser_scan(&mut scan);
                assert!(scan.ranges.len() <= MAX_BEAMS);
            }
        }
        rest = later;
    }
}

/// An NTP datagram, as a request reaching our server or a reply reaching our client.
pub fn ntp_packet(data: &[u8]) {
    use swarm_clock::packet::{accept_reply, Packet};
    let Ok(p) = Packet::decode(data) else { return };
    let mut out = [0u8; swarm_clock::packet::HEADER_LEN];
    p.encode(&mut out);
    let again = Packet::decode(&out).expect("our own encoding decodes");
    assert_eq!(again.transmit_ts, p.transmit_ts);
    let t1 = 1_765_000_000_000_000_000;
    if let Ok(e) = accept_reply(&p, p.origin_ts, t1, t1 + 3_000_000) {
        assert!(e.t3 >= e.t2 && e.t4 >= e.t1 && e.delay_ns() >= 0);
    }
}

fn link_receiver() -> swarm_link::receiver::Receiver {
    let key = swarm_link::auth::FleetKey::from_bytes(&[7u8; 32]).expect("32 bytes");
    swarm_link::receiver::Receiver::new(
        swarm_link::auth::fleet_id("fuzz"),
        swarm_link::auth::Keyring::single(key),
        0,
        &[1, 2],
        &[(1, 0), (2, 0)],
        30.0,
        1e9,
    )
}

/// A frame off the vehicle-to-vehicle link: once as it came, once signed with the fleet key (so
/// the body decoder is reached with whatever the header and body say).
pub fn link_frame(data: &[u8]) {
    let now = 1_765_000_000_000_000_000;
    let own = Some(Pose2::default());
    let mut scan = LaserScan::default();
    let mut receiver = link_receiver();
    for key_vehicle in [None, Some(1)] {
        if let Some(a) = receiver.accept(key_vehicle, data, own, now) {
            let _ = swarm_link::wire::decode_scan(&a.header, data, &mut scan);
        }
    }
    let mut signed = data.to_vec();
    swarm_link::auth::FleetKey::from_bytes(&[7u8; 32]).expect("32 bytes").sign_into(&mut signed);
    if let Some(a) = receiver.accept(Some(1), &signed, own, now) {
        if swarm_link::wire::decode_scan(&a.header, &signed, &mut scan).is_ok() {
            assert!(scan.ranges.len() <= MAX_BEAMS);
        }
    }
}

/// A JSON scan file (LMS111 fixtures' format).
pub fn scan_json(data: &[u8]) {
    if let Ok(scan) = swarm_scan_file::parse_json(&String::from_utf8_lossy(data), 30.0) {
        through_the_chain(&scan);
    }
}

/// A CARMEN log.
pub fn carmen_log(data: &[u8]) {
    if let Ok(scans) = swarm_scan_file::parse_carmen(&String::from_utf8_lossy(data)) {
        for s in scans.iter().take(4) {
            through_the_chain(&s.scan);
        }
    }
}

/// A vehicle configuration (`swarm run --config`); what loads must also give stage configs.
pub fn vehicle_toml(data: &[u8]) {
    if let Ok(cfg) = crate::supervisor::config::VehicleConfig::from_toml(&String::from_utf8_lossy(data)) {
        let _ = crate::supervisor::children(&cfg, std::path::Path::new("swarm"));
    }
}

/// A scenario file (`swarm eval --scenario`).
pub fn scenario_toml(data: &[u8]) {
    let _ = swarm_sim::Scenario::from_toml(&String::from_utf8_lossy(data));
}

/// Calibration readings (`swarm calibrate`).
pub fn calibration_readings(data: &[u8]) {
    let _ = crate::calibrate::parse_readings(&String::from_utf8_lossy(data), None);
}

/// Overwrites the bytes of `value` with `data` (zero-filled past its end), as a sample from
/// another process may hold any bytes.
fn from_bytes<T: swarm_schemas::AnyBitPattern>(value: &mut T, data: &[u8]) {
    let size = std::mem::size_of::<T>();
    // SAFETY: T is AnyBitPattern (derived: every field takes any bytes); we write within its size.
    unsafe {
        let p = (value as *mut T).cast::<u8>();
        std::ptr::write_bytes(p, 0, size);
        std::ptr::copy_nonoverlapping(data.as_ptr(), p, data.len().min(size));
    }
}

/// Arbitrary bytes where a stage expects a `LaserScan` sample: transform, segment, classify,
/// detect.
pub fn laser_scan_sample(data: &[u8]) {
    let mut scan = Box::<LaserScan>::default();
    from_bytes(&mut *scan, data);
    through_the_chain(&scan);
}

thread_local! {
    // One chain and one verifier for every input, as a stage keeps them: building them (a
    // ~1 MB grid) per input would cost more than the run. Nothing carries over: the chain is
    // reset and no input's detections are remembered.
    static CHAIN: std::cell::RefCell<crate::chain::Chain> =
        std::cell::RefCell::new(crate::chain::Chain::new(&crate::chain::ChainConfig::default()));
    static VERIFIER: std::cell::RefCell<swarm_detect::Verifier> =
        std::cell::RefCell::new(swarm_detect::Verifier::new(swarm_detect::VerifyConfig::default()));
}

fn through_the_chain(scan: &LaserScan) {
    CHAIN.with_borrow_mut(|chain| {
        chain.reset();
        let pose = scan.header.vehicle_pose;
        if chain.add_scan(scan, scan.header.vehicle_id, &pose).is_ok() {
            let mut out = Box::<swarm_schemas::DetectionSet>::default();
            chain.detect(&pose, 1, &mut out);
            for d in out.detections.iter() {
                assert!(d.pose.x.is_finite() && d.pose.y.is_finite());
            }
        }
    });
}

/// A real scan's points, segmented: the valid half of a pair whose other half is fuzzed.
fn reference_points() -> &'static (PointScan, LineScan, CandidateSet) {
    static REF: OnceLock<(PointScan, LineScan, CandidateSet)> = OnceLock::new();
    REF.get_or_init(|| {
        let scenario = swarm_sim::Scenario::livinglab();
        let ego = scenario.ego;
        let mut sim = swarm_sim::Simulator::new(scenario);
        let mut scan = LaserScan::default();
        sim.scan(ego, 40, &mut scan, &mut swarm_sim::ScanTruth::default());
        let mut chain = crate::chain::Chain::new(&crate::chain::ChainConfig::default());
        let pose = scan.header.vehicle_pose;
        chain.add_scan(&scan, ego, &pose).expect("a simulated scan is valid");
        let slot = &chain.slots()[0];
        (slot.points, slot.lines, slot.candidates)
    })
}

/// Arbitrary bytes where classify expects the `LineScan` of a (valid) `PointScan`.
pub fn line_scan_sample(data: &[u8]) {
    let (points, _, _) = reference_points();
    let mut lines = Box::<LineScan>::default();
    from_bytes(&mut *lines, data);
    let mut classifier = swarm_classify::Classifier::new(swarm_classify::ClassifyConfig::default());
    let mut out = Box::<CandidateSet>::default();
    let stats = classifier.classify(points, &lines, &mut out);
    assert_eq!(stats.invalid_input, swarm_classify::check_indices(points, &lines).is_err());
}

/// Arbitrary bytes where detect expects the `CandidateSet` of a (valid) `PointScan`.
pub fn candidate_set_sample(data: &[u8]) {
    let (points, _, _) = reference_points();
    let mut candidates = Box::<CandidateSet>::default();
    from_bytes(&mut *candidates, data);
    let mut out = Box::<swarm_schemas::DetectionSet>::default();
    let inputs = [swarm_detect::ScanInput { points, candidates: &candidates }];
    VERIFIER.with_borrow_mut(|verifier| verifier.verify(&points.frame_pose, &inputs, &mut out));
}

/// A valid input per target, for the test driver to mutate (empty where random bytes do).
pub fn seed(name: &str) -> Vec<u8> {
    match name {
        "s300_stream" => {
            let mut words = [0u16; MAX_BEAMS];
            let scan = LaserScan { ranges: swarm_schemas::FixedVec::default(), ..Default::default() };
            let n = swarm_s300::words_of(&scan, &mut words).max(541);
            let mut out = vec![0u8; 4096];
            let len = swarm_s300::encode(1, 1, &words[..n], &mut out);
            out.truncate(len);
            out.repeat(2)
        }
        "ntp_packet" => {
            let mut out = [0u8; swarm_clock::packet::HEADER_LEN];
            swarm_clock::packet::Packet::request(1_765_000_000_000_000_000).encode(&mut out);
            out.to_vec()
        }
        "scan_json" => br#"{"ranges": [1.0, 2.0, 0.0, 2.5, 2.5, 2.5], "bearings": [-0.1, -0.05, 0.0, 0.05, 0.1, 0.15]}"#.to_vec(),
        "carmen_log" => b"FLASER 5 1.0 2.0 NaN 2.0 2.0 0.1 0.2 0.3 0.1 0.2 0.3 12.5\n".to_vec(),
        "vehicle_toml" => crate::supervisor::config::DEFAULT_VEHICLE_TOML.as_bytes().to_vec(),
        "scenario_toml" => swarm_sim::DEFAULT_SCENARIO_TOML.as_bytes().to_vec(),
        "line_scan_sample" => bytes_of(&reference_points().1),
        "candidate_set_sample" => bytes_of(&reference_points().2),
        "calibration_readings" => b"1.000 1.003\n1.000 0.998\n2.000 2.010\n".to_vec(),
        "mcap_recording" => {
            let path = std::env::temp_dir().join(format!("swarm-fuzz-seed-{}.mcap", std::process::id()));
            let mut w = swarm_record::RecordingWriter::create(&path, Default::default()).expect("temp file");
            let mut buf = Vec::new();
            let (points, lines, candidates) = reference_points();
            swarm_record::encode(&points, &mut buf).expect("encodes");
            w.write(swarm_schemas::topics::POINTS, 1, 1, &buf).expect("writes");
            swarm_record::encode(&lines, &mut buf).expect("encodes");
            w.write(swarm_schemas::topics::LINES, 2, 2, &buf).expect("writes");
            swarm_record::encode(&candidates, &mut buf).expect("encodes");
            w.write(swarm_schemas::topics::CANDIDATES, 3, 3, &buf).expect("writes");
            w.finish().expect("finishes");
            let bytes = std::fs::read(&path).expect("reads back");
            let _ = std::fs::remove_file(&path);
            bytes
        }
        "cdr_message" => {
            let mut buf = Vec::new();
            swarm_record::encode(&reference_points().2, &mut buf).expect("encodes");
            buf
        }
        _ => Vec::new(),
    }
}

fn bytes_of<T: swarm_schemas::AnyBitPattern>(value: &T) -> Vec<u8> {
    // SAFETY: reading the bytes of a live value of a plain-data type (padding bytes, if any, are
    // read as they are: only for fuzz seeds).
    unsafe { std::slice::from_raw_parts((value as *const T).cast::<u8>(), std::mem::size_of::<T>()) }.to_vec()
}

use super::*;
use swarm_schemas::{topics, CandidateSet, DetectionSet, LaserScan, StageStatus, VehicleCandidate};

fn scan(sequence: u64) -> LaserScan {
    let mut s = LaserScan::default();
    s.header.vehicle_id = 2;
    s.header.sequence = sequence;
    s.header.stamp.ns = 1_700_000_000_000_000_000 + sequence as i64 * 40_000_000;
    s.header.stamp.error_bound_ns = 120_000;
    s.header.vehicle_pose = swarm_schemas::Pose2::new(1.5, -2.25, 0.3);
    s.angle_min = -2.356;
    s.angle_increment = 0.008_726_646;
    for i in 0..541 {
        s.ranges.push(1.0 + i as f32 * 0.01).unwrap();
        s.intensities.push((i % 7) as f32).unwrap();
        s.flags.push((i % 3) as u8).unwrap();
    }
    s.ranges.as_mut_slice()[10] = f32::NAN; // invalid beams survive the round trip bit for bit
    s.ranges.as_mut_slice()[11] = f32::INFINITY;
    s
}

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("swarm-record-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn same_bits(a: &LaserScan, b: &LaserScan) -> bool {
    let bits = |s: &LaserScan| s.ranges.as_slice().iter().map(|r| r.to_bits()).collect::<Vec<_>>();
    bits(a) == bits(b) && a.header == b.header && a.intensities == b.intensities && a.flags == b.flags
}

#[test]
fn every_message_type_round_trips_through_cdr() {
    let mut buf = Vec::new();
    let s = scan(7);
    encode(&s, &mut buf).unwrap();
    assert_eq!(&buf[..4], &CDR_LE);
    let back: LaserScan = decode(&buf).unwrap();
    assert!(same_bits(&s, &back));

    let mut c = CandidateSet::default();
    c.candidates.push(VehicleCandidate { length: 1.2, lines: [3, 9], ..Default::default() }).unwrap();
    encode(&c, &mut buf).unwrap();
    assert_eq!(decode::<CandidateSet>(&buf).unwrap(), c);

    let mut d = DetectionSet::default();
    let mut det = swarm_schemas::Detection { identity: 0.93, ..Default::default() };
    det.contributors.push(1).unwrap();
    det.contributors.push(2).unwrap();
    d.detections.push(det).unwrap();
    encode(&d, &mut buf).unwrap();
    assert_eq!(decode::<DetectionSet>(&buf).unwrap(), d);

    let st = StageStatus { pid: 42, latency_ns: [1, 2, 3], ..Default::default() };
    encode(&st, &mut buf).unwrap();
    assert_eq!(decode::<StageStatus>(&buf).unwrap(), st);
}

#[test]
fn bad_cdr_is_an_error_not_a_panic() {
    let mut buf = Vec::new();
    encode(&scan(1), &mut buf).unwrap();
    assert!(decode::<LaserScan>(&buf[..3]).is_err());
    assert!(decode::<LaserScan>(&buf[..200]).is_err(), "cut inside the ranges");
    let mut other = buf.clone();
    other[1] = 0x07;
    assert!(decode::<LaserScan>(&other).is_err(), "unknown encapsulation");
    // A sequence length beyond the type's capacity: refused, not truncated.
    let mut long = LaserScan::default();
    long.ranges.push(1.0).unwrap();
    encode(&long, &mut buf).unwrap();
    let ranges_len_at = buf.len() - 4 * 3 - 4; // ranges: len + 1 float; intensities len, flags len
    buf[ranges_len_at..ranges_len_at + 4].copy_from_slice(&5000u32.to_le_bytes());
    assert!(decode::<LaserScan>(&buf).is_err());
    // A CandidateSet's bytes are not a DetectionSet.
    encode(&CandidateSet::default(), &mut buf).unwrap();
    assert!(decode::<StageStatus>(&buf).is_err());
}

#[test]
fn a_recording_reads_back_in_order_with_its_topics_and_metadata() {
    let dir = temp("order");
    let path = dir.join("drive.mcap");
    let mut options = WriterOptions::default();
    options.metadata.insert("prefix".into(), "swarm_test_".into());
    let mut w = RecordingWriter::create(&path, options).unwrap();
    let mut buf = Vec::new();
    for k in 0..50u64 {
        let s = scan(k);
        encode(&s, &mut buf).unwrap();
        w.write(&topics::scan(2, 0), s.header.stamp.ns as u64, k, &buf).unwrap();
        if k % 10 == 0 {
            encode(&StageStatus { beat: k as u32, ..Default::default() }, &mut buf).unwrap();
            w.write(&topics::status("scanner-v2"), s.header.stamp.ns as u64, k, &buf).unwrap();
        }
    }
    assert_eq!(w.counts()[&topics::scan(2, 0)].written, 50);
    assert_eq!(w.finish().unwrap(), vec![path.clone()]);
    let r = Recording::read(&path).unwrap();
    assert_eq!(r.cut, None);
    assert_eq!(r.metadata["prefix"], "swarm_test_");
    assert_eq!(r.topics(), vec![topics::scan(2, 0), topics::status("scanner-v2")]);
    let scans: Vec<LaserScan> = r.decoded(&topics::scan(2, 0)).collect::<Result<_, _>>().unwrap();
    assert_eq!(scans.len(), 50);
    for (k, s) in scans.iter().enumerate() {
        assert!(same_bits(s, &scan(k as u64)));
    }
    assert_eq!(r.decoded::<StageStatus>(&topics::status("scanner-v2")).count(), 5);
    assert!(matches!(
        RecordingWriter::create(&dir.join("x.mcap"), WriterOptions::default()).unwrap().write("no/such", 0, 0, &buf),
        Err(RecordError::UnknownTopic(_))
    ));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_file_cut_anywhere_keeps_every_message_of_its_whole_chunks() {
    let dir = temp("cut");
    let path = dir.join("cut.mcap");
    let options = WriterOptions { chunk_bytes: 16 * 1024, ..Default::default() };
    let mut w = RecordingWriter::create(&path, options).unwrap();
    let mut buf = Vec::new();
    for k in 0..100u64 {
        encode(&scan(k), &mut buf).unwrap();
        w.write(&topics::scan(2, 0), k, k, &buf).unwrap();
    }
    w.flush().unwrap();
    let flushed = std::fs::read(&path).unwrap();
    std::mem::forget(w); // as if killed: no summary, no footer
    let whole = Recording::parse(&flushed).unwrap();
    assert_eq!(whole.messages.len(), 100, "{:?}", whole.cut);
    let mut previous = 0;
    for cut in (8..flushed.len()).step_by(997) {
        let r = Recording::parse(&flushed[..cut]).unwrap();
        assert!(r.messages.len() >= previous, "a longer prefix never holds fewer messages");
        previous = r.messages.len();
        for (k, m) in r.messages.iter().enumerate() {
            assert_eq!(m.log_time_ns, k as u64);
            assert!(same_bits(&decode(&m.data).unwrap(), &scan(k as u64)));
        }
    }
    assert!(previous >= 90, "all but the last chunk's messages: {previous}");
    assert!(Recording::parse(b"not an mcap file at all").is_err());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn rotation_by_size_and_by_time_splits_into_readable_files() {
    let dir = temp("rotate");
    let mut buf = Vec::new();
    encode(&scan(0), &mut buf).unwrap();
    let by_size = WriterOptions { max_file_bytes: Some(40 * buf.len() as u64), ..Default::default() };
    let mut w = RecordingWriter::create(&dir.join("size.mcap"), by_size).unwrap();
    for k in 0..100u64 {
        w.write(&topics::scan(2, 0), k * 40_000_000, k, &buf).unwrap();
    }
    let files = w.finish().unwrap();
    assert_eq!(files.len(), 3, "{files:?}");
    assert_eq!(files[0].file_name().unwrap(), "size_000.mcap");
    let total: usize = files.iter().map(|f| Recording::read(f).unwrap().messages.len()).sum();
    assert_eq!(total, 100);

    let by_time = WriterOptions { max_file_ns: Some(1_000_000_000), ..Default::default() };
    let mut w = RecordingWriter::create(&dir.join("time.mcap"), by_time).unwrap();
    for k in 0..100u64 {
        w.write(&topics::scan(2, 0), k * 40_000_000, k, &buf).unwrap(); // 4 s of scans
    }
    let files = w.finish().unwrap();
    assert_eq!(files.len(), 4, "{files:?}");
    for f in &files {
        let r = Recording::read(f).unwrap();
        assert_eq!(r.messages.len(), 25);
        assert_eq!(r.cut, None);
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

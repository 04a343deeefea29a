//! Recording, replay and topic tools against real instances: `swarm run` in its own prefix,
//! `swarm record` / `replay` / `topics` / `echo` / `hz` as the user runs them, and the recording
//! read back by this crate and by the independent Python `mcap` packages (tests/mcap_check.py).

mod common;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use common::{leftovers, unique_prefix, Instance};
use swarm_runtime::{topics, Runtime};
use swarm_schemas::DetectionSet;

fn swarm() -> Command {
    Command::new(env!("CARGO_BIN_EXE_swarm"))
}

fn temp_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("swarm-record-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The Python reader's findings, or `None` (with a SKIPPED line) where the packages are missing.
/// `.ci/run` installs them and sets `SWARM_REQUIRE_PYTHON_MCAP=1`, so there a missing package fails.
fn python_reads(file: &Path) -> Option<serde_json::Value> {
    let have = Command::new("python3").args(["-c", "import mcap, mcap_ros2"]).status().is_ok_and(|s| s.success());
    if !have {
        common::skip_unless_required(
            "SWARM_REQUIRE_PYTHON_MCAP",
            "the independent MCAP check needs python3 with mcap and mcap-ros2-support",
        );
        return None;
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/mcap_check.py");
    let out = Command::new("python3").arg(script).arg(file).output().unwrap();
    assert!(out.status.success(), "mcap_check.py: {}", String::from_utf8_lossy(&out.stderr));
    Some(serde_json::from_slice(&out.stdout).unwrap())
}

/// The per-topic table `swarm record` prints: topic → [received, written, overflow, lost, bytes].
fn record_table(stdout: &str) -> BTreeMap<String, [u64; 5]> {
    stdout
        .lines()
        .filter_map(|l| {
            let f: Vec<&str> = l.split_whitespace().collect();
            let n: Vec<u64> = f.get(1..6)?.iter().map(|x| x.parse().ok()).collect::<Option<_>>()?;
            Some((f[0].to_string(), n.try_into().ok()?))
        })
        .collect()
}

#[test]
fn a_recorded_run_reads_back_everywhere_and_replays_the_same_detections() {
    let prefix = unique_prefix("rec");
    let mut instance = Instance::start(&prefix, None, 40.0);
    instance.wait_running(Duration::from_secs(10));
    std::thread::sleep(Duration::from_millis(500)); // past the first detection sets
    let dir = temp_dir("run");
    let file = dir.join("drive.mcap");
    // Recorded again when a freeze of this VM (up to 2.2 s) left too few scans.
    let table = common::retry_if_frozen(3, || {
        let out = swarm().args(["record", "--prefix", &prefix, "--duration", "4", "-o"]).arg(&file).output().unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "record: {}{}", stdout, String::from_utf8_lossy(&out.stderr));
        eprintln!("{stdout}");
        let table = record_table(&stdout);
        for t in [topics::scan(0, 0), topics::scan(1, 0), topics::scan(2, 0), topics::DETECTIONS.into(), topics::POINTS.into()] {
            let [received, written, overflow, lost, _] = table[&t];
            assert_eq!(received, written, "{t}");
            assert_eq!(overflow, 0, "{t}: nothing dropped");
            // Sequence gaps: the simulated scanners skip the instants a freeze made them miss.
            ensure!(lost == 0, "{t}: {lost} missing in sequence");
        }
        // ~100 scans per scanner in 4 s; other tests share the cores.
        ensure!(table[&topics::scan(0, 0)][1] >= 60, "{table:?}");
        Ok(table)
    });

    // This crate's reader: every message, every topic's count as the recorder wrote it.
    let recording = swarm_record::Recording::read(&file).unwrap();
    assert_eq!(recording.cut, None);
    assert_eq!(recording.metadata["prefix"], prefix);
    let mut counts: BTreeMap<String, u64> = BTreeMap::new();
    for m in &recording.messages {
        *counts.entry(m.topic.clone()).or_default() += 1;
    }
    for (t, row) in &table {
        assert_eq!(counts.get(t).copied().unwrap_or(0), row[1], "{t}");
    }

    // The independent reader: channels with their schemas, every message decoded, counts equal.
    if let Some(py) = python_reads(&file) {
        assert_eq!(py["cut"], serde_json::Value::Null);
        assert_eq!(py["footer"], true);
        for (t, row) in &table {
            if row[1] == 0 {
                continue;
            }
            let ch = &py["channels"][t];
            let kind = swarm_schemas::topics::MessageKind::of_topic(t).unwrap();
            assert_eq!(ch["schema"], format!("swarm/msg/{}", kind.name()), "{t}");
            assert_eq!((ch["schema_encoding"].as_str(), ch["message_encoding"].as_str()), (Some("ros2msg"), Some("cdr")));
            assert_eq!(py["counts"][t].as_u64(), Some(row[1]), "{t}: messages decoded by Python");
        }
        let scans = &py["scans"][topics::scan(0, 0)];
        let seqs: Vec<u64> = scans["sequences"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
        // In order; gaps only where the simulated scanner skipped an instant its tick missed (a
        // VM freeze) — the recorder lost none, as the scanner's own count below shows.
        assert!(seqs.windows(2).all(|w| w[1] > w[0]), "scans in order: {seqs:?}");
        assert!(scans["beams"].as_array().unwrap().iter().all(|b| b == 541));
        assert!(scans["vehicles"].as_array().unwrap().iter().all(|v| v == 0));
        // The scanner's own counters agree: a gap in the recorded sequences is an instant the
        // scanner's tick missed, which it counts as dropped; a scan the recorder lost would be a
        // gap it did not count. (Counting scans between two heartbeats instead judges each end by
        // two topics delivered with their own delays: CI saw 95 against 92, the recorder losing
        // none.) Gaps up to the last heartbeat's arrival; its count covers them.
        let status: Vec<(u64, u64, u64)> = serde_json::from_value(py["scanner_status"].clone()).unwrap();
        let (heard_at, _, missed) = *status.last().unwrap();
        let times: Vec<u64> = scans["log_times"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
        let gaps: u64 = seqs.windows(2).zip(&times[1..]).filter(|(_, &t)| t <= heard_at).map(|(w, _)| w[1] - w[0] - 1).sum();
        assert!(gaps <= missed, "{gaps} scans missing between recorded ones, the scanner missed {missed} ticks");
    }

    // In-process replay: the same recording twice gives the same detections, bit for bit.
    let replay = |json: &Path| {
        let out = swarm().args(["replay", "--in-process", "--max", "--json"]).arg(json).arg(&file).output().unwrap();
        assert!(out.status.success(), "replay: {}", String::from_utf8_lossy(&out.stderr));
        eprintln!("{}", String::from_utf8_lossy(&out.stdout));
        std::fs::read(json).unwrap()
    };
    let first = replay(&dir.join("a.jsonl"));
    let second = replay(&dir.join("b.jsonl"));
    assert_eq!(first, second, "two in-process replays differ");
    let in_process: Vec<DetectionSet> =
        first.split(|&b| b == b'\n').filter(|l| !l.is_empty()).map(|l| serde_json::from_slice(l).unwrap()).collect();
    assert_eq!(in_process.len() as u64, table[&topics::scan(0, 0)][1], "one detection set per ego scan");
    assert!(in_process.iter().map(|s| s.detections.len()).sum::<usize>() > in_process.len(), "vehicles are detected");
    // The same recording in Foxglove's schemas: every message converted, read by Python.
    let exported = dir.join("foxglove.mcap");
    let out = swarm().args(["export-foxglove", "-o"]).arg(&exported).arg(&file).output().unwrap();
    assert!(out.status.success(), "export: {}", String::from_utf8_lossy(&out.stderr));
    if let Some(py) = python_reads(&exported) {
        let schema = |t: &str| py["channels"][t]["schema"].as_str().unwrap_or("missing").to_string();
        assert_eq!(schema("/v0/s0/scan"), "foxglove.LaserScan");
        assert_eq!(schema("/tf"), "foxglove.FrameTransforms");
        assert_eq!(schema("/ego/points"), "foxglove.PointCloud");
        assert_eq!(schema("/ego/detections"), "foxglove.SceneUpdate");
        assert_eq!(py["channels"]["/status/detect"]["message_encoding"], "json");
        assert_eq!(py["counts"]["/v0/s0/scan"].as_u64(), Some(table[&topics::scan(0, 0)][1]));
        assert_eq!(py["counts"]["/ego/detections"].as_u64(), Some(table[topics::DETECTIONS][1]));
        // One transform message per raw scan of every vehicle.
        let scans: u64 = (0..3).map(|v| table[&topics::scan(v, 0)][1]).sum();
        assert_eq!(py["counts"]["/tf"].as_u64(), Some(scans));
    }
    instance.stop();

    // Process replay into a fresh instance: the stages give the in-process detections (the
    // foreign points are re-based onto the ego pose in f32 there: equal within 1 µm).
    // In real time: measured again when a freeze of this VM hit it (the replay then sends the
    // scans it missed at once, more than the stages' queues hold).
    common::retry_if_frozen(3, || {
        let replay_prefix = unique_prefix("rep");
        let mut child = swarm().args(["replay", "--prefix", &replay_prefix]).arg(&file).stdout(Stdio::null()).spawn().unwrap();
        let observer_prefix = replay_prefix.clone();
        let observer = std::thread::spawn(move || {
            let rt = Runtime::new(&observer_prefix, "test-observer").unwrap();
            let sub = rt.subscriber::<DetectionSet>(topics::DETECTIONS).unwrap();
            let end = Instant::now() + Duration::from_secs(9);
            let mut out = Vec::new();
            while Instant::now() < end {
                if let Some(d) = sub.receive_timeout(Duration::from_millis(100)).unwrap() {
                    out.push(*d);
                }
            }
            out
        });
        let through_stages = observer.join().unwrap();
        assert!(child.wait().unwrap().success());
        let _ = swarm_runtime::cleanup_instance(&replay_prefix);
        assert!(leftovers(&replay_prefix).is_empty(), "{:?}", leftovers(&replay_prefix));
        let by_sequence: BTreeMap<u64, &DetectionSet> = in_process.iter().map(|s| (s.header.sequence, s)).collect();
        let mut equal = 0;
        for s in &through_stages {
            let e = by_sequence[&s.header.sequence];
            let same = s.merged_scans == e.merged_scans
                && s.detections.len() == e.detections.len()
                && s.detections.iter().all(|d| {
                    e.detections.iter().any(|x| {
                        (d.pose.x - x.pose.x).hypot(d.pose.y - x.pose.y) < 1e-6
                            && d.contributors == x.contributors
                            && d.loaded == x.loaded
                    })
                });
            equal += same as usize;
        }
        eprintln!("process replay: {} sets, {equal} equal to the in-process replay", through_stages.len());
        // Measured idle, three runs: 99 sets of the recording's ~100 ego scans each time (and
        // 95–96 of them equal); the run-to-run spread is one set. 0.95 leaves that spread five
        // times over for a loaded CI machine (a frozen one is retried).
        ensure!(through_stages.len() as f64 >= 0.95 * in_process.len() as f64, "{} sets", through_stages.len());
        // A foreign scan that came in after the hold ended changes a set (and the next one's
        // track memory): the documented arrival dependence. On an idle machine all are equal.
        ensure!(equal as f64 >= 0.9 * through_stages.len() as f64, "{equal} of {} sets equal", through_stages.len());
        Ok(())
    });

    // As fast as the process pipeline takes them: every ego scan once the previous one's
    // detections are out; the run ends with the last ego scan's set.
    let max_prefix = unique_prefix("max");
    let out = swarm().args(["replay", "--max", "--prefix", &max_prefix]).arg(&file).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "replay --max: {text}{}", String::from_utf8_lossy(&out.stderr));
    let sets: usize = text
        .lines()
        .find_map(|l| l.strip_prefix("stopped after ")?.split(", ").nth(1)?.strip_suffix(" detection sets")?.parse().ok())
        .unwrap_or_else(|| panic!("no summary in {text}"));
    eprintln!("replay --max: {}", text.lines().last().unwrap_or(""));
    assert!(sets as f64 >= 0.9 * in_process.len() as f64, "{sets} of {} ego scans through the stages", in_process.len());
    assert!(leftovers(&max_prefix).is_empty(), "{:?}", leftovers(&max_prefix));
    drop(instance);
    assert!(leftovers(&prefix).is_empty(), "{:?}", leftovers(&prefix));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_recorder_killed_with_sigkill_leaves_a_readable_file() {
    let prefix = unique_prefix("kill");
    let mut instance = Instance::start(&prefix, None, 30.0);
    instance.wait_running(Duration::from_secs(10));
    let dir = temp_dir("kill");
    let file = dir.join("cut.mcap");
    // Recorded again when a freeze of this VM (up to 2.2 s) took most of the 3.5 s.
    let recording = common::retry_if_frozen(3, || {
        let mut recorder = swarm().args(["record", "--prefix", &prefix, "-o"]).arg(&file).stdout(Stdio::null()).spawn().unwrap();
        std::thread::sleep(Duration::from_millis(3500));
        recorder.kill().unwrap(); // SIGKILL: no summary, no footer, maybe half a chunk
        recorder.wait().unwrap();
        let recording = swarm_record::Recording::read(&file).unwrap();
        // Chunks close at least every second: ≥ 2 s of the run are in the file.
        let scans = recording.messages.iter().filter(|m| m.topic == topics::scan(0, 0)).count();
        ensure!(scans >= 40, "{scans} ego scans readable");
        Ok(recording)
    });
    for m in &recording.messages {
        if m.topic == topics::DETECTIONS {
            swarm_record::decode::<DetectionSet>(&m.data).unwrap();
        }
    }
    if let Some(py) = python_reads(&file) {
        assert_eq!(py["footer"], false);
        let total: u64 = py["counts"].as_object().unwrap().values().map(|v| v.as_u64().unwrap()).sum();
        assert_eq!(total, recording.messages.len() as u64, "both readers read the same messages");
    }
    instance.stop();
    drop(instance);
    assert!(leftovers(&prefix).is_empty(), "{:?}", leftovers(&prefix));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn topics_echo_and_hz_show_a_running_instance() {
    let prefix = unique_prefix("tools");
    let mut instance = Instance::start(&prefix, None, 30.0);
    instance.wait_running(Duration::from_secs(10));
    let out = swarm().args(["topics", "--json", "--window", "2", "--prefix", &prefix]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
    let row = |t: &str| rows.iter().find(|r| r["topic"] == t).unwrap_or_else(|| panic!("{t} listed: {rows:?}")).clone();
    let scan = row(&topics::scan(0, 0));
    assert_eq!(scan["kind"], "LaserScan");
    assert_eq!(scan["publishers"], 1);
    assert_eq!(scan["subscribers"], 2, "transform and localise; the tool does not count itself");
    // Rates: measured again when a freeze of this VM (up to 2.2 s) fell into the window.
    common::retry_if_frozen(3, || {
        let out = swarm().args(["topics", "--json", "--window", "2", "--prefix", &prefix]).output().unwrap();
        let rows: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
        let rate = rows.iter().find(|r| r["topic"] == topics::scan(0, 0)).unwrap()["rate_hz"].as_f64().unwrap();
        ensure!((15.0..=30.0).contains(&rate), "{rate} Hz");
        Ok(())
    });
    assert_eq!(row(topics::POINTS)["subscribers"], 3, "segment, classify, detect");
    assert_eq!(row(&topics::status("detect"))["kind"], "StageStatus");

    common::retry_if_frozen(3, || {
        let out = swarm().args(["hz", &topics::scan(1, 0), "--count", "30", "--prefix", &prefix]).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let text = String::from_utf8_lossy(&out.stdout);
        let last = text.lines().last().expect("hz prints a line a second");
        let hz: f64 = last.split_whitespace().nth(2).unwrap().parse().unwrap();
        ensure!((15.0..=30.0).contains(&hz), "{last}");
        Ok(())
    });

    let out = swarm().args(["echo", topics::DETECTIONS, "--json", "--count", "3", "--prefix", &prefix]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let lines: Vec<DetectionSet> =
        String::from_utf8_lossy(&out.stdout).lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 3);
    assert!(lines.iter().all(|s| s.header.vehicle_id == 0));
    assert!(lines.windows(2).all(|w| w[1].header.sequence > w[0].header.sequence));
    let out = swarm().args(["echo", topics::DETECTIONS, "--count", "1", "--prefix", &prefix]).output().unwrap();
    assert!(String::from_utf8_lossy(&out.stdout).starts_with("DetectionSet | v0 s0 seq "));

    let out = swarm().args(["echo", "no/such/topic", "--count", "1", "--prefix", &prefix]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no topic \"no/such/topic\""));
    let nobody = unique_prefix("nobody");
    let out = swarm().args(["topics", "--prefix", &nobody]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no topics"), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(leftovers(&nobody).is_empty(), "{:?}", leftovers(&nobody));

    instance.stop();
    drop(instance);
    assert!(leftovers(&prefix).is_empty(), "{:?}", leftovers(&prefix));
}

/// `swarm view` of instance `prefix` on a free port for `seconds`: the process, its stdout past
/// the first line, and the address that line names.
fn start_view(prefix: &str, seconds: u32) -> (std::process::Child, std::io::BufReader<std::process::ChildStdout>, String) {
    use std::io::BufRead;
    let mut view = swarm()
        .args(["view", "--prefix", prefix, "--listen", "127.0.0.1:0", "--duration", &seconds.to_string()])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut view_out = std::io::BufReader::new(view.stdout.take().unwrap());
    let mut first = String::new();
    view_out.read_line(&mut first).unwrap();
    let url = first.split_whitespace().nth(1).unwrap_or_else(|| panic!("no address in {first:?}")).to_string();
    (view, view_out, url)
}

#[test]
fn a_foxglove_client_sees_scans_transforms_detections_and_status_live() {
    use std::io::BufRead;
    use tungstenite::client::IntoClientRequest;
    use tungstenite::Message;
    let prefix = unique_prefix("view");
    let mut instance = Instance::start(&prefix, None, 40.0);
    instance.wait_running(Duration::from_secs(10));
    let (mut view, mut view_out, url) = start_view(&prefix, 30);
    let mut request = url.as_str().into_client_request().unwrap();
    request.headers_mut().insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (mut ws, response) = tungstenite::connect(request).unwrap();
    assert_eq!(response.headers()["sec-websocket-protocol"], "foxglove.sdk.v1");
    if let tungstenite::stream::MaybeTlsStream::Plain(s) = ws.get_mut() {
        s.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    }
    // Channels are advertised as the view creates them (on their first message).
    let wanted = ["/v0/s0/scan", "/tf", "/ego/detections", "/ego/candidates", "/status/detect"];
    let mut channels: BTreeMap<String, (u64, String)> = BTreeMap::new();
    let deadline = Instant::now() + Duration::from_secs(15);
    while !wanted.iter().all(|w| channels.contains_key(*w)) {
        assert!(Instant::now() < deadline, "advertised: {channels:?}");
        if let Message::Text(text) = ws.read().unwrap() {
            let v: serde_json::Value = serde_json::from_str(&text).unwrap();
            if v["op"] == "advertise" {
                for c in v["channels"].as_array().unwrap() {
                    let schema = c["schemaName"].as_str().unwrap().to_string();
                    channels.insert(c["topic"].as_str().unwrap().into(), (c["id"].as_u64().unwrap(), schema));
                }
            }
        }
    }
    assert_eq!(channels["/v0/s0/scan"].1, "foxglove.LaserScan");
    assert_eq!(channels["/tf"].1, "foxglove.FrameTransforms");
    assert_eq!(channels["/ego/detections"].1, "foxglove.SceneUpdate");
    let subscriptions: Vec<serde_json::Value> =
        wanted.iter().enumerate().map(|(i, w)| serde_json::json!({"id": i, "channelId": channels[*w].0})).collect();
    ws.send(Message::text(serde_json::json!({"op": "subscribe", "subscriptions": subscriptions}).to_string())).unwrap();

    use foxglove::Decode;
    let mut seen = [false; 5];
    let mut frames = [0u32; 5];
    // Measured again once only if the machine froze meanwhile (a stage restarted after a freeze
    // is silent for a moment); the message then says what arrived and how the stages stood.
    common::retry_if_frozen(2, || {
        let deadline = Instant::now() + Duration::from_secs(15);
        while !seen.iter().all(|&s| s) {
            ensure!(
                Instant::now() < deadline,
                "decoded so far: {seen:?}, frames per subscription {frames:?}, stages (name, state, restarts) {:?}",
                instance.status().map(|r| r.stages.into_iter().map(|s| (s.name, s.state, s.restarts)).collect::<Vec<_>>())
            );
            let Message::Binary(frame) = ws.read().map_err(|e| format!("read: {e}"))? else { continue };
            assert_eq!(frame[0], 0x01, "message data");
            let sub = u32::from_le_bytes(frame[1..5].try_into().unwrap()) as usize;
            let log_time = u64::from_le_bytes(frame[5..13].try_into().unwrap());
            assert!(log_time > 1_600_000_000_000_000_000, "fleet time as log time");
            frames[sub] += 1;
            let payload = &frame[13..];
            seen[sub] |= match wanted[sub] {
                "/v0/s0/scan" => {
                    let s = foxglove::messages::LaserScan::decode(payload).unwrap();
                    assert_eq!(s.frame_id, "v0/s0");
                    s.ranges.len() == 541
                }
                "/tf" => {
                    let t = foxglove::messages::FrameTransforms::decode(payload).unwrap();
                    t.transforms.iter().any(|t| t.parent_frame_id == "map" && t.child_frame_id == "v0")
                }
                "/ego/detections" => {
                    let u = foxglove::messages::SceneUpdate::decode(payload).unwrap();
                    let e = &u.entities[0];
                    !e.cubes.is_empty() && e.texts.iter().all(|t| t.text.contains(" id ") && t.text.contains(" by ["))
                }
                "/ego/candidates" => !foxglove::messages::SceneUpdate::decode(payload).unwrap().entities.is_empty(),
                _ => serde_json::from_slice::<serde_json::Value>(payload).unwrap()["pid"].as_u64().unwrap() > 0,
            };
        }
        Ok(())
    });
    let _ = ws.close(None);
    unsafe {
        libc::kill(view.id() as i32, libc::SIGTERM);
    }
    assert!(view.wait().unwrap().success());
    let mut last = String::new();
    view_out.read_line(&mut last).unwrap();
    assert!(last.ends_with("messages served\n"), "{last:?}");
    instance.stop();
    drop(instance);
    assert!(leftovers(&prefix).is_empty(), "{:?}", leftovers(&prefix));
}

/// The Foxglove client of `tests/foxglove` (Foxglove's own `@foxglove/ws-protocol`, Node) with
/// its packages installed (`npm ci` from the lock file on first use); `None` where Node or npm
/// is missing.
fn foxglove_client() -> Option<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/foxglove");
    let has = |tool: &str| Command::new(tool).arg("--version").output().is_ok_and(|o| o.status.success());
    if !has("node") || !has("npm") {
        return None;
    }
    if !dir.join("node_modules/@foxglove/ws-protocol").is_dir() {
        let out = Command::new("npm").args(["ci", "--no-audit", "--no-fund"]).current_dir(&dir).output().unwrap();
        assert!(out.status.success(), "npm ci in {}: {}", dir.display(), String::from_utf8_lossy(&out.stderr));
    }
    Some(dir.join("client.js"))
}

#[test]
fn foxglove_s_own_client_decodes_every_channel_the_view_advertises() {
    let Some(client) = foxglove_client() else {
        common::skip_unless_required("SWARM_REQUIRE_NODE", "Node and npm are needed for Foxglove's own client");
        return;
    };
    let prefix = unique_prefix("fxview");
    let mut instance = Instance::start(&prefix, None, 60.0);
    instance.wait_running(Duration::from_secs(10));
    let (mut view, _view_out, url) = start_view(&prefix, 50);
    // Every kind of channel the view makes: the well-known schemas (protobuf) and the JSON ones.
    let wanted = [
        "/v0/s0/scan",
        "/tf",
        "/ego/points",
        "/ego/lines",
        "/ego/candidates",
        "/ego/detections",
        "/status/detect",
        "/ego/gate",
        "/clock/state",
    ];
    let out = Command::new("node").arg(&client).arg(&url).arg("30").args(wanted).output().unwrap();
    unsafe {
        libc::kill(view.id() as i32, libc::SIGTERM);
    }
    assert!(view.wait().unwrap().success());
    instance.stop();
    drop(instance);
    assert!(leftovers(&prefix).is_empty(), "{:?}", leftovers(&prefix));

    let text = String::from_utf8_lossy(&out.stdout);
    let report: serde_json::Value = serde_json::from_str(text.trim())
        .unwrap_or_else(|e| panic!("{e}: {text}; stderr {}", String::from_utf8_lossy(&out.stderr)));
    assert!(out.status.success(), "not every wanted topic decoded and passed its check: {report:#}");
    let channels = report.as_object().unwrap();
    for (topic, r) in channels {
        assert_eq!(r["failed"], 0, "{topic}: {r}");
        assert!(r["error"].is_null(), "{topic}: {r}");
    }
    for (topic, schema, encoding) in [
        ("/v0/s0/scan", "foxglove.LaserScan", "protobuf"),
        ("/tf", "foxglove.FrameTransforms", "protobuf"),
        ("/ego/points", "foxglove.PointCloud", "protobuf"),
        ("/ego/detections", "foxglove.SceneUpdate", "protobuf"),
        ("/status/detect", "swarm.StageStatus", "json"),
    ] {
        assert_eq!((channels[topic]["schema"].as_str(), channels[topic]["encoding"].as_str()), (Some(schema), Some(encoding)));
        assert!(channels[topic]["decoded"].as_u64().unwrap() > 0, "{topic}");
    }
    // The layout shipped for Foxglove names only topics the view advertises.
    let layout: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/foxglove-layout.json")).unwrap(),
    )
    .unwrap();
    let mut named = Vec::new();
    for panel in layout["configById"].as_object().unwrap().values() {
        named.extend(panel["topics"].as_object().into_iter().flat_map(|t| t.keys().cloned()));
        named.extend(panel["topicPath"].as_str().map(String::from));
        let paths = panel["paths"].as_array().into_iter().flatten();
        named.extend(paths.filter_map(|p| Some(p["value"].as_str()?.split('.').next()?.to_string())));
    }
    assert!(named.len() >= 8, "{named:?}");
    for topic in &named {
        assert!(channels.contains_key(topic), "docs/foxglove-layout.json names {topic}, which the view does not advertise");
    }
}

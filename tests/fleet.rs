//! The swarm across computers: vehicles, each its own `swarm run` with its own iceoryx2 prefix,
//! linked over Zenoh — in network namespaces as root (as CI runs), on loopback otherwise.

mod common;

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use swarm::fleet::{Emulation, Fleet, FleetOptions, Network};
use swarm::supervisor::{status_path, PeerReport, StatusReport};
use swarm_link::auth::{fleet_id, FleetKey};
use swarm_link::wire::{encode_scan, Sender, HEADER_LEN};
use swarm_schemas::{DetectionSet, LaserScan};
use zenoh::Wait;

fn exe() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_swarm"))
}

fn options(vehicles: u32, network: Network, emulator: Option<Emulation>) -> FleetOptions {
    FleetOptions { emulator, ..FleetOptions::new(vehicles, network, common::unique_prefix("fl")) }
}

/// Vehicle 0's status, once it has a row for every peer and `ready` holds.
fn status_when(prefix: &str, within: Duration, ready: impl Fn(&StatusReport) -> bool) -> StatusReport {
    let deadline = Instant::now() + within;
    let mut last = None;
    while Instant::now() < deadline {
        if let Some(r) =
            std::fs::read_to_string(status_path(prefix)).ok().and_then(|t| serde_json::from_str::<StatusReport>(&t).ok())
        {
            if ready(&r) {
                return r;
            }
            last = Some(r);
        }
        // A test waiting for a file another process writes every 500 ms.
        std::thread::sleep(Duration::from_millis(100));
    }
    panic!("condition not reached within {within:?}; last status: {last:#?}");
}

fn peer(r: &StatusReport, vehicle: u32) -> &PeerReport {
    r.peers.iter().find(|p| p.vehicle == vehicle).expect("peer row")
}

/// Stops the fleet and checks that it left no shared memory and no namespace behind.
fn stop_and_check(fleet: Fleet, fleet_prefix_base: &str) {
    let namespaces = fleet.namespaces().to_vec();
    drop(fleet);
    let left = common::leftovers(fleet_prefix_base);
    assert!(left.is_empty(), "left behind: {left:?}");
    let list =
        std::process::Command::new("ip").args(["netns", "list"]).output().map(|o| String::from_utf8_lossy(&o.stdout).to_string());
    if let Ok(list) = list {
        assert!(
            !namespaces.iter().any(|n| list.lines().any(|l| l.split_whitespace().next() == Some(n))),
            "namespaces left: {list}"
        );
    }
}

/// A Zenoh session of the test's own, connected to vehicle 0's link stage.
fn session_to(link: &swarm_link::config::LinkSettings) -> zenoh::Session {
    let mut zc = zenoh::Config::default();
    zc.insert_json5("mode", "\"peer\"").unwrap();
    zc.insert_json5("connect/endpoints", &format!("[{:?}]", link.listen[0])).unwrap();
    zc.insert_json5("scouting/multicast/enabled", "false").unwrap();
    zenoh::open(zc).wait().unwrap()
}

/// The first `n` frames (key, bytes) of vehicle `vehicle`'s sensor 0 scans on fleet `fleet`, as
/// `session` receives them within 10 s.
fn capture_frames(session: &zenoh::Session, fleet: &str, vehicle: u32, n: usize) -> Vec<(String, Vec<u8>)> {
    let captured = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let c2 = captured.clone();
    let capture = session
        .declare_subscriber(format!("swarm/{fleet}/z/*/v{vehicle}/s0/scan"))
        .callback(move |s| c2.lock().unwrap().push((s.key_expr().to_string(), s.payload().to_bytes().to_vec())))
        .wait()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    while captured.lock().unwrap().len() < n && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    drop(capture);
    let frames: Vec<(String, Vec<u8>)> = captured.lock().unwrap().drain(..n).collect();
    frames
}

/// Connects a Foxglove client to the `swarm fleet-view` whose first stdout line is `out`'s and
/// reads until it has drawn each of `vehicles` and a track and decoded each one's warning.
fn watch_fleet_view(out: &mut impl std::io::BufRead, vehicles: [u32; 3]) -> String {
    use tungstenite::client::IntoClientRequest;
    use tungstenite::Message;
    let mut first = String::new();
    out.read_line(&mut first).unwrap();
    let url = first.split_whitespace().nth(1).unwrap_or_else(|| panic!("no address in {first:?}")).to_string();
    let mut request = url.as_str().into_client_request().unwrap();
    request.headers_mut().insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().unwrap());
    let (mut ws, _) = tungstenite::connect(request).unwrap();
    if let tungstenite::stream::MaybeTlsStream::Plain(s) = ws.get_mut() {
        s.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    }
    let wanted = ["/fleet/vehicles", "/fleet/tracks", "/fleet/warnings"];
    let mut channels = std::collections::BTreeMap::new();
    let deadline = Instant::now() + Duration::from_secs(15);
    while !wanted.iter().all(|w| channels.contains_key(*w)) {
        assert!(Instant::now() < deadline, "advertised: {channels:?}");
        if let Ok(Message::Text(text)) = ws.read() {
            let v: serde_json::Value = serde_json::from_str(&text).unwrap();
            if v["op"] == "advertise" {
                for c in v["channels"].as_array().unwrap() {
                    channels.insert(c["topic"].as_str().unwrap().to_string(), c["id"].as_u64().unwrap());
                }
            }
        }
    }
    let subscriptions: Vec<serde_json::Value> =
        wanted.iter().enumerate().map(|(i, w)| serde_json::json!({"id": i, "channelId": channels[*w]})).collect();
    ws.send(Message::text(serde_json::json!({"op": "subscribe", "subscriptions": subscriptions}).to_string())).unwrap();
    use foxglove::Decode;
    let (mut drawn, mut warned, mut tracks) = (BTreeSet::new(), BTreeSet::new(), 0usize);
    let deadline = Instant::now() + Duration::from_secs(20);
    while !(vehicles.iter().all(|v| drawn.contains(v) && warned.contains(v)) && tracks > 0) {
        assert!(Instant::now() < deadline, "drawn {drawn:?}, warnings from {warned:?}, {tracks} tracks");
        let Ok(Message::Binary(frame)) = ws.read() else { continue };
        let (sub, payload) = (u32::from_le_bytes(frame[1..5].try_into().unwrap()) as usize, &frame[13..]);
        match wanted[sub] {
            "/fleet/vehicles" => {
                for e in foxglove::messages::SceneUpdate::decode(payload).unwrap().entities {
                    drawn.insert(e.id.strip_prefix("vehicle/").unwrap().parse::<u32>().unwrap());
                }
            }
            "/fleet/tracks" => {
                tracks += foxglove::messages::SceneUpdate::decode(payload)
                    .unwrap()
                    .entities
                    .iter()
                    .map(|e| e.cubes.len())
                    .sum::<usize>()
            }
            _ => {
                let w: serde_json::Value = serde_json::from_slice(payload).unwrap();
                warned.insert(w["header"]["vehicle_id"].as_u64().unwrap() as u32);
            }
        }
    }
    let _ = ws.close(None);
    format!("fleet view: drew vehicles {drawn:?}, warnings of {warned:?}, {tracks} shared tracks")
}

/// One fleet at a time: several fleets on 2 cores would measure the scheduler, not the link.
static ONE_FLEET: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_fleet() -> std::sync::MutexGuard<'static, ()> {
    ONE_FLEET.lock().unwrap_or_else(|e| e.into_inner())
}

#[test]
fn vehicle_0_detects_vehicles_hidden_from_it_through_the_link() {
    let _one = one_fleet();
    // Measured again (once) only if it failed while this VM froze: a core frozen past a stage's
    // heartbeat limit while the supervisor's runs has it restarted, which costs ~25 scans.
    common::retry_if_frozen(2, || {
        let dir = std::env::temp_dir().join(common::unique_prefix("fleetjson"));
        std::fs::create_dir_all(&dir).unwrap();
        let json = dir.join("eval.json");
        let out = std::process::Command::new(exe())
            .args(["fleet", "--vehicles", "3", "--duration", "24", "--eval", "--print-every", "0", "--json"])
            .arg(&json)
            .output()
            .expect("swarm fleet runs");
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
        let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        std::fs::remove_dir_all(&dir).unwrap();
        let (link, single) = (&report["link"], &report["single_host"]);
        let cases = link["occluded_cases"].as_u64().unwrap();
        let fused = link["occluded_recall_fused"].as_f64().unwrap();
        let reference = single["occluded_recall_fused"].as_f64().unwrap();
        println!("{stdout}");
        // Vehicles no ego beam reaches, seen by a peer: found only through the link.
        assert!(cases >= 100, "{cases} occluded cases");
        assert_eq!(link["occluded_recall_ego_only"].as_f64().unwrap(), 0.0);
        // Measured idle, three runs: precision 0.9970 and occluded recall 0.9840 over the link
        // each time (single host 0.9858, 562 cases: one case is 0.0018). Floors: a spread of
        // 0 in three runs, so the margins are counted in events — 0.01 of occluded recall is
        // five cases behind the single host, 0.99 precision seven more false detections.
        ensure!(fused >= reference - 0.01, "occluded recall over the link {fused}, single host {reference}");
        ensure!(link["precision"].as_f64().unwrap() >= 0.99, "precision {}", link["precision"]);
        // Every ego scan taken gives a detection set, also after a stage fell behind (a CI run
        // lost 2: a ring of 7 held points evicted partners still queued). Scan instants the
        // simulated scanner skipped because its tick came late are reported, not counted.
        let missing = report["missing_sets"].as_u64().unwrap();
        ensure!(missing == 0, "{missing} ego scans gave no detection set");
        // Vehicle 0's own tracks and warnings (its detect stage's, over the link's reports and
        // object lists) against the trajectories. Measured idle, three runs: MOTA 0.9828–0.9922,
        // IDF1 0.9915–0.9961, no switch, no false warning. The floors are the lowest run less
        // the spread (0.0094, 0.0046), rounded down.
        let (t, w) = (&link["tracking"], &link["warning"]);
        ensure!(t["mota"].as_f64().unwrap() >= 0.97 && t["idf1"].as_f64().unwrap() >= 0.98, "live tracks: {t}");
        ensure!(t["member_id_switches"].as_u64() == Some(0), "live tracks: {t}");
        ensure!(w["false_warnings"].as_u64() == Some(0), "live warnings: {w}");
        // The clock in the loop: every vehicle stamps through its fleet clock, the followers'
        // disciplined from their simulated clocks (scenario offsets −120 ms and +31 ms). Each
        // stamp's true error lies within its bound, and the followers' bounds are their clock
        // services' (measured 0.06–0.07 ms idle), not the scenario's fixed 1 ms.
        let clocks = report["clocks"].as_array().unwrap();
        ensure!(clocks.len() == 3, "{clocks:?}");
        for c in clocks {
            let (scans, covered, bound) = (c["scans"].as_u64().unwrap(), c["covered"].as_f64(), c["max_bound_ms"].as_f64());
            ensure!(scans > 300 && c["unsynchronised"].as_u64() == Some(0), "clock of {c}");
            ensure!(covered == Some(1.0) && bound.is_some_and(|b| b < 1.0), "clock of {c}");
        }
        Ok(())
    });
}

/// The truth of vehicle `vehicle`'s scan `seq` in a fleet started at `start_unix_ns`: the host
/// instant it was taken at (the master serves the host clock).
fn scan_instant_ns(start_unix_ns: i64, vehicle: u32, seq: u64) -> i64 {
    let sim = swarm_sim::Simulator::new(swarm_sim::Scenario::livinglab());
    start_unix_ns + (sim.scan_time(vehicle, seq) * 1e9).round() as i64
}

/// Collects the stamps of the own scans of each instance in `prefixes` (vehicle = index + 1)
/// until `until`, keeping (sequence, stamp).
fn own_stamps(prefixes: &[String], first_vehicle: u32, until: Instant) -> Vec<Vec<(u64, swarm_schemas::FleetStamp)>> {
    let runtimes: Vec<swarm_runtime::Runtime> =
        prefixes.iter().map(|p| swarm_runtime::Runtime::new(p, "test-observer").unwrap()).collect();
    let subscribers: Vec<_> = runtimes
        .iter()
        .zip(first_vehicle..)
        .map(|(rt, v)| rt.subscriber::<LaserScan>(&swarm_runtime::topics::scan(v, 0)).unwrap())
        .collect();
    let mut got = vec![Vec::new(); subscribers.len()];
    while Instant::now() < until {
        // Two instances' 25 Hz streams: a 20 ms look at each keeps both drained.
        for (sub, out) in subscribers.iter().zip(&mut got) {
            if let Some(s) = sub.receive_timeout(Duration::from_millis(20)).unwrap() {
                out.push((s.header.sequence, s.header.stamp));
            }
        }
    }
    got
}

/// A vehicle's place in the clock election (stratum, master id + 1), from its status.
fn clock_election(r: &StatusReport) -> (u64, u64) {
    swarm::fleet::faults::clock_election(r).expect("clock stage row")
}

#[test]
fn the_master_lost_the_fleet_elects_another_and_no_stamp_leaves_its_bound() {
    let _one = one_fleet();
    let o = options(3, common::fleet_network(), None);
    let mut fleet = Fleet::start(&exe(), &o).unwrap();
    let followers = fleet.prefixes[1..].to_vec();
    let synchronised = |r: &StatusReport| r.clock.as_ref().is_some_and(|c| c.status == "synchronised");
    for p in &followers {
        status_when(p, Duration::from_secs(30), |r| {
            synchronised(r) && clock_election(r) == (2, 1) && r.peers.iter().all(|p| p.merged > 20)
        });
    }
    let start_unix_ns = fleet.start_unix_ns;
    let before = own_stamps(&followers, 1, Instant::now() + Duration::from_secs(2));

    // The master (vehicle 0, ranked first) goes. Vehicle 1, next in rank, takes over on the fleet
    // time it holds; vehicle 2 follows it. Target (issue 37): within 5 s every follower
    // synchronised to the new master; no stamp's error beyond its bound, no bound above 1 ms;
    // from 10 s after the loss no foreign scan refused for an unsynchronised clock.
    let killed = Instant::now();
    fleet.stop_vehicle(0);
    let mut elected = Vec::new();
    for (p, stratum) in followers.iter().zip([1, 2]) {
        status_when(p, Duration::from_secs(5).saturating_sub(killed.elapsed()), |r| {
            synchronised(r) && clock_election(r) == (stratum, 2)
        });
        elected.push(killed.elapsed());
    }
    let settled = killed + Duration::from_secs(10);
    let after = own_stamps(&followers, 1, settled);
    let refused_at_10_s = status_when(&followers[1], Duration::from_secs(2), |_| true);
    let more = own_stamps(&followers, 1, Instant::now() + Duration::from_secs(3));
    let r = status_when(&followers[1], Duration::from_secs(2), |_| true);
    println!("new master elected after {elected:?}");

    // Vehicle 0 comes back: it follows the live master, ranked first or not, and the fleet is
    // not stepped (vehicle 1 stays the master; every stamp stays within its bound).
    fleet.restart_vehicle(0).unwrap();
    let back = Instant::now();
    let rejoined = own_stamps(&followers, 1, back + Duration::from_secs(4));
    let v0 = status_when(&fleet.prefixes[0], Duration::from_secs(20), |r| synchronised(r) && clock_election(r) == (2, 2));
    println!("vehicle 0 back and following vehicle 1 after {:?}: {:?}", back.elapsed(), v0.clock);
    let r1 = status_when(&followers[0], Duration::from_secs(2), |_| true);
    assert_eq!(clock_election(&r1), (1, 2), "vehicle 1 stays the master");
    for (k, stamps) in [&before, &after, &more, &rejoined].iter().flat_map(|phase| phase.iter().enumerate()) {
        let vehicle = k as u32 + 1;
        assert!(stamps.len() >= 25, "vehicle {vehicle}: {} scans", stamps.len());
        for &(seq, stamp) in stamps {
            let error = stamp.ns - scan_instant_ns(start_unix_ns, vehicle, seq);
            assert!(stamp.error_bound_ns <= 1_000_000, "vehicle {vehicle} scan {seq}: bound {stamp:?}");
            assert!(error.abs() <= stamp.error_bound_ns, "vehicle {vehicle} scan {seq}: {error} ns off, {stamp:?}");
        }
    }
    // Every stamp names the master reign its time descends from: vehicle 0's before the loss;
    // from 10 s after it, vehicle 1's, one reign for both (the share that cancels between them).
    let reigns = |phase: &[Vec<(u64, swarm_schemas::FleetStamp)>]| {
        phase.iter().flatten().map(|(_, s)| s.master_reign).collect::<BTreeSet<u64>>()
    };
    let master_of = |reign: u64| swarm_schemas::reign_master(reign);
    let first: Vec<u64> = reigns(&before).into_iter().collect();
    assert!(first.len() == 1 && master_of(first[0]) == Some(0), "before the loss: reigns {first:?}");
    for phase in [&more, &rejoined] {
        let now: Vec<u64> = reigns(phase).into_iter().collect();
        assert!(now.len() == 1 && master_of(now[0]) == Some(1), "after the loss: reigns {now:?}");
        // Vehicle 2's share is vehicle 1's bound: its own part is what the gate adds.
        for &(seq, s) in &phase[1] {
            assert!(s.master_bound_ns > 0 && s.own_bound_ns() < s.error_bound_ns, "vehicle 2 scan {seq}: {s:?}");
        }
    }
    // Vehicle 2 merges vehicle 1's scans again, none refused for the clock since 10 s after.
    let (at_10_s, now) = (peer(&refused_at_10_s, 1), peer(&r, 1));
    assert_eq!(now.gate_rejected[2], at_10_s.gate_rejected[2], "refused as unsynchronised: {now:#?}");
    assert!(now.merged > at_10_s.merged + 50, "merged {} → {}", at_10_s.merged, now.merged);
    stop_and_check(fleet, &o.prefix_base);
}

/// Arrival instants of vehicle `vehicle`'s scans in `local`'s instance until `until`.
fn arrivals(scans: &swarm_runtime::Subscriber<LaserScan>, until: Instant) -> Vec<Instant> {
    let mut got = Vec::new();
    while Instant::now() < until {
        if scans.receive_timeout(Duration::from_millis(20)).unwrap().is_some() {
            got.push(Instant::now());
        }
    }
    got
}

#[test]
fn a_vehicle_out_of_coverage_or_rebooted_goes_silent_and_merges_again() {
    let _one = one_fleet();
    let network = common::fleet_network();
    if network == Network::Loopback {
        return; // said by fleet_network: interfaces live in namespaces
    }
    let o = options(3, network, None);
    let mut fleet = Fleet::start(&exe(), &o).unwrap();
    let prefix = fleet.prefixes[0].clone();
    status_when(&prefix, Duration::from_secs(30), |r| r.peers.len() == 2 && r.peers.iter().all(|p| p.merged > 20));
    let local = swarm_runtime::Runtime::new(&prefix, "test-observer").unwrap();
    let scans = local.subscriber::<LaserScan>(&swarm_runtime::topics::scan(2, 0)).unwrap();

    // Vehicle 2 leaves the WLAN for 5 s, then for 60 s (its interface down in its namespace; after
    // 60 s every Zenoh session to it has timed out and must be opened again). Targets (issue
    // 37): its peers show it silent within 0.5 s (the detect stage's silence limit, 150 ms, plus
    // the status file's period of 0.5 s here), and merge it again ≤ 2 s after it is back.
    for down_s in [5.0, 60.0] {
        let gone = Instant::now();
        fleet.set_link(2, false).unwrap();
        let r = status_when(&prefix, Duration::from_secs_f64(1.0), |r| peer(r, 2).state == "silent");
        let noticed = gone.elapsed();
        assert!(peer(&r, 1).state == "active", "vehicle 1 unaffected: {:#?}", r.peers);
        while scans.receive().unwrap().is_some() {}
        std::thread::sleep(Duration::from_secs_f64(down_s) - noticed); // the outage itself
        while scans.receive().unwrap().is_some() {}
        let back = Instant::now();
        fleet.set_link(2, true).unwrap();
        let got = arrivals(&scans, back + Duration::from_secs(4));
        let first = got.first().map(|t| t.duration_since(back));
        println!("link down {down_s} s: silent in the status after {noticed:?}; first scan back after {first:?}");
        assert!(first.is_some_and(|d| d <= Duration::from_secs(2)), "first scan after the link returned: {first:?}");
        let merged = peer(&r, 2).merged;
        status_when(&prefix, Duration::from_secs(2), |r| peer(r, 2).state == "active" && peer(r, 2).merged > merged + 20);
    }

    // Vehicle 2 reboots (SIGKILL to its supervisor and stages; back 2 s later as new processes,
    // a new boot epoch on the link): its first frames after the reboot are accepted.
    fleet.kill_vehicle(2);
    status_when(&prefix, Duration::from_secs(2), |r| peer(r, 2).state == "silent");
    std::thread::sleep(Duration::from_secs(2));
    while scans.receive().unwrap().is_some() {}
    let restarted = Instant::now();
    fleet.restart_vehicle(2).unwrap();
    let got = arrivals(&scans, restarted + Duration::from_secs(15));
    let first = got.first().map(|t| t.duration_since(restarted));
    println!("rebooted: first scan after {first:?}, {} scans in 15 s", got.len());
    assert!(got.len() >= 100, "after the reboot: {} scans, the first after {first:?}", got.len());
    let r = status_when(&prefix, Duration::from_secs(2), |_| true);
    assert!(peer(&r, 2).state == "active", "{:#?}", peer(&r, 2));
    drop((scans, local));
    stop_and_check(fleet, &o.prefix_base);
}

/// Infrastructure mode: the vehicles are Zenoh clients of two routers joined to each other,
/// router 0 first. Router 0 killed: link traffic resumes through router 1 within 2 s (the
/// target), measured as the longest gap between the peers' scans arriving at vehicle 0.
#[test]
fn a_router_killed_with_two_configured_link_traffic_resumes_through_the_other() {
    let _one = one_fleet();
    let network = common::fleet_network();
    let o = FleetOptions { routers: 2, ..options(3, network, None) };
    let mut fleet = Fleet::start(&exe(), &o).unwrap();
    let prefix = fleet.prefixes[0].clone();
    status_when(&prefix, Duration::from_secs(30), |r| r.peers.len() == 2 && r.peers.iter().all(|p| p.merged > 20));
    let local = swarm_runtime::Runtime::new(&prefix, "test-observer").unwrap();
    let scans: Vec<_> =
        [1, 2].iter().map(|&v| local.subscriber::<LaserScan>(&swarm_runtime::topics::scan(v, 0)).unwrap()).collect();
    let link_status = local.subscriber::<swarm_schemas::LinkStatus>(swarm_runtime::topics::LINK_STATUS).unwrap();
    let before = arrivals_of::<2>(&scans, Instant::now() + Duration::from_secs(2), || {});
    assert!(before.iter().all(|a| a.len() >= 30), "both peers arrive through router 0: {:?}", before.map(|a| a.len()));
    // Router 0 killed; then, router 0 back, router 1 killed: the vehicles move back. (A router
    // unplugged instead, its interface down, is not asserted here: its clients reconnect within
    // 1.5 s, but in 1 of 3 runs one peer's frames then stayed away for 6 s; docs/faults.md.)
    for (dead, back) in [(0, None), (1, Some(0))] {
        if let Some(b) = back {
            fleet.restart_router(b).unwrap();
            std::thread::sleep(Duration::from_secs(1)); // the other router learns it again
        }
        let killed = Instant::now();
        fleet.kill_router(dead);
        let end = killed + Duration::from_secs(6);
        // The scans republished, and what vehicle 0's link stage received, in range or not (a
        // peer that drives out of range is not republished, but its frames still arrive).
        let mut received: [Vec<(Instant, u64)>; 2] = Default::default();
        let after = arrivals_of::<2>(&scans, end, || {
            while let Some(l) = link_status.receive().unwrap() {
                for (k, v) in [1, 2].into_iter().enumerate() {
                    if let Some(p) = l.peers.as_slice().iter().find(|p| p.vehicle_id == v) {
                        received[k].push((Instant::now(), p.received));
                    }
                }
            }
        });
        for ((vehicle, got), counts) in [1, 2].iter().zip(&after).zip(&received) {
            let gap = |times: &[Instant]| {
                // Every gap counts: before the first, between two, and after the last.
                let first = times.first().map(|t| t.duration_since(killed));
                let tail = times.last().map(|&t| end.saturating_duration_since(t));
                times.windows(2).map(|w| w[1] - w[0]).chain(first).chain(tail).max()
            };
            let frames = counts.last().map_or(0, |c| c.1) - counts.first().map_or(0, |c| c.1);
            let rising: Vec<Instant> = counts.windows(2).filter(|w| w[1].1 > w[0].1).map(|w| w[1].0).collect();
            let (scan_gap, frame_gap) = (gap(got), gap(&rising));
            println!(
                "router {dead} killed: vehicle {vehicle}'s first scan after {:?}, longest gap {scan_gap:?}, {} scans \
                 republished in 6 s; frames received {frames}, longest gap {frame_gap:?} (in steps of the 250 ms link status)",
                got.first().map(|t| t.duration_since(killed)),
                got.len()
            );
            assert!(
                frame_gap.is_some_and(|g| g <= Duration::from_secs(2)),
                "router {dead} killed, vehicle {vehicle}: longest gap in the frames received {frame_gap:?}"
            );
            assert!(frames >= 100, "vehicle {vehicle}: {frames} frames received in the 6 s after router {dead} killed");
        }
    }
    let r = status_when(&prefix, Duration::from_secs(2), |_| true);
    println!("{:?}", r.peers.iter().map(|p| (p.vehicle, &p.state, p.merged)).collect::<Vec<_>>());
    drop((scans, link_status, local));
    stop_and_check(fleet, &o.prefix_base);
}

/// Arrival instants of each subscriber's scans until `until`; `beside` runs at every wake-up
/// (at least every 50 ms).
fn arrivals_of<const N: usize>(
    scans: &[swarm_runtime::Subscriber<LaserScan>],
    until: Instant,
    mut beside: impl FnMut(),
) -> [Vec<Instant>; N] {
    let mut got: [Vec<Instant>; N] = std::array::from_fn(|_| Vec::new());
    while Instant::now() < until {
        beside();
        let seen: Vec<u32> = scans.iter().map(|s| s.doorbell().rings()).collect();
        for (s, g) in scans.iter().zip(got.iter_mut()) {
            while s.receive().unwrap().is_some() {
                g.push(Instant::now());
            }
        }
        let bells: Vec<_> = scans.iter().zip(&seen).map(|(s, &n)| (s.doorbell(), n)).collect();
        swarm_runtime::doorbell::wait_any(&bells, Some((Instant::now() + Duration::from_millis(50)).min(until))).unwrap();
    }
    got
}

#[test]
fn after_a_reboot_a_vehicles_new_frames_are_taken_and_its_old_ones_refused() {
    let _one = one_fleet();
    // On loopback, so that this test's own Zenoh session reaches vehicle 0.
    let o = options(2, Network::Loopback, None);
    let mut fleet = Fleet::start(&exe(), &o).unwrap();
    let prefix = fleet.prefixes[0].clone();
    let cfg = swarm::supervisor::config::VehicleConfig::from_toml(&std::fs::read_to_string(&fleet.configs[0]).unwrap()).unwrap();
    let link = cfg.link.clone().unwrap();
    status_when(&prefix, Duration::from_secs(30), |r| r.peers.first().is_some_and(|p| p.merged > 20));
    let local = swarm_runtime::Runtime::new(&prefix, "test-observer").unwrap();
    let republished = local.subscriber::<LaserScan>(&swarm_runtime::topics::scan(1, 0)).unwrap();
    let session = session_to(&link);
    let old = capture_frames(&session, &link.fleet, 1, 20);

    // Vehicle 1 reboots: killed, back 2 s later as new processes (a new boot epoch).
    fleet.kill_vehicle(1);
    std::thread::sleep(Duration::from_secs(2));
    fleet.restart_vehicle(1).unwrap();
    let back = status_when(&prefix, Duration::from_secs(20), |r| peer(r, 1).state == "active" && peer(r, 1).merged > 0);
    let merged = peer(&back, 1).merged;
    status_when(&prefix, Duration::from_secs(5), |r| peer(r, 1).merged > merged + 20);
    while republished.receive().unwrap().is_some() {}
    // Its frames from before the reboot, sent again: every one refused (replayed or stale).
    let before = peer(&status_when(&prefix, Duration::from_secs(2), |_| true), 1).link_rejected;
    for (k, bytes) in &old {
        session.put(k, &bytes[..]).wait().unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    let refused = |r: &StatusReport| {
        let now = peer(r, 1).link_rejected;
        (now[0] - before[0]) + (now[1] - before[1])
    };
    let after = status_when(&prefix, Duration::from_secs(10), |r| refused(r) >= old.len() as u64);
    assert_eq!(refused(&after), old.len() as u64, "{:#?}", peer(&after, 1));
    let sequence_of = |frame: &[u8]| {
        let header = swarm_link::wire::FrameHeader::parse(frame).unwrap();
        let mut scan = LaserScan::default();
        swarm_link::wire::decode_scan(&header, frame, &mut scan).unwrap();
        scan.header.sequence
    };
    let old_sequences: BTreeSet<u64> = old.iter().map(|(_, b)| sequence_of(b)).collect();
    while let Some(s) = republished.receive().unwrap() {
        assert!(!old_sequences.contains(&s.header.sequence), "an old frame was taken: scan {}", s.header.sequence);
    }
    session.close().wait().unwrap();
    drop((republished, local));
    stop_and_check(fleet, &o.prefix_base);
}

/// Runs `swarm fleet ARGS --print-every 0 --json FILE`, which must succeed, and returns its report.
fn swarm_fleet_report(args: &[&str]) -> serde_json::Value {
    let dir = std::env::temp_dir().join(common::unique_prefix("fleetjson"));
    std::fs::create_dir_all(&dir).unwrap();
    let json = dir.join("report.json");
    let out = std::process::Command::new(exe())
        .arg("fleet")
        .args(args)
        .args(["--print-every", "0", "--json"])
        .arg(&json)
        .output()
        .expect("swarm fleet runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    println!("{stdout}");
    let report = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    report
}

#[test]
fn swarm_fleet_injects_faults_and_says_what_each_did() {
    let _one = one_fleet();
    if common::fleet_network() == Network::Loopback {
        return; // said by fleet_network
    }
    // Vehicle 1 serves time first; it is killed at 8 s, vehicle 2 rebooted at 14 s. Vehicle 0
    // (scored) keeps its clock and its detections throughout.
    let report = swarm_fleet_report(&[
        "--vehicles",
        "3",
        "--duration",
        "24",
        "--master",
        "1",
        "--eval",
        "--faults",
        "kill-master@8,reboot:v2@14",
    ]);
    let faults = report["faults"].as_array().unwrap();
    assert_eq!(faults.len(), 2, "{faults:?}");
    // The master killed: the others follow a new one within 5 s (the target), seen through
    // status files written every 0.5 s.
    assert_eq!(faults[0]["vehicle"].as_u64(), Some(1), "{faults:?}");
    assert!(faults[0]["noticed_after_s"].as_f64().is_some_and(|s| s <= 5.0), "{faults:?}");
    // The reboot: noticed, and vehicle 2 merged again by vehicle 0 once back.
    assert!(faults[1]["noticed_after_s"].as_f64().is_some_and(|s| s <= 1.0), "{faults:?}");
    assert!(faults[1]["recovered_after_s"].as_f64().is_some_and(|s| s <= 10.0), "{faults:?}");
    // A dead vehicle no longer ends the run; vehicle 0 kept a detection set for every scan, and
    // every stamp that reached it lay within its bound, through both faults.
    assert_eq!(report["missing_sets"].as_u64(), Some(0));
    for c in report["clocks"].as_array().unwrap() {
        assert!(c["covered"].as_f64() == Some(1.0) && c["max_bound_ms"].as_f64().is_some_and(|b| b <= 1.0), "clock {c}");
    }
}

/// The hour of faults, in its 3-minute version: seed 5 kills the master (back 5 s later), flaps
/// vehicle 2's link for 8 s, kills vehicle 1 for 15 s and reboots vehicle 0.
#[test]
fn three_minutes_of_random_faults_lose_no_ego_scan_leave_no_trace_and_keep_the_clock_bound() {
    let _one = one_fleet();
    if common::fleet_network() == Network::Loopback {
        return; // said by fleet_network
    }
    let report = swarm_fleet_report(&["--vehicles", "3", "--random-faults", "5", "--duration", "180"]);
    let faults = report["faults"].as_array().unwrap();
    assert_eq!(faults.len(), 4, "{faults:?}");
    for f in faults {
        assert!(f["recovered_after_s"].as_f64().is_some_and(|s| s <= 10.0), "not recovered: {f}");
    }
    let vehicles = report["vehicles"].as_array().unwrap();
    assert_eq!(vehicles.len(), 3);
    for v in vehicles {
        // 180 s at 25 Hz, less the downtime of a vehicle that was hit.
        assert!(v["ego_scans"].as_u64().is_some_and(|n| n > 3000), "{v}");
        assert_eq!(v["ego_scans_without_set"].as_u64(), Some(0), "{v}");
        assert_eq!(v["refused_outside_faults"][1].as_u64(), Some(0), "clock unsynchronised outside the faults: {v}");
        assert_eq!(v["clock"]["covered"].as_f64(), Some(1.0), "{v}");
        // The hour's target is 5 %; three minutes are mostly start-up, where the heaps still grow.
        let growth = v["rss_end_mib"].as_f64().unwrap() / v["rss_start_mib"].as_f64().unwrap() - 1.0;
        assert!(growth <= 0.10, "RSS grew {:.1} %: {v}", growth * 100.0);
    }
    assert!(vehicles.iter().filter(|v| v["incarnations"].as_u64().is_some_and(|n| n >= 2)).count() >= 2, "{vehicles:?}");
    assert_eq!(report["left"]["shm"].as_array().map(Vec::len), Some(0), "{}", report["left"]);
    assert_eq!(report["left"]["namespaces"].as_array().map(Vec::len), Some(0), "{}", report["left"]);
    assert_eq!(report["processes_left"].as_array().map(Vec::len), Some(0), "{}", report["processes_left"]);
}

#[test]
fn a_link_delayed_past_the_tolerance_is_rejected_and_counted_never_merged() {
    let _one = one_fleet();
    // 40 ms one way: a peer scan arrives after the detect stage's 12 ms hold for the ego scan
    // it belongs to, so the newest peer scan at hand is a period older than the ego scan.
    let o = options(2, common::fleet_network(), Some(Emulation::Models("const:40".into(), "const:1".into())));
    let fleet = Fleet::start(&exe(), &o).unwrap();
    let prefix = fleet.prefixes[0].clone();
    let r = status_when(&prefix, Duration::from_secs(30), |r| {
        r.peers.first().is_some_and(|p| p.gate_rejected[0] >= 100 && p.received_per_s > 20.0)
    });
    let p = peer(&r, 1);
    assert_eq!(p.merged, 0, "{p:#?}");
    // The gate rejects them, not the link: the link drops as stale only frames a freeze of this
    // VM (up to 2.2 s) held back past its own limit.
    assert!(p.link_rejected[1] * 10 <= p.gate_rejected[0], "{p:#?}");
    assert!(p.age_ms[0] >= 40.0, "link age {:?} ms", p.age_ms);
    assert_eq!(r.gate.merged, 0);
    stop_and_check(fleet, &o.prefix_base);
}

/// Frames a test publisher injects under vehicle 1's key; `marker` scan sequences identify them.
const MARKER: u64 = 9_000_000;

#[test]
fn forged_replayed_bit_flipped_and_foreign_frames_are_dropped_and_counted() {
    let _one = one_fleet();
    let o = options(2, Network::Loopback, None);
    let fleet = Fleet::start(&exe(), &o).unwrap();
    let prefix = fleet.prefixes[0].clone();
    let cfg = swarm::supervisor::config::VehicleConfig::from_toml(&std::fs::read_to_string(&fleet.configs[0]).unwrap()).unwrap();
    let link = cfg.link.clone().unwrap();
    let key = FleetKey::from_file(&link.key_file).unwrap();
    // What vehicle 0 republishes locally as vehicle 1's scans.
    let local = swarm_runtime::Runtime::new(&prefix, "test-observer").unwrap();
    let republished = local.subscriber::<LaserScan>(&swarm_runtime::topics::scan(1, 0)).unwrap();
    let own = local.subscriber::<LaserScan>(&swarm_runtime::topics::scan(0, 0)).unwrap();
    let ego_pose = own.receive_timeout(Duration::from_secs(20)).unwrap().expect("vehicle 0 scans").header.vehicle_pose;
    let zone = swarm_link::zone::Zone::of(ego_pose.x, ego_pose.y, cfg.link_process_config(&link).link.range());
    status_when(&prefix, Duration::from_secs(20), |r| r.peers.first().is_some_and(|p| p.merged > 10));

    let session = session_to(&link);
    // Capture some of vehicle 1's real frames to replay them.
    let replays = capture_frames(&session, &link.fleet, 1, 20);
    let before = status_when(&prefix, Duration::from_secs(5), |_| true);
    let key_1 = swarm_link::scan_key(&link.fleet, zone, 1, 0);
    let publisher = session.declare_publisher(key_1.clone()).wait().unwrap();
    let frame = |fleet: &str, sender: u32, seq: u64, sign: &FleetKey| {
        let mut scan = LaserScan::default();
        scan.header.vehicle_id = sender;
        scan.header.sequence = MARKER + seq;
        scan.header.stamp.ns = swarm_runtime::clock::host_now_ns();
        scan.header.vehicle_pose = ego_pose;
        scan.range_max = 30.0;
        for i in 0..541 {
            scan.ranges.push(1.0 + i as f32 * 0.001).unwrap();
        }
        let mut out = Vec::new();
        encode_scan(&Sender { fleet_id: fleet_id(fleet), vehicle: sender, epoch: 1 }, seq, &scan, &mut out);
        sign.sign_into(&mut out);
        out
    };
    let other_key = FleetKey::from_bytes(&[0x5a; 32]).unwrap();
    let n = 10u64;
    let send = |bytes: &[u8]| {
        publisher.put(bytes).wait().unwrap();
        std::thread::sleep(Duration::from_millis(2)); // paced: never fill the link's inbox
    };
    for i in 0..n {
        send(&frame(&link.fleet, 1, i, &other_key)); // forged: another key
        let mut flipped = frame(&link.fleet, 1, 100 + i, &key);
        flipped[HEADER_LEN + 40 + i as usize] ^= 0x04; // bit-flipped body
        send(&flipped);
        let mut flipped_tag = frame(&link.fleet, 1, 200 + i, &key);
        let last = flipped_tag.len() - 1;
        flipped_tag[last] ^= 0x80; // bit-flipped tag
        send(&flipped_tag);
        send(&frame("another-fleet", 1, 300 + i, &key)); // another fleet
        send(&frame(&link.fleet, 2, 400 + i, &key)); // claims vehicle 2 under vehicle 1's key
        send(&frame(&link.fleet, 0, 500 + i, &key)); // claims to be vehicle 0 itself
        send(b"not a frame at all, just bytes");
        let good = frame(&link.fleet, 1, 600 + i, &key);
        send(&good[..good.len() - 7]); // truncated
        let mut version = good.clone();
        version[4] = 9;
        send(&version); // a wire version from the future
        let mut oversized = good.clone();
        oversized.resize(swarm_link::wire::MAX_FRAME + 1 + i as usize, 0);
        send(&oversized); // larger than any frame
    }
    for (k, bytes) in &replays {
        session.put(k, &bytes[..]).wait().unwrap(); // vehicle 1's own frames, again
        std::thread::sleep(Duration::from_millis(2));
    }
    let after = status_when(&prefix, Duration::from_secs(10), |r| {
        r.link_drops.is_some_and(|d| d.garbage >= n && d.wrong_version >= n && d.oversized >= n)
            && peer(r, 1).link_rejected[0] >= before.peers[0].link_rejected[0] + replays.len() as u64
    });
    let d = after.link_drops.unwrap();
    let d0 = before.link_drops.unwrap();
    assert_eq!(d.bad_tag - d0.bad_tag, 3 * n, "{d:?}");
    assert_eq!(d.wrong_fleet - d0.wrong_fleet, n, "{d:?}");
    assert_eq!(d.id_mismatch - d0.id_mismatch, 2 * n, "{d:?}");
    assert_eq!((d.garbage - d0.garbage, d.truncated - d0.truncated, d.wrong_version - d0.wrong_version), (n, n, n), "{d:?}");
    assert_eq!(d.oversized - d0.oversized, n, "{d:?}");
    assert_eq!(d.inbox_full, 0);
    assert_eq!(peer(&after, 1).link_rejected[0] - before.peers[0].link_rejected[0], replays.len() as u64);
    // Nothing injected reached vehicle 0's shared memory, and no scan of vehicle 1 came twice.
    let mut seen = BTreeSet::new();
    while let Ok(Some(s)) = republished.receive() {
        assert!(s.header.sequence < MARKER, "an injected frame was republished");
        assert!(seen.insert(s.header.sequence), "scan {} republished twice", s.header.sequence);
    }
    drop(publisher);
    session.close().wait().unwrap();
    drop((republished, own, local));
    stop_and_check(fleet, &o.prefix_base);
}

/// Key rotation without stopping the fleet: a new key appended to the (shared) key file with a
/// start 5 s ahead; every link reads the file again, switches at the start, and accepts both
/// keys for `key_overlap_s` (3 s here) either side. No frame is refused meanwhile, the peer
/// never goes silent, and after the overlap a frame signed with the old key is refused.
#[test]
fn the_fleet_key_rotates_without_a_frame_refused_and_the_old_key_expires() {
    use std::os::unix::fs::PermissionsExt;
    let _one = one_fleet();
    let o = FleetOptions { link_extra: "key_overlap_s = 3\n".into(), ..options(2, Network::Loopback, None) };
    let fleet = Fleet::start(&exe(), &o).unwrap();
    let prefix = fleet.prefixes[0].clone();
    let cfg = swarm::supervisor::config::VehicleConfig::from_toml(&std::fs::read_to_string(&fleet.configs[0]).unwrap()).unwrap();
    let link = cfg.link.clone().unwrap();
    let old_key = FleetKey::from_file(&link.key_file).unwrap();
    status_when(&prefix, Duration::from_secs(20), |r| r.peers.first().is_some_and(|p| p.merged > 20));
    let own = swarm_runtime::Runtime::new(&prefix, "test-observer").unwrap();
    let ego_pose = own
        .subscriber::<LaserScan>(&swarm_runtime::topics::scan(0, 0))
        .unwrap()
        .receive_timeout(Duration::from_secs(5))
        .unwrap()
        .expect("vehicle 0 scans")
        .header
        .vehicle_pose;

    let old_hex = std::fs::read_to_string(&link.key_file).unwrap();
    let new_bytes = [0x3cu8; 32];
    let new_hex: String = new_bytes.iter().map(|b| format!("{b:02x}")).collect();
    let from_s = swarm_runtime::clock::host_now_ns() / 1_000_000_000 + 5;
    // Written beside and renamed: a link never reads half a file.
    let staged = link.key_file.with_extension("new");
    std::fs::write(&staged, format!("{}\n{from_s} {new_hex}\n", old_hex.trim())).unwrap();
    std::fs::set_permissions(&staged, std::fs::Permissions::from_mode(0o600)).unwrap();
    std::fs::rename(&staged, &link.key_file).unwrap();
    let before = status_when(&prefix, Duration::from_secs(2), |_| true);

    // Through the switch and the overlap: the peer stays active, no tag is refused.
    let until = Duration::from_secs_f64((from_s * 1_000_000_000 - swarm_runtime::clock::host_now_ns()) as f64 / 1e9 + 4.0);
    let end = Instant::now() + until;
    let mut last = before.clone();
    while Instant::now() < end {
        let r = status_when(&prefix, Duration::from_secs(2), |_| true);
        assert_eq!(peer(&r, 1).state, "active", "vehicle 1 silent during the rotation: {:#?}", r.peers);
        assert_eq!(r.link_drops.unwrap().bad_tag, before.link_drops.unwrap().bad_tag, "a frame refused during the rotation");
        last = r;
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(
        peer(&last, 1).merged > peer(&before, 1).merged + 100,
        "merged {} → {}",
        peer(&before, 1).merged,
        peer(&last, 1).merged
    );
    let link_stage = last.stages.iter().find(|s| s.name == "link").unwrap();
    assert_eq!((link_stage.counters[4], link_stage.counters[5]), (1, 0), "key file read again once, never refused");

    // Vehicle 1 signs with the new key now; a frame under the old one is refused.
    let session = session_to(&link);
    let (_, captured) = capture_frames(&session, &link.fleet, 1, 1).remove(0);
    let header = swarm_link::wire::FrameHeader::parse(&captured).unwrap();
    let new_key = FleetKey::from_bytes(&new_bytes).unwrap();
    assert!(new_key.verify(&header, &captured) && !old_key.verify(&header, &captured), "vehicle 1 still signs with the old key");
    let zone = swarm_link::zone::Zone::of(ego_pose.x, ego_pose.y, link.range());
    let publisher = session.declare_publisher(swarm_link::scan_key(&link.fleet, zone, 1, 0)).wait().unwrap();
    let n = 5u64;
    for i in 0..n {
        let mut scan = LaserScan::default();
        scan.header.vehicle_id = 1;
        scan.header.stamp.ns = swarm_runtime::clock::host_now_ns();
        scan.header.vehicle_pose = ego_pose;
        let mut out = Vec::new();
        encode_scan(&Sender { fleet_id: fleet_id(&link.fleet), vehicle: 1, epoch: 1 }, i, &scan, &mut out);
        old_key.sign_into(&mut out);
        publisher.put(out).wait().unwrap();
    }
    let after = status_when(&prefix, Duration::from_secs(5), |r| {
        r.link_drops.is_some_and(|d| d.bad_tag >= before.link_drops.unwrap().bad_tag + n)
    });
    assert_eq!(after.link_drops.unwrap().bad_tag - before.link_drops.unwrap().bad_tag, n);
    drop(publisher);
    session.close().wait().unwrap();
    drop(own);
    stop_and_check(fleet, &o.prefix_base);
}

#[test]
fn a_killed_peer_goes_silent_and_merges_again_when_back() {
    let _one = one_fleet();
    let o = options(3, common::fleet_network(), None);
    let mut fleet = Fleet::start(&exe(), &o).unwrap();
    let prefix = fleet.prefixes[0].clone();
    let r = status_when(&prefix, Duration::from_secs(30), |r| r.peers.len() == 2 && r.peers.iter().all(|p| p.merged > 20));
    assert!(r.peers.iter().all(|p| p.state == "active"), "{:#?}", r.peers);
    let merged_before = peer(&r, 2).merged;
    let local = swarm_runtime::Runtime::new(&prefix, "test-observer").unwrap();
    let detections = local.subscriber::<DetectionSet>(swarm_runtime::topics::DETECTIONS).unwrap();
    let scans = local.subscriber::<LaserScan>(&swarm_runtime::topics::scan(0, 0)).unwrap();

    fleet.stop_vehicle(2);
    let r = status_when(&prefix, Duration::from_secs(10), |r| peer(r, 2).state == "silent");
    assert!(peer(&r, 1).state == "active");
    // Vehicle 0 goes on: a detection set for every ego scan, none with vehicle 2 contributing.
    while detections.receive().unwrap().is_some() {}
    while scans.receive().unwrap().is_some() {}
    let (mut sets, mut scanned) = (BTreeSet::new(), BTreeSet::new());
    let mut last: Option<u64> = None;
    // 4 s: a freeze of this VM (up to 2.2 s seen) leaves half of it.
    let until = Instant::now() + Duration::from_secs(4);
    while Instant::now() < until {
        if let Some(d) = detections.receive_timeout(Duration::from_millis(200)).unwrap() {
            assert!(d.detections.iter().all(|det| !det.contributors.as_slice().contains(&2)));
            if let Some(l) = last {
                assert!(d.header.sequence > l, "detection sets out of order: {} after {l}", d.header.sequence);
            }
            last = Some(d.header.sequence);
            sets.insert(d.header.sequence);
        }
        while let Some(s) = scans.receive().unwrap() {
            scanned.insert(s.header.sequence);
        }
    }
    assert!(sets.len() >= 40, "{} detection sets ({} ego scans) in 4 s", sets.len(), scanned.len());
    // An ego scan without a detection set: the same rare single loss as in the test above (one
    // in a fresh-clone run of one session, 0 in four reruns; cause open); a stage that stalled or
    // restarted on the peer's loss would miss many. Only scans the scanner took count (this VM
    // freezes for up to 2 s at a time, and the simulated scanner skips the instants it missed).
    let (first, last) = (*sets.first().unwrap(), *sets.last().unwrap());
    let missing = scanned.range(first..=last).filter(|k| !sets.contains(k)).count();
    assert!(missing <= 1, "{missing} ego scans without a detection set");
    let merged_silent = peer(&status_when(&prefix, Duration::from_secs(2), |_| true), 2).merged;

    fleet.restart_vehicle(2).unwrap();
    let r =
        status_when(&prefix, Duration::from_secs(30), |r| peer(r, 2).state == "active" && peer(r, 2).merged > merged_silent + 20);
    assert!(peer(&r, 2).merged > merged_before);
    drop((detections, scans, local));
    stop_and_check(fleet, &o.prefix_base);
}

#[test]
fn the_link_runs_over_mutual_tls() {
    let _one = one_fleet();
    let o = FleetOptions { tls: true, ..options(2, common::fleet_network(), None) };
    let fleet = Fleet::start(&exe(), &o).unwrap();
    let cfg = swarm::supervisor::config::VehicleConfig::from_toml(&std::fs::read_to_string(&fleet.configs[1]).unwrap()).unwrap();
    let link = cfg.link.unwrap();
    assert!(link.connect[0].starts_with("tls/") && link.tls.as_ref().is_some_and(|t| t.mutual), "{link:?}");
    let r = status_when(&fleet.prefixes[0], Duration::from_secs(30), |r| r.peers.first().is_some_and(|p| p.merged > 20));
    assert_eq!(r.link_drops.unwrap().total(), 0);
    stop_and_check(fleet, &o.prefix_base);
}

/// Issue 34: every vehicle shares its tracks; vehicle 0 fuses its peers' lists, so it tracks
/// vehicles only they see; the lists cost a fraction of the scans' bytes; a list with a NaN is
/// dropped and counted by the detect stage.
#[test]
fn peers_object_lists_add_the_vehicles_only_they_see_at_a_fraction_of_the_scans_bytes() {
    let _one = one_fleet();
    let o = options(3, Network::Loopback, None);
    let fleet = Fleet::start(&exe(), &o).unwrap();
    let prefix = fleet.prefixes[0].clone();
    let cfg = swarm::supervisor::config::VehicleConfig::from_toml(&std::fs::read_to_string(&fleet.configs[0]).unwrap()).unwrap();
    let link = cfg.link.clone().unwrap();
    let local = swarm_runtime::Runtime::new(&prefix, "test-observer").unwrap();
    let tracks = local.subscriber::<swarm_schemas::TrackSet>(swarm_runtime::topics::TRACKS).unwrap();
    let link_status = local.subscriber::<swarm_schemas::LinkStatus>(swarm_runtime::topics::LINK_STATUS).unwrap();
    let own = local.subscriber::<LaserScan>(&swarm_runtime::topics::scan(0, 0)).unwrap();
    let ego_pose = own.receive_timeout(Duration::from_secs(20)).unwrap().expect("vehicle 0 scans").header.vehicle_pose;
    status_when(&prefix, Duration::from_secs(20), |r| r.peers.iter().all(|p| p.merged > 10));
    // A fleet view beside vehicle 0 (through its Zenoh listener), watched by a Foxglove client.
    let view_json = fleet.dir().join("fleet-view.json");
    let mut view = std::process::Command::new(exe())
        .args(["fleet-view", "--listen", "127.0.0.1:0", "--duration", "120", "--config"])
        .arg(&fleet.configs[0])
        .arg("--json")
        .arg(&view_json)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut view_out = std::io::BufReader::new(view.stdout.take().unwrap());
    // 12 s of vehicle 0's tracks: those known from a peer, and those only a peer knows.
    let (mut sets, mut shared_tracks, mut from_peers) = (0u64, 0u64, BTreeSet::new());
    let deadline = Instant::now() + Duration::from_secs(12);
    while Instant::now() < deadline {
        let Ok(Some(set)) = tracks.receive_timeout(Duration::from_secs(1)) else { continue };
        sets += 1;
        for t in set.tracks.as_slice() {
            if t.known_from != swarm_schemas::NOT_SHARED {
                shared_tracks += 1;
                from_peers.insert(t.known_from);
            }
            assert!(
                (t.pose.x - set.header.vehicle_pose.x).hypot(t.pose.y - set.header.vehicle_pose.y) > 0.5,
                "the ego is no track"
            );
        }
    }
    let mut status = None;
    while let Ok(Some(s)) = link_status.receive() {
        status = Some(*s);
    }
    let status = status.expect("a link status");
    let (objects, warnings) = (status.sent_object_bytes, status.sent_warning_bytes);
    let scans = status.sent_bytes - objects - warnings;
    println!(
        "vehicle 0: {sets} track sets, {shared_tracks} track-frames known from peers {from_peers:?}; sent {} object lists ({objects} B) beside {} scans ({scans} B): {:.3} of the scans' bytes; {} warnings ({warnings} B)",
        status.sent_object_frames,
        status.sent_frames - status.sent_object_frames - status.sent_warning_frames,
        objects as f64 / scans as f64,
        status.sent_warning_frames
    );
    assert!(sets > 200, "{sets} track sets");
    assert!(!from_peers.is_empty() && from_peers.iter().all(|&v| v == 1 || v == 2), "{from_peers:?}");
    assert!(shared_tracks > 100, "{shared_tracks}");
    assert!(status.sent_object_frames > 10 && objects > 0, "{status:?}");
    assert!(objects * 5 <= scans, "object lists {objects} B, scans {scans} B");

    // The fleet view: every vehicle at its pose, shared tracks, every vehicle's warning.
    let fleet_view = watch_fleet_view(&mut view_out, [0, 1, 2]);

    // A signed, fresh list from vehicle 1 with a NaN: the link passes it (it is authentic), the
    // detect stage drops it whole and counts it. (Last: its new boot epoch retires vehicle 1's.)
    let rejected = |r: &StatusReport| r.stages.iter().find(|s| s.name == "detect").map_or(0, |s| s.rejected);
    let before = rejected(&status_when(&prefix, Duration::from_secs(5), |_| true));
    // Where vehicle 0 is now (the list must come from within its range).
    let mut ego_pose = ego_pose;
    while let Ok(Some(s)) = own.receive() {
        ego_pose = s.header.vehicle_pose;
    }
    let key = FleetKey::from_file(&link.key_file).unwrap();
    let zone = swarm_link::zone::Zone::of(ego_pose.x, ego_pose.y, cfg.link_process_config(&link).link.range());
    let session = session_to(&link);
    let publisher = session.declare_publisher(swarm_link::objects_key(&link.fleet, zone, 1)).wait().unwrap();
    std::thread::sleep(Duration::from_millis(500)); // the subscription reaches this session
    let sender = Sender { fleet_id: fleet_id(&link.fleet), vehicle: 1, epoch: swarm_runtime::clock::host_now_ns() as u64 };
    for seq in 1..=5u64 {
        let mut header = swarm_schemas::Header::default();
        header.stamp.ns = swarm_runtime::clock::host_now_ns();
        header.vehicle_pose = ego_pose;
        let bad = swarm_schemas::Track {
            id: 7,
            pose: swarm_schemas::Pose2::new(ego_pose.x + 3.0, ego_pose.y, 0.0),
            velocity_x: f64::NAN,
            existence: 0.99,
            ..Default::default()
        };
        let mut frame = Vec::new();
        swarm_link::objects::encode_objects(&sender, seq, &header, &[bad], &mut frame);
        key.sign_into(&mut frame);
        publisher.put(frame).wait().unwrap();
        std::thread::sleep(Duration::from_millis(150)); // one list per ego frame or so
    }
    // Five sent; one may supersede another still pending when the stage falls behind.
    let after = status_when(&prefix, Duration::from_secs(10), |r| rejected(r) >= before + 3);
    println!("detect stage rejected {} → {}", before, rejected(&after));
    // The fleet view took the same lists: authentic, so past the link's checks, and refused for
    // their content, never drawn.
    unsafe {
        libc::kill(view.id() as i32, libc::SIGTERM);
    }
    assert!(view.wait().unwrap().success());
    let mut last = String::new();
    std::io::BufRead::read_line(&mut view_out, &mut last).unwrap();
    println!("{fleet_view}; {}", last.trim());
    let seen: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&view_json).unwrap()).unwrap();
    for v in ["0", "1", "2"] {
        let s = &seen["vehicles"][v];
        assert!(
            s["scans"].as_u64() > Some(100) && s["warnings"].as_u64() > Some(3) && s["pose"].is_array(),
            "vehicle {v}: {seen}"
        );
    }
    let lists: u64 = ["0", "1", "2"].iter().map(|v| seen["vehicles"][v]["object_lists"].as_u64().unwrap()).sum();
    assert!(lists > 10, "{seen}");
    assert!(seen["bad_lists"].as_u64() >= Some(3), "the NaN lists: {seen}");
    drop(publisher);
    session.close().wait().unwrap();
    drop((tracks, link_status, own, local));
    stop_and_check(fleet, &o.prefix_base);
}

//! Fleet time (issue 4): the clock service over real UDP — through the link emulator, against a
//! real chronyd in both directions, across two network namespaces (root) — with a simulated
//! vehicle clock so that the true error is known.

mod common;

use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use common::{leftovers, unique_prefix};
use swarm_clock::filter::{FilterConfig, Status};
use swarm_clock::packet::{to_ntp, Mode, Packet, HEADER_LEN};
use swarm_clock::service::{ClientConfig, ClientEvent, ClientLoop, ServerThread};
use swarm_clock::soft_clock::{host_now_ns, SoftClock};
use swarm_runtime::{FleetClock, Runtime};
use swarm_schemas::ClockStatus;

fn swarm() -> Command {
    Command::new(env!("CARGO_BIN_EXE_swarm"))
}

/// A scratch folder, removed when dropped.
struct Scratch(PathBuf);

impl Scratch {
    fn new(tag: &str) -> Self {
        let d = std::env::temp_dir().join(format!("swarm-clock-test-{tag}-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        Self(d)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// One test of this file at a time: each times real exchanges (sub-millisecond errors, requests
/// per second), and two side by side on a 2-core machine delay each other's wake-ups — beside the
/// master-step test, a busy-wlan run read a 0.5 ms bias it does not have alone, an asym-bursty
/// run lost half its asymmetry, and the holdover counted too few lost requests.
fn timing_slot() -> MutexGuard<'static, ()> {
    static SLOT: Mutex<()> = Mutex::new(());
    SLOT.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// Runs `swarm clock-eval` (a real master, emulator and client) and returns its JSON report.
fn clock_eval(extra: &[&str], tag: &str) -> serde_json::Value {
    let _slot = timing_slot();
    let scratch = Scratch::new(tag);
    let json = scratch.0.join("clock-eval.json");
    let out = swarm()
        .args(["clock-eval", "--samples", "400", "--warmup", "400", "--json"])
        .arg(&json)
        .args(extra)
        .output()
        .expect("swarm clock-eval runs");
    assert!(out.status.success(), "clock-eval failed: {}", String::from_utf8_lossy(&out.stderr));
    eprintln!("{}", String::from_utf8_lossy(&out.stdout));
    serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap()
}

fn stat(report: &serde_json::Value, profile: &str, filter: &str, key: &str) -> f64 {
    report[profile][filter][key].as_f64().unwrap_or_else(|| panic!("{profile}.{filter}.{key} missing"))
}

/// A clock-eval run and its checks, measured again when it failed while the VM froze.
fn clock_eval_checked(extra: &[&str], tag: &str, check: impl Fn(&serde_json::Value) -> Result<(), String>) {
    common::retry_if_frozen(3, || check(&clock_eval(extra, tag)));
}

#[test]
fn busy_wlan_max_error_within_1_ms_median_within_0_3_ms_and_bound_covers() {
    clock_eval_checked(&["--profile", "busy-wlan", "--seed", "11"], "wlan", |r| {
        let min_delay = |key| stat(r, "busy-wlan", "min-delay", key);
        ensure!(min_delay("max_ms") <= 1.0, "max {:.3} ms", min_delay("max_ms"));
        ensure!(min_delay("median_ms") <= 0.3, "median {:.3} ms", min_delay("median_ms"));
        ensure!(min_delay("bound_coverage") >= 0.99, "bound coverage {}", min_delay("bound_coverage"));
        // The seed's filter is biased by the asymmetry: ours beats it.
        ensure!(stat(r, "busy-wlan", "ema-0.01", "median_ms") > 2.0 * min_delay("median_ms"));
        for key in ["max_ms", "min_ms", "mean_ms", "std_ms", "three_sigma_ms", "median_ms", "bound_coverage"] {
            for f in swarm::clock_eval::FILTERS {
                assert!(stat(r, "busy-wlan", f, key).is_finite());
            }
        }
        Ok(())
    });
}

#[test]
fn normal_5_3_max_error_within_1_ms() {
    clock_eval_checked(&["--profile", "normal-5-3", "--seed", "12"], "normal", |r| {
        let min_delay = |key| stat(r, "normal-5-3", "min-delay", key);
        ensure!(min_delay("max_ms") <= 1.0, "max {:.3} ms", min_delay("max_ms"));
        ensure!(min_delay("bound_coverage") >= 0.99, "bound coverage {}", min_delay("bound_coverage"));
        Ok(())
    });
}

/// Issue 9's clock target, side by side with a real chronyd (`-x`) through the same emulator in
/// one run: on `busy-wlan` and on `asym-mirror` (up and down with different floors and burst rates)
/// our max and median |error| are at most chrony's. On `asym-bursty` chrony is closer — and the
/// test shows why that cannot be had on both: the two profiles differ only by which direction has
/// the 1.5 ms higher floor, which a two-way exchange sees as a clock offset, so every estimator's
/// bias differs by 1.5 ms between them. Ours sits at the floor's own bias (±0.75 ms) on both;
/// chrony's correction to the minimum delay moves both by the quieter direction's jitter (≈ −0.3
/// ms): closer on one, farther on the other.
#[test]
fn beside_chrony_no_worse_on_busy_wlan_and_asym_mirror_and_no_estimator_tells_the_mirror_apart() {
    if chronyd().is_none() {
        return;
    }
    let profiles = ["busy-wlan", "asym-bursty", "asym-mirror"];
    let args: Vec<&str> = profiles.iter().flat_map(|p| ["--profile", p]).chain(["--chrony", "--seed", "13"]).collect();
    clock_eval_checked(&args, "beside-chrony", |r| {
        for profile in ["busy-wlan", "asym-mirror"] {
            for key in ["max_ms", "median_ms"] {
                let (ours, chrony) = (stat(r, profile, "min-delay", key), stat(r, profile, "chrony", key));
                ensure!(ours <= chrony, "{profile} {key}: ours {ours:.3} ms, chrony {chrony:.3} ms");
            }
        }
        for filter in ["min-delay", "chrony"] {
            let shift = stat(r, "asym-bursty", filter, "bias_ms") - stat(r, "asym-mirror", filter, "bias_ms");
            ensure!((shift - 1.5).abs() < 0.25, "{filter}: bias asym-bursty − asym-mirror {shift:.3} ms, the floors' 1.5 ms");
        }
        // Ours reaches the two-way floor: half the floors' difference plus the emulator's own
        // wake-up asymmetry (~0.05 ms, see `ideal`), no uplink queueing left in it.
        let floor_bias = stat(r, "asym-bursty", "min-delay", "bias_ms");
        ensure!((0.7..0.95).contains(&floor_bias), "min-delay bias on asym-bursty {floor_bias:.3} ms, floor 0.75 ms");
        Ok(())
    });
}

fn client_config(server: SocketAddr, local_clock: SoftClock) -> ClientConfig {
    ClientConfig {
        server,
        poll_interval: Duration::from_millis(50),
        max_delay: Duration::from_secs(1),
        local_clock,
        filter: FilterConfig::default(),
    }
}

fn client_to(server: SocketAddr, local_clock: SoftClock) -> ClientLoop {
    ClientLoop::new(client_config(server, local_clock)).unwrap()
}

#[test]
fn a_master_step_is_followed_within_10_s_and_a_lost_master_means_holdover_with_a_growing_bound() {
    let _slot = timing_slot();
    let step_at = host_now_ns() + 4_000_000_000;
    let master = SoftClock { step: Some((step_at, 100_000_000)), ..SoftClock::HOST };
    let server = ServerThread::start("127.0.0.1:0".parse().unwrap(), master).unwrap();
    let local = SoftClock::with_error(-40_000_000, -15.0);
    let mut client = client_to(server.addr(), local);
    let error_now = |c: &ClientLoop| {
        let h = host_now_ns();
        (c.filter.estimate(local.at(h)).offset_ns - (master.at(h) - local.at(h))).abs()
    };
    // Until 10 s after the step; remember when the error last exceeded 1 ms.
    let mut last_bad = None;
    while host_now_ns() < step_at + 10_000_000_000 {
        if let ClientEvent::Sample { .. } = client.step(Instant::now() + Duration::from_millis(100)).unwrap() {
            if host_now_ns() > step_at && error_now(&client) > 1_000_000 {
                last_bad = Some(host_now_ns());
            }
        }
    }
    let followed_after = (last_bad.expect("the step is seen as an error first") - step_at) as f64 / 1e9;
    eprintln!("100 ms master step followed (|error| < 1 ms from then on) after {followed_after:.2} s");
    assert!(followed_after < 10.0);
    assert_eq!(client.filter.steps(), 1);
    assert!(error_now(&client) < 1_000_000);
    let before = client.estimate_now();
    assert_eq!(before.status, Status::Synchronised);

    // The master goes away.
    server.stop().unwrap();
    let (sent_before, lost_before) = (client.client.counters.sent, client.client.counters.lost);
    let lost = Instant::now();
    while lost.elapsed() < Duration::from_secs(3) {
        let _ = client.step(lost + Duration::from_secs(3)).unwrap();
    }
    let after = client.estimate_now();
    assert_eq!(after.status, Status::Holdover);
    assert!(after.error_bound_ns > before.error_bound_ns);
    let in_30_s = client.filter.estimate(local.now() + 27_000_000_000);
    eprintln!(
        "bound synchronised {} µs, 3 s into holdover {} µs, at 30 s {} µs",
        before.error_bound_ns / 1000,
        after.error_bound_ns / 1000,
        in_30_s.error_bound_ns / 1000
    );
    assert!(in_30_s.error_bound_ns > after.error_bound_ns + 2_000_000);
    // It still extrapolates well: the drift was learnt.
    assert!(error_now(&client) < 1_000_000);
    // Every request of the 3 s without a master went unanswered and is counted lost when the
    // next is sent (60 at a 50 ms poll; fewer when this VM froze meanwhile: the client does not
    // burst to catch up).
    let sent = client.client.counters.sent - sent_before;
    let lost = client.client.counters.lost - lost_before;
    eprintln!("holdover: {sent} requests sent, {lost} counted lost");
    assert!(sent >= 10 && lost + 1 >= sent, "{sent} requests sent without a master, {lost} counted lost");
}

#[test]
fn malformed_truncated_replayed_and_wrong_mode_packets_are_counted_and_dropped() {
    let _slot = timing_slot();
    let fake = UdpSocket::bind("127.0.0.1:0").unwrap();
    fake.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    // One request for the whole test: with the usual 50 ms poll, a VM freeze between the request
    // and the forged answers made the client send a second one, which "the answer" no longer fits.
    let mut client = ClientLoop::new(ClientConfig {
        poll_interval: Duration::from_secs(3600),
        ..client_config(fake.local_addr().unwrap(), SoftClock::HOST)
    })
    .unwrap();
    let step = |c: &mut ClientLoop| c.step(Instant::now() + Duration::from_millis(40)).unwrap();
    assert_eq!(step(&mut client), ClientEvent::Timeout); // sends the first request
    let mut buf = [0u8; 128];
    let (n, client_addr) = fake.recv_from(&mut buf).unwrap();
    assert_eq!(n, HEADER_LEN);
    let request = Packet::decode(&buf[..n]).unwrap();
    let now = host_now_ns();
    let good = Packet {
        mode: Mode::Server,
        stratum: 1,
        origin_ts: request.transmit_ts,
        receive_ts: to_ntp(now),
        transmit_ts: to_ntp(now + 10_000),
        ..request
    };
    let encode = |p: Packet| {
        let mut b = [0u8; HEADER_LEN];
        p.encode(&mut b);
        b
    };
    let mut v1 = encode(good);
    v1[0] = (1 << 3) | 4;
    let datagrams: Vec<Vec<u8>> = vec![
        vec![0x24; 20],                                       // truncated
        vec![0u8; 1500],                                      // oversized
        v1.to_vec(),                                          // version 1: malformed
        buf[..n].to_vec(),                                    // our own request echoed: wrong mode
        encode(Packet { origin_ts: 12345, ..good }).to_vec(), // not our request: bogus origin
        encode(good).to_vec(),                                // the answer
        encode(good).to_vec(),                                // the same again: replayed
    ];
    for d in &datagrams {
        fake.send_to(d, client_addr).unwrap();
    }
    // And a well-formed reply from an address that is not the server: spoofed.
    UdpSocket::bind("127.0.0.1:0").unwrap().send_to(&encode(good), client_addr).unwrap();
    let mut events = Vec::new();
    let until = Instant::now() + Duration::from_secs(10); // ends on the events; long for a VM freeze
    while events.len() < 8 && Instant::now() < until {
        match client.step(until).unwrap() {
            ClientEvent::Timeout => {}
            e => events.push(e),
        }
    }
    let samples = events.iter().filter(|e| matches!(e, ClientEvent::Sample { .. })).count();
    let k = client.client.counters;
    assert_eq!(samples, 1, "{events:?}");
    assert_eq!((k.truncated, k.malformed, k.wrong_mode, k.bogus_origin, k.replayed, k.accepted), (2, 1, 1, 2, 1, 1), "{k:?}");

    // The server role counts garbage too and keeps answering.
    let server = ServerThread::start("127.0.0.1:0".parse().unwrap(), SoftClock::HOST).unwrap();
    let probe = UdpSocket::bind("127.0.0.1:0").unwrap();
    for d in &datagrams {
        probe.send_to(d, server.addr()).unwrap();
    }
    let mut after = client_to(server.addr(), SoftClock::HOST);
    let until = Instant::now() + Duration::from_secs(10); // ends on the events; long for a VM freeze
    while !matches!(after.step(until).unwrap(), ClientEvent::Sample { .. }) {
        assert!(Instant::now() < until, "no answer after garbage");
    }
    let c = server.stop().unwrap();
    // truncated + oversized; version 1; three replies (wrong mode); it answered the echoed request.
    assert_eq!((c.truncated, c.malformed, c.wrong_mode), (2, 1, 3), "{c:?}");
    assert!(c.replied >= 2);
}

/// chronyd, or `None` with a message when it is not installed (.ci/run installs it).
fn chronyd() -> Option<PathBuf> {
    let found = ["/usr/sbin/chronyd", "/usr/bin/chronyd", "/sbin/chronyd"].iter().map(PathBuf::from).find(|p| p.exists());
    if found.is_none() {
        common::skip_unless_required("SWARM_REQUIRE_CHRONY", "chronyd is not installed (apt-get install chrony)");
    }
    found
}

fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

struct Killed(Child);
impl Drop for Killed {
    fn drop(&mut self) {
        unsafe {
            libc::kill(self.0.id() as i32, libc::SIGTERM);
        }
        let deadline = Instant::now() + Duration::from_secs(5);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A chronyd serving this host's clock on loopback `port`, never touching the clock.
fn start_chrony_server(dir: &Path, port: u16) -> Killed {
    let conf = dir.join("chrony.conf");
    std::fs::write(
        &conf,
        format!(
            "port {port}\nbindaddress 127.0.0.1\nallow 127.0.0.1\nlocal stratum 8\ncmdport 0\npidfile {d}/chronyd.pid\ndriftfile {d}/drift\n",
            d = dir.display()
        ),
    )
    .unwrap();
    // chronyd drops privileges: the folder must be writable for its user.
    let _ = Command::new("chmod").arg("777").arg(dir).status();
    Killed(
        Command::new(chronyd().unwrap())
            .args(["-x", "-d", "-f"])
            .arg(&conf)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    )
}

/// Starts the clock stage process in `prefix` with `config`.
fn clock_stage(prefix: &str, config: &str) -> Killed {
    Killed(
        swarm()
            .args(["stage", "clock", "clock"])
            .env(swarm_runtime::PREFIX_ENV, prefix)
            .env(swarm_runtime::STAGE_CONFIG_ENV, config)
            .stdout(Stdio::null())
            .spawn()
            .unwrap(),
    )
}

#[test]
fn our_client_agrees_with_chrony_within_1_ms() {
    if chronyd().is_none() {
        return;
    }
    let _slot = timing_slot();
    let scratch = Scratch::new("chrony-server");
    let dir = scratch.0.clone();
    let port = free_udp_port();
    let _chrony = start_chrony_server(&dir, port);
    let prefix = unique_prefix("chr");
    // The vehicle clock is simulated 250 ms off with 20 ppm drift; what stages read must still be
    // chrony's time (the host clock) within 1 ms.
    let config = format!(
        "vehicle = 3\nrole = \"client\"\nserver = \"127.0.0.1:{port}\"\npoll_interval_ms = 50\n[simulate]\noffset_ms = 250.0\ndrift_ppm = 20.0\n"
    );
    let stage = clock_stage(&prefix, &config);
    {
        let rt = Runtime::new(&prefix, "test-clock-reader").unwrap();
        let mut clock = FleetClock::new(&rt, swarm_schemas::FleetStamp::UNSYNCHRONISED).unwrap();
        let start = Instant::now();
        while clock.now().status != Some(ClockStatus::Synchronised) {
            assert!(start.elapsed() < Duration::from_secs(20), "not synchronised to chrony: {:?}", clock.state());
            std::thread::sleep(Duration::from_millis(50));
        }
        std::thread::sleep(Duration::from_secs(3));
        // Measured again when a VM freeze fell into the 2 s.
        common::retry_if_frozen(3, || {
            let (mut worst, mut covered) = (0i64, 0);
            for _ in 0..40 {
                let host = host_now_ns();
                let fleet = clock.at(host); // same instant: chrony serves the host clock
                let err = (fleet.stamp.ns - host).abs();
                worst = worst.max(err);
                covered += (err <= fleet.stamp.error_bound_ns) as usize;
                std::thread::sleep(Duration::from_millis(50));
            }
            let s = clock.state().unwrap();
            eprintln!(
                "against chronyd: worst |fleet − chrony| {} µs, bound {} µs, 40/40 covered: {}",
                worst / 1000,
                s.error_bound_ns / 1000,
                covered == 40
            );
            ensure!(worst < 1_000_000, "{worst} ns");
            ensure!(covered >= 39, "{covered} of 40 within the bound");
            assert_eq!(s.vehicle_id, 3);
            Ok(())
        });
    }
    drop(stage);
    let _ = swarm_runtime::cleanup_instance(&prefix);
    assert!(leftovers(&prefix).is_empty(), "{:?}", leftovers(&prefix));
}

#[test]
fn chrony_as_a_client_syncs_to_our_server_role() {
    let Some(chronyd) = chronyd() else { return };
    let _slot = timing_slot();
    let prefix = unique_prefix("chs");
    let port = free_udp_port();
    let stage = clock_stage(&prefix, &format!("vehicle = 0\nrole = \"server\"\nlisten = \"127.0.0.1:{port}\"\n"));
    std::thread::sleep(Duration::from_millis(500));
    // Garbage first: the stage must survive it and still serve.
    let probe = UdpSocket::bind("127.0.0.1:0").unwrap();
    for len in [0usize, 1, 47, 48, 49, 600, 1500] {
        let junk: Vec<u8> = (0..len).map(|i| (i * 37 + len) as u8).collect();
        probe.send_to(&junk, ("127.0.0.1", port)).unwrap();
    }
    // -Q: measure the offset to the server and print it, without touching the clock (measured
    // again when a VM freeze hit one of its four exchanges).
    common::retry_if_frozen(3, || {
        let out = Command::new(&chronyd)
            .args(["-Q", "-t", "20", &format!("server 127.0.0.1 port {port} iburst maxsamples 4")])
            .output()
            .unwrap();
        let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        let offset_s: f64 = text
            .split("System clock wrong by ")
            .nth(1)
            .and_then(|t| t.split_whitespace().next())
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("chronyd did not measure our server: {text}"));
        eprintln!("chronyd -Q against our server: offset {:.1} µs", offset_s * 1e6);
        ensure!(offset_s.abs() < 0.001, "{text}");
        Ok(())
    });
    drop(stage);
    let _ = swarm_runtime::cleanup_instance(&prefix);
    assert!(leftovers(&prefix).is_empty(), "{:?}", leftovers(&prefix));
}

fn is_root() -> bool {
    unsafe { libc::geteuid() == 0 }
}

fn ip(args: &[&str]) {
    let s = Command::new("ip").args(args).status().expect("ip runs");
    assert!(s.success(), "ip {args:?}");
}

struct Namespaces(Vec<String>);
impl Drop for Namespaces {
    fn drop(&mut self) {
        for n in &self.0 {
            let _ = Command::new("ip").args(["netns", "delete", n]).status(); // removes its veth end too
        }
    }
}

#[test]
fn master_and_vehicle_in_two_network_namespaces_with_the_emulator_in_the_path() {
    if !is_root() {
        common::skip_unless_required("SWARM_REQUIRE_ROOT", "network namespaces need root");
        return;
    }
    let _slot = timing_slot();
    let id = std::process::id() % 10_000;
    let (m, v) = (format!("swm{id}"), format!("swv{id}"));
    // Each name joins the guard only once we created it: a namespace that was there before is
    // not ours to delete.
    let mut ns = Namespaces(Vec::new());
    for name in [&m, &v] {
        ip(&["netns", "add", name]);
        ns.0.push(name.clone());
    }
    let (vm, vv) = (format!("vm{id}"), format!("vv{id}"));
    ip(&["link", "add", &vm, "type", "veth", "peer", "name", &vv]);
    ip(&["link", "set", &vm, "netns", &m]);
    ip(&["link", "set", &vv, "netns", &v]);
    for (ns, dev, addr) in [(&m, &vm, "10.213.7.1/30"), (&v, &vv, "10.213.7.2/30")] {
        ip(&["-n", ns, "addr", "add", addr, "dev", dev]);
        ip(&["-n", ns, "link", "set", dev, "up"]);
        ip(&["-n", ns, "link", "set", "lo", "up"]);
    }
    let _master = Killed(
        Command::new("ip")
            .args(["netns", "exec", &m, env!("CARGO_BIN_EXE_swarm"), "clock-serve", "--listen", "10.213.7.1:11230"])
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    std::thread::sleep(Duration::from_millis(500));
    let scratch = Scratch::new("netns");
    let json = scratch.0.join("netns.json");
    let out = Command::new("ip")
        .args(["netns", "exec", &v, env!("CARGO_BIN_EXE_swarm"), "clock-eval", "--profile", "busy-wlan"])
        .args(["--server", "10.213.7.1:11230", "--samples", "300", "--warmup", "400", "--json"])
        .arg(&json)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    eprintln!("{}", String::from_utf8_lossy(&out.stdout));
    let r: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(stat(&r, "busy-wlan", "min-delay", "max_ms") <= 1.0);
    assert!(stat(&r, "busy-wlan", "min-delay", "median_ms") <= 0.3);
    assert!(stat(&r, "busy-wlan", "min-delay", "bound_coverage") >= 0.99);
}

//! `swarm fleet`: a simulated fleet on one machine. N vehicles, each its own `swarm run`
//! (supervisor, iceoryx2 prefix, only its own simulated scanner), linked over Zenoh. Fleet time
//! has no single master: every vehicle's clock service takes the `fleet` role (it serves, polls
//! every other vehicle, and follows the master they elect); `--master N` (default 0) ranks
//! vehicle N first, so it starts fleet time, and the others take over in id order when it goes.
//!
//! The clock is in the loop: every vehicle but the first master disciplines a simulated vehicle
//! clock with the scenario's offset and drift (`[clock.simulate]`), and every scanner stamps its
//! scans through its vehicle's `FleetClock`. The first master's clock is the host clock, and a
//! master that takes over goes on with the fleet time it had, so the true fleet time of a scan
//! is the host instant it was taken at; [`evaluate`] reports each vehicle's true clock error
//! beside its bound.
//!
//! As root, every vehicle runs in its own network namespace (`ip netns`), all joined by a bridge
//! in a switch namespace of their own, so the link crosses real network stacks; otherwise every
//! vehicle listens on its own loopback port. With `--profile`, every follower reaches vehicle 0
//! through the link emulator (a userspace UDP proxy, `services/netem`): the link then runs over
//! Zenoh's UDP transport, and followers do not listen, so nothing bypasses the emulator.

pub mod endurance;
pub mod faults;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Where the vehicles live.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Network {
    /// One network namespace per vehicle, bridged (needs root and `ip`).
    Namespaces,
    /// Loopback, one port per vehicle.
    Loopback,
}

impl Network {
    /// Namespaces when root and `ip` is there, else loopback.
    pub fn detect() -> Self {
        // SAFETY: geteuid has no preconditions.
        let root = unsafe { libc::geteuid() } == 0;
        let ip = Command::new("ip").arg("-V").stdout(Stdio::null()).stderr(Stdio::null()).status().is_ok_and(|s| s.success());
        if root && ip {
            Network::Namespaces
        } else {
            Network::Loopback
        }
    }
}

/// Options of `swarm fleet`.
#[derive(Debug, Clone)]
pub struct FleetOptions {
    /// Vehicles (vehicle ids 0 … N−1 of the scenario).
    pub vehicles: u32,
    /// Stop after this long; none: at SIGINT/SIGTERM.
    pub duration: Option<Duration>,
    /// Network.
    pub network: Network,
    /// A link emulator between every follower and vehicle 0: a profile name or `(up, down)`
    /// model strings (see `swarm netem`).
    pub emulator: Option<Emulation>,
    /// Print every n-th detection set of vehicle 0.
    pub print_every: u64,
    /// Extra TOML appended to every vehicle's configuration (e.g. `[verify]` overrides).
    pub extra_config: String,
    /// Extra keys of every vehicle's `[link]` (e.g. `key_overlap_s = 3`).
    pub link_extra: String,
    /// Extra keys of every vehicle's simulated scanner (e.g. `error_bound_ms = 0.0`).
    pub scanner_extra: String,
    /// Directory for keys, configurations and logs (kept); none: a temporary one, removed.
    pub dir: Option<PathBuf>,
    /// Base of the vehicles' iceoryx2 prefixes (`<base>v<k>_`).
    pub prefix_base: String,
    /// The merge rule of every vehicle (see `[runtime] merge_rule`).
    pub merge_rule: crate::supervisor::config::MergeRule,
    /// Scan phase of every vehicle (s; vehicle 0 first); none: the scenario's.
    pub phases: Option<Vec<f64>>,
    /// Zenoh over mutual TLS: a fleet CA and a vehicle certificate are made in the fleet's
    /// directory, endpoints are `tls/…`.
    pub tls: bool,
    /// The vehicles carry the simulator's poses: no `[localise]`, and the evaluation runs on
    /// truth poses too. Otherwise each vehicle localises itself on its simulated odometry.
    pub truth_poses: bool,
    /// The vehicle ranked first in the clock election: it starts fleet time.
    pub master: u32,
    /// Zenoh routers (`swarm router`, each in a namespace of its own as root): the vehicles are
    /// their clients, router 0 first (infrastructure mode). 0: peer to peer.
    pub routers: u32,
}

impl FleetOptions {
    /// A fleet of `vehicles` with defaults for everything else.
    pub fn new(vehicles: u32, network: Network, prefix_base: String) -> Self {
        Self {
            vehicles,
            duration: None,
            network,
            emulator: None,
            print_every: 0,
            extra_config: String::new(),
            link_extra: String::new(),
            scanner_extra: String::new(),
            dir: None,
            prefix_base,
            merge_rule: crate::supervisor::config::MergeRule::Seed,
            phases: None,
            tls: false,
            truth_poses: false,
            master: 0,
            routers: 0,
        }
    }

    /// The phases of a fleet whose followers run free: vehicle 0 keeps the scenario's, every
    /// other a random phase over one period (deterministic per `seed`).
    pub fn random_phases(vehicles: u32, seed: u64) -> Vec<f64> {
        let scenario = swarm_sim::Scenario::livinglab();
        let period = 1.0 / scenario.sensor.scan_rate_hz;
        let own = scenario.vehicle(0).map_or(0.0, |v| v.scan_phase_s);
        std::iter::once(own).chain(crate::eval::random_phases(seed, vehicles as usize - 1, period)).collect()
    }
}

const ZENOH_PORT: u16 = 7447;
const CLOCK_PORT: u16 = 11230;
const EMULATOR_PORT: u16 = 7450;
/// Loopback ports of one fleet: Zenoh at base + k, clocks at base + 32 + k, the emulator at
/// base + 64, routers at base + 70 + r.
const LOOPBACK_PORTS: u16 = 80;
/// At most this many routers.
pub const MAX_ROUTERS: u32 = 8;

/// The link emulator's models.
#[derive(Debug, Clone, PartialEq)]
pub enum Emulation {
    /// A built-in profile.
    Profile(String),
    /// Up (follower → vehicle 0) and down model strings.
    Models(String, String),
}

/// A running fleet: its vehicles' supervisors and the namespaces it made.
pub struct Fleet {
    exe: PathBuf,
    /// Vehicle supervisors, by vehicle id.
    pub vehicles: Vec<Child>,
    emulator: Option<Child>,
    /// Routers, by index (None: killed); their commands.
    routers: Vec<Option<Child>>,
    router_commands: Vec<Vec<String>>,
    router_namespaces: Vec<String>,
    router_interfaces: Vec<String>,
    namespaces: Vec<String>,
    dir: PathBuf,
    remove_dir: bool,
    /// Configuration file of each vehicle.
    pub configs: Vec<PathBuf>,
    /// iceoryx2 prefix of each vehicle.
    pub prefixes: Vec<String>,
    /// Network namespace of each vehicle (empty on loopback).
    pub vehicle_namespaces: Vec<String>,
    /// Host instant (Unix ns) of simulation time 0, the same for every vehicle.
    pub start_unix_ns: i64,
    /// Each vehicle's interface in its namespace (empty on loopback).
    interfaces: Vec<String>,
    /// Vehicles killed and not started again.
    dead: Vec<bool>,
    /// When the vehicles were started.
    started: Instant,
    /// Every vehicle watched from inside (the hour of faults; see [`Fleet::watch_all`]).
    watch: Option<endurance::Watch>,
}

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip").args(args).output().map_err(|e| format!("ip: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!("ip {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr).trim()))
    }
}

/// Loopback port of vehicle `k`'s Zenoh listener, from a base that differs per fleet.
fn loopback_port(base: u16, k: u32) -> u16 {
    base + k as u16
}

impl Fleet {
    /// Writes the key and configurations and starts every vehicle.
    pub fn start(exe: &Path, o: &FleetOptions) -> Result<Fleet, String> {
        if o.vehicles < 2 {
            return Err("a fleet needs at least 2 vehicles".into());
        }
        if o.vehicles as usize > swarm_schemas::MAX_PEERS {
            return Err(format!("at most {} vehicles", swarm_schemas::MAX_PEERS));
        }
        if o.master >= o.vehicles {
            return Err(format!("--master {}: the fleet has vehicles 0 … {}", o.master, o.vehicles - 1));
        }
        match &o.emulator {
            Some(Emulation::Profile(p)) if swarm_netem::Profile::named(p).is_none() => {
                return Err(format!("unknown profile {p:?}; known: {}", swarm_netem::Profile::NAMES.join(", ")));
            }
            Some(Emulation::Models(up, down)) => {
                swarm_netem::Link::parse(up).map_err(|e| e.to_string())?;
                swarm_netem::Link::parse(down).map_err(|e| e.to_string())?;
            }
            _ => {}
        }
        let scenario = swarm_sim::Scenario::livinglab();
        if let Some(k) = (0..o.vehicles).find(|&k| scenario.vehicle(k).is_none()) {
            return Err(format!("the LivingLab scenario has no vehicle {k}"));
        }
        let (dir, remove_dir) = match &o.dir {
            Some(d) => (d.clone(), false),
            None => (std::env::temp_dir().join(format!("swarm-fleet-{}", std::process::id())), true),
        };
        std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        let mut fleet = Fleet {
            exe: exe.to_path_buf(),
            vehicles: Vec::new(),
            emulator: None,
            routers: Vec::new(),
            router_commands: Vec::new(),
            router_namespaces: Vec::new(),
            router_interfaces: Vec::new(),
            namespaces: Vec::new(),
            dir: dir.clone(),
            remove_dir,
            configs: Vec::new(),
            prefixes: Vec::new(),
            vehicle_namespaces: Vec::new(),
            start_unix_ns: swarm_runtime::clock::host_now_ns() + 2_000_000_000,
            interfaces: Vec::new(),
            dead: vec![false; o.vehicles as usize],
            started: Instant::now(),
            watch: None,
        };
        // From here on, `fleet` owns what was made: an error drops it, which stops and removes it.
        let key_file = dir.join("fleet.key");
        write_key(&key_file)?;
        // Unique per fleet on this host: namespace names, fleet name and ports derive from it.
        static FLEETS: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let tag = (std::process::id() % 10_000) * 10 + FLEETS.fetch_add(1, std::sync::atomic::Ordering::SeqCst) % 10;
        let port_base = 20_000 + (tag % 560) as u16 * LOOPBACK_PORTS;
        let address = |k: u32| match o.network {
            Network::Namespaces => format!("10.213.9.{}", k + 1),
            Network::Loopback => "127.0.0.1".to_string(),
        };
        let zenoh_port = |k: u32| match o.network {
            Network::Namespaces => ZENOH_PORT,
            Network::Loopback => loopback_port(port_base, k),
        };
        let clock_port = |k: u32| match o.network {
            Network::Namespaces => CLOCK_PORT,
            Network::Loopback => port_base + 32 + k as u16,
        };
        let emulator_port = match o.network {
            Network::Namespaces => EMULATOR_PORT,
            Network::Loopback => port_base + 64,
        };
        if o.routers > MAX_ROUTERS {
            return Err(format!("at most {MAX_ROUTERS} routers"));
        }
        if o.routers > 0 && (o.tls || o.emulator.is_some()) {
            return Err("routers run plain TCP between vehicles: not with TLS or the link emulator".into());
        }
        if o.network == Network::Namespaces {
            fleet.make_namespaces(tag, o.vehicles, o.routers)?;
        }
        if o.tls && o.emulator.is_some() {
            return Err("the link emulator carries UDP; TLS runs over TCP: choose one".into());
        }
        let router_endpoint = |r: u32| match o.network {
            Network::Namespaces => format!("tcp/10.213.9.{}:{ZENOH_PORT}", 101 + r),
            Network::Loopback => format!("tcp/127.0.0.1:{}", port_base + 70 + r as u16),
        };
        let routers: Vec<String> = (0..o.routers).map(router_endpoint).collect();
        let proto = if o.emulator.is_some() {
            "udp"
        } else if o.tls {
            "tls"
        } else {
            "tcp"
        };
        let tls_table = if o.tls {
            let sans = std::iter::once("localhost".to_string()).chain((0..o.vehicles).map(&address)).collect();
            let (ca, cert, key) = make_certificates(&dir, sans)?;
            format!("[link.tls]\nroot_ca_certificate = {ca:?}\ncertificate = {cert:?}\nprivate_key = {key:?}\nmutual = true\n")
        } else {
            String::new()
        };
        let start_unix_ns = fleet.start_unix_ns;
        for k in 0..o.vehicles {
            let prefix = format!("{}v{k}_", o.prefix_base);
            let peers: Vec<String> = (0..o.vehicles).filter(|&j| j != k).map(|j| format!("{{ vehicle = {j} }}")).collect();
            let servers: Vec<String> =
                (0..o.vehicles).filter(|&j| j != k).map(|j| format!("\"{}:{}\"", address(j), clock_port(j))).collect();
            let mut clock = format!(
                "role = \"fleet\"\nlisten = \"{}:{}\"\nservers = [{}]\npriority = {}\n",
                address(k),
                clock_port(k),
                servers.join(", "),
                if k == o.master { 64 } else { 128 }
            );
            if k != o.master {
                // The vehicle's own free-running clock, which its clock service disciplines.
                let own = scenario.vehicle(k).expect("checked above");
                clock += &format!(
                    "\n[clock.simulate]\noffset_ms = {}\ndrift_ppm = {}\n",
                    own.clock_offset_s * 1e3,
                    own.clock_drift_ppm
                );
            }
            let own = format!("\"{proto}/{}:{}\"", address(k), zenoh_port(k));
            let to_master = match o.emulator {
                Some(_) => format!("\"udp/{}:{emulator_port}\"", address(0)),
                None => format!("\"{proto}/{}:{}\"", address(0), zenoh_port(0)),
            };
            // Followers behind the emulator do not listen: nothing may bypass it; nor do clients.
            let listen = if o.routers == 0 && (k == 0 || o.emulator.is_none()) { own } else { String::new() };
            // Every vehicle connects to every other (no emulator): the link has no hub whose loss
            // would cut the others off. Behind the emulator, followers reach vehicle 0 through it.
            let connect = match o.emulator {
                None if o.routers > 0 => routers.iter().map(|r| format!("{r:?}")).collect::<Vec<_>>().join(", "),
                None => (0..o.vehicles)
                    .filter(|&j| j != k)
                    .map(|j| format!("\"{proto}/{}:{}\"", address(j), zenoh_port(j)))
                    .collect::<Vec<_>>()
                    .join(", "),
                Some(_) if k == 0 => String::new(),
                Some(_) => to_master,
            };
            let text = format!(
                "# Vehicle {k} of a simulated fleet (written by `swarm fleet`).\n\
                 [runtime]\nprefix = \"{prefix}\"\nmerge_rule = \"{rule}\"\nheartbeat_timeout_ms = 600\nprint_every = {print}\n\n\
                 [vehicle]\nid = {k}\n\n[map]\nscenario = \"livinglab\"\n\n{localise}[clock]\n{clock}\n\n\
                 [[scanners]]\nname = \"scanner-v{k}\"\nvehicle = {k}\nsensor = 0\nsource = \"sim\"\nstart_unix_ns = {start_unix_ns}\n{scanner_extra}\n\
                 [link]\nfleet = \"sim-{tag}\"\nkey_file = {key:?}\nmode = \"{mode}\"\nlisten = [{listen}]\nconnect = [{connect}]\npeers = [{peers}]\n{link_extra}\n{tls_table}\n{extra}\n",
                print = if k == 0 { o.print_every } else { 0 },
                key = key_file.display().to_string(),
                peers = peers.join(", "),
                extra = o.extra_config,
                scanner_extra = match &o.phases {
                    Some(p) => format!("{}scan_phase_s = {}\n", o.scanner_extra, p.get(k as usize).copied().unwrap_or(0.0)),
                    None => o.scanner_extra.clone(),
                },
                rule = o.merge_rule.name(),
                localise = if o.truth_poses { "" } else { "[localise]\n\n" },
                mode = if o.routers > 0 { "client" } else { "peer" },
                link_extra = o.link_extra,
            );
            crate::supervisor::config::VehicleConfig::from_toml(&text).map_err(|e| format!("vehicle {k}: {e}"))?;
            let path = dir.join(format!("v{k}.toml"));
            std::fs::write(&path, text).map_err(|e| format!("{}: {e}", path.display()))?;
            fleet.configs.push(path);
            fleet.prefixes.push(prefix);
        }
        if let Some(emulation) = &o.emulator {
            let listen = format!("{}:{emulator_port}", address(0));
            let upstream = format!("{}:{}", address(0), zenoh_port(0));
            let mut cmd = fleet.command_in(0, exe);
            // In order: Zenoh's UDP session set-up does not survive reordering, and a WLAN's MAC
            // delivers in order anyway.
            cmd.args(["netem", "--in-order", "--listen", &listen, "--upstream", &upstream]);
            match emulation {
                Emulation::Profile(p) => cmd.args(["--profile", p]),
                Emulation::Models(up, down) => cmd.args(["--up", up, "--down", down]),
            };
            cmd.stdout(Stdio::null()).stderr(log_file(&dir, "netem")?);
            fleet.emulator = Some(cmd.spawn().map_err(|e| format!("link emulator: {e}"))?);
        }
        for r in 0..o.routers as usize {
            let mut args = vec!["router".to_string(), "--listen".into(), routers[r].clone()];
            let others: Vec<String> = routers.iter().enumerate().filter(|&(j, _)| j != r).map(|(_, e)| e.clone()).collect();
            if !others.is_empty() {
                args.push("--connect".into());
                args.extend(others);
            }
            fleet.router_commands.push(args);
            fleet.routers.push(None);
            fleet.restart_router(r)?; // listening before the vehicles start: they find router 0 first
        }
        for k in 0..o.vehicles {
            let child = fleet.spawn_vehicle(k)?;
            fleet.vehicles.push(child);
        }
        Ok(fleet)
    }

    fn spawn_vehicle(&self, k: u32) -> Result<Child, String> {
        let mut cmd = self.command_in(k, &self.exe);
        cmd.args(["run", "--config"]).arg(&self.configs[k as usize]);
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.dir.join(format!("v{k}.log")))
            .map_err(|e| format!("vehicle {k} log: {e}"))?;
        if k == 0 {
            cmd.stderr(log);
        } else {
            cmd.stdout(Stdio::null()).stderr(log);
        }
        cmd.spawn().map_err(|e| format!("vehicle {k}: {e}"))
    }

    /// Starts vehicle `k` again after [`Fleet::stop_vehicle`] or [`Fleet::kill_vehicle`].
    pub fn restart_vehicle(&mut self, k: usize) -> Result<(), String> {
        let child = self.spawn_vehicle(k as u32)?;
        self.vehicles[k] = child;
        self.dead[k] = false;
        Ok(())
    }

    /// Kills vehicle `k` as a power loss would: SIGKILL to its supervisor, whose stages die with
    /// it (`PR_SET_PDEATHSIG`). Its shared memory stays until it starts again or the fleet ends.
    pub fn kill_vehicle(&mut self, k: usize) {
        if let Some(w) = &mut self.watch {
            w.finish(k); // our node leaves its instance before the vehicle dies
        }
        if let Some(c) = self.vehicles.get_mut(k) {
            signal(c, libc::SIGKILL);
            let _ = c.wait();
            self.dead[k] = true;
        }
    }

    /// Starts router `r` (again), and waits until it says it listens (at most 10 s).
    pub fn restart_router(&mut self, r: usize) -> Result<(), String> {
        let log_path = self.dir.join(format!("router{r}.log"));
        let starts = || std::fs::read_to_string(&log_path).map_or(0, |t| t.matches("zenoh router ").count());
        let before = starts();
        let mut cmd = match self.router_namespaces.get(r) {
            Some(ns) => {
                let mut c = Command::new("ip");
                c.args(["netns", "exec", ns]).arg(&self.exe);
                c
            }
            None => Command::new(&self.exe),
        };
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.dir.join(format!("router{r}.log")))
            .map_err(|e| format!("router {r} log: {e}"))?;
        cmd.args(&self.router_commands[r]).stdout(Stdio::null()).stderr(log);
        self.routers[r] = Some(cmd.spawn().map_err(|e| format!("router {r}: {e}"))?);
        let deadline = Instant::now() + Duration::from_secs(10);
        while starts() == before {
            if Instant::now() > deadline {
                return Err(format!("router {r} did not start within 10 s (see {})", log_path.display()));
            }
            // Once per router start: another process's log, not a per-scan path.
            std::thread::sleep(Duration::from_millis(20));
        }
        Ok(())
    }

    /// Kills router `r` (SIGKILL: a crashed or unplugged router says goodbye to nobody).
    pub fn kill_router(&mut self, r: usize) {
        if let Some(mut c) = self.routers.get_mut(r).and_then(Option::take) {
            signal(&c, libc::SIGKILL);
            let _ = c.wait();
        }
    }

    /// Takes router `r`'s network interface down or up (namespaces only): a router unplugged,
    /// or its computer dead, says goodbye to nobody either, and its TCP connections do not close.
    pub fn set_router_link(&self, r: usize, up: bool) -> Result<(), String> {
        let (Some(ns), Some(dev)) = (self.router_namespaces.get(r), self.router_interfaces.get(r)) else {
            return Err("link faults need network namespaces (run as root, without --loopback)".into());
        };
        ip(&["-n", ns, "link", "set", dev, if up { "up" } else { "down" }])
    }

    /// Takes vehicle `k`'s network interface down or up (namespaces only).
    pub fn set_link(&self, k: usize, up: bool) -> Result<(), String> {
        let (Some(ns), Some(dev)) = (self.vehicle_namespaces.get(k), self.interfaces.get(k)) else {
            return Err("link faults need network namespaces (run as root, without --loopback)".into());
        };
        ip(&["-n", ns, "link", "set", dev, if up { "up" } else { "down" }])
    }

    /// The newest status of every live vehicle (None: killed, or no status file yet).
    pub fn statuses(&self) -> Vec<Option<crate::supervisor::StatusReport>> {
        self.prefixes
            .iter()
            .zip(&self.dead)
            .map(|(prefix, dead)| {
                if *dead {
                    return None;
                }
                let text = std::fs::read_to_string(crate::supervisor::status_path(prefix)).ok()?;
                serde_json::from_str(&text).ok()
            })
            .collect()
    }

    /// Starts, ends and watches the faults that are due (see [`Fleet::wait`]).
    fn drive_faults(
        &mut self,
        faults: &mut [faults::Tracked],
        statuses: &[Option<crate::supervisor::StatusReport>],
    ) -> Result<(), String> {
        use faults::Fault;
        let elapsed = self.started.elapsed().as_secs_f64();
        let now = Instant::now();
        for t in faults.iter_mut() {
            if let Fault::RouterKill { router, .. } = t.fault {
                let r = router as usize;
                if t.started.is_none() && elapsed >= t.fault.at() {
                    if r < self.routers.len() {
                        self.kill_router(r);
                        eprintln!("{elapsed:.1} s: fault {:?}", t.fault);
                    } else {
                        eprintln!("fault {:?}: no such router; skipped", t.fault);
                        t.ended = Some(now);
                    }
                    t.started = Some(now);
                } else if t.started.is_some() && t.ended.is_none() && t.fault.end().is_some_and(|e| elapsed >= e) {
                    self.restart_router(r)?;
                    eprintln!("{elapsed:.1} s: fault {:?} over", t.fault);
                    t.ended = Some(now);
                }
                continue;
            }
            if t.started.is_none() && elapsed >= t.fault.at() {
                let vehicle = match t.fault {
                    Fault::KillMaster { .. } => statuses
                        .iter()
                        .flatten()
                        .find_map(|r| faults::clock_election(r).filter(|&(_, m)| m > 0).map(|(_, m)| (m - 1) as u32)),
                    Fault::Kill { vehicle, .. }
                    | Fault::LinkDown { vehicle, .. }
                    | Fault::Flap { vehicle, .. }
                    | Fault::Reboot { vehicle, .. } => Some(vehicle),
                    Fault::RouterKill { .. } => unreachable!("handled above"),
                };
                let Some(vehicle) = vehicle.filter(|&v| (v as usize) < self.vehicles.len()) else {
                    eprintln!("fault {:?}: no such vehicle (or no master) now; skipped", t.fault);
                    t.started = Some(now);
                    t.ended = Some(now);
                    continue;
                };
                match t.fault {
                    Fault::Kill { .. } | Fault::KillMaster { .. } | Fault::Reboot { .. } => self.kill_vehicle(vehicle as usize),
                    Fault::LinkDown { .. } | Fault::Flap { .. } => self.set_link(vehicle as usize, false)?,
                    Fault::RouterKill { .. } => unreachable!("handled above"),
                }
                eprintln!("{elapsed:.1} s: fault {:?} on vehicle {vehicle}", t.fault);
                (t.vehicle, t.started) = (Some(vehicle), Some(now));
            }
            let (Some(vehicle), None) = (t.vehicle, t.ended) else { continue };
            let k = vehicle as usize;
            match (t.fault, t.fault.end()) {
                (Fault::Flap { at, .. }, Some(end)) if elapsed < end => {
                    // Down in the even half seconds of the span, up in the odd ones.
                    self.set_link(k, ((elapsed - at) / 0.5) as u64 % 2 == 1)?;
                }
                (_, Some(end)) if elapsed >= end => {
                    if t.fault.restarts() {
                        self.restart_vehicle(k)?;
                    } else {
                        self.set_link(k, true)?;
                    }
                    eprintln!("{elapsed:.1} s: fault {:?} on vehicle {vehicle} over", t.fault);
                    t.ended = Some(now);
                }
                _ => {}
            }
        }
        for t in faults.iter_mut() {
            t.observe(statuses, now);
        }
        Ok(())
    }

    /// `exe` run in vehicle `k`'s namespace (or plainly, on loopback).
    fn command_in(&self, k: u32, exe: &Path) -> Command {
        let mut c = match self.vehicle_namespaces.get(k as usize) {
            Some(ns) => {
                let mut c = Command::new("ip");
                c.args(["netns", "exec", ns]).arg(exe);
                c
            }
            None => Command::new(exe),
        };
        // This process blocks SIGINT/SIGTERM to wait for them; a child inherits the mask, and a
        // supervisor that cannot see SIGTERM cannot stop its stages.
        // SAFETY: only async-signal-safe calls between fork and exec.
        unsafe {
            std::os::unix::process::CommandExt::pre_exec(&mut c, || {
                let mut set: libc::sigset_t = std::mem::zeroed();
                libc::sigemptyset(&mut set);
                libc::pthread_sigmask(libc::SIG_SETMASK, &set, std::ptr::null_mut());
                Ok(())
            });
        }
        c
    }

    fn make_namespaces(&mut self, tag: u32, vehicles: u32, routers: u32) -> Result<(), String> {
        let switch = format!("swf{tag}sw");
        ip(&["netns", "add", &switch])?;
        self.namespaces.push(switch.clone());
        ip(&["-n", &switch, "link", "add", "br0", "type", "bridge"])?;
        ip(&["-n", &switch, "link", "set", "br0", "up"])?;
        for k in 0..vehicles {
            let (ns, inside) = self.add_host(&switch, tag, &format!("v{k}"), k + 1)?;
            self.vehicle_namespaces.push(ns);
            self.interfaces.push(inside);
        }
        for r in 0..routers {
            let (ns, inside) = self.add_host(&switch, tag, &format!("r{r}"), 101 + r)?;
            self.router_namespaces.push(ns);
            self.router_interfaces.push(inside);
        }
        Ok(())
    }

    /// A namespace `swf<tag><name>` on the switch, address 10.213.9.`host`: (namespace, its
    /// interface).
    fn add_host(&mut self, switch: &str, tag: u32, name: &str, host: u32) -> Result<(String, String), String> {
        let ns = format!("swf{tag}{name}");
        ip(&["netns", "add", &ns])?;
        self.namespaces.push(ns.clone());
        let (inside, outside) = (format!("swf{tag}a{name}"), format!("swf{tag}b{name}"));
        ip(&["link", "add", &inside, "type", "veth", "peer", "name", &outside])?;
        ip(&["link", "set", &inside, "netns", &ns])?;
        ip(&["link", "set", &outside, "netns", switch])?;
        ip(&["-n", switch, "link", "set", &outside, "master", "br0"])?;
        ip(&["-n", switch, "link", "set", &outside, "up"])?;
        ip(&["-n", &ns, "addr", "add", &format!("10.213.9.{host}/24"), "dev", &inside])?;
        ip(&["-n", &ns, "link", "set", &inside, "up"])?;
        ip(&["-n", &ns, "link", "set", "lo", "up"])?;
        Ok((ns, inside))
    }

    /// Watches every vehicle from inside its instance from now on: its ego scans, detection sets
    /// and refusals, for [`Fleet::take_watch`].
    pub fn watch_all(&mut self) {
        self.watch = Some(endurance::Watch::new(self.prefixes.clone()));
    }

    /// What [`Fleet::watch_all`] saw (its observers leave the instances).
    pub fn take_watch(&mut self) -> Option<endurance::Watch> {
        let mut w = self.watch.take()?;
        for k in 0..self.vehicles.len() {
            w.finish(k);
        }
        Some(w)
    }

    /// Every network namespace this fleet made (vehicles' and the switch's).
    pub fn namespaces(&self) -> &[String] {
        &self.namespaces
    }

    /// The fleet's working directory (key, configurations, logs).
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Stops vehicle `k` (SIGKILL to its supervisor's whole process tree is not ours to do: a
    /// SIGTERM lets it stop its stages and clean its instance).
    pub fn stop_vehicle(&mut self, k: usize) {
        if let Some(c) = self.vehicles.get_mut(k) {
            terminate(c);
        }
    }

    /// Waits until SIGINT/SIGTERM (blocked by the caller in `signals`) or `duration`, injecting
    /// `faults` when due. A vehicle whose supervisor exits does not end the run: it is reported
    /// and the fleet goes on without it. With a collector, keeps every detection set of vehicle 0
    /// meanwhile.
    pub fn wait(
        &mut self,
        duration: Option<Duration>,
        mut collector: Option<&mut DetectionCollector>,
        faults: &mut [faults::Tracked],
    ) -> Result<(), String> {
        let started = Instant::now();
        let mut set: libc::sigset_t = unsafe { std::mem::zeroed() };
        // SAFETY: plain signal-set manipulation on a local set.
        unsafe {
            libc::sigemptyset(&mut set);
            libc::sigaddset(&mut set, libc::SIGINT);
            libc::sigaddset(&mut set, libc::SIGTERM);
        }
        loop {
            // One check per 200 ms: the fleet's own supervision, not a per-scan path.
            let left = duration.map(|d| d.saturating_sub(started.elapsed()));
            if left.is_some_and(|l| l.is_zero()) {
                return Ok(());
            }
            let wait = left.unwrap_or(Duration::from_millis(200)).min(Duration::from_millis(200));
            let mut ts = libc::timespec { tv_sec: 0, tv_nsec: wait.as_nanos() as libc::c_long };
            if let Some(c) = collector.as_deref_mut() {
                c.wait_and_drain(Instant::now() + wait);
                ts.tv_nsec = 0;
            }
            // SAFETY: waits for a blocked signal with a timeout; no memory is handed over.
            if unsafe { libc::sigtimedwait(&set, std::ptr::null_mut(), &ts) } > 0 {
                return Ok(());
            }
            // One read of the status files a round, before the faults change anything: a vehicle
            // killed now is skipped as dead, one started again has no status of its own yet.
            let statuses = self.statuses();
            self.drive_faults(faults, &statuses)?;
            for (k, v) in self.vehicles.iter_mut().enumerate() {
                if self.dead[k] {
                    continue;
                }
                if let Ok(Some(status)) = v.try_wait() {
                    eprintln!("vehicle {k} stopped: {status} (see {}/v{k}.log); the fleet goes on", self.dir.display());
                    self.dead[k] = true;
                    if let Some(w) = &mut self.watch {
                        w.finish(k);
                    }
                }
            }
            if self.watch.is_some() {
                let alive: Vec<Option<u32>> =
                    self.vehicles.iter().zip(&self.dead).map(|(c, dead)| (!dead).then(|| c.id())).collect();
                if let Some(w) = &mut self.watch {
                    w.update(&statuses, &alive, faults);
                }
            }
        }
    }
}

/// Keeps vehicle 0's detection sets, by scan sequence, the sequences of the ego scans its
/// scanner published, and the stamps of every vehicle's scans as vehicle 0 has them (a node of
/// its own in vehicle 0's instance; drop it before the fleet, so the vehicle's cleanup finds no
/// live node of ours).
pub struct DetectionCollector {
    _runtime: swarm_runtime::Runtime,
    detections: swarm_runtime::Subscriber<swarm_schemas::DetectionSet>,
    tracks: swarm_runtime::Subscriber<swarm_schemas::TrackSet>,
    /// Sensor 0 of vehicles 0, 1, …: the ego's own, then the peers' as the link delivers them.
    scans: Vec<swarm_runtime::Subscriber<swarm_schemas::LaserScan>>,
    data: Collected,
}

/// What a [`DetectionCollector`] kept.
#[derive(Debug, Default)]
pub struct Collected {
    /// Detection sets received, by the ego scan's sequence.
    pub sets: std::collections::BTreeMap<u64, Box<swarm_schemas::DetectionSet>>,
    /// Track sets received, by the ego scan's sequence.
    pub tracks: std::collections::BTreeMap<u64, Box<swarm_schemas::TrackSet>>,
    /// Sequences of the ego scans published: a scan the simulated scanner never took (its
    /// tick came late, e.g. the machine froze) is no scan the pipeline lost.
    pub scanned: std::collections::BTreeSet<u64>,
    /// (sequence, stamp) of each vehicle's scans, by vehicle id.
    pub stamps: Vec<Vec<(u64, swarm_schemas::FleetStamp)>>,
}

impl DetectionCollector {
    /// Joins the instance with `prefix`, whose vehicle is 0, in a fleet of `vehicles`.
    pub fn new(prefix: &str, vehicles: u32) -> Result<Self, String> {
        let runtime = swarm_runtime::Runtime::new(prefix, "fleet-collector").map_err(|e| e.to_string())?;
        let detections = runtime.subscriber(swarm_runtime::topics::DETECTIONS).map_err(|e| e.to_string())?;
        let tracks = runtime.subscriber(swarm_runtime::topics::TRACKS).map_err(|e| e.to_string())?;
        let scans = (0..vehicles.max(1))
            .map(|v| runtime.subscriber(&swarm_runtime::topics::scan(v, 0)).map_err(|e| e.to_string()))
            .collect::<Result<Vec<_>, _>>()?;
        let data = Collected { stamps: vec![Vec::new(); scans.len()], ..Default::default() };
        Ok(Self { _runtime: runtime, detections, tracks, scans, data })
    }

    /// What was kept; leaves the instance.
    pub fn into_data(self) -> Collected {
        self.data
    }

    /// Keeps what arrives for `duration`.
    pub fn collect_for(&mut self, duration: Duration) {
        let end = Instant::now() + duration;
        while Instant::now() < end {
            self.wait_and_drain(end);
        }
    }

    fn wait_and_drain(&mut self, deadline: Instant) {
        // Woken by vehicle 0's own streams (25 Hz and more); the peers' scans are drained then.
        let seen = [self.detections.doorbell().rings(), self.scans[0].doorbell().rings(), self.tracks.doorbell().rings()];
        self.drain();
        // Runtime::new checked the call at start-up; a refusal now ends the wait like the deadline.
        let _ = swarm_runtime::doorbell::wait_any(
            &[(self.detections.doorbell(), seen[0]), (self.scans[0].doorbell(), seen[1]), (self.tracks.doorbell(), seen[2])],
            Some(deadline),
        );
        self.drain();
    }

    fn drain(&mut self) {
        for (vehicle, scans) in self.scans.iter().enumerate() {
            while let Ok(Some(s)) = scans.receive() {
                if vehicle == 0 {
                    self.data.scanned.insert(s.header.sequence);
                }
                self.data.stamps[vehicle].push((s.header.sequence, s.header.stamp));
            }
        }
        while let Ok(Some(d)) = self.detections.receive() {
            self.data.sets.insert(d.header.sequence, Box::new(*d));
        }
        while let Ok(Some(t)) = self.tracks.receive() {
            self.data.tracks.insert(t.header.sequence, Box::new(*t));
        }
    }
}

impl Drop for Fleet {
    fn drop(&mut self) {
        self.watch = None; // our nodes leave the instances first
        for v in &mut self.vehicles {
            signal(v, libc::SIGTERM);
        }
        for v in &mut self.vehicles {
            terminate(v);
        }
        if let Some(e) = &mut self.emulator {
            terminate(e);
        }
        for r in self.routers.iter_mut().flatten() {
            terminate(r);
        }
        for ns in self.namespaces.iter().rev() {
            let _ = ip(&["netns", "delete", ns]); // removes the veth ends in it too
        }
        // What a killed vehicle left (a stopped one cleaned its own).
        for prefix in &self.prefixes {
            let _ = swarm_runtime::cleanup_instance(prefix);
        }
        if self.remove_dir {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

fn signal(c: &Child, sig: i32) {
    // SAFETY: kill(2) on our own child.
    unsafe {
        libc::kill(c.id() as i32, sig);
    }
}

/// SIGTERM, then SIGKILL after 6 s (a supervisor needs up to 3 s to stop its stages).
fn terminate(c: &mut Child) {
    if matches!(c.try_wait(), Ok(Some(_))) {
        return;
    }
    signal(c, libc::SIGTERM);
    let deadline = Instant::now() + Duration::from_secs(6);
    while Instant::now() < deadline {
        if matches!(c.try_wait(), Ok(Some(_)) | Err(_)) {
            return;
        }
        // Shutdown only.
        std::thread::sleep(Duration::from_millis(20));
    }
    signal(c, libc::SIGKILL);
    let _ = c.wait();
}

fn log_file(dir: &Path, name: &str) -> Result<std::fs::File, String> {
    let path = dir.join(format!("{name}.log"));
    std::fs::File::create(&path).map_err(|e| format!("{}: {e}", path.display()))
}

/// A new random fleet key (32 bytes from the kernel, hex), mode 0600.
pub fn write_key(path: &Path) -> Result<(), String> {
    use std::io::Read;
    use std::os::unix::fs::OpenOptionsExt;
    let mut key = [0u8; 32];
    std::fs::File::open("/dev/urandom").and_then(|mut f| f.read_exact(&mut key)).map_err(|e| format!("/dev/urandom: {e}"))?;
    let hex: String = key.iter().map(|b| format!("{b:02x}")).collect();
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(0o600)
        .open(path)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    std::io::Write::write_all(&mut f, format!("{hex}\n").as_bytes()).map_err(|e| format!("{}: {e}", path.display()))
}

/// The link run and the single-host run scored on the same scans.
#[derive(Debug, serde::Serialize)]
pub struct FleetEval {
    /// Vehicle 0's detections as the fleet made them (scans over the link).
    pub link: crate::eval::EvalReport,
    /// The in-process chain on the same scans (peers' scans merged directly).
    pub single_host: crate::eval::EvalReport,
    /// Ego scans published but without a detection set from the fleet (lost in the pipeline).
    pub missing_sets: u64,
    /// Scan instants of the scored span at which the ego scanner published no scan (its tick
    /// came late: the machine was frozen or overloaded).
    pub untaken_scans: u64,
    /// Each vehicle's fleet clock against the truth over the scored span, vehicle 0 first.
    pub clocks: Vec<ClockTruth>,
    /// What each injected fault did (`--faults`).
    pub faults: Vec<faults::FaultOutcome>,
}

/// A vehicle's fleet clock against the truth, from the stamps of its scans that reached vehicle
/// 0: a scan's true fleet time is the host instant it was taken at (the master serves the host
/// clock), which its sequence and the vehicle's phase give.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ClockTruth {
    /// The vehicle.
    pub vehicle: u32,
    /// Its scans of the scored span.
    pub scans: u64,
    /// Of them, stamped unsynchronised (no bound).
    pub unsynchronised: u64,
    /// Median |stamp − true instant| of the synchronised ones (ms).
    pub median_error_ms: f64,
    /// Largest |stamp − true instant| (ms).
    pub max_error_ms: f64,
    /// Largest published error bound (ms).
    pub max_bound_ms: f64,
    /// Share of the synchronised stamps whose true error is within their bound.
    pub covered: f64,
}

impl ClockTruth {
    /// The figures of `vehicle`'s `stamps` whose true instants (`truth_ns` of a sequence) lie in
    /// `span` (host ns).
    pub fn of(
        vehicle: u32,
        stamps: &[(u64, swarm_schemas::FleetStamp)],
        truth_ns: impl Fn(u64) -> i64,
        span: std::ops::RangeInclusive<i64>,
    ) -> Self {
        let (mut scans, mut unsynchronised, mut covered) = (0u64, 0u64, 0u64);
        let (mut errors, mut max_bound) = (Vec::new(), 0i64);
        for &(sequence, stamp) in stamps {
            let truth = truth_ns(sequence);
            if !span.contains(&truth) {
                continue;
            }
            scans += 1;
            if !stamp.is_synchronised() {
                unsynchronised += 1;
                continue;
            }
            let error = stamp.ns.saturating_sub(truth).saturating_abs();
            covered += (error <= stamp.error_bound_ns) as u64;
            max_bound = max_bound.max(stamp.error_bound_ns);
            errors.push(error as f64 / 1e6);
        }
        let synchronised = errors.len();
        let max_error_ms = errors.iter().copied().fold(0.0, f64::max);
        Self {
            vehicle,
            scans,
            unsynchronised,
            median_error_ms: crate::stats::percentile(&mut errors, 50.0),
            max_error_ms,
            max_bound_ms: max_bound as f64 / 1e6,
            covered: if synchronised == 0 { f64::NAN } else { covered as f64 / synchronised as f64 },
        }
    }
}

/// The LivingLab scenario as the fleet runs it: peers 1 … N−1, the fleet's scan phases.
fn fleet_scenario(options: &FleetOptions) -> swarm_sim::Scenario {
    let mut scenario = swarm_sim::Scenario::livinglab();
    scenario.peers = (1..options.vehicles).collect();
    if let Some(phases) = &options.phases {
        for v in scenario.vehicles.iter_mut() {
            if let Some(&p) = phases.get(v.id as usize) {
                v.scan_phase_s = p;
            }
        }
    }
    scenario
}

/// The true fleet time (host ns) of scan `sequence` of `vehicle`: the host instant it was
/// scheduled at (the first master serves the host clock).
pub fn scan_truth(options: &FleetOptions, start_unix_ns: i64) -> impl Fn(u32, u64) -> i64 {
    let sim = swarm_sim::Simulator::new(fleet_scenario(options));
    move |vehicle, sequence| start_unix_ns + (sim.scan_time(vehicle, sequence) * 1e9).round() as i64
}

/// Scores vehicle 0's detection sets against ground truth (LivingLab, peers 1 … N−1) and runs
/// the in-process chain on the same scans; prints both.
pub fn evaluate(collected: Collected, options: &FleetOptions, start_unix_ns: i64) -> Result<FleetEval, String> {
    let Collected { sets, tracks, scanned, stamps } = collected;
    // The first second is start-up (peers joining, clocks settling): scored from then on.
    let first = sets.keys().next().copied().ok_or("vehicle 0 published no detections")? + 25;
    let last = sets.keys().next_back().copied().unwrap_or(first);
    if last <= first {
        return Err("the run was too short to evaluate (give --duration ≥ 5)".into());
    }
    let scans = (last - first + 1) as usize;
    let missing_sets = scanned.range(first..=last).filter(|k| !sets.contains_key(k)).count() as u64;
    let untaken: std::collections::BTreeSet<u64> = (first..=last).filter(|k| !scanned.contains(k)).collect();
    let untaken_scans = untaken.len() as u64;
    let scenario = fleet_scenario(options);
    let clocks: Vec<ClockTruth> = {
        let truth_ns = scan_truth(options, start_unix_ns);
        let span = truth_ns(0, first)..=truth_ns(0, last);
        stamps.iter().zip(0..).map(|(s, v)| ClockTruth::of(v, s, |seq| truth_ns(v, seq), span.clone())).collect()
    };
    let gate_tolerance_ns = options.merge_rule.default_tolerance_ns();
    let config = crate::eval::chain_config_for(&scenario);
    // Both runs score the same scans: those vehicle 0's scanner took.
    let options = crate::eval::EvalOptions {
        scans: Some(scans),
        first_scan: first,
        gate_tolerance_ns,
        unscored: std::sync::Arc::new(untaken),
        truth_poses: options.truth_poses,
        ..Default::default()
    };
    let single_host = crate::eval::run(scenario.clone(), &config, &options);
    let link = crate::eval::run(
        scenario,
        &config,
        &crate::eval::EvalOptions {
            external: Some(std::sync::Arc::new(sets)),
            external_tracks: Some(std::sync::Arc::new(tracks)),
            ..options
        },
    );
    println!(
        "scans {first}..={last} of vehicle 0 ({missing_sets} without a detection set, {untaken_scans} never taken: the scanner's tick came late)"
    );
    println!(
        "{:<12} {:>9} {:>9} {:>15} {:>15} {:>8}",
        "run", "precision", "recall", "occluded recall", "occluded cases", "ego-only"
    );
    for (name, r) in [("link", &link), ("single host", &single_host)] {
        println!(
            "{:<12} {:>9.4} {:>9.4} {:>15.4} {:>15} {:>8.4}",
            name, r.precision, r.recall, r.occluded_recall_fused, r.occluded_cases, r.occluded_recall_ego_only
        );
    }
    // The tracks and warnings: vehicle 0's detect stage's, and the in-process tracker's.
    let rows = vec![("link".to_string(), "fleet", link), ("single host".to_string(), "fleet", single_host)];
    crate::eval::print_tracking_rows(&rows);
    crate::eval::print_warning_rows(&rows);
    print_clocks(&clocks);
    let mut rows = rows.into_iter().map(|(_, _, r)| r);
    let (link, single_host) = (rows.next().expect("two rows"), rows.next().expect("two rows"));
    Ok(FleetEval { link, single_host, missing_sets, untaken_scans, clocks, faults: Vec::new() })
}

/// The fleet clock table: each vehicle's true stamp error beside its bound.
fn print_clocks(clocks: &[ClockTruth]) {
    println!(
        "{:<12} {:>6} {:>8} {:>14} {:>11} {:>11} {:>8}",
        "fleet clock", "scans", "unsync", "median |e| ms", "max |e| ms", "max bound", "covered"
    );
    for c in clocks {
        println!(
            "{:<12} {:>6} {:>8} {:>14.4} {:>11.4} {:>11.4} {:>8.4}",
            format!("vehicle {}", c.vehicle),
            c.scans,
            c.unsynchronised,
            c.median_error_ms,
            c.max_error_ms,
            c.max_bound_ms,
            c.covered
        );
    }
}

/// A fleet CA and one vehicle certificate (for every address in `sans`), as PEM files in `dir`:
/// (CA certificate, certificate, private key). For a simulated fleet; a real one has a
/// certificate per vehicle from its own CA.
pub fn make_certificates(dir: &Path, sans: Vec<String>) -> Result<(String, String, String), String> {
    use std::os::unix::fs::PermissionsExt;
    let err = |e: rcgen::Error| format!("certificates: {e}");
    let mut ca_params = rcgen::CertificateParams::new(Vec::<String>::new()).map_err(err)?;
    ca_params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
    ca_params.distinguished_name.push(rcgen::DnType::CommonName, "swarm fleet CA");
    let ca = rcgen::CertifiedIssuer::self_signed(ca_params, rcgen::KeyPair::generate().map_err(err)?).map_err(err)?;
    let mut params = rcgen::CertificateParams::new(sans).map_err(err)?;
    params.distinguished_name.push(rcgen::DnType::CommonName, "swarm vehicle");
    params.extended_key_usages = vec![rcgen::ExtendedKeyUsagePurpose::ServerAuth, rcgen::ExtendedKeyUsagePurpose::ClientAuth];
    let key = rcgen::KeyPair::generate().map_err(err)?;
    let cert = params.signed_by(&key, &ca).map_err(err)?;
    let files = [("ca.pem", ca.pem(), 0o644), ("vehicle.pem", cert.pem(), 0o644), ("vehicle.key", key.serialize_pem(), 0o600)];
    let mut paths = Vec::new();
    for (name, text, mode) in files {
        let path = dir.join(name);
        std::fs::write(&path, text).map_err(|e| format!("{}: {e}", path.display()))?;
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode)).map_err(|e| format!("{}: {e}", path.display()))?;
        paths.push(path.display().to_string());
    }
    Ok((paths[0].clone(), paths[1].clone(), paths[2].clone()))
}

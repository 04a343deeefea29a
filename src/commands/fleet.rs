//! `swarm fleet`: a simulated fleet on this machine, each vehicle its own supervisor, linked
//! over Zenoh.

use std::path::PathBuf;

use swarm::fleet::{DetectionCollector, Emulation, Fleet, FleetOptions, Network};
use swarm::supervisor::config::MergeRule;

use super::{positive_seconds, LinkModel, Outcome};

/// A simulated fleet on this machine: N vehicles, each its own supervisor and iceoryx2 instance
/// with only its own simulated scanner, linked over Zenoh (network namespaces as root, loopback
/// otherwise). Fleet time has no single master: every vehicle serves it and follows the master
/// the fleet elects (`--master` first; the lowest id when it goes). Prints vehicle 0's detections.
#[derive(clap::Args)]
pub struct Args {
    /// Vehicles (2–6: the LivingLab scenario's vehicles 0 … N−1).
    #[arg(long, default_value_t = 3, value_parser = clap::value_parser!(u32).range(2..))]
    vehicles: u32,
    /// Stop by itself after this many seconds.
    #[arg(long, value_parser = positive_seconds)]
    duration: Option<f64>,
    /// Run on loopback even as root.
    #[arg(long)]
    loopback: bool,
    /// The link emulator between every follower (client) and vehicle 0 (server); the link then
    /// runs over Zenoh's UDP transport. None: a direct link.
    #[command(flatten)]
    link: LinkModel,
    /// Keep keys, configurations and logs in this directory.
    #[arg(long)]
    dir: Option<PathBuf>,
    /// Print every n-th detection set of vehicle 0.
    #[arg(long, default_value_t = 5)]
    print_every: u64,
    /// Score vehicle 0's detections against the simulator's ground truth, beside the
    /// in-process chain on the same scans (the single-host figure).
    #[arg(long)]
    eval: bool,
    /// With --eval: write both reports as JSON (`{"link": …, "single_host": …}`); with
    /// --random-faults, the hour of faults' report.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Merge rule of every vehicle.
    #[arg(long, value_enum, default_value = "seed")]
    merge_rule: MergeRule,
    /// Every follower on a random scan phase from this seed (real scanners run free).
    #[arg(long)]
    random_phases: Option<u64>,
    /// Zenoh over mutual TLS (a fleet CA and certificate are made in the fleet's directory).
    #[arg(long)]
    tls: bool,
    /// The vehicles carry the simulator's poses (no `[localise]`; the evaluation likewise).
    #[arg(long)]
    truth_poses: bool,
    /// The vehicle ranked first in the clock election: it starts fleet time on its own clock.
    #[arg(long, default_value_t = 0)]
    master: u32,
    /// Infrastructure mode: this many Zenoh routers (`swarm router`, joined to each other), the
    /// vehicles their clients (router 0 first, failing over to the next).
    #[arg(long, default_value_t = 0)]
    routers: u32,
    /// Faults to inject, comma-separated, times in seconds from the start: `kill:vN@T` (the
    /// whole vehicle), `kill-master@T`, `link-down:vN@T+D` and `flap:vN@T+D` (its interface in
    /// its namespace: root), `reboot:vN@T` (killed, back 2 s later), `router-kill[:rN]@T[+D]`
    /// (with --routers). `kill`, `kill-master` and `router-kill` take `+D` to come back after D s. The summary says when the
    /// other vehicles noticed each and when they merged the vehicle again.
    #[arg(long, value_name = "SPEC", conflicts_with = "random_faults")]
    faults: Option<String>,
    /// The hour of faults: a random fault (kill, kill-master, link-down, flap, reboot; killed
    /// vehicles come back) every 20–60 s from this seed, for --duration (default 3600 s). Reports
    /// per vehicle what was lost outside the faults, the clock's error against its bound, memory,
    /// and what the fleet left behind.
    #[arg(long, value_name = "SEED", conflicts_with = "eval")]
    random_faults: Option<u64>,
}

pub fn run(args: Args) -> Outcome {
    swarm_runtime::init_logging();
    let network = if args.loopback { Network::Loopback } else { Network::detect() };
    if args.json.is_some() && !args.eval && args.random_faults.is_none() {
        return Err("--json writes the report of --eval or --random-faults".into());
    }
    let duration = args.duration.or(args.random_faults.map(|_| 3600.0));
    let faults = match args.random_faults {
        Some(seed) => swarm::fleet::endurance::random_schedule(seed, duration.unwrap_or(3600.0), args.vehicles, args.routers),
        None => swarm::fleet::faults::Fault::parse_list(args.faults.as_deref().unwrap_or(""))?,
    };
    if network == Network::Loopback && faults.iter().any(|f| f.needs_namespaces()) {
        return Err("link-down and flap faults need network namespaces (root, without --loopback)".into());
    }
    if args.routers == 0 && faults.iter().any(|f| f.needs_routers()) {
        return Err("router-kill needs routers (--routers N)".into());
    }
    let signals = swarm::TerminationSignals::block()?;
    let vehicles = args.vehicles;
    let options = FleetOptions {
        vehicles,
        duration: duration.map(std::time::Duration::from_secs_f64),
        network,
        emulator: match (args.link.profile, args.link.up, args.link.down) {
            (Some(p), _, _) => Some(Emulation::Profile(p)),
            (None, Some(u), Some(d)) => Some(Emulation::Models(u, d)),
            _ => None,
        },
        print_every: args.print_every,
        extra_config: String::new(),
        link_extra: String::new(),
        scanner_extra: String::new(),
        dir: args.dir,
        prefix_base: format!("fleet{}_", std::process::id()),
        merge_rule: args.merge_rule,
        phases: args.random_phases.map(|seed| FleetOptions::random_phases(vehicles, seed)),
        tls: args.tls,
        truth_poses: args.truth_poses,
        master: args.master,
        routers: args.routers,
    };
    let mut fleet = Fleet::start(&std::env::current_exe()?, &options)?;
    if args.random_faults.is_some() {
        fleet.watch_all();
        for f in &faults {
            eprintln!("scheduled: {f:?}");
        }
    }
    eprintln!(
        "fleet of {vehicles} vehicles ({network:?}) in {}; `swarm status --prefix {}` shows vehicle 0",
        fleet.dir().display(),
        fleet.prefixes[0]
    );
    let mut collector = if args.eval { Some(DetectionCollector::new(&fleet.prefixes[0], vehicles)?) } else { None };
    let mut tracked: Vec<_> = faults.iter().map(|&f| swarm::fleet::faults::Tracked::new(f)).collect();
    let result = fleet.wait(options.duration, collector.as_mut(), &mut tracked);
    let outcomes: Vec<_> = tracked.iter().map(|t| t.outcome(format!("{:?}", t.fault))).collect();
    swarm::fleet::faults::print_outcomes(&outcomes);
    let collected = collector.take().map(|c| c.into_data());
    let start_unix_ns = fleet.start_unix_ns;
    let watch = fleet.take_watch();
    let fleet_dir = fleet.dir().display().to_string();
    let namespaces = fleet.namespaces().to_vec();
    drop(fleet);
    drop(signals);
    result?;
    if let (Some(watch), Some(seed)) = (watch, args.random_faults) {
        let report = swarm::fleet::endurance::EnduranceReport {
            seed,
            duration_s: duration.unwrap_or(0.0),
            vehicles: watch.report(swarm::fleet::scan_truth(&options, start_unix_ns), start_unix_ns),
            faults: outcomes,
            left: swarm::fleet::endurance::HostTraces::of_fleet(&options.prefix_base, &namespaces),
            processes_left: swarm::fleet::endurance::processes_mentioning(&fleet_dir),
        };
        report.print();
        return super::write_json(args.json.as_deref(), &report);
    }
    if let Some(collected) = collected {
        let mut report = swarm::fleet::evaluate(collected, &options, start_unix_ns)?;
        report.faults = outcomes;
        super::write_json(args.json.as_deref(), &report)?;
    }
    Ok(())
}

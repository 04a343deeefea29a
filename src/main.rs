//! `swarm`: the command of the swarm runtime.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use swarm::eval::{self, EvalOptions};
use swarm_sensor_model::BeamModel;
use swarm_sim::Scenario;

#[derive(Parser)]
#[command(name = "swarm", version, about = "Collaborative detection of transport vehicles from 2D laser scans")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum MapCommand {
    /// Build a map from scans with poses: CARMEN logs (laser poses) or `swarm record`
    /// recordings (vehicle pose ∘ sensor mount of every scan).
    Build {
        /// A CARMEN log (.log, .clf) or a recording (.mcap, or a folder of rotated files); repeatable.
        #[arg(long, required = true)]
        from: Vec<PathBuf>,
        /// The map's YAML file (its PGM image is written beside it).
        #[arg(long)]
        out: PathBuf,
        /// Cell size (m).
        #[arg(long, default_value_t = 0.05, value_parser = positive_metres)]
        resolution: f64,
        /// Re-estimate every scan's pose by matching it against the scans before it, the
        /// recorded poses (a log's odometry) only predicting it: for logs whose poses drift.
        #[arg(long)]
        scan_match: bool,
        /// Write each scan's pose (CSV `scan,x,y,theta,score,matched`) to this file.
        #[arg(long)]
        poses: Option<PathBuf>,
    },
    /// Localise a CARMEN log on its odometry and scans in a map, as the localise stage does,
    /// and compare every estimate with reference poses (those `build --scan-match --poses`
    /// wrote, the map's own frame).
    Localise {
        /// The CARMEN log (.log, .clf).
        #[arg(long)]
        from: PathBuf,
        /// The map's YAML file.
        #[arg(long)]
        map: PathBuf,
        /// Reference poses (CSV `scan,x,y,theta,…`); the first is the initial pose.
        #[arg(long)]
        reference: PathBuf,
        /// Scans per second (the log states no times).
        #[arg(long, default_value_t = 5.0)]
        rate_hz: f64,
        /// Write the figures as JSON to this file.
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

#[derive(Subcommand)]
enum Command {
    /// Run a scenario through the whole chain in one process and print the seed §4 figures.
    Eval {
        /// Scenario: a TOML file or the name of a built-in one (livinglab, livinglab-deployed,
        /// crossdock, narrow-aisles, busy-floor); default: livinglab.
        #[arg(long)]
        scenario: Option<String>,
        /// Every built-in scenario, one row each (with --json: a report per scenario).
        #[arg(long, conflicts_with_all = ["scenario", "peers", "random_phases", "svg", "print_default_scenario"])]
        all: bool,
        /// Generated halls, one row each and their mean and worst: `development` (seeds 1–8,
        /// parameters may be chosen on them), `held-out` (seeds 1001–1008) or seeds `A-B`.
        #[arg(long, value_name = "SET", conflicts_with_all = ["all", "scenario", "peers", "random_phases", "svg", "print_default_scenario"])]
        generated: Option<String>,
        /// Write the report as JSON to this file.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Ego scans to run (default: the scenario's `ego_scans`).
        #[arg(long)]
        scans: Option<usize>,
        /// Print the scenario (the built-in LivingLab one, or the one --scenario names) and exit.
        #[arg(long)]
        print_default_scenario: bool,
        /// Identity feature a verified vehicle needs (default 0.7).
        #[arg(long)]
        threshold: Option<f64>,
        /// Supporting beams a verified vehicle needs (default 5).
        #[arg(long)]
        min_support: Option<f64>,
        /// Set a verifier parameter (`[verify]` key = TOML value), e.g. `--verify end_check=true`;
        /// repeat for several.
        #[arg(long = "verify", value_name = "KEY=VALUE")]
        verify_set: Vec<String>,
        /// Set a candidate parameter (`[classify]` key = TOML value), e.g. `--classify
        /// structure_length=0.9`; repeat for several.
        #[arg(long = "classify", value_name = "KEY=VALUE")]
        classify_set: Vec<String>,
        /// Use the reported poses as they are: no alignment of the scans to the map.
        #[arg(long)]
        no_align: bool,
        /// Verify without the static map prior (the seed's single-frame method alone).
        #[arg(long)]
        no_static_map: bool,
        /// Tell every vehicle the simulator's pose (plus the scenario's `pose_sigma_*`) instead
        /// of running each on its own odometry and localisation.
        #[arg(long)]
        truth_poses: bool,
        /// Place every beam from the pose at the first beam (no motion compensation).
        #[arg(long)]
        no_deskew: bool,
        /// Merge rule: `seed` (|Δt| + bounds ≤ 10 ms) or `motion` (observed vehicles moved
        /// ≤ 2.5 cm at ≤ 1 m/s, i.e. 25 ms).
        #[arg(long, default_value = "seed")]
        merge_rule: String,
        /// The peer vehicles (comma-separated; default: the scenario's).
        #[arg(long, value_delimiter = ',')]
        peers: Vec<u32>,
        /// Give every peer a random scan phase (uniform over one period) from this seed.
        #[arg(long)]
        random_phases: Option<u64>,
        /// Draw one ego frame (map, scans, candidates, verified vehicles, truth, misses) as SVG.
        #[arg(long)]
        svg: Option<PathBuf>,
        /// The ego scan to draw (default: the middle one of the run).
        #[arg(long, requires = "svg")]
        svg_scan: Option<u64>,
        /// Write the frames the tracking figures come from (CSV `frame,kind,id,x,y`: `o` a
        /// vehicle to track, `h` a track) to this file.
        #[arg(long)]
        mot_frames: Option<PathBuf>,
        /// Leave out the object lists of the scenario's `share_peers` (their perception is not
        /// run): the ego's own scans and the fused peers' only.
        #[arg(long)]
        no_shared_lists: bool,
    },
    /// Run the vehicle: every stage its own process, supervised (default: the simulated
    /// LivingLab vehicle 0 with two simulated peers).
    Run {
        /// Vehicle configuration (TOML); default: the built-in simulated vehicle.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Stop by itself after this many seconds.
        #[arg(long, value_parser = positive_seconds)]
        duration: Option<f64>,
        /// iceoryx2 resource prefix (overrides the configuration's).
        #[arg(long)]
        prefix: Option<String>,
        /// Print the built-in configuration and exit.
        #[arg(long)]
        print_default_config: bool,
    },
    /// Run the process pipeline at the S300 rate and print end-to-end latency percentiles,
    /// dropped scans and the in-process chain as the baseline.
    Bench {
        /// Measured seconds (after 3 s of warm-up).
        #[arg(long, default_value_t = 60.0, value_parser = positive_seconds)]
        duration: f64,
        /// Run `stress-ng --cpu 2` alongside.
        #[arg(long)]
        stress: bool,
        /// Vehicle configuration (scheduling policy, priorities, CPUs).
        #[arg(long)]
        config: Option<PathBuf>,
        /// Write the report as JSON to this file.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Measure the pipeline a second time with `swarm record` recording every topic.
        #[arg(long)]
        record: bool,
        /// Draw the latency distributions as SVG.
        #[arg(long)]
        plot: Option<PathBuf>,
    },
    /// Show the stages of a running instance: pid, state, restarts, rates, latency, gate counts.
    Status {
        /// iceoryx2 resource prefix of the instance.
        #[arg(long, default_value = swarm_runtime::DEFAULT_PREFIX)]
        prefix: String,
    },
    /// Record a running instance's topics into MCAP (CDR messages with ros2msg schemas; log time
    /// is each message's fleet stamp). Joins read-only: the pipeline never waits for it.
    Record {
        /// iceoryx2 resource prefix of the instance.
        #[arg(long, default_value = swarm_runtime::DEFAULT_PREFIX)]
        prefix: String,
        /// The MCAP file; with rotation `<stem>_000.mcap`, `<stem>_001.mcap`, … beside it.
        #[arg(long, short)]
        output: PathBuf,
        /// Stop after this many seconds (default: at Ctrl-C or when the instance ends).
        #[arg(long, value_parser = positive_seconds)]
        duration: Option<f64>,
        /// Record only these topics (repeat; a trailing `*` matches a prefix, e.g. `v*`, `status/*`).
        #[arg(long = "topic")]
        topics: Vec<String>,
        /// Start a new file at this size (MB).
        #[arg(long, value_parser = positive_seconds)]
        max_file_mb: Option<f64>,
        /// Start a new file when one spans this many seconds.
        #[arg(long, value_parser = positive_seconds)]
        max_file_s: Option<f64>,
        /// Messages buffered between receiving and writing; beyond, messages are dropped and counted.
        #[arg(long, default_value_t = 256)]
        queue: usize,
        /// Nice value of the recorder (0–19): the pipeline's stages come first on a busy CPU.
        #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(i32).range(0..=19))]
        nice: i32,
    },
    /// Replay a recording's scans: through a fresh process pipeline (default), or through the
    /// chain in one process (`--in-process`, deterministic).
    Replay {
        /// The recording (`swarm record`).
        file: PathBuf,
        /// Vehicle configuration for the pipeline (ego, parameters, map); default: the built-in.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Playback speed (× recorded pace).
        #[arg(long, value_parser = positive_seconds, default_value_t = 1.0)]
        rate: f64,
        /// As fast as the pipeline takes them: each ego scan once the previous one's detections
        /// are out (in-process: as fast as the chain runs).
        #[arg(long)]
        max: bool,
        /// Run the chain in this process instead of the stage processes.
        #[arg(long)]
        in_process: bool,
        /// Write every detection set as a JSON line to this file (with `--in-process`).
        #[arg(long, requires = "in_process")]
        json: Option<PathBuf>,
        /// iceoryx2 resource prefix of the fresh instance (process pipeline).
        #[arg(long)]
        prefix: Option<String>,
    },
    /// Serve a running instance live to Foxglove (WebSocket protocol, well-known schemas, map
    /// frame): scans, transforms, points, lines, candidates, verified vehicles, status as JSON.
    View {
        /// iceoryx2 resource prefix of the instance.
        #[arg(long, default_value = swarm_runtime::DEFAULT_PREFIX)]
        prefix: String,
        /// Address to serve on (port 0: any free port; the bound one is printed).
        #[arg(long, default_value = "127.0.0.1:8765")]
        listen: String,
        /// Stop after this many seconds.
        #[arg(long, value_parser = positive_seconds)]
        duration: Option<f64>,
        /// Vehicle configuration (for the outlines drawn); default: the built-in.
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Serve the fleet-wide picture to Foxglove: every vehicle's pose, shared tracks and
    /// collision warning, from the fleet's Zenoh network (any machine that reaches it).
    FleetView {
        /// A configuration with the fleet's `[link]` (fleet name, key file, roster): e.g. one
        /// vehicle's.
        #[arg(long)]
        config: PathBuf,
        /// Zenoh endpoint to connect to (repeatable); default: the configuration's own listen
        /// and connect endpoints.
        #[arg(long)]
        connect: Vec<String>,
        /// Address to serve Foxglove on (port 0: any free port; the bound one is printed).
        #[arg(long, default_value = "127.0.0.1:8766")]
        listen: String,
        /// Stop after this many seconds.
        #[arg(long, value_parser = positive_seconds)]
        duration: Option<f64>,
        /// Write what was seen (per vehicle) to this JSON file at the end.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Occupancy maps for the static-map prior (ROS map_server YAML + PGM).
    Map {
        #[command(subcommand)]
        action: MapCommand,
    },
    /// Convert a recording (`swarm record`) into MCAP with Foxglove's well-known schemas.
    ExportFoxglove {
        /// The recording.
        input: PathBuf,
        /// The Foxglove MCAP file to write.
        #[arg(long, short)]
        output: PathBuf,
        /// Vehicle configuration (for the outlines drawn); default: the built-in.
        #[arg(long)]
        config: Option<PathBuf>,
    },
    /// Kill random stages with SIGKILL every few seconds (and the supervisor at the end);
    /// report how fast each was back, detection gaps, resident memory, what was left behind.
    Soak {
        /// Seconds of killing (e.g. 600 for the 10-minute soak).
        #[arg(long, default_value_t = 600.0, value_parser = positive_seconds)]
        duration: f64,
        /// Seconds between kills.
        #[arg(long, default_value_t = 6.0, value_parser = positive_seconds)]
        kill_every: f64,
        /// Seed of the choice of stage.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Vehicle configuration (default: the built-in one).
        #[arg(long)]
        config: Option<PathBuf>,
        /// iceoryx2 prefix of the soaked instance.
        #[arg(long, default_value = "soak_")]
        prefix: String,
        /// Write the report as JSON to this file.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// List the topics of a running instance: type, publishers, subscribers, rate.
    Topics {
        /// iceoryx2 resource prefix of the instance.
        #[arg(long, default_value = swarm_runtime::DEFAULT_PREFIX)]
        prefix: String,
        /// Seconds to measure the rates over.
        #[arg(long, value_parser = positive_seconds, default_value_t = 1.0)]
        window: f64,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Print the messages of a topic of a running instance (a summary line each, or JSON lines).
    Echo {
        /// The topic, e.g. `ego/detections` (see `swarm topics`).
        topic: String,
        /// iceoryx2 resource prefix of the instance.
        #[arg(long, default_value = swarm_runtime::DEFAULT_PREFIX)]
        prefix: String,
        /// One JSON object per line.
        #[arg(long)]
        json: bool,
        /// Stop after this many messages.
        #[arg(long)]
        count: Option<u64>,
        /// Stop after this many seconds.
        #[arg(long, value_parser = positive_seconds)]
        duration: Option<f64>,
    },
    /// Measure the rate of a topic of a running instance (like `ros2 topic hz`).
    Hz {
        /// The topic.
        topic: String,
        /// iceoryx2 resource prefix of the instance.
        #[arg(long, default_value = swarm_runtime::DEFAULT_PREFIX)]
        prefix: String,
        /// Messages in the statistics window.
        #[arg(long, default_value_t = 100)]
        window: usize,
        /// Stop after this many messages.
        #[arg(long)]
        count: Option<u64>,
        /// Stop after this many seconds.
        #[arg(long, value_parser = positive_seconds)]
        duration: Option<f64>,
    },
    /// Measure clock synchronisation: a master and a client with a simulated vehicle clock
    /// (known offset and drift) through the link emulator; prints |error| statistics per filter.
    ClockEval {
        /// ideal, normal-5-3, busy-wlan, asym-bursty or asym-mirror; repeat for several; default: all.
        #[arg(long)]
        profile: Vec<String>,
        /// Write `{profile: {filter: {max_ms, …, bound_coverage}}}` to this file.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Samples measured per profile, after the warm-up.
        #[arg(long, default_value_t = 600)]
        samples: usize,
        /// Samples before measuring (the fit needs ~20 s of history to settle).
        #[arg(long, default_value_t = 400)]
        warmup: usize,
        /// Poll interval (ms).
        #[arg(long, default_value_t = 50.0)]
        poll_ms: f64,
        /// Emulator seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// A master already running elsewhere (it must serve this host's clock), instead of one
        /// started here.
        #[arg(long)]
        server: Option<std::net::SocketAddr>,
        /// Also run chronyd (-x) as a client through the same emulator and report it beside ours.
        #[arg(long)]
        chrony: bool,
        /// A profile of your own, measured after the named ones: client → server model (syntax
        /// of `swarm netem --up`).
        #[arg(long, requires = "down")]
        up: Option<String>,
        /// Server → client model of that profile.
        #[arg(long, requires = "up")]
        down: Option<String>,
    },
    /// Serve fleet time (NTPv4 server role) on an address until SIGINT/SIGTERM.
    ClockServe {
        /// Address to listen on.
        #[arg(long, default_value = "127.0.0.1:11230")]
        listen: std::net::SocketAddr,
        /// Testing: step the served time by `--step-ms` this many seconds after start.
        #[arg(long, requires = "step_ms")]
        step_after_s: Option<f64>,
        /// Testing: size of the step (ms).
        #[arg(long)]
        step_ms: Option<f64>,
    },
    /// The link emulator: a UDP proxy that delays and drops datagrams per direction (sch_netem
    /// stand-in) until SIGINT/SIGTERM.
    Netem {
        /// Address clients send to.
        #[arg(long)]
        listen: std::net::SocketAddr,
        /// Where datagrams go.
        #[arg(long)]
        upstream: std::net::SocketAddr,
        #[command(flatten)]
        link: LinkModel,
        /// Seed of the delay draws.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Deliver each direction in order (a delayed datagram holds back the ones behind it, as
        /// a WLAN's MAC retries do) instead of letting later ones overtake.
        #[arg(long)]
        in_order: bool,
    },
    /// A simulated fleet on this machine: N vehicles, each its own supervisor and iceoryx2
    /// instance with only its own simulated scanner, linked over Zenoh (network namespaces as
    /// root, loopback otherwise); vehicle 0 is the clock master. Prints vehicle 0's detections.
    Fleet {
        /// Vehicles (2–6: the LivingLab scenario's vehicles 0 … N−1).
        #[arg(long, default_value_t = 3)]
        vehicles: u32,
        /// Stop by itself after this many seconds.
        #[arg(long)]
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
        /// With --eval: write both reports as JSON (`{"link": …, "single_host": …}`).
        #[arg(long, requires = "eval")]
        json: Option<PathBuf>,
        /// Merge rule of every vehicle: seed or motion.
        #[arg(long, default_value = "seed")]
        merge_rule: String,
        /// Every follower on a random scan phase from this seed (real scanners run free).
        #[arg(long)]
        random_phases: Option<u64>,
        /// Zenoh over mutual TLS (a fleet CA and certificate are made in the fleet's directory).
        #[arg(long)]
        tls: bool,
        /// The vehicles carry the simulator's poses (no `[localise]`; the evaluation likewise).
        #[arg(long)]
        truth_poses: bool,
    },
    /// What the vehicle-to-vehicle link costs: link age beside plain UDP on the same path (direct
    /// and through emulator profiles), bytes per scan and per second, and the ego's CPU per scan
    /// with N peers of which 3 are in range.
    LinkBench {
        /// Measured seconds per run.
        #[arg(long, default_value_t = 30.0)]
        duration: f64,
        /// Emulator profiles for the link-age runs (repeat; default: busy-wlan).
        #[arg(long)]
        profile: Vec<String>,
        /// Roster sizes of the peer runs (comma-separated; empty: none).
        #[arg(long, value_delimiter = ',', default_value = "1,3,5,10,20")]
        peers: Vec<usize>,
        /// Write the report as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Install the runtime as a systemd service on this vehicle computer: binary, configuration,
    /// fleet key, unit (restart on failure, CAP_SYS_NICE, journal), README.
    InstallService {
        /// Stage everything under this directory instead of / (the unit keeps the final paths).
        #[arg(long, default_value = "/")]
        root: PathBuf,
        /// Vehicle configuration to install as /etc/swarm/vehicle.toml.
        #[arg(long)]
        config: Option<PathBuf>,
        /// Fleet key to install as /etc/swarm/fleet.key.
        #[arg(long)]
        key: Option<PathBuf>,
    },
    /// Run one stage process (the supervisor starts these; config in SWARM_STAGE_CONFIG).
    #[command(hide = true)]
    Stage {
        /// clock, scanner, transform, segment, classify or detect.
        kind: String,
        /// Stage name (its heartbeat topic).
        name: String,
    },
    /// Learn beam-model parameters (EM) from readings at known distances; prints them as TOML.
    Calibrate {
        /// Readings: one `z` or `z z_true` per line (m).
        #[arg(long)]
        readings: PathBuf,
        /// True range of single-column readings (m).
        #[arg(long)]
        distance: Option<f64>,
        /// Maximum range of the sensor (m).
        #[arg(long, default_value_t = 30.0)]
        range_max: f64,
    },
}

/// A link emulator's models: a built-in profile, or one model per direction.
#[derive(clap::Args, Debug, Clone)]
struct LinkModel {
    /// A built-in profile: ideal, normal-5-3, busy-wlan.
    #[arg(long, conflicts_with_all = ["up", "down"])]
    profile: Option<String>,
    /// Client → server model: const:MS, normal:MEAN,STD or bursty:BASE,EXP_MEAN,P,MAX, optionally /loss=P.
    #[arg(long, requires = "down")]
    up: Option<String>,
    /// Server → client model (same syntax).
    #[arg(long, requires = "up")]
    down: Option<String>,
}

/// A `--duration`: a positive, finite number of seconds.
/// The vehicle configuration in `path`, or the built-in one.
fn load_vehicle_config(path: Option<&std::path::Path>) -> Result<swarm::supervisor::config::VehicleConfig, String> {
    let text = match path {
        Some(p) => std::fs::read_to_string(p).map_err(|e| format!("cannot read {}: {e}", p.display()))?,
        None => swarm::supervisor::config::DEFAULT_VEHICLE_TOML.to_string(),
    };
    swarm::supervisor::config::VehicleConfig::from_toml(&text)
        .map_err(|e| format!("{}: {e}", path.map_or("built-in configuration".to_string(), |p| p.display().to_string())))
}

fn positive_metres(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 && v <= 10.0 => Ok(v),
        Ok(v) => Err(format!("{v}: must be a positive length up to 10 m")),
        Err(e) => Err(format!("{s:?}: {e}")),
    }
}

fn positive_seconds(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 && v < 1e9 => Ok(v),
        Ok(v) => Err(format!("{v}: must be a positive number of seconds")),
        Err(e) => Err(format!("{s:?}: {e}")),
    }
}

/// Counts heap allocations so stage heartbeats can show that the per-scan path makes none.
struct CountingAllocator;

static ALLOCATIONS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

// SAFETY: forwards to the system allocator; the counter is a relaxed atomic (no allocation).
unsafe impl std::alloc::GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        unsafe { std::alloc::System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: std::alloc::Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        unsafe { std::alloc::System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        unsafe { std::alloc::System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        unsafe { std::alloc::System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("swarm: {e}");
            ExitCode::FAILURE
        }
    }
}

/// `swarm eval --all / --generated --json FILE`: a report per scenario, by name.
fn write_rows_json(
    path: Option<&std::path::Path>,
    rows: &[(String, &str, eval::EvalReport)],
) -> Result<(), Box<dyn std::error::Error>> {
    let Some(path) = path else { return Ok(()) };
    let map: std::collections::BTreeMap<&str, &eval::EvalReport> = rows.iter().map(|(n, _, r)| (n.as_str(), r)).collect();
    std::fs::write(path, serde_json::to_string_pretty(&map)?).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    Ok(())
}

fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    match cli.command {
        Command::Eval {
            scenario,
            all,
            generated,
            json,
            scans,
            print_default_scenario,
            threshold,
            min_support,
            verify_set,
            classify_set,
            no_align,
            no_static_map,
            truth_poses,
            no_deskew,
            merge_rule,
            peers,
            random_phases,
            svg,
            svg_scan,
            mot_frames,
            no_shared_lists,
        } => {
            let generated_seed = |name: &str| name.strip_prefix("generated-").and_then(|n| n.parse::<u64>().ok());
            let scenario_text = match &scenario {
                None => swarm_sim::DEFAULT_SCENARIO_TOML.to_string(),
                Some(name) => match swarm_sim::BUILTIN_SCENARIOS.iter().find(|(n, _, _)| n == name) {
                    Some((_, _, text)) => text.to_string(),
                    None => match generated_seed(name) {
                        Some(seed) => toml::to_string(&swarm_sim::generated(seed)?)?,
                        None => std::fs::read_to_string(name).map_err(|e| {
                            format!("--scenario {name}: not a built-in or generated-SEED scenario, and cannot read the file: {e}")
                        })?,
                    },
                },
            };
            if print_default_scenario {
                print!("{scenario_text}");
                return Ok(());
            }
            let gate_tolerance_ns = match merge_rule.as_str() {
                "seed" => swarm_detect::gate::MergeGate::DEFAULT_TOLERANCE_NS,
                "motion" => 25_000_000,
                other => return Err(format!("--merge-rule {other:?}: seed or motion").into()),
            };
            let verify_overrides = overrides("--verify", &verify_set)?;
            let classify_overrides = overrides("--classify", &classify_set)?;
            let config_for = |scenario: &Scenario| -> Result<swarm::chain::ChainConfig, String> {
                let mut config = eval::chain_config_for(scenario);
                config.align.enabled = !no_align;
                if let Some(t) = threshold {
                    config.verify.threshold = t;
                }
                if let Some(m) = min_support {
                    config.verify.min_support = m;
                }
                config.verify = overlay(config.verify, &verify_overrides, "--verify")?;
                config.verify.validate().map_err(|e| format!("--verify: {e}"))?;
                config.classify = overlay(config.classify, &classify_overrides, "--classify")?;
                config.classify.validate().map_err(|e| format!("--classify: {e}"))?;
                Ok(config)
            };
            let options = EvalOptions {
                scans,
                progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
                static_map: !no_static_map,
                gate_tolerance_ns,
                truth_poses,
                deskew: !no_deskew,
                shared_lists: !no_shared_lists,
                ..Default::default()
            };
            if let Some(set) = generated {
                let seeds = match set.as_str() {
                    "development" => swarm_sim::GENERATED_DEVELOPMENT,
                    "held-out" => swarm_sim::GENERATED_HELD_OUT,
                    range => {
                        let parsed = range.split_once('-').and_then(|(a, b)| Some((a.parse().ok()?, b.parse().ok()?)));
                        match parsed {
                            Some((a, b)) if a <= b => a..=b,
                            _ => return Err(format!("--generated {range}: development, held-out or seeds A-B").into()),
                        }
                    }
                };
                let role = |seed: u64| {
                    if swarm_sim::GENERATED_DEVELOPMENT.contains(&seed) {
                        "development"
                    } else if swarm_sim::GENERATED_HELD_OUT.contains(&seed) {
                        "held-out"
                    } else {
                        "other"
                    }
                };
                let mut rows = Vec::new();
                for seed in seeds {
                    let scenario = swarm_sim::generated(seed)?;
                    let report = eval::run(scenario.clone(), &config_for(&scenario)?, &options);
                    rows.push((scenario.name, role(seed), report));
                }
                eval::print_rows(&rows);
                eval::print_mean_and_worst(&rows);
                eval::print_false_warnings_pooled(&rows);
                return write_rows_json(json.as_deref(), &rows);
            }
            if all {
                let mut rows = Vec::new();
                for (name, role, _) in swarm_sim::BUILTIN_SCENARIOS {
                    let scenario = Scenario::builtin(name).expect("listed");
                    let report = eval::run(scenario.clone(), &config_for(&scenario)?, &options);
                    rows.push((name.to_string(), role.label(), report));
                }
                eval::print_rows(&rows);
                eval::print_tracking_rows(&rows);
                eval::print_warning_rows(&rows);
                return write_rows_json(json.as_deref(), &rows);
            }
            let name = scenario.as_deref().unwrap_or("livinglab");
            let mut scenario = Scenario::from_toml(&scenario_text).map_err(|e| format!("{name}: {e}"))?;
            if !peers.is_empty() {
                if let Some(p) = peers.iter().find(|&&p| scenario.vehicle(p).is_none() || p == scenario.ego) {
                    return Err(format!("--peers: vehicle {p} is not a peer vehicle of the scenario").into());
                }
                scenario.peers = peers;
            }
            if let Some(seed) = random_phases {
                let period = 1.0 / scenario.sensor.scan_rate_hz;
                let phases = swarm::eval::random_phases(seed, scenario.peers.len(), period);
                for (&p, phase) in scenario.peers.clone().iter().zip(phases) {
                    if let Some(v) = scenario.vehicles.iter_mut().find(|v| v.id == p) {
                        v.scan_phase_s = phase;
                    }
                }
            }
            let config = config_for(&scenario)?;
            let middle = scans.unwrap_or(scenario.ego_scans) as u64 / 2;
            let options = EvalOptions {
                picture_scan: svg.as_ref().map(|_| svg_scan.unwrap_or(middle)),
                record_mot: mot_frames.is_some(),
                ..options
            };
            let report = eval::run(scenario, &config, &options);
            report.print();
            if let Some(path) = &mot_frames {
                std::fs::write(path, &report.mot_frames).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
            }
            if let Some(path) = &svg {
                let scene = report.picture.as_ref().ok_or("--svg-scan: that ego scan is not in the run")?;
                swarm::plot::scene_svg(scene, path).map_err(|e| format!("{}: {e}", path.display()))?;
                println!("ego frame drawn into {}", path.display());
            }
            if let Some(path) = json {
                std::fs::write(&path, serde_json::to_string_pretty(&report)?)
                    .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
            }
            Ok(())
        }
        Command::Run { config, duration, prefix, print_default_config } => {
            if print_default_config {
                print!("{}", swarm::supervisor::config::DEFAULT_VEHICLE_TOML);
                return Ok(());
            }
            swarm_runtime::init_logging();
            let cfg = load_vehicle_config(config.as_deref())?;
            let options = swarm::supervisor::RunOptions {
                duration: duration.map(std::time::Duration::from_secs_f64),
                prefix,
                until_sequence: None,
            };
            swarm::supervisor::run(&cfg, &options)
        }
        Command::Record { prefix, output, duration, topics, max_file_mb, max_file_s, queue, nice } => {
            let signals = swarm::TerminationSignals::block()?;
            let options = swarm::record::RecordOptions {
                prefix,
                output,
                duration: duration.map(std::time::Duration::from_secs_f64),
                topics,
                max_file_bytes: max_file_mb.map(|mb| (mb * 1e6) as u64),
                max_file_duration: max_file_s.map(std::time::Duration::from_secs_f64),
                queue,
                nice,
            };
            let report = swarm::record::record(&options, Some(&signals))?;
            report.print();
            Ok(())
        }
        Command::Replay { file, config, rate, max, in_process, json, prefix } => {
            let cfg = load_vehicle_config(config.as_deref())?;
            let (files, scans) = swarm::replay::read(&file)?;
            for cut in &scans.cuts {
                eprintln!("swarm: note: {cut} (replaying what came before)");
            }
            if in_process {
                use std::io::Write;
                let mut sink = match &json {
                    Some(p) => Some(std::io::BufWriter::new(
                        std::fs::File::create(p).map_err(|e| format!("cannot create {}: {e}", p.display()))?,
                    )),
                    None => None,
                };
                let mut write_error = None;
                let report = swarm::replay::replay_in_process(&scans, &cfg, (!max).then_some(rate), |set| {
                    if let Some(out) = sink.as_mut() {
                        let line = serde_json::to_string(set).expect("a detection set serialises");
                        if let Err(e) = writeln!(out, "{line}") {
                            write_error.get_or_insert(e);
                        }
                    }
                })?;
                if let Some(e) = write_error {
                    return Err(format!("writing the detections: {e}").into());
                }
                if let Some(mut out) = sink {
                    out.flush()?;
                }
                println!(
                    "replayed {} ego scans ({:.1} s recorded) in {:.2} s: {:.1}× real time; {} foreign scans merged, \
                     {} refused by the gate, {} invalid, {} undecodable; {} vehicles detected",
                    report.ego_scans,
                    report.recorded_s,
                    report.elapsed_s,
                    report.speed(),
                    report.merged,
                    report.gate_refused,
                    report.invalid,
                    report.undecodable,
                    report.detections
                );
                return Ok(());
            }
            swarm_runtime::init_logging();
            let pace = if max { swarm::replay::Pace::Max } else { swarm::replay::Pace::Rate(rate) };
            let replay = swarm::replay::replay_config(&cfg, &files, &scans, pace)?;
            // The run ends with the last ego scan's detection set (the stages idle after their
            // last scan), or at the recorded span plus 2 s should that set never come.
            let started = std::time::Instant::now();
            let span = swarm::replay::span_s(&scans);
            let duration = std::time::Duration::from_secs_f64(span / if max { 1.0 } else { rate } + 2.0);
            let last = swarm::replay::ego_scans(&cfg, &scans)?.last().map(|s| s.header.sequence);
            swarm::supervisor::run(
                &replay,
                &swarm::supervisor::RunOptions { duration: Some(duration), prefix, until_sequence: last },
            )?;
            println!("replayed {span:.1} s of recording in {:.1} s", started.elapsed().as_secs_f64());
            Ok(())
        }
        Command::View { prefix, listen, duration, config } => {
            use std::io::Write;
            let cfg = load_vehicle_config(config.as_deref())?;
            let (host, port) = listen.rsplit_once(':').ok_or_else(|| format!("--listen {listen:?}: want HOST:PORT"))?;
            let port: u16 = port.parse().map_err(|e| format!("--listen {listen:?}: {e}"))?;
            let signals = swarm::TerminationSignals::block()?;
            let end = duration.map(|d| std::time::Instant::now() + std::time::Duration::from_secs_f64(d));
            let sent = swarm::view::serve(&prefix, host, port, cfg.classify, end, Some(&signals), |port| {
                println!("foxglove: ws://{host}:{port} (Foxglove: Open connection → Foxglove WebSocket)");
            })?;
            // stdout may be gone (a pipe whose reader ended): the summary is not worth a failure.
            let _ = writeln!(std::io::stdout(), "{sent} messages served");
            Ok(())
        }
        Command::FleetView { config, connect, listen, duration, json } => {
            let cfg = load_vehicle_config(Some(&config))?;
            let (host, port) = listen.rsplit_once(':').ok_or_else(|| format!("--listen {listen:?}: want HOST:PORT"))?;
            let port: u16 = port.parse().map_err(|e| format!("--listen {listen:?}: {e}"))?;
            let end = duration.map(|d| std::time::Instant::now() + std::time::Duration::from_secs_f64(d));
            let options = swarm::fleet_view::FleetViewOptions { connect, host: host.to_string(), port, end, max_speed: cfg.track.max_speed };
            let signals = swarm::TerminationSignals::block()?;
            let picture = swarm::fleet_view::run(&cfg, options, &signals)?;
            if let Some(path) = json {
                std::fs::write(&path, serde_json::to_string_pretty(&picture)?)?;
            }
            Ok(())
        }
        Command::Map { action: MapCommand::Build { from, out, resolution, scan_match, poses } } => {
            let mapping = scan_match.then(swarm_map::mapping::MappingConfig::default);
            println!("{}", swarm::map_build::build_to(&from, &out, resolution, mapping, poses.as_deref())?);
            Ok(())
        }
        Command::Map { action: MapCommand::Localise { from, map, reference, rate_hz, json } } => {
            let occupancy = swarm_map::OccupancyMap::load(&map)?;
            let reference = swarm::map_build::read_poses(&reference)?;
            let report = swarm::map_localise::localise_log(&from, &occupancy, &reference, Default::default(), rate_hz)?;
            println!("{report}");
            if let Some(path) = json {
                std::fs::write(&path, serde_json::to_string_pretty(&report)?)?;
            }
            Ok(())
        }
        Command::ExportFoxglove { input, output, config } => {
            let cfg = load_vehicle_config(config.as_deref())?;
            let files = swarm::replay::recording_files(&input)?;
            let n = swarm::view::export(&files, &output, cfg.classify)?;
            println!("{n} messages written to {}", output.display());
            Ok(())
        }
        Command::Soak { duration, kill_every, seed, config, prefix, json } => {
            let options = swarm::soak::SoakOptions {
                prefix,
                duration: std::time::Duration::from_secs_f64(duration),
                kill_every: std::time::Duration::from_secs_f64(kill_every),
                seed,
                config,
            };
            let report = swarm::soak::run(&options, &std::env::current_exe()?)?;
            report.print();
            if let Some(path) = json {
                std::fs::write(&path, serde_json::to_string_pretty(&report)?)?;
            }
            Ok(())
        }
        Command::Topics { prefix, window, json } => {
            let rows = swarm::topic_tools::topics(&prefix, std::time::Duration::from_secs_f64(window))?;
            if json {
                println!("{}", serde_json::to_string_pretty(&rows)?);
            } else {
                swarm::topic_tools::print_topics(&rows);
            }
            Ok(())
        }
        Command::Echo { topic, prefix, json, count, duration } => {
            let signals = swarm::TerminationSignals::block()?;
            let until = swarm::topic_tools::Until { count, duration: duration.map(std::time::Duration::from_secs_f64) };
            swarm::topic_tools::echo(&prefix, &topic, json, until, Some(&signals))?;
            Ok(())
        }
        Command::Hz { topic, prefix, window, count, duration } => {
            let signals = swarm::TerminationSignals::block()?;
            let until = swarm::topic_tools::Until { count, duration: duration.map(std::time::Duration::from_secs_f64) };
            swarm::topic_tools::hz(&prefix, &topic, window, until, Some(&signals))?;
            Ok(())
        }
        Command::Status { prefix } => swarm::supervisor::print_status(&prefix),
        Command::InstallService { root, config, key } => {
            let done = swarm::install::install(&std::env::current_exe()?, &swarm::install::InstallOptions { root, config, key })?;
            for line in done {
                println!("{line}");
            }
            Ok(())
        }
        Command::LinkBench { duration, profile, peers, json } => {
            if !(duration.is_finite() && duration > 0.0) {
                return Err("--duration must be a positive number of seconds".into());
            }
            let options = swarm::link_bench::LinkBenchOptions {
                duration: std::time::Duration::from_secs_f64(duration),
                profiles: if profile.is_empty() { vec!["busy-wlan".into()] } else { profile },
                peer_counts: peers,
            };
            let report = swarm::link_bench::run(&std::env::current_exe()?, &options)?;
            report.print();
            if let Some(path) = json {
                std::fs::write(&path, serde_json::to_string_pretty(&report)?)?;
            }
            Ok(())
        }
        Command::Fleet {
            vehicles,
            duration,
            loopback,
            link,
            dir,
            print_every,
            eval,
            json,
            merge_rule,
            random_phases,
            tls,
            truth_poses,
        } => {
            if !["seed", "motion"].contains(&merge_rule.as_str()) {
                return Err(format!("--merge-rule {merge_rule:?}: seed or motion").into());
            }
            if vehicles < 2 {
                return Err("--vehicles: at least 2".into());
            }
            if duration.is_some_and(|d| !(d.is_finite() && d > 0.0)) {
                return Err("--duration must be a positive number of seconds".into());
            }
            swarm_runtime::init_logging();
            let network = if loopback { swarm::fleet::Network::Loopback } else { swarm::fleet::Network::detect() };
            let signals = swarm::TerminationSignals::block()?;
            let options = swarm::fleet::FleetOptions {
                vehicles,
                duration: duration.map(std::time::Duration::from_secs_f64),
                network,
                emulator: match (link.profile, link.up, link.down) {
                    (Some(p), _, _) => Some(swarm::fleet::Emulation::Profile(p)),
                    (None, Some(u), Some(d)) => Some(swarm::fleet::Emulation::Models(u, d)),
                    _ => None,
                },
                print_every,
                extra_config: String::new(),
                scanner_extra: String::new(),
                dir,
                prefix_base: format!("fleet{}_", std::process::id()),
                merge_rule,
                phases: random_phases.map(|seed| swarm::fleet::FleetOptions::random_phases(vehicles, seed)),
                tls,
                truth_poses,
            };
            let mut fleet = swarm::fleet::Fleet::start(&std::env::current_exe()?, &options)?;
            eprintln!(
                "fleet of {vehicles} vehicles ({network:?}) in {}; `swarm status --prefix {}` shows vehicle 0",
                fleet.dir().display(),
                fleet.prefixes[0]
            );
            let mut collector = if eval { Some(swarm::fleet::DetectionCollector::new(&fleet.prefixes[0])?) } else { None };
            let result = fleet.wait(options.duration, collector.as_mut());
            let collected = collector.take().map(|c| c.into_data());
            drop(fleet);
            drop(signals);
            result?;
            if let Some(collected) = collected {
                let report = swarm::fleet::evaluate(collected, &options)?;
                if let Some(path) = json {
                    std::fs::write(&path, serde_json::to_string_pretty(&report)?)?;
                }
            }
            Ok(())
        }
        Command::Bench { duration, stress, config, json, record, plot } => {
            let config = match config {
                Some(p) => Some(std::fs::read_to_string(&p).map_err(|e| format!("cannot read {}: {e}", p.display()))?),
                None => None,
            };
            let options =
                swarm::bench::BenchOptions { duration: std::time::Duration::from_secs_f64(duration), stress, config, record };
            let report = swarm::bench::run(&options)?;
            report.print();
            if let Some(path) = &plot {
                report.plot(path).map_err(|e| format!("{}: {e}", path.display()))?;
                println!("latency distribution drawn into {}", path.display());
            }
            if let Some(path) = json {
                std::fs::write(&path, serde_json::to_string_pretty(&report)?)?;
            }
            Ok(())
        }
        Command::ClockEval { profile, json, samples, warmup, poll_ms, seed, server, chrony, up, down } => {
            let custom = match (up, down) {
                (Some(u), Some(d)) => Some((
                    format!("up {u} down {d}"),
                    swarm_netem::Profile { up: swarm_netem::Link::parse(&u)?, down: swarm_netem::Link::parse(&d)? },
                )),
                _ => None,
            };
            let names: Vec<String> = if profile.is_empty() && custom.is_none() {
                swarm_netem::Profile::NAMES.iter().map(|s| s.to_string()).collect()
            } else {
                profile
            };
            let opts = swarm::clock_eval::ClockEvalOptions {
                samples,
                warmup,
                poll_interval: std::time::Duration::from_secs_f64(poll_ms / 1e3),
                seed,
                server,
                chrony,
                ..Default::default()
            };
            let mut profiles = Vec::new();
            for name in names {
                let p = swarm_netem::Profile::named(&name)
                    .ok_or_else(|| format!("unknown profile {name:?}; known: {}", swarm_netem::Profile::NAMES.join(", ")))?;
                profiles.push((name, p));
            }
            profiles.extend(custom);
            let mut reports = std::collections::BTreeMap::new();
            for (name, p) in &profiles {
                let r = swarm::clock_eval::run_profile(name, *p, &opts)?;
                print!("{}", swarm::clock_eval::render(name, &r, &opts));
                reports.insert(name.clone(), r.filters);
            }
            if let Some(path) = json {
                std::fs::write(&path, serde_json::to_string_pretty(&reports)?)
                    .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
            }
            Ok(())
        }
        Command::ClockServe { listen, step_after_s, step_ms } => {
            let mut clock = swarm_clock::soft_clock::SoftClock::HOST;
            if let (Some(after), Some(ms)) = (step_after_s, step_ms) {
                let at = swarm_clock::soft_clock::host_now_ns() + (after * 1e9) as i64;
                clock.step = Some((at, (ms * 1e6) as i64));
            }
            let signals = swarm::TerminationSignals::block()?;
            let server = swarm_clock::service::ServerThread::start(listen, clock)?;
            eprintln!("serving fleet time on {}", server.addr());
            signals.wait()?;
            let c = server.stop()?;
            eprintln!(
                "replied {}, dropped {} (truncated {}, malformed {}, wrong mode {})",
                c.replied,
                c.dropped(),
                c.truncated,
                c.malformed,
                c.wrong_mode
            );
            Ok(())
        }
        Command::Netem { listen, upstream, link, seed, in_order } => {
            let mut p = match (link.profile, link.up, link.down) {
                (Some(name), _, _) => swarm_netem::Profile::named(&name)
                    .ok_or_else(|| format!("unknown profile {name:?}; known: {}", swarm_netem::Profile::NAMES.join(", ")))?,
                (None, Some(up), Some(down)) => {
                    swarm_netem::Profile { up: swarm_netem::Link::parse(&up)?, down: swarm_netem::Link::parse(&down)? }
                }
                _ => return Err("give --profile or both --up and --down".into()),
            };
            p.up.in_order = in_order;
            p.down.in_order = in_order;
            let signals = swarm::TerminationSignals::block()?;
            let proxy = swarm_netem::Proxy::start(listen, upstream, p, seed)?;
            eprintln!("emulating {p:?} on {} → {upstream}", proxy.front_addr());
            signals.wait()?;
            let c = proxy.counters();
            let get = |a: &std::sync::atomic::AtomicU64| a.load(std::sync::atomic::Ordering::Relaxed);
            eprintln!(
                "up: forwarded {} lost {}; down: forwarded {} lost {}",
                get(&c.up_forwarded),
                get(&c.up_lost),
                get(&c.down_forwarded),
                get(&c.down_lost)
            );
            proxy.stop()?;
            Ok(())
        }
        Command::Stage { kind, name } => {
            swarm_runtime::init_logging();
            swarm_runtime::set_allocation_counter(|| ALLOCATIONS.load(std::sync::atomic::Ordering::Relaxed));
            let config = swarm_runtime::stage_config_text();
            let result = match kind.as_str() {
                "clock" => swarm_stages::clock::run(&name, &config),
                "scanner" => swarm_stages::scanner::run(&name, &config),
                "transform" => swarm_stages::transform::run(&name, &config),
                "segment" => swarm_stages::segment::run(&name, &config),
                "classify" => swarm_stages::classify::run(&name, &config),
                "detect" => swarm_stages::detect::run(&name, &config),
                "link" => swarm_stages::link::run(&name, &config),
                "localise" => swarm_stages::localise::run(&name, &config),
                other => return Err(format!("unknown stage kind {other:?}").into()),
            };
            result.map_err(|e| format!("stage {name}: {e}").into())
        }
        Command::Calibrate { readings, distance, range_max } => {
            let initial = BeamModel { range_max, ..BeamModel::sick_s300() };
            let report = swarm::calibrate::calibrate(&readings, distance, initial)?;
            let m = report.model;
            println!(
                "# {} readings used, {} skipped, {} EM iterations, mean log-likelihood {:.4}",
                report.readings, report.skipped, report.iterations, report.mean_log_likelihood
            );
            println!("z_hit = {:.6}\nz_short = {:.6}\nz_max = {:.6}\nz_rand = {:.6}", m.z_hit, m.z_short, m.z_max, m.z_rand);
            println!(
                "sigma_hit = {:.6}\nlambda_short = {:.6}\nrange_max = {}\nmax_range_tolerance = {}",
                m.sigma_hit, m.lambda_short, m.range_max, m.max_range_tolerance
            );
            Ok(())
        }
    }
}

/// `KEY=VALUE` settings (TOML values) of a flag such as `--verify`, as one table.
fn overrides(flag: &str, sets: &[String]) -> Result<toml::Table, String> {
    let mut table = toml::Table::new();
    for set in sets {
        let one: toml::Table = toml::from_str(set).map_err(|e| format!("{flag} {set}: not KEY=VALUE with a TOML value: {e}"))?;
        table.extend(one);
    }
    Ok(table)
}

/// `value` with the keys of `overrides` set (unknown keys are an error naming `flag`).
fn overlay<T: serde::Serialize + serde::de::DeserializeOwned>(
    value: T,
    overrides: &toml::Table,
    flag: &str,
) -> Result<T, String> {
    if overrides.is_empty() {
        return Ok(value);
    }
    let mut table = toml::Table::try_from(value).map_err(|e| e.to_string())?;
    table.extend(overrides.clone());
    table.try_into().map_err(|e| format!("{flag}: {e}"))
}

//! The vehicle configuration of `swarm run` (TOML). Unknown keys are errors.
//!
//! Every key has a default, the built-in configuration's value (`vehicle.toml`), so a file holds
//! only what differs: one `[[scanners]]` entry is a whole configuration. Two kinds of table are
//! exceptions by their nature: a table that starts a service (`[clock]`, `[localise]`, `[link]`,
//! `[[plugins]]`) runs it when present and not at all when absent, as in the built-in one; and
//! a few keys name something only the vehicle's owner knows (a plug-in's `command`, the fleet's
//! `key_file`). Defaults that depend on other keys: see `fill_dependent_defaults`.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use swarm_classify::ClassifyConfig;
use swarm_detect::VerifyConfig;
use swarm_segment::SegmentConfig;

/// The built-in configuration: the simulated LivingLab vehicle.
pub const DEFAULT_VEHICLE_TOML: &str = include_str!("vehicle.toml");

/// The same configuration with every key spelled out at its default and a comment each (what
/// `swarm run --print-default-config` prints); a test keeps the two equal.
pub const DEFAULT_VEHICLE_REFERENCE: &str = include_str!("vehicle-reference.toml");

/// Everything `swarm run` needs.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleConfig {
    /// Runtime settings.
    #[serde(default)]
    pub runtime: RuntimeSettings,
    /// Restart policy.
    #[serde(default)]
    pub restart: RestartPolicy,
    /// The ego vehicle.
    #[serde(default)]
    pub vehicle: VehicleSettings,
    /// The clock service (`swarm-clock` process config without `vehicle`); none: stages stamp
    /// with the host clock and their configured bound.
    #[serde(default)]
    pub clock: Option<toml::Table>,
    /// Scanner processes: the ego's and the simulated peers'.
    pub scanners: Vec<ScannerEntry>,
    /// Extra sensor processes (any executable).
    #[serde(default)]
    pub plugins: Vec<PluginEntry>,
    /// Segmentation parameters.
    #[serde(default)]
    pub segment: SegmentConfig,
    /// Classification parameters.
    #[serde(default)]
    pub classify: ClassifyConfig,
    /// Verification parameters.
    #[serde(default)]
    pub verify: VerifyConfig,
    /// Alignment of every scan's vehicle pose to the `[map]` segments (transform stage).
    #[serde(default)]
    pub align: swarm_transform::AlignConfig,
    /// The tracker of verified vehicles (detect stage).
    #[serde(default)]
    pub track: swarm_track::TrackConfig,
    /// The collision warning against the tracks (detect stage). Advisory only: the vehicle's
    /// safety laser scanner stays the safety function.
    #[serde(default)]
    pub warning: swarm_track::warning::WarningConfig,
    /// Scheduling per stage name.
    #[serde(default)]
    pub scheduling: BTreeMap<String, Scheduling>,
    /// The static map prior of the verifier.
    #[serde(default)]
    pub map: MapSettings,
    /// The vehicle-to-vehicle link (Zenoh); none: no scans leave or enter this computer.
    #[serde(default)]
    pub link: Option<swarm_link::config::LinkSettings>,
    /// The ROS 2 bridge (the `ros2` stage); none: no ROS 2 node.
    #[serde(default)]
    pub ros2: Option<swarm_ros2::Ros2Settings>,
    /// Localisation (the `localise` stage) of this vehicle and of the simulated ones whose
    /// scanners run here; none: every scan carries the pose its source gives (a simulated
    /// scanner the simulator's truth).
    #[serde(default)]
    pub localise: Option<LocaliseSettings>,
}

/// `[localise]`: where the vehicle is, from its odometry and its scans matched against `[map]`.
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LocaliseSettings {
    /// The ego's map pose `[x, y, θ]` (m, rad) where its odometry started (where it was switched
    /// on); none: a global search over the map finds it. Simulated vehicles start at their
    /// scenario pose at time 0.
    #[serde(default)]
    pub initial_pose: Option<[f64; 3]>,
    /// The localisation's parameters (`[localise.params]`, `[localise.params.matcher]`, …).
    #[serde(default)]
    pub params: swarm_localise::LocaliseConfig,
}

/// `[map]`: the static geometry of the hall (map frame) — racks, walls, stations — that the
/// verifier uses as a prior: a candidate lying on it or inside it is not a vehicle.
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MapSettings {
    /// `"livinglab"` (the built-in scenario) or a scenario TOML file: its walls and obstacles.
    #[serde(default)]
    pub scenario: Option<String>,
    /// Further segments `[x0, y0, x1, y1]` (m).
    #[serde(default)]
    pub segments: Vec<[f64; 4]>,
    /// An occupancy map: a ROS `map_server` YAML file (its PGM beside it), e.g. from
    /// `swarm map build`; its occupied cells join the segments — for the verifier as cells, for
    /// the localisation and the transform's alignment as short walls along them. Relative paths
    /// are taken from the directory `swarm run` starts in.
    #[serde(default)]
    pub file: Option<std::path::PathBuf>,
}

impl MapSettings {
    /// The occupancy map file as an absolute path (a stage may start in another directory).
    pub fn absolute_file(&self) -> Result<Option<std::path::PathBuf>, String> {
        self.file.as_ref().map(|f| std::fs::canonicalize(f).map_err(|e| format!("[map] file {}: {e}", f.display()))).transpose()
    }

    /// Every segment of the map.
    pub fn segments(&self) -> Result<Vec<[f64; 4]>, String> {
        let mut out = match self.scenario.as_deref() {
            None => Vec::new(),
            Some("livinglab") => swarm_sim::Scenario::livinglab().static_segments(),
            Some(path) => {
                let text = std::fs::read_to_string(path).map_err(|e| format!("[map] scenario {path}: {e}"))?;
                swarm_sim::Scenario::from_toml(&text).map_err(|e| format!("[map] scenario {path}: {e}"))?.static_segments()
            }
        };
        out.extend(self.segments.iter().copied());
        if out.iter().flatten().any(|v| !v.is_finite()) {
            return Err("[map]: segments must be finite".into());
        }
        Ok(out)
    }
}

/// `[runtime]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RuntimeSettings {
    /// iceoryx2 resource prefix of this instance.
    pub prefix: String,
    /// Merge-gate tolerance of the seed's rule (ms).
    pub merge_tolerance_ms: f64,
    /// `seed`: a foreign scan is merged when |Δt| + both bounds ≤ `merge_tolerance_ms` (seed
    /// §2.1). `motion`: when the observed vehicles can have moved at most `max_displacement_m`
    /// in that time, at `max_object_speed_mps` — every scan is placed with its own vehicle's pose
    /// at its own instant, so the time difference only displaces what moves.
    pub merge_rule: MergeRule,
    /// Fastest vehicle in the hall (m/s), for `merge_rule = "motion"`.
    pub max_object_speed_mps: f64,
    /// Largest displacement of an observed vehicle between two merged scans (m), for
    /// `merge_rule = "motion"`: half a grid cell by default.
    pub max_displacement_m: f64,
    /// Merge gate: a foreign scan whose sender's position σ exceeds this (m), or whose sender
    /// is lost or initialising, is refused (5 cm; see `MergeGate::DEFAULT_MAX_POSE_SIGMA_M`).
    pub max_pose_sigma_m: f64,
    /// Missed-heartbeat limit (ms).
    pub heartbeat_timeout_ms: u64,
    /// Print every n-th detection set; 0 prints none.
    pub print_every: u64,
    /// PM QoS request held while running (µs): the CPUs may not enter idle states slower to
    /// leave than this. 0 keeps idle CPUs polling, so a stage woken by its input starts at once
    /// instead of after the (virtual) CPU's wake-up from halt. Needs root; none: no request.
    pub cpu_dma_latency_us: Option<i32>,
}

impl Default for RuntimeSettings {
    /// The built-in configuration's values.
    fn default() -> Self {
        use swarm_detect::gate::MergeGate;
        Self {
            prefix: swarm_runtime::DEFAULT_PREFIX.to_string(),
            merge_tolerance_ms: MergeGate::DEFAULT_TOLERANCE_NS as f64 / 1e6,
            merge_rule: MergeRule::Seed,
            max_object_speed_mps: MergeGate::DEFAULT_MAX_OBJECT_SPEED_MPS,
            max_displacement_m: MergeGate::DEFAULT_MAX_DISPLACEMENT_M,
            max_pose_sigma_m: MergeGate::DEFAULT_MAX_POSE_SIGMA_M,
            heartbeat_timeout_ms: 600,
            print_every: 5,
            cpu_dma_latency_us: None,
        }
    }
}

/// How the merge gate decides (see [`RuntimeSettings::merge_rule`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum MergeRule {
    /// The seed's fixed tolerance.
    #[default]
    Seed,
    /// A bound on the observed vehicles' motion.
    Motion,
}

impl MergeRule {
    /// Its name in `[runtime] merge_rule`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Seed => "seed",
            Self::Motion => "motion",
        }
    }

    /// The gate's tolerance (ns) under this rule with the default hall.
    pub fn default_tolerance_ns(self) -> i64 {
        use swarm_detect::gate::MergeGate;
        match self {
            Self::Seed => MergeGate::DEFAULT_TOLERANCE_NS,
            Self::Motion => {
                MergeGate::motion_tolerance_ns(MergeGate::DEFAULT_MAX_DISPLACEMENT_M, MergeGate::DEFAULT_MAX_OBJECT_SPEED_MPS)
            }
        }
    }
}

impl RuntimeSettings {
    /// The gate's tolerance on |Δt| + both bounds (ms) under the configured rule.
    pub fn merge_window_ms(&self) -> f64 {
        match self.merge_rule {
            MergeRule::Seed => self.merge_tolerance_ms,
            MergeRule::Motion => self.max_displacement_m / self.max_object_speed_mps * 1e3,
        }
    }
}

/// `[restart]`.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RestartPolicy {
    /// Restarts allowed per stage within `window_s`.
    pub max_restarts: u32,
    /// Window of the restart budget (s).
    pub window_s: u64,
    /// First backoff (ms); doubles per restart within the window.
    pub backoff_initial_ms: u64,
    /// Largest backoff (ms).
    pub backoff_max_ms: u64,
}

impl Default for RestartPolicy {
    fn default() -> Self {
        Self { max_restarts: 20, window_s: 60, backoff_initial_ms: 50, backoff_max_ms: 2000 }
    }
}

/// `[vehicle]`.
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct VehicleSettings {
    /// Ego vehicle id (default 0).
    pub id: u32,
    /// The ego sensor whose scans trigger detection (default 0).
    pub primary_sensor: u32,
}

/// One `[[scanners]]` entry; everything but `name` is the scanner process's configuration.
#[derive(Debug, Clone, Deserialize, Serialize)]
pub struct ScannerEntry {
    /// Stage name (unique).
    pub name: String,
    /// Vehicle.
    pub vehicle: u32,
    /// Sensor.
    pub sensor: u32,
    /// The rest, passed on to the scanner process.
    #[serde(flatten)]
    pub rest: toml::Table,
}

impl ScannerEntry {
    /// The scanner process's configuration: the entry with its stream, and the run's time base
    /// for sources that pace by it (simulated and replayed scans) unless the entry fixes one.
    /// With `localised` (a `[localise]` table), a simulated scanner takes its vehicle's pose from
    /// the localisation and publishes the vehicle's odometry. With `clock_service` (a `[clock]`
    /// table), a simulated scanner on the fleet clock stamps unsynchronised until the clock
    /// service first publishes, instead of trusting the host clock.
    pub fn process_config_for(
        &self,
        start_unix_ns: i64,
        localised: bool,
        clock_service: bool,
    ) -> Result<swarm_stages::scanner::ScannerProcessConfig, String> {
        self.build_process_config(start_unix_ns, localised, clock_service)
    }

    /// The scanner process's configuration without localisation or clock service (see
    /// [`ScannerEntry::process_config_for`]).
    pub fn process_config(&self, start_unix_ns: i64) -> Result<swarm_stages::scanner::ScannerProcessConfig, String> {
        self.build_process_config(start_unix_ns, false, false)
    }

    fn build_process_config(
        &self,
        start_unix_ns: i64,
        localised: bool,
        clock_service: bool,
    ) -> Result<swarm_stages::scanner::ScannerProcessConfig, String> {
        let mut t = self.rest.clone();
        t.insert("vehicle".into(), (self.vehicle as i64).into());
        t.insert("sensor".into(), (self.sensor as i64).into());
        if matches!(t.get("source").and_then(|v| v.as_str()), Some("sim" | "mcap")) {
            t.entry("start_unix_ns").or_insert(start_unix_ns.into());
        }
        if localised && t.get("source").and_then(|v| v.as_str()) == Some("sim") {
            t.insert("localised".into(), true.into());
        }
        if clock_service && t.get("source").and_then(|v| v.as_str()) == Some("sim") {
            t.insert("clock_service".into(), true.into());
        }
        let cfg = swarm_stages::scanner::ScannerProcessConfig::deserialize(toml::Value::Table(t))
            .map_err(|e| format!("[[scanners]] {:?}: {e}", self.name))?;
        cfg.validate().map_err(|e| format!("[[scanners]] {:?}: {e}", self.name))?;
        Ok(cfg)
    }
}

/// One `[[plugins]]` entry: an executable publishing `LaserScan`s on
/// `v{vehicle}/s{sensor}/scan` in the runtime's iceoryx2 prefix.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PluginEntry {
    /// Stage name (unique).
    pub name: String,
    /// Executable.
    pub command: PathBuf,
    /// Arguments.
    #[serde(default)]
    pub args: Vec<String>,
    /// Vehicle the sensor is on.
    pub vehicle: u32,
    /// Sensor id (unique on that vehicle).
    pub sensor: u32,
    /// Handed to the plug-in as TOML in `SWARM_STAGE_CONFIG` (with `vehicle` and `sensor`).
    #[serde(default)]
    pub config: toml::Table,
}

/// The defaults that depend on other keys. No `[[scanners]]`: the built-in configuration's three
/// simulated scanners (vehicle 0 and its peers 1 and 2). A `[[scanners]]` entry: `vehicle` = `[vehicle] id`,
/// `sensor` = 0, `name` = `scanner-v{vehicle}-s{sensor}`, `source` = `sim` (as the built-in
/// configuration's), and a simulated scanner's `clock` = `fleet`, but `virtual` for a stand-in
/// peer's (vehicle ≠ `[vehicle] id`): it stands for another vehicle, whose clock this computer's
/// clock service is not.
/// No `[map]`: the simulated hall's when every scanner is simulated in the same
/// scenario (a simulated vehicle sees the hall it drives in), else none — a real hall's map is
/// the owner's to give. Values of the wrong type are left for the deserialiser to refuse.
fn fill_dependent_defaults(table: &mut toml::Table) {
    let ego = table.get("vehicle").and_then(|v| v.get("id")).and_then(toml::Value::as_integer).unwrap_or(0);
    if !table.contains_key("scanners") {
        let built_in: toml::Table = toml::from_str(DEFAULT_VEHICLE_TOML).expect("the built-in configuration parses");
        table.insert("scanners".into(), built_in["scanners"].clone());
    }
    let Some(toml::Value::Array(scanners)) = table.get_mut("scanners") else { return };
    let mut simulated_hall: Option<Option<String>> = None; // Some(scenario) while all agree
    let mut all_simulated = !scanners.is_empty();
    for entry in scanners.iter_mut().filter_map(toml::Value::as_table_mut) {
        let vehicle = entry.entry("vehicle").or_insert(ego.into()).as_integer();
        let sensor = entry.entry("sensor").or_insert(0.into()).as_integer();
        if let (Some(v), Some(s)) = (vehicle, sensor) {
            entry.entry("name").or_insert(format!("scanner-v{v}-s{s}").into());
        }
        let simulated = entry.entry("source").or_insert("sim".into()).as_str() == Some("sim");
        if simulated {
            // A stand-in peer simulated on this computer: this computer's clock is not its own.
            entry.entry("clock").or_insert(if vehicle == Some(ego) { "fleet" } else { "virtual" }.into());
        }
        let scenario = entry.get("scenario").and_then(toml::Value::as_str).map(str::to_string);
        match (&simulated_hall, simulated) {
            (_, false) => all_simulated = false,
            (None, true) => simulated_hall = Some(scenario),
            (Some(hall), true) if *hall != scenario => all_simulated = false,
            _ => {}
        }
    }
    if let (true, Some(hall), false) = (all_simulated, simulated_hall, table.contains_key("map")) {
        let mut map = toml::Table::new();
        map.insert("scenario".into(), hall.unwrap_or_else(|| "livinglab".into()).into());
        table.insert("map".into(), map.into());
    }
}

/// Scheduling policy of a stage, applied by the supervisor after spawning it.
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Scheduling {
    /// `other` (default), `fifo` or `rr`.
    #[serde(default)]
    pub policy: Policy,
    /// Real-time priority 1–99 for `fifo`/`rr`.
    #[serde(default)]
    pub priority: i32,
    /// Nice value −20–19 for `other` (lower: a larger share of the CPU, and a woken stage
    /// preempts the programs of nice 0 sooner); none: left as inherited.
    #[serde(default)]
    pub nice: Option<i32>,
    /// For `other`: the time slice the stage asks the scheduler for (µs, EEVDF's custom slice,
    /// Linux ≥ 6.12; the kernel keeps it within 100 µs – 100 ms). Shorter than the default
    /// 3 ms, a woken stage preempts a running program of a longer slice at once instead of
    /// waiting for that program's slice to end. None: the kernel's default.
    #[serde(default)]
    pub slice_us: Option<u64>,
    /// CPUs the stage may run on (empty: all).
    #[serde(default)]
    pub cpus: Vec<usize>,
}

impl Scheduling {
    /// A stage a scan passes through, without an entry of its own: SCHED_OTHER with a larger
    /// share (nice −10) and a 200 µs slice, so that woken by its input it preempts the programs
    /// beside it at once rather than after their 3 ms slice. Measured under `stress-ng --cpu 2`
    /// (docs/benchmarks.md): p99 1.5 ms with both, 2.7 ms with the slice alone, 6.3 ms with
    /// neither. Without root the nice is refused (logged) and the slice stays.
    pub fn scan_path() -> Self {
        Self { nice: Some(-10), slice_us: Some(200), ..Self::default() }
    }

    /// Refuses values the kernel would refuse or that mean nothing for the policy.
    pub fn validate(&self) -> Result<(), String> {
        let realtime = self.policy != Policy::Other;
        if realtime && !(1..=99).contains(&self.priority) {
            return Err(format!("priority = {}: 1–99 for fifo and rr", self.priority));
        }
        if realtime && (self.nice.is_some() || self.slice_us.is_some()) {
            return Err("nice and slice_us are for policy = \"other\"".into());
        }
        if let Some(n) = self.nice.filter(|n| !(-20..=19).contains(n)) {
            return Err(format!("nice = {n}: −20–19"));
        }
        if let Some(us) = self.slice_us.filter(|us| !(100..=100_000).contains(us)) {
            return Err(format!("slice_us = {us}: 100–100000 (the kernel's bounds)"));
        }
        Ok(())
    }
}

/// Linux scheduling policy.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Policy {
    /// SCHED_OTHER.
    #[default]
    Other,
    /// SCHED_FIFO.
    Fifo,
    /// SCHED_RR.
    Rr,
}

impl VehicleConfig {
    /// How stage `name` is scheduled: its `[scheduling.<name>]` entry; without one, a stage a
    /// scan passes through (a source, transform, segment, classify, detect) gets
    /// [`Scheduling::scan_path`], the others (clock, localise, link) the kernel's default.
    pub fn scheduling_of(&self, name: &str) -> Scheduling {
        if let Some(s) = self.scheduling.get(name) {
            return s.clone();
        }
        let source = self.scanners.iter().any(|s| s.name == name) || self.plugins.iter().any(|p| p.name == name);
        let ros_scanner = name == "ros2" && self.ros2.as_ref().is_some_and(|r| !r.scans.is_empty());
        if source || ros_scanner || ["transform", "segment", "classify", "detect"].contains(&name) {
            Scheduling::scan_path()
        } else {
            Scheduling::default()
        }
    }

    /// The perception chain of this configuration in one process, set up as the stages are: the
    /// same parameters, the map the transform aligns to and the verifier's prior.
    pub fn chain(&self) -> Result<crate::chain::Chain, String> {
        let mut chain = crate::chain::Chain::new(&self.chain_config());
        chain.set_map(&self.map.segments()?);
        if let Some(file) = &self.map.file {
            chain.verifier.set_static_grid(Some(&swarm_map::OccupancyMap::load(file).map_err(|e| e.to_string())?));
        }
        Ok(chain)
    }

    /// Every stage's parameters, as the stages get them.
    pub fn chain_config(&self) -> crate::chain::ChainConfig {
        crate::chain::ChainConfig {
            segment: self.segment,
            classify: self.classify,
            verify: self.verify,
            align: self.align,
            track: self.track,
            warning: self.warning_config(),
        }
    }

    /// The collision warning's parameters as the detect stage gets them: outlines not given are
    /// the classifier's unloaded one.
    pub fn warning_config(&self) -> swarm_track::warning::WarningConfig {
        let unloaded = self.classify.unloaded;
        self.warning.with_outlines(swarm_track::warning::Rectangle { length: unloaded.length, width: unloaded.width })
    }

    /// Parses and checks a configuration.
    pub fn from_toml(text: &str) -> Result<Self, String> {
        let mut table: toml::Table = toml::from_str(text).map_err(|e| e.to_string())?;
        fill_dependent_defaults(&mut table);
        let c: VehicleConfig = table.try_into().map_err(|e: toml::de::Error| e.to_string())?;
        let mut names: Vec<&str> =
            c.scanners.iter().map(|s| s.name.as_str()).chain(c.plugins.iter().map(|p| p.name.as_str())).collect();
        names.extend(["transform", "segment", "classify", "detect"]);
        if c.clock.is_some() {
            names.push("clock");
        }
        if c.link.is_some() {
            names.push("link");
        }
        if let Some(r) = &c.ros2 {
            r.validate()?;
            names.push("ros2");
        }
        if c.localise.is_some() {
            names.push("localise");
            if let Some(l) = c.localise_process_config(0)? {
                l.validate()?;
            }
        }
        let mut sorted = names.clone();
        sorted.sort_unstable();
        if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
            return Err(format!("stage name {:?} is used twice", w[0]));
        }
        if let Some(bad) = names
            .iter()
            .find(|n| n.is_empty() || n.len() > 32 || !n.chars().all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_'))
        {
            return Err(format!("stage name {bad:?}: use 1–32 of [A-Za-z0-9_-]"));
        }
        let mut streams: Vec<(u32, u32)> = c.sources().chain(c.linked_streams()).collect();
        streams.sort_unstable();
        if let Some(w) = streams.windows(2).find(|w| w[0] == w[1]) {
            return Err(format!(
                "vehicle {} sensor {} is published twice (a scanner or plug-in here and/or [link] peers)",
                w[0].0, w[0].1
            ));
        }
        if let Some(link) = &c.link {
            c.link_process_config(link).validate()?;
        }
        crate::supervisor::detect_config(&c)?.validate().map_err(|e| format!("detect: {e}"))?;
        for (name, s) in &c.scheduling {
            s.validate().map_err(|e| format!("[scheduling.{name}]: {e}"))?;
        }
        c.align.validate().map_err(|e| format!("[align]: {e}"))?;
        c.classify.validate().map_err(|e| format!("[classify]: {e}"))?;
        for sc in &c.scanners {
            sc.process_config(0)?; // as the process will read it (the real start comes at launch)
        }
        if !c.sources().any(|s| s == (c.vehicle.id, c.vehicle.primary_sensor)) {
            return Err(format!(
                "no scanner for the ego's primary sensor (vehicle {}, sensor {})",
                c.vehicle.id, c.vehicle.primary_sensor
            ));
        }
        c.clock_process_config()?;
        c.map.segments()?;
        if let Some(file) = &c.map.file {
            swarm_map::OccupancyMap::load(file).map_err(|e| format!("[map] file: {e}"))?;
        }
        let r = &c.runtime;
        for (key, v) in [
            ("merge_tolerance_ms", r.merge_tolerance_ms),
            ("max_object_speed_mps", r.max_object_speed_mps),
            ("max_displacement_m", r.max_displacement_m),
            ("max_pose_sigma_m", r.max_pose_sigma_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("[runtime] {key} = {v}: must be positive"));
            }
        }
        for s in c.scheduling.keys() {
            if !names.contains(&s.as_str()) {
                return Err(format!("[scheduling.{s}]: no such stage"));
            }
        }
        Ok(c)
    }

    /// The clock stage's configuration, as the stage reads it (`None` without `[clock]`).
    pub fn clock_process_config(&self) -> Result<Option<swarm_stages::clock::ClockProcessConfig>, String> {
        let Some(clock) = &self.clock else { return Ok(None) };
        let mut t = clock.clone();
        t.insert("vehicle".into(), (self.vehicle.id as i64).into());
        swarm_stages::clock::ClockProcessConfig::deserialize(toml::Value::Table(t)).map(Some).map_err(|e| format!("[clock]: {e}"))
    }

    /// The localise stage's configuration (`None` without `[localise]`): the ego at its primary
    /// sensor, and every simulated vehicle whose scanner runs here, each simulated one from its
    /// scenario pose at time 0 (stamped `start_unix_ns`, the run's time base).
    pub fn localise_process_config(
        &self,
        start_unix_ns: i64,
    ) -> Result<Option<swarm_stages::localise::LocaliseProcessConfig>, String> {
        let Some(settings) = &self.localise else { return Ok(None) };
        let mut vehicles = vec![swarm_stages::localise::LocalisedVehicle {
            vehicle: self.vehicle.id,
            sensor: self.vehicle.primary_sensor,
            initial_pose: settings.initial_pose,
            initial_stamp_ns: None,
        }];
        for s in &self.scanners {
            let swarm_stages::scanner::Source::Sim { scenario, .. } = s.process_config(start_unix_ns)?.source else { continue };
            let scenario = match scenario {
                Some(p) => {
                    swarm_sim::Scenario::from_toml(&std::fs::read_to_string(&p).map_err(|e| format!("{}: {e}", p.display()))?)
                        .map_err(|e| format!("{}: {e}", p.display()))?
                }
                None => swarm_sim::Scenario::livinglab(),
            };
            let start = swarm_sim::Simulator::new(scenario.clone())
                .pose_of(s.vehicle, 0.0)
                .map(|p| scenario.map_from_world().compose(&p))
                .ok_or_else(|| format!("[[scanners]] {:?}: vehicle {} is not in its scenario", s.name, s.vehicle))?;
            let entry = swarm_stages::localise::LocalisedVehicle {
                vehicle: s.vehicle,
                sensor: s.sensor,
                initial_pose: Some([start.x, start.y, start.theta]),
                initial_stamp_ns: Some(start_unix_ns),
            };
            match vehicles.iter_mut().find(|v| v.vehicle == s.vehicle) {
                Some(v) if v.initial_pose.is_none() && v.sensor == s.sensor => *v = entry,
                Some(_) => {}
                None => vehicles.push(entry),
            }
        }
        Ok(Some(swarm_stages::localise::LocaliseProcessConfig {
            vehicles,
            map: self.map.segments()?,
            map_file: self.map.absolute_file()?,
            localise: settings.params,
        }))
    }

    /// The transform stage's configuration: every stream the pipeline takes.
    pub fn transform_process_config(&self) -> Result<swarm_stages::transform::TransformProcessConfig, String> {
        Ok(swarm_stages::transform::TransformProcessConfig {
            ego_vehicle: self.vehicle.id,
            map: self.map.segments()?,
            map_file: self.map.absolute_file()?,
            align: self.align,
            inputs: self.all_streams().map(|(vehicle, sensor)| swarm_stages::transform::ScanSource { vehicle, sensor }).collect(),
        })
    }

    /// Every (vehicle, sensor) stream published on this computer: scanners, plug-ins and the
    /// ROS 2 bridge's scanners (the ego's).
    pub fn sources(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        let ros = self.ros2.iter().flat_map(|r| r.scans.iter().map(|s| (self.vehicle.id, s.sensor)));
        self.scanners.iter().map(|s| (s.vehicle, s.sensor)).chain(self.plugins.iter().map(|p| (p.vehicle, p.sensor))).chain(ros)
    }

    /// The ROS 2 bridge's configuration (`None` without `[ros2]`).
    pub fn ros2_process_config(&self) -> Option<swarm_stages::ros2::Ros2ProcessConfig> {
        let ros2 = self.ros2.clone()?;
        let ego = self.vehicle.id;
        let streams = self.all_streams().filter(|&(v, _)| ros2.publish_all_scans || v == ego).collect();
        let outline = |o: swarm_classify::Outline| [o.length, o.width];
        let outlines = [outline(self.classify.unloaded), outline(self.classify.loaded)];
        Some(swarm_stages::ros2::Ros2ProcessConfig { vehicle: ego, streams, outlines, ros2 })
    }

    /// The (vehicle, sensor) streams that arrive over the link.
    pub fn linked_streams(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        self.link.iter().flat_map(|l| l.streams())
    }

    /// Every stream the pipeline takes: local sources and linked peers.
    pub fn all_streams(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        self.sources().chain(self.linked_streams())
    }

    /// The link stage's configuration: this vehicle's own sensors are sent; the range defaults
    /// to the verifier grid's half-diagonal (a peer further away stands outside the grid).
    pub fn link_process_config(&self, link: &swarm_link::config::LinkSettings) -> swarm_link::config::LinkProcessConfig {
        let mut link = link.clone();
        let half = self.verify.grid.size / 2.0;
        link.range_m = Some(link.range_m.unwrap_or(half * std::f64::consts::SQRT_2));
        let sensors = self.sources().filter(|&(v, _)| v == self.vehicle.id).map(|(_, s)| s).collect();
        swarm_link::config::LinkProcessConfig { vehicle: self.vehicle.id, sensors, link }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scheduling_values_the_kernel_would_refuse_are_refused_with_their_key() {
        let with = |entry: &str| VehicleConfig::from_toml(&format!("{DEFAULT_VEHICLE_TOML}\n[scheduling.detect]\n{entry}\n"));
        let built_in = VehicleConfig::from_toml(DEFAULT_VEHICLE_TOML).unwrap();
        assert_eq!(built_in.scheduling_of("detect").nice, Some(-10));
        assert_eq!(built_in.scheduling_of("peer-v1").slice_us, Some(200));
        assert_eq!(built_in.scheduling_of("localise").nice, None);
        let fifo = with("policy = \"fifo\"\npriority = 60").unwrap().scheduling_of("detect");
        assert_eq!((fifo.policy, fifo.nice), (Policy::Fifo, None));
        assert!(with("nice = -10\nslice_us = 200").is_ok());
        assert!(with("policy = \"fifo\"\npriority = 60").is_ok());
        for (entry, says) in [
            ("policy = \"fifo\"", "priority = 0"),
            ("nice = -21", "nice = -21"),
            ("slice_us = 50", "slice_us = 50"),
            ("policy = \"rr\"\npriority = 10\nnice = 1", "nice and slice_us"),
        ] {
            let e = with(entry).unwrap_err();
            assert!(e.contains("[scheduling.detect]") && e.contains(says), "{entry}: {e}");
        }
    }

    #[test]
    fn default_config_parses() {
        let c = VehicleConfig::from_toml(DEFAULT_VEHICLE_TOML).unwrap();
        assert_eq!(c.scanners.len(), 3);
        assert_eq!(c.runtime.merge_tolerance_ms, 10.0);
    }

    #[test]
    fn mistakes_are_named() {
        let dup = DEFAULT_VEHICLE_TOML.replace("name = \"peer-v2\"", "name = \"peer-v1\"");
        assert!(VehicleConfig::from_toml(&dup).unwrap_err().contains("peer-v1"));
        let typo = DEFAULT_VEHICLE_TOML.replace("merge_tolerance_ms", "merge_tolerance");
        assert!(VehicleConfig::from_toml(&typo).is_err());
        let sched = format!("{DEFAULT_VEHICLE_TOML}\n[scheduling.nope]\npolicy = \"fifo\"\n");
        assert!(VehicleConfig::from_toml(&sched).unwrap_err().contains("nope"));
    }

    #[test]
    fn scanner_values_a_stage_cannot_run_with_are_refused_at_load() {
        let file = |rate: &str| {
            format!(
                "{DEFAULT_VEHICLE_TOML}\n[[scanners]]\nname = \"replay\"\nvehicle = 7\nsensor = 0\nsource = \"file\"\npath = \"x.json\"\nrate_hz = {rate}\n"
            )
        };
        VehicleConfig::from_toml(&file("10.0")).unwrap();
        for bad in ["0.0", "-1.0", "nan", "inf"] {
            let e = VehicleConfig::from_toml(&file(bad)).unwrap_err();
            assert!(e.contains("replay") && e.contains("rate_hz"), "{bad}: {e}");
        }
        let typo = DEFAULT_VEHICLE_TOML.replacen("source = \"sim\"", "source = \"sim\"\nscan_phase = 0.01", 1);
        assert!(VehicleConfig::from_toml(&typo).unwrap_err().contains("scan_phase"));
        for (table, key, bad) in
            [("verify.grid", "resolution", "0.0"), ("verify", "threshold", "1.5"), ("verify", "margin", "-0.1")]
        {
            let text = format!("{DEFAULT_VEHICLE_TOML}\n[{table}]\n{key} = {bad}\n");
            let e = VehicleConfig::from_toml(&text).unwrap_err();
            assert!(e.contains(key), "{table}.{key} = {bad}: {e}");
        }
        let phase = DEFAULT_VEHICLE_TOML.replacen("source = \"sim\"", "source = \"sim\"\nscan_phase_s = -0.01", 1);
        assert!(VehicleConfig::from_toml(&phase).unwrap_err().contains("scan_phase_s"));
    }
    /// The reference listing (`--print-default-config`) is the built-in configuration with every
    /// key spelled out: the same values, so every key it shows is at its default.
    #[test]
    fn the_reference_listing_is_the_built_in_configuration() {
        // What runs: the configuration, with `[clock]` (a table passed on) as the clock stage reads it.
        let effective = |text: &str| {
            let c = VehicleConfig::from_toml(text).unwrap();
            let clock = toml::to_string(&c.clock_process_config().unwrap()).unwrap();
            (toml::to_string(&VehicleConfig { clock: None, ..c }).unwrap(), clock)
        };
        let built_in = effective(DEFAULT_VEHICLE_TOML);
        assert_eq!(effective(DEFAULT_VEHICLE_REFERENCE), built_in);
        // And the built-in one holds nothing but its service tables and scanners: the rest is
        // the keys' defaults.
        let bare = "[clock]\nlisten = \"127.0.0.1:0\"\n[localise]\n[[scanners]]\nname = \"scanner-v0\"\n\
                    [[scanners]]\nname = \"peer-v1\"\nvehicle = 1\n[[scanners]]\nname = \"peer-v2\"\nvehicle = 2\n";
        assert_eq!(effective(bare), built_in);
    }

    /// Every key a configuration can hold appears in the reference listing (commented out where
    /// it has no value by default or belongs to a service the built-in one does not run), and
    /// every key there has a comment of its own above it.
    #[test]
    fn the_reference_listing_documents_every_key() {
        // `key = …` or `# key = …` (a key without a default value, or of a service not run).
        // A commented one must be TOML or say it has no value, so that prose is not taken for one.
        let key_of = |line: &str| {
            let bare = line.strip_prefix("# ").unwrap_or(line);
            let (key, value) = bare.split_once(" = ")?;
            let is_value = value.trim() == "(none unless set)" || toml::from_str::<toml::Table>(bare).is_ok();
            let is_key = key.chars().all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_');
            (is_key && is_value).then(|| key.to_string())
        };
        let header_of = |line: &str| {
            let bare = line.strip_prefix("# ").unwrap_or(line);
            (bare.starts_with('[') && bare.ends_with(']')).then(|| bare.trim_matches(['[', ']']).to_string())
        };
        let mut listed = std::collections::BTreeSet::new();
        let (mut table, mut previous) = (String::new(), String::new());
        for line in DEFAULT_VEHICLE_REFERENCE.lines() {
            if let Some(header) = header_of(line) {
                table = header;
            } else if let Some(key) = key_of(line) {
                let repeated_scanner = table == "scanners" && listed.contains(&format!("scanners.{key}"));
                let commented = previous.starts_with("# ") && key_of(&previous).is_none() && header_of(&previous).is_none();
                assert!(commented || repeated_scanner, "[{table}] {key}: no comment of its own above it");
                listed.insert(format!("{table}.{key}"));
            }
            previous = line.to_string();
        }
        fn keys(prefix: &str, value: &toml::Value, out: &mut Vec<String>) {
            match value {
                toml::Value::Table(t) => {
                    for (k, v) in t {
                        let path = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                        match v {
                            toml::Value::Table(_) => keys(&path, v, out),
                            toml::Value::Array(a) if a.iter().all(toml::Value::is_table) && !a.is_empty() => {
                                a.iter().for_each(|e| keys(&path, e, out))
                            }
                            _ => out.push(path),
                        }
                    }
                }
                _ => unreachable!(),
            }
        }
        let mut expected = Vec::new();
        let built_in = VehicleConfig::from_toml(DEFAULT_VEHICLE_TOML).unwrap();
        keys("", &toml::Value::try_from(&built_in).unwrap(), &mut expected);
        let link: swarm_link::config::LinkSettings = toml::from_str("key_file = \"k\"").unwrap();
        keys("link", &toml::Value::try_from(&link).unwrap(), &mut expected);
        let ros2: swarm_ros2::Ros2Settings =
            toml::from_str("scans = [{ topic = \"/scan\", sensor = 0 }]\nodometry = \"/odom\"\npose = \"/p\"").unwrap();
        keys("ros2", &toml::Value::try_from(&ros2).unwrap(), &mut expected);
        let clock: swarm_stages::clock::ClockProcessConfig = toml::from_str("vehicle = 0").unwrap();
        keys("clock", &toml::Value::try_from(&clock).unwrap(), &mut expected);
        for key in expected.iter().filter(|k| !k.starts_with("clock.simulate") && *k != "clock.vehicle") {
            // An empty array of tables (`plugins = []`) is listed by an entry's keys.
            let as_entries = format!("{key}.");
            let present = listed.contains(key) || listed.iter().any(|k| k.starts_with(&as_entries));
            assert!(present, "{key} is missing from vehicle-reference.toml");
        }
    }
}

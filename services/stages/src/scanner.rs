//! The scanner stage: one process per sensor, publishing its scans on
//! [`topics::scan`](swarm_runtime::topics::scan)`(vehicle, sensor)`.
//!
//! Sources: `sim` (the LivingLab simulator: scan k taken at its scheduled instant, stamped through
//! the vehicle's fleet clock, or the simulator's virtual clock for stand-in peers), `file` (recorded scans replayed at a fixed rate), `mcap` (a
//! recording's streams) and `s300` (a SICK S300 on a serial device).

mod serial;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use serde::Deserialize;
use swarm_runtime::{topics, Event, Flow, Passage, Stage};
use swarm_schemas::{FleetStamp, LaserScan, Pose2, TraceStage};
use swarm_sim::{ScanTruth, Scenario, Simulator};

/// Where scans come from.
#[derive(Debug, Clone, serde::Serialize, Deserialize)]
#[serde(tag = "source", rename_all = "lowercase", deny_unknown_fields)]
pub enum Source {
    /// The LivingLab simulator.
    Sim {
        /// Scenario file; the built-in LivingLab when absent.
        #[serde(default)]
        scenario: Option<PathBuf>,
        /// What stamps the scans: `fleet` (the vehicle's fleet clock, the real time path) or
        /// `virtual` (the simulator's clock); see [`SimClock`].
        #[serde(default)]
        clock: SimClock,
        /// An error added to every stamp (ms), not to the published bound, so a receiver cannot
        /// know it: a clock wrong beyond what it claims.
        #[serde(default)]
        clock_error_ms: f64,
        /// `clock = "virtual"`: the published error bound (ms), the scenario's when absent.
        /// `clock = "fleet"`: the host clock's bound while no clock service publishes (ms), the
        /// scenario's when absent.
        #[serde(default)]
        error_bound_ms: Option<f64>,
        /// Fleet time (Unix ns) of simulation time 0; the supervisor sets one for all scanners.
        start_unix_ns: i64,
        /// This scanner's phase (s) instead of the scenario's: real scanners run free, each on
        /// its own phase.
        #[serde(default)]
        scan_phase_s: Option<f64>,
        /// The vehicle's pose from its localisation (`v<id>/pose`, moved on by odometry to each
        /// scan's first beam) instead of the simulator's truth; sensor 0 then publishes the
        /// vehicle's wheel odometry (`v<id>/odom`, the scenario's error model) with each scan.
        #[serde(default)]
        localised: bool,
        /// A clock service runs on this vehicle (set by the supervisor with `[clock]`): on the
        /// fleet clock, stamps are unsynchronised until it first publishes, for the host clock is
        /// not the vehicle's clock until the service says how far off it is.
        #[serde(default)]
        clock_service: bool,
    },
    /// A SICK S300 on a serial device (continuous data output).
    S300 {
        /// Serial device, e.g. `/dev/ttyUSB0`.
        device: PathBuf,
        /// Baud rate: 500000 (default), 115200 or 38400.
        #[serde(default = "default_baud")]
        baud: u32,
        /// Error bound of the host clock, used while no clock service publishes (ms).
        #[serde(default = "default_bound_ms")]
        error_bound_ms: f64,
    },
    /// A recording (`swarm record`, MCAP): this stream's scans at their recorded pace, once —
    /// and, from sensor 0, the vehicle's recorded odometry (`v<id>/odom`) on the same time base.
    /// Stamps keep their recorded differences (shifted by one constant, so that fleet time of
    /// the first scan of any stream in the file is `start_unix_ns`); merge decisions on stamps
    /// are those of the recorded run.
    Mcap {
        /// The recording.
        path: PathBuf,
        /// Playback speed (1: recorded pace).
        #[serde(default = "default_speed")]
        rate: f64,
        /// Fleet time (Unix ns) of the recording's first scan; the supervisor sets one for all.
        start_unix_ns: i64,
        /// Pace by the pipeline instead of the clock (`swarm replay --max`): the ego stream's
        /// next scan goes out once the detection set of its previous one has come, and every
        /// other stream's scans up to half an ego period past it.
        #[serde(default)]
        follow: Option<Stream>,
    },
    /// Recorded scans (LMS111 JSON or CARMEN log), replayed in a loop.
    File {
        /// The recording.
        path: PathBuf,
        /// Scans per second.
        #[serde(default = "default_rate")]
        rate_hz: f64,
        /// Range limit of the recording's scanner (m).
        #[serde(default = "default_range_max")]
        range_max: f32,
    },
}

/// What stamps a simulated scan (and the odometry that goes with it).
///
/// Either way a scan is taken at its scheduled instant `start + phase + k / rate` of the host
/// clock, whenever the stage's tick fires (a late tick only publishes it late), and carries the
/// geometry of that instant.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SimClock {
    /// The vehicle's [`FleetClock`](swarm_runtime::FleetClock) reading at that instant: the clock
    /// service's offset, drift, bound and status, as for a real scanner. What the master serves is
    /// the host clock, so the stamp's true error is its difference from the instant. The default.
    #[default]
    Fleet,
    /// The simulator's virtual clock: the instant plus a residual error drawn within the
    /// scenario's bound, published with that bound, whatever any clock service says. For stand-in
    /// peers simulated on this computer (the computer's clock is not theirs), and the clock of
    /// every in-process evaluation (`swarm eval`).
    Virtual,
}

fn default_baud() -> u32 {
    500_000
}

fn default_bound_ms() -> f64 {
    1.0
}

fn default_rate() -> f64 {
    25.0
}

/// A vehicle's sensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stream {
    /// Vehicle.
    pub vehicle: u32,
    /// Sensor.
    pub sensor: u32,
}

fn default_speed() -> f64 {
    1.0
}

fn default_range_max() -> f32 {
    30.0
}

/// Configuration of the process. (Unknown keys are rejected by [`Source`]; serde cannot deny
/// them on a struct with a flattened enum.)
#[derive(Debug, Clone, serde::Serialize, Deserialize)]
pub struct ScannerProcessConfig {
    /// Vehicle carrying the sensor.
    pub vehicle: u32,
    /// Sensor id on the vehicle.
    pub sensor: u32,
    /// The source.
    #[serde(flatten)]
    pub source: Source,
}

impl ScannerProcessConfig {
    /// Refuses values the stage cannot run with, naming the key (checked when `swarm run` loads
    /// the vehicle configuration, before any process starts, and again by the stage itself).
    pub fn validate(&self) -> Result<(), String> {
        let positive = |key: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("{key} = {v}: must be a positive number"))
            }
        };
        match &self.source {
            Source::Sim { clock_error_ms, error_bound_ms, scan_phase_s, .. } => {
                if !clock_error_ms.is_finite() {
                    return Err(format!("clock_error_ms = {clock_error_ms}: must be a number"));
                }
                if let Some(b) = error_bound_ms {
                    if !(b.is_finite() && *b >= 0.0) {
                        return Err(format!("error_bound_ms = {b}: must be ≥ 0"));
                    }
                }
                if let Some(p) = scan_phase_s {
                    if !(p.is_finite() && *p >= 0.0) {
                        return Err(format!("scan_phase_s = {p}: must be ≥ 0"));
                    }
                }
            }
            Source::S300 { baud, error_bound_ms, .. } => {
                if ![500_000, 115_200, 38_400].contains(baud) {
                    return Err(format!("baud = {baud}: the S300 speaks 500000, 115200 or 38400"));
                }
                if !(error_bound_ms.is_finite() && *error_bound_ms >= 0.0) {
                    return Err(format!("error_bound_ms = {error_bound_ms}: must be ≥ 0"));
                }
            }
            Source::File { rate_hz, range_max, .. } => {
                positive("rate_hz", *rate_hz)?;
                positive("range_max", *range_max as f64)?;
            }
            Source::Mcap { rate, .. } => positive("rate", *rate)?,
        }
        Ok(())
    }
}

/// Gives every scan of a vehicle the pose its pose history predicts for the first beam: the
/// newest estimate on `v<id>/pose` (the localise stage's, or a plug-in's own localisation)
/// moved on by the odometry on `v<id>/odom`. Before any estimate the header says so
/// (state unknown, no covariance) and the pose is left as the source gave it.
pub(crate) struct PoseStamper {
    odometry_in: Option<swarm_runtime::Subscriber<swarm_schemas::Odometry>>,
    poses_in: swarm_runtime::Subscriber<swarm_schemas::VehiclePose>,
    history: swarm_localise::PoseHistory,
}

impl PoseStamper {
    /// A stamper of `vehicle`; `own_odometry`: this process produces the odometry itself
    /// ([`PoseStamper::add_odometry`]) rather than receiving it.
    pub(crate) fn new(stage: &Stage, vehicle: u32, own_odometry: bool) -> Result<Self, swarm_runtime::RuntimeError> {
        let rt = stage.runtime();
        Ok(Self {
            odometry_in: if own_odometry {
                None
            } else {
                Some(rt.subscriber::<swarm_schemas::Odometry>(&topics::odom(vehicle))?)
            },
            poses_in: rt.subscriber::<swarm_schemas::VehiclePose>(&topics::pose(vehicle))?,
            history: swarm_localise::PoseHistory::new(vehicle, Default::default()),
        })
    }

    /// Takes odometry this process made.
    pub(crate) fn add_odometry(&mut self, o: &swarm_schemas::Odometry, now_ns: i64) {
        let _ = self.history.add_odometry(o, now_ns);
    }

    /// Takes the odometry and estimates that came (the history counts what it refuses).
    pub(crate) fn receive(&mut self, now_ns: i64) -> Result<(), swarm_runtime::RuntimeError> {
        if let Some(input) = &self.odometry_in {
            while let Some(o) = input.receive()? {
                let _ = self.history.add_odometry(&o, now_ns);
            }
        }
        while let Some(p) = self.poses_in.receive()? {
            self.history.add_estimate(&p);
        }
        Ok(())
    }

    /// Writes the pose at the header's stamp into it, when there has been an estimate.
    pub(crate) fn stamp(&self, h: &mut swarm_schemas::Header) {
        if self.history.latest_estimate().is_none() {
            return;
        }
        match self.history.pose_at(h.stamp.ns) {
            Ok(p) => p.stamp(h),
            Err(_) => {
                // Too far from the history (a stalled localisation): the pose must not be used.
                h.pose_covariance = swarm_schemas::UNKNOWN_POSE_COVARIANCE;
                h.localisation = swarm_schemas::LocalisationState::Lost as u8;
                h.pose_source = swarm_schemas::PoseSource::Odometry as u8;
            }
        }
    }
}

/// A simulated scanner whose vehicle localises itself: sensor 0 publishes the vehicle's wheel
/// odometry, and every scan is stamped by a [`PoseStamper`].
struct Localised {
    odometer: Option<(swarm_sim::SimOdometer, swarm_runtime::Publisher<swarm_schemas::Odometry>)>,
    stamper: PoseStamper,
    vehicle: u32,
}

impl Localised {
    fn new(stage: &Stage, sim: &Simulator, vehicle: u32, sensor: u32) -> Result<Self, Box<dyn std::error::Error + Send + Sync>> {
        let odometer = if sensor == 0 {
            let odometer = sim.odometer(vehicle).ok_or("vehicle not in the scenario")?;
            Some((odometer, stage.runtime().publisher::<swarm_schemas::Odometry>(&topics::odom(vehicle))?))
        } else {
            None
        };
        let stamper = PoseStamper::new(stage, vehicle, odometer.is_some())?;
        Ok(Self { odometer, stamper, vehicle })
    }

    /// Publishes the odometry due up to the scan at simulation time `t` (at the odometry's rate:
    /// this stage runs at the scan rate, so they go out in pairs) and takes the estimates that came.
    fn before_scan(
        &mut self,
        sim: &Simulator,
        t: f64,
        period: f64,
        stamps: &mut SimStamps,
    ) -> Result<(), swarm_runtime::RuntimeError> {
        let now = swarm_schemas::host_now_ns();
        if let Some((odometer, out)) = &mut self.odometer {
            loop {
                let at = ((odometer.time_s() / period).round() + 1.0) * period;
                if at > t + 1e-9 {
                    break;
                }
                let mut o = sim.odometry(self.vehicle, odometer, at);
                o.stamp = stamps.at(at, o.stamp); // the vehicle's clock stamps its odometry too
                self.stamper.add_odometry(&o, now);
                // Rung after the scan (`after_scan`): the localise stage, woken by the scan,
                // takes both, and does not preempt this stage before the scan is out.
                out.publish_unrung(|m| {
                    *m = o;
                    true
                })?;
            }
        }
        self.stamper.receive(now)
    }

    /// Rings the odometry sent for the scan just published.
    fn after_scan(&self) {
        if let Some((_, out)) = &self.odometer {
            out.ring();
        }
    }

    /// The pose at the scan's first beam; before any estimate: initialising, not the truth.
    fn stamp(&self, h: &mut swarm_schemas::Header) {
        h.vehicle_pose = Pose2::default();
        h.pose_covariance = swarm_schemas::UNKNOWN_POSE_COVARIANCE;
        h.vehicle_twist = Default::default();
        h.localisation = swarm_schemas::LocalisationState::Initialising as u8;
        h.pose_source = swarm_schemas::PoseSource::Unknown as u8;
        self.stamper.stamp(h);
    }
}

/// Stamps a simulated scanner's scans and odometry by its [`SimClock`].
struct SimStamps {
    /// `Some` for [`SimClock::Fleet`].
    fleet: Option<swarm_runtime::FleetClock>,
    /// Host instant of simulation time 0.
    start_unix_ns: i64,
    /// `clock_error_ms`.
    error_ns: i64,
}

impl SimStamps {
    /// The stamp of simulation time `t`, for which the simulator's virtual clock gave `virtual_stamp`.
    fn at(&mut self, t: f64, virtual_stamp: FleetStamp) -> FleetStamp {
        let mut stamp = match &mut self.fleet {
            Some(clock) => clock.at(self.start_unix_ns.saturating_add((t * 1e9).round() as i64)).stamp,
            None => virtual_stamp,
        };
        stamp.ns = stamp.ns.saturating_add(self.error_ns);
        stamp
    }
}

/// Runs the process until SIGINT/SIGTERM.
pub fn run(stage_name: &str, config: &str) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let cfg: ScannerProcessConfig = toml::from_str(config)?;
    cfg.validate()?;
    let mut stage = Stage::new(stage_name)?;
    let out = stage.runtime().publisher::<LaserScan>(&topics::scan(cfg.vehicle, cfg.sensor))?;
    match cfg.source {
        Source::Sim {
            scenario,
            clock,
            clock_error_ms,
            error_bound_ms,
            start_unix_ns,
            scan_phase_s,
            localised,
            clock_service,
        } => {
            let mut scenario = match scenario {
                Some(p) => Scenario::from_toml(&std::fs::read_to_string(&p).map_err(|e| format!("{}: {e}", p.display()))?)?,
                None => Scenario::livinglab(),
            };
            scenario.clock.epoch_ns = start_unix_ns;
            if let Some(phase) = scan_phase_s {
                if !phase.is_finite() {
                    return Err("scan_phase_s must be finite".into());
                }
                if let Some(v) = scenario.vehicles.iter_mut().find(|v| v.id == cfg.vehicle) {
                    v.scan_phase_s = phase;
                }
            }
            if let Some(b) = error_bound_ms {
                scenario.clock.error_bound_s = b / 1000.0;
                scenario.clock.sync_sigma_s = scenario.clock.sync_sigma_s.min(b / 3000.0);
            }
            let spec =
                scenario.vehicle(cfg.vehicle).ok_or_else(|| format!("vehicle {} is not in the scenario", cfg.vehicle))?.clone();
            let rate = scenario.sensor.scan_rate_hz;
            let odometry_period = 1.0 / scenario.odometry.rate_hz;
            let mut sim = Simulator::new(scenario);
            let mut truth = ScanTruth::default();
            let mut last: Option<u64> = None;
            let fallback_bound_ns =
                if clock_service { FleetStamp::UNSYNCHRONISED } else { (sim.scenario().clock.error_bound_s * 1e9) as i64 };
            let mut stamps = SimStamps {
                fleet: match clock {
                    SimClock::Fleet => Some(swarm_runtime::FleetClock::new(stage.runtime(), fallback_bound_ns)?),
                    SimClock::Virtual => None,
                },
                start_unix_ns,
                error_ns: (clock_error_ms * 1e6) as i64,
            };
            let mut motion = if localised { Some(Localised::new(&stage, &sim, cfg.vehicle, cfg.sensor)?) } else { None };
            // Start the tick on this scanner's phase, so scans go out when they are taken.
            let sim_time = || (swarm_schemas::host_now_ns() - start_unix_ns) as f64 / 1e9;
            // Woken at each scan instant of this scanner's phase, computed from fleet (real) time
            // every time: a periodic monotonic tick would drift against it.
            stage.counters_mut().wake_at = Some(Instant::now() + swarm_sim::pacing(sim_time(), spec.scan_phase_s, rate).1);
            let tracer = stage.tracer(TraceStage::Scanner)?;
            // The next scan is cast half a period before its instant and published at the instant:
            // like a real scanner's, its data are complete when it goes out, and the casting runs
            // while the pipeline is idle (the streams' phases lie within the merge tolerance of each
            // other), not while it works on the scan before. A late tick that skipped the prepared
            // scan casts its scan on the spot.
            let lead = std::time::Duration::from_secs_f64(0.5 / rate);
            let mut prepared: (Option<u64>, Box<LaserScan>) = (None, Box::default());
            stage.run(&[], None, |event, c| {
                if event != Event::Deadline {
                    return Ok(Flow::Continue);
                }
                let start = Instant::now();
                let mut passage = Passage::taken(c);
                let (due, wait) = swarm_sim::pacing(sim_time(), spec.scan_phase_s, rate);
                let next = due.map_or(0, |d| d + 1);
                let publish = due.filter(|&seq| last.is_none_or(|l| seq > l));
                if let Some(seq) = publish {
                    if let Some(l) = last {
                        c.dropped += seq - l - 1; // ticks missed under load
                    }
                    last = Some(seq);
                    let t = sim.scan_time(cfg.vehicle, seq);
                    if let Some(m) = &mut motion {
                        m.before_scan(&sim, t, odometry_period, &mut stamps)?;
                    }
                    let mut header = swarm_schemas::Header::default();
                    out.publish_passing(&mut passage, |scan| {
                        // Scan `seq` is taken at its scheduled instant, whenever the tick fires (it
                        // may fire late under load; the scan is then published late, as a busy
                        // computer delivers a real scan late). Geometry and stamp are of that
                        // instant, the first beam's, so merge decisions do not depend on the load,
                        // only on the clock.
                        if prepared.0 == Some(seq) {
                            *scan = *prepared.1;
                        } else {
                            sim.scan_from(cfg.vehicle, cfg.sensor, &spec.mount, seq, t, scan, &mut truth);
                        }
                        scan.header.stamp = stamps.at(t, scan.header.stamp);
                        if let Some(m) = &motion {
                            m.stamp(&mut scan.header);
                        }
                        header = scan.header;
                        true
                    })?;
                    if let Some(m) = &motion {
                        m.after_scan();
                    }
                    tracer.passed(&header, &passage)?;
                    c.published(start);
                }
                if wait <= lead && prepared.0 != Some(next) {
                    let t = sim.scan_time(cfg.vehicle, next);
                    sim.scan_from(cfg.vehicle, cfg.sensor, &spec.mount, next, t, &mut prepared.1, &mut truth);
                    prepared.0 = Some(next);
                }
                // Woken to cast the next scan, then at its instant.
                c.wake_at = Some(if prepared.0 == Some(next) { start + wait } else { start + wait.saturating_sub(lead) });
                Ok(Flow::Continue)
            })?;
        }
        Source::S300 { device, baud, error_bound_ms } => {
            let mut stamper = PoseStamper::new(&stage, cfg.vehicle, false)?;
            serial::run_s300(&mut stage, &out, &mut stamper, cfg.vehicle, cfg.sensor, &device, baud, error_bound_ms)?;
        }
        Source::Mcap { path, rate, start_unix_ns, follow } => {
            let recorded = swarm_record::read_scans(std::slice::from_ref(&path))?;
            let first_ns = recorded.first_stamp_ns;
            let stream = |key: (u32, u32)| recorded.streams.iter().find(|(k, _)| *k == key).map(|(_, s)| s.clone());
            let scans = stream((cfg.vehicle, cfg.sensor)).unwrap_or_default();
            if scans.is_empty() {
                return Err(format!("{}: no scans of vehicle {} sensor {}", path.display(), cfg.vehicle, cfg.sensor).into());
            }
            let shift = start_unix_ns - first_ns;
            // The vehicle's recorded odometry goes out again with sensor 0's scans, each message
            // up to the scan it precedes, on the same shifted time base.
            let mut odometry: Vec<swarm_schemas::Odometry> = Vec::new();
            if cfg.sensor == 0 {
                let recording = swarm_record::Recording::read(&path)?;
                for o in recording.decoded::<swarm_schemas::Odometry>(&topics::odom(cfg.vehicle)).flatten() {
                    if o.vehicle_id == cfg.vehicle {
                        odometry.push(o);
                    }
                }
                odometry.sort_by_key(|o| o.stamp.ns);
            }
            let odometry_out = if odometry.is_empty() {
                None
            } else {
                Some(stage.runtime().publisher::<swarm_schemas::Odometry>(&topics::odom(cfg.vehicle))?)
            };
            let (mut next, mut next_odometry) = (0usize, 0usize);
            let mut send_until =
                |stamp_limit: i64, c: &mut swarm_runtime::StageCounters| -> Result<(), swarm_runtime::RuntimeError> {
                    let start = Instant::now();
                    if let Some(publisher) = &odometry_out {
                        while next_odometry < odometry.len() && odometry[next_odometry].stamp.ns <= stamp_limit {
                            publisher.publish(|o| {
                                *o = odometry[next_odometry];
                                o.stamp.ns += shift;
                                true
                            })?;
                            next_odometry += 1;
                        }
                    }
                    while next < scans.len() && scans[next].header.stamp.ns <= stamp_limit {
                        out.publish(|scan| {
                            *scan = scans[next];
                            scan.header.stamp.ns += shift;
                            true
                        })?;
                        next += 1;
                        c.published(start);
                    }
                    Ok(())
                };
            match follow {
                None => {
                    // Wall time of a recorded stamp: the recording's start at `start_unix_ns`, then
                    // its time scaled by `rate`; and the recorded stamp due at a wall time.
                    let due = |stamp: i64| start_unix_ns + ((stamp - first_ns) as f64 / rate) as i64;
                    let recorded_at = |unix_ns: i64| first_ns + ((unix_ns - start_unix_ns) as f64 * rate) as i64;
                    let wait_until = |unix_ns: i64| {
                        Instant::now() + Duration::from_nanos((unix_ns - swarm_schemas::host_now_ns()).max(0) as u64)
                    };
                    let times: Vec<i64> = scans.iter().map(|s| s.header.stamp.ns).collect();
                    stage.counters_mut().wake_at = Some(wait_until(due(times[0])));
                    stage.run(&[], None, |event, c| {
                        if event == Event::Deadline {
                            send_until(recorded_at(swarm_schemas::host_now_ns()), c)?;
                            // After the last scan the stage idles (heartbeats only) until stopped.
                            let pending = times.partition_point(|&t| t <= recorded_at(swarm_schemas::host_now_ns()));
                            c.wake_at = times.get(pending).map(|&t| wait_until(due(t)));
                        }
                        Ok(Flow::Continue)
                    })?;
                }
                Some(ego) => {
                    let ego_stamps: Vec<i64> = stream((ego.vehicle, ego.sensor))
                        .ok_or_else(|| {
                            format!("{}: no scans of the ego (vehicle {} sensor {})", path.display(), ego.vehicle, ego.sensor)
                        })?
                        .iter()
                        .map(|s| s.header.stamp.ns)
                        .collect();
                    let is_ego = (cfg.vehicle, cfg.sensor) == (ego.vehicle, ego.sensor);
                    // Foreign scans go out up to half an ego period past the ego scan to come, so
                    // the one nearest to it is there when it is.
                    let lead = if is_ego { 0 } else { ego_stamps.windows(2).map(|w| w[1] - w[0]).min().unwrap_or(0) / 2 };
                    let detections = stage.runtime().subscriber::<swarm_schemas::DetectionSet>(topics::DETECTIONS)?;
                    // The ego scan the pipeline works on next; a set that never comes (a refused
                    // scan) costs at most `STALL` before the replay goes on.
                    const STALL: Duration = Duration::from_millis(300);
                    let mut ego_next = 0usize;
                    send_until(ego_stamps[0] + lead, stage.counters_mut())?;
                    stage.counters_mut().wake_at = Some(Instant::now() + STALL);
                    let bell = detections.doorbell();
                    stage.run(&[bell], None, |event, c| {
                        let before = ego_next;
                        while let Some(d) = detections.receive()? {
                            let done = d.header.stamp.ns - shift;
                            ego_next = ego_next.max(ego_stamps.partition_point(|&t| t <= done));
                        }
                        if event == Event::Deadline && ego_next == before {
                            ego_next += 1;
                        }
                        if ego_next != before || event == Event::Deadline {
                            if let Some(&t) = ego_stamps.get(ego_next) {
                                send_until(t + lead, c)?;
                            }
                            c.wake_at = Some(Instant::now() + STALL);
                        }
                        Ok(Flow::Continue)
                    })?;
                }
            }
        }
        Source::File { path, rate_hz, range_max } => {
            let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
            // A CARMEN log's odometry fields are the vehicle's recorded odometry (JSON scans have none).
            let (scans, odometry): (Vec<LaserScan>, Vec<Pose2>) = if path.extension().is_some_and(|e| e == "json") {
                (vec![swarm_scan_file::parse_json(&text, range_max)?], Vec::new())
            } else {
                swarm_scan_file::parse_carmen(&text)?.into_iter().map(|c| (c.scan, c.odometry)).unzip()
            };
            if scans.is_empty() {
                return Err(format!("{}: no scans", path.display()).into());
            }
            let mut seq = 0u64;
            let mut clock = swarm_runtime::FleetClock::new(stage.runtime(), 1_000_000)?;
            // Sensor 0 publishes the log's odometry on `v<id>/odom`, stamped at each scan's first
            // beam (the log's odometry fields are of its scan), as a vehicle's odometry would.
            let mut odometry_out = if cfg.sensor == 0 && !odometry.is_empty() {
                Some((stage.runtime().publisher::<swarm_schemas::Odometry>(&topics::odom(cfg.vehicle))?, None))
            } else {
                None
            };
            let noise = swarm_sim::OdometryErrorModel::default();
            let mut stamper = PoseStamper::new(&stage, cfg.vehicle, odometry_out.is_some())?;
            stage.run(&[], Some(Duration::from_secs_f64(1.0 / rate_hz)), |event, c| {
                if event != Event::Tick {
                    return Ok(Flow::Continue);
                }
                let now = swarm_schemas::host_now_ns();
                let index = (seq % scans.len() as u64) as usize;
                let recorded = &scans[index];
                // The tick plays the end of the sweep (a scanner sends when it is done): the
                // first beam was (beams − 1) × time_increment earlier.
                let sweep_ns = (recorded.ranges.len().saturating_sub(1) as f64 * recorded.time_increment as f64 * 1e9) as i64;
                let stamp = clock.at(now - sweep_ns).stamp;
                if let Some((publisher, previous)) = &mut odometry_out {
                    let o = recorded_odometry(cfg.vehicle, seq, stamp, odometry[index], *previous, &noise);
                    *previous = Some((o.pose, o.stamp.ns));
                    stamper.add_odometry(&o, now);
                    publisher.publish(|m| {
                        *m = o;
                        true
                    })?;
                }
                stamper.receive(now)?;
                out.publish(|scan| {
                    *scan = *recorded;
                    scan.header.vehicle_id = cfg.vehicle;
                    scan.header.sensor_id = cfg.sensor;
                    scan.header.sequence = seq;
                    scan.header.vehicle_pose = Pose2::default();
                    scan.header.stamp = stamp;
                    // A recording's own poses are not this vehicle's: its localisation's, if any.
                    stamper.stamp(&mut scan.header);
                    true
                })?;
                seq += 1;
                c.messages_out += 1;
                Ok(Flow::Continue)
            })?;
        }
    }
    Ok(())
}

/// An odometry message of a recorded odometry pose `pose` (the odometry frame), number
/// `sequence`, at `stamp`; `previous` (pose, stamp) gives the twist and the increment, whose
/// covariance is `noise`'s (a log does not state its own). A log played again from its start
/// jumps back: the pose history sees the jump and restarts its odometry frame.
pub fn recorded_odometry(
    vehicle: u32,
    sequence: u64,
    stamp: swarm_schemas::FleetStamp,
    pose: Pose2,
    previous: Option<(Pose2, i64)>,
    noise: &swarm_sim::OdometryErrorModel,
) -> swarm_schemas::Odometry {
    let (twist, increment_covariance) = match previous {
        Some((p, t)) if stamp.ns > t => {
            let d = p.between(&pose);
            (swarm_schemas::Twist2::from_motion(&d, (stamp.ns - t) as f64 * 1e-9), noise.increment_covariance(&d))
        }
        _ => Default::default(),
    };
    swarm_schemas::Odometry { vehicle_id: vehicle, sequence, stamp, pose, twist, increment_covariance, ..Default::default() }
}

//! The clock stage process: the server role (a fixed fleet master), the client role (a vehicle
//! that follows a master or any NTP server) or the fleet role (every vehicle serves, and follows
//! the master the fleet elects: no single point of failure), publishing [`ClockState`] for
//! [`swarm_runtime::FleetClock`].
//!
//! The process never sets the system clock and needs no privileges. What it publishes is always
//! relative to this host's `CLOCK_REALTIME`, also when `[simulate]` makes it discipline a
//! simulated vehicle clock (testing), so every stage reads the same host clock.

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use serde::Deserialize;
use swarm_runtime::{topics, Publisher, Stage, HEARTBEAT};
use swarm_schemas::{ClockState, ClockStatus};

use swarm_clock::filter::{Estimate, FilterConfig, Status};
use swarm_clock::server::ServerIdentity;
use swarm_clock::service::{ClientConfig, ClientEvent, ClientLoop, ServerLoop};
use swarm_clock::soft_clock::{host_now_ns, SoftClock};

/// `server` or `client`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Fleet master: this host's clock is fleet time; answers NTP requests. The default, as in
    /// the built-in configuration.
    #[default]
    Server,
    /// Follows `server`.
    Client,
    /// Serves on `listen` and follows the master elected among itself and `servers`
    /// (`swarm_clock::election`): any vehicle may serve fleet time, and fixed infrastructure
    /// servers may be among `servers`.
    Fleet,
}

/// The fleet role's stage counters: the protocol's drops as the client role's, then its place in
/// the election.
pub mod fleet_counters {
    /// Index of the stratum (1: this vehicle is the master; 16: no fleet time).
    pub const STRATUM: usize = 6;
    /// Index of the master's vehicle id + 1 (0: none).
    pub const MASTER: usize = 7;
}

/// Testing: a simulated clock instead of the host's.
#[derive(Debug, Clone, Copy, Default, serde::Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Simulate {
    /// Offset of the simulated clock from the host clock at start (ms).
    pub offset_ms: f64,
    /// Its drift (ppm).
    pub drift_ppm: f64,
    /// Server role: step the served time by `step_ms` this long after start (s).
    pub step_after_s: Option<f64>,
    /// Size of that step (ms).
    pub step_ms: f64,
}

/// The filter's parameters in config units.
#[derive(Debug, Clone, Copy, serde::Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FilterSettings {
    /// Samples compared for the minimum delay.
    pub window: usize,
    /// Selected samples kept for the drift fit.
    pub history: usize,
    /// Without samples this long: holdover (s).
    pub holdover_after_s: f64,
    /// Frequency error assumed for the bound while extrapolating (ppm).
    pub max_drift_ppm: f64,
    /// A sample this far from the estimate counts towards a step (ms).
    pub step_threshold_ms: f64,
    /// Consecutive such samples that make a step.
    pub step_confirm: usize,
}

impl Default for FilterSettings {
    fn default() -> Self {
        let d = FilterConfig::default();
        Self {
            window: d.window,
            history: d.history,
            holdover_after_s: d.holdover_after_ns as f64 / 1e9,
            max_drift_ppm: d.max_drift_ppm,
            step_threshold_ms: d.step_threshold_ns as f64 / 1e6,
            step_confirm: d.step_confirm,
        }
    }
}

impl FilterSettings {
    fn to_config(self) -> FilterConfig {
        FilterConfig {
            window: self.window.max(1),
            history: self.history.max(4),
            holdover_after_ns: (self.holdover_after_s * 1e9) as i64,
            max_drift_ppm: self.max_drift_ppm,
            step_threshold_ns: (self.step_threshold_ms * 1e6) as i64,
            step_confirm: self.step_confirm.max(1),
        }
    }
}

/// Configuration of the process (`[clock]` of the vehicle config, plus `vehicle`).
#[derive(Debug, Clone, serde::Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClockProcessConfig {
    /// The vehicle this computer belongs to.
    pub vehicle: u32,
    /// Role (default: server).
    #[serde(default)]
    pub role: Role,
    /// Server role: address to answer on (default `0.0.0.0:11230`).
    #[serde(default)]
    pub listen: Option<SocketAddr>,
    /// Client role: the master or NTP server.
    #[serde(default)]
    pub server: Option<SocketAddr>,
    /// Fleet role: the other vehicles' clock services and any fixed infrastructure servers.
    #[serde(default)]
    pub servers: Vec<SocketAddr>,
    /// Fleet role: this vehicle's priority in the election (lower wins; ties: the vehicle id).
    #[serde(default = "default_priority")]
    pub priority: u8,
    /// Fleet role: a server that has not answered for this long is gone (ms): 10 polls.
    #[serde(default = "default_silent_after_ms")]
    pub silent_after_ms: f64,
    /// Client role: time between requests (ms).
    #[serde(default = "default_poll_ms")]
    pub poll_interval_ms: f64,
    /// Client role: round trips above this are absurd and dropped (ms).
    #[serde(default = "default_max_delay_ms")]
    pub max_delay_ms: f64,
    /// Server role: the error bound the master claims for its own clock (ms).
    #[serde(default = "default_master_bound_ms")]
    pub master_bound_ms: f64,
    /// Client role: filter parameters.
    #[serde(default)]
    pub filter: FilterSettings,
    /// Testing only.
    #[serde(default)]
    pub simulate: Simulate,
}

fn default_poll_ms() -> f64 {
    100.0
}
fn default_priority() -> u8 {
    128 // PTP's default priority1
}
fn default_silent_after_ms() -> f64 {
    1000.0
}
fn default_max_delay_ms() -> f64 {
    500.0
}
fn default_master_bound_ms() -> f64 {
    0.01
}

/// The default master port (unprivileged; 123 needs root).
pub const DEFAULT_PORT: u16 = 11230;

/// Runs the process until SIGINT/SIGTERM.
pub fn run(stage_name: &str, config: &str) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let cfg: ClockProcessConfig = toml::from_str(config)?;
    let mut stage = Stage::new(stage_name)?;
    let out = stage.runtime().publisher::<ClockState>(topics::CLOCK)?;
    let sim = cfg.simulate;
    let mut clock = SoftClock::with_error((sim.offset_ms * 1e6) as i64, sim.drift_ppm);
    if clock.offset_ns == 0 && clock.drift_ppb == 0.0 {
        clock = SoftClock::HOST;
    }
    match cfg.role {
        Role::Server => {
            if let Some(after) = sim.step_after_s {
                clock.step = Some((host_now_ns() + (after * 1e9) as i64, (sim.step_ms * 1e6) as i64));
            }
            let listen = cfg.listen.unwrap_or_else(|| SocketAddr::from(([0, 0, 0, 0], DEFAULT_PORT)));
            let bound_ns = (cfg.master_bound_ms * 1e6) as i64;
            let identity = ServerIdentity { root_dispersion_ns: bound_ns, ..ServerIdentity::default() };
            let mut server = ServerLoop::bind(listen, clock, identity).map_err(|e| format!("bind {listen}: {e}"))?;
            tracing::info!("serving fleet time on {}", server.local_addr()?);
            let mut next_beat = Instant::now();
            while !stage.termination_requested() {
                if Instant::now() >= next_beat {
                    next_beat += HEARTBEAT;
                    let h = host_now_ns();
                    // A fixed server names no reign: its clients' bounds count whole.
                    let state = (ClockStatus::Synchronised, NO_MASTER_SHARE);
                    publish(&out, cfg.vehicle, h, clock.at(h) - h, clock.drift_ppb, bound_ns, 0.0, state)?;
                    let sc = server.server.counters;
                    let c = stage.counters_mut();
                    c.messages_out = sc.replied;
                    c.rejected = sc.dropped();
                    c.counters[..3].copy_from_slice(&[sc.truncated, sc.malformed, sc.wrong_mode]);
                    stage.heartbeat()?;
                }
                if let Some(d) = server.receive(next_beat.saturating_duration_since(Instant::now()))? {
                    let start = Instant::now(); // processing, not the wait
                    server.answer(&d);
                    stage.counters_mut().messages_in += 1;
                    stage.counters_mut().processed(start);
                }
            }
        }
        Role::Client => {
            let server = cfg.server.ok_or("role = \"client\" needs `server = \"HOST:PORT\"`")?;
            let filter = cfg.filter.to_config();
            let growth = filter.max_drift_ppm * 1e3; // 1 ppm = 1000 ns per s
            let mut client = ClientLoop::new(ClientConfig {
                server,
                poll_interval: Duration::from_secs_f64(cfg.poll_interval_ms.max(1.0) / 1e3),
                max_delay: Duration::from_secs_f64(cfg.max_delay_ms.max(0.001) / 1e3),
                local_clock: clock,
                filter,
            })?;
            let mut next_beat = Instant::now();
            while !stage.termination_requested() {
                let beat = Instant::now() >= next_beat;
                let event = if beat { ClientEvent::Timeout } else { client.step(next_beat)? };
                let start = Instant::now(); // processing, not the wait in `step`
                if matches!(event, ClientEvent::Sample { .. }) || beat {
                    let h = host_now_ns();
                    let local = clock.at(h);
                    let e: Estimate = client.filter.estimate(local);
                    // fleet − host = (fleet − local) + (local − host)
                    let status = clock_status(e.status);
                    publish(
                        &out,
                        cfg.vehicle,
                        h,
                        e.offset_ns + (local - h),
                        e.drift_ppb + clock.drift_ppb,
                        e.error_bound_ns,
                        growth,
                        (status, NO_MASTER_SHARE),
                    )?;
                    let k = client.client.counters;
                    let c = stage.counters_mut();
                    c.messages_in = k.accepted;
                    c.messages_out += 1;
                    c.dropped = k.lost;
                    c.rejected = k.dropped();
                    c.counters = [
                        k.truncated,
                        k.malformed,
                        k.wrong_mode,
                        k.replayed,
                        k.bogus_origin,
                        k.kiss,
                        k.absurd,
                        client.filter.steps(),
                    ];
                    c.processed(start);
                }
                if beat {
                    next_beat += HEARTBEAT;
                    stage.heartbeat()?;
                }
            }
        }
        Role::Fleet => run_fleet(&cfg, &mut stage, &out, clock)?,
    }
    stage.heartbeat()?;
    Ok(())
}

/// The fleet role until SIGINT/SIGTERM.
fn run_fleet(
    cfg: &ClockProcessConfig,
    stage: &mut Stage,
    out: &Publisher<ClockState>,
    clock: SoftClock,
) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    use swarm_clock::election::Rank;
    use swarm_clock::fleet::{FleetConfig, FleetLoop, Holding};
    let listen = cfg.listen.unwrap_or_else(|| SocketAddr::from(([0, 0, 0, 0], DEFAULT_PORT)));
    let filter = cfg.filter.to_config();
    let growth = filter.max_drift_ppm * 1e3; // 1 ppm = 1000 ns per s
    let rank = Rank { priority: cfg.priority, id: cfg.vehicle as u16 };
    let mut fleet = FleetLoop::bind(FleetConfig {
        listen,
        servers: cfg.servers.clone(),
        rank,
        poll_interval: Duration::from_secs_f64(cfg.poll_interval_ms.max(1.0) / 1e3),
        max_delay: Duration::from_secs_f64(cfg.max_delay_ms.max(0.001) / 1e3),
        silent_after: Duration::from_secs_f64(cfg.silent_after_ms.max(1.0) / 1e3),
        master_bound_ns: (cfg.master_bound_ms * 1e6) as i64,
        local_clock: clock,
        filter,
    })
    .map_err(|e| format!("bind {listen}: {e}"))?;
    tracing::info!("fleet time on {} (priority {}), polling {:?}", fleet.local_addr()?, cfg.priority, cfg.servers);
    let mut next_beat = Instant::now();
    while !stage.termination_requested() {
        let beat = Instant::now() >= next_beat;
        let sampled = if beat { false } else { fleet.step(next_beat)? };
        let start = Instant::now(); // processing, not the wait in `step`
        if let Some(holding) = fleet.elect() {
            match holding {
                Holding::Nothing => tracing::info!("no fleet time: waiting for a better-ranked vehicle to start it"),
                Holding::Master { bound_ns, .. } => {
                    tracing::info!("serving as the fleet's time master (claimed bound {:.3} ms)", bound_ns as f64 / 1e6)
                }
                Holding::Following(i) => {
                    tracing::info!("following {} ({:?})", fleet.peers[i].address, fleet.peers[i].candidate.rank)
                }
            }
        }
        if sampled || beat {
            let h = host_now_ns();
            let local = clock.at(h);
            let e = fleet.estimate(local);
            // A master that others hear lets its bound grow only by its drift's uncertainty.
            let growth = match fleet.holding() {
                Holding::Master { growth_ns_per_s, .. } if e.status == Status::Synchronised => growth_ns_per_s,
                _ => growth,
            };
            // fleet − host = (fleet − local) + (local − host).
            publish(
                out,
                cfg.vehicle,
                h,
                e.offset_ns + (local - h),
                e.drift_ppb + clock.drift_ppb,
                e.error_bound_ns,
                growth,
                (clock_status(e.status), fleet.master_share(local)),
            )?;
            let c = stage.counters_mut();
            let mut k = swarm_clock::client::ClientCounters::default();
            for p in &fleet.peers {
                k += p.client.counters;
            }
            let sc = fleet.server_counters;
            c.messages_in = k.accepted;
            c.messages_out = sc.replied;
            c.dropped = k.lost;
            c.rejected = k.dropped() + sc.dropped() + fleet.unknown_sender;
            c.counters = [
                k.truncated + sc.truncated,
                k.malformed + sc.malformed,
                k.wrong_mode + sc.wrong_mode,
                k.replayed,
                k.bogus_origin + fleet.unknown_sender,
                k.kiss,
                fleet.stratum() as u64,
                fleet.master_rank().map_or(0, |r| r.id as u64 + 1),
            ];
            c.processed(start);
        }
        if beat {
            next_beat += HEARTBEAT;
            stage.heartbeat()?;
        }
    }
    Ok(())
}

/// The master share of a role that knows none (fixed server and client): the bound counts whole.
const NO_MASTER_SHARE: (i64, u64) = (0, 0);

fn clock_status(s: Status) -> ClockStatus {
    match s {
        Status::Unsynchronised => ClockStatus::Unsynchronised,
        Status::Synchronising => ClockStatus::Synchronising,
        Status::Synchronised => ClockStatus::Synchronised,
        Status::Holdover => ClockStatus::Holdover,
    }
}

#[allow(clippy::too_many_arguments)]
fn publish(
    out: &Publisher<ClockState>,
    vehicle: u32,
    host_ns: i64,
    offset_ns: i64,
    drift_ppb: f64,
    bound_ns: i64,
    growth_ns_per_s: f64,
    (status, (master_bound_ns, master_reign)): (ClockStatus, (i64, u64)),
) -> Result<(), swarm_runtime::RuntimeError> {
    out.publish(|s| {
        *s = ClockState {
            vehicle_id: vehicle,
            status: status as u8,
            reserved: [0; 3],
            local_reference_ns: host_ns,
            offset_ns,
            drift_ppb,
            error_bound_ns: bound_ns,
            bound_growth_ns_per_s: growth_ns_per_s,
            master_bound_ns,
            master_reign,
        };
        true
    })?;
    Ok(())
}

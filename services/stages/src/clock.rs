//! The clock stage process: the server role (fleet master) or the client role (a vehicle that
//! follows a master or any NTP server), publishing [`ClockState`] for [`swarm_runtime::FleetClock`].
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
                    publish(&out, cfg.vehicle, h, clock.at(h) - h, clock.drift_ppb, bound_ns, 0.0, ClockStatus::Synchronised)?;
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
                    let status = match e.status {
                        Status::Unsynchronised => ClockStatus::Unsynchronised,
                        Status::Synchronising => ClockStatus::Synchronising,
                        Status::Synchronised => ClockStatus::Synchronised,
                        Status::Holdover => ClockStatus::Holdover,
                    };
                    publish(
                        &out,
                        cfg.vehicle,
                        h,
                        e.offset_ns + (local - h),
                        e.drift_ppb + clock.drift_ppb,
                        e.error_bound_ns,
                        growth,
                        status,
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
    }
    stage.heartbeat()?;
    Ok(())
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
    status: ClockStatus,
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
        };
        true
    })?;
    Ok(())
}

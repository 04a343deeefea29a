//! Example plug-in sensor for `swarm run`: a second S300 mounted at the rear of the ego vehicle
//! (simulated in the LivingLab scenario), publishing `LaserScan`s on `v{vehicle}/s{sensor}/scan`.
//!
//! A plug-in is any executable that
//! 1. reads its configuration (TOML) from `SWARM_STAGE_CONFIG` — `vehicle` and `sensor` are
//!    always set by the supervisor, the rest comes from the `config` table of its entry;
//! 2. joins the runtime instance named by `SWARM_IOX2_PREFIX` (here via [`Stage::new`]);
//! 3. publishes its scans on `topics::scan(vehicle, sensor)` with its sensor id and mount pose in
//!    the header, and heartbeats on `status/<name>` (the [`Stage`] loop does both);
//! 4. stamps each scan with the fleet time of its first beam, through the vehicle's
//!    [`FleetClock`](swarm_runtime::FleetClock) (the clock service's offset and bound);
//! 5. exits on SIGTERM.
//!
//! `fault = "garbage"` publishes corrupt scans (wrong ids, NaN/negative ranges, broken geometry)
//! and `fault = "die"` exits after 20 scans: both exist to test that the pipeline survives a
//! misbehaving plug-in.

use std::time::Instant;

use serde::Deserialize;
use swarm_runtime::{topics, Event, Flow, Stage};
use swarm_schemas::{LaserScan, Pose2};
use swarm_sim::{ScanTruth, Scenario, Simulator};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Config {
    vehicle: u32,
    sensor: u32,
    /// Mount pose in the vehicle frame (default: rear, facing backwards).
    #[serde(default = "rear")]
    mount: Pose2,
    /// Fleet time (Unix ns) of simulation time 0; the same as the built-in scanners' when the
    /// supervisor passes `start_unix_ns` (it does for plug-ins with `source = "sim"`).
    start_unix_ns: Option<i64>,
    #[serde(default)]
    fault: Option<String>,
}

fn rear() -> Pose2 {
    Pose2::new(-0.30, 0.0, std::f64::consts::PI)
}

fn main() -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let cfg: Config = toml::from_str(&swarm_runtime::stage_config_text())?;
    let name = std::env::args().nth(1).unwrap_or_else(|| "rear-scanner".into());
    let mut stage = Stage::new(&name)?;
    let out = stage.runtime().publisher::<LaserScan>(&topics::scan(cfg.vehicle, cfg.sensor))?;
    let mut scenario = Scenario::livinglab();
    let start = cfg.start_unix_ns.unwrap_or_else(swarm_schemas::host_now_ns);
    scenario.clock.epoch_ns = start;
    let rate = scenario.sensor.scan_rate_hz;
    let phase = scenario.vehicle(cfg.vehicle).ok_or("vehicle not in the scenario")?.scan_phase_s - 0.002;
    // Until a clock service publishes: the host clock with the scenario's bound.
    let mut clock = swarm_runtime::FleetClock::new(stage.runtime(), (scenario.clock.error_bound_s * 1e9) as i64)?;
    let mut sim = Simulator::new(scenario);
    let mut truth = ScanTruth::default();
    let mut last: Option<u64> = None;
    let mut published = 0u32;
    let sim_time = || (swarm_schemas::host_now_ns() - start) as f64 / 1e9;
    // Woken at each scan instant of this scanner's phase, recomputed from real time every scan
    // (a periodic monotonic tick would drift against it).
    stage.counters_mut().wake_at = Some(Instant::now() + swarm_sim::pacing(sim_time(), phase, rate).1);
    stage.run(&[], None, |event, c| {
        if event != Event::Deadline {
            return Ok(Flow::Continue);
        }
        let (due, wait) = swarm_sim::pacing(sim_time(), phase, rate);
        c.wake_at = Some(Instant::now() + wait);
        let Some(seq) = due else { return Ok(Flow::Continue) };
        if last.is_some_and(|l| seq <= l) {
            return Ok(Flow::Continue);
        }
        last = Some(seq);
        let garbage = cfg.fault.as_deref() == Some("garbage");
        out.publish(|scan| {
            // Taken at its scheduled instant of the host clock, which the fleet clock dates.
            let t = phase + seq as f64 / rate;
            sim.scan_from(cfg.vehicle, cfg.sensor, &cfg.mount, seq, t, scan, &mut truth);
            scan.header.stamp = clock.at(start + (t * 1e9).round() as i64).stamp;
            if garbage {
                match seq % 3 {
                    0 => scan.header.vehicle_id = 99,               // claims another vehicle
                    1 => scan.ranges.as_mut_slice().fill(f32::NAN), // no valid beam
                    _ => scan.angle_increment = f32::NAN,           // unusable geometry
                }
            }
            true
        })?;
        c.messages_out += 1;
        published += 1;
        if cfg.fault.as_deref() == Some("die") && published >= 20 {
            std::process::exit(3);
        }
        Ok(Flow::Continue)
    })?;
    Ok(())
}

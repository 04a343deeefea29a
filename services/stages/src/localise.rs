//! The localise stage process: each localised vehicle's own scans and wheel odometry in, its map
//! pose out on `v<id>/pose`. One process localises every vehicle whose scanner runs on this
//! computer (on a vehicle: the vehicle itself; in a simulated run: the simulated peers too).

use std::time::Instant;

use serde::Deserialize;
use swarm_localise::{LocaliseConfig, Localiser};
use swarm_runtime::{topics, Event, Flow, Stage, Subscriber};
use swarm_schemas::{FleetStamp, LaserScan, Odometry, Pose2, VehiclePose};

/// A vehicle to localise.
#[derive(Debug, Clone, Copy, serde::Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LocalisedVehicle {
    /// Vehicle.
    pub vehicle: u32,
    /// The sensor whose scans are matched.
    pub sensor: u32,
    /// Its map pose `[x, y, θ]` where its odometry started (m, rad); none: a global search
    /// over the map finds it.
    #[serde(default)]
    pub initial_pose: Option<[f64; 3]>,
    /// Fleet time (ns) of `initial_pose`; none: the stage's start.
    #[serde(default)]
    pub initial_stamp_ns: Option<i64>,
}

/// Configuration of the process.
#[derive(Debug, Clone, serde::Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LocaliseProcessConfig {
    /// The vehicles.
    pub vehicles: Vec<LocalisedVehicle>,
    /// The map segments `[x0, y0, x1, y1]` (map frame).
    #[serde(default)]
    pub map: Vec<[f64; 4]>,
    /// An occupancy map (ROS `map_server` YAML, absolute path) whose occupied cells join the
    /// segments as short walls ([`swarm_map::OccupancyMap::wall_segments`]).
    #[serde(default)]
    pub map_file: Option<std::path::PathBuf>,
    /// The localisation's parameters.
    #[serde(default)]
    pub localise: LocaliseConfig,
}

impl LocaliseProcessConfig {
    /// Refuses what the stage cannot run with, naming the key.
    pub fn validate(&self) -> Result<(), String> {
        self.localise.validate()?;
        if self.map.is_empty() && self.map_file.is_none() {
            return Err("[localise] needs a map to localise in: [map] scenario, segments or file".into());
        }
        for v in &self.vehicles {
            if v.initial_pose.is_some_and(|p| !p.iter().all(|x| x.is_finite())) {
                return Err(format!("[localise] vehicle {}: initial_pose must be finite", v.vehicle));
            }
        }
        Ok(())
    }
}

/// Stage counters (`swarm status`): good matches, bad matches, times lost, global searches,
/// searches that found a pose, odometry messages refused, poses taken from a search made in doubt.
pub const COUNTERS: [&str; 7] = ["good", "bad", "lost", "searches", "found", "odometry refused", "moved"];

/// Runs the process until SIGINT/SIGTERM.
pub fn run(stage_name: &str, config: &str) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let mut cfg: LocaliseProcessConfig = toml::from_str(config)?;
    cfg.validate()?;
    cfg.map.extend(crate::map_file_segments(cfg.map_file.as_deref())?);
    let mut stage = Stage::new(stage_name)?;
    let rt = stage.runtime();
    let scans = cfg
        .vehicles
        .iter()
        .map(|v| rt.subscriber::<LaserScan>(&topics::scan(v.vehicle, v.sensor)))
        .collect::<Result<Vec<Subscriber<LaserScan>>, _>>()?;
    let odometry =
        cfg.vehicles.iter().map(|v| rt.subscriber::<Odometry>(&topics::odom(v.vehicle))).collect::<Result<Vec<_>, _>>()?;
    let poses =
        cfg.vehicles.iter().map(|v| rt.publisher::<VehiclePose>(&topics::pose(v.vehicle))).collect::<Result<Vec<_>, _>>()?;
    let mut clock = swarm_runtime::FleetClock::new(stage.runtime(), 1_000_000)?;
    let start = clock.now().stamp;
    let mut localisers: Vec<Localiser> = cfg
        .vehicles
        .iter()
        .map(|v| {
            let mut l = Localiser::new(v.vehicle, &cfg.map, cfg.localise);
            // The configured pose is where the odometry started (its frame's origin), so it
            // holds through odometry however late the stage starts or restarts.
            if let Some([x, y, theta]) = v.initial_pose {
                let stamp = FleetStamp::new(v.initial_stamp_ns.unwrap_or(start.ns), start.error_bound_ns);
                l.set_initial_pose(Pose2::new(x, y, theta), stamp, 0.05, 1f64.to_radians());
            }
            l
        })
        .collect();
    tracing::info!(
        "localising vehicles {:?} in a map of {} segments",
        cfg.vehicles.iter().map(|v| v.vehicle).collect::<Vec<_>>(),
        cfg.map.len()
    );
    // Inputs: scans 0..n, odometry n..2n.
    let n = cfg.vehicles.len();
    let bells: Vec<_> = scans.iter().map(|s| s.doorbell()).chain(odometry.iter().map(|o| o.doorbell())).collect();
    let mut refused_odometry = 0u64;
    stage.run(&bells, None, |event, c| {
        let Event::Input(i) = event else { return Ok(Flow::Continue) };
        let k = i % n;
        let now = clock.now().stamp.ns;
        // Odometry first, whichever rang: a scan is matched with the odometry up to it.
        while let Some(o) = odometry[k].receive()? {
            c.messages_in += 1;
            if let Err(why) = localisers[k].add_odometry(&o, now) {
                refused_odometry += 1;
                c.rejected += 1;
                tracing::debug!("vehicle {}: odometry refused: {why}", cfg.vehicles[k].vehicle);
            }
        }
        // Only the newest scan is matched: after a stall the ones before it are history, and
        // matching each would only delay the pose that counts.
        let mut newest = None;
        while let Some(scan) = scans[k].receive()? {
            c.messages_in += 1;
            if newest.is_some() {
                c.dropped += 1;
            }
            newest = Some(scan);
        }
        if let Some(scan) = newest {
            let t0 = Instant::now();
            let estimate = localisers[k].localise(&scan);
            poses[k].publish(|p| {
                *p = estimate;
                true
            })?;
            c.messages_out += 1;
            c.processed(t0);
        }
        let totals = localisers.iter().fold([0u64; 6], |mut a, l| {
            let x = l.counters();
            for (t, v) in a.iter_mut().zip([x.good, x.bad, x.lost, x.searches, x.found, x.moved]) {
                *t += v;
            }
            a
        });
        c.counters[..5].copy_from_slice(&totals[..5]);
        c.counters[5] = refused_odometry;
        c.counters[6] = totals[5];
        Ok(Flow::Continue)
    })?;
    Ok(())
}

//! Evaluation with estimated poses: every simulated vehicle runs on its own wheel odometry and
//! localisation, as on a real fleet, instead of the simulator's truth. Each scan leaves its
//! vehicle with the pose its history predicts for the first beam (the last estimate moved on by
//! odometry: what the scanner stage stamps, from the estimates published), then its localisation matches the scan; the error of
//! every estimate against the truth (in the map's frame) is what the report gives per vehicle.

use std::collections::BTreeMap;

use serde::Serialize;
use swarm_localise::{LocaliseConfig, Localiser, PoseHistory};
use swarm_schemas::{FleetStamp, LaserScan, LocalisationState, Pose2, PoseSource};
use swarm_sim::{SimOdometer, Simulator};

/// Localisation error figures of one vehicle.
#[derive(Debug, Clone, Default, Serialize)]
pub struct LocalisationReport {
    /// Scans localised.
    pub scans: u64,
    /// Median position error (m).
    pub position_median_m: f64,
    /// 99th percentile position error (m).
    pub position_p99_m: f64,
    /// Largest position error (m).
    pub position_max_m: f64,
    /// Median heading error (degrees).
    pub heading_median_deg: f64,
    /// 99th percentile heading error (degrees).
    pub heading_p99_deg: f64,
    /// Time not tracking (lost or initialising), s.
    pub time_not_tracking_s: f64,
    /// Times found lost.
    pub lost: u64,
    /// Global searches.
    pub searches: u64,
}

/// One simulated vehicle's odometer and localisation.
pub struct VehicleLocalisation {
    id: u32,
    odometer: SimOdometer,
    localiser: Localiser,
    /// What the vehicle's scanner stamps from: the estimates the localiser published and the
    /// odometry (as `PoseStamper` in the scanner stage), not the localiser's own history, which
    /// keeps a bad match out.
    published: PoseHistory,
    map_from_world: Pose2,
    /// The last scan stamped, and the header it got (a scan asked for twice keeps it).
    last: Option<(u64, swarm_schemas::Header)>,
    position_errors: Vec<f64>,
    heading_errors: Vec<f64>,
    not_tracking: u64,
    period_s: f64,
}

impl VehicleLocalisation {
    /// Vehicle `id` of `sim`, localising in `map` (the vehicles' map, in its frame), started at
    /// its true pose at time 0 with σ 5 cm and 1° (an operator's initial pose).
    pub fn new(sim: &Simulator, id: u32, map: &[[f64; 4]], config: LocaliseConfig) -> Option<Self> {
        let sc = sim.scenario();
        let map_from_world = sc.map_from_world();
        let mut localiser = Localiser::new(id, map, config);
        let start = map_from_world.compose(&sim.pose_of(id, 0.0)?);
        localiser.set_initial_pose(start, FleetStamp::new(sc.clock.epoch_ns, 0), 0.05, 1f64.to_radians());
        let mut odometer = sim.odometer(id)?;
        let first = sim.odometry(id, &mut odometer, 0.0);
        let _ = localiser.add_odometry(&first, i64::MAX);
        let published = localiser.history().clone();
        Some(Self {
            id,
            odometer,
            localiser,
            published,
            map_from_world,
            last: None,
            position_errors: Vec::new(),
            heading_errors: Vec::new(),
            not_tracking: 0,
            period_s: 1.0 / sc.sensor.scan_rate_hz,
        })
    }

    /// Gives `scan` (number `seq`, taken at simulation time `t`) the pose its vehicle's history
    /// predicts, then localises the vehicle with it; `truth` is its true pose at the first beam.
    pub fn stamp(&mut self, sim: &Simulator, seq: u64, t: f64, scan: &mut LaserScan, truth: &Pose2) {
        if let Some((last_seq, header)) = self.last {
            if seq <= last_seq {
                if seq == last_seq {
                    scan.header = header;
                }
                return;
            }
        }
        // Odometry as a 50 Hz source has delivered it by the end of the sweep.
        let sweep = scan.ranges.len() as f64 * scan.time_increment as f64;
        let period = 1.0 / sim.scenario().odometry.rate_hz;
        loop {
            let at = ((self.odometer.time_s() / period).round() + 1.0) * period;
            if at > t + sweep {
                break;
            }
            let o = sim.odometry(self.id, &mut self.odometer, at);
            let _ = self.localiser.add_odometry(&o, i64::MAX);
            let _ = self.published.add_odometry(&o, i64::MAX);
        }
        let h = &mut scan.header;
        match self.published.pose_at(h.stamp.ns) {
            Ok(p) => p.stamp(h),
            Err(_) => {
                h.localisation = LocalisationState::Lost as u8;
                h.pose_source = PoseSource::Odometry as u8;
                h.pose_covariance = swarm_schemas::UNKNOWN_POSE_COVARIANCE;
            }
        }
        let estimate = self.localiser.localise(scan);
        self.published.add_estimate(&estimate);
        let real = self.map_from_world.compose(truth);
        self.position_errors.push((estimate.pose.x - real.x).hypot(estimate.pose.y - real.y));
        self.heading_errors.push(swarm_schemas::wrap_angle(estimate.pose.theta - real.theta).abs().to_degrees());
        self.not_tracking += (estimate.state != LocalisationState::Tracking as u8) as u64;
        self.last = Some((seq, scan.header));
    }

    /// The figures so far.
    pub fn report(&self) -> LocalisationReport {
        let mut pos = self.position_errors.clone();
        let mut head = self.heading_errors.clone();
        let c = self.localiser.counters();
        LocalisationReport {
            scans: pos.len() as u64,
            position_median_m: crate::stats::percentile(&mut pos, 50.0),
            position_p99_m: crate::stats::percentile(&mut pos, 99.0),
            position_max_m: pos.iter().copied().fold(0.0, f64::max),
            heading_median_deg: crate::stats::percentile(&mut head, 50.0),
            heading_p99_deg: crate::stats::percentile(&mut head, 99.0),
            time_not_tracking_s: self.not_tracking as f64 * self.period_s,
            lost: c.lost,
            searches: c.searches,
        }
    }
}

/// The vehicles of an evaluation, by id.
pub type Fleet = BTreeMap<u32, VehicleLocalisation>;

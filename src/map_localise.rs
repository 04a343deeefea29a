//! `swarm map localise`: the localisation stage's algorithm ([`swarm_localise::Localiser`]) run
//! over a recorded CARMEN log — its odometry fields and scans, no simulator anywhere — against
//! a `map_server` map, each estimate compared with a reference pose of the same scan.
//!
//! The reference is meant to be the poses of `swarm map build --scan-match` (the map's own
//! frame): a correlative search on the raw returns ([`swarm_map::mapping`]), where the
//! localisation is a Gauss–Newton match against walls extracted from the built grid, predicted by
//! odometry. Agreement says the localisation finds, from odometry and scans alone, the poses the
//! map was built with; it cannot say how true the map itself is (a log with surveyed poses
//! would).
//!
//! The log states no times: scans are taken `1 / rate_hz` apart (default 5 Hz: laserazosSM3's
//! 62 m in 778 scans is then 0.4 m/s, an indoor robot's pace). Its odometry reaches the
//! localisation as the `file` scanner source publishes it ([`swarm_stages::scanner::recorded_odometry`]).

use std::path::Path;

use serde::Serialize;
use swarm_localise::{LocaliseConfig, Localiser};
use swarm_map::OccupancyMap;
use swarm_schemas::{FleetStamp, LocalisationState, Pose2};

use crate::eval_localise::LocalisationReport;

/// What a localisation of a log gave.
#[derive(Debug, Clone, Default, Serialize)]
pub struct LogLocalisation {
    /// Scans in the log.
    pub scans: usize,
    /// Error against the reference poses, over the scans that have one.
    pub localisation: LocalisationReport,
    /// Scans of the log tracked (state `Tracking`).
    pub tracked: usize,
    /// For scale: the log's odometry against the reference at its worst (m), both started at
    /// the first reference pose.
    pub odometry_position_max_m: f64,
    /// The same for heading (degrees).
    pub odometry_heading_max_deg: f64,
}

/// Localises `log` in `map` on its odometry, starting from the first reference pose (σ 5 cm and
/// 1°, an operator's initial pose), and compares every estimate with `reference` (`(scan,
/// pose)`, map frame).
pub fn localise_log(
    log: &Path,
    map: &OccupancyMap,
    reference: &[(usize, Pose2)],
    config: LocaliseConfig,
    rate_hz: f64,
) -> Result<LogLocalisation, String> {
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        return Err(format!("rate {rate_hz} Hz: must be a positive number"));
    }
    let text = std::fs::read_to_string(log).map_err(|e| format!("{}: {e}", log.display()))?;
    let scans = swarm_scan_file::parse_carmen(&text).map_err(|e| format!("{}: {e}", log.display()))?;
    let by_scan: std::collections::BTreeMap<usize, Pose2> = reference.iter().copied().collect();
    let Some((&first, &start)) = by_scan.iter().next() else {
        return Err("no reference poses: the first one is the initial pose".into());
    };
    if first >= scans.len() {
        return Err(format!("reference pose of scan {first}: the log has {} scans", scans.len()));
    }
    let segments = map.wall_segments();
    if segments.is_empty() {
        return Err("the map has no occupied cell to localise against".into());
    }
    let mut localiser = Localiser::new(0, &segments, config);
    let period_ns = (1e9 / rate_hz).round() as i64;
    let stamp_of = |k: usize| FleetStamp::new(1_000_000_000_000 + k as i64 * period_ns, 0);
    // The map pose of the odometry frame's origin, from the first reference pose.
    let origin = start.compose(&scans[first].odometry.inverse());
    localiser.set_initial_pose(origin, stamp_of(first), 0.05, 1f64.to_radians());
    let noise = swarm_sim::OdometryErrorModel::default();
    let (mut position, mut heading) = (Vec::new(), Vec::new());
    let mut out = LogLocalisation { scans: scans.len(), ..Default::default() };
    let mut previous = None;
    let mut not_tracking = 0u64;
    for (k, recorded) in scans.iter().enumerate().skip(first) {
        let stamp = stamp_of(k);
        let o = swarm_stages::scanner::recorded_odometry(0, k as u64, stamp, recorded.odometry, previous, &noise);
        previous = Some((o.pose, stamp.ns));
        // A refused increment (a jump, NaN) is counted by the history; the scan is still matched.
        let _ = localiser.add_odometry(&o, stamp.ns);
        let mut scan = recorded.scan;
        scan.header.vehicle_id = 0;
        scan.header.sequence = k as u64;
        scan.header.stamp = stamp;
        let estimate = localiser.localise(&scan);
        let tracking = estimate.state == LocalisationState::Tracking as u8;
        out.tracked += tracking as usize;
        if let Some(truth) = by_scan.get(&k) {
            position.push((estimate.pose.x - truth.x).hypot(estimate.pose.y - truth.y));
            heading.push(swarm_schemas::wrap_angle(estimate.pose.theta - truth.theta).abs().to_degrees());
            not_tracking += !tracking as u64;
            let dead_reckoned = origin.compose(&recorded.odometry);
            out.odometry_position_max_m =
                out.odometry_position_max_m.max((dead_reckoned.x - truth.x).hypot(dead_reckoned.y - truth.y));
            out.odometry_heading_max_deg =
                out.odometry_heading_max_deg.max(swarm_schemas::wrap_angle(dead_reckoned.theta - truth.theta).abs().to_degrees());
        }
    }
    let c = localiser.counters();
    out.localisation = LocalisationReport {
        scans: position.len() as u64,
        position_max_m: position.iter().copied().fold(0.0, f64::max),
        position_median_m: crate::stats::percentile(&mut position, 50.0),
        position_p99_m: crate::stats::percentile(&mut position, 99.0),
        heading_median_deg: crate::stats::percentile(&mut heading, 50.0),
        heading_p99_deg: crate::stats::percentile(&mut heading, 99.0),
        time_not_tracking_s: not_tracking as f64 / rate_hz,
        lost: c.lost,
        searches: c.searches,
    };
    Ok(out)
}

impl std::fmt::Display for LogLocalisation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let l = &self.localisation;
        writeln!(f, "{} scans localised on their odometry, {} compared with the reference poses", self.scans, l.scans)?;
        writeln!(
            f,
            "position error median {:.2} cm, p99 {:.2} cm, max {:.2} cm; heading median {:.3}°, p99 {:.3}°",
            l.position_median_m * 100.0,
            l.position_p99_m * 100.0,
            l.position_max_m * 100.0,
            l.heading_median_deg,
            l.heading_p99_deg
        )?;
        writeln!(
            f,
            "tracking {} of {} scans ({:.1} s of the compared not tracking); lost {} times, {} global searches",
            self.tracked, self.scans, l.time_not_tracking_s, l.lost, l.searches
        )?;
        write!(
            f,
            "for scale, the log's odometry alone: up to {:.2} m and {:.1}° off the reference",
            self.odometry_position_max_m, self.odometry_heading_max_deg
        )
    }
}

//! `swarm map build`: an occupancy map (ROS `map_server` YAML + PGM) from recorded scans with
//! poses, so that a vehicle that drove its hall once has its map for the static-map prior.
//!
//! Sources: CARMEN logs (`.log`, `.clf`: each `FLASER` line's laser pose) and recordings of
//! `swarm record` (`.mcap`, or a folder of rotated files: each scan's sensor pose, the vehicle's
//! map pose from its header composed with the sensor mount). Every scan of every stream counts.

use std::path::{Path, PathBuf};

use swarm_map::{MapBuilder, OccupancyMap};
use swarm_schemas::Pose2;

/// What went into a built map.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BuildCounts {
    /// Scans traced.
    pub scans: usize,
    /// Scans left out: a pose that is not finite.
    pub without_pose: usize,
}

fn finite(p: &Pose2) -> bool {
    p.x.is_finite() && p.y.is_finite() && p.theta.is_finite()
}

/// Builds a map of `resolution` (m) cells from every scan of `sources`.
pub fn build(sources: &[PathBuf], resolution: f64) -> Result<(OccupancyMap, BuildCounts), String> {
    let mut builder = MapBuilder::new(resolution);
    let mut counts = BuildCounts::default();
    let mut add = |pose: Pose2, scan: &swarm_schemas::LaserScan, counts: &mut BuildCounts| {
        if finite(&pose) {
            builder.add(pose, scan);
            counts.scans += 1;
        } else {
            counts.without_pose += 1;
        }
    };
    for path in sources {
        let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
        if ext == "log" || ext == "clf" {
            let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
            let scans = swarm_scan_file::parse_carmen(&text).map_err(|e| format!("{}: {e}", path.display()))?;
            for s in &scans {
                add(s.laser_pose, &s.scan, &mut counts);
            }
        } else {
            let files = crate::replay::recording_files(path)?;
            let recorded = swarm_record::read_scans(&files).map_err(|e| e.to_string())?;
            for (_, scans) in &recorded.streams {
                for scan in scans {
                    add(scan.header.vehicle_pose, scan, &mut counts);
                }
            }
        }
    }
    let map = builder.build().map_err(|e| format!("no map: {e}"))?;
    Ok((map, counts))
}

/// Builds and writes the map (`out` the YAML; its PGM beside it).
pub fn build_to(sources: &[PathBuf], out: &Path, resolution: f64) -> Result<String, String> {
    let (map, counts) = build(sources, resolution)?;
    let image = map.save(out).map_err(|e| e.to_string())?;
    Ok(format!(
        "{} scans → {} × {} cells of {resolution} m ({} occupied){}: {} + {}",
        counts.scans,
        map.width,
        map.height,
        map.occupied(),
        if counts.without_pose > 0 { format!(", {} scans without a pose left out", counts.without_pose) } else { String::new() },
        out.display(),
        image.display()
    ))
}

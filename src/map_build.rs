//! `swarm map build`: an occupancy map (ROS `map_server` YAML + PGM) from recorded scans with
//! poses, so that a vehicle that drove its hall once has its map for the static-map prior.
//!
//! Sources: CARMEN logs (`.log`, `.clf`: each `FLASER` line's laser pose) and recordings of
//! `swarm record` (`.mcap`, or a folder of rotated files: each scan's sensor pose, the vehicle's
//! map pose from its header composed with the sensor mount). Every scan of every stream counts.
//!
//! With `--scan-match` those poses are only the prediction: the mapping pass
//! ([`swarm_map::mapping`]) re-estimates each scan's pose by matching it against the scans
//! before it, and the map is built from the matched poses. A log whose odometry is its only pose
//! (laserazosSM3's) needs it; the poses can be written out (`--poses`) as the reference
//! `swarm map localise` compares a localisation of the same log with.

use std::path::{Path, PathBuf};

use swarm_map::mapping::{MappedPose, MappingConfig, MappingCounts, ScanMatchingMapper};
use swarm_map::{MapBuilder, OccupancyMap};
use swarm_schemas::Pose2;

/// What went into a built map.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BuildCounts {
    /// Scans traced.
    pub scans: usize,
    /// Scans left out: a pose that is not finite.
    pub without_pose: usize,
    /// The mapping pass's counts, when it ran.
    pub mapping: Option<MappingCounts>,
}

fn finite(p: &Pose2) -> bool {
    p.x.is_finite() && p.y.is_finite() && p.theta.is_finite()
}

/// A built map, what went into it, and each scan's pose (the mapping pass's when it ran).
pub struct Built {
    /// The map.
    pub map: OccupancyMap,
    /// What went into it.
    pub counts: BuildCounts,
    /// Every scan's pose, in the order of the sources (a scan without a pose: none).
    pub poses: Vec<Option<MappedPose>>,
}

/// Every scan of a CARMEN log (`.log`, `.clf`) with its laser pose, or of a recording with its
/// vehicle's pose.
pub fn scans_with_poses(path: &Path) -> Result<Vec<(Pose2, swarm_schemas::LaserScan)>, String> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("");
    if ext == "log" || ext == "clf" {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let scans = swarm_scan_file::parse_carmen(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        Ok(scans.into_iter().map(|s| (s.laser_pose, s.scan)).collect())
    } else {
        let files = crate::replay::recording_files(path)?;
        let recorded = swarm_record::read_scans(&files).map_err(|e| e.to_string())?;
        Ok(recorded.streams.into_iter().flat_map(|(_, scans)| scans).map(|s| (s.header.vehicle_pose, s)).collect())
    }
}

/// Builds a map of `resolution` (m) cells from every scan of `sources`; with `scan_match`, from
/// the poses of the mapping pass (predicted by the recorded ones).
pub fn build(sources: &[PathBuf], resolution: f64, scan_match: Option<MappingConfig>) -> Result<Built, String> {
    let mut builder = MapBuilder::new(resolution);
    let mut counts = BuildCounts::default();
    let mut mapper = scan_match.map(ScanMatchingMapper::new);
    let mut poses = Vec::new();
    for path in sources {
        for (recorded, scan) in scans_with_poses(path)? {
            if !finite(&recorded) {
                counts.without_pose += 1;
                poses.push(None);
                continue;
            }
            let mapped = match &mut mapper {
                Some(m) => m.add(recorded, &scan),
                None => MappedPose { pose: recorded, score: 0.0, matched: false },
            };
            builder.add(mapped.pose, &scan);
            counts.scans += 1;
            poses.push(Some(mapped));
        }
    }
    counts.mapping = mapper.map(|m| m.counts());
    let map = builder.build().map_err(|e| format!("no map: {e}"))?;
    Ok(Built { map, counts, poses })
}

/// Writes poses as CSV: `scan,x,y,theta,score,matched` (scan: the index over every scan of the
/// sources, in order; scans without a pose have no row).
pub fn write_poses(poses: &[Option<MappedPose>], out: &Path) -> Result<(), String> {
    let mut text = String::from("scan,x,y,theta,score,matched\n");
    for (k, p) in poses.iter().enumerate() {
        if let Some(p) = p {
            text += &format!("{k},{:.6},{:.6},{:.6},{:.4},{}\n", p.pose.x, p.pose.y, p.pose.theta, p.score, p.matched as u8);
        }
    }
    std::fs::write(out, text).map_err(|e| format!("{}: {e}", out.display()))
}

/// Reads poses written by [`write_poses`]: `(scan, pose)` rows.
pub fn read_poses(path: &Path) -> Result<Vec<(usize, Pose2)>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let bad = || format!("{}:{}: expected scan,x,y,theta,score,matched: {line:?}", path.display(), n + 1);
        if f.len() != 6 {
            return Err(bad());
        }
        let scan: usize = f[0].parse().map_err(|_| bad())?;
        let v: Vec<f64> = f[1..4].iter().map(|s| s.parse::<f64>()).collect::<Result<_, _>>().map_err(|_| bad())?;
        let pose = Pose2::new(v[0], v[1], v[2]);
        if !finite(&pose) {
            return Err(bad());
        }
        out.push((scan, pose));
    }
    Ok(out)
}

/// Builds and writes the map (`out` the YAML; its PGM beside it), and the poses to `poses_out`.
pub fn build_to(
    sources: &[PathBuf],
    out: &Path,
    resolution: f64,
    scan_match: Option<MappingConfig>,
    poses_out: Option<&Path>,
) -> Result<String, String> {
    let Built { map, counts, poses } = build(sources, resolution, scan_match)?;
    let image = map.save(out).map_err(|e| e.to_string())?;
    if let Some(p) = poses_out {
        write_poses(&poses, p)?;
    }
    Ok(format!(
        "{} scans → {} × {} cells of {resolution} m ({} occupied){}{}: {} + {}",
        counts.scans,
        map.width,
        map.height,
        map.occupied(),
        if counts.without_pose > 0 { format!(", {} scans without a pose left out", counts.without_pose) } else { String::new() },
        counts.mapping.map_or(String::new(), |m| format!(
            "; scan-matched {} of {} (the rest kept their predicted pose)",
            m.matched,
            m.matched + m.unmatched
        )),
        out.display(),
        image.display()
    ))
}

//! `swarm replay`: a recording's raw scans through the pipeline again.
//!
//! - Through the process pipeline ([`replay_config`]): a fresh instance whose scanners are the
//!   recording's scan streams (`source = "mcap"`, each its own process, all started on one time
//!   base), so every stage runs as on the vehicle. The stamps keep their recorded differences, so
//!   the merge gate decides on them as it did; which foreign frame is *held for* an ego frame
//!   still depends on arrival (`hold_ms`), so two process replays can differ where a foreign
//!   frame came in just after the hold ended.
//! - In one process ([`replay_in_process`]): the perception chain on the same scans, each ego
//!   scan fused with the nearest-stamped scan of every other stream that the merge gate admits,
//!   in stamp order. Nothing depends on arrival or on the machine's speed: the same recording
//!   gives the same detections, bit for bit, every time (`--max` runs it as fast as it goes).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use swarm_detect::gate::MergeGate;
use swarm_record::RecordedScans;
use swarm_schemas::{DetectionSet, LaserScan};

use crate::supervisor::config::{ScannerEntry, VehicleConfig};

/// The files of a recording: `path` itself, or, when it does not exist, the rotated files
/// `<stem>_000.mcap`, `<stem>_001.mcap`, … beside it.
pub fn recording_files(path: &Path) -> Result<Vec<PathBuf>, String> {
    if path.exists() {
        return Ok(vec![path.to_path_buf()]);
    }
    let stem = path.file_stem().map_or(String::new(), |s| s.to_string_lossy().into_owned());
    let files: Vec<PathBuf> =
        (0..).map(|i| path.with_file_name(format!("{stem}_{i:03}.mcap"))).take_while(|p| p.exists()).collect();
    if files.is_empty() {
        return Err(format!("{}: no such recording (nor {stem}_000.mcap beside it)", path.display()));
    }
    Ok(files)
}

/// Reads a recording's scans, refusing one without any.
pub fn read(path: &Path) -> Result<(Vec<PathBuf>, RecordedScans), String> {
    let files = recording_files(path)?;
    let scans = swarm_record::read_scans(&files).map_err(|e| e.to_string())?;
    if scans.streams.is_empty() {
        return Err(format!("{}: no scans recorded (record the v*/s*/scan topics)", path.display()));
    }
    Ok((files, scans))
}

/// How the replay stages pace the recording.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// This many times the recorded pace.
    Rate(f64),
    /// As fast as the pipeline takes them: the stages follow its detection sets.
    Max,
}

/// The ego's scans in the recording.
pub fn ego_scans<'a>(cfg: &VehicleConfig, scans: &'a RecordedScans) -> Result<&'a [LaserScan], String> {
    let ego = (cfg.vehicle.id, cfg.vehicle.primary_sensor);
    scans.streams.iter().find(|(k, _)| *k == ego).map(|(_, s)| s.as_slice()).ok_or_else(|| {
        format!(
            "the recording has no scans of the ego's primary sensor (vehicle {}, sensor {}); its streams: {:?} — \
             give a --config whose [vehicle] is one of them",
            ego.0,
            ego.1,
            scans.streams.iter().map(|(k, _)| *k).collect::<Vec<_>>()
        )
    })
}

/// `base` with its scanners replaced by the recording's scan streams, and no plug-ins, link or
/// clock stage (the recording is the only source; its stamps are already fleet time).
pub fn replay_config(
    base: &VehicleConfig,
    files: &[PathBuf],
    scans: &RecordedScans,
    pace: Pace,
) -> Result<VehicleConfig, String> {
    let mut cfg = base.clone();
    ego_scans(&cfg, scans)?;
    if files.len() != 1 {
        return Err("a rotated recording replays through the process pipeline one file at a time; pass one file".into());
    }
    cfg.scanners = scans
        .streams
        .iter()
        .map(|&((vehicle, sensor), _)| {
            let mut rest = toml::Table::new();
            rest.insert("source".into(), "mcap".into());
            rest.insert("path".into(), files[0].display().to_string().into());
            match pace {
                Pace::Rate(rate) => {
                    rest.insert("rate".into(), rate.into());
                }
                Pace::Max => {
                    let mut ego = toml::Table::new();
                    ego.insert("vehicle".into(), (cfg.vehicle.id as i64).into());
                    ego.insert("sensor".into(), (cfg.vehicle.primary_sensor as i64).into());
                    rest.insert("follow".into(), ego.into());
                }
            }
            ScannerEntry { name: format!("replay-v{vehicle}-s{sensor}"), vehicle, sensor, rest }
        })
        .collect();
    cfg.plugins.clear();
    cfg.link = None;
    cfg.clock = None;
    for s in &cfg.scanners {
        s.process_config(0)?;
    }
    Ok(cfg)
}

/// How long the recording's scans span (s).
pub fn span_s(scans: &RecordedScans) -> f64 {
    let last = scans.streams.iter().filter_map(|(_, s)| s.last()).map(|s| s.header.stamp.ns).max().unwrap_or(0);
    (last - scans.first_stamp_ns) as f64 / 1e9
}

/// What an in-process replay did.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ReplayReport {
    /// Ego scans run through the chain.
    pub ego_scans: u64,
    /// Foreign scans fused.
    pub merged: u64,
    /// Foreign scans the gate refused (nearest one too far in time, or unsynchronised).
    pub gate_refused: u64,
    /// Scans the chain refused (invalid geometry).
    pub invalid: u64,
    /// Recorded messages that did not decode.
    pub undecodable: u64,
    /// Vehicles detected, summed over the sets.
    pub detections: u64,
    /// Time the recording spans (s).
    pub recorded_s: f64,
    /// Time the replay took (s).
    pub elapsed_s: f64,
}

impl ReplayReport {
    /// Recorded time per replay time.
    pub fn speed(&self) -> f64 {
        self.recorded_s / self.elapsed_s.max(1e-9)
    }
}

/// Replays `scans` through the chain; `rate`: `Some(r)` paces at r × recorded speed, `None` as
/// fast as it goes. `on_set` gets every detection set, in ego stamp order.
pub fn replay_in_process(
    scans: &RecordedScans,
    cfg: &VehicleConfig,
    rate: Option<f64>,
    mut on_set: impl FnMut(&DetectionSet),
) -> Result<ReplayReport, String> {
    let ego_key = (cfg.vehicle.id, cfg.vehicle.primary_sensor);
    let ego_scans = scans
        .streams
        .iter()
        .find(|(k, _)| *k == ego_key)
        .map(|(_, s)| s)
        .ok_or_else(|| format!("the recording has no scans of the ego (vehicle {}, sensor {})", ego_key.0, ego_key.1))?;
    let foreign: Vec<(u32, &Vec<LaserScan>)> =
        scans.streams.iter().filter(|(k, _)| *k != ego_key).map(|((v, _), s)| (*v, s)).collect();
    let mut gate = MergeGate::new((cfg.runtime.merge_window_ms() * 1e6) as i64, foreign.iter().map(|(v, _)| *v).collect());
    gate.max_pose_sigma_m = cfg.runtime.max_pose_sigma_m;
    let mut chain = cfg.chain()?;
    let mut out = Box::<DetectionSet>::default();
    let mut report = ReplayReport { undecodable: scans.refused, recorded_s: span_s(scans), ..Default::default() };
    let started = Instant::now();
    let first = ego_scans.first().map_or(0, |s| s.header.stamp.ns);
    for ego in ego_scans {
        if let Some(r) = rate {
            let due = started + Duration::from_secs_f64(((ego.header.stamp.ns - first) as f64 / 1e9 / r).max(0.0));
            std::thread::sleep(due.saturating_duration_since(Instant::now()));
        }
        let pose = ego.header.vehicle_pose;
        chain.reset();
        if chain.add_scan(ego, cfg.vehicle.id, &pose).is_err() {
            report.invalid += 1;
            continue;
        }
        report.ego_scans += 1;
        for (_, stream) in &foreign {
            let Some(nearest) = nearest(stream, ego.header.stamp.ns) else { continue };
            if gate.check_scan(&ego.header, &nearest.header).is_err() {
                report.gate_refused += 1;
                continue;
            }
            match chain.add_scan(nearest, cfg.vehicle.id, &pose) {
                Ok(_) => report.merged += 1,
                Err(_) => report.invalid += 1,
            }
        }
        let count = chain.slots().len();
        let pose = chain.frame_pose().unwrap_or(pose);
        chain.detect(&pose, count, &mut out);
        chain.verifier.remember(&pose, &out);
        report.detections += out.detections.len() as u64;
        on_set(&out);
    }
    report.elapsed_s = started.elapsed().as_secs_f64();
    Ok(report)
}

/// The scan of `stream` (sorted by stamp) nearest to `stamp_ns`; the earlier one on a tie.
fn nearest(stream: &[LaserScan], stamp_ns: i64) -> Option<&LaserScan> {
    let i = stream.partition_point(|s| s.header.stamp.ns < stamp_ns);
    let after = stream.get(i);
    let before = i.checked_sub(1).and_then(|j| stream.get(j));
    match (before, after) {
        (Some(b), Some(a)) => Some(if stamp_ns - b.header.stamp.ns <= a.header.stamp.ns - stamp_ns { b } else { a }),
        (b, a) => b.or(a),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_scan_by_stamp_earlier_on_a_tie() {
        let stream: Vec<LaserScan> = [0i64, 40, 80]
            .iter()
            .map(|&t| {
                let mut s = LaserScan::default();
                s.header.stamp.ns = t;
                s
            })
            .collect();
        let at = |t| nearest(&stream, t).unwrap().header.stamp.ns;
        assert_eq!(at(-5), 0);
        assert_eq!(at(19), 0);
        assert_eq!(at(20), 0);
        assert_eq!(at(21), 40);
        assert_eq!(at(500), 80);
        assert!(nearest(&[], 0).is_none());
    }
}

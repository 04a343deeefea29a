//! The detect stage process: pairs points with candidates, keeps the latest frame of every
//! foreign stream, and for every ego frame merges the foreign frames the merge gate admits,
//! re-based onto the ego pose, verifies and publishes detections.
//!
//! It merges the most recent admissible foreign frame available when the ego frame completes
//! and does not wait for later ones: latency before completeness. Peers scanning a few ms before
//! the ego are therefore merged; a foreign frame arriving after the ego frame serves the next
//! ego frame only if it is still within tolerance.

use std::time::Instant;

use serde::Deserialize;
use swarm_runtime::{key_of, topics, Event, Flow, Pairing, Stage};
use swarm_schemas::{CandidateSet, DetectionSet, PointScan, MAX_CONTRIBUTORS};

use crate::gate::{GateCounts, MergeGate};
use crate::{rebase, ScanInput, Verifier, VerifyConfig};

/// A foreign (or secondary ego) scan stream to merge.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stream {
    /// Vehicle.
    pub vehicle: u32,
    /// Sensor.
    pub sensor: u32,
}

/// Configuration of the process.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectProcessConfig {
    /// The ego vehicle.
    pub ego_vehicle: u32,
    /// The ego sensor whose scans trigger detection.
    #[serde(default)]
    pub ego_sensor: u32,
    /// Other streams to merge: the ego's other sensors and the peers' scanners.
    #[serde(default)]
    pub streams: Vec<Stream>,
    /// Merge-gate tolerance (ms), seed §2.1.
    #[serde(default = "default_tolerance_ms")]
    pub merge_tolerance_ms: f64,
    /// Verification parameters.
    #[serde(default)]
    pub verify: VerifyConfig,
}

fn default_tolerance_ms() -> f64 {
    10.0
}

struct Frame {
    points: Box<PointScan>,
    candidates: Box<CandidateSet>,
    valid: bool,
}

impl Frame {
    fn new() -> Self {
        Self { points: Box::default(), candidates: Box::default(), valid: false }
    }
}

/// Runs the process until SIGINT/SIGTERM.
pub fn run(stage_name: &str, config: &str) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let cfg: DetectProcessConfig = toml::from_str(config)?;
    if cfg.streams.len() + 1 > MAX_CONTRIBUTORS {
        return Err(format!("at most {} streams can be merged, {} configured", MAX_CONTRIBUTORS - 1, cfg.streams.len()).into());
    }
    let mut stage = Stage::new(stage_name)?;
    let points_in = stage.runtime().subscriber::<PointScan>(topics::POINTS)?;
    let candidates_in = stage.runtime().subscriber::<CandidateSet>(topics::CANDIDATES)?;
    let out = stage.runtime().publisher::<DetectionSet>(topics::DETECTIONS)?;
    let mut gate = MergeGate { tolerance_ns: (cfg.merge_tolerance_ms * 1e6) as i64, peers: cfg.streams.iter().map(|s| s.vehicle).collect() };
    gate.peers.push(cfg.ego_vehicle);
    let mut verifier = Verifier::new(cfg.verify);
    let mut points = Pairing::new(6, |p: &PointScan| key_of(&p.header));
    let mut latest: Vec<Frame> = cfg.streams.iter().map(|_| Frame::new()).collect();
    let mut merged: Vec<Frame> = cfg.streams.iter().map(|_| Frame::new()).collect();
    let mut counts = GateCounts::default();
    let mut failure = None;
    stage.run(&[points_in.listener(), candidates_in.listener()], None, |event, c| {
        let result = (|| -> Result<(), swarm_runtime::RuntimeError> {
            if event == Event::Input(0) {
                while let Some(p) = points_in.receive()? {
                    if points.insert(p) {
                        c.dropped += 1;
                    }
                }
            }
            while let Some(cands) = candidates_in.receive()? {
                c.messages_in += 1;
                let start = Instant::now();
                let h = cands.header;
                let (found, stale) = points.take(key_of(&h));
                c.dropped += stale as u64;
                let Some(p) = found else {
                    c.dropped += 1;
                    continue;
                };
                if (h.vehicle_id, h.sensor_id) != (cfg.ego_vehicle, cfg.ego_sensor) {
                    match cfg.streams.iter().position(|s| (s.vehicle, s.sensor) == (h.vehicle_id, h.sensor_id)) {
                        Some(i) => {
                            let f = &mut latest[i];
                            *f.points = *p;
                            *f.candidates = *cands;
                            f.valid = true;
                        }
                        None => {
                            counts.count(Err(crate::gate::Rejection::UnknownVehicle));
                            c.rejected += 1;
                        }
                    }
                    continue;
                }
                // An ego frame: merge what the gate admits, re-based onto this ego pose.
                let mut n = 0;
                for (f, m) in latest.iter().zip(merged.iter_mut()) {
                    if !f.valid {
                        continue;
                    }
                    let decision = gate.check(&h.stamp, f.points.header.vehicle_id, &f.points.header.stamp);
                    counts.count(decision);
                    if decision.is_ok() {
                        *m.points = *f.points;
                        *m.candidates = *f.candidates;
                        rebase(&mut m.points, &mut m.candidates, &p.frame_pose);
                        m.valid = true;
                        n += 1;
                    } else {
                        m.valid = false;
                    }
                }
                c.counters[..5].copy_from_slice(&counts.to_counters());
                let mut chosen = merged.iter().filter(|m| m.valid);
                let inputs: [ScanInput<'_>; MAX_CONTRIBUTORS] = std::array::from_fn(|i| {
                    if i == 0 {
                        return ScanInput { points: &p, candidates: &cands };
                    }
                    match chosen.next() {
                        Some(m) => ScanInput { points: &m.points, candidates: &m.candidates },
                        None => ScanInput { points: &p, candidates: &cands }, // unused filler
                    }
                });
                let ego_pose = p.frame_pose;
                out.publish(|d| {
                    verifier.verify(&ego_pose, &inputs[..n + 1], d);
                    true
                })?;
                c.messages_out += 1;
                c.processed(start);
            }
            Ok(())
        })();
        match result {
            Ok(()) => Flow::Continue,
            Err(e) => {
                failure = Some(e);
                Flow::Stop
            }
        }
    })?;
    match failure {
        Some(e) => Err(e.into()),
        None => Ok(()),
    }
}

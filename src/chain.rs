//! The perception chain in one process: transform → segment → classify for every scan, then
//! fusion and verification. `swarm eval`, the benchmarks and the in-process latency baseline all
//! use it; the stage processes call the same libraries.

use swarm_classify::{Classifier, ClassifyConfig, ClassifyStats};
use swarm_detect::{ScanInput, Verifier, VerifyConfig, VerifyStats};
use swarm_schemas::{
    CandidateSet, CollisionWarning, DetectionSet, Header, LaserScan, LineScan, PointScan, Pose2, TrackSet, MAX_CONTRIBUTORS,
};
use swarm_segment::{LineExtractor, SegmentConfig, SegmentStats};
use swarm_transform::{AlignConfig, ScanTransformer, TransformError};

/// Parameters of every stage.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ChainConfig {
    /// Segmentation and lines.
    pub segment: SegmentConfig,
    /// Candidates.
    pub classify: ClassifyConfig,
    /// Grid and verification.
    pub verify: VerifyConfig,
    /// Scan-to-map alignment of every scan's vehicle pose (with a map: [`Chain::set_map`]).
    pub align: AlignConfig,
    /// The tracker the detect stage runs on each detection set (`swarm eval` runs it too).
    pub track: swarm_track::TrackConfig,
    /// The collision warning the detect stage judges the tracks with (outlines: the
    /// classifier's unloaded one where not given, as the supervisor fills them in).
    pub warning: swarm_track::warning::WarningConfig,
}

/// Per-scan outputs of the first three stages, kept for fusion.
#[derive(Default)]
pub struct ScanSlot {
    /// Transform output.
    pub points: PointScan,
    /// Segment output.
    pub lines: LineScan,
    /// Classify output.
    pub candidates: CandidateSet,
    /// Segment counters.
    pub segment_stats: SegmentStats,
    /// Classify counters.
    pub classify_stats: ClassifyStats,
}

/// Stage libraries and buffers for one ego scan plus up to `MAX_CONTRIBUTORS − 1` foreign scans.
/// Everything is allocated in [`Chain::new`]; processing allocates nothing.
pub struct Chain {
    /// Transform stage.
    pub transformer: ScanTransformer,
    /// Segment stage.
    pub extractor: LineExtractor,
    /// Classify stage.
    pub classifier: Classifier,
    /// Detect stage.
    pub verifier: Verifier,
    slots: Vec<Box<ScanSlot>>,
    used: usize,
    align: AlignConfig,
}

impl Chain {
    /// A chain with the given parameters.
    pub fn new(config: &ChainConfig) -> Self {
        Self {
            transformer: ScanTransformer::new(),
            extractor: LineExtractor::new(config.segment),
            classifier: Classifier::new(config.classify),
            verifier: Verifier::new(config.verify),
            slots: (0..MAX_CONTRIBUTORS).map(|_| Box::default()).collect(),
            used: 0,
            align: config.align,
        }
    }

    /// The static map (segments `[x0, y0, x1, y1]`, map frame): the verifier's prior, and what
    /// every scan's vehicle pose is aligned to (unless `align.enabled = false`).
    pub fn set_map(&mut self, segments: &[[f64; 4]]) {
        self.verifier.set_static_map(&crate::map_segments(segments));
        self.transformer.set_map(segments, self.align);
    }

    /// The map pose of the frame the scans are in: the ego's pose, as its scan aligned it to
    /// the map (the first slot's target frame); `None` before a scan was added.
    pub fn frame_pose(&self) -> Option<Pose2> {
        self.slots().first().map(|s| s.points.frame_pose)
    }

    /// Forgets the scans of the previous ego scan.
    pub fn reset(&mut self) {
        self.used = 0;
    }

    /// Scans added since [`Chain::reset`].
    pub fn slots(&self) -> &[Box<ScanSlot>] {
        &self.slots[..self.used]
    }

    /// Runs the transform stage on `scan` into the next slot, returns its index.
    pub fn transform(&mut self, scan: &LaserScan, ego_vehicle: u32, ego_pose: &Pose2) -> Result<usize, ChainError> {
        if self.used == self.slots.len() {
            return Err(ChainError::TooManyScans);
        }
        // Aligned to a map, the ego's first scan sets the frame at its own aligned pose, and
        // the later scans of the frame go into that one (the caller's pose is the reported one).
        let frame = match (self.transformer.aligns(), self.frame_pose()) {
            (false, _) => *ego_pose,
            (true, Some(frame)) => frame,
            (true, None) if scan.header.vehicle_id == ego_vehicle => self.transformer.vehicle_pose(scan),
            (true, None) => *ego_pose,
        };
        let slot = &mut self.slots[self.used];
        self.transformer.transform(scan, ego_vehicle, &frame, &mut slot.points)?;
        self.used += 1;
        Ok(self.used - 1)
    }

    /// Runs the segment stage on slot `i`.
    pub fn segment(&mut self, i: usize) {
        let slot = &mut *self.slots[i];
        slot.segment_stats = self.extractor.extract(&slot.points, &mut slot.lines);
    }

    /// Runs the classify stage on slot `i`.
    pub fn classify(&mut self, i: usize) {
        let slot = &mut *self.slots[i];
        slot.classify_stats = self.classifier.classify(&slot.points, &slot.lines, &mut slot.candidates);
    }

    /// Transform, segment and classify one scan.
    pub fn add_scan(&mut self, scan: &LaserScan, ego_vehicle: u32, ego_pose: &Pose2) -> Result<usize, ChainError> {
        let i = self.transform(scan, ego_vehicle, ego_pose)?;
        self.segment(i);
        self.classify(i);
        Ok(i)
    }

    /// Puts a scan that went through transform, segment and classify elsewhere (a detect
    /// process's inputs) into the next slot, re-based into the frame at `onto` when given (a
    /// foreign scan into the ego's frame); returns its index.
    pub fn put(&mut self, points: &PointScan, candidates: &CandidateSet, onto: Option<&Pose2>) -> Result<usize, ChainError> {
        if self.used == self.slots.len() {
            return Err(ChainError::TooManyScans);
        }
        let slot = &mut *self.slots[self.used];
        slot.points = *points;
        slot.candidates = *candidates;
        if let Some(to) = onto {
            swarm_detect::rebase(&mut slot.points, &mut slot.candidates, to);
        }
        self.used += 1;
        Ok(self.used - 1)
    }

    /// Fuses the first `count` slots (slot 0 is the ego scan) and verifies their candidates.
    pub fn detect(&mut self, ego_pose: &Pose2, count: usize, out: &mut DetectionSet) -> VerifyStats {
        let count = count.min(self.used);
        if count == 0 {
            return self.verifier.verify(ego_pose, &[], out);
        }
        // A fixed array instead of a Vec: no allocation per scan.
        let slots = &self.slots;
        let inputs: [ScanInput<'_>; MAX_CONTRIBUTORS] = std::array::from_fn(|i| {
            let slot = &slots[i.min(count - 1)];
            ScanInput { points: &slot.points, candidates: &slot.candidates }
        });
        self.verifier.verify(ego_pose, &inputs[..count], out)
    }
}

/// What the detect stage does with a frame once its scans are in the chain: verify, remember
/// (the next frame's prior), track, label the detections with their tracks, filter the ego's
/// motion and judge the collision warning. Outputs are kept here, allocated once.
pub struct FrameEnd {
    /// The tracker.
    pub tracker: swarm_track::Tracker,
    ego_filter: swarm_track::ego::EgoFilter,
    warning_config: swarm_track::warning::WarningConfig,
    /// The frame's detections.
    pub detections: Box<DetectionSet>,
    /// The tracks after it.
    pub tracks: Box<TrackSet>,
    /// Its collision warning.
    pub warning: Box<CollisionWarning>,
    grid_half: f64,
}

impl FrameEnd {
    /// Set up from the chain's parameters.
    pub fn new(config: &ChainConfig) -> Self {
        Self {
            tracker: swarm_track::Tracker::new(config.track),
            ego_filter: swarm_track::ego::EgoFilter::new(config.track),
            warning_config: config.warning,
            detections: Box::default(),
            tracks: Box::default(),
            warning: Box::default(),
            grid_half: 0.5 * config.verify.grid.size,
        }
    }

    /// The frame of the chain's scans at map pose `pose`, whose ego scan had header `ego`.
    pub fn run(&mut self, chain: &mut Chain, pose: &Pose2, ego: &Header) -> VerifyStats {
        let count = chain.slots().len();
        let stats = chain.detect(pose, count, &mut self.detections);
        chain.verifier.remember(pose, &self.detections);
        let radius = self.warning_config.other.map_or(0.35, |o| 0.5 * o.length);
        let (slots, grid_half) = (chain.slots(), self.grid_half);
        let seen = |at: &Pose2| swarm_track::visibility_in(slots.iter().map(|s| &s.points), at, radius, grid_half);
        self.tracker.update(&self.detections, seen, &mut self.tracks);
        self.tracker.label(&mut self.detections);
        let motion = self.ego_filter.update(*pose, ego);
        self.warning.header = *ego;
        swarm_track::warning::warn(&self.warning_config, &motion, self.tracks.tracks.as_slice(), &mut self.warning);
        stats
    }
}

/// A scan the chain could not take.
#[derive(Debug, thiserror::Error)]
pub enum ChainError {
    /// The scan itself is unusable.
    #[error(transparent)]
    Transform(#[from] TransformError),
    /// More scans than [`MAX_CONTRIBUTORS`] for one ego scan.
    #[error("more than {MAX_CONTRIBUTORS} scans for one ego scan")]
    TooManyScans,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A detect process's chain, given the other stages' outputs with `put`, detects what the
    /// chain that ran them detects.
    #[test]
    fn scans_put_from_other_stages_detect_as_the_whole_chain() {
        let scenario = swarm_sim::Scenario::livinglab();
        let (ego, peers) = (scenario.ego, scenario.peers.clone());
        let map = scenario.static_segments();
        let mut sim = swarm_sim::Simulator::new(scenario);
        let config = ChainConfig::default();
        let (mut whole, mut detect) = (Chain::new(&config), Chain::new(&config));
        whole.set_map(&map);
        detect.set_map(&map);
        let (mut whole_end, mut detect_end) = (FrameEnd::new(&config), FrameEnd::new(&config));
        let mut truth = swarm_sim::ScanTruth::default();
        let mut scans: Vec<Box<LaserScan>> = (0..1 + peers.len()).map(|_| Box::default()).collect();
        let mut detected = 0;
        for k in 0..30 {
            sim.scan(ego, k, &mut scans[0], &mut truth);
            let t = truth.time_s;
            for (i, &p) in peers.iter().enumerate() {
                sim.scan(p, sim.nearest_scan(p, t), &mut scans[i + 1], &mut truth);
            }
            whole.reset();
            for s in &scans {
                whole.add_scan(s, ego, &scans[0].header.vehicle_pose).unwrap();
            }
            let frame = whole.frame_pose().unwrap();
            detect.reset();
            for (i, slot) in whole.slots().iter().enumerate() {
                detect.put(&slot.points, &slot.candidates, (i > 0).then_some(&frame)).unwrap();
            }
            whole_end.run(&mut whole, &frame, &scans[0].header);
            detect_end.run(&mut detect, &frame, &scans[0].header);
            let (a, b) = (whole_end.detections.detections.as_slice(), detect_end.detections.detections.as_slice());
            assert_eq!(a.len(), b.len(), "frame {k}");
            for (x, y) in a.iter().zip(b) {
                assert!((x.pose.x - y.pose.x).abs() < 1e-9 && (x.pose.y - y.pose.y).abs() < 1e-9, "frame {k}");
            }
            assert_eq!(whole_end.tracks.tracks.len(), detect_end.tracks.tracks.len(), "frame {k}");
            detected += a.len();
        }
        assert!(detected > 0, "the frames held vehicles");
    }
}

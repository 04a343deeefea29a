//! The perception chain in one process: transform → segment → classify for every scan, then
//! fusion and verification. `swarm eval`, the benchmarks and the in-process latency baseline all
//! use it; the stage processes call the same libraries.

use swarm_classify::{Classifier, ClassifyConfig, ClassifyStats};
use swarm_detect::{ScanInput, Verifier, VerifyConfig, VerifyStats};
use swarm_schemas::{CandidateSet, DetectionSet, LaserScan, LineScan, PointScan, Pose2, MAX_CONTRIBUTORS};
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

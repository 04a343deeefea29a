//! The perception chain in one process: transform → segment → classify for every scan, then
//! fusion and verification. `swarm eval`, the benchmarks and the in-process latency baseline all
//! use it; the stage processes call the same libraries.

use swarm_classify::{Classifier, ClassifyConfig, ClassifyStats};
use swarm_detect::{ScanInput, Verifier, VerifyConfig, VerifyStats};
use swarm_schemas::{CandidateSet, DetectionSet, LaserScan, LineScan, PointScan, Pose2, MAX_CONTRIBUTORS};
use swarm_segment::{LineExtractor, SegmentConfig, SegmentStats};
use swarm_transform::{ScanTransformer, TransformError};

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
        }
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
        let slot = &mut self.slots[self.used];
        self.transformer.transform(scan, ego_vehicle, ego_pose, &mut slot.points)?;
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

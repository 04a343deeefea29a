//! The segment stage process: ego-frame points in, lines out.

use std::time::Instant;

use swarm_runtime::{topics, Flow, Passage, Stage};
use swarm_schemas::{LineScan, PointScan, TraceStage};

use swarm_segment::{LineExtractor, SegmentConfig};

/// Runs the process until SIGINT/SIGTERM; `config` is a [`SegmentConfig`] in TOML.
pub fn run(stage_name: &str, config: &str) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let cfg: SegmentConfig = toml::from_str(config)?;
    let mut stage = Stage::new(stage_name)?;
    let input = stage.runtime().subscriber::<PointScan>(topics::POINTS)?;
    let out = stage.runtime().publisher::<LineScan>(topics::LINES)?;
    let mut extractor = LineExtractor::new(cfg);
    let tracer = stage.tracer(TraceStage::Segment)?;
    stage.run(&[input.doorbell()], None, |_, c| {
        while let Some(points) = input.receive()? {
            c.messages_in += 1;
            let start = Instant::now();
            let mut passage = Passage::taken(c);
            if !points.points.is_consistent() {
                c.rejected += 1;
                continue;
            }
            out.publish_passing(&mut passage, |lines| {
                let stats = extractor.extract(&points, lines);
                c.counters[0] += stats.overflow as u64;
                true
            })?;
            tracer.passed(&points.header, &passage)?;
            c.published(start);
        }
        Ok(Flow::Continue)
    })?;
    Ok(())
}

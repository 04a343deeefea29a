//! The segment stage process: ego-frame points in, lines out.

use std::time::Instant;

use swarm_runtime::{topics, Flow, Stage};
use swarm_schemas::{LineScan, PointScan};

use swarm_segment::{LineExtractor, SegmentConfig};

/// Runs the process until SIGINT/SIGTERM; `config` is a [`SegmentConfig`] in TOML.
pub fn run(stage_name: &str, config: &str) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let cfg: SegmentConfig = toml::from_str(config)?;
    let mut stage = Stage::new(stage_name)?;
    let input = stage.runtime().subscriber::<PointScan>(topics::POINTS)?;
    let out = stage.runtime().publisher::<LineScan>(topics::LINES)?;
    let mut extractor = LineExtractor::new(cfg);
    stage.run(&[input.doorbell()], None, |_, c| {
        while let Some(points) = input.receive()? {
            c.messages_in += 1;
            let start = Instant::now();
            if !points.points.is_consistent() {
                c.rejected += 1;
                continue;
            }
            out.publish(|lines| {
                let stats = extractor.extract(&points, lines);
                c.counters[0] += stats.overflow as u64;
                true
            })?;
            c.published(start);
        }
        Ok(Flow::Continue)
    })?;
    Ok(())
}

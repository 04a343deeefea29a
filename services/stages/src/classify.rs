//! The classify stage process: lines (paired with their points) in, vehicle candidates out.

use std::time::Instant;

use swarm_runtime::{key_of, topics, Flow, Pairing, Passage, Stage};
use swarm_schemas::{CandidateSet, LineScan, PointScan, TraceStage};

use swarm_classify::{Classifier, ClassifyConfig};

/// Runs the process until SIGINT/SIGTERM; `config` is a [`ClassifyConfig`] in TOML.
pub fn run(stage_name: &str, config: &str) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let cfg: ClassifyConfig = toml::from_str(config)?;
    let mut stage = Stage::new(stage_name)?;
    let points_in = stage.runtime().subscriber::<PointScan>(topics::POINTS)?;
    let lines_in = stage.runtime().subscriber::<LineScan>(topics::LINES)?;
    let out = stage.runtime().publisher::<CandidateSet>(topics::CANDIDATES)?;
    let mut classifier = Classifier::new(cfg);
    let tracer = stage.tracer(TraceStage::Classify)?;
    // A scan's points are published before its lines, so they are queued when the lines come;
    // they are received (borrowed, not copied) as each line scan asks for them. Lines alone wake
    // the stage: points give it nothing to do until their lines are in.
    let mut points = Pairing::new(6, |p: &PointScan| key_of(&p.header));
    stage.run(&[lines_in.doorbell()], None, |_, c| {
        while let Some(lines) = lines_in.receive()? {
            c.messages_in += 1;
            let start = Instant::now();
            let mut passage = Passage::taken(c);
            let (found, stale) = points.take_from(&points_in, key_of(&lines.header))?;
            c.dropped += stale as u64;
            let Some(p) = found else {
                c.dropped += 1; // its points were never seen or aged out
                continue;
            };
            let sent = out.publish_passing(&mut passage, |set| {
                let stats = classifier.classify(&p, &lines, set);
                c.counters[0] += stats.overflow as u64;
                c.rejected += stats.invalid_input as u64;
                !stats.invalid_input
            })?;
            if sent {
                tracer.passed(&lines.header, &passage)?;
            }
            c.published(start);
        }
        Ok(Flow::Continue)
    })?;
    Ok(())
}

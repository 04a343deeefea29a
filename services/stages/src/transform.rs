//! The transform stage process: own and foreign scans in, ego-frame points out.

use std::time::Instant;

use serde::Deserialize;
use swarm_runtime::{topics, Event, Flow, Passage, Stage, Subscriber};
use swarm_schemas::{LaserScan, PointScan, Pose2, TraceStage};

use swarm_transform::ScanTransformer;

/// A scan stream to read.
#[derive(Debug, Clone, Copy, serde::Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScanSource {
    /// Vehicle.
    pub vehicle: u32,
    /// Sensor on it.
    pub sensor: u32,
}

/// Configuration of the process.
#[derive(Debug, Clone, serde::Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransformProcessConfig {
    /// The ego vehicle; its scans set the target frame.
    pub ego_vehicle: u32,
    /// Every scan stream to transform: the ego's sensors and the peers'.
    pub inputs: Vec<ScanSource>,
    /// Map segments `[x0, y0, x1, y1]` every scan's vehicle pose is aligned to; none: the
    /// poses as reported.
    #[serde(default)]
    pub map: Vec<[f64; 4]>,
    /// An occupancy map (ROS `map_server` YAML, absolute path) whose occupied cells join the
    /// segments as short walls ([`swarm_map::OccupancyMap::wall_segments`]).
    #[serde(default)]
    pub map_file: Option<std::path::PathBuf>,
    /// The alignment's parameters.
    #[serde(default)]
    pub align: swarm_transform::AlignConfig,
}

/// Runs the process until SIGINT/SIGTERM.
pub fn run(stage_name: &str, config: &str) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let cfg: TransformProcessConfig = toml::from_str(config)?;
    let mut stage = Stage::new(stage_name)?;
    let subs = cfg
        .inputs
        .iter()
        .map(|i| stage.runtime().subscriber::<LaserScan>(&topics::scan(i.vehicle, i.sensor)))
        .collect::<Result<Vec<Subscriber<LaserScan>>, _>>()?;
    let out = stage.runtime().publisher::<PointScan>(topics::POINTS)?;
    let bells: Vec<_> = subs.iter().map(|s| s.doorbell()).collect();
    cfg.align.validate()?;
    let mut map = cfg.map.clone();
    map.extend(crate::map_file_segments(cfg.map_file.as_deref())?);
    let mut transformer = ScanTransformer::new();
    transformer.set_map(&map, cfg.align);
    let mut ego_pose: Option<Pose2> = None;
    let tracer = stage.tracer(TraceStage::Transform)?;
    stage.run(&bells, None, |event, c| {
        let Event::Input(i) = event else { return Ok(Flow::Continue) };
        let source = cfg.inputs[i];
        while let Some(scan) = subs[i].receive()? {
            c.messages_in += 1;
            let start = Instant::now();
            let mut passage = Passage::taken(c);
            // A stream may only carry its own vehicle's and sensor's scans.
            if (scan.header.vehicle_id, scan.header.sensor_id) != (source.vehicle, source.sensor) {
                c.rejected += 1;
                continue;
            }
            if scan.header.vehicle_id == cfg.ego_vehicle {
                // Aligned to the map when there is one: the ego's scans land in their own frame.
                ego_pose = Some(transformer.vehicle_pose(&scan));
            }
            let Some(pose) = ego_pose else {
                c.dropped += 1; // no ego pose yet to transform into
                continue;
            };
            let mut result = Ok(());
            let sent = out.publish_passing(&mut passage, |p| {
                result = transformer.transform(&scan, cfg.ego_vehicle, &pose, p);
                result.is_ok()
            })?;
            match result {
                Ok(()) => {
                    c.messages_out += sent as u64;
                    tracer.passed(&scan.header, &passage)?;
                }
                Err(e) => {
                    c.rejected += 1;
                    tracing::debug!("rejected scan from vehicle {}: {e}", source.vehicle);
                }
            }
            c.processed(start);
        }
        Ok(Flow::Continue)
    })?;
    Ok(())
}

//! The stage processes. Each stage is an algorithm crate (pure: no IPC, unit-tested; `swarm
//! eval`, the benches and the fuzz targets use it directly) and a module here: the process
//! around it (its typed configuration, the iceoryx2 topics it subscribes and publishes, what
//! it wakes on, its counters). `swarm stage KIND NAME` runs one of them.
//!
//! | module | algorithm crate | in → out |
//! |---|---|---|
//! | [`clock`] | `swarm_clock` | NTP packets → `ClockState` |
//! | [`scanner`] | `swarm_sim`, `swarm_s300`, `swarm_scan_file`, `swarm_record` | a source → `LaserScan` |
//! | [`localise`] | `swarm_localise` | own `LaserScan` + `Odometry` → `VehiclePose` |
//! | [`transform`] | `swarm_transform` | `LaserScan` → `PointScan` (ego frame) |
//! | [`segment`] | `swarm_segment` | `PointScan` → `LineScan` |
//! | [`classify`] | `swarm_classify` | `LineScan` + `PointScan` → `CandidateSet` |
//! | [`detect`] | `swarm_detect` | `CandidateSet` + `PointScan` of every stream → `DetectionSet` |
//! | [`link`] | `swarm_link` | own `LaserScan`s ↔ Zenoh ↔ peers' `LaserScan`s |
//! | [`ros2`] | `swarm_ros2` | the pipeline's topics ↔ DDS ↔ ROS 2 nodes |
#![deny(missing_docs)]

pub mod classify;
pub mod clock;
pub mod detect;
pub mod link;
pub mod localise;
pub mod ros2;
pub mod scanner;
pub mod segment;
pub mod transform;

/// The wall segments of the occupancy map `file` (none without one): a scan-to-map matcher's
/// view of a `map_server` map. A file that cannot be read is the stage's start-up error.
pub(crate) fn map_file_segments(file: Option<&std::path::Path>) -> Result<Vec<[f64; 4]>, String> {
    let Some(file) = file else { return Ok(Vec::new()) };
    let map = swarm_map::OccupancyMap::load(file).map_err(|e| format!("[map] file: {e}"))?;
    Ok(map.wall_segments())
}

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
#![deny(missing_docs)]

pub mod classify;
pub mod clock;
pub mod detect;
pub mod link;
pub mod localise;
pub mod scanner;
pub mod segment;
pub mod transform;

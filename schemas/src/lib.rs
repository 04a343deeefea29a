//! Message vocabulary of the swarm runtime.
//!
//! Every type that crosses a process boundary lives here and nowhere else. All of them are
//! `#[repr(C)]`, hold their data inline with a fixed capacity (no heap, no pointers) so that they
//! can be loaned and written in place in iceoryx2 shared memory, and derive serde so that the same
//! values go through postcard onto the network or into files.
//!
//! Conventions: SI units (m, rad, s), ROS REP 103 axes (x forward, y left, angles counter-clockwise),
//! `sensor_msgs/LaserScan` field names, fleet time as integer nanoseconds with an error bound.
//! Enumerations that cross a boundary are stored as `u8` with a checked accessor, because a value
//! written by a foreign or faulty process must be rejectable rather than undefined behaviour.
#![deny(missing_docs)]

pub mod describe;
mod fixed_vec;
mod messages;
pub mod metrics;
pub mod ros2;
pub mod topics;
pub mod validate;

pub use bytemuck::{AnyBitPattern, Zeroable};
pub use fixed_vec::{CapacityError, FixedVec};
pub use messages::*;

/// Beams a [`LaserScan`] can hold: a 541-beam S300 (270° at 0.5°) and 0.25° scanners (1081) fit.
pub const MAX_BEAMS: usize = 1081;
/// Line segments one scan may produce.
pub const MAX_LINES: usize = 192;
/// Vehicle candidates one scan may produce.
pub const MAX_CANDIDATES: usize = 128;
/// Structures (sides too long for a vehicle) one candidate set reports.
pub const MAX_STRUCTURES: usize = 32;
/// Verified vehicles in one detection message.
pub const MAX_DETECTIONS: usize = 32;
/// Tracks in one track message (as many as detections).
pub const MAX_TRACKS: usize = MAX_DETECTIONS;
/// Vehicles whose scans can contribute to one detection.
pub const MAX_CONTRIBUTORS: usize = 8;
/// Peer vehicles one link stage reports on, and foreign streams one detect stage keeps.
pub const MAX_PEERS: usize = 32;
/// ROS topics one [`Ros2Status`] reports on.
pub const MAX_ROS2_TOPICS: usize = 40;

//! Scanner stage: one process per sensor, publishing its scans on
//! [`topics::scan`](swarm_runtime::topics::scan)`(vehicle, sensor)`.
//!
//! Sources: `sim` (the LivingLab simulator, stamped in real time so that fleet time ≈ Unix
//! time), `file` (recorded scans replayed at a fixed rate) and `s300` (a SICK S300 on a serial
//! device).
#![deny(missing_docs)]

pub mod process;
mod serial;

//! The top floor of the swarm runtime: the in-process perception chain, the merge gate for
//! foreign scans, the evaluation and calibration commands behind the `swarm` binary.
#![deny(missing_docs)]

pub mod bench;
pub mod calibrate;
pub mod chain;
pub mod eval;
pub mod supervisor;

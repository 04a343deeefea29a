//! Shared helpers of the integration tests.
#![allow(dead_code)]

use std::path::PathBuf;

/// Folder of the recorded real scans shipped with the repository (copied from shared/fixtures,
/// licences kept beside them).
pub fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/real-scans")
}

/// The six LMS111 scans.
pub fn lms111_scans() -> Vec<(String, swarm_schemas::LaserScan)> {
    let dir = fixtures().join("lms111-kam3k");
    (1..=6)
        .map(|i| {
            let name = format!("laser_scan_{i}.json");
            let text = std::fs::read_to_string(dir.join(&name)).expect("fixture readable");
            (name, swarm_scan_file::parse_json(&text, 20.0).expect("fixture parses"))
        })
        .collect()
}

/// All scans of the CARMEN log.
pub fn carmen_scans() -> Vec<swarm_scan_file::CarmenScan> {
    let text = std::fs::read_to_string(fixtures().join("carmen-laserazos/laserazosSM3.log")).expect("fixture readable");
    swarm_scan_file::parse_carmen(&text).expect("fixture parses")
}

//! Plug-in sensors: an executable named in the configuration is supervised like a built-in
//! stage, and the merge gate and detector use its scans without runtime code changes; a plug-in
//! that publishes garbage or dies does not stop the pipeline.

mod common;

use std::path::PathBuf;
use std::time::Duration;

use common::{unique_prefix, Instance};
use swarm_runtime::{topics, Runtime};
use swarm_schemas::DetectionSet;

fn plugin_binary() -> PathBuf {
    let p = PathBuf::from(env!("CARGO_BIN_EXE_swarm")).with_file_name("swarm-rear-scanner");
    assert!(
        p.exists(),
        "{} missing: build it first: `cargo build --workspace --release` (the README test command does)",
        p.display()
    );
    p
}

fn config_with_plugin(prefix: &str, fault: Option<&str>) -> PathBuf {
    let dir = std::env::temp_dir().join(prefix);
    std::fs::create_dir_all(&dir).unwrap();
    let fault = fault.map_or(String::new(), |f| format!(", fault = \"{f}\""));
    let text = format!(
        "{}\n[[plugins]]\nname = \"rear-scanner\"\ncommand = \"{}\"\nvehicle = 0\nsensor = 1\nconfig = {{ mount = {{ x = -0.30, y = 0.0, theta = 3.141592653589793 }}{fault} }}\n",
        swarm::supervisor::config::DEFAULT_VEHICLE_TOML,
        plugin_binary().display()
    );
    let path = dir.join("vehicle.toml");
    std::fs::write(&path, text).unwrap();
    path
}

fn detections_for(prefix: &str, time: Duration) -> usize {
    let rt = Runtime::new(prefix, "test-observer").unwrap();
    let sub = rt.subscriber::<DetectionSet>(topics::DETECTIONS).unwrap();
    let end = std::time::Instant::now() + time;
    let mut n = 0;
    while std::time::Instant::now() < end {
        n += sub.receive_timeout(Duration::from_millis(100)).unwrap().is_some() as usize;
    }
    n
}

#[test]
fn a_rear_scanner_plugin_is_supervised_and_merged() {
    let prefix = unique_prefix("plug");
    let config = config_with_plugin(&prefix, None);
    let instance = Instance::start(&prefix, Some(&config), 12.0);
    instance.wait_running(Duration::from_secs(8));
    assert!(detections_for(&prefix, Duration::from_secs(3)) > 20);
    let status = instance.status().unwrap();
    let plugin = status.stages.iter().find(|s| s.name == "rear-scanner").unwrap();
    assert_eq!(plugin.state, "running");
    assert!(plugin.out_per_s > 10.0, "{plugin:?}");
    assert!(plugin.max_rss_mib > 1.0 && plugin.max_rss_mib <= 20.0, "{plugin:?}");
    // Per ego frame the gate now merges three scans: two peers and the rear scanner.
    let detect = status.stages.iter().find(|s| s.name == "detect").unwrap();
    let frames = detect.counters[0] + detect.counters[1] + detect.counters[2];
    assert!(status.gate.merged as f64 > 2.5 * (frames as f64 / 3.0), "{:?} {:?}", status.gate, detect);
    std::fs::remove_dir_all(std::env::temp_dir().join(&prefix)).ok();
}

#[test]
fn a_plugin_publishing_garbage_is_rejected_and_counted() {
    let prefix = unique_prefix("junk");
    let config = config_with_plugin(&prefix, Some("garbage"));
    let instance = Instance::start(&prefix, Some(&config), 12.0);
    instance.wait_running(Duration::from_secs(8));
    assert!(detections_for(&prefix, Duration::from_secs(3)) > 20, "pipeline keeps running");
    let status = instance.status().unwrap();
    let transform = status.stages.iter().find(|s| s.name == "transform").unwrap();
    assert!(transform.rejected > 20, "garbage rejected and counted: {transform:?}");
    assert!(
        status.stages.iter().filter(|s| s.name != "rear-scanner").all(|s| s.restarts == 0),
        "no stage crashed: {:?}",
        status.stages
    );
    std::fs::remove_dir_all(std::env::temp_dir().join(&prefix)).ok();
}

#[test]
fn a_plugin_that_dies_is_restarted_and_the_pipeline_goes_on() {
    let prefix = unique_prefix("die");
    let config = config_with_plugin(&prefix, Some("die"));
    let instance = Instance::start(&prefix, Some(&config), 14.0);
    instance.wait_running(Duration::from_secs(8));
    assert!(detections_for(&prefix, Duration::from_secs(4)) > 20);
    let status = instance.status().unwrap();
    let plugin = status.stages.iter().find(|s| s.name == "rear-scanner").unwrap();
    assert!(plugin.restarts >= 1, "{plugin:?}");
    std::fs::remove_dir_all(std::env::temp_dir().join(&prefix)).ok();
}

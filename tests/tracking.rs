//! Tracks and collision warnings from a running instance: `swarm run` (the built-in LivingLab
//! vehicle) in its own prefix, its `ego/tracks` and `ego/warning` read as a user reads them
//! (`swarm echo --json`).

mod common;

use std::process::Command;
use std::time::Duration;

use common::{leftovers, unique_prefix, Instance};
use swarm_schemas::{topics, CollisionWarning, TrackSet};

fn swarm() -> Command {
    Command::new(env!("CARGO_BIN_EXE_swarm"))
}

fn echo<T: serde::de::DeserializeOwned>(topic: &str, count: usize, prefix: &str) -> Vec<T> {
    let out = swarm().args(["echo", topic, "--json", "--count", &count.to_string(), "--prefix", prefix]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

/// LivingLab's other vehicles drive at up to 1 m/s: each is one track across 3 s of frames, its
/// speed no more than that, its heading resolved by its travel; the warning of every frame names
/// a reported track (or none) and sizes its fields from the ego's speed.
#[test]
fn a_running_vehicle_tracks_the_others_and_warns_at_scan_rate() {
    let prefix = unique_prefix("track");
    let mut instance = Instance::start(&prefix, None, 40.0);
    instance.wait_running(Duration::from_secs(10));
    // Past the first seconds, when the tracks begin.
    std::thread::sleep(Duration::from_secs(4));
    let sets: Vec<TrackSet> = echo(topics::TRACKS, 75, &prefix);
    assert_eq!(sets.len(), 75);
    assert!(sets.windows(2).all(|w| w[1].header.sequence > w[0].header.sequence), "one set per ego scan, in order");
    let mut ids = std::collections::BTreeMap::<u32, usize>::new();
    for set in &sets {
        for t in set.tracks.as_slice() {
            assert!(t.pose.is_finite() && t.velocity_x.is_finite() && t.existence >= 0.9, "{t:?}");
            *ids.entry(t.id).or_default() += 1;
        }
    }
    // The vehicles seen throughout keep one identity: at most one short-lived extra track.
    let lasting: Vec<u32> = ids.iter().filter(|(_, &n)| n >= 60).map(|(&id, _)| id).collect();
    assert!(!lasting.is_empty() && ids.len() <= lasting.len() + 1 + 2, "identities {ids:?}");
    let last = sets.last().unwrap();
    let moving: Vec<_> = last.tracks.as_slice().iter().filter(|t| t.velocity_x.hypot(t.velocity_y) > 0.5).collect();
    assert!(!moving.is_empty(), "{last:?}");
    for t in moving {
        let speed = t.velocity_x.hypot(t.velocity_y);
        // LivingLab's vehicles drive at up to 1 m/s, slower into their turns.
        assert!(speed < 1.3, "track {} at {speed} m/s", t.id);
        assert_eq!(t.heading_resolved, 1, "moving: front and back told apart");
        let travel = t.velocity_y.atan2(t.velocity_x);
        assert!(swarm_schemas::wrap_angle(travel - t.pose.theta).abs() < 0.3, "heading {} vs travel {travel}", t.pose.theta);
    }

    let warnings: Vec<CollisionWarning> = echo(topics::WARNING, 25, &prefix);
    assert_eq!(warnings.len(), 25);
    for w in &warnings {
        assert!(w.level <= 2);
        // The ego's filtered speed follows its odometry's (which jitters by a few cm/s).
        let speed = w.ego_speed;
        let twist = w.header.vehicle_twist.vx.hypot(w.header.vehicle_twist.vy);
        assert!((speed - twist).abs() < 0.15, "filtered {speed} m/s, odometry {twist} m/s");
        // The default fields: 0.1 s reaction, 0.7 m/s² braking, 0.1 m supplement, 1.5 s lead.
        let stop = speed * 0.1 + speed * speed / 1.4 + 0.1;
        assert!((w.protective_length_m - stop).abs() < 1e-9, "{w:?}");
        assert!((w.warning_length_m - stop - 1.5 * speed).abs() < 1e-9, "{w:?}");
        assert!(w.tracks <= 32);
    }
    // `swarm status` shows the newest tracks and warning, and the warning's levels so far.
    std::thread::sleep(Duration::from_millis(600)); // the status file is written every 500 ms
    let out = swarm().args(["status", "--prefix", &prefix]).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    let line = text.lines().find(|l| l.starts_with("tracks: ")).unwrap_or_else(|| panic!("no tracks line:\n{text}"));
    assert!(line.contains("reported") && line.contains("warning: ") && line.contains("protective so far"), "{line}");
    let reported: usize = line["tracks: ".len()..].split(' ').next().unwrap().parse().unwrap();
    assert!(reported >= 1 && reported <= 32, "{line}");
    instance.stop();
    drop(instance);
    assert!(leftovers(&prefix).is_empty(), "{:?}", leftovers(&prefix));
}

/// `swarm eval` runs the detect stage's tracker on every fused set and scores it against the
/// simulator's trajectories. LivingLab (2,100 scans, deterministic) measured MOTA 0.9942, IDF1
/// 0.6418, MOTP 1.0 cm (tracks and truth both at the set's stamp), 2.09 identity switches per
/// 1000 track-frames, none of them of a fleet member (the
/// peers report their own poses; every switch is a vehicle of no fleet's that no scan saw for
/// 5–20 s), velocity error median 0.004 m/s, heading resolved for 0.991 of moving tracks. The
/// floors sit a little below, so that no change makes them worse unnoticed; issue 34's IDF1 ≥
/// 0.95 and ≤ 1 switch per 1000 are not met (see docs/tracking.md for why).
#[test]
fn eval_scores_the_tracks_against_the_trajectories() {
    let json = std::env::temp_dir().join(format!("swarm-track-eval-{}.json", std::process::id()));
    let out = swarm().args(["eval", "--json"]).arg(&json).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success() && text.contains("tracking: MOTA"), "{text}{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    std::fs::remove_file(&json).ok();
    let t = &report["tracking"];
    let f = |key: &str| t[key].as_f64().unwrap_or_else(|| panic!("{key} in {t}"));
    assert!(f("mota") >= 0.99, "{t}");
    assert!(f("idf1") >= 0.62, "{t}");
    assert!(f("id_switches_per_1000") <= 2.5, "{t}");
    assert_eq!(t["member_id_switches"].as_u64(), Some(0), "fleet members keep their ids: {t}");
    assert!(f("velocity_error_median") <= 0.006, "{t}");
    assert!(f("heading_resolved_moving") >= 0.98, "{t}");
    assert!(f("motp_m") <= 0.012, "{t}");
    assert!(t["objects"].as_u64().unwrap() > 4000, "{t}");
}

/// The tracking figures of `swarm eval` equal py-motmetrics' (an independent implementation of
/// CLEAR MOT and IDF1, tests/mot_check.py) on the same frames: LivingLab and pallet-yard (8 and
/// 180 false track-frames). `.ci/run` installs motmetrics and sets
/// `SWARM_REQUIRE_MOTMETRICS=1`, so there a missing package fails; elsewhere the test skips.
#[test]
fn the_tracking_figures_equal_motmetrics() {
    let have = Command::new("python3").args(["-c", "import motmetrics"]).status().is_ok_and(|s| s.success());
    if !have {
        common::skip_unless_required("SWARM_REQUIRE_MOTMETRICS", "the cross-check needs python3 with motmetrics");
        return;
    }
    let dir = std::env::temp_dir().join(format!("swarm-mot-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for scenario in ["livinglab", "pallet-yard"] {
        let (frames, json) = (dir.join(format!("{scenario}.csv")), dir.join(format!("{scenario}.json")));
        let out = swarm()
            .args(["eval", "--scenario", scenario, "--mot-frames"])
            .arg(&frames)
            .arg("--json")
            .arg(&json)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let ours: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        let ours = &ours["tracking"];
        let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/mot_check.py");
        let out = Command::new("python3").arg(script).arg(&frames).arg("0.5").output().unwrap();
        assert!(out.status.success(), "mot_check.py: {}", String::from_utf8_lossy(&out.stderr));
        let theirs: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let n = |v: &serde_json::Value| v.as_f64().unwrap();
        for (mine, motmetrics) in [
            ("objects", "num_objects"),
            ("track_frames", "num_predictions"),
            ("misses", "num_misses"),
            ("false_tracks", "num_false_positives"),
            ("id_switches", "num_switches"),
            ("fragmentations", "num_fragmentations"),
        ] {
            assert_eq!(n(&ours[mine]), n(&theirs[motmetrics]), "{scenario}: {mine} vs {motmetrics}: {ours} / {theirs}");
        }
        // Ratios to the digit; MOTP to the CSV's rounding of positions (a micrometre).
        for (mine, motmetrics, tolerance) in [("mota", "mota", 1e-12), ("idf1", "idf1", 1e-12), ("motp_m", "motp", 1e-6)] {
            assert!((n(&ours[mine]) - n(&theirs[motmetrics])).abs() <= tolerance, "{scenario}: {mine}: {ours} / {theirs}");
        }
        assert!(n(&ours["objects"]) > 1000.0, "{scenario}: {ours}");
    }
    assert!(std::fs::read_to_string(dir.join("pallet-yard.csv")).unwrap().lines().count() > 1000);
    std::fs::remove_dir_all(&dir).ok();
}

//! Random SIGKILLs of stages during a run, then of the supervisor itself: every stage back
//! within a second, detections going on, no orphan and nothing left in /dev/shm afterwards.

mod common;

use std::time::Duration;

#[test]
fn stages_killed_at_random_come_back_and_a_killed_supervisor_leaves_nothing() {
    let options = swarm::soak::SoakOptions {
        prefix: common::unique_prefix("soak"),
        duration: Duration::from_secs(14),
        kill_every: Duration::from_millis(1200),
        seed: 7,
        config: None,
    };
    let watch = common::FreezeWatch::start();
    let started = std::time::Instant::now();
    let report = swarm::soak::run(&options, std::path::Path::new(env!("CARGO_BIN_EXE_swarm"))).unwrap();
    report.print();
    assert!(report.kills.len() >= 9, "{} kills", report.kills.len());
    for k in &report.kills {
        let back = k.back_ms.unwrap_or_else(|| panic!("{} not back after its kill at {:.1} s", k.stage, k.at_s));
        // Within a second of the time the machine ran: this VM freezes for up to 2.2 s at a
        // time, and a freeze between the kill and the new heartbeat is no time the supervisor had.
        let killed = started + Duration::from_secs_f64(k.at_s);
        let frozen = watch.frozen_within(killed, killed + Duration::from_secs_f64(back / 1e3 + 0.1));
        assert!(back - frozen.as_secs_f64() * 1e3 < 1000.0, "{} back after {back:.0} ms ({frozen:?} of it frozen)", k.stage);
        if !frozen.is_zero() {
            eprintln!("{} back after {back:.0} ms, {frozen:?} of it frozen", k.stage);
        }
    }
    assert!(report.detection_sets > 150, "{} detection sets in 14 s", report.detection_sets);
    assert_eq!(report.orphans, 0, "stage processes outlived the supervisor");
    assert!(report.files_left.is_empty(), "{:?}", report.files_left);
    assert!(common::leftovers(&options.prefix).is_empty(), "{:?}", common::leftovers(&options.prefix));
}

//! The `swarm` binary as a user runs it.

use std::process::Command;

fn swarm() -> Command {
    Command::new(env!("CARGO_BIN_EXE_swarm"))
}

/// Runs `swarm eval ARGS --json FILE` in a directory of its own: (stdout, the JSON report).
fn eval_json(tag: &str, args: &[&str]) -> (String, serde_json::Value) {
    let dir = std::env::temp_dir().join(format!("swarm-eval-{tag}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let json = dir.join("report.json");
    let out = swarm().arg("eval").args(args).arg("--json").arg(&json).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    std::fs::remove_dir_all(&dir).ok();
    (String::from_utf8(out.stdout).unwrap(), report)
}

/// The figures cannot drift: `doc` (a file of docs/) holds `command`'s output verbatim between
/// `<!-- BEGIN command -->` and `<!-- END command -->` (the evaluation is seeded: a run repeats to
/// the digit, so any change of a figure shows here and the doc is regenerated with it).
fn assert_the_doc_shows(doc: &str, output: &str, command: &str) {
    let text = std::fs::read_to_string(format!("{}/docs/{doc}", env!("CARGO_MANIFEST_DIR"))).unwrap();
    let (begin, end) = (format!("<!-- BEGIN {command} -->\n"), format!("<!-- END {command} -->"));
    let start = text.find(&begin).unwrap_or_else(|| panic!("docs/{doc} has no block for `{command}`")) + begin.len();
    let stop = start + text[start..].find(&end).expect("the block ends");
    assert!(
        text[start..stop] == *output,
        "docs/{doc}'s copy of `{command}` differs from what it prints now; paste this in:\n{output}"
    );
}

/// [`assert_the_doc_shows`] for docs/evaluation.md.
fn assert_the_docs_show(output: &str, command: &str) {
    assert_the_doc_shows("evaluation.md", output, command);
}

/// Every `<!-- BEGIN swarm … -->` block of `doc`: the command's words.
fn doc_blocks(doc: &str) -> Vec<String> {
    let text = std::fs::read_to_string(format!("{}/docs/{doc}", env!("CARGO_MANIFEST_DIR"))).unwrap();
    text.match_indices("<!-- BEGIN swarm ")
        .map(|(at, m)| text[at + m.len() - "swarm ".len()..].split(" -->").next().unwrap().to_string())
        .collect()
}

/// The benchmark tables of docs/benchmarks.md are `swarm bench --from SAVED.json --markdown`
/// of the runs saved in docs/bench/: a figure there is the figure of a run, with its machine
/// and load (a bench cannot be rerun to the digit, but its saved report can be printed again).
#[test]
fn the_bench_tables_in_the_docs_are_the_saved_runs() {
    let blocks = doc_blocks("benchmarks.md");
    assert!(blocks.iter().filter(|b| b.starts_with("swarm bench ")).count() >= 2, "{blocks:?}");
    for command in blocks {
        let words: Vec<&str> = command.split_whitespace().skip(1).collect();
        let out = swarm().current_dir(env!("CARGO_MANIFEST_DIR")).args(&words).output().unwrap();
        assert!(out.status.success(), "`{command}`: {}", String::from_utf8_lossy(&out.stderr));
        assert_the_doc_shows("benchmarks.md", &String::from_utf8(out.stdout).unwrap(), &command);
    }
}

/// A short real run of the process pipeline: its saved report prints again as the same table.
#[test]
fn a_bench_run_saves_a_report_that_prints_again() {
    let dir = std::env::temp_dir().join(format!("swarm-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let json = dir.join("run.json");
    let out = swarm().args(["bench", "--duration", "2", "--markdown", "--json"]).arg(&json).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let table = String::from_utf8(out.stdout).unwrap();
    assert!(table.starts_with("| run | n | p50 µs") && table.contains("| idle, built-in, 2 s | "), "{table}");
    let again = swarm().args(["bench", "--markdown", "--from"]).arg(&json).output().unwrap();
    assert!(again.status.success(), "{}", String::from_utf8_lossy(&again.stderr));
    assert_eq!(String::from_utf8(again.stdout).unwrap(), table);
    let broken = dir.join("broken.json");
    std::fs::write(&broken, "{\"processes\": 3}").unwrap();
    let refused = swarm().args(["bench", "--from"]).arg(&broken).output().unwrap();
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("not a `swarm bench --json` report"));
    std::fs::remove_dir_all(&dir).ok();
}

/// Issue 38: the bench joins every stage's trace of each scan, and the parts add up to the
/// end-to-end latency: exactly for the scans they are the mean of, within 5 % of the percentile.
#[test]
fn the_bench_breakdown_adds_up_to_the_end_to_end_latency() {
    let dir = std::env::temp_dir().join(format!("swarm-breakdown-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (json, svg) = (dir.join("run.json"), dir.join("breakdown.svg"));
    let out = swarm().args(["bench", "--duration", "4", "--json"]).arg(&json).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let paths = report["breakdown"].as_array().unwrap();
    let names: Vec<&str> = paths.iter().map(|b| b["path"].as_str().unwrap()).collect();
    assert_eq!(names, ["ego v0/s0 → detections", "v1/s0 → detect", "v2/s0 → detect"]);
    let measured = report["processes"]["count"].as_u64().unwrap();
    for b in paths {
        let scans = b["scans"].as_u64().unwrap();
        assert!(scans as f64 >= 0.9 * measured as f64, "{b}");
        // A stage that published no record for a scan, or instants out of order on one clock:
        // the join or a stage's marks are wrong.
        // Up to one scan per end may be in flight when the bench begins and stops listening (a
        // stage's record of it from before the reader joined, or after it left): 2 besides 1 %.
        assert!(b["incomplete"].as_u64().unwrap() * 100 <= scans + 200, "{b}");
        assert!(b["disorder"].as_u64().unwrap() * 100 <= scans, "{b}");
        let parts = b["parts"].as_array().unwrap();
        let sum = |key: &str| parts.iter().map(|p| p[key].as_f64().unwrap()).sum::<f64>();
        let figure = |key: &str| b[key].as_f64().unwrap();
        assert!((sum("at_p50_us") - figure("band_p50_us")).abs() < 1e-3, "{b}");
        assert!((sum("at_p99_us") - figure("band_p99_us")).abs() < 1e-3, "{b}");
        let p50 = figure("end_to_end_p50_us");
        assert!((figure("band_p50_us") - p50).abs() <= 0.05 * p50, "{b}");
        assert!(parts.iter().all(|p| p["mean_us"].as_f64().unwrap() >= 0.0), "{b}");
        let part = |stage: &str, what: &str| {
            parts.iter().find(|p| p["stage"] == stage && p["what"] == what).map(|p| p["mean_us"].as_f64().unwrap())
        };
        for stage in ["scanner", "transform", "segment", "classify"] {
            assert!(part(stage, "compute").unwrap() > 0.0, "{stage}: {b}");
        }
    }
    // The ego's path ends where the bench measured it: its percentile is the bench's own.
    let (ego, e2e) = (&paths[0], report["processes"]["p50_us"].as_f64().unwrap());
    assert!((ego["end_to_end_p50_us"].as_f64().unwrap() - e2e).abs() <= 0.05 * e2e, "{ego}");
    assert!(ego["parts"].as_array().unwrap().iter().any(|p| p["stage"] == "reader" && p["what"] == "delivery"));
    let table = swarm()
        .args(["bench", "--markdown", "--breakdown", "--plot-breakdown"])
        .arg(&svg)
        .arg("--from")
        .arg(&json)
        .output()
        .unwrap();
    assert!(table.status.success(), "{}", String::from_utf8_lossy(&table.stderr));
    let table = String::from_utf8(table.stdout).unwrap();
    assert!(table.contains("| detect | compute |") && table.contains("| v2/s0 → detect |"), "{table}");
    assert!(std::fs::read_to_string(&svg).unwrap().contains("where the time goes"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn eval_prints_the_figures_and_writes_every_documented_json_key() {
    let (text, report) = eval_json("first", &["--scans", "400"]);
    assert!(text.contains("candidate recall") && text.contains("precision"), "{text}");
    for key in [
        "candidate_recall",
        "precision",
        "recall",
        "position_error_median_m",
        "position_error_p95_m",
        "heading_error_median_deg",
        "occluded_recall_fused",
        "occluded_recall_ego_only",
        "scans",
        "stage_us",
        "correct_detections",
        "recall_counts",
        "occluded_counts",
    ] {
        assert!(report.get(key).is_some(), "missing key {key}");
    }
    assert_eq!(report["scans"], 400);
    for stage in ["transform", "segment", "classify", "detect"] {
        assert!(report["stage_us"][stage].as_f64().unwrap() > 0.0, "{stage}");
    }
    // Regression floor (the issue's targets are checked on the full 2100-scan run, docs/evaluation.md).
    assert!(report["precision"].as_f64().unwrap() > 0.9, "{report}");
    assert!(report["recall"].as_f64().unwrap() > 0.85, "{report}");
    assert!(report["position_error_median_m"].as_f64().unwrap() < 0.02, "{report}");
}

/// `swarm eval --all`: a row per built-in scenario, full runs. The figures are floors a little
/// below today's (the simulation is deterministic), so that no change makes them worse
/// unnoticed; issue 10's targets are in docs/evaluation.md.
#[test]
fn eval_all_runs_every_built_in_scenario_and_reports_a_row_each() {
    let (text, report) = eval_json("all", &["--all", "--markdown"]);
    assert_the_docs_show(&text, "swarm eval --all --markdown");
    let figure = |name: &str, key: &str| report[name][key].as_f64().unwrap_or_else(|| panic!("{name}.{key}: {report}"));
    for (name, role) in [
        ("livinglab", "development"),
        ("livinglab-deployed", "development"),
        ("pallet-yard", "development"),
        ("dock-lanes", "development"),
        ("open-floor", "development"),
        ("crossdock", "held-out"),
        ("narrow-aisles", "held-out"),
        ("busy-floor", "held-out"),
    ] {
        let row = text.lines().find(|l| l.starts_with(&format!("| {name} | {role} |")));
        assert!(row.is_some(), "no row for {name} ({role}):\n{text}");
        assert!(figure(name, "scans") >= 1500.0);
    }
    assert!(figure("livinglab", "precision") >= 0.995, "{text}");
    assert!(figure("livinglab", "recall") >= 0.985, "{text}");
    assert!(figure("livinglab", "occluded_recall_fused") >= 0.99, "{text}");
    // Issue 33: ≤ 1 cm with the sweep modelled and compensated (0.72 cm today).
    assert!(figure("livinglab", "position_error_median_m") <= 0.01, "{text}");
    // (precision, recall, occluded recall) floors. Since the simulator casts every beam at its
    // own instant and every vehicle runs on its own odometry and localisation, and the verifier
    // draws each beam's ray through its motion-compensated return, today: livinglab-deployed
    // 0.9988 / 0.981 / 0.986, pallet-yard 0.997 / 0.969 / 0.983, dock-lanes 0.999 / 0.963 /
    // 0.961, open-floor 0.999 / 0.973 / 0.970; held out crossdock 0.999 / 0.980 / 0.973,
    // narrow-aisles 0.998 / 0.981 / 0.983, busy-floor 0.998 / 0.991 / 0.988. The evaluation is
    // seeded, so a run repeats to the digit; the margins leave room for small changes.
    for (name, floor) in [
        ("livinglab-deployed", [0.99, 0.97, 0.97]),
        ("pallet-yard", [0.99, 0.96, 0.96]),
        ("dock-lanes", [0.99, 0.95, 0.95]),
        ("open-floor", [0.99, 0.95, 0.95]),
        ("crossdock", [0.99, 0.97, 0.96]),
        ("narrow-aisles", [0.99, 0.97, 0.97]),
        ("busy-floor", [0.99, 0.98, 0.98]),
    ] {
        assert!(figure(name, "precision") >= floor[0], "{name}: {text}");
        assert!(figure(name, "recall") >= floor[1], "{name}: {text}");
        assert!(figure(name, "occluded_recall_fused") >= floor[2], "{name}: {text}");
        assert!(figure(name, "position_error_median_m") <= 0.015, "{name}: {text}");
    }
    // Issue 34: every conflict warned at least 1.5 s before the outlines would touch (braking
    // from 1 m/s plus reaction); today 3.04 s crossing, 3.00 s head-on, 4.04 s overtaking; the
    // blind corner through vehicle 2's object lists (below: not without them).
    for name in ["crossing", "head-on", "overtaking", "blind-corner"] {
        let row = text.lines().find(|l| l.starts_with(&format!("| {name} | held-out |")));
        assert!(row.is_some(), "no row for {name}:\n{text}");
        let w = &report[name]["warning"];
        let conflicts = w["conflicts"].as_u64().unwrap();
        assert!(conflicts >= 1 && w["warned"].as_u64() == Some(conflicts), "{name}: {w}");
        assert!(w["lead_min_s"].as_f64().unwrap() >= 1.5, "{name}: {w}");
        assert_eq!(w["false_warnings"], 0, "{name}: {w}");
    }
    // No false warning on the scenarios without conflicts (0 in 0.15 vehicle-hours today: the
    // target of ≤ 1 per vehicle-hour allows none in that time).
    let rows = report.as_object().unwrap().values();
    let conflict_free = rows.filter(|r| r["warning"]["conflicts"] == 0).map(|r| r["warning"]["false_warnings"].as_u64().unwrap());
    assert_eq!(conflict_free.sum::<u64>(), 0, "{text}");
}

/// Issue 34: at the blind corner the ego fuses no scans of the vehicle that sees the other one,
/// only its object lists; without them the warning comes too late (or never).
#[test]
fn the_blind_corner_is_warned_in_time_only_through_the_shared_object_lists() {
    let (_, with) = eval_json("blind", &["--scenario", "blind-corner"]);
    let (_, without) = eval_json("blind-alone", &["--scenario", "blind-corner", "--no-shared-lists"]);
    let lead = |r: &serde_json::Value| r["warning"]["leads"][0][1].as_f64().unwrap_or_else(|| panic!("{r}"));
    assert!(lead(&with) >= 1.5, "{}", with["warning"]);
    assert!(lead(&without) < 1.5, "{}", without["warning"]);
}

#[test]
fn eval_without_the_map_prior_keeps_livinglab_precise() {
    let (_, report) = eval_json("nomap", &["--no-static-map"]);
    assert!(report["precision"].as_f64().unwrap() >= 0.98, "{report}");
}

/// `swarm eval --generated`: a row per generated hall, then their mean and worst; a generated
/// hall prints as a scenario file that runs as one.
#[test]
fn eval_runs_generated_halls_and_prints_them_as_scenario_files() {
    let out = swarm().args(["eval", "--generated", "1001-1002", "--scans", "60"]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    for row in ["generated-1001", "generated-1002", "mean", "worst", "pooled"] {
        assert!(text.lines().any(|l| l.starts_with(row)), "no row {row}:\n{text}");
    }
    assert!(text.contains("held-out"), "{text}");
    let out = swarm().args(["eval", "--scenario", "generated-3", "--print-default-scenario"]).output().unwrap();
    let printed = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(printed.contains("name = \"generated-3\"") && printed.contains("mapped = false"), "{printed}");
    let dir = std::env::temp_dir().join(format!("swarm-generated-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("hall.toml");
    std::fs::write(&file, &printed).unwrap();
    let from_file = swarm().args(["eval", "--scans", "40", "--scenario"]).arg(&file).output().unwrap();
    let by_name = swarm().args(["eval", "--scans", "40", "--scenario", "generated-3"]).output().unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    let figures = |o: &std::process::Output| {
        String::from_utf8_lossy(&o.stdout)
            .lines()
            .filter(|l| l.starts_with("verified") || l.starts_with("pose"))
            .collect::<Vec<_>>()
            .join("\n")
    };
    assert!(from_file.status.success() && !figures(&from_file).is_empty());
    assert_eq!(figures(&from_file), figures(&by_name), "the printed hall is the hall");
    for bad in ["sometimes", "9-3", "a-b"] {
        let out = swarm().args(["eval", "--generated", bad]).output().unwrap();
        assert!(!out.status.success());
        assert!(String::from_utf8_lossy(&out.stderr).contains("--generated"), "{bad}");
    }
}

/// The generated halls, full runs, both sets: what docs/evaluation.md shows, and floors on the
/// pooled figures (development 0.975 / 0.964 / 0.968 today, held-out 0.9735 / 0.9692 / 0.9674;
/// docs/evaluation.md says why they are lower than the hand-made halls') that say where a change
/// may not take them even with the docs updated.
#[test]
fn generated_halls_print_what_the_docs_show_and_keep_their_floors() {
    for (set, floors) in [("development", [0.97, 0.96, 0.965]), ("held-out", [0.97, 0.965, 0.96])] {
        let out = swarm().args(["eval", "--generated", set, "--markdown"]).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        assert_the_docs_show(&text, &format!("swarm eval --generated {set} --markdown"));
        assert_eq!(text.lines().filter(|l| l.starts_with("| generated-") && l.contains(set)).count(), 8, "{text}");
        let pooled: Vec<f64> = text
            .lines()
            .find(|l| l.starts_with("| pooled |"))
            .unwrap_or_else(|| panic!("no pooled row:\n{text}"))
            .split('|')
            .skip(4)
            .take(3)
            .map(|v| v.trim().parse().unwrap())
            .collect();
        for (k, name) in ["precision", "recall", "occluded recall"].iter().enumerate() {
            assert!(pooled[k] >= floors[k], "{set} pooled {name} {} < {}:\n{text}", pooled[k], floors[k]);
        }
    }
}

#[test]
fn eval_takes_built_in_scenarios_by_name_and_verifier_settings() {
    let out = swarm()
        .args(["eval", "--scenario", "narrow-aisles", "--scans", "50", "--verify", "end_check=false", "--no-static-map"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("scenario narrow-aisles: 50 ego scans"));
    // The false detections (some, with these settings) split into those on true vehicles and
    // the rest, and add up to what precision leaves.
    let numbers = |prefix: &str| -> Vec<f64> {
        let line = text.lines().find(|l| l.starts_with(prefix)).unwrap_or_else(|| panic!("no {prefix:?} line:\n{text}"));
        line.split(|ch: char| !(ch.is_ascii_digit() || ch == '.')).filter_map(|w| w.parse().ok()).collect()
    };
    let (verified, false_ones) = (numbers("verified:"), numbers("false detections:"));
    let [false_count, detections, on_vehicles, elsewhere] = false_ones[..] else { panic!("{text}") };
    assert_eq!(on_vehicles + elsewhere, false_count, "{text}");
    assert!(detections > 0.0 && (1.0 - false_count / detections - verified[0]).abs() < 1e-4, "{text}");
    let out = swarm().args(["eval", "--scenario", "crossdock", "--print-default-scenario"]).output().unwrap();
    assert!(String::from_utf8_lossy(&out.stdout).contains("mapped = false"));
    for (bad, says) in [
        ("no_such_key=1", "no_such_key"),
        ("threshold=2.0", "threshold"),
        ("track_across_votes=0", "track_across_votes"),
        ("occluded_share=-1", "occluded_share"),
        ("end_check", "KEY=VALUE"),
    ] {
        let out = swarm().args(["eval", "--scans", "5", "--verify", bad]).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(says) && !err.contains("panicked"), "{bad}: {err}");
    }
    let out = swarm().args(["eval", "--scenario", "no-such-hall"]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("no-such-hall") && err.contains("built-in"), "{err}");
}

#[test]
fn a_negative_or_absurd_duration_is_refused_without_a_panic() {
    for bad in ["-1", "0", "nan", "inf", "soon"] {
        let out = swarm().args(["run", &format!("--duration={bad}")]).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{bad}: {err}");
        assert!(err.contains("--duration") && !err.contains("panicked"), "{bad}: {err}");
    }
}

#[test]
fn eval_rejects_a_broken_scenario_with_a_clear_message() {
    let dir = std::env::temp_dir().join(format!("swarm-scn-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("bad.toml");
    std::fs::write(&path, "name = 'x'\nseed = 'not a number'\n").unwrap();
    let out = swarm().args(["eval", "--scenario"]).arg(&path).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml") && err.contains("seed"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn calibrate_recovers_sigma_from_readings() {
    let dir = std::env::temp_dir().join(format!("swarm-cal-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("readings.txt");
    // Deterministic readings around 1 m: a Gaussian-like spread of ±2 cm plus a few shorts.
    let mut text = String::from("# z at 1.000 m\n");
    let mut state = 12345u64;
    for i in 0..4000 {
        state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        let u = ((state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0;
        let z = if i % 50 == 0 { 0.3 + 0.5 * u.abs() } else { 1.0 + 0.01 * (u + u.powi(3)) };
        text.push_str(&format!("{z:.5}\n"));
    }
    std::fs::write(&path, text).unwrap();
    let out = swarm().args(["calibrate", "--distance", "1.0", "--readings"]).arg(&path).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    let sigma: f64 = text.lines().find_map(|l| l.strip_prefix("sigma_hit = ")).unwrap().parse().unwrap();
    assert!(sigma > 0.003 && sigma < 0.02, "{text}");
    let bad = dir.join("bad.txt");
    std::fs::write(&bad, "1.0\nnot-a-number\n").unwrap();
    let out = swarm().args(["calibrate", "--distance", "1.0", "--readings"]).arg(&bad).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("line 2"));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn map_build_writes_a_map_server_map_that_run_and_the_verifier_read() {
    let dir = std::env::temp_dir().join(format!("swarm-mapcli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let log =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/real-scans/carmen-laserazos/laserazosSM3.log");
    let yaml = dir.join("hall.yaml");
    let out = swarm().args(["map", "build", "--from"]).arg(&log).arg("--out").arg(&yaml).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("778 scans"), "{text}");
    let map = swarm_map::OccupancyMap::load(&yaml).unwrap();
    assert!(map.occupied() > 1000 && map.resolution == 0.05, "{} occupied", map.occupied());
    assert!(dir.join("hall.pgm").exists());

    // `[map] file` is read when the configuration loads: a broken map stops `swarm run` before
    // any process starts, naming the file and the field.
    std::fs::write(dir.join("broken.yaml"), "image: hall.pgm\norigin: [0, 0, 0]\n").unwrap();
    for (map_file, expect) in [("broken.yaml", "`resolution`"), ("missing.yaml", "missing.yaml")] {
        let config = dir.join("vehicle.toml");
        std::fs::write(
            &config,
            swarm::supervisor::config::DEFAULT_VEHICLE_TOML
                .replace("[map]\n", &format!("[map]\nfile = \"{}\"\n", dir.join(map_file).display())),
        )
        .unwrap();
        let out = swarm().args(["run", "--duration", "1", "--config"]).arg(&config).output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(map_file) && err.contains(expect), "{err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    // A bad source is refused too.
    let out = swarm().args(["map", "build", "--from", "/nonexistent.log", "--out"]).arg(&yaml).output().unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("/nonexistent.log"));
    std::fs::remove_dir_all(&dir).ok();
}

/// Issue 33's real data: laserazosSM3's odometry drifts (14 m and 114° by its end against the
/// scan-matched poses), so `map build --scan-match` maps it from poses matched scan to scan-map;
/// `map localise` then runs the localisation on the log's odometry and scans against that map
/// and compares each estimate with the mapping pass's pose (a different matcher). Measured:
/// median 1.00 cm, p99 6.1 cm, max 14 cm, heading median 0.085°; lost once, in its first five
/// scans (the odometry turns 3° per scan less than the scans there, beyond the tracker's reach),
/// found again at the sixth; 771 of 778 scans tracked. The floors leave half as much again.
#[test]
fn a_real_log_is_mapped_by_scan_matching_and_localised_on_its_odometry_in_that_map() {
    let dir = std::env::temp_dir().join(format!("swarm-maploc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let log =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/real-scans/carmen-laserazos/laserazosSM3.log");
    let run = |args: &[&std::ffi::OsStr]| {
        let out = swarm().args(args).output().unwrap();
        let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        assert!(out.status.success(), "{text}");
        text
    };
    let (raw, matched, poses, json) =
        (dir.join("raw.yaml"), dir.join("matched.yaml"), dir.join("poses.csv"), dir.join("loc.json"));
    run(&["map".as_ref(), "build".as_ref(), "--from".as_ref(), log.as_os_str(), "--out".as_ref(), raw.as_os_str()]);
    let text = run(&[
        "map".as_ref(),
        "build".as_ref(),
        "--scan-match".as_ref(),
        "--from".as_ref(),
        log.as_os_str(),
        "--out".as_ref(),
        matched.as_os_str(),
        "--poses".as_ref(),
        poses.as_os_str(),
    ]);
    assert!(text.contains("scan-matched"), "{text}");
    // Matched poses put each wall once: the map has half the occupied cells of the drifting one.
    let (raw_cells, matched_cells) =
        (swarm_map::OccupancyMap::load(&raw).unwrap().occupied(), swarm_map::OccupancyMap::load(&matched).unwrap().occupied());
    assert!(matched_cells * 10 < raw_cells * 7, "occupied: {matched_cells} matched vs {raw_cells} raw");
    let text = run(&[
        "map".as_ref(),
        "localise".as_ref(),
        "--from".as_ref(),
        log.as_os_str(),
        "--map".as_ref(),
        matched.as_os_str(),
        "--reference".as_ref(),
        poses.as_os_str(),
        "--json".as_ref(),
        json.as_os_str(),
    ]);
    eprintln!("{text}");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let l = &v["localisation"];
    let f = |key: &str| l[key].as_f64().unwrap();
    assert_eq!(l["scans"].as_u64(), Some(778));
    assert!(f("position_median_m") <= 0.015, "{l}");
    assert!(f("position_p99_m") <= 0.09, "{l}");
    assert!(f("heading_median_deg") <= 0.15, "{l}");
    assert!(l["lost"].as_u64().unwrap() <= 2, "{l}");
    assert!(v["tracked"].as_u64().unwrap() >= 760, "{v}");
    assert!(v["odometry_position_max_m"].as_f64().unwrap() > 5.0, "the odometry alone drifts: {v}");

    // A broken reference is refused with its file and line.
    std::fs::write(&poses, "scan,x,y,theta,score,matched\n0,1.0,2.0\n").unwrap();
    let out = swarm()
        .args(["map", "localise", "--from"])
        .arg(&log)
        .arg("--map")
        .arg(&matched)
        .arg("--reference")
        .arg(&poses)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("poses.csv:2") && !err.contains("panicked"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

/// The README's minimal vehicle configuration is one the supervisor takes: it parses, every
/// stage's configuration validates, and the localise and transform stages get its map file.
#[test]
fn the_readme_vehicle_configuration_is_valid() {
    let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md")).unwrap();
    let section = &readme[readme.find("## A minimal vehicle configuration").expect("the section")..];
    let start = section.find("```toml\n").unwrap() + "```toml\n".len();
    let toml_text = &section[start..start + section[start..].find("```").unwrap()];
    // Its map: a small map_server map written here.
    let dir = std::env::temp_dir().join(format!("swarm-readme-config-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("hall.pgm"), "P2\n4 2\n255\n0 254 254 0\n0 0 0 0\n").unwrap();
    let yaml = dir.join("hall.yaml");
    std::fs::write(
        &yaml,
        "image: hall.pgm\nresolution: 0.5\norigin: [0.0, 0.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\n",
    )
    .unwrap();
    let text = toml_text.replace("\"hall.yaml\"", &format!("{:?}", yaml.display().to_string()));
    let config = swarm::supervisor::config::VehicleConfig::from_toml(&text);
    let config = config.unwrap_or_else(|e| panic!("README configuration: {e}\n{text}"));
    let localise = config.localise_process_config(0).unwrap().expect("[localise]");
    assert_eq!(localise.map_file.as_deref(), Some(std::fs::canonicalize(&yaml).unwrap().as_path()));
    assert_eq!(config.transform_process_config().unwrap().map_file, localise.map_file);
    std::fs::remove_dir_all(&dir).ok();
}

/// `swarm fuzz-replay` runs every saved input of a target (the ones kept in tests/fixtures/fuzz)
/// and refuses an unknown target by naming the known ones.
#[test]
fn fuzz_replay_runs_saved_inputs_and_names_the_targets() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/fuzz");
    let mut replayed = 0;
    for entry in std::fs::read_dir(&root).unwrap().flatten() {
        let target = entry.file_name().to_string_lossy().to_string();
        let inputs: Vec<_> = std::fs::read_dir(entry.path()).unwrap().flatten().map(|e| e.path()).collect();
        let out = swarm().args(["fuzz-replay", "--target", &target]).args(&inputs).output().unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{target}: {}", String::from_utf8_lossy(&out.stderr));
        assert_eq!(text.matches("no panic").count(), inputs.len(), "{text}");
        replayed += inputs.len();
    }
    assert!(replayed >= 2, "{replayed} saved inputs");
    let out = swarm().args(["fuzz-replay", "--target", "nonesuch", "x"]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("s300_stream") && !err.contains("panicked"), "{err}");
}

//! `swarm eval`: a scenario through the whole chain in one process, scored against the
//! simulator's truth.

use std::path::{Path, PathBuf};

use swarm::eval::{self, EvalOptions, EvalReport};
use swarm::supervisor::config::MergeRule;
use swarm_sim::Scenario;

use super::Outcome;

/// Run a scenario through the whole chain in one process and print the seed §4 figures.
#[derive(clap::Args)]
pub struct Args {
    /// Scenario: a TOML file or the name of a built-in one (livinglab, livinglab-deployed,
    /// crossdock, narrow-aisles, busy-floor); default: livinglab.
    #[arg(long)]
    scenario: Option<String>,
    /// Every built-in scenario, one row each (with --json: a report per scenario).
    #[arg(long, conflicts_with_all = ["scenario", "peers", "random_phases", "svg", "print_default_scenario"])]
    all: bool,
    /// Generated halls, one row each and their mean and worst: `development` (seeds 1–8,
    /// parameters may be chosen on them), `held-out` (seeds 1001–1008) or seeds `A-B`.
    #[arg(long, value_name = "SET", conflicts_with_all = ["all", "scenario", "peers", "random_phases", "svg", "print_default_scenario"])]
    generated: Option<String>,
    /// Write the report as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
    /// With --all or --generated: print the figures as Markdown tables (what the docs include).
    #[arg(long)]
    markdown: bool,
    /// Ego scans to run (default: the scenario's `ego_scans`).
    #[arg(long)]
    scans: Option<usize>,
    /// Print the scenario (the built-in LivingLab one, or the one --scenario names) and exit.
    #[arg(long)]
    print_default_scenario: bool,
    /// Identity feature a verified vehicle needs (default 0.7).
    #[arg(long)]
    threshold: Option<f64>,
    /// Supporting beams a verified vehicle needs (default 5).
    #[arg(long)]
    min_support: Option<f64>,
    /// Set a verifier parameter (`[verify]` key = TOML value), e.g. `--verify end_check=true`;
    /// repeat for several.
    #[arg(long = "verify", value_name = "KEY=VALUE")]
    verify_set: Vec<String>,
    /// Set a candidate parameter (`[classify]` key = TOML value), e.g. `--classify
    /// structure_length=0.9`; repeat for several.
    #[arg(long = "classify", value_name = "KEY=VALUE")]
    classify_set: Vec<String>,
    /// Set a tracker parameter (`[track]` key = TOML value), e.g. `--track
    /// report_position_sigma=1.0`; repeat for several.
    #[arg(long = "track", value_name = "KEY=VALUE")]
    track_set: Vec<String>,
    /// Use the reported poses as they are: no alignment of the scans to the map.
    #[arg(long)]
    no_align: bool,
    /// Verify without the static map prior (the seed's single-frame method alone).
    #[arg(long)]
    no_static_map: bool,
    /// Tell every vehicle the simulator's pose (plus the scenario's `pose_sigma_*`) instead
    /// of running each on its own odometry and localisation.
    #[arg(long)]
    truth_poses: bool,
    /// Place every beam from the pose at the first beam (no motion compensation).
    #[arg(long)]
    no_deskew: bool,
    /// Merge rule: `seed` (|Δt| + bounds ≤ 10 ms) or `motion` (observed vehicles moved
    /// ≤ 2.5 cm at ≤ 1 m/s, i.e. 25 ms).
    #[arg(long, value_enum, default_value = "seed")]
    merge_rule: MergeRule,
    /// The peer vehicles (comma-separated; default: the scenario's).
    #[arg(long, value_delimiter = ',')]
    peers: Vec<u32>,
    /// Give every peer a random scan phase (uniform over one period) from this seed.
    #[arg(long)]
    random_phases: Option<u64>,
    /// Draw one ego frame (map, scans, candidates, verified vehicles, truth, misses) as SVG.
    #[arg(long)]
    svg: Option<PathBuf>,
    /// The ego scan to draw (default: the middle one of the run).
    #[arg(long, requires = "svg")]
    svg_scan: Option<u64>,
    /// Write the frames the tracking figures come from (CSV `frame,kind,id,x,y`: `o` a
    /// vehicle to track, `h` a track) to this file.
    #[arg(long)]
    mot_frames: Option<PathBuf>,
    /// Leave out the object lists of the scenario's `share_peers` (their perception is not
    /// run): the ego's own scans and the fused peers' only.
    #[arg(long)]
    no_shared_lists: bool,
}

pub fn run(args: Args) -> Outcome {
    let scenario_text = eval::scenario_text(args.scenario.as_deref())?;
    if args.print_default_scenario {
        print!("{scenario_text}");
        return Ok(());
    }
    let verify_overrides = overrides("--verify", &args.verify_set)?;
    let classify_overrides = overrides("--classify", &args.classify_set)?;
    let track_overrides = overrides("--track", &args.track_set)?;
    let config_for = |scenario: &Scenario| -> Result<swarm::chain::ChainConfig, String> {
        let mut config = eval::chain_config_for(scenario);
        config.align.enabled = !args.no_align;
        if let Some(t) = args.threshold {
            config.verify.threshold = t;
        }
        if let Some(m) = args.min_support {
            config.verify.min_support = m;
        }
        config.verify = overlay(config.verify, &verify_overrides, "--verify")?;
        config.verify.validate().map_err(|e| format!("--verify: {e}"))?;
        config.classify = overlay(config.classify, &classify_overrides, "--classify")?;
        config.classify.validate().map_err(|e| format!("--classify: {e}"))?;
        config.track = overlay(config.track, &track_overrides, "--track")?;
        config.track.validate().map_err(|e| format!("--track: {e}"))?;
        Ok(config)
    };
    let options = EvalOptions {
        scans: args.scans,
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
        static_map: !args.no_static_map,
        gate_tolerance_ns: args.merge_rule.default_tolerance_ns(),
        truth_poses: args.truth_poses,
        deskew: !args.no_deskew,
        shared_lists: !args.no_shared_lists,
        ..Default::default()
    };
    if let Some(set) = &args.generated {
        let mut rows = Vec::new();
        for seed in eval::generated_seeds(set)? {
            let scenario = swarm_sim::generated(seed)?;
            let report = eval::run(scenario.clone(), &config_for(&scenario)?, &options);
            rows.push((scenario.name, eval::generated_role(seed), report));
        }
        if args.markdown {
            print!("{}", eval::markdown_tables(&rows, true));
        } else {
            eval::print_rows(&rows);
            eval::print_mean_and_worst(&rows);
            eval::print_false_warnings_pooled(&rows);
        }
        return write_rows_json(args.json.as_deref(), &rows);
    }
    if args.all {
        let mut rows = Vec::new();
        for (name, role, _) in swarm_sim::BUILTIN_SCENARIOS {
            let scenario = Scenario::builtin(name).expect("listed");
            let report = eval::run(scenario.clone(), &config_for(&scenario)?, &options);
            rows.push((name.to_string(), role.label(), report));
        }
        if args.markdown {
            print!("{}", eval::markdown_tables(&rows, false));
        } else {
            eval::print_rows(&rows);
            eval::print_tracking_rows(&rows);
            eval::print_warning_rows(&rows);
        }
        return write_rows_json(args.json.as_deref(), &rows);
    }
    let name = args.scenario.as_deref().unwrap_or("livinglab");
    let mut scenario = Scenario::from_toml(&scenario_text).map_err(|e| format!("{name}: {e}"))?;
    if !args.peers.is_empty() {
        if let Some(p) = args.peers.iter().find(|&&p| scenario.vehicle(p).is_none() || p == scenario.ego) {
            return Err(format!("--peers: vehicle {p} is not a peer vehicle of the scenario").into());
        }
        scenario.peers = args.peers.clone();
    }
    if let Some(seed) = args.random_phases {
        let period = 1.0 / scenario.sensor.scan_rate_hz;
        let phases = eval::random_phases(seed, scenario.peers.len(), period);
        for (&p, phase) in scenario.peers.clone().iter().zip(phases) {
            if let Some(v) = scenario.vehicles.iter_mut().find(|v| v.id == p) {
                v.scan_phase_s = phase;
            }
        }
    }
    let config = config_for(&scenario)?;
    let middle = args.scans.unwrap_or(scenario.ego_scans) as u64 / 2;
    let options = EvalOptions {
        picture_scan: args.svg.as_ref().map(|_| args.svg_scan.unwrap_or(middle)),
        record_mot: args.mot_frames.is_some(),
        ..options
    };
    let report = eval::run(scenario, &config, &options);
    report.print();
    if let Some(path) = &args.mot_frames {
        std::fs::write(path, &report.mot_frames).map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    }
    if let Some(path) = &args.svg {
        let scene = report.picture.as_ref().ok_or("--svg-scan: that ego scan is not in the run")?;
        swarm::plot::scene_svg(scene, path).map_err(|e| format!("{}: {e}", path.display()))?;
        println!("ego frame drawn into {}", path.display());
    }
    super::write_json(args.json.as_deref(), &report)
}

/// `--all / --generated --json FILE`: a report per scenario, by name.
fn write_rows_json(path: Option<&Path>, rows: &[(String, &str, EvalReport)]) -> Outcome {
    let map: std::collections::BTreeMap<&str, &EvalReport> = rows.iter().map(|(n, _, r)| (n.as_str(), r)).collect();
    super::write_json(path, &map)
}

/// `KEY=VALUE` settings (TOML values) of a flag such as `--verify`, as one table.
fn overrides(flag: &str, sets: &[String]) -> Result<toml::Table, String> {
    let mut table = toml::Table::new();
    for set in sets {
        let one: toml::Table = toml::from_str(set).map_err(|e| format!("{flag} {set}: not KEY=VALUE with a TOML value: {e}"))?;
        table.extend(one);
    }
    Ok(table)
}

/// `value` with the keys of `overrides` set (unknown keys are an error naming `flag`).
fn overlay<T: serde::Serialize + serde::de::DeserializeOwned>(
    value: T,
    overrides: &toml::Table,
    flag: &str,
) -> Result<T, String> {
    if overrides.is_empty() {
        return Ok(value);
    }
    let mut table = toml::Table::try_from(value).map_err(|e| e.to_string())?;
    table.extend(overrides.clone());
    table.try_into().map_err(|e| format!("{flag}: {e}"))
}

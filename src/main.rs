//! `swarm`: the command of the swarm runtime.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use swarm::chain::ChainConfig;
use swarm::eval::{self, EvalOptions};
use swarm_sensor_model::BeamModel;
use swarm_sim::Scenario;

#[derive(Parser)]
#[command(name = "swarm", version, about = "Collaborative detection of transport vehicles from 2D laser scans")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scenario through the whole chain in one process and print the seed §4 figures.
    Eval {
        /// Scenario file (TOML); default: the built-in LivingLab scenario.
        #[arg(long)]
        scenario: Option<PathBuf>,
        /// Write the report as JSON to this file.
        #[arg(long)]
        json: Option<PathBuf>,
        /// Ego scans to run (default: the scenario's `ego_scans`).
        #[arg(long)]
        scans: Option<usize>,
        /// Print the built-in scenario and exit.
        #[arg(long)]
        print_default_scenario: bool,
        /// Identity feature a verified vehicle needs (default 0.7).
        #[arg(long)]
        threshold: Option<f64>,
        /// Supporting beams a verified vehicle needs (default 5).
        #[arg(long)]
        min_support: Option<f64>,
    },
    /// Learn beam-model parameters (EM) from readings at known distances; prints them as TOML.
    Calibrate {
        /// Readings: one `z` or `z z_true` per line (m).
        #[arg(long)]
        readings: PathBuf,
        /// True range of single-column readings (m).
        #[arg(long)]
        distance: Option<f64>,
        /// Maximum range of the sensor (m).
        #[arg(long, default_value_t = 30.0)]
        range_max: f64,
    },
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("swarm: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    match cli.command {
        Command::Eval { scenario, json, scans, print_default_scenario, threshold, min_support } => {
            if print_default_scenario {
                print!("{}", swarm_sim::DEFAULT_SCENARIO_TOML);
                return Ok(());
            }
            let scenario = match scenario {
                Some(path) => {
                    let text = std::fs::read_to_string(&path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
                    Scenario::from_toml(&text).map_err(|e| format!("{}: {e}", path.display()))?
                }
                None => Scenario::livinglab(),
            };
            let mut config = ChainConfig::default();
            config.verify.model = scenario.sensor.model;
            if let Some(t) = threshold {
                config.verify.threshold = t;
            }
            if let Some(m) = min_support {
                config.verify.min_support = m;
            }
            let fp = scenario.footprints;
            config.classify.unloaded = swarm_classify::Outline { length: fp.unloaded.length, width: fp.unloaded.width };
            config.classify.loaded = swarm_classify::Outline { length: fp.loaded.length, width: fp.loaded.width };
            let options = EvalOptions { scans, progress: std::io::IsTerminal::is_terminal(&std::io::stderr()), ..Default::default() };
            let report = eval::run(scenario, &config, &options);
            report.print();
            if let Some(path) = json {
                std::fs::write(&path, serde_json::to_string_pretty(&report)?)
                    .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
            }
            Ok(())
        }
        Command::Calibrate { readings, distance, range_max } => {
            let initial = BeamModel { range_max, ..BeamModel::sick_s300() };
            let report = swarm::calibrate::calibrate(&readings, distance, initial)?;
            let m = report.model;
            println!("# {} readings used, {} skipped, {} EM iterations, mean log-likelihood {:.4}", report.readings, report.skipped, report.iterations, report.mean_log_likelihood);
            println!("z_hit = {:.6}\nz_short = {:.6}\nz_max = {:.6}\nz_rand = {:.6}", m.z_hit, m.z_short, m.z_max, m.z_rand);
            println!("sigma_hit = {:.6}\nlambda_short = {:.6}\nrange_max = {}\nmax_range_tolerance = {}", m.sigma_hit, m.lambda_short, m.range_max, m.max_range_tolerance);
            Ok(())
        }
    }
}

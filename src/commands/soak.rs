//! `swarm soak`: random stages killed every few seconds; how fast each is back.

use std::path::PathBuf;

use super::{positive_seconds, Outcome};

/// Kill random stages with SIGKILL every few seconds (and the supervisor at the end); report
/// how fast each was back, detection gaps, resident memory, what was left behind.
#[derive(clap::Args)]
pub struct Args {
    /// Seconds of killing (e.g. 600 for the 10-minute soak).
    #[arg(long, default_value_t = 600.0, value_parser = positive_seconds)]
    duration: f64,
    /// Seconds between kills.
    #[arg(long, default_value_t = 6.0, value_parser = positive_seconds)]
    kill_every: f64,
    /// Seed of the choice of stage.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Vehicle configuration (default: the built-in one).
    #[arg(long)]
    config: Option<PathBuf>,
    /// iceoryx2 prefix of the soaked instance.
    #[arg(long, default_value = "soak_")]
    prefix: String,
    /// Write the report as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
}

pub fn run(args: Args) -> Outcome {
    let options = swarm::soak::SoakOptions {
        prefix: args.prefix,
        duration: std::time::Duration::from_secs_f64(args.duration),
        kill_every: std::time::Duration::from_secs_f64(args.kill_every),
        seed: args.seed,
        config: args.config,
    };
    let report = swarm::soak::run(&options, &std::env::current_exe()?)?;
    report.print();
    super::write_json(args.json.as_deref(), &report)
}

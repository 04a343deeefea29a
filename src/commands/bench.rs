//! `swarm bench`: the process pipeline's end-to-end latency beside the in-process chain.

use std::path::PathBuf;

use super::{positive_seconds, Outcome};

/// Run the process pipeline at the S300 rate and print end-to-end latency percentiles, dropped
/// scans and the in-process chain as the baseline.
#[derive(clap::Args)]
pub struct Args {
    /// Measured seconds (after 3 s of warm-up).
    #[arg(long, default_value_t = 60.0, value_parser = positive_seconds)]
    duration: f64,
    /// Run `stress-ng --cpu 2` alongside.
    #[arg(long)]
    stress: bool,
    /// Vehicle configuration (scheduling policy, priorities, CPUs).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Write the report as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Measure the pipeline a second time with `swarm record` recording every topic.
    #[arg(long)]
    record: bool,
    /// Draw the latency distributions as SVG.
    #[arg(long)]
    plot: Option<PathBuf>,
}

pub fn run(args: Args) -> Outcome {
    let config = match &args.config {
        Some(p) => Some(std::fs::read_to_string(p).map_err(|e| format!("cannot read {}: {e}", p.display()))?),
        None => None,
    };
    let options = swarm::bench::BenchOptions {
        duration: std::time::Duration::from_secs_f64(args.duration),
        stress: args.stress,
        config,
        record: args.record,
    };
    let report = swarm::bench::run(&options)?;
    report.print();
    if let Some(path) = &args.plot {
        report.plot(path).map_err(|e| format!("{}: {e}", path.display()))?;
        println!("latency distribution drawn into {}", path.display());
    }
    super::write_json(args.json.as_deref(), &report)
}

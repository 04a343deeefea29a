//! `swarm fuzz-replay`: saved inputs (e.g. libFuzzer artifacts) through their fuzz target.

use std::path::PathBuf;

use super::Outcome;

/// Run saved inputs (e.g. libFuzzer crash artifacts) through a fuzz target of `swarm::fuzz`, one
/// at a time and timed: a panic shows its backtrace, as the decoder met the input.
#[derive(clap::Args)]
pub struct Args {
    /// The target (one of `swarm::fuzz::TARGETS`, e.g. s300_stream, link_frame, vehicle_toml).
    #[arg(long)]
    target: String,
    /// The inputs.
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
}

pub fn run(args: Args) -> Outcome {
    if !swarm::fuzz::TARGETS.contains(&args.target.as_str()) {
        return Err(format!("--target {}: known targets are {}", args.target, swarm::fuzz::TARGETS.join(", ")).into());
    }
    for path in &args.inputs {
        let data = std::fs::read(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        let start = std::time::Instant::now();
        swarm::fuzz::run(&args.target, &data);
        println!("{}: {} bytes in {:.3} ms, no panic", path.display(), data.len(), start.elapsed().as_secs_f64() * 1e3);
    }
    Ok(())
}

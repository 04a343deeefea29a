//! `swarm export-foxglove`: a recording into MCAP with Foxglove's well-known schemas.

use std::path::PathBuf;

use super::Outcome;

/// Convert a recording (`swarm record`) into MCAP with Foxglove's well-known schemas.
#[derive(clap::Args)]
pub struct Args {
    /// The recording.
    input: PathBuf,
    /// The Foxglove MCAP file to write.
    #[arg(long, short)]
    output: PathBuf,
    /// Vehicle configuration (for the outlines drawn); default: the built-in.
    #[arg(long)]
    config: Option<PathBuf>,
}

pub fn run(args: Args) -> Outcome {
    let cfg = super::load_vehicle_config(args.config.as_deref())?;
    let files = swarm::replay::recording_files(&args.input)?;
    let n = swarm::view::export(&files, &args.output, cfg.classify)?;
    println!("{n} messages written to {}", args.output.display());
    Ok(())
}

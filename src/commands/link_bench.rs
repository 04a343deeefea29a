//! `swarm link-bench`: what the vehicle-to-vehicle link costs.

use std::path::PathBuf;

use super::{positive_seconds, Outcome};

/// What the vehicle-to-vehicle link costs: link age beside plain UDP on the same path (direct
/// and through emulator profiles), bytes per scan and per second, and the ego's CPU per scan
/// with N peers of which 3 are in range.
#[derive(clap::Args)]
pub struct Args {
    /// Measured seconds per run.
    #[arg(long, default_value_t = 30.0, value_parser = positive_seconds)]
    duration: f64,
    /// Emulator profiles for the link-age runs (repeat; default: busy-wlan).
    #[arg(long)]
    profile: Vec<String>,
    /// Roster sizes of the peer runs (comma-separated; empty: none).
    #[arg(long, value_delimiter = ',', default_value = "1,3,5,10,20")]
    peers: Vec<usize>,
    /// Write the report as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

pub fn run(args: Args) -> Outcome {
    let options = swarm::link_bench::LinkBenchOptions {
        duration: std::time::Duration::from_secs_f64(args.duration),
        profiles: if args.profile.is_empty() { vec!["busy-wlan".into()] } else { args.profile },
        peer_counts: args.peers,
    };
    let report = swarm::link_bench::run(&std::env::current_exe()?, &options)?;
    report.print();
    super::write_json(args.json.as_deref(), &report)
}

//! `swarm status`: the stages of a running instance.

use super::Outcome;

/// Show the stages of a running instance: pid, state, restarts, rates, latency, gate counts.
#[derive(clap::Args)]
pub struct Args {
    /// iceoryx2 resource prefix of the instance.
    #[arg(long, default_value = swarm_runtime::DEFAULT_PREFIX)]
    prefix: String,
}

pub fn run(args: Args) -> Outcome {
    swarm::supervisor::print_status(&args.prefix)
}

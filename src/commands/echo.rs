//! `swarm echo`: the messages of one topic of a running instance.

use super::{Outcome, UntilArgs};

/// Print the messages of a topic of a running instance (a summary line each, or JSON lines).
#[derive(clap::Args)]
pub struct Args {
    /// The topic, e.g. `ego/detections` (see `swarm topics`).
    topic: String,
    /// iceoryx2 resource prefix of the instance.
    #[arg(long, default_value = swarm_runtime::DEFAULT_PREFIX)]
    prefix: String,
    /// One JSON object per line.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    until: UntilArgs,
}

pub fn run(args: Args) -> Outcome {
    let signals = swarm::TerminationSignals::block()?;
    swarm::topic_tools::echo(&args.prefix, &args.topic, args.json, args.until.until(), Some(&signals))?;
    Ok(())
}

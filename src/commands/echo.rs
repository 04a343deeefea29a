//! `swarm echo`: the messages of one topic of a running instance.

use super::{positive_seconds, Outcome};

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
    /// Stop after this many messages.
    #[arg(long)]
    count: Option<u64>,
    /// Stop after this many seconds.
    #[arg(long, value_parser = positive_seconds)]
    duration: Option<f64>,
}

pub fn run(args: Args) -> Outcome {
    let signals = swarm::TerminationSignals::block()?;
    let until = swarm::topic_tools::Until { count: args.count, duration: args.duration.map(std::time::Duration::from_secs_f64) };
    swarm::topic_tools::echo(&args.prefix, &args.topic, args.json, until, Some(&signals))?;
    Ok(())
}

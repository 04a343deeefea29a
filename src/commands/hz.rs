//! `swarm hz`: the rate of one topic of a running instance.

use super::{positive_seconds, Outcome};

/// Measure the rate of a topic of a running instance (like `ros2 topic hz`).
#[derive(clap::Args)]
pub struct Args {
    /// The topic.
    topic: String,
    /// iceoryx2 resource prefix of the instance.
    #[arg(long, default_value = swarm_runtime::DEFAULT_PREFIX)]
    prefix: String,
    /// Messages in the statistics window.
    #[arg(long, default_value_t = 100)]
    window: usize,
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
    swarm::topic_tools::hz(&args.prefix, &args.topic, args.window, until, Some(&signals))?;
    Ok(())
}

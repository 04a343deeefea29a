//! `swarm hz`: the rate of one topic of a running instance.

use super::{Outcome, UntilArgs};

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
    #[command(flatten)]
    until: UntilArgs,
}

pub fn run(args: Args) -> Outcome {
    let signals = swarm::TerminationSignals::block()?;
    swarm::topic_tools::hz(&args.prefix, &args.topic, args.window, args.until.until(), Some(&signals))?;
    Ok(())
}

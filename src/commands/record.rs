//! `swarm record`: a running instance's topics into MCAP.

use std::path::PathBuf;

use super::{positive_seconds, Outcome};

/// Record a running instance's topics into MCAP (CDR messages with ros2msg schemas; log time is
/// each message's fleet stamp). Joins read-only: the pipeline never waits for it.
#[derive(clap::Args)]
pub struct Args {
    /// iceoryx2 resource prefix of the instance.
    #[arg(long, default_value = swarm_runtime::DEFAULT_PREFIX)]
    prefix: String,
    /// The MCAP file; with rotation `<stem>_000.mcap`, `<stem>_001.mcap`, … beside it.
    #[arg(long, short)]
    output: PathBuf,
    /// Stop after this many seconds (default: at Ctrl-C or when the instance ends).
    #[arg(long, value_parser = positive_seconds)]
    duration: Option<f64>,
    /// Record only these topics (repeat; a trailing `*` matches a prefix, e.g. `v*`, `status/*`).
    #[arg(long = "topic")]
    topics: Vec<String>,
    /// Start a new file at this size (MB).
    #[arg(long, value_parser = positive_seconds)]
    max_file_mb: Option<f64>,
    /// Start a new file when one spans this many seconds.
    #[arg(long, value_parser = positive_seconds)]
    max_file_s: Option<f64>,
    /// Messages buffered between receiving and writing; beyond, messages are dropped and counted.
    #[arg(long, default_value_t = 256)]
    queue: usize,
    /// Nice value of the recorder (0–19): the pipeline's stages come first on a busy CPU.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(i32).range(0..=19))]
    nice: i32,
}

pub fn run(args: Args) -> Outcome {
    let signals = swarm::TerminationSignals::block()?;
    let options = swarm::record::RecordOptions {
        prefix: args.prefix,
        output: args.output,
        duration: args.duration.map(std::time::Duration::from_secs_f64),
        topics: args.topics,
        max_file_bytes: args.max_file_mb.map(|mb| (mb * 1e6) as u64),
        max_file_duration: args.max_file_s.map(std::time::Duration::from_secs_f64),
        queue: args.queue,
        nice: args.nice,
    };
    swarm::record::record(&options, Some(&signals))?.print();
    Ok(())
}

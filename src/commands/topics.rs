//! `swarm topics`: the topics of a running instance.

use super::{positive_seconds, Outcome};

/// List the topics of a running instance: type, publishers, subscribers, rate.
#[derive(clap::Args)]
pub struct Args {
    /// iceoryx2 resource prefix of the instance.
    #[arg(long, default_value = swarm_runtime::DEFAULT_PREFIX)]
    prefix: String,
    /// Seconds to measure the rates over.
    #[arg(long, value_parser = positive_seconds, default_value_t = 1.0)]
    window: f64,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> Outcome {
    let rows = swarm::topic_tools::topics(&args.prefix, std::time::Duration::from_secs_f64(args.window))?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
    } else {
        swarm::topic_tools::print_topics(&rows);
    }
    Ok(())
}

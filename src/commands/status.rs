//! `swarm status`: the stages of a running instance.

use super::Outcome;

/// Show the stages of a running instance: pid, state, restarts, rates, latency, gate counts.
#[derive(clap::Args)]
pub struct Args {
    /// iceoryx2 resource prefix of the instance.
    #[arg(long, default_value = swarm_runtime::DEFAULT_PREFIX)]
    prefix: String,
    /// Watch for a few seconds and print where each scan's latency goes, stage by stage (the
    /// breakdown of `swarm bench`).
    #[arg(long)]
    latency: bool,
    /// With `--latency`: seconds to watch.
    #[arg(long, default_value_t = 5.0, requires = "latency", value_parser = super::positive_seconds)]
    seconds: f64,
}

pub fn run(args: Args) -> Outcome {
    if args.latency {
        let breakdowns = swarm::latency::watch(&args.prefix, std::time::Duration::from_secs_f64(args.seconds))?;
        if breakdowns.is_empty() {
            return Err("no scan passed every stage while watching".into());
        }
        breakdowns.iter().for_each(|b| b.print());
        return Ok(());
    }
    swarm::supervisor::print_status(&args.prefix)
}

//! `swarm run`: the vehicle, every stage its own process under the supervisor.

use std::path::PathBuf;

use super::{positive_seconds, Outcome};

/// Run the vehicle: every stage its own process, supervised (default: the simulated LivingLab
/// vehicle 0 with two simulated peers).
#[derive(clap::Args)]
pub struct Args {
    /// Vehicle configuration (TOML); default: the built-in simulated vehicle.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Stop by itself after this many seconds.
    #[arg(long, value_parser = positive_seconds)]
    duration: Option<f64>,
    /// iceoryx2 resource prefix (overrides the configuration's).
    #[arg(long)]
    prefix: Option<String>,
    /// Time 0 of the simulated hall (Unix ns) for every simulated or replayed source; default:
    /// when the sources start. Runs given the same epoch, on one computer or several, simulate
    /// the same hall at the same instants (e.g. a ROS 2 driver's scans from one, peers from another).
    #[arg(long)]
    sim_epoch_ns: Option<i64>,
    /// Print the built-in configuration with every key at its default, a comment each, and exit.
    #[arg(long)]
    print_default_config: bool,
}

pub fn run(args: Args) -> Outcome {
    if args.print_default_config {
        print!("{}", swarm::supervisor::config::DEFAULT_VEHICLE_REFERENCE);
        return Ok(());
    }
    swarm_runtime::init_logging();
    let cfg = super::load_vehicle_config(args.config.as_deref())?;
    let options = swarm::supervisor::RunOptions {
        duration: args.duration.map(std::time::Duration::from_secs_f64),
        prefix: args.prefix,
        until_sequence: None,
        sim_epoch_ns: args.sim_epoch_ns,
    };
    swarm::supervisor::run(&cfg, &options)
}

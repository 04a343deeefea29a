//! `swarm install-service`: the runtime as a systemd service on this vehicle computer.

use std::path::PathBuf;

use super::Outcome;

/// Install the runtime as a systemd service on this vehicle computer: binary, configuration,
/// fleet key, unit (restart on failure, CAP_SYS_NICE, journal), README.
#[derive(clap::Args)]
pub struct Args {
    /// Stage everything under this directory instead of / (the unit keeps the final paths).
    #[arg(long, default_value = "/")]
    root: PathBuf,
    /// Vehicle configuration to install as /etc/swarm/vehicle.toml.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Fleet key to install as /etc/swarm/fleet.key.
    #[arg(long)]
    key: Option<PathBuf>,
}

pub fn run(args: Args) -> Outcome {
    let options = swarm::install::InstallOptions { root: args.root, config: args.config, key: args.key };
    for line in swarm::install::install(&std::env::current_exe()?, &options)? {
        println!("{line}");
    }
    Ok(())
}

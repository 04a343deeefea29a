//! `swarm fleet-view`: the fleet-wide picture from the fleet's Zenoh network, in Foxglove.

use std::path::PathBuf;

use super::{positive_seconds, Outcome};

/// Serve the fleet-wide picture to Foxglove: every vehicle's pose, shared tracks and collision
/// warning, from the fleet's Zenoh network (any machine that reaches it).
#[derive(clap::Args)]
pub struct Args {
    /// A configuration with the fleet's `[link]` (fleet name, key file, roster): e.g. one
    /// vehicle's.
    #[arg(long)]
    config: PathBuf,
    /// Zenoh endpoint to connect to (repeatable); default: the configuration's own listen and
    /// connect endpoints.
    #[arg(long)]
    connect: Vec<String>,
    /// Address to serve Foxglove on (port 0: any free port; the bound one is printed).
    #[arg(long, default_value = "127.0.0.1:8766")]
    listen: String,
    /// Stop after this many seconds.
    #[arg(long, value_parser = positive_seconds)]
    duration: Option<f64>,
    /// Write what was seen (per vehicle) to this JSON file at the end.
    #[arg(long)]
    json: Option<PathBuf>,
}

pub fn run(args: Args) -> Outcome {
    let cfg = super::load_vehicle_config(Some(&args.config))?;
    let (host, port) = super::host_port(&args.listen)?;
    let end = args.duration.map(|d| std::time::Instant::now() + std::time::Duration::from_secs_f64(d));
    let options = swarm::fleet_view::FleetViewOptions {
        connect: args.connect,
        host: host.to_string(),
        port,
        end,
        max_speed: cfg.track.max_speed,
    };
    let signals = swarm::TerminationSignals::block()?;
    let picture = swarm::fleet_view::run(&cfg, options, &signals)?;
    super::write_json(args.json.as_deref(), &picture)
}

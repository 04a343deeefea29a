//! `swarm view`: a running instance served live to Foxglove.

use std::io::Write;
use std::path::PathBuf;

use super::{positive_seconds, Outcome};

/// Serve a running instance live to Foxglove (WebSocket protocol, well-known schemas, map
/// frame): scans, transforms, points, lines, candidates, verified vehicles, status as JSON.
#[derive(clap::Args)]
pub struct Args {
    /// iceoryx2 resource prefix of the instance.
    #[arg(long, default_value = swarm_runtime::DEFAULT_PREFIX)]
    prefix: String,
    /// Address to serve on (port 0: any free port; the bound one is printed).
    #[arg(long, default_value = "127.0.0.1:8765")]
    listen: String,
    /// Stop after this many seconds.
    #[arg(long, value_parser = positive_seconds)]
    duration: Option<f64>,
    /// Vehicle configuration (for the outlines drawn); default: the built-in.
    #[arg(long)]
    config: Option<PathBuf>,
}

pub fn run(args: Args) -> Outcome {
    let cfg = super::load_vehicle_config(args.config.as_deref())?;
    let (host, port) = super::host_port(&args.listen)?;
    let signals = swarm::TerminationSignals::block()?;
    let end = args.duration.map(|d| std::time::Instant::now() + std::time::Duration::from_secs_f64(d));
    let sent = swarm::view::serve(&args.prefix, host, port, cfg.classify, end, Some(&signals), |port| {
        println!("foxglove: ws://{host}:{port} (Foxglove: Open connection → Foxglove WebSocket)");
    })?;
    // stdout may be gone (a pipe whose reader ended): the summary is not worth a failure.
    let _ = writeln!(std::io::stdout(), "{sent} messages served");
    Ok(())
}

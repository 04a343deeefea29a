//! `swarm router`: a Zenoh router for a fleet in infrastructure mode.

use zenoh::Wait;

use super::Outcome;

/// A Zenoh router for the fleet's link in infrastructure mode (`[link] mode = "client"`): the
/// vehicles connect to it instead of to each other. Run two or more, each connecting to the
/// others, and list them all in every vehicle's `connect`: when one dies, its vehicles move to
/// the next. Frames stay signed end to end; a router forwards them and cannot forge them.
#[derive(clap::Args)]
pub struct Args {
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447`.
    #[arg(long, required = true, num_args = 1..)]
    listen: Vec<String>,
    /// The other routers of the fleet, e.g. `tcp/10.0.0.2:7447`.
    #[arg(long, num_args = 1..)]
    connect: Vec<String>,
}

pub fn run(args: Args) -> Outcome {
    swarm_runtime::init_logging();
    for e in args.listen.iter().chain(&args.connect) {
        if !e.starts_with("tcp/") && !e.starts_with("udp/") {
            return Err(format!("endpoint {e:?}: tcp/HOST:PORT or udp/HOST:PORT").into());
        }
    }
    let signals = swarm::TerminationSignals::block()?;
    let mut config = zenoh::Config::default();
    for (k, v) in swarm_link::config::router_zenoh_json5(&args.listen, &args.connect) {
        config.insert_json5(k, &v).map_err(|e| format!("zenoh config {k} = {v}: {e}"))?;
    }
    let session = zenoh::open(config).wait().map_err(|e| format!("zenoh router: {e}"))?;
    eprintln!("zenoh router {} on {:?}, joining {:?}", session.zid(), args.listen, args.connect);
    signals.wait()?;
    session.close().wait().map_err(|e| format!("zenoh router: {e}"))?;
    Ok(())
}

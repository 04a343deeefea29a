//! `swarm netem`: the link emulator (a UDP proxy standing in for sch_netem).

use super::{LinkModel, Outcome};

/// The link emulator: a UDP proxy that delays and drops datagrams per direction (sch_netem
/// stand-in) until SIGINT/SIGTERM.
#[derive(clap::Args)]
pub struct Args {
    /// Address clients send to.
    #[arg(long)]
    listen: std::net::SocketAddr,
    /// Where datagrams go.
    #[arg(long)]
    upstream: std::net::SocketAddr,
    #[command(flatten)]
    link: LinkModel,
    /// Seed of the delay draws.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Deliver each direction in order (a delayed datagram holds back the ones behind it, as a
    /// WLAN's MAC retries do) instead of letting later ones overtake.
    #[arg(long)]
    in_order: bool,
}

/// A built-in emulator profile by name.
pub fn named_profile(name: &str) -> Result<swarm_netem::Profile, String> {
    swarm_netem::Profile::named(name)
        .ok_or_else(|| format!("unknown profile {name:?}; known: {}", swarm_netem::Profile::NAMES.join(", ")))
}

pub fn run(args: Args) -> Outcome {
    let mut p = match (args.link.profile, args.link.up, args.link.down) {
        (Some(name), _, _) => named_profile(&name)?,
        (None, Some(up), Some(down)) => {
            swarm_netem::Profile { up: swarm_netem::Link::parse(&up)?, down: swarm_netem::Link::parse(&down)? }
        }
        _ => return Err("give --profile or both --up and --down".into()),
    };
    p.up.in_order = args.in_order;
    p.down.in_order = args.in_order;
    let signals = swarm::TerminationSignals::block()?;
    let proxy = swarm_netem::Proxy::start(args.listen, args.upstream, p, args.seed)?;
    eprintln!("emulating {p:?} on {} → {}", proxy.front_addr(), args.upstream);
    signals.wait()?;
    let c = proxy.counters();
    let get = |a: &std::sync::atomic::AtomicU64| a.load(std::sync::atomic::Ordering::Relaxed);
    eprintln!(
        "up: forwarded {} lost {}; down: forwarded {} lost {}",
        get(&c.up_forwarded),
        get(&c.up_lost),
        get(&c.down_forwarded),
        get(&c.down_lost)
    );
    proxy.stop()?;
    Ok(())
}

//! `swarm clock-serve`: fleet time served (NTPv4 server role).

use super::Outcome;

/// Serve fleet time (NTPv4 server role) on an address until SIGINT/SIGTERM.
#[derive(clap::Args)]
pub struct Args {
    /// Address to listen on.
    #[arg(long, default_value = "127.0.0.1:11230")]
    listen: std::net::SocketAddr,
    /// Testing: step the served time by `--step-ms` this many seconds after start.
    #[arg(long, requires = "step_ms")]
    step_after_s: Option<f64>,
    /// Testing: size of the step (ms).
    #[arg(long)]
    step_ms: Option<f64>,
}

pub fn run(args: Args) -> Outcome {
    let mut clock = swarm_clock::soft_clock::SoftClock::HOST;
    if let (Some(after), Some(ms)) = (args.step_after_s, args.step_ms) {
        let at = swarm_clock::soft_clock::host_now_ns() + (after * 1e9) as i64;
        clock.step = Some((at, (ms * 1e6) as i64));
    }
    let signals = swarm::TerminationSignals::block()?;
    let server = swarm_clock::service::ServerThread::start(args.listen, clock)?;
    eprintln!("serving fleet time on {}", server.addr());
    signals.wait()?;
    let c = server.stop()?;
    eprintln!(
        "replied {}, dropped {} (truncated {}, malformed {}, wrong mode {})",
        c.replied,
        c.dropped(),
        c.truncated,
        c.malformed,
        c.wrong_mode
    );
    Ok(())
}

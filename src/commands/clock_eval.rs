//! `swarm clock-eval`: clock synchronisation measured through the link emulator.

use std::path::PathBuf;

use super::Outcome;

/// Measure clock synchronisation: a master and a client with a simulated vehicle clock (known
/// offset and drift) through the link emulator; prints |error| statistics per filter.
#[derive(clap::Args)]
pub struct Args {
    /// ideal, normal-5-3, busy-wlan, asym-bursty or asym-mirror; repeat for several; default: all.
    #[arg(long)]
    profile: Vec<String>,
    /// Write `{profile: {filter: {max_ms, …, bound_coverage}}}` to this file.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Samples measured per profile, after the warm-up.
    #[arg(long, default_value_t = 600)]
    samples: usize,
    /// Samples before measuring (the fit needs ~20 s of history to settle).
    #[arg(long, default_value_t = 400)]
    warmup: usize,
    /// Poll interval (ms).
    #[arg(long, default_value_t = 50.0)]
    poll_ms: f64,
    /// Emulator seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// A master already running elsewhere (it must serve this host's clock), instead of one
    /// started here.
    #[arg(long)]
    server: Option<std::net::SocketAddr>,
    /// Also run chronyd (-x) as a client through the same emulator and report it beside ours.
    #[arg(long)]
    chrony: bool,
    /// A profile of your own, measured after the named ones: client → server model (syntax of
    /// `swarm netem --up`).
    #[arg(long, requires = "down")]
    up: Option<String>,
    /// Server → client model of that profile.
    #[arg(long, requires = "up")]
    down: Option<String>,
}

pub fn run(args: Args) -> Outcome {
    let custom = match (&args.up, &args.down) {
        (Some(u), Some(d)) => Some((
            format!("up {u} down {d}"),
            swarm_netem::Profile { up: swarm_netem::Link::parse(u)?, down: swarm_netem::Link::parse(d)? },
        )),
        _ => None,
    };
    let names: Vec<String> = if args.profile.is_empty() && custom.is_none() {
        swarm_netem::Profile::NAMES.iter().map(|s| s.to_string()).collect()
    } else {
        args.profile
    };
    let opts = swarm::clock_eval::ClockEvalOptions {
        samples: args.samples,
        warmup: args.warmup,
        poll_interval: std::time::Duration::from_secs_f64(args.poll_ms / 1e3),
        seed: args.seed,
        server: args.server,
        chrony: args.chrony,
        ..Default::default()
    };
    let mut profiles = Vec::new();
    for name in names {
        let p = super::netem::named_profile(&name)?;
        profiles.push((name, p));
    }
    profiles.extend(custom);
    let mut reports = std::collections::BTreeMap::new();
    for (name, p) in &profiles {
        let r = swarm::clock_eval::run_profile(name, *p, &opts)?;
        print!("{}", swarm::clock_eval::render(name, &r, &opts));
        reports.insert(name.clone(), r.filters);
    }
    super::write_json(args.json.as_deref(), &reports)
}

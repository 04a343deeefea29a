//! The `swarm` binary's subcommands: one module each, with its `Args` (clap derive) and `run`.
//! The work itself lives in the library (`swarm::…`) and the service crates; a module here
//! only turns flags into options and prints.

#[cfg(feature = "tools")]
pub mod bench;
pub mod calibrate;
#[cfg(feature = "tools")]
pub mod clock_eval;
pub mod clock_serve;
pub mod echo;
#[cfg(feature = "tools")]
pub mod eval;
pub mod export_foxglove;
#[cfg(feature = "tools")]
pub mod fleet;
pub mod fleet_view;
#[cfg(feature = "tools")]
pub mod fuzz_replay;
pub mod hz;
pub mod install_service;
#[cfg(feature = "tools")]
pub mod link_bench;
pub mod map;
#[cfg(feature = "tools")]
pub mod netem;
pub mod record;
pub mod replay;
pub mod router;
pub mod run;
#[cfg(feature = "tools")]
pub mod soak;
pub mod stage;
pub mod status;
pub mod topics;
pub mod view;

use std::path::Path;

use swarm::supervisor::config::{VehicleConfig, DEFAULT_VEHICLE_TOML};

/// What a subcommand's `run` returns.
pub type Outcome = Result<(), Box<dyn std::error::Error>>;

/// The vehicle configuration in `path`, or the built-in one.
pub fn load_vehicle_config(path: Option<&Path>) -> Result<VehicleConfig, String> {
    let text = match path {
        Some(p) => std::fs::read_to_string(p).map_err(|e| format!("cannot read {}: {e}", p.display()))?,
        None => DEFAULT_VEHICLE_TOML.to_string(),
    };
    VehicleConfig::from_toml(&text)
        .map_err(|e| format!("{}: {e}", path.map_or("built-in configuration".to_string(), |p| p.display().to_string())))
}

/// A `--resolution`: a positive length up to 10 m.
pub fn positive_metres(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 && v <= 10.0 => Ok(v),
        Ok(v) => Err(format!("{v}: must be a positive length up to 10 m")),
        Err(e) => Err(format!("{s:?}: {e}")),
    }
}

/// A `--duration` and the like: a positive, finite number of seconds.
pub fn positive_seconds(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 && v < 1e9 => Ok(v),
        Ok(v) => Err(format!("{v}: must be a positive number of seconds")),
        Err(e) => Err(format!("{s:?}: {e}")),
    }
}

/// `--listen HOST:PORT`.
pub fn host_port(listen: &str) -> Result<(&str, u16), String> {
    let (host, port) = listen.rsplit_once(':').ok_or_else(|| format!("--listen {listen:?}: want HOST:PORT"))?;
    let port = port.parse().map_err(|e| format!("--listen {listen:?}: {e}"))?;
    Ok((host, port))
}

/// When a topic tool stops: after a count of messages, a time, or at Ctrl-C.
#[derive(clap::Args, Debug, Clone)]
pub struct UntilArgs {
    /// Stop after this many messages.
    #[arg(long)]
    pub count: Option<u64>,
    /// Stop after this many seconds.
    #[arg(long, value_parser = positive_seconds)]
    pub duration: Option<f64>,
}

impl UntilArgs {
    /// As the topic tools take it.
    pub fn until(&self) -> swarm::topic_tools::Until {
        swarm::topic_tools::Until { count: self.count, duration: self.duration.map(std::time::Duration::from_secs_f64) }
    }
}

/// Writes `value` as pretty JSON to `path`, if given.
pub fn write_json(path: Option<&Path>, value: &impl serde::Serialize) -> Outcome {
    if let Some(path) = path {
        std::fs::write(path, serde_json::to_string_pretty(value)?)
            .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    }
    Ok(())
}

#[cfg(feature = "tools")]
/// A link emulator's models: a built-in profile, or one model per direction.
#[derive(clap::Args, Debug, Clone)]
pub struct LinkModel {
    /// A built-in profile: ideal, normal-5-3, busy-wlan.
    #[arg(long, conflicts_with_all = ["up", "down"])]
    pub profile: Option<String>,
    /// Client → server model: const:MS, normal:MEAN,STD or bursty:BASE,EXP_MEAN,P,MAX, optionally /loss=P.
    #[arg(long, requires = "down")]
    pub up: Option<String>,
    /// Server → client model (same syntax).
    #[arg(long, requires = "up")]
    pub down: Option<String>,
}

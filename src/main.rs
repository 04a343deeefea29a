//! `swarm`: the command of the swarm runtime. One module per subcommand in `commands/`.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod commands;
use commands::*;

#[derive(Parser)]
#[command(name = "swarm", version, about = "Collaborative detection of transport vehicles from 2D laser scans")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// The subcommands; each one's help is the doc comment of its `Args`.
#[derive(Subcommand)]
enum Command {
    // On the vehicle.
    Run(run::Args),
    Status(status::Args),
    Topics(topics::Args),
    Echo(echo::Args),
    Hz(hz::Args),
    Record(record::Args),
    Replay(replay::Args),
    View(view::Args),
    FleetView(fleet_view::Args),
    ExportFoxglove(export_foxglove::Args),
    Map(map::Args),
    Calibrate(calibrate::Args),
    ClockServe(clock_serve::Args),
    Router(router::Args),
    InstallService(install_service::Args),
    #[command(hide = true)]
    Stage(stage::Args),
    // The developer's tools (feature `tools`).
    #[cfg(feature = "tools")]
    Eval(eval::Args),
    #[cfg(feature = "tools")]
    Bench(bench::Args),
    #[cfg(feature = "tools")]
    Fleet(fleet::Args),
    #[cfg(feature = "tools")]
    LinkBench(link_bench::Args),
    #[cfg(feature = "tools")]
    Soak(soak::Args),
    #[cfg(feature = "tools")]
    ClockEval(clock_eval::Args),
    #[cfg(feature = "tools")]
    Netem(netem::Args),
    #[cfg(feature = "tools")]
    FuzzReplay(fuzz_replay::Args),
}

fn main() -> ExitCode {
    let outcome = match Cli::parse().command {
        Command::Run(a) => run::run(a),
        Command::Status(a) => status::run(a),
        Command::Topics(a) => topics::run(a),
        Command::Echo(a) => echo::run(a),
        Command::Hz(a) => hz::run(a),
        Command::Record(a) => record::run(a),
        Command::Replay(a) => replay::run(a),
        Command::View(a) => view::run(a),
        Command::FleetView(a) => fleet_view::run(a),
        Command::ExportFoxglove(a) => export_foxglove::run(a),
        Command::Map(a) => map::run(a),
        Command::Calibrate(a) => calibrate::run(a),
        Command::ClockServe(a) => clock_serve::run(a),
        Command::Router(a) => router::run(a),
        Command::InstallService(a) => install_service::run(a),
        Command::Stage(a) => stage::run(a),
        #[cfg(feature = "tools")]
        Command::Eval(a) => eval::run(a),
        #[cfg(feature = "tools")]
        Command::Bench(a) => bench::run(a),
        #[cfg(feature = "tools")]
        Command::Fleet(a) => fleet::run(a),
        #[cfg(feature = "tools")]
        Command::LinkBench(a) => link_bench::run(a),
        #[cfg(feature = "tools")]
        Command::Soak(a) => soak::run(a),
        #[cfg(feature = "tools")]
        Command::ClockEval(a) => clock_eval::run(a),
        #[cfg(feature = "tools")]
        Command::Netem(a) => netem::run(a),
        #[cfg(feature = "tools")]
        Command::FuzzReplay(a) => fuzz_replay::run(a),
    };
    match outcome {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("swarm: {e}");
            ExitCode::FAILURE
        }
    }
}

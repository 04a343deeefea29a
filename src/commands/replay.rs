//! `swarm replay`: a recording's scans through a fresh process pipeline or the in-process chain.

use std::io::Write;
use std::path::PathBuf;

use swarm::replay::Pace;
use swarm::supervisor::config::VehicleConfig;
use swarm_record::RecordedScans;

use super::{positive_seconds, Outcome};

/// Replay a recording's scans: through a fresh process pipeline (default), or through the chain
/// in one process (`--in-process`, deterministic).
#[derive(clap::Args)]
pub struct Args {
    /// The recording (`swarm record`).
    file: PathBuf,
    /// Vehicle configuration for the pipeline (ego, parameters, map); default: the built-in.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Playback speed (× recorded pace).
    #[arg(long, value_parser = positive_seconds, default_value_t = 1.0)]
    rate: f64,
    /// As fast as the pipeline takes them: each ego scan once the previous one's detections are
    /// out (in-process: as fast as the chain runs).
    #[arg(long)]
    max: bool,
    /// Run the chain in this process instead of the stage processes.
    #[arg(long)]
    in_process: bool,
    /// Write every detection set as a JSON line to this file (with `--in-process`).
    #[arg(long, requires = "in_process")]
    json: Option<PathBuf>,
    /// iceoryx2 resource prefix of the fresh instance (process pipeline).
    #[arg(long)]
    prefix: Option<String>,
}

pub fn run(args: Args) -> Outcome {
    let cfg = super::load_vehicle_config(args.config.as_deref())?;
    let (files, scans) = swarm::replay::read(&args.file)?;
    for cut in &scans.cuts {
        eprintln!("swarm: note: {cut} (replaying what came before)");
    }
    if args.in_process {
        return in_process(&args, &cfg, &scans);
    }
    swarm_runtime::init_logging();
    let pace = if args.max { Pace::Max } else { Pace::Rate(args.rate) };
    let replay = swarm::replay::replay_config(&cfg, &files, &scans, pace)?;
    // The run ends with the last ego scan's detection set (the stages idle after their last
    // scan), or at the recorded span plus 2 s should that set never come.
    let started = std::time::Instant::now();
    let span = swarm::replay::span_s(&scans);
    let duration = std::time::Duration::from_secs_f64(span / if args.max { 1.0 } else { args.rate } + 2.0);
    let last = swarm::replay::ego_scans(&cfg, &scans)?.last().map(|s| s.header.sequence);
    swarm::supervisor::run(
        &replay,
        &swarm::supervisor::RunOptions { duration: Some(duration), prefix: args.prefix, until_sequence: last, sim_epoch_ns: None },
    )?;
    println!("replayed {span:.1} s of recording in {:.1} s", started.elapsed().as_secs_f64());
    Ok(())
}

fn in_process(args: &Args, cfg: &VehicleConfig, scans: &RecordedScans) -> Outcome {
    let mut sink = match &args.json {
        Some(p) => {
            Some(std::io::BufWriter::new(std::fs::File::create(p).map_err(|e| format!("cannot create {}: {e}", p.display()))?))
        }
        None => None,
    };
    let mut write_error = None;
    let report = swarm::replay::replay_in_process(scans, cfg, (!args.max).then_some(args.rate), |set| {
        if let Some(out) = sink.as_mut() {
            let line = serde_json::to_string(set).expect("a detection set serialises");
            if let Err(e) = writeln!(out, "{line}") {
                write_error.get_or_insert(e);
            }
        }
    })?;
    if let Some(e) = write_error {
        return Err(format!("writing the detections: {e}").into());
    }
    if let Some(mut out) = sink {
        out.flush()?;
    }
    println!(
        "replayed {} ego scans ({:.1} s recorded) in {:.2} s: {:.1}× real time; {} foreign scans merged, \
         {} refused by the gate, {} invalid, {} undecodable; {} vehicles detected",
        report.ego_scans,
        report.recorded_s,
        report.elapsed_s,
        report.speed(),
        report.merged,
        report.gate_refused,
        report.invalid,
        report.undecodable,
        report.detections
    );
    Ok(())
}

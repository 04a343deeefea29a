//! `swarm calibrate`: beam-model parameters learnt from readings at known distances.

use std::path::PathBuf;

use swarm_sensor_model::BeamModel;

use super::Outcome;

/// Learn beam-model parameters (EM) from readings at known distances; prints them as TOML.
#[derive(clap::Args)]
pub struct Args {
    /// Readings: one `z` or `z z_true` per line (m).
    #[arg(long)]
    readings: PathBuf,
    /// True range of single-column readings (m).
    #[arg(long)]
    distance: Option<f64>,
    /// Maximum range of the sensor (m).
    #[arg(long, default_value_t = 30.0)]
    range_max: f64,
}

pub fn run(args: Args) -> Outcome {
    let initial = BeamModel { range_max: args.range_max, ..BeamModel::sick_s300() };
    let report = swarm::calibrate::calibrate(&args.readings, args.distance, initial)?;
    let m = report.model;
    println!(
        "# {} readings used, {} skipped, {} EM iterations, mean log-likelihood {:.4}",
        report.readings, report.skipped, report.iterations, report.mean_log_likelihood
    );
    println!("z_hit = {:.6}\nz_short = {:.6}\nz_max = {:.6}\nz_rand = {:.6}", m.z_hit, m.z_short, m.z_max, m.z_rand);
    println!(
        "sigma_hit = {:.6}\nlambda_short = {:.6}\nrange_max = {}\nmax_range_tolerance = {}",
        m.sigma_hit, m.lambda_short, m.range_max, m.max_range_tolerance
    );
    Ok(())
}

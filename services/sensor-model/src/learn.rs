//! EM learning of the beam-model parameters (Probabilistic Robotics Table 6.2,
//! `learn_intrinsic_parameters`), from readings whose true range is known.
//!
//! Table 6.2 computes the responsibilities without the current mixture weights; we include them,
//! which makes the loop a proper EM step (the likelihood never decreases) and converges faster.

use crate::{BeamModel, HIT, MAX, RAND, SHORT};

/// Options of [`learn`].
#[derive(Debug, Clone, Copy)]
pub struct LearnOptions {
    /// Iteration limit.
    pub max_iterations: usize,
    /// Stop when no parameter changes by more than this (relative).
    pub tolerance: f64,
}

impl Default for LearnOptions {
    fn default() -> Self {
        Self { max_iterations: 500, tolerance: 1e-7 }
    }
}

/// Result of [`learn`].
#[derive(Debug, Clone, Copy)]
pub struct LearnReport {
    /// The fitted model.
    pub model: BeamModel,
    /// Iterations run.
    pub iterations: usize,
    /// Mean log-likelihood per reading under the fitted model.
    pub mean_log_likelihood: f64,
    /// Readings used.
    pub readings: usize,
    /// Readings skipped because they were not finite or negative.
    pub skipped: usize,
}

/// Why learning failed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum LearnError {
    /// Too few usable readings.
    #[error("need at least {needed} usable readings, got {got}")]
    TooFewReadings {
        /// Required.
        needed: usize,
        /// Usable.
        got: usize,
    },
    /// The starting model is not a valid mixture.
    #[error("invalid initial model: {0}")]
    InvalidInitialModel(String),
}

/// Fits the mixture weights, `sigma_hit` and `lambda_short` to `(z, z*)` pairs, starting from
/// `initial` (whose `range_max` and tolerance are kept). Non-finite or negative readings are
/// skipped and counted in the report.
pub fn learn(readings: &[(f64, f64)], initial: BeamModel, options: LearnOptions) -> Result<LearnReport, LearnError> {
    initial.validate().map_err(LearnError::InvalidInitialModel)?;
    let usable = |&(z, zs): &(f64, f64)| z.is_finite() && zs.is_finite() && z >= 0.0 && zs > 0.0;
    let count = readings.iter().filter(|r| usable(r)).count();
    const NEEDED: usize = 20;
    if count < NEEDED {
        return Err(LearnError::TooFewReadings { needed: NEEDED, got: count });
    }
    let mut m = initial;
    let mut iterations = 0;
    for _ in 0..options.max_iterations {
        iterations += 1;
        let weights = [m.z_hit, m.z_short, m.z_max, m.z_rand];
        let mut sum_e = [0.0f64; 4];
        let mut sum_hit_sq = 0.0;
        let mut sum_short_z = 0.0;
        for &(z, z_star) in readings.iter().filter(|r| usable(r)) {
            let c = m.components(z, z_star);
            let weighted = [weights[0] * c[0], weights[1] * c[1], weights[2] * c[2], weights[3] * c[3]];
            let total: f64 = weighted.iter().sum();
            if total <= 0.0 {
                continue;
            }
            let e = weighted.map(|w| w / total);
            for k in 0..4 {
                sum_e[k] += e[k];
            }
            sum_hit_sq += e[HIT] * (z - z_star).powi(2);
            sum_short_z += e[SHORT] * z;
        }
        let n = count as f64;
        let mut next = m;
        next.z_hit = sum_e[HIT] / n;
        next.z_short = sum_e[SHORT] / n;
        next.z_max = sum_e[MAX] / n;
        next.z_rand = sum_e[RAND] / n;
        if sum_e[HIT] > 0.0 {
            // A floor keeps σ from collapsing onto quantised readings.
            next.sigma_hit = (sum_hit_sq / sum_e[HIT]).sqrt().max(1e-5);
        }
        if sum_short_z > 0.0 {
            next.lambda_short = sum_e[SHORT] / sum_short_z;
        }
        let changed = [
            (next.z_hit, m.z_hit),
            (next.z_short, m.z_short),
            (next.z_max, m.z_max),
            (next.z_rand, m.z_rand),
            (next.sigma_hit, m.sigma_hit),
            (next.lambda_short, m.lambda_short),
        ]
        .iter()
        .map(|(a, b)| (a - b).abs() / b.abs().max(1e-9))
        .fold(0.0, f64::max);
        m = next;
        if changed < options.tolerance {
            break;
        }
    }
    let mean_log_likelihood =
        readings.iter().filter(|r| usable(r)).map(|&(z, zs)| m.likelihood(z, zs).max(1e-300).ln()).sum::<f64>() / count as f64;
    Ok(LearnReport { model: m, iterations, mean_log_likelihood, readings: count, skipped: readings.len() - count })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn recovers_the_parameters_used_to_draw_samples() {
        let truth = BeamModel {
            z_hit: 0.8,
            z_short: 0.1,
            z_max: 0.04,
            z_rand: 0.06,
            sigma_hit: 0.02,
            lambda_short: 1.5,
            range_max: 30.0,
            max_range_tolerance: 0.01,
        };
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let readings: Vec<(f64, f64)> = (0..40_000)
            .map(|_| {
                let z_star = rng.random_range(3.0..8.0);
                (truth.sample(z_star, &mut rng), z_star)
            })
            .collect();
        let report = learn(&readings, BeamModel::sick_s300(), LearnOptions::default()).unwrap();
        let m = report.model;
        assert!((m.z_hit - truth.z_hit).abs() < 0.01, "{m:?}");
        assert!((m.z_short - truth.z_short).abs() < 0.01, "{m:?}");
        assert!((m.z_max - truth.z_max).abs() < 0.005, "{m:?}");
        assert!((m.z_rand - truth.z_rand).abs() < 0.01, "{m:?}");
        assert!((m.sigma_hit / truth.sigma_hit - 1.0).abs() < 0.03, "{m:?}");
        assert!((m.lambda_short / truth.lambda_short - 1.0).abs() < 0.10, "{m:?}");
        assert!(report.mean_log_likelihood.is_finite());
    }

    #[test]
    fn bad_readings_are_skipped_and_counted() {
        let mut readings = vec![(1.0, 1.0); 30];
        readings.push((f64::NAN, 1.0));
        readings.push((-1.0, 1.0));
        let report = learn(&readings, BeamModel::sick_s300(), LearnOptions::default()).unwrap();
        assert_eq!(report.skipped, 2);
        assert_eq!(report.readings, 30);
        assert_eq!(
            learn(&[(1.0, 1.0); 3], BeamModel::sick_s300(), LearnOptions::default()).unwrap_err(),
            LearnError::TooFewReadings { needed: 20, got: 3 }
        );
    }
}

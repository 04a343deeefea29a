//! Beam model of a laser range finder (seed §2.2; Thrun, Burgard, Fox, *Probabilistic Robotics* §6.3).
//!
//! `p(z | z*) = z_hit·p_hit + z_short·p_short + z_max·p_max + z_rand·p_rand`, used three ways: the
//! simulator draws readings from it, the detector scores beams with it, and [`learn`] fits its
//! parameters to readings taken at known distances (`swarm calibrate`).
//!
//! This is a library shared by stages, not a stage: it has no process of its own.
#![deny(missing_docs)]

mod learn;

pub use learn::{learn, LearnError, LearnOptions, LearnReport};

use rand::Rng;
use serde::{Deserialize, Serialize};

/// The four-component beam mixture. Weights sum to 1; distances in m.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BeamModel {
    /// Weight of the measurement-noise component around the true range.
    pub z_hit: f64,
    /// Weight of unexpected obstacles in front of the true range.
    pub z_short: f64,
    /// Weight of max-range readings (no return).
    pub z_max: f64,
    /// Weight of uniformly random readings.
    pub z_rand: f64,
    /// Standard deviation of the hit component (m).
    pub sigma_hit: f64,
    /// Rate of the exponential short-reading component (1/m).
    pub lambda_short: f64,
    /// Maximum range of the sensor (m).
    pub range_max: f64,
    /// Readings within this distance of `range_max` count as max-range readings (m); the sensor's
    /// resolution.
    pub max_range_tolerance: f64,
}

impl Default for BeamModel {
    fn default() -> Self {
        Self::sick_s300()
    }
}

/// Index of each component in [`BeamModel::components`].
pub const HIT: usize = 0;
/// Index of the short component.
pub const SHORT: usize = 1;
/// Index of the max-range component.
pub const MAX: usize = 2;
/// Index of the random component.
pub const RAND: usize = 3;

impl BeamModel {
    /// SICK S300 Professional CMS: σ = 0.61 cm as measured in the seed (§2.2, at 1000 mm); range
    /// 30 m, resolution 1 cm. The seed reports only the Gaussian part; the other weights are our
    /// estimate for a safety scanner indoors (clean output: 1 % of readings are not hits).
    pub fn sick_s300() -> Self {
        Self {
            z_hit: 0.99,
            z_short: 0.004,
            z_max: 0.004,
            z_rand: 0.002,
            sigma_hit: 0.0061,
            lambda_short: 1.0,
            range_max: 30.0,
            max_range_tolerance: 0.01,
        }
    }

    /// Checks that the parameters describe a valid mixture.
    pub fn validate(&self) -> Result<(), String> {
        let w = [self.z_hit, self.z_short, self.z_max, self.z_rand];
        if w.iter().any(|x| !x.is_finite() || *x < 0.0) {
            return Err(format!("mixture weights must be finite and ≥ 0, got {w:?}"));
        }
        let sum: f64 = w.iter().sum();
        if (sum - 1.0).abs() > 1e-6 {
            return Err(format!("mixture weights must sum to 1, they sum to {sum}"));
        }
        if !(self.sigma_hit > 0.0 && self.sigma_hit.is_finite()) {
            return Err(format!("sigma_hit must be > 0, got {}", self.sigma_hit));
        }
        if !(self.lambda_short > 0.0 && self.lambda_short.is_finite()) {
            return Err(format!("lambda_short must be > 0, got {}", self.lambda_short));
        }
        if !(self.range_max > 0.0 && self.range_max.is_finite()) {
            return Err(format!("range_max must be > 0, got {}", self.range_max));
        }
        Ok(())
    }

    /// Component densities `[p_hit, p_short, p_max, p_rand]` of reading `z` given true range
    /// `z_star` (unweighted).
    pub fn components(&self, z: f64, z_star: f64) -> [f64; 4] {
        let in_range = (0.0..=self.range_max).contains(&z);
        let p_hit = if in_range && z_star >= 0.0 {
            let s = self.sigma_hit;
            let gauss = (-0.5 * ((z - z_star) / s).powi(2)).exp() / (s * (2.0 * core::f64::consts::PI).sqrt());
            // η normalises the Gaussian truncated to [0, range_max].
            let mass = normal_cdf((self.range_max - z_star) / s) - normal_cdf(-z_star / s);
            if mass > 1e-12 {
                gauss / mass
            } else {
                0.0
            }
        } else {
            0.0
        };
        let p_short = if (0.0..=z_star).contains(&z) && z_star > 0.0 {
            let l = self.lambda_short;
            l * (-l * z).exp() / (1.0 - (-l * z_star).exp())
        } else {
            0.0
        };
        let p_max = if z >= self.range_max - self.max_range_tolerance { 1.0 } else { 0.0 };
        let p_rand = if (0.0..self.range_max).contains(&z) { 1.0 / self.range_max } else { 0.0 };
        [p_hit, p_short, p_max, p_rand]
    }

    /// Mixture density `p(z | z*)`.
    pub fn likelihood(&self, z: f64, z_star: f64) -> f64 {
        let c = self.components(z, z_star);
        self.z_hit * c[HIT] + self.z_short * c[SHORT] + self.z_max * c[MAX] + self.z_rand * c[RAND]
    }

    /// Probability that reading `z` is a hit on the surface at `z_star` rather than a short,
    /// max-range or random reading: the E-step responsibility of the hit component.
    pub fn hit_probability(&self, z: f64, z_star: f64) -> f64 {
        let total = self.likelihood(z, z_star);
        if total > 0.0 {
            self.z_hit * self.components(z, z_star)[HIT] / total
        } else {
            0.0
        }
    }

    /// Draws one reading for true range `z_star`.
    pub fn sample<R: Rng + ?Sized>(&self, z_star: f64, rng: &mut R) -> f64 {
        let u: f64 = rng.random();
        if u < self.z_hit {
            // Truncated normal by rejection: the truncation only matters at the range ends.
            for _ in 0..64 {
                let z = z_star + self.sigma_hit * standard_normal(rng);
                if (0.0..=self.range_max).contains(&z) {
                    return z;
                }
            }
            z_star.clamp(0.0, self.range_max)
        } else if u < self.z_hit + self.z_short {
            // Inverse CDF of the exponential truncated to [0, z*].
            let l = self.lambda_short;
            let v: f64 = rng.random();
            -(1.0 - v * (1.0 - (-l * z_star).exp())).ln() / l
        } else if u < self.z_hit + self.z_short + self.z_max {
            self.range_max
        } else {
            rng.random::<f64>() * self.range_max
        }
    }
}

/// Φ(x), the standard normal CDF.
pub fn normal_cdf(x: f64) -> f64 {
    0.5 * libm::erfc(-x / core::f64::consts::SQRT_2)
}

/// One standard normal draw (Box–Muller); keeps the crate free of a distributions dependency.
pub fn standard_normal<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * core::f64::consts::PI * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn density_integrates_to_one_over_the_continuous_part() {
        let s300 = BeamModel::sick_s300();
        let m = BeamModel { z_max: 0.0, z_hit: 1.0 - s300.z_short - s300.z_rand, ..s300 };
        assert!(m.validate().is_ok());
        let z_star = 4.0;
        let step = 0.0005;
        let mut area = 0.0;
        let mut z = 0.0;
        while z < m.range_max - m.max_range_tolerance {
            area += m.likelihood(z + step / 2.0, z_star) * step;
            z += step;
        }
        assert!((area - 1.0).abs() < 2e-3, "area {area}");
    }

    #[test]
    fn samples_follow_the_mixture() {
        let m = BeamModel::sick_s300();
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let n = 50_000;
        let z_star = 5.0;
        let samples: Vec<f64> = (0..n).map(|_| m.sample(z_star, &mut rng)).collect();
        let hits: Vec<f64> = samples.iter().copied().filter(|z| (z - z_star).abs() < 5.0 * m.sigma_hit).collect();
        let share = hits.len() as f64 / n as f64;
        assert!((share - m.z_hit).abs() < 0.01, "hit share {share}");
        let mean = hits.iter().sum::<f64>() / hits.len() as f64;
        let sd = (hits.iter().map(|z| (z - mean).powi(2)).sum::<f64>() / hits.len() as f64).sqrt();
        assert!((mean - z_star).abs() < 1e-3);
        assert!((sd / m.sigma_hit - 1.0).abs() < 0.03, "sd {sd}");
        let maxes = samples.iter().filter(|z| **z >= m.range_max).count() as f64 / n as f64;
        assert!((maxes - m.z_max).abs() < 0.003);
    }

    #[test]
    fn hit_probability_separates_hits_from_shorts() {
        let m = BeamModel::sick_s300();
        assert!(m.hit_probability(3.001, 3.0) > 0.99);
        assert!(m.hit_probability(1.5, 3.0) < 0.01);
        assert!(m.validate().is_ok());
        assert!(BeamModel { z_hit: 0.5, ..m }.validate().is_err());
    }
}

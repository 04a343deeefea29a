//! Small statistics of the figures the tools print: percentiles and a Poisson bound.

/// Percentile (0–100) of an unsorted sample (sorted in place).
pub fn percentile(values: &mut [f64], p: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    let rank = (p / 100.0 * (values.len() - 1) as f64).round() as usize;
    values[rank.min(values.len() - 1)]
}

/// The 95 % upper confidence bound of a Poisson mean after `n` events (exact: the chi-squared
/// quantile with 2n + 2 degrees of freedom over two, by bisection on the Poisson tail).
pub fn poisson_upper_95(n: u64) -> f64 {
    // P(X ≤ n | μ) = 0.05.
    let tail = |mu: f64| {
        let (mut term, mut sum) = ((-mu).exp(), 0.0);
        for k in 0..=n {
            if k > 0 {
                term *= mu / k as f64;
            }
            sum += term;
        }
        sum
    };
    let (mut lo, mut hi) = (0.0, 10.0 + 3.0 * n as f64);
    for _ in 0..100 {
        let mid = 0.5 * (lo + hi);
        if tail(mid) > 0.05 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

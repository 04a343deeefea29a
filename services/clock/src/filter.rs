//! Estimators of `fleet − local` from [`Exchange`]s.
//!
//! - [`Ema`]: the seed's exponential smoothing of the raw offset (§2.1). Under asymmetric load it
//!   converges to half the mean up/down asymmetry — a permanent bias — and lags a drifting clock.
//! - [`MinDelayFilter`]: RFC 5905 §10's idea — of the last `window` samples keep the one with the
//!   smallest round trip (both directions near their floor, so the least asymmetry) — plus a
//!   least-squares frequency (drift) estimate over the selected samples of a longer history, and an
//!   error bound: the fit's weighted mean δ/2, the drift's uncertainty over the time since, and
//!   `max_drift_ppm` × time without samples (holdover). A master step is followed once
//!   `step_confirm` consecutive samples disagree with the estimate by more than `step_threshold_ns`.
//!
//!   The offset itself comes from the two one-way floors: over the last `history` exchanges,
//!   `t2 − t1 = c + up` and `t4 − t3 = down − c` (drift removed with the fit's frequency), and
//!   `c = (min(t2 − t1) − min(t4 − t3)) / 2`. Each direction finds its floor in its own best
//!   exchange, so the queueing that the single min-δ exchange still carries in its busier
//!   direction drops out; what is left is half the difference of the two floors, which no
//!   two-way method can see. (chrony instead corrects offsets along an offset–delay regression
//!   slope; that removes the quiet direction's mean jitter as well, which helps when the busier
//!   direction also has the higher floor and doubles the error when it has the lower one.)

use std::collections::VecDeque;

use crate::Exchange;

/// Exponential smoothing of the offset: `x ← x + γ (θ − x)`.
///
/// The seed publishes no error bound for it; we give it the one its inputs imply: each θ was
/// within δ/2 of the truth when taken, so the average is within the same average of δ/2 — plus
/// the drift over the average's age, at `max_drift_ppm`.
#[derive(Debug, Clone, Copy)]
pub struct Ema {
    gamma: f64,
    max_drift_ppm: f64,
    value: Option<(f64, f64, f64)>, // offset, half-delay, local instant — each smoothed
}

impl Ema {
    /// A filter with smoothing factor `gamma` (0 < γ ≤ 1) and the bound's drift allowance.
    pub fn new(gamma: f64, max_drift_ppm: f64) -> Self {
        Self { gamma: gamma.clamp(1e-9, 1.0), max_drift_ppm, value: None }
    }

    /// Adds a sample; returns the smoothed offset (ns).
    pub fn add(&mut self, e: &Exchange) -> i64 {
        let x = (e.offset_ns() as f64, e.bound_ns() as f64, e.t4 as f64);
        let v = match self.value {
            None => x,
            Some(v) => (v.0 + self.gamma * (x.0 - v.0), v.1 + self.gamma * (x.1 - v.1), v.2 + self.gamma * (x.2 - v.2)),
        };
        self.value = Some(v);
        v.0 as i64
    }

    /// The error bound of the smoothed offset at local instant `local_ns` (ns).
    pub fn bound_ns(&self, local_ns: i64) -> i64 {
        self.value
            .map_or(i64::MAX, |(_, half_delay, t)| (half_delay + self.max_drift_ppm * 1e-6 * (local_ns as f64 - t).abs()) as i64)
    }
}

/// Synchronisation state, as published in `ClockState`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    /// No sample yet.
    Unsynchronised,
    /// Fewer samples than the window.
    Synchronising,
    /// Tracking.
    Synchronised,
    /// No sample for longer than `holdover_after_ns`: extrapolating.
    Holdover,
}

/// Parameters of [`MinDelayFilter`].
#[derive(Debug, Clone, Copy)]
pub struct FilterConfig {
    /// Samples compared for the minimum delay (RFC 5905: 8).
    pub window: usize,
    /// Selected samples kept for the drift fit.
    pub history: usize,
    /// Without samples for this long the status is holdover (ns).
    pub holdover_after_ns: i64,
    /// Largest frequency error assumed for the bound while extrapolating (ppm).
    pub max_drift_ppm: f64,
    /// A sample this far from the estimate counts towards a step (ns).
    pub step_threshold_ns: i64,
    /// Consecutive such samples that make a step.
    pub step_confirm: usize,
}

impl Default for FilterConfig {
    fn default() -> Self {
        Self {
            window: 8,
            history: 256,
            holdover_after_ns: 2_000_000_000,
            max_drift_ppm: 100.0,
            step_threshold_ns: 20_000_000,
            step_confirm: 4,
        }
    }
}

/// The estimate at one local instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// fleet − local (ns) at `local_ns`.
    pub offset_ns: i64,
    /// The local instant (ns).
    pub local_ns: i64,
    /// Frequency error: fleet advances `1 + drift_ppb·1e-9` times as fast as local.
    pub drift_ppb: f64,
    /// The true offset lies within `offset_ns ± error_bound_ns`.
    pub error_bound_ns: i64,
    /// State.
    pub status: Status,
}

#[derive(Debug, Clone, Copy)]
struct Sample {
    local: i64,
    offset: i64,
    delay: i64,
}

/// Minimum-delay clock filter with drift estimation and holdover.
#[derive(Debug, Clone)]
pub struct MinDelayFilter {
    config: FilterConfig,
    window: VecDeque<Sample>,
    /// The last `history` exchanges, for the one-way floors.
    recent: VecDeque<Sample>,
    selected: VecDeque<Sample>,
    last_sample_local: Option<i64>,
    disagreements: usize,
    steps: u64,
}

impl MinDelayFilter {
    /// An empty filter.
    pub fn new(config: FilterConfig) -> Self {
        Self {
            config,
            window: VecDeque::with_capacity(config.window + 1),
            recent: VecDeque::with_capacity(config.history + 1),
            selected: VecDeque::with_capacity(config.history + 1),
            last_sample_local: None,
            disagreements: 0,
            steps: 0,
        }
    }

    /// Steps of the master followed so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Adds one exchange (its `t4` is the local instant of the sample).
    pub fn add(&mut self, e: &Exchange) {
        let s = Sample { local: e.t4, offset: e.offset_ns(), delay: e.delay_ns().max(0) };
        if let Some(est) = self.estimate_opt(e.t4) {
            let tol = self.config.step_threshold_ns + s.delay / 2;
            if (s.offset - est.offset_ns).abs() > tol {
                self.disagreements += 1;
                if self.disagreements < self.config.step_confirm {
                    self.last_sample_local = Some(e.t4);
                    return; // an outlier until confirmed
                }
                // The master stepped: start over from the new samples.
                self.window.clear();
                self.recent.clear();
                self.selected.clear();
                self.steps += 1;
            }
            self.disagreements = 0;
        }
        self.last_sample_local = Some(e.t4);
        if self.window.len() == self.config.window {
            self.window.pop_front();
        }
        self.window.push_back(s);
        if self.recent.len() == self.config.history {
            self.recent.pop_front();
        }
        self.recent.push_back(s);
        let best = *self.window.iter().min_by_key(|w| w.delay).expect("not empty");
        if self.selected.back().is_none_or(|b| b.local != best.local) {
            if self.selected.len() == self.config.history {
                self.selected.pop_front();
            }
            self.selected.push_back(best);
        }
    }

    /// The estimate at local instant `local_ns`.
    pub fn estimate(&self, local_ns: i64) -> Estimate {
        self.estimate_opt(local_ns).unwrap_or(Estimate {
            offset_ns: 0,
            local_ns,
            drift_ppb: 0.0,
            error_bound_ns: i64::MAX,
            status: Status::Unsynchronised,
        })
    }

    fn estimate_opt(&self, local_ns: i64) -> Option<Estimate> {
        let last = *self.selected.back()?;
        let fit = self.fit();
        let dt = (local_ns - fit.t_mean) as f64;
        let offset = self.floor_offset(fit.slope, local_ns).unwrap_or(fit.offset_mean + fit.slope * dt);
        let since_sample = local_ns - self.last_sample_local.unwrap_or(last.local);
        let status = if self.window.len() < self.config.window {
            Status::Synchronising
        } else if since_sample > self.config.holdover_after_ns {
            Status::Holdover
        } else {
            Status::Synchronised
        };
        // The fit is a weighted average of samples each within δᵢ/2 of the truth, so it is within
        // the same weighted average of δᵢ/2 (not the smallest δ/2: when all of a round trip is
        // spent in one direction every sample is off by its own δ/2); plus the fit's own
        // uncertainty, and an assumed worst-case frequency error for the time without samples.
        let bound = fit.half_delay_mean
            + 3.0 * (fit.offset_sigma + fit.slope_sigma * dt.abs())
            + self.config.max_drift_ppm * 1e-6 * since_sample.max(0) as f64
            + 20_000.0; // timestamping noise floor: 20 µs
        Some(Estimate { offset_ns: offset as i64, local_ns, drift_ppb: fit.slope * 1e9, error_bound_ns: bound as i64, status })
    }

    /// Three standard deviations of the fitted drift (ppb): how fast an extrapolation of the
    /// fit may drift off, were the clock's frequency to stay as it was. Without a fit: the
    /// configured worst case.
    pub fn drift_uncertainty_ppb(&self) -> f64 {
        if self.selected.is_empty() {
            return self.config.max_drift_ppm * 1e3;
        }
        3.0 * self.fit().slope_sigma * 1e9
    }

    /// `c` at `local_ns` from the one-way floors of the recent exchanges, drift `slope` removed.
    fn floor_offset(&self, slope: f64, local_ns: i64) -> Option<f64> {
        let (mut up_floor, mut down_floor) = (f64::INFINITY, f64::INFINITY);
        for s in &self.recent {
            // Both referred to `local_ns`: c(local) = c(s.local) + slope · (local − s.local).
            let drift = slope * (local_ns - s.local) as f64;
            let half = s.delay as f64 / 2.0;
            up_floor = up_floor.min(s.offset as f64 + half + drift);
            down_floor = down_floor.min(half - s.offset as f64 - drift);
        }
        up_floor.is_finite().then(|| (up_floor - down_floor) / 2.0)
    }

    /// Weighted least-squares line through the selected samples' offsets over local time;
    /// weight 1/δ², so samples whose round trip was near the floor dominate.
    fn fit(&self) -> Fit {
        let n = self.selected.len();
        let t0 = self.selected[0].local;
        let w = |s: &Sample| 1.0 / ((s.delay as f64).max(100_000.0)).powi(2);
        let (mut sw, mut st, mut so, mut sd) = (0.0, 0.0, 0.0, 0.0);
        for s in &self.selected {
            let wi = w(s);
            sw += wi;
            st += wi * (s.local - t0) as f64;
            so += wi * s.offset as f64;
            sd += wi * s.delay as f64 / 2.0;
        }
        let (mt, mo, half_delay_mean) = (st / sw, so / sw, sd / sw);
        let (mut stt, mut sto) = (0.0, 0.0);
        for s in &self.selected {
            let (wi, dt) = (w(s), (s.local - t0) as f64 - mt);
            stt += wi * dt * dt;
            sto += wi * dt * (s.offset as f64 - mo);
        }
        let t_mean = t0 + mt as i64;
        if n < 4 || stt <= 0.0 {
            let sigma = self.config.max_drift_ppm * 1e-6;
            return Fit { t_mean, offset_mean: mo, half_delay_mean, slope: 0.0, offset_sigma: 0.0, slope_sigma: sigma };
        }
        let slope = sto / stt;
        let mut sse = 0.0;
        for s in &self.selected {
            let dt = (s.local - t0) as f64 - mt;
            sse += w(s) * (s.offset as f64 - mo - slope * dt).powi(2);
        }
        let var = sse / (n as f64 - 2.0);
        Fit { t_mean, offset_mean: mo, half_delay_mean, slope, offset_sigma: (var / sw).sqrt(), slope_sigma: (var / stt).sqrt() }
    }
}

struct Fit {
    t_mean: i64,
    offset_mean: f64,
    half_delay_mean: f64,
    slope: f64,
    offset_sigma: f64,
    slope_sigma: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Deterministic pseudo-random numbers in [0, 1).
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self.0.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
        fn exp(&mut self, mean: f64) -> f64 {
            -mean * (1.0 - self.next()).ln()
        }
    }

    /// Delay draws (ns) of one direction.
    type Draw = fn(&mut Lcg) -> f64;

    /// Busy WLAN (seed §3): up 1 ms + exp 4 ms + 5 % bursts ≤ 20 ms.
    fn busy_up(rng: &mut Lcg) -> f64 {
        1e6 + rng.exp(4e6) + if rng.next() < 0.05 { rng.next() * 20e6 } else { 0.0 }
    }
    /// Busy WLAN: down 1 ms + exp 1 ms + 2 % bursts ≤ 10 ms.
    fn busy_down(rng: &mut Lcg) -> f64 {
        1e6 + rng.exp(1e6) + if rng.next() < 0.02 { rng.next() * 10e6 } else { 0.0 }
    }

    /// A vehicle clock 250 ms off with 20 ppm drift, polled at 20 Hz over a busy WLAN, the master
    /// optionally stepping at a sample. Returns the exchange and the true offset at its t4.
    fn busy_wlan(n: usize, step_at: Option<(usize, i64)>) -> Vec<(Exchange, i64)> {
        exchanges(n, step_at, busy_up, busy_down)
    }

    fn exchanges(n: usize, step_at: Option<(usize, i64)>, up: Draw, down: Draw) -> Vec<(Exchange, i64)> {
        let mut rng = Lcg(7);
        let (offset0, drift) = (250e6, 20e-6);
        let mut out = Vec::new();
        let mut master_step = 0.0;
        for k in 0..n {
            if step_at.is_some_and(|(at, _)| k == at) {
                master_step = step_at.unwrap().1 as f64;
            }
            // True time τ; the local clock runs off by offset0 + drift·τ; the master reports
            // τ + its step.
            let tau1 = k as f64 * 50e6;
            let (up, down) = (up(&mut rng), down(&mut rng));
            let local = |tau: f64| tau - (offset0 + drift * tau);
            let server = |tau: f64| tau + master_step;
            let tau2 = tau1 + up;
            let tau3 = tau2 + 100e3;
            let tau4 = tau3 + down;
            let e = Exchange { t1: local(tau1) as i64, t2: server(tau2) as i64, t3: server(tau3) as i64, t4: local(tau4) as i64 };
            let truth = (server(tau4) - local(tau4)) as i64;
            out.push((e, truth));
        }
        out
    }

    /// Median |error| (ns) of `f`'s estimates after a warm-up of 400 samples.
    fn median_error(f: &mut MinDelayFilter, samples: &[(Exchange, i64)]) -> i64 {
        let mut errs = Vec::new();
        for (i, (e, truth)) in samples.iter().enumerate() {
            f.add(e);
            if i >= 400 {
                errs.push((f.estimate(e.t4).offset_ns - truth).abs());
            }
        }
        errs.sort_unstable();
        errs[errs.len() / 2]
    }

    #[test]
    fn one_way_floors_remove_the_busier_directions_queueing() {
        // Equal 1 ms floors, so the truth is reachable; all the jitter on the uplink. The best
        // round trip of a window of 8 still carries ~exp(4 ms)/8 of uplink queueing (≈ 0.25 ms
        // of offset error); the uplink's own floor over the history carries almost none.
        let quiet_down: Draw = |_| 1e6;
        let samples = exchanges(1200, None, busy_up, quiet_down);
        let median = median_error(&mut MinDelayFilter::new(FilterConfig::default()), &samples);
        let min_of_window = {
            let mut errs: Vec<i64> = samples
                .windows(8)
                .skip(400)
                .map(|w| w.iter().min_by_key(|(e, _)| e.delay_ns()).map(|(e, t)| (e.offset_ns() - t).abs()).unwrap())
                .collect();
            errs.sort_unstable();
            errs[errs.len() / 2]
        };
        eprintln!("median |error|: one-way floors {median} ns, best of 8 {min_of_window} ns");
        assert!(median < 60_000, "median error {median} ns");
        assert!(min_of_window > 3 * median, "best-of-8 {min_of_window} ns vs {median} ns");
    }

    #[test]
    fn min_delay_filter_beats_exponential_smoothing_on_a_busy_wlan() {
        let samples = busy_wlan(1200, None);
        let mut f = MinDelayFilter::new(FilterConfig::default());
        let mut ema = Ema::new(0.01, 100.0);
        let (mut worst, mut ema_errs, mut covered, mut counted) = (0i64, Vec::new(), 0, 0);
        for (i, (e, truth)) in samples.iter().enumerate() {
            f.add(e);
            let smoothed = ema.add(e);
            if i < 200 {
                continue; // warm-up
            }
            let est = f.estimate(e.t4);
            let err = (est.offset_ns - truth).abs();
            worst = worst.max(err);
            ema_errs.push((smoothed - truth).abs());
            counted += 1;
            covered += (err <= est.error_bound_ns) as usize;
            assert_eq!(est.status, Status::Synchronised);
        }
        ema_errs.sort_unstable();
        eprintln!(
            "busy WLAN, 1000 samples after warm-up: min-delay max |error| {worst} ns, EMA(0.01) median {} ns max {} ns, bound covers {covered}/{counted}",
            ema_errs[ema_errs.len() / 2],
            ema_errs[ema_errs.len() - 1]
        );
        assert!(worst < 1_000_000, "min-delay filter max error {worst} ns");
        assert!(
            ema_errs[ema_errs.len() / 2] > 1_000_000,
            "EMA is biased by the asymmetry: median {}",
            ema_errs[ema_errs.len() / 2]
        );
        assert!(covered as f64 >= 0.99 * counted as f64, "bound covers {covered} of {counted}");
        // Local runs slow by 20 ppm against fleet: the offset grows by 20 µs per second.
        let drift = f.estimate(samples[1199].0.t4).drift_ppb;
        assert!((drift - 20_000.0).abs() < 5_000.0, "drift {drift} ppb");
    }

    #[test]
    fn holdover_grows_the_bound_and_a_master_step_is_followed() {
        let samples = busy_wlan(600, Some((300, 100_000_000)));
        let mut f = MinDelayFilter::new(FilterConfig::default());
        for (e, _) in &samples[..299] {
            f.add(e);
        }
        let last = samples[298].0.t4;
        let now = f.estimate(last);
        let later = f.estimate(last + 30_000_000_000);
        assert_eq!(later.status, Status::Holdover);
        assert!(later.error_bound_ns > now.error_bound_ns + 2_000_000, "{now:?} → {later:?}");
        // Master steps by 100 ms at sample 300 (t = 15 s); followed within 10 s (200 samples).
        for (e, _) in &samples[299..] {
            f.add(e);
        }
        assert_eq!(f.steps(), 1);
        let (e, truth) = samples[499];
        let err = (f.estimate(e.t4).offset_ns - truth).abs();
        assert!(err < 1_000_000, "{err} ns off 10 s after the step");
        assert_eq!(f.estimate(0).status, Status::Synchronised);
        assert_eq!(MinDelayFilter::new(FilterConfig::default()).estimate(0).status, Status::Unsynchronised);
    }
}

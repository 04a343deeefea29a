//! Collision-warning figures against the simulator's trajectories.
//!
//! Every frame the warning is judged twice with the same [`WarningConfig`]: once as the detect
//! stage judges it (the ego's believed pose and odometry against its tracks) and once on the
//! truth (the ego's true pose and velocity against every other vehicle's, without σ). From
//! those:
//!
//! - a **conflict** is the first frame in which the ego's true outline touches another
//!   vehicle's (simulated vehicles drive through each other; real ones would have stopped). Its
//!   **lead** is how long before it the perceived warning (level warning or protective) had been
//!   raised without a break, holding at least until the ego's stopping time before the touch
//!   (braking on it, the ego would have stood by then); 0 when it was not raised. The warning may name any track: the
//!   vehicle acts on the level.
//! - a **false warning** is an episode of the perceived warning (raised until it falls to none)
//!   with no truth warning within the episode widened by `warning_lead_s` each side: the margin
//!   the warning is designed with, so a warning raised that much earlier or later than the truth's
//!   still counts as the truth's.

use serde::Serialize;
use swarm_schemas::{Pose2, Track, WarningLevel};
use swarm_track::warning::{judge, EgoMotion, WarningConfig};

/// One frame's two judgements.
#[derive(Debug, Clone)]
struct Frame {
    t: f64,
    perceived: bool,
    truth: bool,
    /// The ego's stopping time at its true speed (s).
    stop_s: f64,
    /// Vehicles whose true outline touches the ego's.
    touching: Vec<u32>,
}

/// The warning figures of a run.
#[derive(Debug, Clone, Default, Serialize)]
pub struct WarningReport {
    /// Hours the ego drove in the scored frames.
    pub vehicle_hours: f64,
    /// Conflicts: the ego's true outline touching another's (a touch after a break is another).
    pub conflicts: u64,
    /// Of them, warned before the touch.
    pub warned: u64,
    /// Each conflict's lead (s; 0 when not warned): `[vehicle, lead]`.
    pub leads: Vec<(u32, f64)>,
    /// The shortest lead (s; NaN without conflicts).
    pub lead_min_s: f64,
    /// Episodes of the perceived warning.
    pub episodes: u64,
    /// Episodes of the truth's warning.
    pub truth_episodes: u64,
    /// Perceived episodes with no truth warning near them.
    pub false_warnings: u64,
    /// `false_warnings` per vehicle-hour.
    pub false_per_vehicle_hour: f64,
}

/// Accumulates frames; [`report`](Self::report) scores them.
#[derive(Debug, Clone)]
pub struct WarningAccumulator {
    config: WarningConfig,
    frame_s: f64,
    frames: Vec<Frame>,
    truth_tracks: Vec<Track>,
}

/// A vehicle of the truth, as the warning sees a track: exact, resolved, certain.
#[derive(Debug, Clone, Copy)]
pub struct TruthVehicle {
    /// Id.
    pub id: u32,
    /// Map pose.
    pub pose: Pose2,
    /// Map-frame velocity (m/s).
    pub velocity: (f64, f64),
}

impl WarningAccumulator {
    /// Judges with `config` (outlines filled in); frames last `frame_s` seconds.
    pub fn new(config: WarningConfig, frame_s: f64) -> Self {
        Self { config, frame_s, frames: Vec::new(), truth_tracks: Vec::new() }
    }

    /// The configuration judged with.
    pub fn config(&self) -> &WarningConfig {
        &self.config
    }

    /// One frame at `t` (s): the level the stage published, and the ego's and the others' truth.
    pub fn frame(&mut self, t: f64, perceived: WarningLevel, ego: &EgoMotion, others: &[TruthVehicle]) {
        self.truth_tracks.clear();
        self.truth_tracks.extend(others.iter().map(|o| Track {
            id: o.id,
            heading_resolved: 1,
            pose: o.pose,
            velocity_x: o.velocity.0,
            velocity_y: o.velocity.1,
            existence: 1.0,
            ..Default::default()
        }));
        let (mut truth, mut touching) = (false, Vec::new());
        for track in &self.truth_tracks {
            let j = judge(&self.config, ego, track);
            truth |= j.level != WarningLevel::None;
            if j.time_to_collision_s == Some(0.0) {
                touching.push(track.id);
            }
        }
        let stop_s = self.config.stopping(ego.velocity.0.hypot(ego.velocity.1)).0;
        self.frames.push(Frame { t, perceived: perceived != WarningLevel::None, truth, stop_s, touching });
    }

    /// The figures.
    pub fn report(&self) -> WarningReport {
        let mut r = WarningReport { vehicle_hours: self.frames.len() as f64 * self.frame_s / 3600.0, ..Default::default() };
        let lead_s = self.config.warning_lead_s;
        // Runs of consecutive raised frames (a frame missing from the sequence breaks a run).
        let runs = |raised: fn(&Frame) -> bool| {
            let mut runs: Vec<(usize, usize)> = Vec::new();
            for (i, f) in self.frames.iter().enumerate() {
                if !raised(f) {
                    continue;
                }
                match runs.last_mut() {
                    Some((_, end)) if *end + 1 == i && f.t - self.frames[*end].t < 1.5 * self.frame_s => *end = i,
                    _ => runs.push((i, i)),
                }
            }
            runs
        };
        let perceived = runs(|f| f.perceived);
        let truth = runs(|f| f.truth);
        r.episodes = perceived.len() as u64;
        r.truth_episodes = truth.len() as u64;
        for &(a, b) in &perceived {
            let (from, to) = (self.frames[a].t - lead_s, self.frames[b].t + lead_s);
            let near = truth.iter().any(|&(c, d)| self.frames[c].t <= to && self.frames[d].t >= from);
            r.false_warnings += u64::from(!near);
            if std::env::var_os("SWARM_WARNING_DEBUG").is_some() {
                eprintln!(
                    "warning episode {:.2}–{:.2} s: {}",
                    self.frames[a].t,
                    self.frames[b].t,
                    if near { "the truth's" } else { "false" }
                );
            }
        }
        r.false_per_vehicle_hour = if r.vehicle_hours > 0.0 { r.false_warnings as f64 / r.vehicle_hours } else { 0.0 };
        for (i, f) in self.frames.iter().enumerate() {
            for &id in &f.touching {
                let before = i.checked_sub(1).map(|p| &self.frames[p]);
                let continues = before.is_some_and(|p| p.touching.contains(&id) && f.t - p.t < 1.5 * self.frame_s);
                if continues {
                    continue;
                }
                r.conflicts += 1;
                // The perceived run raised before this frame and holding until the ego, braking
                // on it, would have stood (what it shows later is moot: beams so close to the
                // scanner, outlines about to overlap).
                let run = perceived.iter().find(|&&(a, b)| a < i && self.frames[b].t >= f.t - f.stop_s);
                let lead = run.map_or(0.0, |&(a, _)| f.t - self.frames[a].t);
                r.warned += u64::from(run.is_some());
                r.leads.push((id, lead));
            }
        }
        r.lead_min_s = r.leads.iter().map(|l| l.1).fold(f64::NAN, f64::min);
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> WarningConfig {
        WarningConfig::default().with_outlines(swarm_track::warning::Rectangle { length: 0.7, width: 0.5 })
    }

    /// The ego at x = v·t driving +x at 1 m/s; the other standing at x = 6.
    fn run(perceived_from: Option<f64>, frames: usize) -> WarningReport {
        let mut acc = WarningAccumulator::new(config(), 0.04);
        for k in 0..frames {
            let t = k as f64 * 0.04;
            let ego = EgoMotion { pose: Pose2::new(t, 0.0, 0.0), velocity: (1.0, 0.0) };
            let other = TruthVehicle { id: 7, pose: Pose2::new(6.0, 0.0, 0.0), velocity: (0.0, 0.0) };
            let level = match perceived_from {
                Some(from) if t >= from => WarningLevel::Warning,
                _ => WarningLevel::None,
            };
            acc.frame(t, level, &ego, &[other]);
        }
        acc.report()
    }

    #[test]
    fn a_conflict_warned_three_seconds_ahead_has_that_lead() {
        // The outlines touch when the ego's front (t + 0.35) meets the other's back (5.65).
        let r = run(Some(2.3), 200);
        assert_eq!(r.conflicts, 1);
        assert_eq!(r.warned, 1);
        assert_eq!(r.leads[0].0, 7);
        assert!((r.leads[0].1 - 3.0).abs() < 0.05, "{:?}", r.leads);
        assert_eq!((r.episodes, r.false_warnings), (1, 0));
        assert!(r.truth_episodes >= 1);
    }

    #[test]
    fn an_unwarned_conflict_has_no_lead() {
        let r = run(None, 200);
        assert_eq!((r.conflicts, r.warned), (1, 0));
        assert_eq!(r.lead_min_s, 0.0);
    }

    #[test]
    fn a_warning_with_nothing_near_is_false() {
        let mut acc = WarningAccumulator::new(config(), 0.04);
        for k in 0..500 {
            let t = k as f64 * 0.04;
            let ego = EgoMotion { pose: Pose2::new(0.0, 0.0, 0.0), velocity: (1.0, 0.0) };
            // The other 10 m to the side, driving away: the truth never warns.
            let other = TruthVehicle { id: 3, pose: Pose2::new(0.0, 10.0 + t, 0.0), velocity: (0.0, 1.0) };
            let level =
                if (100..120).contains(&k) || (300..301).contains(&k) { WarningLevel::Warning } else { WarningLevel::None };
            acc.frame(t, level, &ego, &[other]);
        }
        let r = acc.report();
        assert_eq!((r.conflicts, r.truth_episodes, r.episodes, r.false_warnings), (0, 0, 2, 2));
        assert!((r.vehicle_hours - 20.0 / 3600.0).abs() < 1e-9);
        assert!((r.false_per_vehicle_hour - 360.0).abs() < 1e-6);
    }

    #[test]
    fn the_poisson_bound_is_the_textbook_one() {
        // 0 events: −ln 0.05 = 2.996; 1 event: 4.744; 5 events: 10.513.
        for (n, bound) in [(0, 2.9957), (1, 4.7439), (5, 10.5130)] {
            assert!((crate::stats::poisson_upper_95(n) - bound).abs() < 1e-3, "{n}: {}", crate::stats::poisson_upper_95(n));
        }
    }
}

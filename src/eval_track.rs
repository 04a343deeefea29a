//! Tracking figures against the simulator's trajectories: CLEAR MOT (Bernardin and
//! Stiefelhagen 2008: MOTA, MOTP, identity switches, fragmentations), IDF1 (Ristani et al.
//! 2016), velocity error and the share of moving tracks with their heading resolved.
//!
//! Per frame the ground truth is every other vehicle the fused scans saw (the recall's cases);
//! a vehicle in the grid that no scan saw is "don't care": a track on it (coasting through an
//! occlusion, as it should) counts neither way. A track and a vehicle correspond within
//! `match_distance` (map frame): a pair of the frame before is kept while it stays within it
//! (CLEAR MOT's rule), the rest by the optimal assignment of distances.

use std::collections::BTreeMap;

use serde::Serialize;
use swarm_schemas::{Pose2, Track};
use swarm_track::assign::Assignment;

/// One vehicle of a frame's ground truth.
#[derive(Debug, Clone, Copy)]
pub struct TruthObject {
    /// Vehicle id.
    pub id: u32,
    /// Map pose.
    pub pose: Pose2,
    /// Map-frame velocity (m/s).
    pub velocity: (f64, f64),
    /// Seen by a fused scan this frame (otherwise "don't care").
    pub seen: bool,
    /// A fleet member: it shares its scans, and so reports its own pose.
    pub member: bool,
}

/// The tracking figures of a run.
#[derive(Debug, Clone, Default, Serialize)]
pub struct TrackingReport {
    /// Frames scored.
    pub frames: u64,
    /// Ground-truth objects over all frames (vehicles seen).
    pub objects: u64,
    /// Track-frames reported and not on a "don't care" vehicle.
    pub track_frames: u64,
    /// 1 − (misses + false tracks + identity switches) / objects.
    pub mota: f64,
    /// Mean distance of corresponding pairs (m).
    pub motp_m: f64,
    /// Global identity F1: the share of objects and track-frames whose identities correspond
    /// under the best one-to-one mapping of vehicle ids to track ids.
    pub idf1: f64,
    /// Objects without a corresponding track.
    pub misses: u64,
    /// Track-frames without a corresponding vehicle.
    pub false_tracks: u64,
    /// A vehicle corresponding to another track than the last it corresponded to.
    pub id_switches: u64,
    /// … of them, switches of fleet members (vehicles that report their own pose).
    pub member_id_switches: u64,
    /// A vehicle's correspondence interrupted and resumed.
    pub fragmentations: u64,
    /// Identity switches per 1,000 track-frames.
    pub id_switches_per_1000: f64,
    /// Median velocity error of corresponding pairs (m/s).
    pub velocity_error_median: f64,
    /// 95th percentile of it (m/s).
    pub velocity_error_p95: f64,
    /// Of the corresponding pairs whose vehicle moves faster than 0.3 m/s, the share with the
    /// heading resolved and within 90° of the truth.
    pub heading_resolved_moving: f64,
}

/// Accumulates the figures frame by frame.
#[derive(Default)]
pub struct MotAccumulator {
    match_distance: f64,
    /// The track each vehicle corresponded to last (and whether in the frame before).
    last: BTreeMap<u32, (u32, bool)>,
    /// Frames each (vehicle, track) pair corresponded within the distance.
    pair_frames: BTreeMap<(u32, u32), u64>,
    report: TrackingReport,
    distances: Vec<f64>,
    velocity_errors: Vec<f64>,
    moving: u64,
    moving_resolved: u64,
    assignment: Assignment,
    /// With [`record`](Self::record): `frame,kind,id,x,y` rows, kind `o` a vehicle of the ground
    /// truth, `h` a track (don't-care ones left out), as the figures saw them.
    frames: Option<String>,
}

impl MotAccumulator {
    /// Pairs correspond within `match_distance` (m).
    pub fn new(match_distance: f64) -> Self {
        Self { match_distance, ..Default::default() }
    }

    /// Keeps every frame's objects and tracks (for a cross-check by another implementation).
    pub fn record(&mut self, on: bool) {
        self.frames = on.then(|| String::from("frame,kind,id,x,y\n"));
    }

    /// The frames kept, as CSV (empty unless recording).
    pub fn take_frames(&mut self) -> String {
        self.frames.take().unwrap_or_default()
    }

    /// Scores one frame's reported `tracks` against `truth`.
    pub fn frame(&mut self, truth: &[TruthObject], tracks: &[Track]) {
        self.report.frames += 1;
        let gap = |o: &TruthObject, t: &Track| (o.pose.x - t.pose.x).hypot(o.pose.y - t.pose.y);
        let within = self.match_distance;
        // Tracks on "don't care" vehicles leave the frame.
        let tracks: Vec<&Track> = tracks.iter().filter(|t| !truth.iter().any(|o| !o.seen && gap(o, t) <= within)).collect();
        let objects: Vec<&TruthObject> = truth.iter().filter(|o| o.seen).collect();
        if let Some(rows) = &mut self.frames {
            use std::fmt::Write;
            let frame = self.report.frames;
            for o in &objects {
                let _ = writeln!(rows, "{frame},o,{},{:.6},{:.6}", o.id, o.pose.x, o.pose.y);
            }
            for t in &tracks {
                let _ = writeln!(rows, "{frame},h,{},{:.6},{:.6}", t.id, t.pose.x, t.pose.y);
            }
        }
        self.report.objects += objects.len() as u64;
        self.report.track_frames += tracks.len() as u64;
        for o in &objects {
            for t in &tracks {
                if gap(o, t) <= within {
                    *self.pair_frames.entry((o.id, t.id)).or_default() += 1;
                }
            }
        }
        // The last correspondence of each vehicle, where it still holds (also after frames it
        // was missed: py-motmetrics' reading of CLEAR MOT), then the optimal assignment of the rest.
        let mut pair: Vec<Option<usize>> = vec![None; objects.len()];
        let mut taken = vec![false; tracks.len()];
        for (i, o) in objects.iter().enumerate() {
            if let Some(&(track, _)) = self.last.get(&o.id) {
                if let Some(j) = tracks.iter().position(|t| t.id == track) {
                    if !taken[j] && gap(o, tracks[j]) <= within {
                        (pair[i], taken[j]) = (Some(j), true);
                    }
                }
            }
        }
        let (free_o, free_t): (Vec<usize>, Vec<usize>) =
            ((0..objects.len()).filter(|&i| pair[i].is_none()).collect(), (0..tracks.len()).filter(|&j| !taken[j]).collect());
        let n = free_o.len().max(free_t.len());
        if n > 0 {
            let cost = |a: usize, b: usize| match (free_o.get(a), free_t.get(b)) {
                (Some(&i), Some(&j)) if gap(objects[i], tracks[j]) <= within => gap(objects[i], tracks[j]),
                _ => within * 10.0,
            };
            let columns = self.assignment.solve(n, cost).to_vec();
            for (a, &b) in columns.iter().enumerate() {
                if let (Some(&i), Some(&j)) = (free_o.get(a), free_t.get(b)) {
                    if gap(objects[i], tracks[j]) <= within {
                        (pair[i], taken[j]) = (Some(j), true);
                    }
                }
            }
        }
        for (i, o) in objects.iter().enumerate() {
            let before = self.last.get(&o.id).copied();
            match pair[i] {
                Some(j) => {
                    let t = tracks[j];
                    if let Some((track, in_frame_before)) = before {
                        if track != t.id && std::env::var_os("SWARM_TRACK_DEBUG").is_some() {
                            eprintln!(
                                "frame {}: vehicle {} from track {track} to {} (at {:.2},{:.2}; age {:.2} s)",
                                self.report.frames, o.id, t.id, o.pose.x, o.pose.y, t.age_s
                            );
                        }
                        self.report.id_switches += (track != t.id) as u64;
                        self.report.member_id_switches += (track != t.id && o.member) as u64;
                        self.report.fragmentations += (!in_frame_before) as u64;
                    }
                    self.last.insert(o.id, (t.id, true));
                    self.distances.push(gap(o, t));
                    self.velocity_errors.push((t.velocity_x - o.velocity.0).hypot(t.velocity_y - o.velocity.1));
                    if o.velocity.0.hypot(o.velocity.1) > 0.3 {
                        self.moving += 1;
                        let right = swarm_schemas::wrap_angle(t.pose.theta - o.pose.theta).abs() < std::f64::consts::FRAC_PI_2;
                        self.moving_resolved += (t.heading_resolved == 1 && right) as u64;
                    }
                }
                None => {
                    self.report.misses += 1;
                    if let Some((track, _)) = before {
                        self.last.insert(o.id, (track, false));
                    }
                }
            }
        }
        if std::env::var_os("SWARM_TRACK_DEBUG").is_some() {
            for (i, o) in objects.iter().enumerate() {
                eprintln!(
                    "frame {}: vehicle {} at ({:.2},{:.2}) ↔ {:?}",
                    self.report.frames,
                    o.id,
                    o.pose.x,
                    o.pose.y,
                    pair[i].map(|j| (tracks[j].id, tracks[j].missed, tracks[j].position_sigma()))
                );
            }
            for (j, _) in taken.iter().enumerate().filter(|(_, &t)| !t) {
                let t = tracks[j];
                let nearest = truth.iter().map(|o| (o.id, gap(o, t), o.seen)).min_by(|a, b| a.1.total_cmp(&b.1));
                eprintln!(
                    "frame {}: false track {} at ({:.2},{:.2}) missed {} age {:.2} sigma {:.3}; nearest vehicle {nearest:?}",
                    self.report.frames, t.id, t.pose.x, t.pose.y, t.missed, t.age_s, t.position_sigma()
                );
            }
        }
        self.report.false_tracks += taken.iter().filter(|&&t| !t).count() as u64;
    }

    /// The figures.
    pub fn report(&mut self) -> TrackingReport {
        let mut r = self.report.clone();
        let errors = r.misses + r.false_tracks + r.id_switches;
        r.mota = if r.objects == 0 { f64::NAN } else { 1.0 - errors as f64 / r.objects as f64 };
        r.motp_m =
            if self.distances.is_empty() { f64::NAN } else { self.distances.iter().sum::<f64>() / self.distances.len() as f64 };
        r.id_switches_per_1000 = if r.track_frames == 0 { 0.0 } else { 1000.0 * r.id_switches as f64 / r.track_frames as f64 };
        r.velocity_error_median = crate::stats::percentile(&mut self.velocity_errors, 50.0);
        r.velocity_error_p95 = crate::stats::percentile(&mut self.velocity_errors, 95.0);
        r.heading_resolved_moving = if self.moving == 0 { f64::NAN } else { self.moving_resolved as f64 / self.moving as f64 };
        // IDF1: the one-to-one mapping of vehicles to tracks with the most frames in common.
        let vehicles: Vec<u32> =
            self.pair_frames.keys().map(|k| k.0).collect::<std::collections::BTreeSet<_>>().into_iter().collect();
        let tracks: Vec<u32> =
            self.pair_frames.keys().map(|k| k.1).collect::<std::collections::BTreeSet<_>>().into_iter().collect();
        let n = vehicles.len().max(tracks.len());
        let common = |a: usize, b: usize| match (vehicles.get(a), tracks.get(b)) {
            (Some(v), Some(t)) => self.pair_frames.get(&(*v, *t)).copied().unwrap_or(0) as f64,
            _ => 0.0,
        };
        let columns = self.assignment.solve(n, |a, b| -common(a, b)).to_vec();
        let true_positives: f64 = columns.iter().enumerate().map(|(a, &b)| common(a, b)).sum();
        let all = (r.objects + r.track_frames) as f64;
        r.idf1 = if all == 0.0 { f64::NAN } else { 2.0 * true_positives / all };
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn object(id: u32, x: f64) -> TruthObject {
        TruthObject { id, pose: Pose2::new(x, 0.0, 0.0), velocity: (1.0, 0.0), seen: true, member: id == 1 }
    }

    fn track(id: u32, x: f64) -> Track {
        Track { id, pose: Pose2::new(x, 0.0, 0.0), velocity_x: 1.0, heading_resolved: 1, ..Default::default() }
    }

    #[test]
    fn counts_misses_false_tracks_switches_and_fragments() {
        let mut mot = MotAccumulator::new(0.5);
        // Frame 1: both vehicles tracked. Frame 2: vehicle 2 missed, a false track at 9 m.
        // Frame 3: vehicle 2 back, under a new track id (a switch and a fragmentation).
        mot.frame(&[object(1, 0.0), object(2, 5.0)], &[track(10, 0.1), track(20, 5.1)]);
        mot.frame(&[object(1, 0.0), object(2, 5.0)], &[track(10, 0.1), track(30, 9.0)]);
        mot.frame(&[object(1, 0.0), object(2, 5.0)], &[track(10, 0.1), track(21, 5.2)]);
        let r = mot.report();
        assert_eq!((r.objects, r.track_frames, r.misses, r.false_tracks, r.id_switches, r.fragmentations), (6, 6, 1, 1, 1, 1));
        assert_eq!(r.member_id_switches, 0, "vehicle 2, which switched, is no member");
        assert!((r.mota - (1.0 - 3.0 / 6.0)).abs() < 1e-12);
        assert!((r.motp_m - (0.1 * 4.0 + 0.2) / 5.0).abs() < 1e-9, "{}", r.motp_m);
        // Best mapping: 1↔10 (3 frames), 2↔20 or 2↔21 (1 frame): 4 of (6 + 6) / 2.
        assert!((r.idf1 - 2.0 * 4.0 / 12.0).abs() < 1e-12, "{}", r.idf1);
        assert_eq!(r.heading_resolved_moving, 1.0);
    }

    #[test]
    fn a_track_on_an_unseen_vehicle_counts_neither_way() {
        let mut mot = MotAccumulator::new(0.5);
        let hidden = TruthObject { seen: false, ..object(2, 5.0) };
        mot.frame(&[object(1, 0.0), hidden], &[track(10, 0.0), track(20, 5.0)]);
        let r = mot.report();
        assert_eq!((r.objects, r.track_frames, r.false_tracks, r.misses), (1, 1, 0, 0));
        assert_eq!(r.mota, 1.0);
    }

    #[test]
    fn a_pair_that_still_holds_is_kept_over_a_closer_newcomer() {
        let mut mot = MotAccumulator::new(0.5);
        mot.frame(&[object(1, 0.0)], &[track(10, 0.3)]);
        // Track 11 comes closer, but 10 still corresponds: no switch (CLEAR MOT), 11 is false.
        mot.frame(&[object(1, 0.0)], &[track(10, 0.4), track(11, 0.05)]);
        let r = mot.report();
        assert_eq!((r.id_switches, r.false_tracks), (0, 1));
    }
}

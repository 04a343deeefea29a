//! Track memory: the vehicles verified (or withheld) in the previous frames, each with where
//! its track started, how it moved and what its frames showed, so that a candidate continuing
//! one ranks higher (the track prior) and the decision can ask what the track showed: whether
//! it drove sideways, whether beams kept going through it, whether a track whose ends were
//! unseen has moved.
//!
//! Cross-frame memory: the decision asks it ([`TrackMemory::continued`] and the rest) and
//! hands it the frame's sightings; [`TrackMemory::remember`] makes them the next frame's tracks.

use swarm_schemas::{CandidateShape, DetectionSet, Pose2, VehicleCandidate, MAX_DETECTIONS};

use crate::geometry::{heading_gap_mod_pi, to_map};
use crate::{CandidateScore, VerifyConfig};

/// A vehicle verified in the previous frame (map frame) and where its track started.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Track {
    x: f64,
    y: f64,
    theta: f64,
    loaded: u8,
    /// Position some frames back on the same track (the start, or up to `track_origin_frames`
    /// frames ago).
    ox: f64,
    oy: f64,
    age: u32,
    /// Votes of the moving track's detections for an outline across its motion (+1) or along
    /// it (−1), clamped to ±`track_across_votes`: an omnidirectional vehicle driving sideways
    /// shows it frame after frame, one wrong frame does not turn a track. A track that starts
    /// to move after standing starts from the outline it stood with (see `remember`).
    across: i32,
    /// Frames since the vehicle was last verified (0: in the frame just remembered).
    missed: u32,
    /// A vehicle's track; one started by a candidate whose ends were unseen (`ends_pending`)
    /// is one once it moved `pending_motion`.
    confirmed: bool,
    /// Started by a candidate refused for ends unseen (`moving_ends_unseen`): it continues
    /// candidates only once it is confirmed by its motion.
    ends_pending: bool,
    /// It was moving in this frame (`track_moving_after` from its origin).
    moving: bool,
    /// Beams through its body and its support, summed over its frames (`seen_through_share`).
    through: (f64, f64),
    /// Its outline was chosen in a frame where every outline at its place lay inside the grid
    /// (`whole_place_in_grid`): at the grid's edge it is reported on.
    pub(crate) decided: bool,
}

/// A vehicle to remember after a verification: reported, or tracked but withheld.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Sighting {
    /// Ego frame.
    pub pose: Pose2,
    pub loaded: u8,
    /// Reported (in the output set), not withheld.
    pub reported: bool,
    /// Withheld because no scan saw past two of its corners (`moving_ends_unseen`).
    pub ends_pending: bool,
    /// The track's beams through the body and support with this frame's
    /// ([`TrackMemory::seen_through`]).
    pub through: (f64, f64),
    /// Its outline was chosen where the grid judged every outline at its place, now or on the
    /// track it continues (`whole_place_in_grid`).
    pub decided: bool,
}

/// Whether an outline at heading `theta` lies across the motion `(mx, my)` (more than 45° off
/// it, mod π): a vehicle driving sideways.
fn across_motion(theta: f64, mx: f64, my: f64) -> bool {
    heading_gap_mod_pi(theta, my.atan2(mx)) > std::f64::consts::FRAC_PI_4
}

/// The tracks of the previous frame and this frame's sightings; allocated once.
pub(crate) struct TrackMemory {
    config: VerifyConfig,
    /// Vehicles verified in the previous frame, and those coasting (map frame).
    pub(crate) previous: Vec<Track>,
    /// The frame before, reused.
    older: Vec<Track>,
    /// The frame's vehicles, reported and withheld, for [`TrackMemory::remember`].
    sightings: Vec<Sighting>,
}

impl TrackMemory {
    /// No tracks.
    pub(crate) fn new(config: VerifyConfig) -> Self {
        Self {
            config,
            previous: Vec::with_capacity(MAX_DETECTIONS),
            older: Vec::with_capacity(MAX_DETECTIONS),
            sightings: Vec::with_capacity(2 * MAX_DETECTIONS),
        }
    }

    /// Forgets the sightings of a frame not remembered (a frame starts).
    pub(crate) fn begin_frame(&mut self) {
        self.sightings.clear();
    }

    /// The frame's sightings so far.
    pub(crate) fn sightings(&self) -> &[Sighting] {
        &self.sightings
    }

    /// Adds a sighting of the frame (dropped when the frame's list is full).
    pub(crate) fn sight(&mut self, sighting: Sighting) {
        if self.sightings.len() < self.sightings.capacity() {
            self.sightings.push(sighting);
        }
    }

    /// Whether candidate `c` (ego frame at `ego_pose`) continues a vehicle of the previous frame:
    /// centre within `track_radius`, and the same outline within `track_still_heading` of the
    /// previous heading — or, once the track has moved `track_moving_after`, a heading (mod π)
    /// within `track_motion_heading` of its motion, whichever outline size (a one-sided view cannot
    /// tell the sizes apart, the motion tells the orientation of a vehicle driving forwards).
    pub(crate) fn seen_before(&self, ego_pose: &Pose2, c: &VehicleCandidate) -> bool {
        self.continued(ego_pose, c).is_some()
    }

    /// The track candidate `c` continues (see [`TrackMemory::seen_before`]), a confirmed one first.
    pub(crate) fn continued(&self, ego_pose: &Pose2, c: &VehicleCandidate) -> Option<&Track> {
        let (cfg, previous) = (&self.config, &self.previous);
        let (x, y) = to_map(ego_pose, c.pose.x, c.pose.y);
        let theta = c.pose.theta + ego_pose.theta;
        let matches = |t: &&Track| {
            let (mx, my) = (t.x - t.ox, t.y - t.oy);
            // The same outline as before: a body does not turn by more than this in one frame.
            let same_outline = t.loaded == c.loaded && heading_gap_mod_pi(theta, t.theta) <= cfg.track_still_heading;
            let matches = if mx.hypot(my) > cfg.track_moving_after {
                // Moving: the outline lies along the motion (across it for a track seen driving
                // sideways), whichever size it was given — or it is the track's own outline, kept
                // (a vehicle that starts to drive sideways has not turned its body). Not for a
                // track whose ends were never seen: it is a vehicle by its motion alone.
                let sideways = if t.across > cfg.track_across_votes as i32 / 2 { std::f64::consts::FRAC_PI_2 } else { 0.0 };
                let along = heading_gap_mod_pi(theta, my.atan2(mx) + sideways) <= cfg.track_motion_heading;
                along || (same_outline && !t.ends_pending)
            } else {
                same_outline && !t.ends_pending
            };
            // A track whose ends were never seen continues nothing until its motion confirms it.
            let live = !t.ends_pending || t.confirmed;
            (t.x - x).hypot(t.y - y) <= cfg.track_radius && matches && live
        };
        previous.iter().filter(|t| t.confirmed).find(matches).or_else(|| previous.iter().find(matches))
    }

    /// Whether a vehicle of the previous frame (not one pending for its ends) stands within
    /// `suppression_radius` of candidate `c` (ego frame at `ego_pose`) turned by more than 45° (mod
    /// π) against it: a face that continues no track there gives that vehicle another outline (its
    /// 0.7 m side explained as the other size's 0.6 m end, turned 90°) in a frame whose beams no
    /// longer bear its own. (The same heading with the other size is a vehicle loaded or unloaded.)
    pub(crate) fn turned_track_nearby(&self, ego_pose: &Pose2, c: &VehicleCandidate) -> bool {
        let (cfg, previous) = (&self.config, &self.previous);
        let (x, y) = to_map(ego_pose, c.pose.x, c.pose.y);
        let theta = c.pose.theta + ego_pose.theta;
        previous.iter().any(|t| {
            let turned = heading_gap_mod_pi(theta, t.theta) > std::f64::consts::FRAC_PI_4;
            !t.ends_pending && turned && (t.x - x).hypot(t.y - y) < cfg.suppression_radius
        })
    }

    /// The beams through the body of candidate `c` (ego frame at `ego_pose`, scored `sc`) and
    /// its support, summed over the frames of the track it continues (`seen_through_share`):
    /// the track's sums decayed by a frame, plus this frame's; an L-shape starts afresh.
    pub(crate) fn seen_through(&self, ego_pose: &Pose2, c: &VehicleCandidate, sc: &CandidateScore) -> (f64, f64) {
        if c.shape == CandidateShape::LShape as u8 {
            return (0.0, 0.0);
        }
        let keep = 1.0 - 1.0 / self.config.seen_through_frames.max(1) as f64;
        let (beams, support) = self.continued(ego_pose, c).map_or((0.0, 0.0), |t| t.through);
        (beams * keep + sc.empty_side as f64, support * keep + sc.support)
    }

    /// Keeps the vehicles of `out` (verified at `ego_pose`) for the next frame's ranking, and
    /// those the last verification tracked but withheld. A set `verify` did not write counts as
    /// vehicles reported.
    pub(crate) fn remember(&mut self, ego_pose: &Pose2, out: &DetectionSet) {
        std::mem::swap(&mut self.previous, &mut self.older);
        self.previous.clear();
        let written = self.sightings.iter().filter(|s| s.reported).count() == out.detections.len();
        if !written {
            self.sightings.clear();
        }
        // In the order verify wrote them: the detection's refined pose, the sighting's state.
        let mut states = self.sightings.iter().filter(|s| s.reported);
        let reported = out.detections.iter().map(move |d| {
            let state = states.next();
            let through = state.map_or((0.0, 0.0), |s| s.through);
            let decided = state.is_none_or(|s| s.decided);
            Sighting { pose: d.pose, loaded: d.loaded, reported: true, ends_pending: false, through, decided }
        });
        let withheld = self.sightings.iter().filter(|s| !s.reported).copied();
        let (radius, frames) = (self.config.track_radius, self.config.track_origin_frames);
        let votes = self.config.track_across_votes as i32;
        for d in reported.chain(withheld).take(MAX_DETECTIONS) {
            let (x, y) = to_map(ego_pose, d.pose.x, d.pose.y);
            // Tracks pending for their ends and vehicles' tracks are kept apart: a pending
            // sighting beside a vehicle is another outline of it, not its continuation.
            let before = self
                .older
                .iter()
                .filter(|o| o.ends_pending == d.ends_pending && (o.x - x).hypot(o.y - y) <= radius)
                .min_by(|a, b| (a.x - x).hypot(a.y - y).total_cmp(&(b.x - x).hypot(b.y - y)));
            let (ox, oy, age) = match before {
                // Keep the track's origin up to `frames` back: the motion beats one frame's noise.
                Some(o) if o.age < frames => (o.ox, o.oy, o.age + 1),
                Some(o) => (o.ox + (o.x - o.ox) / frames as f64, o.oy + (o.y - o.oy) / frames as f64, o.age),
                None => (x, y, 0),
            };
            let theta = d.pose.theta + ego_pose.theta;
            let mut across = before.map_or(0, |o| o.across);
            let (mx, my) = (x - ox, y - oy);
            let moving = mx.hypot(my) > self.config.track_moving_after;
            if let Some(o) = before.filter(|o| moving && o.age >= frames && !o.moving) {
                // It starts to move after standing for `track_origin_frames` or more: a body
                // does not turn as it starts, so the outline it stood with tells whether it
                // drives forwards or sideways — decided by one vote more than half, so that a
                // few frames of the other orientation still turn it (an outline that was wrong
                // while it stood).
                let decided = votes / 2 + 1;
                across = if across_motion(o.theta, mx, my) { decided } else { -decided };
            }
            if moving {
                across = if across_motion(theta, mx, my) { across + 1 } else { across - 1 }.clamp(-votes, votes);
            }
            let ends_pending = d.ends_pending;
            let confirmed = !ends_pending || before.is_some_and(|o| o.confirmed) || mx.hypot(my) > self.config.pending_motion;
            if self.previous.len() < self.previous.capacity() {
                let track = Track {
                    x,
                    y,
                    theta,
                    loaded: d.loaded,
                    ox,
                    oy,
                    age,
                    across,
                    missed: 0,
                    confirmed,
                    ends_pending,
                    moving,
                    through: d.through,
                    decided: d.decided,
                };
                self.previous.push(track);
            }
        }
        self.sightings.clear();
        // Tracks no detection continued coast for `track_coast_frames` where they were.
        let coast = self.config.track_coast_frames;
        for k in 0..self.older.len() {
            let o = self.older[k];
            let continued = self
                .previous
                .iter()
                .any(|t| t.missed == 0 && t.ends_pending == o.ends_pending && (o.x - t.x).hypot(o.y - t.y) <= radius);
            if o.missed < coast && !continued && self.previous.len() < self.previous.capacity() {
                self.previous.push(Track { missed: o.missed + 1, ..o });
            }
        }
    }
}

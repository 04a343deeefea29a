//! Structure memory: the sides too long for a vehicle (walls, racks, pallets — what the map may
//! not know) that the fused scans saw, kept in the map frame for some frames. A candidate lying
//! on one, or with one running through its body, is judged like one on the static map: a
//! vehicle's side cannot continue a 1.2 m pallet face or a wall, and a piece of that face seen
//! alone (cut by the field of view or an occluder) is where the structure was seen whole before.
//!
//! Cross-frame memory: it decides nothing itself. Each frame it forgets what the fused grid
//! now sees through, and lends what it holds to `HallPrior` for the
//! frame; the decision asks the hall prior.

use swarm_schemas::{CandidateSet, Pose2, MAX_CONTRIBUTORS, MAX_STRUCTURES};

use crate::geometry::to_map;
use crate::grid::LocalGrid;
use crate::static_map::HallPrior;
use crate::{MapSegment, VerifyConfig};

/// Structures the memory holds at most; the oldest give way.
pub(crate) const MEMORY_CAPACITY: usize = 512;

/// Points along a remembered structure at which [`StructureMemory::forget_seen_through`] looks.
const FORGET_SAMPLES: usize = 16;

/// A stretch of a remembered structure this long (m) that the beams pass through cuts it: the
/// 0.25 m vehicles keep between them.
const CUT_GAP: f64 = 0.25;

/// The piece of a cut structure is kept when at least this long (m): a vehicle's side is no
/// longer.
const CUT_KEEP: f64 = 0.8;

/// The longer of two runs of sample indices.
fn longest(best: Option<(usize, usize)>, run: (usize, usize)) -> Option<(usize, usize)> {
    match best {
        Some(b) if b.1 - b.0 >= run.1 - run.0 => Some(b),
        _ => Some(run),
    }
}

/// Each remembered structure is looked at in one frame of this many (in turn, 0.32 s at 25 Hz):
/// what has gone is forgotten a little later, for an eighth of the cost.
pub(crate) const FORGET_EVERY: u64 = 8;

/// A remembered structure and the frame it was last seen in.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Remembered {
    segment: MapSegment,
    frame: u64,
}

/// Capacity of the pending list: every scan's structures.
pub(crate) const PENDING_CAPACITY: usize = MAX_CONTRIBUTORS * MAX_STRUCTURES;

/// `a` and `b` on one line (each one's ends within `tol` of the other's line) and overlapping
/// or less than `tol` apart along it: their union along `b`'s line, else `None`.
fn merged(a: &MapSegment, b: &MapSegment, tol: f64) -> Option<MapSegment> {
    let line = |s: &MapSegment| {
        let (dx, dy) = (s.x1 - s.x0, s.y1 - s.y0);
        let len = dx.hypot(dy);
        (len > 1e-9).then(|| ((s.x0, s.y0), (dx / len, dy / len), len))
    };
    let (ao, ad, alen) = line(a)?;
    let (bo, bd, blen) = line(b)?;
    let off = |o: (f64, f64), d: (f64, f64), x: f64, y: f64| (-d.1 * (x - o.0) + d.0 * (y - o.1)).abs();
    let collinear = off(bo, bd, a.x0, a.y0) <= tol
        && off(bo, bd, a.x1, a.y1) <= tol
        && off(ao, ad, b.x0, b.y0) <= tol
        && off(ao, ad, b.x1, b.y1) <= tol;
    if !collinear {
        return None;
    }
    let along = |x: f64, y: f64| (x - bo.0) * bd.0 + (y - bo.1) * bd.1;
    let (t0, t1) = (along(a.x0, a.y0), along(a.x1, a.y1));
    let (lo, hi) = (t0.min(t1), t0.max(t1));
    if lo > blen + tol || hi < -tol || alen <= 0.0 {
        return None;
    }
    let (lo, hi) = (lo.min(0.0), hi.max(blen));
    Some(MapSegment { x0: bo.0 + lo * bd.0, y0: bo.1 + lo * bd.1, x1: bo.0 + hi * bd.0, y1: bo.1 + hi * bd.1 })
}

/// Structures seen in the last `structure_frames` frames (map frame), and those of the frame
/// under way (ego frame); both allocated once.
pub(crate) struct StructureMemory {
    config: VerifyConfig,
    /// Structures of the current frame's scans (ego frame), waiting for
    /// [`StructureMemory::remember`].
    pending: Vec<MapSegment>,
    /// Structures seen in the last `structure_frames` frames (map frame).
    memory: Vec<Remembered>,
}

impl StructureMemory {
    /// An empty memory.
    pub(crate) fn new(config: VerifyConfig) -> Self {
        Self { config, pending: Vec::with_capacity(PENDING_CAPACITY), memory: Vec::with_capacity(MEMORY_CAPACITY) }
    }

    /// Adds the structures of `sets` (ego frame) to this frame's list, for the static-map test
    /// of this frame and for the memory.
    pub(crate) fn take<'a>(&mut self, sets: impl Iterator<Item = &'a CandidateSet>) {
        self.pending.clear();
        for set in sets {
            // From another process: a corrupt sample's non-finite ends are left out.
            let finite = |l: &&swarm_schemas::LineSegment| [l.start.x, l.start.y, l.end.x, l.end.y].iter().all(|v| v.is_finite());
            for l in set.structures.iter().filter(finite) {
                if self.pending.len() < PENDING_CAPACITY {
                    let seg = MapSegment { x0: l.start.x as f64, y0: l.start.y as f64, x1: l.end.x as f64, y1: l.end.y as f64 };
                    self.pending.push(seg);
                }
            }
        }
    }

    /// The remembered structures (into the ego frame at `ego_pose`) and this frame's, appended
    /// to the hall's segments the candidates of `frame` are judged by.
    pub(crate) fn lend_to(&self, hall: &mut HallPrior, ego_pose: &Pose2, frame: u64) {
        if self.config.structure_frames == 0 {
            return;
        }
        let oldest = self.oldest_remembered(frame);
        let remembered = self.memory.iter().filter(|r| r.frame >= oldest).map(|r| r.segment.into_frame(ego_pose));
        hall.local.extend(remembered.chain(self.pending.iter().copied()));
    }

    /// Forgets the remembered structures this frame's beams pass through: where the fused grid
    /// is free in all nine cells around more than half of a structure's sample points, what
    /// stood there has gone (a pallet taken away, a vehicle that stood beside a wall driven
    /// off). Cells nobody's beams reached keep it; so does one beam ending near a sample. Where
    /// the beams pass through a stretch of it at least `CUT_GAP` long, it was two things seen
    /// lined up (vehicles side by side, seen at a grazing angle, make one long side): the
    /// longer piece is kept, if it is `CUT_KEEP` long.
    pub(crate) fn forget_seen_through(&mut self, grid: &mut LocalGrid, ego_pose: &Pose2, frame: u64) {
        let free = grid.config().log_odds_miss;
        let n = grid.cells_per_side();
        let mut turn = frame;
        self.memory.retain_mut(|r| {
            turn += 1;
            if !turn.is_multiple_of(FORGET_EVERY) {
                return true;
            }
            let s = r.segment.into_frame(ego_pose);
            let length = (s.x1 - s.x0).hypot(s.y1 - s.y0);
            let (mut inside, mut through) = (0usize, 0usize);
            // The longest run of samples seen through, as [first, last] sample indices.
            let (mut run_start, mut best) = (None::<usize>, None::<(usize, usize)>);
            for k in 0..FORGET_SAMPLES {
                let t = (k as f64 + 0.5) / FORGET_SAMPLES as f64;
                let seen_through = match grid.cell(s.x0 + t * (s.x1 - s.x0), s.y0 + t * (s.y1 - s.y0)) {
                    Some((i, j)) if i > 0 && j > 0 && i + 1 < n && j + 1 < n => {
                        inside += 1;
                        (j - 1..=j + 1).all(|b| (i - 1..=i + 1).all(|a| grid.log_odds(a, b) <= free))
                    }
                    _ => false,
                };
                through += seen_through as usize;
                match (seen_through, run_start) {
                    (true, None) => run_start = Some(k),
                    (false, Some(first)) => {
                        best = longest(best, (first, k - 1));
                        run_start = None;
                    }
                    _ => {}
                }
            }
            if let Some(first) = run_start {
                best = longest(best, (first, FORGET_SAMPLES - 1));
            }
            if inside * 2 >= FORGET_SAMPLES && through * 2 > inside {
                return false;
            }
            let Some((first, last)) = best else { return true };
            let step = length / FORGET_SAMPLES as f64;
            if ((last - first + 1) as f64) * step < CUT_GAP {
                return true;
            }
            // Keep the longer piece: from the start to the run, or from the run to the end.
            let (before, after) = (first as f64 * step, (FORGET_SAMPLES - 1 - last) as f64 * step);
            let m = r.segment;
            let at = |t: f64| (m.x0 + t * (m.x1 - m.x0), m.y0 + t * (m.y1 - m.y0));
            let (a, b) = if before >= after {
                (at(0.0), at(first as f64 / FORGET_SAMPLES as f64))
            } else {
                (at((last + 1) as f64 / FORGET_SAMPLES as f64), at(1.0))
            };
            r.segment = MapSegment { x0: a.0, y0: a.1, x1: b.0, y1: b.1 };
            before.max(after) >= CUT_KEEP
        });
    }

    /// The remembered structures (map frame), for tests.
    #[cfg(test)]
    pub(crate) fn segments(&self) -> impl Iterator<Item = MapSegment> + '_ {
        self.memory.iter().map(|r| r.segment)
    }

    /// The oldest frame whose structures the next verification uses: `structure_frames`
    /// frames, the next one included (frames are counted by `remember`).
    fn oldest_remembered(&self, frame: u64) -> u64 {
        (frame + 2).saturating_sub(self.config.structure_frames as u64)
    }

    /// Moves this frame's structures (ego frame at `ego_pose`) into the memory as seen in
    /// `frame`: one on the same line as one already held and overlapping it joins it (the union,
    /// refreshed), so a wall seen frame after frame is one entry; the rest are added, the oldest
    /// giving way when full.
    pub(crate) fn remember(&mut self, ego_pose: &Pose2, frame: u64) {
        if self.config.structure_frames == 0 {
            return;
        }
        let tol = self.config.static_map_tolerance;
        let oldest = self.oldest_remembered(frame);
        self.memory.retain(|r| r.frame >= oldest);
        for k in 0..self.pending.len() {
            let local = self.pending[k];
            let (x0, y0) = to_map(ego_pose, local.x0, local.y0);
            let (x1, y1) = to_map(ego_pose, local.x1, local.y1);
            let seg = MapSegment { x0, y0, x1, y1 };
            let joined = self.memory.iter_mut().find_map(|r| merged(&seg, &r.segment, tol).map(|m| (r, m)));
            if let Some((r, union)) = joined {
                *r = Remembered { segment: union, frame };
            } else if self.memory.len() < MEMORY_CAPACITY {
                self.memory.push(Remembered { segment: seg, frame });
            } else if let Some(r) = self.memory.iter_mut().min_by_key(|r| r.frame) {
                *r = Remembered { segment: seg, frame };
            }
        }
        self.pending.clear();
    }
}

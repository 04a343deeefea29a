//! What the hall is known to be (the static-map prior): the hall in the map frame, as segments
//! or as an occupancy map (ROS `map_server`, [`swarm_map::OccupancyMap`]), and, for the frame
//! under way, the structures the scans saw and remember (added by `structures`). It
//! decides two things from that map alone: a candidate lying on it is a piece of the hall, not a
//! vehicle (both kinds of map may be given; either one refuses a candidate), and a foreign scan
//! whose returns lie past its walls was taken from a wrong pose and is not fused.

use serde::{Deserialize, Serialize};
use swarm_map::{Cell, OccupancyMap};
use swarm_schemas::{PointScan, Pose2, VehicleCandidate};

use crate::geometry::{to_map, Rect};
use crate::VerifyConfig;

/// An occupancy map made ready for the prior: its occupied cells, and which cells lie within
/// `static_map_tolerance` of one (computed once, when the map is set).
pub(crate) struct StaticGrid {
    map: OccupancyMap,
    near: Vec<bool>,
}

impl StaticGrid {
    fn new(map: &OccupancyMap, tolerance: f64) -> Self {
        let (w, h) = (map.width, map.height);
        let r = (tolerance / map.resolution).ceil() as i64;
        let mut near = vec![false; w * h];
        for j in 0..h {
            for i in 0..w {
                if map.cells[j * w + i] != Cell::Occupied {
                    continue;
                }
                for dj in -r..=r {
                    for di in -r..=r {
                        let (ni, nj) = (i as i64 + di, j as i64 + dj);
                        let within = ((di * di + dj * dj) as f64).sqrt() * map.resolution <= tolerance + 0.5 * map.resolution;
                        if within && ni >= 0 && nj >= 0 && (ni as usize) < w && (nj as usize) < h {
                            near[nj as usize * w + ni as usize] = true;
                        }
                    }
                }
            }
        }
        Self { map: map.clone(), near }
    }

    fn occupied(&self, x: f64, y: f64) -> bool {
        self.map.at(x, y) == Cell::Occupied
    }

    fn near(&self, x: f64, y: f64) -> bool {
        self.map.cell_of(x, y).is_some_and(|(i, j)| self.near[j * self.map.width + i])
    }
}

/// A line segment of the static map (racks, walls, stations) in the map frame (m).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct MapSegment {
    /// Start x.
    pub x0: f64,
    /// Start y.
    pub y0: f64,
    /// End x.
    pub x1: f64,
    /// End y.
    pub y1: f64,
}

impl MapSegment {
    /// Squared distance of `(x, y)` to the segment.
    pub(crate) fn distance_squared(&self, x: f64, y: f64) -> f64 {
        let (dx, dy) = (self.x1 - self.x0, self.y1 - self.y0);
        let len2 = dx * dx + dy * dy;
        let t = if len2 > 0.0 { (((x - self.x0) * dx + (y - self.y0) * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
        let (ex, ey) = (x - self.x0 - t * dx, y - self.y0 - t * dy);
        ex * ex + ey * ey
    }

    /// The segment in the frame of `pose` (map → ego).
    pub(crate) fn into_frame(self, pose: &Pose2) -> Self {
        let (c, s) = (pose.theta.cos(), pose.theta.sin());
        let f = |x: f64, y: f64| {
            let (dx, dy) = (x - pose.x, y - pose.y);
            (c * dx + s * dy, -s * dx + c * dy)
        };
        let ((x0, y0), (x1, y1)) = (f(self.x0, self.y0), f(self.x1, self.y1));
        Self { x0, y0, x1, y1 }
    }
}

/// The hall's map (map frame) and, for the frame under way, its segments in the ego frame with
/// the frame's structures.
pub(crate) struct HallPrior {
    config: VerifyConfig,
    /// The map's segments (map frame).
    segments: Vec<MapSegment>,
    /// The map's segments and the structures of the frame under way (ego frame).
    pub(crate) local: Vec<MapSegment>,
    grid: Option<StaticGrid>,
}

impl HallPrior {
    /// No prior.
    pub(crate) fn new(config: VerifyConfig) -> Self {
        Self { config, segments: Vec::new(), local: Vec::with_capacity(Self::structure_room()), grid: None }
    }

    /// Room in [`HallPrior::local`] for every remembered and pending structure.
    fn structure_room() -> usize {
        crate::structures::MEMORY_CAPACITY + crate::structures::PENDING_CAPACITY
    }

    /// See [`crate::Verifier::set_static_map`].
    pub(crate) fn set_segments(&mut self, segments: &[MapSegment]) {
        self.segments = segments.to_vec();
        self.local = Vec::with_capacity(segments.len() + Self::structure_room());
    }

    /// See [`crate::Verifier::set_static_grid`].
    pub(crate) fn set_grid(&mut self, map: Option<&OccupancyMap>) {
        self.grid = map.map(|m| StaticGrid::new(m, self.config.static_map_tolerance));
    }

    /// Starts a frame with the ego at `ego_pose`: the map's segments into the ego frame.
    pub(crate) fn begin_frame(&mut self, ego_pose: &Pose2) {
        self.local.clear();
        self.local.extend(self.segments.iter().map(|m| m.into_frame(ego_pose)));
    }

    /// Whether `scan` (points in the ego frame, the ego at map pose `ego_pose`) has more than
    /// `map_through_share` of its tested returns past a mapped wall: every 8th return, its ray
    /// from the sensor to `map_through_margin` short of it tested against the map's segments
    /// (ego frame, as set for this frame) and occupied cells.
    pub(crate) fn seen_through_map(&self, ego_pose: &Pose2, scan: &PointScan) -> bool {
        let cfg = &self.config;
        if cfg.map_through_share <= 0.0 || !self.has_prior() {
            return false;
        }
        let (sx, sy) = (scan.sensor_pose.x, scan.sensor_pose.y);
        let (mut tested, mut through) = (0u32, 0u32);
        for p in scan.points.iter().step_by(8) {
            let (px, py) = (p.position.x as f64, p.position.y as f64);
            let (dx, dy) = (px - sx, py - sy);
            let r = dx.hypot(dy);
            tested += 1;
            let limit = r - cfg.map_through_margin;
            if !(limit > 0.0 && r.is_finite()) {
                continue;
            }
            let (ux, uy) = (dx / r, dy / r);
            let end = (sx + limit * ux, sy + limit * uy);
            let crosses_segment = self.local.iter().any(|m| segments_cross((sx, sy), end, (m.x0, m.y0), (m.x1, m.y1)));
            let crosses_cell = !crosses_segment
                && self.grid.as_ref().is_some_and(|g| {
                    let step = 0.5 * g.map.resolution;
                    let steps = (limit / step) as usize;
                    (1..=steps).any(|k| {
                        let t = k as f64 * step;
                        let (x, y) = to_map(ego_pose, sx + t * ux, sy + t * uy);
                        g.occupied(x, y)
                    })
                });
            through += (crosses_segment || crosses_cell) as u32;
        }
        tested > 0 && through as f64 > cfg.map_through_share * tested as f64
    }

    /// Whether any static map prior is set.
    pub(crate) fn has_prior(&self) -> bool {
        !self.local.is_empty() || self.grid.is_some()
    }

    /// True when `c` (ego frame at `ego_pose`) cannot be a vehicle by the static map (with the
    /// structures remembered from the scans): the map runs through its body (inset by
    /// `static_map_tolerance`) — nothing stands inside a rack or pillar — or comes within
    /// `static_map_clearance` of it, or at least `static_map_share` of its outline lies on it.
    pub(crate) fn on_static_map(&self, ego_pose: &Pose2, sensor: (f64, f64), c: &VehicleCandidate) -> bool {
        // The body inset by the map's tolerance, or grown by the clearance a vehicle keeps.
        let clearance = self.config.static_map_clearance;
        let body = Rect::of(c, if clearance > 0.0 { clearance } else { -self.config.static_map_tolerance });
        let has_body = body.half_length > 0.0 && body.half_width > 0.0;
        if has_body && self.local.iter().any(|m| body.crossed_by(m)) {
            return true;
        }
        if let Some(grid) = &self.grid {
            // Body cells (with the clearance around them) sampled at half the map's resolution.
            let step = grid.map.resolution / 2.0;
            let (nu, nv) = ((2.0 * body.half_length / step).ceil() as usize, (2.0 * body.half_width / step).ceil() as usize);
            let inside = has_body
                && (0..=nu).any(|a| {
                    (0..=nv).any(|b| {
                        let (u, v) = (-body.half_length + a as f64 * step, -body.half_width + b as f64 * step);
                        let (x, y) = body.to_frame(u.min(body.half_length), v.min(body.half_width));
                        let (mx, my) = to_map(ego_pose, x, y);
                        grid.occupied(mx, my)
                    })
                });
            if inside {
                return true;
            }
        }
        let (share, side_goes_on) = self.share_on_static_map(ego_pose, sensor, c);
        side_goes_on || share >= self.config.static_map_share
    }

    /// Share of the outline of `c` (ego frame at `ego_pose`) within `static_map_tolerance` of
    /// the map: for segments, of the whole outline; for an occupancy map, of the sides facing the
    /// sensor at `sensor` (ego frame) — a map built from scans holds only what was seen, so
    /// the hidden sides cannot lie on it, and what a single-side candidate rests on is its seen
    /// side.
    ///
    /// Also whether a whole side lies on a map segment or structure that goes on past one of its
    /// corners: that side is a piece of a longer face (a pallet's long side, a rack) — a vehicle
    /// stands free, and its sides end at its corners.
    fn share_on_static_map(&self, ego_pose: &Pose2, sensor: (f64, f64), c: &VehicleCandidate) -> (f64, bool) {
        let rect = Rect::of(c, 0.0);
        let corners = rect.corners();
        let tol = self.config.static_map_tolerance;
        let (mut on, mut all) = (0usize, 0usize);
        let (mut on_seen, mut seen) = (0usize, 0usize);
        let mut side_goes_on = false;
        // The segments that can come within `tol` of the outline, by its circumscribed circle;
        // all of them if more are near than the list holds.
        let reach = rect.half_length.hypot(rect.half_width) + tol;
        let mut near = [0u32; 64];
        let mut nearby = 0;
        for (k, m) in self.local.iter().enumerate() {
            if m.distance_squared(rect.cx, rect.cy) <= reach * reach {
                if let Some(slot) = near.get_mut(nearby) {
                    *slot = k as u32;
                }
                nearby += 1;
            }
        }
        let on_map = |x: f64, y: f64| match near.get(..nearby) {
            Some(near) => near.iter().any(|&k| self.local[k as usize].distance_squared(x, y) <= tol * tol),
            None => self.local.iter().any(|m| m.distance_squared(x, y) <= tol * tol),
        };
        for k in 0..4 {
            let (a, b) = (corners[k], corners[(k + 1) % 4]);
            // Corners run counter-clockwise: the outward normal is the side turned clockwise.
            let (nx, ny) = (b.1 - a.1, -(b.0 - a.0));
            let mid = ((a.0 + b.0) / 2.0, (a.1 + b.1) / 2.0);
            let facing = nx * (sensor.0 - mid.0) + ny * (sensor.1 - mid.1) > 0.0;
            let length = (b.0 - a.0).hypot(b.1 - a.1);
            let steps = (length / 0.05).ceil().max(1.0) as usize;
            let mut on_side = 0;
            for i in 0..steps {
                let t = (i as f64 + 0.5) / steps as f64;
                let (x, y) = (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1));
                all += 1;
                let here = on_map(x, y);
                on += here as usize;
                on_side += here as usize;
                if let (true, Some(g)) = (facing, &self.grid) {
                    let (mx, my) = to_map(ego_pose, x, y);
                    seen += 1;
                    on_seen += g.near(mx, my) as usize;
                }
            }
            // Past each corner, two tolerances out along the side's line.
            let past = 2.0 * tol / length.max(1e-9);
            let beyond = |t: f64| on_map(a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1));
            side_goes_on |= on_side == steps && (beyond(-past) || beyond(1.0 + past));
        }
        let segments = on as f64 / all.max(1) as f64;
        let grid = on_seen as f64 / seen.max(1) as f64;
        (segments.max(grid), side_goes_on)
    }
}

/// Whether the segments `a0`–`a1` and `b0`–`b1` cross (touching ends count).
fn segments_cross(a0: (f64, f64), a1: (f64, f64), b0: (f64, f64), b1: (f64, f64)) -> bool {
    let side = |p: (f64, f64), q: (f64, f64), r: (f64, f64)| (q.0 - p.0) * (r.1 - p.1) - (q.1 - p.1) * (r.0 - p.0);
    let (d1, d2) = (side(b0, b1, a0), side(b0, b1, a1));
    let (d3, d4) = (side(a0, a1, b0), side(a0, a1, b1));
    d1 * d2 <= 0.0 && d3 * d4 <= 0.0 && (d1 != 0.0 || d2 != 0.0)
}

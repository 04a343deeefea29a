//! Plane geometry of the verifier: candidate rectangles, frames, angles.

use swarm_schemas::{wrap_angle, CandidateSet, PointScan, Pose2, VehicleCandidate};

use crate::{grid, MapSegment};

/// A point of the ego frame at `ego_pose` in the map frame.
pub(crate) fn to_map(ego_pose: &Pose2, x: f64, y: f64) -> (f64, f64) {
    ego_pose.apply(x, y)
}

/// The angle between two headings of one outline, in [0, π/2]: front and back look alike, so
/// headings π apart are the same.
pub(crate) fn heading_gap_mod_pi(a: f64, b: f64) -> f64 {
    wrap_angle(2.0 * (a - b)).abs() / 2.0
}

/// Whether `a` and `b` describe the same rectangle (front/back twins: headings π apart).
pub(crate) fn same_rectangle(a: &VehicleCandidate, b: &VehicleCandidate) -> bool {
    a.pose.x == b.pose.x
        && a.pose.y == b.pose.y
        && a.length == b.length
        && a.width == b.width
        && wrap_angle(2.0 * (a.pose.theta - b.pose.theta)).abs() < 1e-9
}

/// A candidate's rectangle in the ego frame.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Rect {
    pub(crate) cx: f64,
    pub(crate) cy: f64,
    pub(crate) cos: f64,
    pub(crate) sin: f64,
    pub(crate) half_length: f64,
    pub(crate) half_width: f64,
}

impl Rect {
    pub(crate) fn of(c: &VehicleCandidate, grow: f64) -> Self {
        Self {
            cx: c.pose.x,
            cy: c.pose.y,
            cos: c.pose.theta.cos(),
            sin: c.pose.theta.sin(),
            half_length: c.length as f64 / 2.0 + grow,
            half_width: c.width as f64 / 2.0 + grow,
        }
    }

    /// Point in the rectangle's own frame.
    pub(crate) fn local(&self, x: f64, y: f64) -> (f64, f64) {
        let (dx, dy) = (x - self.cx, y - self.cy);
        (self.cos * dx + self.sin * dy, -self.sin * dx + self.cos * dy)
    }

    /// The ray `o + t·d` in the rectangle's own frame, to be clipped against it and grown
    /// copies of it.
    pub(crate) fn local_ray(&self, o: (f64, f64), d: (f64, f64)) -> LocalRay {
        let origin = self.local(o.0, o.1);
        let dir = (self.cos * d.0 + self.sin * d.1, -self.sin * d.0 + self.cos * d.1);
        LocalRay { origin, dir, inv: (1.0 / dir.0, 1.0 / dir.1) }
    }

    /// Whether segment `m` passes through the rectangle (clipped in its frame).
    pub(crate) fn crossed_by(&self, m: &MapSegment) -> bool {
        let (h, w) = (self.half_length, self.half_width);
        grid::clip(self.local(m.x0, m.y0), self.local(m.x1, m.y1), (-h, -w), (h, w)).is_some()
    }

    /// Point `(u, v)` of the rectangle's own frame in the ego frame.
    pub(crate) fn to_frame(&self, u: f64, v: f64) -> (f64, f64) {
        (self.cx + self.cos * u - self.sin * v, self.cy + self.sin * u + self.cos * v)
    }

    pub(crate) fn corners(&self) -> [(f64, f64); 4] {
        let (l, w) = (self.half_length, self.half_width);
        [(l, w), (-l, w), (-l, -w), (l, -w)]
            .map(|(x, y)| (self.cx + self.cos * x - self.sin * y, self.cy + self.sin * x + self.cos * y))
    }
}

/// A ray in a rectangle's frame (see [`Rect::local_ray`]).
pub(crate) struct LocalRay {
    origin: (f64, f64),
    dir: (f64, f64),
    /// `1 / dir`, once per ray instead of a division per slab and rectangle.
    inv: (f64, f64),
}

impl LocalRay {
    /// Which side of the rectangle of these half sizes the ray meets at distance `t`: 0 and 1
    /// the ends at `u = ±half_length`, 2 and 3 the sides at `v = ±half_width`.
    pub(crate) fn side_at(&self, t: f64, half_length: f64, half_width: f64) -> usize {
        let (u, v) = (self.origin.0 + t * self.dir.0, self.origin.1 + t * self.dir.1);
        if u.abs() - half_length >= v.abs() - half_width {
            (u < 0.0) as usize
        } else {
            2 + (v < 0.0) as usize
        }
    }

    /// Entry and exit distances through the rectangle of these half sizes centred on the
    /// frame (slab method), if the ray crosses it.
    pub(crate) fn through(&self, half_length: f64, half_width: f64) -> Option<(f64, f64)> {
        let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
        for (o, d, inv, h) in
            [(self.origin.0, self.dir.0, self.inv.0, half_length), (self.origin.1, self.dir.1, self.inv.1, half_width)]
        {
            if d.abs() < 1e-12 {
                if o.abs() > h {
                    return None;
                }
            } else {
                let (a, b) = ((-h - o) * inv, (h - o) * inv);
                t0 = t0.max(a.min(b));
                t1 = t1.min(a.max(b));
            }
        }
        (t0 <= t1 && t1 > 0.0).then_some((t0.max(0.0), t1))
    }
}

/// Re-bases a foreign scan's points and candidates from the ego pose they were transformed with
/// (`frame_pose`) onto the ego pose `to` of the ego scan they are fused with.
pub fn rebase(points: &mut PointScan, candidates: &mut CandidateSet, to: &Pose2) {
    let from = points.frame_pose;
    // T = to⁻¹ ∘ from
    let (ct, st) = (to.theta.cos(), to.theta.sin());
    let (dx, dy) = (from.x - to.x, from.y - to.y);
    let (tx, ty, dtheta) = (ct * dx + st * dy, -st * dx + ct * dy, from.theta - to.theta);
    let (c, s) = (dtheta.cos(), dtheta.sin());
    let apply = |x: f64, y: f64| (tx + c * x - s * y, ty + s * x + c * y);
    for p in points.points.as_mut_slice() {
        let (x, y) = apply(p.position.x as f64, p.position.y as f64);
        p.position = swarm_schemas::Point2::new(x as f32, y as f32);
    }
    let (x, y) = apply(points.sensor_pose.x, points.sensor_pose.y);
    points.sensor_pose = Pose2::new(x, y, wrap_angle(points.sensor_pose.theta + dtheta));
    points.frame_pose = *to;
    for cand in candidates.candidates.as_mut_slice() {
        let (x, y) = apply(cand.pose.x, cand.pose.y);
        cand.pose = Pose2::new(x, y, wrap_angle(cand.pose.theta + dtheta));
    }
    candidates.frame_pose = *to;
}

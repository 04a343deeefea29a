//! The static-map prior: segments of the hall in the map frame; a candidate lying on them is a
//! piece of the hall, not a vehicle.

use serde::{Deserialize, Serialize};
use swarm_schemas::{Pose2, VehicleCandidate};

use crate::geometry::Rect;
use crate::Verifier;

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
    /// Distance of `(x, y)` to the segment.
    pub(crate) fn distance(&self, x: f64, y: f64) -> f64 {
        let (dx, dy) = (self.x1 - self.x0, self.y1 - self.y0);
        let len2 = dx * dx + dy * dy;
        let t = if len2 > 0.0 { (((x - self.x0) * dx + (y - self.y0) * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
        (x - self.x0 - t * dx).hypot(y - self.y0 - t * dy)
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

impl Verifier {
    /// The static map prior (map frame): a candidate whose outline lies on it for at least
    /// `static_map_share` is a piece of the hall, not a vehicle. An extension of the seed's
    /// single-frame method: a vehicle localises in a map of the hall anyway, and one view cannot
    /// tell a partly hidden rack corner from a vehicle's. Empty: no prior.
    pub fn set_static_map(&mut self, segments: &[MapSegment]) {
        self.static_map = segments.to_vec();
        self.static_local = Vec::with_capacity(segments.len());
    }

    /// True when `c` (ego frame) cannot be a vehicle by the static map: a map segment runs
    /// through its body (inset by `static_map_tolerance`) — nothing stands inside a rack or
    /// pillar — or at least `static_map_share` of its outline lies on the map.
    pub(crate) fn on_static_map(&self, c: &VehicleCandidate) -> bool {
        let inset = Rect::of(c, -self.config.static_map_tolerance);
        if inset.half_length > 0.0 && inset.half_width > 0.0 && self.static_local.iter().any(|m| inset.crossed_by(m)) {
            return true;
        }
        self.share_on_static_map(c) >= self.config.static_map_share
    }

    /// Share of the outline of `c` (ego frame) within `static_map_tolerance` of the map.
    fn share_on_static_map(&self, c: &VehicleCandidate) -> f64 {
        let rect = Rect::of(c, 0.0);
        let corners = rect.corners();
        let tol = self.config.static_map_tolerance;
        let (mut on, mut all) = (0usize, 0usize);
        for k in 0..4 {
            let (a, b) = (corners[k], corners[(k + 1) % 4]);
            let steps = (((b.0 - a.0).hypot(b.1 - a.1)) / 0.05).ceil().max(1.0) as usize;
            for i in 0..steps {
                let t = (i as f64 + 0.5) / steps as f64;
                let (x, y) = (a.0 + t * (b.0 - a.0), a.1 + t * (b.1 - a.1));
                all += 1;
                on += self.static_local.iter().any(|m| m.distance(x, y) <= tol) as usize;
            }
        }
        on as f64 / all.max(1) as f64
    }
}

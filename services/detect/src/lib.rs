//! Detection stage (seed §3.4): verifies vehicle candidates in an occupancy grid that fuses the
//! ego scan with time-aligned foreign scans, and computes the poses of the verified vehicles.
//!
//! Each candidate gets an **identity feature** in [0, 1], the product of
//! - a beam-model term: over the beams of every contributing scan that cross the candidate's
//!   outline or a margin around it, `support / (support + against)`. A beam ending on the outline
//!   supports it with its hit likelihood `exp(−½((z − z*)/σ)²)` (σ from the beam model plus the
//!   outline's own tolerance, band ±3σ); a beam passing into the outline (z > z* + band) or returning
//!   nothing, or ending in the empty margin beside it, speaks against it; a beam stopped in front
//!   of it is occluded and says nothing;
//! - a grid term: `(1 − occupied share of a ring around the outline) · (1 − free share of its
//!   interior)`, from the fused grid, so that every scan's free space and hits count. Only the
//!   cells around candidates are evaluated ([`LocalGrid`]), with the values a full traversal of
//!   every beam ([`OccupancyGrid`]) would give them.
//!
//! Candidates are taken best first by net evidence (support − 3·against, times the grid term;
//! non-maximum suppression): one accepted above the identity threshold suppresses every other
//! within `suppression_radius`; agreeing ones refine its pose by an inverse-variance average.
#![deny(missing_docs)]

pub mod gate;
mod grid;
pub mod process;

pub use grid::{GridConfig, LocalGrid, OccupancyGrid};

use serde::{Deserialize, Serialize};
use swarm_schemas::{
    CandidateSet, CandidateShape, Detection, DetectionSet, PointScan, Pose2, VehicleCandidate, MAX_BEAMS, MAX_CONTRIBUTORS,
};
use swarm_sensor_model::BeamModel;

/// Parameters of verification.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VerifyConfig {
    /// The occupancy grid.
    pub grid: GridConfig,
    /// Beam model of the scanners (σ of hits).
    pub model: BeamModel,
    /// Deviation of a real vehicle from its nominal rectangle, added to σ (m).
    pub outline_sigma: f64,
    /// Margin around the outline in which returns are unexplained (m).
    pub margin: f64,
    /// Returns in the margin closer than this to the outline are not held against it (m):
    /// single-side candidates are uncertain along the side by up to a beam spacing.
    pub margin_tolerance: f64,
    /// Grid ring around the outline: from this distance outside it (m) …
    pub ring_inner: f64,
    /// … to this one (m).
    pub ring_outer: f64,
    /// Occupied ring cells that reduce the grid term by a factor e.
    pub ring_cells_scale: f64,
    /// Interior cells are those this far inside the outline (m).
    pub interior_inset: f64,
    /// A cell is occupied above this log-odds.
    pub occupied_log_odds: f32,
    /// A cell is free below this log-odds (−0.8: two misses, so one stray long reading does not
    /// clear a vehicle).
    pub free_log_odds: f32,
    /// Identity feature a verified vehicle needs.
    pub threshold: f64,
    /// Supporting beams (sum of hit likelihoods) a verified vehicle needs.
    pub min_support: f64,
    /// Weight of a contradicting beam against a supporting one when ranking overlapping
    /// candidates: net evidence = (support − weight · against) · grid term.
    pub against_weight: f64,
    /// Ranking weight per [`CandidateShape`] (single side, L-shape, partial side, occluded
    /// side): when overlapping outlines explain the beams equally well, the
    /// one with more geometric evidence wins.
    pub shape_weight: [f64; 4],
    /// Candidates closer than this to an accepted one are the same vehicle (m).
    pub suppression_radius: f64,
    /// Ranking bonus (factor on the net evidence) of a candidate that continues a vehicle verified
    /// in the previous frame (centre within 0.25 m; oriented along the track's motion once it has
    /// moved 8 cm, else the same outline within 15° mod π); 1 switches it off.
    pub track_weight: f64,
    /// Static map prior: outline points within this of a map segment lie on the map (m).
    pub static_map_tolerance: f64,
    /// Static map prior: a candidate with at least this share of its outline on the map is a
    /// piece of rack or wall, not a vehicle.
    pub static_map_share: f64,
}

impl Default for VerifyConfig {
    fn default() -> Self {
        Self {
            grid: GridConfig::default(),
            model: BeamModel::sick_s300(),
            outline_sigma: 0.012,
            margin: 0.15,
            margin_tolerance: 0.05,
            ring_inner: 0.12,
            ring_outer: 0.20,
            ring_cells_scale: 4.0,
            interior_inset: 0.10,
            occupied_log_odds: 0.4,
            free_log_odds: -0.8,
            threshold: 0.7,
            min_support: 5.0,
            against_weight: 3.0,
            shape_weight: [0.95, 1.0, 0.85, 0.85],
            suppression_radius: 0.45,
            static_map_tolerance: 0.05,
            static_map_share: 0.3,
            track_weight: 2.0,
        }
    }
}

impl VerifyConfig {
    /// Refuses values verification cannot work with, naming the key (`grid.resolution = 0`
    /// would ask for an infinite grid).
    pub fn validate(&self) -> Result<(), String> {
        let g = &self.grid;
        let positive = [
            ("grid.resolution", g.resolution),
            ("grid.size", g.size),
            ("outline_sigma", self.outline_sigma),
            ("ring_cells_scale", self.ring_cells_scale),
            ("suppression_radius", self.suppression_radius),
            ("model.sigma_hit", self.model.sigma_hit),
        ];
        for (key, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{key} = {v}: must be a positive number"));
            }
        }
        let cells = g.size / g.resolution;
        if cells > 8192.0 {
            return Err(format!("grid.size / grid.resolution = {cells:.0} cells per side: at most 8192"));
        }
        let non_negative = [
            ("margin", self.margin),
            ("margin_tolerance", self.margin_tolerance),
            ("ring_inner", self.ring_inner),
            ("ring_outer", self.ring_outer),
            ("interior_inset", self.interior_inset),
            ("min_support", self.min_support),
            ("against_weight", self.against_weight),
            ("track_weight", self.track_weight),
            ("static_map_tolerance", self.static_map_tolerance),
            ("static_map_share", self.static_map_share),
        ];
        for (key, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{key} = {v}: must be ≥ 0"));
            }
        }
        if self.ring_outer < self.ring_inner {
            return Err(format!("ring_outer = {} is inside ring_inner = {}", self.ring_outer, self.ring_inner));
        }
        if !(0.0..=1.0).contains(&self.threshold) {
            return Err(format!("threshold = {}: must lie in [0, 1]", self.threshold));
        }
        if let Some(w) = self.shape_weight.iter().find(|w| !(w.is_finite() && **w >= 0.0)) {
            return Err(format!("shape_weight: {w} must be ≥ 0"));
        }
        for (key, v) in [("log_odds_hit", g.log_odds_hit), ("log_odds_miss", g.log_odds_miss)] {
            if !v.is_finite() {
                return Err(format!("grid.{key} = {v}: must be a number"));
            }
        }
        if !(g.log_odds_min.is_finite() && g.log_odds_max.is_finite() && g.log_odds_min < g.log_odds_max) {
            return Err(format!("grid.log_odds_min = {} must be below grid.log_odds_max = {}", g.log_odds_min, g.log_odds_max));
        }
        Ok(())
    }
}

/// One scan's share in a verification: its points (ego frame) and its candidates.
#[derive(Clone, Copy)]
pub struct ScanInput<'a> {
    /// Points in the ego frame.
    pub points: &'a PointScan,
    /// Candidates extracted from the same scan.
    pub candidates: &'a CandidateSet,
}

/// Evidence gathered for one candidate.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CandidateScore {
    /// Index of the scan (in the inputs) the candidate came from.
    pub scan: usize,
    /// Index of the candidate in that scan's set.
    pub candidate: usize,
    /// Identity feature in [0, 1].
    pub identity: f64,
    /// Sum of hit likelihoods.
    pub support: f64,
    /// Beams against.
    pub against: f64,
    /// Grid term.
    pub grid: f64,
    /// Bit `s` set when scan `s` supports the candidate.
    pub contributors: u32,
    /// Net evidence used for ranking: (support − weight · against) · grid term · shape weight,
    /// times `track_weight` when it matches a vehicle of the previous frame.
    pub net: f64,
    /// Accepted as a detection.
    pub verified: bool,
}

/// Counts from one verification.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct VerifyStats {
    /// Candidates scored.
    pub candidates: usize,
    /// Detections written.
    pub detections: usize,
    /// Scans beyond [`MAX_CONTRIBUTORS`] that were ignored.
    pub ignored_scans: usize,
    /// Verified vehicles beyond the detection capacity.
    pub overflow: usize,
    /// Candidates above the threshold rejected because they lie on the static map.
    pub on_static_map: usize,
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
    /// Distance of `(x, y)` to the segment.
    fn distance(&self, x: f64, y: f64) -> f64 {
        let (dx, dy) = (self.x1 - self.x0, self.y1 - self.y0);
        let len2 = dx * dx + dy * dy;
        let t = if len2 > 0.0 { (((x - self.x0) * dx + (y - self.y0) * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
        (x - self.x0 - t * dx).hypot(y - self.y0 - t * dy)
    }

    /// The segment in the frame of `pose` (map → ego).
    fn into_frame(self, pose: &Pose2) -> Self {
        let (c, s) = (pose.theta.cos(), pose.theta.sin());
        let f = |x: f64, y: f64| {
            let (dx, dy) = (x - pose.x, y - pose.y);
            (c * dx + s * dy, -s * dx + c * dy)
        };
        let ((x0, y0), (x1, y1)) = (f(self.x0, self.y0), f(self.x1, self.y1));
        Self { x0, y0, x1, y1 }
    }
}

/// The verifier: grid and scratch buffers, allocated once.
pub struct Verifier {
    config: VerifyConfig,
    grid: LocalGrid,
    ranges: Vec<f32>,
    scores: Vec<CandidateScore>,
    static_map: Vec<MapSegment>,
    static_local: Vec<MapSegment>,
    /// Vehicles verified in the previous frame (map frame).
    previous: Vec<Track>,
    /// The frame before, reused.
    older: Vec<Track>,
}

/// A vehicle verified in the previous frame (map frame) and where its track started.
#[derive(Debug, Clone, Copy)]
struct Track {
    x: f64,
    y: f64,
    theta: f64,
    loaded: u8,
    /// Position some frames back on the same track (the start, or up to 8 frames ago).
    ox: f64,
    oy: f64,
    age: u32,
}

/// A point of the ego frame at `ego_pose` in the map frame.
fn to_map(ego_pose: &Pose2, x: f64, y: f64) -> (f64, f64) {
    let (c, s) = (ego_pose.theta.cos(), ego_pose.theta.sin());
    (ego_pose.x + c * x - s * y, ego_pose.y + s * x + c * y)
}

/// Whether candidate `c` (ego frame at `ego_pose`) continues a vehicle of the previous frame:
/// centre within 0.25 m, and — once the track has moved 8 cm — a heading (mod π) within 25° of
/// its motion, whichever outline size (a one-sided view cannot tell the sizes apart, the motion
/// tells the orientation); before that, the same outline within 15° of the previous heading.
fn seen_before(previous: &[Track], ego_pose: &Pose2, c: &VehicleCandidate) -> bool {
    let (x, y) = to_map(ego_pose, c.pose.x, c.pose.y);
    let theta = c.pose.theta + ego_pose.theta;
    let mod_pi = |a: f64| wrap(2.0 * a).abs() / 2.0; // front/back are the same outline
    previous.iter().any(|t| {
        let (mx, my) = (t.x - t.ox, t.y - t.oy);
        let matches = if mx.hypot(my) > 0.08 {
            // Moving: the outline must lie along the motion, whichever size it was given.
            mod_pi(theta - my.atan2(mx)) <= 25f64.to_radians()
        } else {
            t.loaded == c.loaded && mod_pi(theta - t.theta) <= 15f64.to_radians()
        };
        (t.x - x).hypot(t.y - y) <= 0.25 && matches
    })
}

/// Whether `a` and `b` describe the same rectangle (front/back twins: headings π apart).
fn same_rectangle(a: &VehicleCandidate, b: &VehicleCandidate) -> bool {
    a.pose.x == b.pose.x
        && a.pose.y == b.pose.y
        && a.length == b.length
        && a.width == b.width
        && wrap(2.0 * (a.pose.theta - b.pose.theta)).abs() < 1e-9
}

/// A candidate's rectangle in the ego frame.
#[derive(Debug, Clone, Copy)]
struct Rect {
    cx: f64,
    cy: f64,
    cos: f64,
    sin: f64,
    half_length: f64,
    half_width: f64,
}

impl Rect {
    fn of(c: &VehicleCandidate, grow: f64) -> Self {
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
    fn local(&self, x: f64, y: f64) -> (f64, f64) {
        let (dx, dy) = (x - self.cx, y - self.cy);
        (self.cos * dx + self.sin * dy, -self.sin * dx + self.cos * dy)
    }

    /// Entry and exit distances of the ray `o + t·d` (slab method), if it crosses.
    fn ray(&self, o: (f64, f64), d: (f64, f64)) -> Option<(f64, f64)> {
        let (ox, oy) = self.local(o.0, o.1);
        let (dx, dy) = (self.cos * d.0 + self.sin * d.1, -self.sin * d.0 + self.cos * d.1);
        let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
        for (o, d, h) in [(ox, dx, self.half_length), (oy, dy, self.half_width)] {
            if d.abs() < 1e-12 {
                if o.abs() > h {
                    return None;
                }
            } else {
                let (a, b) = ((-h - o) / d, (h - o) / d);
                t0 = t0.max(a.min(b));
                t1 = t1.min(a.max(b));
            }
        }
        (t0 <= t1 && t1 > 0.0).then_some((t0.max(0.0), t1))
    }

    /// Whether segment `m` passes through the rectangle (clipped in its frame).
    fn crossed_by(&self, m: &MapSegment) -> bool {
        let (h, w) = (self.half_length, self.half_width);
        grid::clip(self.local(m.x0, m.y0), self.local(m.x1, m.y1), (-h, -w), (h, w)).is_some()
    }

    fn corners(&self) -> [(f64, f64); 4] {
        let (l, w) = (self.half_length, self.half_width);
        [(l, w), (-l, w), (-l, -w), (l, -w)]
            .map(|(x, y)| (self.cx + self.cos * x - self.sin * y, self.cy + self.sin * x + self.cos * y))
    }
}

fn wrap(a: f64) -> f64 {
    let t = a.rem_euclid(std::f64::consts::TAU);
    if t > std::f64::consts::PI {
        t - std::f64::consts::TAU
    } else {
        t
    }
}

impl Verifier {
    /// A verifier with its grid and buffers for up to [`MAX_CONTRIBUTORS`] scans.
    pub fn new(config: VerifyConfig) -> Self {
        Self {
            config,
            grid: LocalGrid::new(config.grid),
            ranges: vec![f32::NAN; MAX_CONTRIBUTORS * MAX_BEAMS],
            scores: Vec::with_capacity(MAX_CONTRIBUTORS * swarm_schemas::MAX_CANDIDATES),
            static_map: Vec::new(),
            static_local: Vec::new(),
            previous: Vec::with_capacity(swarm_schemas::MAX_DETECTIONS),
            older: Vec::with_capacity(swarm_schemas::MAX_DETECTIONS),
        }
    }

    /// Keeps the vehicles of `out` (verified at `ego_pose`) for the next frame's ranking.
    pub fn remember(&mut self, ego_pose: &Pose2, out: &DetectionSet) {
        std::mem::swap(&mut self.previous, &mut self.older);
        self.previous.clear();
        for d in out.detections.iter().take(self.previous.capacity()) {
            let (x, y) = to_map(ego_pose, d.pose.x, d.pose.y);
            let before = self
                .older
                .iter()
                .filter(|o| (o.x - x).hypot(o.y - y) <= 0.25)
                .min_by(|a, b| (a.x - x).hypot(a.y - y).total_cmp(&(b.x - x).hypot(b.y - y)));
            let (ox, oy, age) = match before {
                // Keep the track's origin up to 8 frames back: the motion over 0.3 s beats noise.
                Some(o) if o.age < 8 => (o.ox, o.oy, o.age + 1),
                Some(o) => (o.ox + (o.x - o.ox) / 8.0, o.oy + (o.y - o.oy) / 8.0, o.age),
                None => (x, y, 0),
            };
            self.previous.push(Track { x, y, theta: d.pose.theta + ego_pose.theta, loaded: d.loaded, ox, oy, age });
        }
    }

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
    fn on_static_map(&self, c: &VehicleCandidate) -> bool {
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

    /// Parameters.
    pub fn config(&self) -> &VerifyConfig {
        &self.config
    }

    /// The fused grid of the last verification (cells are evaluated when read).
    pub fn grid(&mut self) -> &mut LocalGrid {
        &mut self.grid
    }

    /// Evidence of every candidate of the last verification.
    pub fn scores(&self) -> &[CandidateScore] {
        &self.scores
    }

    /// Fuses `inputs` (the ego scan first, then merged foreign scans) and writes the verified
    /// vehicles to `out`. `ego_pose` is the ego's map pose, for [`Detection::map_pose`].
    pub fn verify(&mut self, ego_pose: &Pose2, inputs: &[ScanInput<'_>], out: &mut DetectionSet) -> VerifyStats {
        let mut stats = VerifyStats::default();
        let used = inputs.len().min(MAX_CONTRIBUTORS);
        stats.ignored_scans = inputs.len() - used;
        let inputs = &inputs[..used];
        out.detections.clear();
        out.merged_scans = used.saturating_sub(1) as u32;
        if let Some(first) = inputs.first() {
            out.header = first.points.header;
        }

        self.static_local.clear();
        self.static_local.extend(self.static_map.iter().map(|m| m.into_frame(ego_pose)));
        self.grid.begin();
        for (s, input) in inputs.iter().enumerate() {
            self.grid.add(input.points);
            let table = &mut self.ranges[s * MAX_BEAMS..(s + 1) * MAX_BEAMS];
            table.fill(f32::NAN);
            for p in input.points.points.iter() {
                if let Some(slot) = table.get_mut(p.beam as usize) {
                    *slot = p.range;
                }
            }
        }

        self.scores.clear();
        for (s, input) in inputs.iter().enumerate() {
            let set = input.candidates.candidates.as_slice();
            for (k, c) in set.iter().enumerate() {
                // Front and back twins (classify emits them in a row) are one rectangle: the
                // same beams and cells judge both, so the evidence is taken once.
                let twin = k.checked_sub(1).map(|p| &set[p]).is_some_and(|p| same_rectangle(p, c));
                let score = match self.scores.last() {
                    Some(prev) if twin => CandidateScore { candidate: k, ..*prev },
                    _ => self.score(inputs, c, s, k),
                };
                self.scores.push(score);
            }
        }
        stats.candidates = self.scores.len();

        // Best first by net evidence, so that of overlapping outlines the one explaining the
        // most beams with the fewest contradictions wins.
        let w = self.config.against_weight;
        let shape_weight = self.config.shape_weight;
        let track = self.config.track_weight;
        for i in 0..self.scores.len() {
            let sc = self.scores[i];
            let c = &inputs[sc.scan].candidates.candidates[sc.candidate];
            let mut net = (sc.support - w * sc.against) * sc.grid * shape_weight.get(c.shape as usize).copied().unwrap_or(0.0);
            if net > 0.0 && seen_before(&self.previous, ego_pose, c) {
                net *= track;
            }
            self.scores[i].net = net;
        }
        // Unstable sort: the stable one allocates; the index tie-break keeps it deterministic.
        self.scores.sort_unstable_by(|a, b| b.net.total_cmp(&a.net).then((a.scan, a.candidate).cmp(&(b.scan, b.candidate))));
        let cfg = self.config;
        for i in 0..self.scores.len() {
            let sc = self.scores[i];
            if sc.identity < cfg.threshold || sc.support < cfg.min_support {
                continue;
            }
            let c = inputs[sc.scan].candidates.candidates[sc.candidate];
            // A side cut by an occluder looks the same at a rack's corner as at a vehicle's: one
            // view cannot tell them apart, so it needs a second scan's support.
            if c.shape == CandidateShape::OccludedSide as u8 && sc.contributors.count_ones() < 2 {
                continue;
            }
            let taken = out.detections.iter().any(|d| (d.pose.x - c.pose.x).hypot(d.pose.y - c.pose.y) < cfg.suppression_radius);
            if taken {
                continue;
            }
            if !self.static_local.is_empty() && self.on_static_map(&c) {
                stats.on_static_map += 1;
                continue;
            }
            let detection = self.detection(inputs, ego_pose, i, &c);
            if out.detections.push(detection).is_err() {
                stats.overflow += 1;
            } else {
                self.scores[i].verified = true;
            }
        }
        stats.detections = out.detections.len();
        stats
    }

    fn detection(&self, inputs: &[ScanInput<'_>], ego_pose: &Pose2, best: usize, c: &VehicleCandidate) -> Detection {
        // Inverse-variance average over candidates that describe the same rectangle.
        let (mut wx, mut wy, mut wsum) = (0.0, 0.0, 0.0);
        let (mut hs, mut hc, mut hsum) = (0.0, 0.0, 0.0);
        let mut contributors = 0u32;
        for sc in &self.scores {
            if sc.identity < self.config.threshold {
                continue;
            }
            let o = &inputs[sc.scan].candidates.candidates[sc.candidate];
            let same = o.loaded == c.loaded
                && (o.pose.x - c.pose.x).hypot(o.pose.y - c.pose.y) < 0.1
                && wrap(2.0 * (o.pose.theta - c.pose.theta)).abs() < 2.0 * 5f64.to_radians();
            if !same {
                continue;
            }
            contributors |= sc.contributors;
            let w = 1.0 / (o.position_sigma as f64).max(1e-3).powi(2);
            wx += w * o.pose.x;
            wy += w * o.pose.y;
            wsum += w;
            // Average headings modulo π (front/back twins agree).
            let wh = 1.0 / (o.heading_sigma as f64).max(1e-4).powi(2);
            let d = wrap(2.0 * (o.pose.theta - c.pose.theta)) / 2.0;
            hs += wh * d.sin();
            hc += wh * d.cos();
            hsum += wh;
        }
        let sc = &self.scores[best];
        let pose = Pose2::new(wx / wsum, wy / wsum, wrap(c.pose.theta + hs.atan2(hc)));
        let (mx, my) = to_map(ego_pose, pose.x, pose.y);
        let map_pose = Pose2::new(mx, my, wrap(ego_pose.theta + pose.theta));
        let mut d = Detection {
            pose,
            map_pose,
            position_sigma: (1.0 / wsum).sqrt() as f32,
            heading_sigma: (1.0 / hsum).sqrt() as f32,
            identity: sc.identity as f32,
            loaded: c.loaded,
            heading_resolved: 0,
            reserved: 0,
            ..Default::default()
        };
        for (s, input) in inputs.iter().enumerate() {
            if contributors & (1 << s) != 0 {
                let _ = d.contributors.push(input.points.header.vehicle_id);
            }
        }
        d
    }

    fn score(&mut self, inputs: &[ScanInput<'_>], c: &VehicleCandidate, scan: usize, candidate: usize) -> CandidateScore {
        let cfg = &self.config;
        let rect = Rect::of(c, 0.0);
        let grown = Rect::of(c, cfg.margin);
        let sigma = (cfg.model.sigma_hit.powi(2) + cfg.outline_sigma.powi(2)).sqrt();
        let band = 3.0 * sigma;
        let (mut support, mut against) = (0.0, 0.0);
        let mut contributors = 0u32;
        for (s, input) in inputs.iter().enumerate() {
            let p = input.points;
            let (sx, sy, st) = (p.sensor_pose.x, p.sensor_pose.y, p.sensor_pose.theta);
            let (lx, ly) = grown.local(sx, sy);
            if lx.abs() <= grown.half_length && ly.abs() <= grown.half_width {
                continue; // the sensor sits inside: this scan cannot judge it
            }
            // Angular span of the grown rectangle seen from the sensor.
            let centre_angle = (grown.cy - sy).atan2(grown.cx - sx);
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for (x, y) in grown.corners() {
                let d = wrap((y - sy).atan2(x - sx) - centre_angle);
                lo = lo.min(d);
                hi = hi.max(d);
            }
            let inc = p.angle_increment as f64;
            if inc <= 0.0 || p.beam_count == 0 {
                continue;
            }
            let beam_of = |a: f64| (wrap(a - st) - p.angle_min as f64) / inc;
            let first = beam_of(centre_angle + lo).ceil().max(0.0);
            let last = beam_of(centre_angle + hi).floor().min(p.beam_count as f64 - 1.0);
            if first > last {
                continue;
            }
            let table = &self.ranges[s * MAX_BEAMS..(s + 1) * MAX_BEAMS];
            let mut scan_support = 0.0;
            for (beam, &range) in table.iter().enumerate().take(last as usize + 1).skip(first as usize) {
                let a = st + p.angle_min as f64 + beam as f64 * inc;
                let d = (a.cos(), a.sin());
                let Some((grown_in, grown_out)) = grown.ray((sx, sy), d) else { continue };
                let z = range as f64;
                match rect.ray((sx, sy), d) {
                    Some((t_in, _)) => {
                        if z.is_nan() {
                            against += 1.0; // no return where the outline should reflect
                        } else if z < t_in - band {
                            // occluded: something in front of the outline
                        } else if z <= t_in + band {
                            // A hit: it supports the outline by its likelihood; it never
                            // speaks against it (that is what beams through or beside do).
                            scan_support += (-0.5 * ((z - t_in) / sigma).powi(2)).exp();
                        } else {
                            against += 1.0; // the beam went through where the body should be
                        }
                    }
                    None => {
                        // Only the margin: a return there is unexplained by this outline, unless
                        // it lies so close that the outline's own position error explains it.
                        if !z.is_nan() && z >= grown_in && z <= grown_out {
                            let (u, v) = rect.local(sx + z * d.0, sy + z * d.1);
                            let outside = (u.abs() - rect.half_length).max(v.abs() - rect.half_width);
                            if outside > cfg.margin_tolerance {
                                against += 1.0;
                            }
                        }
                    }
                }
            }
            if scan_support > 0.5 {
                contributors |= 1 << s;
            }
            support += scan_support;
        }
        let beam_term = if support + against > 0.0 { support / (support + against) } else { 0.0 };
        // A scanning vehicle's own rays start inside its outline and clear its interior cells:
        // the interior test does not apply to a candidate that holds a contributing sensor.
        let holds_sensor = inputs.iter().any(|i| {
            let (u, v) = grown.local(i.points.sensor_pose.x, i.points.sensor_pose.y);
            u.abs() <= grown.half_length && v.abs() <= grown.half_width
        });
        let grid_term = self.grid_term(c, holds_sensor);
        CandidateScore {
            scan,
            candidate,
            identity: beam_term * grid_term,
            support,
            against,
            grid: grid_term,
            contributors,
            net: 0.0,
            verified: false,
        }
    }

    /// `exp(−occupied ring cells / scale) · (1 − free share of the interior)`.
    fn grid_term(&mut self, c: &VehicleCandidate, holds_sensor: bool) -> f64 {
        let e = self.grid_evidence(c);
        if !e.inside_grid {
            return 0.0; // not entirely inside the grid: cannot be verified
        }
        let free_share = if e.interior == 0 || holds_sensor { 0.0 } else { e.interior_free as f64 / e.interior as f64 };
        // A vehicle stands free: every occupied cell around it counts (a surface going on past
        // the outline is a wall or rack, not a vehicle), so the ring term decays per cell.
        (-(e.ring_occupied as f64) / self.config.ring_cells_scale).exp() * (1.0 - free_share)
    }

    /// Grid cells around and inside a candidate's outline, by state.
    pub fn grid_evidence(&mut self, c: &VehicleCandidate) -> GridEvidence {
        let cfg = &self.config;
        let rect = Rect::of(c, 0.0);
        let outer = Rect::of(c, cfg.ring_outer);
        let (mut min_x, mut min_y, mut max_x, mut max_y) = (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
        for (x, y) in outer.corners() {
            min_x = min_x.min(x);
            min_y = min_y.min(y);
            max_x = max_x.max(x);
            max_y = max_y.max(y);
        }
        let mut e = GridEvidence::default();
        let (Some((i0, j0)), Some((i1, j1))) = (self.grid.cell(min_x, min_y), self.grid.cell(max_x, max_y)) else {
            return e;
        };
        e.inside_grid = true;
        for j in j0..=j1 {
            for i in i0..=i1 {
                let (x, y) = self.grid.cell_centre(i, j);
                let (u, v) = rect.local(x, y);
                let (du, dv) = (u.abs() - rect.half_length, v.abs() - rect.half_width);
                // Only the cells that count are evaluated.
                if du <= -cfg.interior_inset && dv <= -cfg.interior_inset {
                    e.interior += 1;
                    e.interior_free += (self.grid.log_odds(i, j) < cfg.free_log_odds) as u32;
                } else if du.max(dv) >= cfg.ring_inner && du <= cfg.ring_outer && dv <= cfg.ring_outer {
                    e.ring += 1;
                    e.ring_occupied += (self.grid.log_odds(i, j) > cfg.occupied_log_odds) as u32;
                }
            }
        }
        e
    }
}

/// Cell counts behind the grid term.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GridEvidence {
    /// The ring lies entirely inside the grid.
    pub inside_grid: bool,
    /// Cells in the ring around the outline.
    pub ring: u32,
    /// Of those, occupied.
    pub ring_occupied: u32,
    /// Cells inside the outline.
    pub interior: u32,
    /// Of those, free.
    pub interior_free: u32,
}

#[cfg(test)]
mod tests;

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
    points.sensor_pose = Pose2::new(x, y, wrap(points.sensor_pose.theta + dtheta));
    points.frame_pose = *to;
    for cand in candidates.candidates.as_mut_slice() {
        let (x, y) = apply(cand.pose.x, cand.pose.y);
        cand.pose = Pose2::new(x, y, wrap(cand.pose.theta + dtheta));
    }
    candidates.frame_pose = *to;
}

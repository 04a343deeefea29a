//! Global localisation: where in the map does this scan fit, with no pose to start from (at
//! start-up without an initial pose, or once lost). An exhaustive correlative search (Olson 2009,
//! the basis of Cartographer's and Karto's matchers) over every free position of the map on a
//! grid and every heading, scoring a subset of the beams against a likelihood field of the map,
//! with a bound that abandons a pose once it cannot reach the best ones; the best few are then
//! refined by the scan-to-map matcher and the best fit wins.

use serde::{Deserialize, Serialize};
use swarm_schemas::Pose2;

/// Parameters of the global search.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GlobalConfig {
    /// Position step of the search (m): 0.4, so that the nearest grid pose lies within 0.28 m,
    /// inside the refining matcher's first gate (0.6 m) with the heading step's lever.
    pub step_xy: f64,
    /// Heading step (rad): 4°: the nearest heading is within 2°, 0.35 m at 10 m.
    pub step_theta: f64,
    /// Beams scored per pose (spread evenly over the valid ones).
    pub beams: usize,
    /// σ of the likelihood field (m): about the nearest grid pose's offset, so that the right
    /// place still scores.
    pub sigma: f64,
    /// Poses refined by the matcher (each a few tens of microseconds): enough that the right
    /// place is among them when the coarse grid scores a look-alike higher.
    pub candidates: usize,
    /// Closest a position may come to the map to be searched (m): a vehicle's half width.
    pub clearance: f64,
    /// Share of the beams that must lie on the map after refining for a pose to be taken.
    pub accept_share: f64,
    /// A pose is taken only when every other refined pose more than a metre or 10° from it fits
    /// by at least this share less: two places that fit alike are not told apart by this scan.
    pub ambiguity_margin: f64,
}

impl Default for GlobalConfig {
    fn default() -> Self {
        Self {
            step_xy: 0.4,
            step_theta: 4f64.to_radians(),
            beams: 60,
            sigma: 0.2,
            candidates: 32,
            clearance: 0.25,
            accept_share: 0.7,
            ambiguity_margin: 0.05,
        }
    }
}

impl GlobalConfig {
    /// Refuses values the search cannot work with, naming the key.
    pub fn validate(&self) -> Result<(), String> {
        swarm_schemas::validate::positive(
            "global.",
            &[
                ("step_xy", self.step_xy),
                ("step_theta", self.step_theta),
                ("sigma", self.sigma),
                ("accept_share", self.accept_share),
            ],
        )?;
        if self.beams == 0 || self.candidates == 0 || !(self.clearance >= 0.0) {
            return Err("global.beams and global.candidates must be ≥ 1, global.clearance ≥ 0".into());
        }
        Ok(())
    }
}

/// Cell of the likelihood field (m).
pub const FIELD_CELL: f64 = 0.05;
/// Distances beyond this are stored as this (m): the likelihood is nil there, and ray marching
/// steps at most this far.
const FIELD_REACH: f64 = 1.0;

/// The map as a likelihood field and the positions worth searching.
#[derive(Debug, Clone)]
pub struct GlobalMatcher {
    config: GlobalConfig,
    field: Vec<f32>,
    /// Distance to the nearest map segment per cell (m).
    distances: Vec<f32>,
    origin: (f64, f64),
    columns: usize,
    rows: usize,
    positions: Vec<(f64, f64)>,
    rotated: Vec<(f64, f64)>,
    best: Vec<(f32, Pose2)>,
}

impl GlobalMatcher {
    /// A matcher of the map `segments` `[x0, y0, x1, y1]`.
    pub fn new(segments: &[[f64; 4]], config: GlobalConfig) -> Self {
        let segments: Vec<[f64; 4]> = segments.iter().copied().filter(|s| s.iter().all(|v| v.is_finite())).collect();
        let (mut lo, mut hi) = ((f64::INFINITY, f64::INFINITY), (f64::NEG_INFINITY, f64::NEG_INFINITY));
        for s in &segments {
            lo = (lo.0.min(s[0]).min(s[2]), lo.1.min(s[1]).min(s[3]));
            hi = (hi.0.max(s[0]).max(s[2]), hi.1.max(s[1]).max(s[3]));
        }
        let empty = segments.is_empty() || !(hi.0 - lo.0 < 1e4 && hi.1 - lo.1 < 1e4);
        let margin = 3.0 * config.sigma;
        let origin = if empty { (0.0, 0.0) } else { (lo.0 - margin, lo.1 - margin) };
        let (columns, rows) = if empty {
            (0, 0)
        } else {
            (
                ((hi.0 - lo.0 + 2.0 * margin) / FIELD_CELL).ceil() as usize + 1,
                ((hi.1 - lo.1 + 2.0 * margin) / FIELD_CELL).ceil() as usize + 1,
            )
        };
        // Distances up to FIELD_REACH, segment by segment over the cells around it (a few
        // thousand cells per segment, instead of every segment for every cell).
        let mut distances = vec![FIELD_REACH as f32; columns * rows];
        for seg in &segments {
            let (dx, dy) = (seg[2] - seg[0], seg[3] - seg[1]);
            let len2 = (dx * dx + dy * dy).max(1e-12);
            let cell = |v: f64, o: f64, n: usize| (((v - o) / FIELD_CELL).floor().max(0.0) as usize).min(n.saturating_sub(1));
            let (i0, i1) = (
                cell(seg[0].min(seg[2]) - FIELD_REACH, origin.0, columns),
                cell(seg[0].max(seg[2]) + FIELD_REACH, origin.0, columns),
            );
            let (j0, j1) =
                (cell(seg[1].min(seg[3]) - FIELD_REACH, origin.1, rows), cell(seg[1].max(seg[3]) + FIELD_REACH, origin.1, rows));
            for j in j0..=j1.min(rows.saturating_sub(1)) {
                for i in i0..=i1.min(columns.saturating_sub(1)) {
                    let (x, y) = (origin.0 + i as f64 * FIELD_CELL, origin.1 + j as f64 * FIELD_CELL);
                    let t = (((x - seg[0]) * dx + (y - seg[1]) * dy) / len2).clamp(0.0, 1.0);
                    let d = (x - seg[0] - t * dx).hypot(y - seg[1] - t * dy) as f32;
                    let slot = &mut distances[j * columns + i];
                    *slot = slot.min(d);
                }
            }
        }
        let field: Vec<f32> = distances.iter().map(|&d| (-0.5 * (d as f64 / config.sigma).powi(2)).exp() as f32).collect();
        let mut positions = Vec::new();
        if !empty {
            let at = |x: f64, y: f64| {
                let (i, j) = (((x - origin.0) / FIELD_CELL).round() as usize, ((y - origin.1) / FIELD_CELL).round() as usize);
                distances.get(j * columns + i.min(columns - 1)).copied().unwrap_or(0.0) as f64
            };
            let mut y = lo.1 + config.step_xy / 2.0;
            while y < hi.1 {
                let mut x = lo.0 + config.step_xy / 2.0;
                while x < hi.0 {
                    if at(x, y) >= config.clearance {
                        positions.push((x, y));
                    }
                    x += config.step_xy;
                }
                y += config.step_xy;
            }
        }
        Self { config, field, distances, origin, columns, rows, positions, rotated: Vec::new(), best: Vec::new() }
    }

    /// Positions searched.
    pub fn positions(&self) -> usize {
        self.positions.len()
    }

    /// Distance (m) from `(x, y)` to the nearest map segment; `None` outside the field.
    pub fn distance(&self, x: f64, y: f64) -> Option<f64> {
        let i = ((x - self.origin.0) / FIELD_CELL).round();
        let j = ((y - self.origin.1) / FIELD_CELL).round();
        (i >= 0.0 && j >= 0.0 && (i as usize) < self.columns && (j as usize) < self.rows)
            .then(|| self.distances[j as usize * self.columns + i as usize] as f64)
    }

    /// Where a ray from `from` along the unit `direction` first comes within a field cell of
    /// the map past `start` metres, marching by the distance to it (sphere tracing); `None`
    /// within `limit` metres.
    pub fn ray_to_map(&self, from: (f64, f64), direction: (f64, f64), start: f64, limit: f64) -> Option<f64> {
        let mut t = start;
        while t < limit {
            let d = self.distance(from.0 + t * direction.0, from.1 + t * direction.1)?;
            if d < FIELD_CELL {
                return Some(t);
            }
            t += d.max(FIELD_CELL);
        }
        None
    }

    fn likelihood(&self, x: f64, y: f64) -> f32 {
        let i = ((x - self.origin.0) / FIELD_CELL).round();
        let j = ((y - self.origin.1) / FIELD_CELL).round();
        if i >= 0.0 && j >= 0.0 && (i as usize) < self.columns && (j as usize) < self.rows {
            self.field[j as usize * self.columns + i as usize]
        } else {
            0.0
        }
    }

    /// The best-scoring poses for `points` (the scan in the vehicle frame), best first, at most
    /// `candidates` of them, each at least a position step or 10° from the others.
    pub fn search(&mut self, points: &[(f64, f64)]) -> &[(f32, Pose2)] {
        self.best.clear();
        if points.is_empty() || self.positions.is_empty() {
            return &self.best;
        }
        let stride = (points.len() / self.config.beams.max(1)).max(1);
        let used: Vec<(f64, f64)> = points.iter().step_by(stride).copied().collect();
        let n = used.len();
        // Keep more than asked for, so that neighbours of one peak do not crowd out the others.
        let keep = self.config.candidates * 8;
        let mut floor = 0f32;
        let headings = (std::f64::consts::TAU / self.config.step_theta).round().max(1.0) as usize;
        for h in 0..headings {
            let theta = swarm_schemas::wrap_angle(h as f64 * std::f64::consts::TAU / headings as f64);
            let (c, s) = (theta.cos(), theta.sin());
            self.rotated.clear();
            self.rotated.extend(used.iter().map(|&(x, y)| (c * x - s * y, s * x + c * y)));
            for &(px, py) in &self.positions {
                let mut score = 0f32;
                for (k, &(rx, ry)) in self.rotated.iter().enumerate() {
                    score += self.likelihood(px + rx, py + ry);
                    // Bound: even if every remaining beam fitted perfectly, not among the best.
                    if k % 16 == 15 && self.best.len() == keep && score + (n - k - 1) as f32 <= floor {
                        break;
                    }
                }
                if self.best.len() < keep || score > floor {
                    if self.best.len() == keep {
                        self.best.pop();
                    }
                    let at = self.best.partition_point(|(b, _)| *b >= score);
                    self.best.insert(at, (score, Pose2::new(px, py, theta)));
                    floor = self.best.last().map_or(0.0, |b| b.0);
                }
            }
        }
        // Non-maximum suppression.
        let mut kept: Vec<(f32, Pose2)> = Vec::with_capacity(self.config.candidates);
        for &(score, pose) in &self.best {
            let distinct = kept.iter().all(|(_, k)| {
                (k.x - pose.x).hypot(k.y - pose.y) > self.config.step_xy * 1.5
                    || swarm_schemas::wrap_angle(k.theta - pose.theta).abs() > 10f64.to_radians()
            });
            if distinct && kept.len() < self.config.candidates {
                kept.push((score / n as f32, pose));
            }
        }
        self.best = kept;
        &self.best
    }
}

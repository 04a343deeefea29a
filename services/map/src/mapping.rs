//! The mapping pass (`swarm map build --scan-match`): each scan's pose re-estimated by matching
//! it against the scans placed before it, predicted by the recorded pose change since the last
//! one. A log's odometry drifts (laserazosSM3's shows its corridors twice, turned against each
//! other); matched scans do not, as far as each new scan overlaps what came before.
//!
//! Method: real-time correlative scan matching (Olson, "Real-time correlative scan matching",
//! ICRA 2009). The returns placed so far form a likelihood field: each raises the cells around it
//! to `exp(−d²/2σ²)` (the largest value wins, so a wall seen a hundred times weighs as one seen
//! once). Every pose of a window around the prediction (one-cell steps, `step_theta` headings) is
//! scored by the mean field value at the scan's returns; the best is refined on grids of half the
//! step, four times, reading the field bilinearly. A scan that scores below `min_score` keeps its
//! prediction (counted: its view did not overlap enough).
//!
//! It is a different matcher from the localisation's (Gauss–Newton on point-to-wall distances
//! against walls extracted from the built grid, `swarm_transform::MapAligner`): a search on the
//! raw returns, with no walls, no gradients and no prior. That is why its poses can serve as the
//! reference the localisation of the same log is compared with (`swarm map localise`).

use swarm_schemas::{LaserScan, Pose2};

/// Parameters of the mapping pass. Defaults: the sensor (an indoor scanner's range noise of
/// about 1 cm) and the recorded motion (odometry errors of a few centimetres and degrees between
/// scans taken some 10 cm apart).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MappingConfig {
    /// Cell size of the likelihood field (m): 2 cm, twice the range noise; the refinement reads
    /// it bilinearly below that.
    pub resolution: f64,
    /// σ of each return's likelihood (m): 3 cm, range noise and a cell.
    pub sigma: f64,
    /// Half width of the position window (m): 0.25, several times an increment's odometry error.
    pub window_xy: f64,
    /// Half width of the heading window (rad): 6°, a turning increment's odometry error with margin.
    pub window_theta: f64,
    /// Heading step of the search (rad): 0.5°, 4 cm at 5 m, inside the field's σ.
    pub step_theta: f64,
    /// Mean field value at the returns below which a match is not taken: 0.25, a quarter of the
    /// returns on what came before (a new room seen through a door scores less).
    pub min_score: f64,
    /// Returns farther than this are not matched (m): the angle error grows with range.
    pub max_range: f64,
}

impl Default for MappingConfig {
    fn default() -> Self {
        Self {
            resolution: 0.02,
            sigma: 0.03,
            window_xy: 0.25,
            window_theta: 6f64.to_radians(),
            step_theta: 0.5f64.to_radians(),
            min_score: 0.25,
            max_range: 20.0,
        }
    }
}

/// One scan's pose from the mapping pass.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MappedPose {
    /// The vehicle's pose (the map frame: the first scan's recorded pose).
    pub pose: Pose2,
    /// Mean likelihood of the returns at it (0…1); 0 for the first scan.
    pub score: f64,
    /// Whether the match was taken (otherwise the prediction is the pose).
    pub matched: bool,
}

/// What the mapping pass did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MappingCounts {
    /// Scans matched.
    pub matched: usize,
    /// Scans that kept their prediction (too little overlap, or too few returns).
    pub unmatched: usize,
}

/// A grid of likelihoods that grows to hold every return.
struct LikelihoodField {
    resolution: f64,
    origin: (f64, f64),
    width: usize,
    height: usize,
    values: Vec<f32>,
}

impl LikelihoodField {
    fn cell(&self, x: f64, y: f64) -> (i64, i64) {
        (((x - self.origin.0) / self.resolution).floor() as i64, ((y - self.origin.1) / self.resolution).floor() as i64)
    }

    fn at(&self, i: i64, j: i64) -> f32 {
        if i < 0 || j < 0 || i >= self.width as i64 || j >= self.height as i64 {
            return 0.0;
        }
        self.values[j as usize * self.width + i as usize]
    }

    /// The field at `(x, y)`, bilinear between cell centres.
    fn bilinear(&self, x: f64, y: f64) -> f64 {
        let u = (x - self.origin.0) / self.resolution - 0.5;
        let v = (y - self.origin.1) / self.resolution - 0.5;
        let (i, j) = (u.floor(), v.floor());
        let (fu, fv) = (u - i, v - j);
        let (i, j) = (i as i64, j as i64);
        let a = self.at(i, j) as f64 * (1.0 - fu) + self.at(i + 1, j) as f64 * fu;
        let b = self.at(i, j + 1) as f64 * (1.0 - fu) + self.at(i + 1, j + 1) as f64 * fu;
        a * (1.0 - fv) + b * fv
    }

    /// Grows the grid (by at least `margin` m each way it must) to hold `[x0, x1] × [y0, y1]`.
    fn hold(&mut self, (x0, y0, x1, y1): (f64, f64, f64, f64), margin: f64) {
        let res = self.resolution;
        let (hi_x, hi_y) = (self.origin.0 + self.width as f64 * res, self.origin.1 + self.height as f64 * res);
        if self.width > 0 && x0 >= self.origin.0 && y0 >= self.origin.1 && x1 < hi_x && y1 < hi_y {
            return;
        }
        let (nx0, ny0) = if self.width == 0 {
            (x0 - margin, y0 - margin)
        } else {
            (
                if x0 < self.origin.0 { x0 - margin } else { self.origin.0 },
                if y0 < self.origin.1 { y0 - margin } else { self.origin.1 },
            )
        };
        let (nx1, ny1) = if self.width == 0 {
            (x1 + margin, y1 + margin)
        } else {
            (if x1 >= hi_x { x1 + margin } else { hi_x }, if y1 >= hi_y { y1 + margin } else { hi_y })
        };
        // Whole cells, so that the old cells keep their place.
        let (ox, oy) = (
            self.origin.0 - ((self.origin.0 - nx0) / res).ceil() * res,
            self.origin.1 - ((self.origin.1 - ny0) / res).ceil() * res,
        );
        let (w, h) = (((nx1 - ox) / res).ceil() as usize, ((ny1 - oy) / res).ceil() as usize);
        let mut values = vec![0f32; w * h];
        let (di, dj) = (((self.origin.0 - ox) / res).round() as usize, ((self.origin.1 - oy) / res).round() as usize);
        for j in 0..self.height {
            let row = &self.values[j * self.width..(j + 1) * self.width];
            values[(j + dj) * w + di..(j + dj) * w + di + self.width].copy_from_slice(row);
        }
        (self.origin, self.width, self.height, self.values) = ((ox, oy), w, h, values);
    }

    /// Raises the cells within 3σ of `(x, y)` to the return's likelihood.
    fn add_return(&mut self, x: f64, y: f64, sigma: f64) {
        let reach = (3.0 * sigma / self.resolution).ceil() as i64;
        let (ci, cj) = self.cell(x, y);
        for j in cj - reach..=cj + reach {
            for i in ci - reach..=ci + reach {
                if i < 0 || j < 0 || i >= self.width as i64 || j >= self.height as i64 {
                    continue;
                }
                let cx = self.origin.0 + (i as f64 + 0.5) * self.resolution;
                let cy = self.origin.1 + (j as f64 + 0.5) * self.resolution;
                let d2 = (cx - x).powi(2) + (cy - y).powi(2);
                let value = (-d2 / (2.0 * sigma * sigma)).exp() as f32;
                let k = j as usize * self.width + i as usize;
                self.values[k] = self.values[k].max(value);
            }
        }
    }
}

/// The mapping pass over a sequence of scans.
pub struct ScanMatchingMapper {
    config: MappingConfig,
    field: LikelihoodField,
    /// The last scan's recorded pose and its mapped pose.
    last: Option<(Pose2, Pose2)>,
    counts: MappingCounts,
    points: Vec<(f64, f64)>,
    rotated: Vec<(f64, f64)>,
}

/// Fewest returns a scan needs to be matched.
const MIN_RETURNS: usize = 20;

impl ScanMatchingMapper {
    /// A mapping pass with `config`.
    pub fn new(config: MappingConfig) -> Self {
        let field =
            LikelihoodField { resolution: config.resolution, origin: (0.0, 0.0), width: 0, height: 0, values: Vec::new() };
        Self { config, field, last: None, counts: MappingCounts::default(), points: Vec::new(), rotated: Vec::new() }
    }

    /// What it did so far.
    pub fn counts(&self) -> MappingCounts {
        self.counts
    }

    /// The pose of `scan`, whose recorded pose (odometry) is `recorded`; the scan then joins
    /// the field. The first scan keeps its recorded pose: it fixes the map's frame.
    pub fn add(&mut self, recorded: Pose2, scan: &LaserScan) -> MappedPose {
        self.points.clear();
        let max_range = self.config.max_range;
        self.points.extend(crate::MapBuilder::endpoints(&Pose2::default(), scan).1.filter(|(x, y)| x.hypot(*y) <= max_range));
        let predicted = match self.last {
            Some((last_recorded, last_mapped)) => last_mapped.compose(&last_recorded.between(&recorded)),
            None => recorded,
        };
        let mut out = MappedPose { pose: predicted, score: 0.0, matched: false };
        if self.last.is_some() {
            if self.points.len() >= MIN_RETURNS {
                let (pose, score) = self.search(&predicted);
                out.score = score;
                if score >= self.config.min_score {
                    out.pose = pose;
                    out.matched = true;
                }
            }
            if out.matched {
                self.counts.matched += 1;
            } else {
                self.counts.unmatched += 1;
            }
        }
        self.insert(&out.pose);
        self.last = Some((recorded, out.pose));
        out
    }

    /// Places the scan's returns at `pose` into the field.
    fn insert(&mut self, pose: &Pose2) {
        let placed: Vec<(f64, f64)> = self.points.iter().map(|&(x, y)| pose.apply(x, y)).collect();
        let Some(bounds) = bounds(&placed) else { return };
        self.field.hold(bounds, 10.0);
        for (x, y) in placed {
            self.field.add_return(x, y, self.config.sigma);
        }
    }

    /// The best pose near `predicted` and its score.
    fn search(&mut self, predicted: &Pose2) -> (Pose2, f64) {
        let c = self.config;
        let steps_xy = (c.window_xy / c.resolution).round() as i64;
        let steps_theta = (c.window_theta / c.step_theta).round() as i64;
        let n = self.points.len() as f64;
        let (mut best, mut best_score) = (*predicted, f64::NEG_INFINITY);
        // Coarse: every heading of the window; per heading the returns' cells at the predicted
        // position once, then every one-cell shift of them.
        let mut cells: Vec<(i64, i64)> = Vec::with_capacity(self.points.len());
        for t in -steps_theta..=steps_theta {
            let theta = predicted.theta + t as f64 * c.step_theta;
            let at = Pose2::new(predicted.x, predicted.y, theta);
            cells.clear();
            cells.extend(self.points.iter().map(|&(x, y)| {
                let (wx, wy) = at.apply(x, y);
                self.field.cell(wx, wy)
            }));
            for dj in -steps_xy..=steps_xy {
                for di in -steps_xy..=steps_xy {
                    let score: f64 = cells.iter().map(|&(i, j)| self.field.at(i + di, j + dj) as f64).sum::<f64>() / n;
                    if score > best_score {
                        best_score = score;
                        best = Pose2::new(predicted.x + di as f64 * c.resolution, predicted.y + dj as f64 * c.resolution, theta);
                    }
                }
            }
        }
        // Fine: hill-climbing on halved grids, the field read bilinearly.
        let (mut step_xy, mut step_theta) = (c.resolution / 2.0, c.step_theta / 2.0);
        best_score = self.score(&best);
        for _ in 0..4 {
            let centre = best;
            for t in -1..=1 {
                for dj in -1..=1 {
                    for di in -1..=1 {
                        let p = Pose2::new(
                            centre.x + di as f64 * step_xy,
                            centre.y + dj as f64 * step_xy,
                            centre.theta + t as f64 * step_theta,
                        );
                        let s = self.score(&p);
                        if s > best_score {
                            (best, best_score) = (p, s);
                        }
                    }
                }
            }
            step_xy /= 2.0;
            step_theta /= 2.0;
        }
        best.theta = swarm_schemas::wrap_angle(best.theta);
        (best, best_score)
    }

    /// Mean bilinear field value at the returns placed at `pose`.
    fn score(&mut self, pose: &Pose2) -> f64 {
        self.rotated.clear();
        self.rotated.extend(self.points.iter().map(|&(x, y)| pose.apply(x, y)));
        self.rotated.iter().map(|&(x, y)| self.field.bilinear(x, y)).sum::<f64>() / self.rotated.len() as f64
    }
}

fn bounds(points: &[(f64, f64)]) -> Option<(f64, f64, f64, f64)> {
    let first = points.first()?;
    Some(
        points
            .iter()
            .fold((first.0, first.1, first.0, first.1), |(a, b, c, d), &(x, y)| (a.min(x), b.min(y), c.max(x), d.max(y))),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A scan of a room's walls from `pose` (ray-cast against axis-parallel walls of a 10 × 6 m
    /// room with a pillar), 361 beams over 180°.
    fn room_scan(pose: &Pose2) -> LaserScan {
        let mut scan = LaserScan {
            angle_min: -std::f32::consts::FRAC_PI_2,
            angle_increment: std::f32::consts::PI / 360.0,
            range_min: 0.01,
            range_max: 30.0,
            ..Default::default()
        };
        let walls: [[f64; 4]; 8] = [
            [0.0, 0.0, 10.0, 0.0],
            [10.0, 0.0, 10.0, 6.0],
            [10.0, 6.0, 0.0, 6.0],
            [0.0, 6.0, 0.0, 0.0],
            [6.0, 2.0, 6.5, 2.0],
            [6.5, 2.0, 6.5, 2.7],
            [6.5, 2.7, 6.0, 2.7],
            [6.0, 2.7, 6.0, 2.0],
        ];
        for k in 0..361 {
            let a = pose.theta + scan.angle_min as f64 + k as f64 * scan.angle_increment as f64;
            let (dx, dy) = (a.cos(), a.sin());
            let mut best = f64::INFINITY;
            for w in &walls {
                // Ray (pose + t·d) against segment (p + s·e).
                let (ex, ey) = (w[2] - w[0], w[3] - w[1]);
                let den = dx * ey - dy * ex;
                if den.abs() < 1e-12 {
                    continue;
                }
                let (qx, qy) = (w[0] - pose.x, w[1] - pose.y);
                let t = (qx * ey - qy * ex) / den;
                let s = (qx * dy - qy * dx) / den;
                if t > 0.0 && (0.0..=1.0).contains(&s) {
                    best = best.min(t);
                }
            }
            let _ = scan.ranges.push(best as f32);
        }
        scan
    }

    #[test]
    fn matched_poses_undo_the_odometry_drift() {
        // The vehicle drives along the room; its odometry reports 3 % too far and turns 0.2° per
        // step that it did not.
        let mut mapper = ScanMatchingMapper::new(MappingConfig::default());
        let mut odometry = Pose2::new(1.0, 1.5, 0.3);
        let mut truth = odometry;
        let mut worst_mapped: f64 = 0.0;
        let mut worst_odometry: f64 = 0.0;
        for k in 0..60 {
            if k > 0 {
                let step = Pose2::new(0.1, 0.0, if k < 30 { 0.01 } else { -0.01 });
                truth = truth.compose(&step);
                odometry = odometry.compose(&Pose2::new(0.103, 0.0, step.theta + 0.2f64.to_radians()));
            }
            let m = mapper.add(odometry, &room_scan(&truth));
            worst_mapped = worst_mapped.max((m.pose.x - truth.x).hypot(m.pose.y - truth.y));
            worst_odometry = worst_odometry.max((odometry.x - truth.x).hypot(odometry.y - truth.y));
            assert!(swarm_schemas::wrap_angle(m.pose.theta - truth.theta).abs() < 0.3f64.to_radians(), "scan {k}");
        }
        assert_eq!(mapper.counts(), MappingCounts { matched: 59, unmatched: 0 });
        assert!(worst_odometry > 0.3, "the odometry drifts: {worst_odometry}");
        assert!(worst_mapped < 0.02, "mapped within 2 cm: {worst_mapped}");
    }

    #[test]
    fn a_scan_with_nothing_in_common_keeps_its_prediction() {
        let mut mapper = ScanMatchingMapper::new(MappingConfig::default());
        let first = Pose2::new(1.0, 1.5, 0.0);
        mapper.add(first, &room_scan(&first));
        // Nothing returns: too few beams to match.
        let mut empty = room_scan(&first);
        empty.ranges.as_mut_slice().fill(f32::INFINITY);
        let next = Pose2::new(1.1, 1.5, 0.0);
        let m = mapper.add(next, &empty);
        assert_eq!((m.pose, m.matched), (next, false));
        assert_eq!(mapper.counts().unmatched, 1);
    }
}

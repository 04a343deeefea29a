//! Log-odds occupancy grid centred on the ego vehicle (Elfes 1989; Probabilistic Robotics §9.2).
//!
//! Cells are independent; each beam lowers the log-odds of every cell it crosses (free) and
//! raises the cell it ends in (occupied). Traversal is Amanatides–Woo, which visits every crossed
//! cell (Bresenham skips corners and leaves holes in free space near diagonals).

use serde::{Deserialize, Serialize};
use swarm_schemas::PointScan;

/// Grid parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GridConfig {
    /// Cell edge (m).
    pub resolution: f64,
    /// Edge of the square area around the ego vehicle (m).
    pub size: f64,
    /// Log-odds added to the cell a beam ends in (OctoMap hit 0.7).
    pub log_odds_hit: f32,
    /// Log-odds added to each cell a beam crosses (OctoMap miss 0.4).
    pub log_odds_miss: f32,
    /// Clamp of the log-odds (OctoMap 0.12 / 0.97).
    pub log_odds_min: f32,
    /// Clamp of the log-odds.
    pub log_odds_max: f32,
}

impl Default for GridConfig {
    fn default() -> Self {
        Self { resolution: 0.05, size: 20.0, log_odds_hit: 0.85, log_odds_miss: -0.41, log_odds_min: -1.99, log_odds_max: 3.48 }
    }
}

/// The grid. Allocated once; [`OccupancyGrid::clear`] reuses the storage.
pub struct OccupancyGrid {
    config: GridConfig,
    cells_per_side: usize,
    origin: f64,
    log_odds: Vec<f32>,
}

impl OccupancyGrid {
    /// An empty grid.
    pub fn new(config: GridConfig) -> Self {
        let n = (config.size / config.resolution).ceil().max(1.0) as usize;
        Self { config, cells_per_side: n, origin: -(n as f64) * config.resolution / 2.0, log_odds: vec![0.0; n * n] }
    }

    /// Parameters.
    pub fn config(&self) -> &GridConfig {
        &self.config
    }

    /// Resets every cell to "unknown" (log-odds 0).
    pub fn clear(&mut self) {
        self.log_odds.fill(0.0);
    }

    /// Cell containing `(x, y)` (ego frame), if inside the grid.
    pub fn cell(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        let fx = (x - self.origin) / self.config.resolution;
        let fy = (y - self.origin) / self.config.resolution;
        let n = self.cells_per_side as f64;
        (fx >= 0.0 && fy >= 0.0 && fx < n && fy < n).then_some((fx as usize, fy as usize))
    }

    /// Centre of cell `(i, j)`.
    pub fn cell_centre(&self, i: usize, j: usize) -> (f64, f64) {
        let r = self.config.resolution;
        (self.origin + (i as f64 + 0.5) * r, self.origin + (j as f64 + 0.5) * r)
    }

    /// Log-odds at `(x, y)`; 0 (unknown) outside the grid.
    pub fn log_odds_at(&self, x: f64, y: f64) -> f32 {
        self.cell(x, y).map_or(0.0, |(i, j)| self.log_odds[j * self.cells_per_side + i])
    }

    /// Cells per side.
    pub fn cells_per_side(&self) -> usize {
        self.cells_per_side
    }

    fn update(&mut self, i: usize, j: usize, delta: f32) {
        let c = &mut self.log_odds[j * self.cells_per_side + i];
        *c = (*c + delta).clamp(self.config.log_odds_min, self.config.log_odds_max);
    }

    /// Integrates all beams of `scan` (points already in the ego frame).
    pub fn integrate(&mut self, scan: &PointScan) {
        let (sx, sy) = (scan.sensor_pose.x, scan.sensor_pose.y);
        for p in scan.points.iter() {
            self.integrate_beam(sx, sy, p.position.x as f64, p.position.y as f64);
        }
    }

    /// One beam from `(sx, sy)` ending with a return at `(ex, ey)`.
    pub fn integrate_beam(&mut self, sx: f64, sy: f64, ex: f64, ey: f64) {
        let r = self.config.resolution;
        let n = self.cells_per_side as f64;
        // Grid coordinates (cells), clipped to the grid with Liang–Barsky.
        let (x0, y0) = ((sx - self.origin) / r, (sy - self.origin) / r);
        let (x1, y1) = ((ex - self.origin) / r, (ey - self.origin) / r);
        let (dx, dy) = (x1 - x0, y1 - y0);
        let Some((t0, t1)) = clip((x0, y0), (x1, y1), (0.0, 0.0), (n, n)) else { return };
        let end_inside = t1 >= 1.0;
        let eps = 1e-9;
        let (cx, cy) = (x0 + t0 * dx, y0 + t0 * dy);
        let (mut i, mut j) = ((cx.clamp(0.0, n - eps)) as i64, (cy.clamp(0.0, n - eps)) as i64);
        let (ei, ej) = if end_inside { (x1 as i64, y1 as i64) } else { (i64::MIN, i64::MIN) };
        let step_i = if dx > 0.0 { 1 } else { -1 };
        let step_j = if dy > 0.0 { 1 } else { -1 };
        let t_delta_x = if dx != 0.0 { (1.0 / dx).abs() } else { f64::INFINITY };
        let t_delta_y = if dy != 0.0 { (1.0 / dy).abs() } else { f64::INFINITY };
        let next_x = if dx > 0.0 { (i + 1) as f64 } else { i as f64 };
        let next_y = if dy > 0.0 { (j + 1) as f64 } else { j as f64 };
        let mut t_max_x = if dx != 0.0 { t0 + (next_x - cx) / dx } else { f64::INFINITY };
        let mut t_max_y = if dy != 0.0 { t0 + (next_y - cy) / dy } else { f64::INFINITY };
        let last = self.cells_per_side as i64;
        let (hit, miss) = (self.config.log_odds_hit, self.config.log_odds_miss);
        while (0..last).contains(&i) && (0..last).contains(&j) {
            // The ray leaves this cell at `t_next`; past the clipped end it is the last cell.
            let t_next = t_max_x.min(t_max_y);
            let last_cell = (i == ei && j == ej) || t_next >= t1 - 1e-12;
            if last_cell {
                self.update(i as usize, j as usize, if end_inside { hit } else { miss });
                return;
            }
            self.update(i as usize, j as usize, miss);
            if t_max_x < t_max_y {
                t_max_x += t_delta_x;
                i += step_i;
            } else {
                t_max_y += t_delta_y;
                j += step_j;
            }
        }
    }
}

/// Liang–Barsky: the parameter range `[t0, t1]` ⊆ [0, 1] of the segment `a → b` inside the box
/// `lo … hi`, or `None` when it misses the box.
pub(crate) fn clip(a: (f64, f64), b: (f64, f64), lo: (f64, f64), hi: (f64, f64)) -> Option<(f64, f64)> {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [(-dx, a.0 - lo.0), (dx, hi.0 - a.0), (-dy, a.1 - lo.1), (dy, hi.1 - a.1)] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
        }
    }
    (t0 <= t1).then_some((t0, t1))
}

#[cfg(test)]
mod tests {
    use super::*;

    // Coordinates are offset from cell boundaries (multiples of 5 cm) so no test point sits on one.
    #[test]
    fn a_beam_frees_its_path_and_occupies_its_end() {
        let mut g = OccupancyGrid::new(GridConfig::default());
        g.integrate_beam(0.013, 0.007, 3.013, 1.007);
        assert!(g.log_odds_at(3.013, 1.007) > 0.0);
        assert!(g.log_odds_at(1.513, 0.507) < 0.0);
        assert!(g.log_odds_at(0.013, 0.007) < 0.0);
        assert_eq!(g.log_odds_at(4.013, 1.007), 0.0);
        assert_eq!(g.log_odds_at(1.513, -0.507), 0.0);
    }

    #[test]
    fn beams_leaving_the_grid_are_clipped() {
        let mut g = OccupancyGrid::new(GridConfig { size: 4.0, ..Default::default() });
        g.integrate_beam(0.013, 0.007, 50.013, 0.307); // ends far outside
        assert!(g.log_odds_at(1.913, 0.017) < 0.0);
        g.integrate_beam(-30.013, -30.007, 30.013, 30.107); // starts and ends outside, crosses
        assert!(g.log_odds_at(1.013, 1.07) < 0.0);
        let before = g.log_odds.clone();
        g.integrate_beam(10.0, 10.0, 12.0, 10.0); // never touches it: no effect
        assert_eq!(before, g.log_odds);
    }

    #[test]
    fn repeated_hits_saturate_at_the_clamp() {
        let mut g = OccupancyGrid::new(GridConfig::default());
        for _ in 0..20 {
            g.integrate_beam(0.013, 0.007, 2.013, 0.007);
        }
        assert_eq!(g.log_odds_at(2.013, 0.007), g.config().log_odds_max);
        assert_eq!(g.log_odds_at(1.013, 0.007), g.config().log_odds_min);
    }
}

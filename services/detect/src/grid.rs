//! Log-odds occupancy grid centred on the ego vehicle (Elfes 1989; Probabilistic Robotics §9.2).
//!
//! Cells are independent; each beam lowers the log-odds of every cell it crosses (free) and
//! raises the cell it ends in (occupied). Traversal is Amanatides–Woo, which visits every crossed
//! cell (Bresenham skips corners and leaves holes in free space near diagonals).

use serde::{Deserialize, Serialize};
use swarm_schemas::{PointScan, MAX_BEAMS, MAX_CONTRIBUTORS};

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

/// Where the cells lie: a square of `per_side` cells of `resolution` centred on the ego.
#[derive(Debug, Clone, Copy)]
struct Cells {
    resolution: f64,
    per_side: usize,
    origin: f64,
}

impl Cells {
    fn new(config: &GridConfig) -> Self {
        let n = (config.size / config.resolution).ceil().max(1.0) as usize;
        Self { resolution: config.resolution, per_side: n, origin: -(n as f64) * config.resolution / 2.0 }
    }

    fn cell(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        let fx = (x - self.origin) / self.resolution;
        let fy = (y - self.origin) / self.resolution;
        let n = self.per_side as f64;
        (fx >= 0.0 && fy >= 0.0 && fx < n && fy < n).then_some((fx as usize, fy as usize))
    }

    /// `(x, y)` in grid coordinates: cell `(i, j)` is `[i, i+1) × [j, j+1)`.
    fn grid_coords(&self, x: f64, y: f64) -> (f64, f64) {
        ((x - self.origin) / self.resolution, (y - self.origin) / self.resolution)
    }

    fn centre(&self, i: usize, j: usize) -> (f64, f64) {
        let r = self.resolution;
        (self.origin + (i as f64 + 0.5) * r, self.origin + (j as f64 + 0.5) * r)
    }
}

/// The grid. Allocated once; [`OccupancyGrid::clear`] reuses the storage.
pub struct OccupancyGrid {
    config: GridConfig,
    cells: Cells,
    log_odds: Vec<f32>,
}

impl OccupancyGrid {
    /// An empty grid.
    pub fn new(config: GridConfig) -> Self {
        let cells = Cells::new(&config);
        Self { config, cells, log_odds: vec![0.0; cells.per_side * cells.per_side] }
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
        self.cells.cell(x, y)
    }

    /// Centre of cell `(i, j)`.
    pub fn cell_centre(&self, i: usize, j: usize) -> (f64, f64) {
        self.cells.centre(i, j)
    }

    /// Log-odds at `(x, y)`; 0 (unknown) outside the grid.
    pub fn log_odds_at(&self, x: f64, y: f64) -> f32 {
        self.cell(x, y).map_or(0.0, |(i, j)| self.log_odds[j * self.cells.per_side + i])
    }

    /// Cells per side.
    pub fn cells_per_side(&self) -> usize {
        self.cells.per_side
    }

    fn update(&mut self, i: usize, j: usize, delta: f32) {
        let c = &mut self.log_odds[j * self.cells.per_side + i];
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
        let (start, end) = (self.cells.grid_coords(sx, sy), self.cells.grid_coords(ex, ey));
        let n = self.cells.per_side as i64;
        let (hit, miss) = (self.config.log_odds_hit, self.config.log_odds_miss);
        trace(start, end, (0, 0), (n, n), |i, j, ends_here| {
            self.update(i as usize, j as usize, if ends_here { hit } else { miss })
        });
    }
}

/// Amanatides–Woo: visits every cell of the box `lo ≤ (i, j) < hi` (grid coordinates, whole
/// cells) that the segment `start → end` crosses, in order from the start; `ends_here` is true
/// for the cell the segment ends in. The same cells whichever box the segment is clipped to, so
/// tracing a beam through a block of cells updates them as tracing it through the whole grid.
fn trace(start: (f64, f64), end: (f64, f64), lo: (i64, i64), hi: (i64, i64), mut visit: impl FnMut(i64, i64, bool)) {
    let ((x0, y0), (x1, y1)) = (start, end);
    let (dx, dy) = (x1 - x0, y1 - y0);
    // Reciprocals once: this runs per beam and block, and divisions dominated it.
    let (inv_x, inv_y) = (1.0 / dx, 1.0 / dy);
    let (flo, fhi) = ((lo.0 as f64, lo.1 as f64), (hi.0 as f64, hi.1 as f64));
    // Liang–Barsky against the box, by slabs.
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (o, inv, d, l, h) in [(x0, inv_x, dx, flo.0, fhi.0), (y0, inv_y, dy, flo.1, fhi.1)] {
        if d == 0.0 {
            if o < l || o > h {
                return;
            }
        } else {
            let (a, b) = ((l - o) * inv, (h - o) * inv);
            t0 = t0.max(a.min(b));
            t1 = t1.min(a.max(b));
        }
    }
    if t0 > t1 {
        return;
    }
    let end_inside = t1 >= 1.0;
    let eps = 1e-9;
    let (cx, cy) = (x0 + t0 * dx, y0 + t0 * dy);
    let (mut i, mut j) = ((cx.clamp(flo.0, fhi.0 - eps)) as i64, (cy.clamp(flo.1, fhi.1 - eps)) as i64);
    let (ei, ej) = if end_inside { (x1 as i64, y1 as i64) } else { (i64::MIN, i64::MIN) };
    let step_i = if dx > 0.0 { 1 } else { -1 };
    let step_j = if dy > 0.0 { 1 } else { -1 };
    let t_delta_x = if dx != 0.0 { inv_x.abs() } else { f64::INFINITY };
    let t_delta_y = if dy != 0.0 { inv_y.abs() } else { f64::INFINITY };
    let next_x = if dx > 0.0 { (i + 1) as f64 } else { i as f64 };
    let next_y = if dy > 0.0 { (j + 1) as f64 } else { j as f64 };
    let mut t_max_x = if dx != 0.0 { t0 + (next_x - cx) * inv_x } else { f64::INFINITY };
    let mut t_max_y = if dy != 0.0 { t0 + (next_y - cy) * inv_y } else { f64::INFINITY };
    let t_last = t1 - 1e-12;
    while (lo.0..hi.0).contains(&i) && (lo.1..hi.1).contains(&j) {
        // The ray leaves this cell at `t_next`; past the clipped end it is the last cell.
        let t_next = t_max_x.min(t_max_y);
        if (i == ei && j == ej) || t_next >= t_last {
            visit(i, j, end_inside);
            return;
        }
        visit(i, j, false);
        // Without a branch: which way the ray steps is as good as random.
        let along_x = t_max_x < t_max_y;
        i += if along_x { step_i } else { 0 };
        j += if along_x { 0 } else { step_j };
        t_max_x += if along_x { t_delta_x } else { 0.0 };
        t_max_y += if along_x { 0.0 } else { t_delta_y };
    }
}

/// The same grid, evaluated only in the cells that are asked for: verification reads the cells
/// around its candidates, a few thousand of the 160 000, so tracing every beam through the whole
/// grid (the cost of [`OccupancyGrid`]) is wasted. A cell's log-odds is built from the beams whose
/// direction passes near it — found by angle, as the beams of a scan are sorted by it — with the
/// same updates in the same order as [`OccupancyGrid::integrate`] would make: hit where a beam
/// ends in the cell, miss where it crosses it. Computed cells are kept until
/// [`LocalGrid::begin`]; nothing is cleared, a generation count tells what is current.
pub struct LocalGrid {
    config: GridConfig,
    cells: Cells,
    generation: u32,
    stamp: Vec<u32>,
    log_odds: Vec<f32>,
    scans: Vec<Rays>,
    /// Per scan, per beam: the return's end point (ego frame); NaN where the beam has none.
    ends: Vec<(f32, f32)>,
}

/// A block of cells `i0..=i1 × j0..=j1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CellBox {
    /// First column.
    pub i0: usize,
    /// First row.
    pub j0: usize,
    /// Last column.
    pub i1: usize,
    /// Last row.
    pub j1: usize,
}

impl CellBox {
    fn cells(&self) -> usize {
        (self.i1 + 1 - self.i0) * (self.j1 + 1 - self.j0)
    }

    fn union(&self, o: &CellBox) -> CellBox {
        CellBox { i0: self.i0.min(o.i0), j0: self.j0.min(o.j0), i1: self.i1.max(o.i1), j1: self.j1.max(o.j1) }
    }

    fn overlaps(&self, o: &CellBox) -> bool {
        self.i0 <= o.i1 && o.i0 <= self.i1 && self.j0 <= o.j1 && o.j0 <= self.j1
    }

    /// Adds `b` to `blocks`, merged with every block it overlaps while the union stays within
    /// [`MAX_BLOCK_CELLS`]: the outlines of one vehicle from several scans overlap, and tracing
    /// their union once costs little more than tracing one of them.
    pub fn merge_into(mut b: CellBox, blocks: &mut Vec<CellBox>) {
        while let Some(k) = blocks.iter().position(|o| o.overlaps(&b) && o.union(&b).cells() <= MAX_BLOCK_CELLS) {
            b = b.union(&blocks.swap_remove(k));
        }
        blocks.push(b);
    }
}

/// Most cells of a block that [`CellBox::merge_into`] makes by merging: 64 × 64, a 3.2 m square
/// at 5 cm, more than the ring of a vehicle outline.
pub const MAX_BLOCK_CELLS: usize = 64 * 64;

/// Geometry of one scan's beams in the ego frame.
#[derive(Debug, Clone, Copy)]
struct Rays {
    sx: f64,
    sy: f64,
    /// Direction of beam 0 (rad).
    angle0: f64,
    /// Between neighbouring beams (rad, > 0).
    increment: f64,
    beams: usize,
}

impl Rays {
    /// The beams (first, last) whose bearing can reach the box `[x0, x1] × [y0, y1]` (ego frame):
    /// those within the bearings of its corners, plus one beam and 10⁻⁴ rad for the end points'
    /// rounding; every beam when the sensor is within a cell of the box or the box straddles the
    /// bearing behind the field of view.
    fn beams_towards(&self, x0: f64, y0: f64, x1: f64, y1: f64, cell: f64) -> Option<(usize, usize)> {
        let all = (0, self.beams.checked_sub(1)?);
        let near = self.sx >= x0 - cell && self.sx <= x1 + cell && self.sy >= y0 - cell && self.sy <= y1 + cell;
        if self.increment == 0.0 || near {
            return Some(all);
        }
        let fov = self.increment * (self.beams - 1) as f64;
        let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
        let centre = atan2_fast(cy - self.sy, cx - self.sx);
        let (mut lo, mut hi) = (0.0f64, 0.0f64);
        for (x, y) in [(x0, y0), (x1, y0), (x1, y1), (x0, y1)] {
            let d = wrap_pi(atan2_fast(y - self.sy, x - self.sx) - centre);
            lo = lo.min(d);
            hi = hi.max(d);
        }
        let margin = self.increment + 1e-4;
        // Bearing from beam 0, wrapped around the middle of the field of view.
        let a = wrap_pi(centre - self.angle0 - fov / 2.0) + fov / 2.0;
        let (a_lo, a_hi) = (a + lo - margin, a + hi + margin);
        if a_lo < fov / 2.0 - std::f64::consts::PI || a_hi >= fov / 2.0 + std::f64::consts::PI {
            return Some(all);
        }
        let (b0, b1) = ((a_lo / self.increment).floor(), (a_hi / self.increment).ceil());
        if b1 < 0.0 || b0 > all.1 as f64 {
            return None;
        }
        Some((b0.max(0.0) as usize, (b1 as usize).min(all.1)))
    }
}

impl LocalGrid {
    /// An empty grid with room for [`MAX_CONTRIBUTORS`] scans.
    pub fn new(config: GridConfig) -> Self {
        let cells = Cells::new(&config);
        let n = cells.per_side;
        Self {
            config,
            cells,
            generation: 0,
            stamp: vec![0; n * n],
            log_odds: vec![0.0; n * n],
            scans: Vec::with_capacity(MAX_CONTRIBUTORS),
            ends: vec![(f32::NAN, f32::NAN); MAX_CONTRIBUTORS * MAX_BEAMS],
        }
    }

    /// Parameters.
    pub fn config(&self) -> &GridConfig {
        &self.config
    }

    /// Forgets every scan and cell.
    pub fn begin(&mut self) {
        self.generation = self.generation.wrapping_add(1);
        if self.generation == 0 {
            self.stamp.fill(0); // once in 2³² frames
            self.generation = 1;
        }
        self.scans.clear();
    }

    /// Adds `scan` (points in the ego frame); false when [`MAX_CONTRIBUTORS`] scans are in.
    pub fn add(&mut self, scan: &PointScan) -> bool {
        let s = self.scans.len();
        if s == MAX_CONTRIBUTORS {
            return false;
        }
        let beams = (scan.beam_count as usize).min(MAX_BEAMS);
        let ends = &mut self.ends[s * MAX_BEAMS..s * MAX_BEAMS + beams];
        ends.fill((f32::NAN, f32::NAN));
        for p in scan.points.iter() {
            if let Some(e) = ends.get_mut(p.beam as usize) {
                *e = (p.position.x, p.position.y);
            }
        }
        let increment = scan.angle_increment as f64;
        self.scans.push(Rays {
            sx: scan.sensor_pose.x,
            sy: scan.sensor_pose.y,
            angle0: scan.sensor_pose.theta + scan.angle_min as f64,
            // A scan without a usable increment has no directions to look up: all beams count.
            increment: if increment > 0.0 && increment.is_finite() { increment } else { 0.0 },
            beams,
        });
        // Cells computed before this scan came are stale.
        self.generation = self.generation.wrapping_add(1).max(1);
        true
    }

    /// Cell containing `(x, y)` (ego frame), if inside the grid.
    pub fn cell(&self, x: f64, y: f64) -> Option<(usize, usize)> {
        self.cells.cell(x, y)
    }

    /// Cells per side.
    pub fn cells_per_side(&self) -> usize {
        self.cells.per_side
    }

    /// Centre of cell `(i, j)`.
    pub fn cell_centre(&self, i: usize, j: usize) -> (f64, f64) {
        self.cells.centre(i, j)
    }

    /// Log-odds of cell `(i, j)` (inside the grid), computed on first use.
    #[inline]
    pub fn log_odds(&mut self, i: usize, j: usize) -> f32 {
        let k = j * self.cells.per_side + i;
        if self.stamp[k] != self.generation {
            self.log_odds[k] = self.compute(i, j);
            self.stamp[k] = self.generation;
        }
        self.log_odds[k]
    }

    /// Whether every cell of `block` is known (traced or computed) in this frame.
    pub fn is_traced(&self, block: &CellBox) -> bool {
        let n = self.cells.per_side;
        block.i1 < n
            && block.j1 < n
            && (block.j0..=block.j1)
                .all(|j| self.stamp[j * n + block.i0..=j * n + block.i1].iter().all(|&s| s == self.generation))
    }

    /// Log-odds of the cells `i0..=i1` of row `j`, known by [`LocalGrid::is_traced`] (stale
    /// values otherwise).
    pub fn traced_row(&self, j: usize, i0: usize, i1: usize) -> &[f32] {
        let n = self.cells.per_side;
        &self.log_odds[j * n + i0..=j * n + i1]
    }

    /// Log-odds at `(x, y)`; 0 (unknown) outside the grid.
    pub fn log_odds_at(&mut self, x: f64, y: f64) -> f32 {
        self.cell(x, y).map_or(0.0, |(i, j)| self.log_odds(i, j))
    }

    /// Traces every beam that can reach the cells `i0..=i1 × j0..=j1` through them — found by
    /// bearing, clipped to the block — with the updates of [`OccupancyGrid::integrate`], so that
    /// [`LocalGrid::log_odds`] then reads them without computing. Per beam this costs the few
    /// cells it crosses in the block, where computing cells one by one pays a clip test per cell
    /// and beam. False (nothing traced) for a block beyond the grid.
    pub fn trace_block(&mut self, block: &CellBox) -> bool {
        let CellBox { i0, j0, i1, j1 } = *block;
        let (w, h) = ((i1 + 1).saturating_sub(i0), (j1 + 1).saturating_sub(j0));
        let n = self.cells.per_side;
        if w == 0 || h == 0 || i1 >= n || j1 >= n {
            return false;
        }
        for j in j0..=j1 {
            self.log_odds[j * n + i0..=j * n + i1].fill(0.0);
            self.stamp[j * n + i0..=j * n + i1].fill(self.generation);
        }
        let (lo, hi) = ((i0 as i64, j0 as i64), ((i1 + 1) as i64, (j1 + 1) as i64));
        let r = self.config.resolution;
        let (x0, y0) = (self.cells.origin + i0 as f64 * r, self.cells.origin + j0 as f64 * r);
        let (x1, y1) = (self.cells.origin + (i1 + 1) as f64 * r, self.cells.origin + (j1 + 1) as f64 * r);
        let cfg = self.config;
        let (hit, miss, min, max) = (cfg.log_odds_hit, cfg.log_odds_miss, cfg.log_odds_min, cfg.log_odds_max);
        let log_odds = &mut self.log_odds[..n * n];
        for (s, rays) in self.scans.iter().enumerate() {
            let Some((first, last)) = rays.beams_towards(x0, y0, x1, y1, r) else { continue };
            let start = self.cells.grid_coords(rays.sx, rays.sy);
            for &(ex, ey) in &self.ends[s * MAX_BEAMS + first..=s * MAX_BEAMS + last] {
                if ex.is_nan() {
                    continue;
                }
                let end = self.cells.grid_coords(ex as f64, ey as f64);
                trace(start, end, lo, hi, |i, j, ends_here| {
                    let c = &mut log_odds[j as usize * n + i as usize];
                    *c = (*c + if ends_here { hit } else { miss }).clamp(min, max);
                });
            }
        }
        true
    }

    #[cold]
    fn compute(&self, i: usize, j: usize) -> f32 {
        let r = self.config.resolution;
        // The cell in grid coordinates is [i, i+1) × [j, j+1); beams in grid coordinates too, as
        // the full traversal computes them.
        let (lo, hi) = ((i as f64, j as f64), ((i + 1) as f64, (j + 1) as f64));
        let (cx, cy) = self.cell_centre(i, j);
        let mut l = 0.0f32;
        let cfg = &self.config;
        for (s, rays) in self.scans.iter().enumerate() {
            let (dx, dy) = (cx - rays.sx, cy - rays.sy);
            let dist = (dx * dx + dy * dy).sqrt();
            // Half the angle the cell's circumscribed circle subtends, plus one beam: every beam
            // that can touch the cell lies within.
            let radius = r * std::f64::consts::FRAC_1_SQRT_2;
            let (first, last) = if rays.increment == 0.0 || dist <= 2.0 * radius {
                (0, rays.beams.saturating_sub(1)) // the sensor in or next to the cell: any beam may
            } else {
                // asin(x) ≤ 1.05·x for the x ≤ ½ seen here.
                let half = 1.05 * radius / dist + rays.increment;
                let fov = rays.increment * rays.beams.saturating_sub(1) as f64;
                // Angle from beam 0, wrapped around the middle of the field of view.
                let a = wrap_pi(atan2_fast(dy, dx) - rays.angle0 - fov / 2.0) + fov / 2.0;
                let b0 = ((a - half) / rays.increment).floor();
                let b1 = ((a + half) / rays.increment).ceil();
                if b1 < 0.0 || b0 > (rays.beams as f64 - 1.0) {
                    continue;
                }
                (b0.max(0.0) as usize, (b1 as usize).min(rays.beams.saturating_sub(1)))
            };
            if rays.beams == 0 {
                continue;
            }
            let start = ((rays.sx - self.cells.origin) / r, (rays.sy - self.cells.origin) / r);
            for &(ex, ey) in &self.ends[s * MAX_BEAMS + first..=s * MAX_BEAMS + last] {
                if ex.is_nan() {
                    continue;
                }
                let end = ((ex as f64 - self.cells.origin) / r, (ey as f64 - self.cells.origin) / r);
                let delta = if end.0 as i64 == i as i64 && end.1 as i64 == j as i64 && end.0 >= 0.0 && end.1 >= 0.0 {
                    cfg.log_odds_hit
                } else if clip(start, end, lo, hi).is_some_and(|(t0, t1)| t1 > t0) {
                    cfg.log_odds_miss
                } else {
                    continue;
                };
                l = (l + delta).clamp(cfg.log_odds_min, cfg.log_odds_max);
            }
        }
        l
    }
}

/// Angle wrapped to [−π, π) (a few turns at most, as here: no division).
fn wrap_pi(mut a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    if !a.is_finite() {
        return a;
    }
    if a.abs() > 8.0 * PI {
        // Far off (a corrupt pose): subtracting turns would lose the angle in rounding.
        return (a + PI).rem_euclid(TAU) - PI;
    }
    while a >= PI {
        a -= TAU;
    }
    while a < -PI {
        a += TAU;
    }
    a
}

/// `atan2` within 1e-5 rad (a minimax polynomial): the beam lookup adds a beam of margin anyway,
/// and libm's atan2 would cost as much as the rest of a cell.
pub(crate) fn atan2_fast(y: f64, x: f64) -> f64 {
    use std::f64::consts::{FRAC_PI_2, PI};
    let (ax, ay) = (x.abs(), y.abs());
    if ax == 0.0 && ay == 0.0 {
        return 0.0;
    }
    let z = ax.min(ay) / ax.max(ay);
    let z2 = z * z;
    let mut a = z * (0.999_866_0 + z2 * (-0.330_299_5 + z2 * (0.180_141_0 + z2 * (-0.085_133_0 + z2 * 0.020_835_1))));
    if ay > ax {
        a = FRAC_PI_2 - a;
    }
    if x < 0.0 {
        a = PI - a;
    }
    if y < 0.0 {
        -a
    } else {
        a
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

    #[test]
    fn angles_of_corrupt_poses_wrap_without_looping() {
        for a in [1e37, -3.27e37, 1e300, 25.0, -25.0, 3.0] {
            let w = wrap_pi(a);
            assert!((-std::f64::consts::PI..std::f64::consts::PI).contains(&w), "{a} → {w}");
        }
        assert!(wrap_pi(f64::INFINITY).is_infinite() && wrap_pi(f64::NAN).is_nan());
    }

    #[test]
    fn fast_atan2_is_within_its_bound() {
        for k in 0..10_000 {
            let a = k as f64 * 0.000_731 - 3.6;
            let (y, x) = (a.sin() * (1.0 + k as f64 * 0.01), a.cos() * (1.0 + k as f64 * 0.01));
            assert!((atan2_fast(y, x) - y.atan2(x)).abs() < 2e-5, "{a}");
        }
    }

    /// The lazily evaluated cells equal the fully traced grid, cell for cell, for scans from
    /// several sensors (one of them inside the area looked at).
    #[test]
    fn local_cells_equal_the_fully_traced_grid() {
        use swarm_schemas::{Point2, ScanPoint};
        let mut full = OccupancyGrid::new(GridConfig::default());
        let mut local = LocalGrid::new(GridConfig::default());
        local.begin();
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        for (sx, sy, st) in [(0.013, 0.007, 0.0), (3.21, -1.17, 2.0), (-6.3, 4.4, -1.0)] {
            let mut scan = PointScan {
                sensor_pose: swarm_schemas::Pose2::new(sx, sy, st),
                angle_min: (-135f32).to_radians(),
                angle_increment: 0.5f32.to_radians(),
                beam_count: 541,
                ..Default::default()
            };
            for b in 0..541u16 {
                if next() < 0.1 {
                    continue; // no return
                }
                let a = st + scan.angle_min as f64 + b as f64 * scan.angle_increment as f64;
                let range = 0.3 + next() * 12.0;
                let p = Point2::new((sx + range * a.cos()) as f32, (sy + range * a.sin()) as f32);
                scan.points.push(ScanPoint { position: p, range: range as f32, beam: b, ..Default::default() }).unwrap();
            }
            full.integrate(&scan);
            assert!(local.add(&scan));
        }
        let n = full.cells_per_side();
        let (mut differ, mut touched) = (0, 0);
        for j in (0..n).step_by(3) {
            for i in (0..n).step_by(3) {
                let (x, y) = full.cell_centre(i, j);
                let f = full.log_odds_at(x, y);
                touched += (f != 0.0) as usize;
                differ += (local.log_odds(i, j) != f) as usize;
            }
        }
        assert!(touched > 2000, "{touched} cells reached");
        assert_eq!(differ, 0, "{differ} of {touched} cells differ");

        // Traced blocks: everywhere, of every shape up to the limit, one holding a sensor.
        let (mut blocks, mut cells, mut differ) = (0, 0, 0);
        for k in 0..400usize {
            let (w, h) = (1 + (next() * 40.0) as usize, 1 + (next() * 40.0) as usize);
            let (i0, j0) = match k {
                0 => (200 - w / 2, 200 - h / 2), // around the first sensor
                1 => (74 - w / 2, 288 - h / 2),  // around the third
                _ => ((next() * (n - w) as f64) as usize, (next() * (n - h) as f64) as usize),
            };
            assert!(local.trace_block(&CellBox { i0, j0, i1: i0 + w - 1, j1: j0 + h - 1 }));
            blocks += 1;
            for j in j0..j0 + h {
                for i in i0..i0 + w {
                    let (x, y) = full.cell_centre(i, j);
                    cells += (full.log_odds_at(x, y) != 0.0) as usize;
                    differ += (local.log_odds(i, j) != full.log_odds_at(x, y)) as usize;
                }
            }
        }
        assert!(cells > 50_000, "{cells} cells reached in {blocks} blocks");
        assert_eq!(differ, 0, "{differ} of {cells} cells of traced blocks differ");
        assert!(!local.trace_block(&CellBox { i0: n - 2, j0: 0, i1: n, j1: 1 }), "a block beyond the grid is refused");
    }
}

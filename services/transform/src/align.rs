//! Scan-to-map alignment: refines a vehicle's map pose so that its scan lies on the static map.
//!
//! A vehicle localises in its map, but a few centimetres and half a degree off (`swarm eval`'s
//! `pose_sigma_*`): half a degree moves a peer's point 5 m away by 4 cm, so the peer's beams
//! contradict the ego's and racks no longer lie on the map prior. Each scan's pose is refined by
//! Gauss–Newton on point-to-segment distances (Huber-weighted, so vehicles and unmapped pallets
//! weigh little), with the reported pose as a prior: along a direction the map does not fix (a
//! long corridor) the pose stays where localisation put it. All vehicles align to the same map,
//! so their relative poses — what fusion needs — come right even when the map itself is a few
//! centimetres off.

use serde::{Deserialize, Serialize};
use swarm_schemas::{wrap_angle, Pose2, MAX_BEAMS};

use crate::Sweep;

/// Parameters of the alignment.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AlignConfig {
    /// Align scans to the map when one is given.
    pub enabled: bool,
    /// Gauss–Newton iterations at most (fewer once the step is below 0.1 mm and 0.005°).
    pub iterations: u32,
    /// A point is matched to a segment within this distance in the first iteration (m) …
    pub gate_first: f64,
    /// … halving each iteration down to this one (m).
    pub gate_last: f64,
    /// Residuals beyond this weigh less (Huber; m).
    pub huber: f64,
    /// σ of a matched point's distance to its segment: range noise and map error (m).
    pub point_sigma: f64,
    /// σ of the reported pose, the prior (m) …
    pub prior_sigma_xy: f64,
    /// … and of its heading (rad).
    pub prior_sigma_theta: f64,
    /// Fewer matched points than this leave the reported pose as it is.
    pub min_points: u32,
    /// Every how many beams one is used (1: all); neighbouring beams of an S300 add little.
    pub beam_stride: u32,
}

impl Default for AlignConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            iterations: 6,
            gate_first: 0.25,
            gate_last: 0.08,
            huber: 0.02,
            point_sigma: 0.02,
            prior_sigma_xy: 0.05,
            prior_sigma_theta: 1f64.to_radians(),
            min_points: 30,
            beam_stride: 2,
        }
    }
}

impl AlignConfig {
    /// Refuses values the alignment cannot work with, naming the key.
    pub fn validate(&self) -> Result<(), String> {
        swarm_schemas::validate::positive(
            "align.",
            &[
                ("gate_first", self.gate_first),
                ("gate_last", self.gate_last),
                ("huber", self.huber),
                ("point_sigma", self.point_sigma),
                ("prior_sigma_xy", self.prior_sigma_xy),
                ("prior_sigma_theta", self.prior_sigma_theta),
            ],
        )?;
        if self.beam_stride == 0 {
            return Err("align.beam_stride = 0: must be ≥ 1".into());
        }
        if self.gate_last > self.gate_first {
            return Err(format!("align.gate_last = {} exceeds gate_first = {}", self.gate_last, self.gate_first));
        }
        Ok(())
    }
}

/// What one alignment did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Alignment {
    /// The refined vehicle pose (the reported one if not applied).
    pub pose: Pose2,
    /// Points matched to the map in the last iteration.
    pub matched: u32,
    /// Points tried (the scan's valid beams, every `beam_stride`-th).
    pub used: u32,
    /// Whether the refined pose was used (enough matched points).
    pub applied: bool,
    /// Information matrix (inverse covariance, x y θ) of the refined pose: the prior's plus
    /// the matched points'.
    pub information: nalgebra::Matrix3<f64>,
}

impl Default for Alignment {
    fn default() -> Self {
        Self { pose: Pose2::default(), matched: 0, used: 0, applied: false, information: nalgebra::Matrix3::zeros() }
    }
}

impl Alignment {
    /// Share of the tried points that lay on the map (0 when none were tried).
    pub fn match_share(&self) -> f64 {
        if self.used == 0 {
            0.0
        } else {
            self.matched as f64 / self.used as f64
        }
    }
}

/// A map segment ready for point-to-line distances: start, unit direction, length, normal.
#[derive(Debug, Clone, Copy)]
struct Segment {
    a: (f64, f64),
    dir: (f64, f64),
    length: f64,
}

impl Segment {
    fn new(s: &[f64; 4]) -> Option<Self> {
        let (dx, dy) = (s[2] - s[0], s[3] - s[1]);
        let length = dx.hypot(dy);
        (length > 1e-9).then(|| Self { a: (s[0], s[1]), dir: (dx / length, dy / length), length })
    }

    /// Squared distance of `(x, y)` to the segment.
    fn distance_squared(&self, x: f64, y: f64) -> f64 {
        let (px, py) = (x - self.a.0, y - self.a.1);
        let t = (px * self.dir.0 + py * self.dir.1).clamp(0.0, self.length);
        let (ex, ey) = (px - t * self.dir.0, py - t * self.dir.1);
        ex * ex + ey * ey
    }

    fn normal(&self) -> (f64, f64) {
        (-self.dir.1, self.dir.0)
    }

    /// Whether the segment `p`–`q` crosses this one.
    fn crosses(&self, p: (f64, f64), q: (f64, f64)) -> bool {
        let b = (self.a.0 + self.dir.0 * self.length, self.a.1 + self.dir.1 * self.length);
        let side = |o: (f64, f64), u: (f64, f64), v: (f64, f64)| (u.0 - o.0) * (v.1 - o.1) - (u.1 - o.1) * (v.0 - o.0);
        let (d1, d2) = (side(p, q, self.a), side(p, q, b));
        let (d3, d4) = (side(self.a, b, p), side(self.a, b, q));
        d1 * d2 <= 0.0 && d3 * d4 <= 0.0 && (d1 != 0.0 || d2 != 0.0)
    }
}

/// The map's segments with a bucket index for the nearest-segment search, and scratch space.
#[derive(Debug, Clone)]
pub struct MapAligner {
    config: AlignConfig,
    segments: Vec<Segment>,
    origin: (f64, f64),
    cell: f64,
    columns: usize,
    rows: usize,
    /// Bucket `k`'s segments are `indices[offsets[k]..offsets[k + 1]]`.
    offsets: Vec<u32>,
    indices: Vec<u32>,
    /// The scan's points in the vehicle frame.
    points: Vec<(f64, f64)>,
}

const CELL: f64 = 0.5;

impl MapAligner {
    /// An aligner for `segments` `[x0, y0, x1, y1]` (map frame, m; non-finite ones are left out).
    pub fn new(segments: &[[f64; 4]], config: AlignConfig) -> Self {
        let raw: Vec<[f64; 4]> = segments.iter().copied().filter(|s| s.iter().all(|v| v.is_finite())).collect();
        let segments: Vec<Segment> = raw.iter().filter_map(Segment::new).collect();
        let reach = config.gate_first;
        let (mut lo, mut hi) = ((f64::INFINITY, f64::INFINITY), (f64::NEG_INFINITY, f64::NEG_INFINITY));
        for s in &raw {
            lo = (lo.0.min(s[0]).min(s[2]), lo.1.min(s[1]).min(s[3]));
            hi = (hi.0.max(s[0]).max(s[2]), hi.1.max(s[1]).max(s[3]));
        }
        let origin = (lo.0 - reach, lo.1 - reach);
        // A hall of a few hundred metres at most; a larger extent gets coarser buckets.
        let extent = ((hi.0 - lo.0).max(hi.1 - lo.1) + 2.0 * reach).max(0.0);
        let cell = if segments.is_empty() { CELL } else { CELL.max(extent / 2048.0) };
        let (columns, rows) = if segments.is_empty() {
            (0, 0)
        } else {
            (((hi.0 - lo.0 + 2.0 * reach) / cell).ceil() as usize + 1, ((hi.1 - lo.1 + 2.0 * reach) / cell).ceil() as usize + 1)
        };
        // Bucket k holds the segments within reach of any point of it: each segment visits the
        // buckets of its bounding box grown by that distance (an occupancy map's many short
        // segments visit a few each), then a counting sort lays them out bucket by bucket.
        let half_diagonal = cell * std::f64::consts::FRAC_1_SQRT_2;
        let r = half_diagonal + reach;
        let mut pairs: Vec<(u32, u32)> = Vec::new();
        for (k, seg) in segments.iter().enumerate() {
            let b = (seg.a.0 + seg.dir.0 * seg.length, seg.a.1 + seg.dir.1 * seg.length);
            let bucket = |v: f64, o: f64, n: usize| (((v - o) / cell).floor().max(0.0) as usize).min(n - 1);
            let (i0, i1) = (bucket(seg.a.0.min(b.0) - r, origin.0, columns), bucket(seg.a.0.max(b.0) + r, origin.0, columns));
            let (j0, j1) = (bucket(seg.a.1.min(b.1) - r, origin.1, rows), bucket(seg.a.1.max(b.1) + r, origin.1, rows));
            for j in j0..=j1 {
                for i in i0..=i1 {
                    let (cx, cy) = (origin.0 + (i as f64 + 0.5) * cell, origin.1 + (j as f64 + 0.5) * cell);
                    if seg.distance_squared(cx, cy) <= r * r {
                        pairs.push(((j * columns + i) as u32, k as u32));
                    }
                }
            }
        }
        let mut offsets = vec![0u32; columns * rows + 1];
        for &(bucket, _) in &pairs {
            offsets[bucket as usize + 1] += 1;
        }
        for k in 1..offsets.len() {
            offsets[k] += offsets[k - 1];
        }
        let mut fill = offsets.clone();
        let mut indices = vec![0u32; pairs.len()];
        for &(bucket, segment) in &pairs {
            indices[fill[bucket as usize] as usize] = segment;
            fill[bucket as usize] += 1;
        }
        Self { config, segments, origin, cell, columns, rows, offsets, indices, points: Vec::with_capacity(MAX_BEAMS) }
    }

    /// Whether the ray from `from` along the unit `direction` crosses a map segment between
    /// `t0` and `t1` metres: a geometric crossing, not a pass nearby.
    pub fn ray_crosses(&self, from: (f64, f64), direction: (f64, f64), t0: f64, t1: f64) -> bool {
        if self.segments.is_empty() || !(t1 > t0) {
            return false;
        }
        let (a, b) =
            ((from.0 + t0 * direction.0, from.1 + t0 * direction.1), (from.0 + t1 * direction.0, from.1 + t1 * direction.1));
        // A crossing lies within half a step of a sample, so within the reach of its bucket.
        let step = (2.0 * self.config.gate_first).min(self.cell);
        let mut t = t0;
        loop {
            let (x, y) = (from.0 + t * direction.0, from.1 + t * direction.1);
            let (i, j) = (((x - self.origin.0) / self.cell).floor(), ((y - self.origin.1) / self.cell).floor());
            if i >= 0.0 && j >= 0.0 && (i as usize) < self.columns && (j as usize) < self.rows {
                let k = j as usize * self.columns + i as usize;
                let (lo, hi) = (self.offsets[k] as usize, self.offsets[k + 1] as usize);
                if self.indices[lo..hi].iter().any(|&s| self.segments[s as usize].crosses(a, b)) {
                    return true;
                }
            }
            if t >= t1 {
                return false;
            }
            t = (t + step).min(t1);
        }
    }

    /// Whether there is a map to align to.
    pub fn is_empty(&self) -> bool {
        self.segments.is_empty()
    }

    /// Parameters.
    pub fn config(&self) -> &AlignConfig {
        &self.config
    }

    /// The segment nearest to `(x, y)` within `gate`: its unit normal and a point on its line.
    fn nearest(&self, x: f64, y: f64, gate: f64) -> Option<((f64, f64), (f64, f64))> {
        let i = ((x - self.origin.0) / self.cell).floor();
        let j = ((y - self.origin.1) / self.cell).floor();
        if !(i >= 0.0 && j >= 0.0 && (i as usize) < self.columns && (j as usize) < self.rows) {
            return None;
        }
        let k = j as usize * self.columns + i as usize;
        let (a, b) = (self.offsets[k] as usize, self.offsets[k + 1] as usize);
        let mut best: Option<(f64, usize)> = None;
        for &s in &self.indices[a..b] {
            let d = self.segments[s as usize].distance_squared(x, y);
            if d <= gate * gate && best.is_none_or(|(bd, _)| d < bd) {
                best = Some((d, s as usize));
            }
        }
        let s = &self.segments[best?.1];
        Some((s.normal(), s.a))
    }

    /// Refines `reported` (the vehicle's map pose) for a scan whose valid beams are
    /// `(beam index, range, cos, sin)` in the sensor frame, with the sensor at `mount` on the
    /// vehicle and the vehicle moving by `sweep` during the scan; the reported pose is the
    /// prior with the configured σ's.
    pub fn align(
        &mut self,
        reported: &Pose2,
        mount: &Pose2,
        sweep: &Sweep,
        beams: impl Iterator<Item = (usize, f64, f64, f64)>,
    ) -> Alignment {
        let cfg = self.config;
        let (wxy, wt) = (cfg.prior_sigma_xy.powi(-2), cfg.prior_sigma_theta.powi(-2));
        let prior = nalgebra::Matrix3::from_diagonal(&nalgebra::Vector3::new(wxy, wxy, wt));
        self.align_with_prior(reported, &prior, mount, sweep, beams)
    }

    /// Like [`MapAligner::align`] with the prior's information matrix (inverse covariance, x y θ)
    /// given: a localisation's prediction from odometry.
    pub fn align_with_prior(
        &mut self,
        reported: &Pose2,
        prior_information: &nalgebra::Matrix3<f64>,
        mount: &Pose2,
        sweep: &Sweep,
        beams: impl Iterator<Item = (usize, f64, f64, f64)>,
    ) -> Alignment {
        let cfg = self.config;
        let unchanged = Alignment { pose: *reported, information: *prior_information, ..Alignment::default() };
        if !cfg.enabled || self.segments.is_empty() {
            return unchanged;
        }
        let (mc, ms) = (mount.theta.cos(), mount.theta.sin());
        self.points.clear();
        for (beam, r, c, s) in beams.step_by(cfg.beam_stride.max(1) as usize).take(MAX_BEAMS) {
            let (u, v) = (r * c, r * s);
            let (x, y) = (mount.x + mc * u - ms * v, mount.y + ms * u + mc * v);
            self.points.push(if sweep.is_still() { (x, y) } else { sweep.place(beam, x, y) });
        }
        let used = self.points.len() as u32;
        let wp = cfg.point_sigma.powi(-2);
        let mut pose = (reported.x, reported.y, reported.theta);
        let mut matched = 0;
        let mut information = *prior_information;
        let steps = cfg.iterations.max(1);
        for it in 0..steps {
            // The gate halves each iteration down to its last width (the last one uses it).
            let gate =
                if it + 1 == steps { cfg.gate_last } else { (cfg.gate_first / (1u64 << it.min(60)) as f64).max(cfg.gate_last) };
            let (c, s) = (pose.2.cos(), pose.2.sin());
            // Normal equations of the point terms and the prior (pose − reported).
            let mut h = *prior_information;
            let d = nalgebra::Vector3::new(pose.0 - reported.x, pose.1 - reported.y, wrap_angle(pose.2 - reported.theta));
            let mut g = prior_information * d;
            matched = 0;
            for &(u, v) in &self.points {
                let (rx, ry) = (c * u - s * v, s * u + c * v);
                let (x, y) = (pose.0 + rx, pose.1 + ry);
                let Some((n, a)) = self.nearest(x, y, gate) else { continue };
                let e = n.0 * (x - a.0) + n.1 * (y - a.1);
                let w = if e.abs() <= cfg.huber { wp } else { wp * cfg.huber / e.abs() };
                let j = nalgebra::Vector3::new(n.0, n.1, n.1 * rx - n.0 * ry);
                h += w * j * j.transpose();
                g += w * e * j;
                matched += 1;
            }
            let Some(step) = h.cholesky().map(|ch| ch.solve(&(-g))) else { return Alignment { used, ..unchanged } };
            information = h;
            pose = (pose.0 + step[0], pose.1 + step[1], wrap_angle(pose.2 + step[2]));
            // Converged (0.1 mm, 0.005°) once the gate has closed to its last width.
            if gate <= cfg.gate_last + 1e-12 && step[0].hypot(step[1]) < 1e-4 && step[2].abs() < 1e-4 {
                break;
            }
        }
        if matched < cfg.min_points {
            return Alignment { matched, used, ..unchanged };
        }
        Alignment { pose: Pose2::new(pose.0, pose.1, pose.2), matched, used, applied: true, information }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ray_crosses_a_wall_only_where_it_passes_through_it() {
        // A wall across x = 3 from y = 0 to 1 (in 5 cm pieces, as a map_server map gives it).
        let wall: Vec<[f64; 4]> = (0..20).map(|k| [3.0, k as f64 * 0.05, 3.0, (k + 1) as f64 * 0.05]).collect();
        let aligner = MapAligner::new(&wall, AlignConfig::default());
        let along_x = (1.0, 0.0);
        assert!(aligner.ray_crosses((0.0, 0.5), along_x, 0.0, 5.0), "straight through");
        assert!(!aligner.ray_crosses((0.0, 0.5), along_x, 0.0, 2.9), "ends before it");
        assert!(!aligner.ray_crosses((0.0, 1.02), along_x, 0.0, 5.0), "passes 2 cm beside its end");
        assert!(!aligner.ray_crosses((0.0, 0.5), (0.0, 1.0), 0.0, 5.0), "runs beside it");
        let d = (2f64.sqrt() / 2.0, 2f64.sqrt() / 2.0);
        assert!(aligner.ray_crosses((2.5, 0.0), d, 0.0, 2.0), "crosses at 45°");
        assert!(!MapAligner::new(&[], AlignConfig::default()).ray_crosses((0.0, 0.5), along_x, 0.0, 5.0), "no map");
    }

    /// Valid beams as `align` takes them: (index, range, cos, sin) in the sensor frame.
    type Beams = Vec<(usize, f64, f64, f64)>;

    /// A 10 m × 6 m room with a pillar, scanned from `truth` by a 270° scanner at `mount`.
    fn room_scan(truth: &Pose2, mount: &Pose2) -> (Vec<[f64; 4]>, Beams) {
        let mut map = vec![[0.0, 0.0, 10.0, 0.0], [10.0, 0.0, 10.0, 6.0], [10.0, 6.0, 0.0, 6.0], [0.0, 6.0, 0.0, 0.0]];
        map.extend([[6.0, 2.0, 6.5, 2.0], [6.5, 2.0, 6.5, 2.5], [6.5, 2.5, 6.0, 2.5], [6.0, 2.5, 6.0, 2.0]]);
        let sensor = (
            truth.x + truth.theta.cos() * mount.x - truth.theta.sin() * mount.y,
            truth.y + truth.theta.sin() * mount.x + truth.theta.cos() * mount.y,
            truth.theta + mount.theta,
        );
        let mut beams = Vec::new();
        for i in 0..541 {
            let a = -135f64.to_radians() + i as f64 * 0.5f64.to_radians();
            let (dc, ds) = ((sensor.2 + a).cos(), (sensor.2 + a).sin());
            // Nearest crossing of the ray with a map segment.
            let r = map
                .iter()
                .filter_map(|s| {
                    let (ex, ey) = (s[2] - s[0], s[3] - s[1]);
                    let den = dc * ey - ds * ex;
                    if den.abs() < 1e-12 {
                        return None;
                    }
                    let (wx, wy) = (s[0] - sensor.0, s[1] - sensor.1);
                    let t = (wx * ey - wy * ex) / den;
                    let u = (wx * ds - wy * dc) / den;
                    (t > 0.0 && (0.0..=1.0).contains(&u)).then_some(t)
                })
                .fold(f64::INFINITY, f64::min);
            if r.is_finite() {
                beams.push((i, r, a.cos(), a.sin()));
            }
        }
        (map, beams)
    }

    #[test]
    fn a_reported_pose_a_few_centimetres_and_a_degree_off_is_brought_back() {
        let truth = Pose2::new(3.0, 2.5, 0.4);
        let mount = Pose2::new(0.3, 0.0, 0.0);
        let (map, beams) = room_scan(&truth, &mount);
        let mut aligner = MapAligner::new(&map, AlignConfig::default());
        for off in [(0.04, -0.03, 1f64.to_radians()), (-0.05, 0.02, -0.8f64.to_radians()), (0.0, 0.0, 0.0)] {
            let reported = Pose2::new(truth.x + off.0, truth.y + off.1, truth.theta + off.2);
            let a = aligner.align(&reported, &mount, &Sweep::default(), beams.iter().copied());
            assert!(a.applied && a.matched > 200, "{a:?}");
            assert!((a.pose.x - truth.x).hypot(a.pose.y - truth.y) < 0.002, "{a:?}");
            assert!((a.pose.theta - truth.theta).abs() < 0.05f64.to_radians(), "{a:?}");
        }
    }

    #[test]
    fn without_a_map_or_enough_matches_the_reported_pose_stays() {
        let truth = Pose2::new(3.0, 2.5, 0.4);
        let mount = Pose2::default();
        let (map, beams) = room_scan(&truth, &mount);
        let reported = Pose2::new(3.02, 2.5, 0.4);
        let a = MapAligner::new(&[], AlignConfig::default()).align(&reported, &mount, &Sweep::default(), beams.iter().copied());
        assert!(!a.applied && a.pose == reported && a.matched == 0);
        // Far from the map (a scan from another hall): nothing matches.
        let elsewhere = Pose2::new(50.0, 50.0, 0.0);
        let a = MapAligner::new(&map, AlignConfig::default()).align(&elsewhere, &mount, &Sweep::default(), beams.iter().copied());
        assert!(!a.applied && a.pose == elsewhere);
    }

    #[test]
    fn along_a_corridor_the_prior_holds_the_pose() {
        // Two long parallel walls only: x is not fixed by the map, y and θ are.
        let map = [[-50.0, -1.5, 50.0, -1.5], [-50.0, 1.5, 50.0, 1.5]];
        let mut beams = Vec::new();
        for i in 0..541 {
            let a = -135f64.to_radians() + i as f64 * 0.5f64.to_radians();
            if a.sin().abs() > 0.05 {
                beams.push((i, 1.5 / a.sin().abs(), a.cos(), a.sin()));
            }
        }
        let reported = Pose2::new(0.07, 0.03, 0.01);
        let a = MapAligner::new(&map, AlignConfig::default()).align(
            &reported,
            &Pose2::default(),
            &Sweep::default(),
            beams.iter().copied(),
        );
        assert!(a.applied);
        assert!((a.pose.x - 0.07).abs() < 0.01, "x stays where the prior puts it: {a:?}");
        assert!(a.pose.y.abs() < 0.002 && a.pose.theta.abs() < 0.001, "{a:?}");
    }
}

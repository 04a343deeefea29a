//! Collision warnings: for the ego (its pose and velocity from odometry and localisation)
//! against every track, when the two outlines would touch at their velocities (time to
//! collision), how close they come (closest point of approach), and the speed-dependent
//! protective and warning fields a safety laser scanner would switch to at the ego's speed.
//!
//! Advisory only: the vehicle's safety scanner stays the safety function.
//!
//! Fields as a safety scanner's are sized (ISO 13855's `S = K·T + C` for a moving vehicle): the
//! protective field reaches the stopping distance `v·t_reaction + v²/(2·a_brake)` plus the
//! scanner's supplement ahead of the ego in its direction of travel, as wide as the ego plus the
//! supplement each side; the warning field reaches `v·warning_lead_s` further. A track is
//! judged by its outline grown by `sigma_margin` position σ's: **protective** when it lies in the
//! protective field or the outlines would touch within the ego's stopping time, **warning** when
//! in the warning field or they would touch within the stopping time plus `warning_lead_s`.

use serde::{Deserialize, Serialize};
use swarm_schemas::{CollisionWarning, Pose2, Track, WarningLevel};

/// A rectangular outline centred on its pose.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rectangle {
    /// Along the heading (m).
    pub length: f64,
    /// Across it (m).
    pub width: f64,
}

/// Parameters of the warning (`[warning]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WarningConfig {
    /// The ego's outline (m); none: the classifier's unloaded outline (`[classify] unloaded`,
    /// a fleet of one vehicle type), which the supervisor fills in.
    pub ego: Option<Rectangle>,
    /// The other vehicles' outline (m); none: the same.
    pub other: Option<Rectangle>,
    /// Reaction time (s): 0.1, the S300's response time at two scans (80 ms) and a 20 ms
    /// vehicle controller cycle.
    pub reaction_s: f64,
    /// Braking deceleration (m/s²): 0.7, service braking that keeps a load on the forks (from
    /// 1 m/s to standstill in 1.4 s).
    pub braking: f64,
    /// Supplement added to the fields (m): 0.1, SICK's general supplement for the S300.
    pub supplement_m: f64,
    /// Warning time beyond the ego's stopping time (s): 1.5, what the other vehicle needs to
    /// stop from the hall's 1 m/s (its reaction and braking).
    pub warning_lead_s: f64,
    /// Outlines of tracks grow by this many position σ's each side: 2.
    pub sigma_margin: f64,
    /// How far ahead the motion is followed (s): 8.
    pub horizon_s: f64,
    /// Step of that search (s): 0.05, 5 cm at 1 m/s.
    pub step_s: f64,
}

impl Default for WarningConfig {
    fn default() -> Self {
        Self {
            ego: None,
            other: None,
            reaction_s: 0.1,
            braking: 0.7,
            supplement_m: 0.1,
            warning_lead_s: 1.5,
            sigma_margin: 2.0,
            horizon_s: 8.0,
            step_s: 0.05,
        }
    }
}

impl WarningConfig {
    /// Refuses values the warning cannot work with, naming the key.
    pub fn validate(&self) -> Result<(), String> {
        let (ego, other) = (self.ego.unwrap_or(FALLBACK), self.other.unwrap_or(FALLBACK));
        swarm_schemas::validate::positive(
            "warning.",
            &[
                ("ego.length", ego.length),
                ("ego.width", ego.width),
                ("other.length", other.length),
                ("other.width", other.width),
                ("braking", self.braking),
                ("horizon_s", self.horizon_s),
                ("step_s", self.step_s),
            ],
        )?;
        for (key, v) in [
            ("reaction_s", self.reaction_s),
            ("supplement_m", self.supplement_m),
            ("warning_lead_s", self.warning_lead_s),
            ("sigma_margin", self.sigma_margin),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("warning.{key} = {v}: must be ≥ 0"));
            }
        }
        if self.horizon_s / self.step_s > 10_000.0 {
            return Err("warning: horizon_s / step_s at most 10000 steps".into());
        }
        Ok(())
    }

    /// This configuration with `outline` where an outline is not given.
    pub fn with_outlines(self, outline: Rectangle) -> Self {
        Self { ego: Some(self.ego.unwrap_or(outline)), other: Some(self.other.unwrap_or(outline)), ..self }
    }

    /// Stopping time (s) and distance (m, with the supplement) at `speed` (m/s).
    pub fn stopping(&self, speed: f64) -> (f64, f64) {
        let v = speed.abs();
        (self.reaction_s + v / self.braking, v * self.reaction_s + v * v / (2.0 * self.braking) + self.supplement_m)
    }
}

/// An outline not given and not filled in: the classifier's default unloaded one.
const FALLBACK: Rectangle = Rectangle { length: 0.7, width: 0.5 };

/// The corners of a rectangle of `length` × `width` centred on `(x, y)` heading `theta`.
fn corners(x: f64, y: f64, theta: f64, length: f64, width: f64) -> [(f64, f64); 4] {
    let (c, s) = (theta.cos(), theta.sin());
    let (a, b) = (length / 2.0, width / 2.0);
    [(a, b), (-a, b), (-a, -b), (a, -b)].map(|(u, v)| (x + c * u - s * v, y + s * u + c * v))
}

/// Whether two convex quadrilaterals overlap (separating axes).
fn overlap(p: &[(f64, f64); 4], q: &[(f64, f64); 4]) -> bool {
    for poly in [p, q] {
        for k in 0..4 {
            let (a, b) = (poly[k], poly[(k + 1) % 4]);
            let axis = (a.1 - b.1, b.0 - a.0);
            let project = |r: &[(f64, f64); 4]| {
                r.iter()
                    .map(|v| v.0 * axis.0 + v.1 * axis.1)
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), d| (lo.min(d), hi.max(d)))
            };
            let ((p0, p1), (q0, q1)) = (project(p), project(q));
            if p1 < q0 || q1 < p0 {
                return false;
            }
        }
    }
    true
}

fn point_to_segment(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let l2 = dx * dx + dy * dy;
    let t = if l2 > 0.0 { (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / l2).clamp(0.0, 1.0) } else { 0.0 };
    (p.0 - a.0 - t * dx).hypot(p.1 - a.1 - t * dy)
}

/// Distance between two convex quadrilaterals (0 when they overlap).
fn distance(p: &[(f64, f64); 4], q: &[(f64, f64); 4]) -> f64 {
    if overlap(p, q) {
        return 0.0;
    }
    let mut best = f64::INFINITY;
    for (u, v) in [(p, q), (q, p)] {
        for &point in u {
            for k in 0..4 {
                best = best.min(point_to_segment(point, v[k], v[(k + 1) % 4]));
            }
        }
    }
    best
}

/// The ego's motion: its map pose and its velocity in the map frame.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EgoMotion {
    /// Map pose.
    pub pose: Pose2,
    /// Velocity in the map frame (m/s).
    pub velocity: (f64, f64),
}

impl EgoMotion {
    /// At map pose `pose` moving at `twist` (odometry, vehicle frame).
    pub fn from_twist(pose: Pose2, twist: swarm_schemas::Twist2) -> Self {
        let (cos, sin) = (pose.theta.cos(), pose.theta.sin());
        Self { pose, velocity: (cos * twist.vx - sin * twist.vy, sin * twist.vx + cos * twist.vy) }
    }
}

/// How one track stands against the ego.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Judgement {
    /// The level.
    pub level: WarningLevel,
    /// Time until the outlines touch (s), if within the horizon.
    pub time_to_collision_s: Option<f64>,
    /// When they come closest (s) and how close (m).
    pub closest_approach: (f64, f64),
}

/// Judges `track` against the ego.
pub fn judge(config: &WarningConfig, ego: &EgoMotion, track: &Track) -> Judgement {
    let c = config;
    let speed = ego.velocity.0.hypot(ego.velocity.1);
    let (stop_s, stop_m) = c.stopping(speed);
    let sigma = track.position_sigma();
    let grow = 2.0 * c.sigma_margin * sigma;
    let (me, other) = (c.ego.unwrap_or(FALLBACK), c.other.unwrap_or(FALLBACK));
    let (length, width) = (other.length + grow, other.width + grow);
    let p = track.pose;
    let (vx, vy) = (track.velocity_x, track.velocity_y);
    let e = ego.pose;
    let mut ttc = None;
    let at = |t: f64| {
        let mine = corners(e.x + ego.velocity.0 * t, e.y + ego.velocity.1 * t, e.theta, me.length, me.width);
        distance(&mine, &corners(p.x + vx * t, p.y + vy * t, p.theta, length, width))
    };
    // The outlines can touch only while their circumscribed circles overlap: an interval of the
    // relative motion (a quadratic in t). Only that interval is searched step by step; the
    // closest approach outside it is where the centres come closest.
    let reach = 0.5 * (me.length.hypot(me.width) + length.hypot(width));
    let (rx, ry) = (p.x - e.x, p.y - e.y);
    let (wx, wy) = (vx - ego.velocity.0, vy - ego.velocity.1);
    let (qa, qb, qc) = (wx * wx + wy * wy, 2.0 * (rx * wx + ry * wy), rx * rx + ry * ry - reach * reach);
    let overlap_interval = if qa < 1e-12 {
        (qc <= 0.0).then_some((0.0, c.horizon_s))
    } else {
        let disc = qb * qb - 4.0 * qa * qc;
        (disc >= 0.0)
            .then(|| ((-qb - disc.sqrt()) / (2.0 * qa), (-qb + disc.sqrt()) / (2.0 * qa)))
            .map(|(t0, t1)| (t0.max(0.0), t1.min(c.horizon_s)))
            .filter(|(t0, t1)| t0 <= t1)
    };
    let nearest_centres = if qa < 1e-12 { 0.0 } else { (-qb / (2.0 * qa)).clamp(0.0, c.horizon_s) };
    let mut closest = (nearest_centres, at(nearest_centres));
    if let Some((t0, t1)) = overlap_interval {
        // On the step grid from the interval's start, so that times are multiples of the step.
        let mut k = (t0 / c.step_s).floor() as usize;
        loop {
            let t = k as f64 * c.step_s;
            if t > (t1 + c.step_s).min(c.horizon_s) {
                break;
            }
            let d = at(t);
            if d < closest.1 {
                closest = (t, d);
            }
            if d <= 0.0 {
                ttc = Some(t);
                break;
            }
            k += 1;
        }
    }
    // The fields ahead of the ego in its direction of travel (forward when standing).
    let forward = e.theta.cos() * ego.velocity.0 + e.theta.sin() * ego.velocity.1 >= 0.0;
    let field = |reach: f64| {
        let along = (me.length / 2.0 + reach / 2.0) * if forward { 1.0 } else { -1.0 };
        let (x, y) = e.apply(along, 0.0);
        corners(x, y, e.theta, reach, me.width + 2.0 * c.supplement_m)
    };
    let theirs = corners(p.x, p.y, p.theta, length, width);
    let in_protective = overlap(&field(stop_m), &theirs);
    let in_warning = overlap(&field(stop_m + speed * c.warning_lead_s), &theirs);
    let level = match ttc {
        _ if in_protective => WarningLevel::Protective,
        Some(t) if t <= stop_s => WarningLevel::Protective,
        _ if in_warning => WarningLevel::Warning,
        Some(t) if t <= stop_s + c.warning_lead_s => WarningLevel::Warning,
        _ => WarningLevel::None,
    };
    Judgement { level, time_to_collision_s: ttc, closest_approach: closest }
}

/// Higher level, then sooner collision, then closer approach.
fn more_severe(a: &Judgement, b: &Judgement) -> bool {
    let key = |j: &Judgement| (j.level as u8, -j.time_to_collision_s.unwrap_or(f64::INFINITY), -j.closest_approach.1);
    let (a, b) = (key(a), key(b));
    a.0 > b.0 || (a.0 == b.0 && (a.1 > b.1 || (a.1 == b.1 && a.2 > b.2)))
}

/// The warning for one ego scan: the most severe of `tracks` (highest level, then soonest
/// collision, then closest approach). Writes everything of `out` but its header.
pub fn warn(config: &WarningConfig, ego: &EgoMotion, tracks: &[Track], out: &mut CollisionWarning) {
    let speed = ego.velocity.0.hypot(ego.velocity.1);
    let (_, stop_m) = config.stopping(speed);
    let header = out.header;
    *out = CollisionWarning {
        header,
        level: WarningLevel::None as u8,
        time_to_collision_s: -1.0,
        closest_approach_s: -1.0,
        closest_approach_m: -1.0,
        protective_length_m: stop_m,
        warning_length_m: stop_m + speed * config.warning_lead_s,
        ego_speed: speed,
        tracks: tracks.len() as u32,
        ..Default::default()
    };
    let mut worst: Option<(Judgement, u32)> = None;
    for t in tracks {
        if !(t.pose.is_finite() && t.velocity_x.is_finite() && t.velocity_y.is_finite()) {
            continue;
        }
        let j = judge(config, ego, t);
        let better = worst.as_ref().is_none_or(|(w, _)| more_severe(&j, w));
        if better {
            worst = Some((j, t.id));
        }
    }
    if let Some((j, id)) = worst {
        out.level = j.level as u8;
        out.track_id = id;
        out.time_to_collision_s = j.time_to_collision_s.unwrap_or(-1.0);
        out.closest_approach_s = j.closest_approach.0;
        out.closest_approach_m = j.closest_approach.1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn track(id: u32, x: f64, y: f64, theta: f64, vx: f64, vy: f64) -> Track {
        let mut covariance = [0.0; 16];
        covariance[0] = 1e-4;
        covariance[5] = 1e-4;
        Track {
            id,
            pose: Pose2::new(x, y, theta),
            velocity_x: vx,
            velocity_y: vy,
            covariance,
            existence: 1.0,
            ..Default::default()
        }
    }

    #[test]
    fn stopping_distance_grows_with_the_square_of_speed() {
        let c = WarningConfig::default();
        assert_eq!(c.stopping(0.0), (0.1, 0.1));
        let (t, d) = c.stopping(1.0);
        assert!((t - (0.1 + 1.0 / 0.7)).abs() < 1e-12);
        assert!((d - (0.1 + 1.0 / 1.4 + 0.1)).abs() < 1e-12);
        let (_, d2) = c.stopping(2.0);
        assert!(d2 - 0.1 > 2.0 * (d - 0.1), "more than twice at twice the speed");
    }

    #[test]
    fn head_on_in_an_aisle_warns_early_enough_to_stop() {
        let c = WarningConfig::default();
        // Ego at 1 m/s along x; the other 10 m ahead, coming back at 1 m/s.
        let ego = EgoMotion { pose: Pose2::new(0.0, 0.0, 0.0), velocity: (1.0, 0.0) };
        let mut first_warning = None;
        let mut first_protective = None;
        for k in 0..100 {
            let t = k as f64 * 0.04;
            let ego = EgoMotion { pose: Pose2::new(t, 0.0, 0.0), ..ego };
            let other = track(7, 10.0 - t, 0.0, std::f64::consts::PI, -1.0, 0.0);
            let j = judge(&c, &ego, &other);
            // They touch when the gap 10 − 0.9 − 2σ margins closes at 2 m/s.
            if j.level >= WarningLevel::Warning && first_warning.is_none() {
                first_warning = Some((t, j.time_to_collision_s.unwrap()));
            }
            if j.level == WarningLevel::Protective && first_protective.is_none() {
                first_protective = Some(t);
            }
        }
        let (at, ttc) = first_warning.expect("warned");
        assert!(ttc >= 1.5 + c.stopping(1.0).0 - 0.05, "lead {ttc} s at {at} s");
        assert!(first_protective.expect("protective") > at);
    }

    #[test]
    fn passing_in_the_next_aisle_and_driving_away_are_not_warned() {
        let c = WarningConfig::default();
        let ego = EgoMotion { pose: Pose2::new(0.0, 0.0, 0.0), velocity: (1.0, 0.0) };
        // Oncoming in the parallel aisle 1.5 m to the left: closest 0.98 m apart (1.5 less the
        // half widths and the track's two σ's of 1 cm), never touching.
        let j = judge(&c, &ego, &track(1, 6.0, 1.5, std::f64::consts::PI, -1.0, 0.0));
        assert_eq!(j.level, WarningLevel::None);
        assert_eq!(j.time_to_collision_s, None);
        assert!((j.closest_approach.1 - 0.98).abs() < 1e-9, "{:?}", j.closest_approach);
        // Ahead beyond the warning field (2.41 m past the ego's front at 1 m/s) and faster.
        let j = judge(&c, &ego, &track(2, 3.5, 0.0, 0.0, 1.5, 0.0));
        assert_eq!(j.level, WarningLevel::None);
    }

    #[test]
    fn a_vehicle_standing_in_the_protective_field_is_protective() {
        let c = WarningConfig::default();
        let ego = EgoMotion { pose: Pose2::new(0.0, 0.0, 0.0), velocity: (1.0, 0.0) };
        // The protective field reaches 0.91 m past the ego's front (0.35 m); the track's rear
        // (0.37 m behind its centre) lies 0.8 m past it.
        let j = judge(&c, &ego, &track(3, 0.35 + 0.8 + 0.37, 0.0, 0.0, 0.0, 0.0));
        assert_eq!(j.level, WarningLevel::Protective);
        // Beside the field, not in the way: nothing.
        let j = judge(&c, &ego, &track(4, 1.2, 1.5, 0.0, 0.0, 0.0));
        assert_eq!(j.level, WarningLevel::None);
    }

    #[test]
    fn the_most_severe_track_is_reported_and_broken_ones_skipped() {
        let c = WarningConfig::default();
        let ego = EgoMotion { pose: Pose2::new(0.0, 0.0, 0.0), velocity: (1.0, 0.0) };
        let tracks = [
            track(1, 6.0, 1.5, std::f64::consts::PI, -1.0, 0.0),
            track(2, f64::NAN, 0.0, 0.0, 0.0, 0.0),
            track(3, 5.0, 0.0, std::f64::consts::PI, -1.0, 0.0),
        ];
        let mut out = CollisionWarning::default();
        warn(&c, &ego, &tracks, &mut out);
        assert_eq!((out.track_id, out.level), (3, WarningLevel::Warning as u8));
        assert!(out.time_to_collision_s > 1.5 && out.time_to_collision_s < 2.2, "{out:?}");
        assert_eq!(out.tracks, 3);
        warn(&c, &ego, &[], &mut out);
        assert_eq!((out.track_id, out.level, out.time_to_collision_s), (0, 0, -1.0));
    }

    #[test]
    fn bad_settings_are_named() {
        assert_eq!(WarningConfig::default().validate(), Ok(()));
        let bad = WarningConfig { braking: 0.0, ..Default::default() };
        assert!(bad.validate().unwrap_err().contains("warning.braking"));
    }
}

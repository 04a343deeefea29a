//! Tracks of verified vehicles: one identity per vehicle across frames and occlusions, its map
//! pose, velocity and yaw rate, and one existence model that decides when a track is reported
//! and when it dies.
//!
//! Per detection set (one ego scan):
//! 1. **Predict** every track to the set's stamp: a constant-velocity Kalman filter in the map
//!    frame (state `[x, y, vx, vy]`, white acceleration noise), the heading turned by the yaw
//!    rate; the existence discounted by the survival probability.
//! 2. **Associate**: global nearest neighbour, the optimal assignment ([`assign`]) of detections
//!    to tracks by Mahalanobis distance, gated at the χ² bound `gate`; a track left out is
//!    missed, a detection left out starts a track.
//! 3. **Update**: the Kalman update with the detection's position σ; the heading from the
//!    detection's (front/back taken as the track's when the detection cannot tell them apart)
//!    until the track moves, when its direction of travel resolves it (hall vehicles drive
//!    forward).
//! 4. **Existence** (integrated probabilistic data association, Mušicki et al. 1994): a
//!    detection raises it by the ratio of its likelihood to the false-detection density, a miss
//!    lowers it by the probability it should have been seen — which the caller gives per track
//!    (0 where the track is hidden or out of range: an occluded vehicle coasts, its covariance
//!    growing, without dying). Reported at `report_existence` while its position σ is at most
//!    `report_position_sigma`, deleted below `delete_existence` or when its position σ exceeds
//!    `max_position_sigma`.

#![deny(missing_docs)]

pub mod assign;
pub mod ego;
pub mod share;
pub mod warning;

use nalgebra::{Matrix2, Matrix4, Vector2, Vector4};
use serde::{Deserialize, Serialize};
use swarm_schemas::{wrap_angle, DetectionSet, Header, Pose2, Track, TrackSet, MAX_TRACKS, NOT_SHARED, UNKNOWN_VEHICLE};

use assign::Assignment;

/// Parameters of the tracker (`[track]`). Each default says where it comes from.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackConfig {
    /// σ of the acceleration while cruising (m/s²), the first model's white-noise intensity per
    /// second: 0.05, a drive controller holding its speed within a few cm/s.
    pub cruise_acceleration_sigma: f64,
    /// … while manoeuvring, the second model's: 0.5, what a hall vehicle brakes, accelerates or
    /// turns with (1 m/s at 0.5 rad/s).
    pub manoeuvre_acceleration_sigma: f64,
    /// Mean time between manoeuvres (s): 5, an aisle of 5 m at 1 m/s between turns.
    pub cruise_s: f64,
    /// Mean duration of a manoeuvre (s): 2, from standstill to 1 m/s at 0.5 m/s², or a quarter
    /// turn at 0.8 rad/s.
    pub manoeuvre_s: f64,
    /// σ of the yaw acceleration (rad/s²): 1.0, a vehicle going from straight to 0.5 rad/s
    /// within half a second.
    pub yaw_acceleration_sigma: f64,
    /// Gate on the squared Mahalanobis distance: 13.8, χ² with 2 degrees of freedom at 99.9 %.
    pub gate: f64,
    /// Probability that a vehicle in view is detected in a frame: 0.95, below the perception's
    /// measured recall in view (0.96–0.99 on the built-in scenarios).
    pub detection_probability: f64,
    /// Density of false detections (per m² per frame): 1e-5, above the measured rate (6 false
    /// vehicles in 2,100 LivingLab frames over its ~800 m²: 4e-6).
    pub false_density: f64,
    /// Existence of a track started by one detection: 0.5, nothing yet tells a vehicle from a
    /// false detection.
    pub birth_existence: f64,
    /// Existence from which a track is reported: 0.9 (a second detection where predicted).
    pub report_existence: f64,
    /// Existence below which a track dies: 0.02.
    pub delete_existence: f64,
    /// Probability that a vehicle still exists a second later: 0.999 (vehicles leave a hall by
    /// its doors, not into thin air).
    pub survival_per_s: f64,
    /// Fastest vehicle of the hall (m/s): 2.0; a new track's velocity σ is half of it.
    pub max_speed: f64,
    /// A coasting track whose position σ grows past this (m) is no longer known: 1.0, a vehicle
    /// length.
    pub max_position_sigma: f64,
    /// A track is reported while its position σ is at most this (m): 0.25, half the narrower
    /// outline's width, so that a reported pose places its vehicle within one vehicle width at
    /// 2σ (95 %). Farther, a coasting track (its vehicle hidden for seconds, its constant-velocity
    /// prediction drifting from wherever the vehicle turned or stopped) is kept, unreported, to
    /// take its vehicle back under the same id when it is seen again.
    pub report_position_sigma: f64,
    /// Speed from which the direction of travel resolves the heading, in units of the speed's
    /// own σ: 3 (it is then the vehicle's travel, not the filter's noise).
    pub resolve_speed_sigmas: f64,
    /// Slowest speed that resolves the heading (m/s): 0.1, a creeping vehicle's direction is
    /// its steering, not its heading.
    pub resolve_min_speed: f64,
    /// Floor of a detection's position σ (m): 4 cm, the classifier's length tolerance. A
    /// vehicle seen by one side has its centre placed by the configured outline, and a side
    /// seen anew (at a corner, or as a peer's scan joins) moves it by up to the tolerance; the
    /// verifier's own σ is that of the sides it saw.
    pub min_position_sigma: f64,
}

impl Default for TrackConfig {
    fn default() -> Self {
        Self {
            cruise_acceleration_sigma: 0.05,
            manoeuvre_acceleration_sigma: 0.5,
            cruise_s: 5.0,
            manoeuvre_s: 2.0,
            yaw_acceleration_sigma: 1.0,
            gate: 13.8,
            detection_probability: 0.95,
            false_density: 1e-5,
            birth_existence: 0.5,
            report_existence: 0.9,
            delete_existence: 0.02,
            survival_per_s: 0.999,
            max_speed: 2.0,
            max_position_sigma: 1.0,
            report_position_sigma: 0.25,
            resolve_speed_sigmas: 3.0,
            resolve_min_speed: 0.1,
            min_position_sigma: 0.04,
        }
    }
}

impl TrackConfig {
    /// How far from the tracks' time a fleet member's report of its pose is taken (s): while
    /// moving it on by the manoeuvring model adds less than a detection's position floor,
    /// `σ_a · t^1.5 / √3 ≤ min_position_sigma` (0.27 s with the defaults). No key: it follows
    /// from the two.
    pub fn report_horizon_s(&self) -> f64 {
        (self.min_position_sigma * 3f64.sqrt() / self.manoeuvre_acceleration_sigma).powf(2.0 / 3.0)
    }

    /// Refuses values the tracker cannot work with, naming the key.
    pub fn validate(&self) -> Result<(), String> {
        swarm_schemas::validate::positive(
            "track.",
            &[
                ("cruise_acceleration_sigma", self.cruise_acceleration_sigma),
                ("manoeuvre_acceleration_sigma", self.manoeuvre_acceleration_sigma),
                ("cruise_s", self.cruise_s),
                ("manoeuvre_s", self.manoeuvre_s),
                ("yaw_acceleration_sigma", self.yaw_acceleration_sigma),
                ("gate", self.gate),
                ("false_density", self.false_density),
                ("max_speed", self.max_speed),
                ("max_position_sigma", self.max_position_sigma),
                ("report_position_sigma", self.report_position_sigma),
                ("resolve_speed_sigmas", self.resolve_speed_sigmas),
                ("min_position_sigma", self.min_position_sigma),
            ],
        )?;
        let probabilities = [
            ("detection_probability", self.detection_probability),
            ("birth_existence", self.birth_existence),
            ("report_existence", self.report_existence),
            ("delete_existence", self.delete_existence),
            ("survival_per_s", self.survival_per_s),
        ];
        for (key, v) in probabilities {
            if !(v > 0.0 && v <= 1.0) {
                return Err(format!("track.{key} = {v}: must be a probability in (0, 1]"));
            }
        }
        if !(self.resolve_min_speed.is_finite() && self.resolve_min_speed >= 0.0) {
            return Err(format!("track.resolve_min_speed = {}: must be ≥ 0", self.resolve_min_speed));
        }
        if self.delete_existence >= self.birth_existence || self.birth_existence > self.report_existence {
            return Err("track: delete_existence < birth_existence ≤ report_existence".into());
        }
        if self.report_position_sigma > self.max_position_sigma {
            return Err("track: report_position_sigma ≤ max_position_sigma".into());
        }
        Ok(())
    }
}

/// What the tracker did, by outcome.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct TrackCounters {
    /// Detection sets taken.
    pub frames: u64,
    /// Sets refused: stamped before the last one.
    pub stale: u64,
    /// Detections refused: a pose or σ that is not finite.
    pub invalid: u64,
    /// Tracks started.
    pub born: u64,
    /// Tracks ended.
    pub died: u64,
    /// Detections (or shared objects) left out because every track slot was taken.
    pub full: u64,
    /// Shared objects fused into a track of this vehicle's.
    pub shared_fused: u64,
    /// Shared objects that started a track (vehicles only a peer sees).
    pub shared_born: u64,
    /// Shared objects where the ego stands (the ego, seen by the peer).
    pub shared_ego: u64,
    /// Shared object lists refused whole (`share::check_shared`).
    pub shared_refused: u64,
    /// Fleet members' reports of their own pose taken ([`Tracker::observe_peers`]).
    pub peer_reports: u64,
    /// … refused: a pose or covariance that is not finite.
    pub peer_invalid: u64,
    /// … refused: further from the tracks' time than [`TrackConfig::report_horizon_s`].
    pub peer_stale: u64,
}

#[derive(Debug, Clone, Copy)]
struct State {
    id: u32,
    /// The combined estimate of the two models.
    x: Vector4<f64>,
    p: Matrix4<f64>,
    /// Each model's estimate (cruising, manoeuvring) and its probability.
    models: [(Vector4<f64>, Matrix4<f64>); 2],
    mode: [f64; 2],
    /// Heading and yaw rate, a second constant-rate filter.
    heading: f64,
    yaw_rate: f64,
    /// Covariance of `[heading, yaw_rate]`.
    turn: Matrix2<f64>,
    heading_resolved: bool,
    existence: f64,
    missed: u16,
    loaded: bool,
    born_ns: i64,
    /// The peer whose object list last updated it, or `NOT_SHARED`.
    known_from: u32,
    /// The fleet member it is by that vehicle's own reports, or `UNKNOWN_VEHICLE`.
    vehicle: u32,
}

impl State {
    /// A track started at `x` with covariance `p`, heading `heading` of σ `heading_sigma`: both
    /// motion models alike (a new vehicle may be starting or stopping), the yaw rate 0 with the σ
    /// of a hall vehicle's fastest turn (0.5 rad/s), front and back not yet told apart.
    fn born(id: u32, x: Vector4<f64>, p: Matrix4<f64>, heading: f64, heading_sigma: f64, existence: f64, born_ns: i64) -> Self {
        Self {
            id,
            x,
            p,
            models: [(x, p); 2],
            mode: [0.5, 0.5],
            heading,
            yaw_rate: 0.0,
            turn: Matrix2::new(heading_sigma.max(0.01).powi(2), 0.0, 0.0, 0.25),
            heading_resolved: false,
            existence,
            missed: 0,
            loaded: false,
            born_ns,
            known_from: NOT_SHARED,
            vehicle: UNKNOWN_VEHICLE,
        }
    }
}

/// The tracks of one vehicle.
pub struct Tracker {
    config: TrackConfig,
    tracks: Vec<State>,
    next_id: u32,
    last_ns: Option<i64>,
    assignment: Assignment,
    /// Squared Mahalanobis distance of track `i` to detection `j`, `i * MAX_TRACKS + j`.
    distances: Vec<f64>,
    /// Likelihood ratio of the same pair (detection density ÷ false density).
    ratios: Vec<f64>,
    valid: Vec<bool>,
    /// The track each detection of the last set updated or started (0: none).
    detection_tracks: [u32; MAX_TRACKS],
    /// Each fleet member's track id, kept after the track dies: a member that comes back is
    /// the same vehicle, under the same id.
    member_ids: Vec<(u32, u32)>,
    counters: TrackCounters,
}

/// Cost of an assignment the gate forbids: more than any allowed one could sum to.
const FORBIDDEN: f64 = 1e12;

impl Tracker {
    /// A tracker with `config` (see [`TrackConfig::validate`]).
    pub fn new(config: TrackConfig) -> Self {
        Self {
            config,
            tracks: Vec::with_capacity(MAX_TRACKS),
            next_id: 1,
            last_ns: None,
            assignment: Assignment::with_capacity(2 * MAX_TRACKS),
            distances: vec![0.0; MAX_TRACKS * MAX_TRACKS],
            ratios: vec![0.0; MAX_TRACKS * MAX_TRACKS],
            valid: vec![false; MAX_TRACKS],
            detection_tracks: [0; MAX_TRACKS],
            member_ids: Vec::with_capacity(MAX_TRACKS),
            counters: TrackCounters::default(),
        }
    }

    /// What it did so far.
    pub fn counters(&self) -> &TrackCounters {
        &self.counters
    }

    /// Tracks alive (reported or not).
    pub fn alive(&self) -> usize {
        self.tracks.len()
    }

    /// Takes the detection set of one ego scan; `detection_probability(pose)` says how likely a
    /// vehicle at a predicted map pose would have been detected in it (the configured
    /// probability in view, 0 where hidden or out of range). Writes the reported tracks to `out`.
    pub fn update(&mut self, set: &DetectionSet, detection_probability: impl Fn(&Pose2) -> f64, out: &mut TrackSet) {
        let now = set.header.stamp.ns;
        self.detection_tracks = [0; MAX_TRACKS];
        if self.last_ns.is_some_and(|last| now < last) {
            self.counters.stale += 1;
            self.write(set.header, out);
            return;
        }
        self.counters.frames += 1;
        let dt = self.last_ns.map_or(0.0, |last| (now - last) as f64 * 1e-9);
        self.last_ns = Some(now);
        for t in &mut self.tracks {
            predict(t, dt, &self.config);
        }
        let detections = set.detections.as_slice();
        let (nt, nd) = (self.tracks.len(), detections.len().min(MAX_TRACKS));
        let c = self.config;
        let log_ratio_floor = 0.5 * c.gate;
        for (j, d) in detections.iter().take(nd).enumerate() {
            self.valid[j] = d.map_pose.is_finite() && d.position_sigma.is_finite() && d.heading_sigma.is_finite();
            self.counters.invalid += !self.valid[j] as u64;
        }
        for (i, t) in self.tracks.iter().enumerate() {
            for (j, d) in detections.iter().take(nd).enumerate() {
                let k = i * MAX_TRACKS + j;
                self.distances[k] = f64::INFINITY;
                if !self.valid[j] {
                    continue;
                }
                let (s, nu) = innovation(t, d, &c);
                // d² ≥ |ν|² / λmax(S) ≥ |ν|² / trace(S): a pair this far apart is outside the
                // gate without inverting S (most pairs, with vehicles spread over a hall).
                if nu.norm_squared() > c.gate * s.trace() {
                    continue;
                }
                let Some(inverse) = s.try_inverse() else { continue };
                let d2 = (nu.transpose() * inverse * nu)[0];
                if d2 <= c.gate {
                    self.distances[k] = d2;
                    let density = (-0.5 * d2).exp() / (std::f64::consts::TAU * s.determinant().sqrt());
                    self.ratios[k] = density / c.false_density;
                }
            }
        }
        // Tracks and detections linked by a gate form clusters; each is its own assignment
        // problem (vehicles far apart never compete), so the cost stays that of the clusters.
        let mut parent = [0usize; 2 * MAX_TRACKS];
        for (k, p) in parent.iter_mut().enumerate() {
            *p = k;
        }
        fn root(parent: &mut [usize], mut k: usize) -> usize {
            while parent[k] != k {
                parent[k] = parent[parent[k]];
                k = parent[k];
            }
            k
        }
        for i in 0..nt {
            for j in 0..nd {
                if self.distances[i * MAX_TRACKS + j].is_finite() {
                    let (a, b) = (root(&mut parent, i), root(&mut parent, MAX_TRACKS + j));
                    parent[a] = b;
                }
            }
        }
        let mut assigned: [Option<usize>; MAX_TRACKS] = [None; MAX_TRACKS];
        for i in 0..nt {
            let cluster = root(&mut parent, i);
            // Each cluster once, from its first track.
            if (0..i).any(|k| root(&mut parent, k) == cluster) {
                continue;
            }
            let (mut rows, mut cols) = ([0usize; MAX_TRACKS], [0usize; MAX_TRACKS]);
            let (mut nr, mut nc) = (0, 0);
            for k in 0..nt {
                if root(&mut parent, k) == cluster {
                    (rows[nr], nr) = (k, nr + 1);
                }
            }
            for j in 0..nd {
                if root(&mut parent, MAX_TRACKS + j) == cluster {
                    (cols[nc], nc) = (j, nc + 1);
                }
            }
            if nc == 0 {
                continue;
            }
            // The augmented square problem: rows are the tracks then one "new" row per
            // detection, columns the detections then one "missed" column per track. Missing a
            // track and starting one cost half the gate each, so a pair inside it is cheaper.
            let distances = &self.distances;
            let columns = self.assignment.solve(nr + nc, |r, q| match (r < nr, q < nc) {
                (true, true) => {
                    let d2 = distances[rows[r] * MAX_TRACKS + cols[q]];
                    if d2.is_finite() {
                        d2
                    } else {
                        FORBIDDEN
                    }
                }
                (true, false) if q - nc == r => log_ratio_floor,
                (false, true) if r - nr == q => log_ratio_floor,
                (false, false) => 0.0,
                _ => FORBIDDEN,
            });
            for (r, &q) in columns.iter().enumerate().take(nr) {
                if q < nc && distances[rows[r] * MAX_TRACKS + cols[q]].is_finite() {
                    assigned[rows[r]] = Some(cols[q]);
                }
            }
        }
        let mut taken = [false; MAX_TRACKS];
        let gated = 1.0 - (-0.5 * c.gate).exp();
        for (i, t) in self.tracks.iter_mut().enumerate() {
            if let Some(j) = assigned[i] {
                taken[j] = true;
                self.detection_tracks[j] = t.id;
                let d = &detections[j];
                correct(t, d, &c);
                let ratio = self.ratios[i * MAX_TRACKS + j];
                let p_d = c.detection_probability;
                let delta = p_d * gated - p_d * ratio;
                t.existence = ((1.0 - delta) * t.existence / (1.0 - delta * t.existence)).clamp(0.0, 1.0);
                t.missed = 0;
                t.loaded = d.loaded != 0;
            } else {
                let pose = Pose2::new(t.x[0], t.x[1], t.heading);
                let p_d = detection_probability(&pose).clamp(0.0, 1.0) * c.detection_probability;
                let delta = p_d * gated;
                t.existence = (1.0 - delta) * t.existence / (1.0 - delta * t.existence);
                t.missed = t.missed.saturating_add(1);
            }
        }
        let before = self.tracks.len();
        self.tracks.retain(|t| t.existence >= c.delete_existence && position_sigma(&t.p) <= c.max_position_sigma);
        self.counters.died += (before - self.tracks.len()) as u64;
        for (j, d) in detections.iter().take(nd).enumerate() {
            if taken[j] || !self.valid[j] {
                continue;
            }
            if self.tracks.len() >= MAX_TRACKS {
                self.counters.full += 1;
                continue;
            }
            let var = (d.position_sigma as f64).max(c.min_position_sigma).powi(2);
            let v_var = (0.5 * c.max_speed).powi(2);
            let (x, p) = (
                Vector4::new(d.map_pose.x, d.map_pose.y, 0.0, 0.0),
                Matrix4::from_diagonal(&Vector4::new(var, var, v_var, v_var)),
            );
            self.tracks.push(State {
                heading_resolved: d.heading_resolved != 0,
                loaded: d.loaded != 0,
                ..State::born(self.next_id, x, p, d.map_pose.theta, d.heading_sigma as f64, c.birth_existence, now)
            });
            self.detection_tracks[j] = self.next_id;
            self.next_id = self.next_id.wrapping_add(1).max(1);
            self.counters.born += 1;
        }
        self.write(set.header, out);
    }

    /// Fuses peer `sender`'s object list `shared`, stamped `stamp_ns`, into the tracks at the
    /// time of the last [`update`](Self::update) (see [`share`]), and writes the reported tracks
    /// to `out` again (its header kept). `ego` is the ego's map pose and `ego_length` its length:
    /// an object whose centre lies nearer than that is the ego seen by the peer. A list that
    /// fails [`share::check_shared`] changes nothing and is counted.
    pub fn fuse_shared(
        &mut self,
        sender: u32,
        stamp_ns: i64,
        shared: &[Track],
        ego: &Pose2,
        ego_length: f64,
        out: &mut TrackSet,
    ) {
        let c = self.config;
        if share::check_shared(shared, c.max_speed).is_err() {
            self.counters.shared_refused += 1;
            return;
        }
        let Some(now) = self.last_ns else { return };
        let dt = (now - stamp_ns) as f64 * 1e-9;
        let mut taken = [false; MAX_TRACKS];
        for o in shared {
            // The peer's estimate moved on to our time by the manoeuvring model (the cautious one).
            let mut x = Vector4::new(o.pose.x, o.pose.y, o.velocity_x, o.velocity_y);
            let mut p = Matrix4::from_row_slice(&o.covariance);
            p = 0.5 * (p + p.transpose());
            let mut f = Matrix4::identity();
            f[(0, 2)] = dt;
            f[(1, 3)] = dt;
            let q = c.manoeuvre_acceleration_sigma.powi(2);
            let t = dt.abs();
            let (a, b, d) = (q * t.powi(3) / 3.0, q * t.powi(2) / 2.0, q * t);
            x = f * x;
            p = f * p * f.transpose() + Matrix4::new(a, 0.0, b, 0.0, 0.0, a, 0.0, b, b, 0.0, d, 0.0, 0.0, b, 0.0, d);
            if (x[0] - ego.x).hypot(x[1] - ego.y) < ego_length {
                self.counters.shared_ego += 1;
                continue;
            }
            // The nearest own track inside the gate (on the two estimates' joint covariance).
            let mut best: Option<(usize, f64)> = None;
            for (i, t) in self.tracks.iter().enumerate() {
                if taken[i] {
                    continue;
                }
                let s = t.p.fixed_view::<2, 2>(0, 0) + p.fixed_view::<2, 2>(0, 0);
                let nu = Vector2::new(x[0] - t.x[0], x[1] - t.x[1]);
                let Some(inverse) = s.try_inverse() else { continue };
                let d2 = (nu.transpose() * inverse * nu)[0];
                if d2 <= c.gate && best.is_none_or(|(_, b)| d2 < b) {
                    best = Some((i, d2));
                }
            }
            match best {
                Some((i, _)) => {
                    taken[i] = true;
                    let t = &mut self.tracks[i];
                    for m in t.models.iter_mut() {
                        if let Some(fused) = intersect(m.0, m.1, x, p) {
                            *m = fused;
                        }
                    }
                    combine(t);
                    // A track this vehicle did not detect now has no heading of its own to
                    // keep: it takes the peer's (which sees it).
                    if (o.heading_resolved != 0 && !t.heading_resolved) || t.missed > 0 {
                        t.heading = o.pose.theta + o.yaw_rate * dt;
                        t.yaw_rate = o.yaw_rate;
                        t.heading_resolved |= o.heading_resolved != 0;
                    }
                    t.existence = t.existence.max(o.existence.clamp(0.0, 1.0));
                    t.known_from = sender;
                    self.counters.shared_fused += 1;
                }
                None if self.tracks.len() < MAX_TRACKS => {
                    let heading = o.pose.theta + o.yaw_rate * dt;
                    self.tracks.push(State {
                        yaw_rate: o.yaw_rate,
                        heading_resolved: o.heading_resolved != 0,
                        loaded: o.loaded != 0,
                        known_from: sender,
                        ..State::born(self.next_id, x, p, heading, o.heading_sigma, o.existence.clamp(0.0, 1.0), now)
                    });
                    taken[self.tracks.len() - 1] = true;
                    self.next_id = self.next_id.wrapping_add(1).max(1);
                    self.counters.shared_born += 1;
                }
                None => self.counters.full += 1,
            }
        }
        self.write(out.header, out);
    }

    /// Takes fleet members' own reports of where they are — the headers of the foreign scans the
    /// merge gate found synchronised and localised, whether or not near enough in time to merge
    /// their beams — and writes the reported tracks to `out` again (its header kept). A report
    /// further than [`TrackConfig::report_horizon_s`] from the last [`update`](Self::update) is
    /// refused and counted.
    ///
    /// A report is a detection that carries its identity and has no false alarm: it updates the
    /// member's track (found by its label, else the nearest unlabelled track inside the gate,
    /// else a new one) with the localised pose and its covariance (σ at least 1 cm), moved on to
    /// the update's time by the track's velocity; the heading is the member's own, so resolved;
    /// the existence is 1. The track keeps the member's id for the tracker's life, also across
    /// a silence long enough for it to die: a member that comes back is the same vehicle.
    pub fn observe_peers<'a>(&mut self, reports: impl IntoIterator<Item = &'a Header>, out: &mut TrackSet) {
        let Some(now) = self.last_ns else { return };
        let c = self.config;
        for h in reports {
            let (pose, sigma) = (h.vehicle_pose, h.position_sigma());
            let heading_sigma = h.pose_covariance[8].max(0.0).sqrt();
            if !(pose.is_finite() && sigma.is_finite() && heading_sigma.is_finite()) {
                self.counters.peer_invalid += 1;
                continue;
            }
            let dt = (now - h.stamp.ns) as f64 * 1e-9;
            if dt.abs() > c.report_horizon_s() {
                self.counters.peer_stale += 1;
                continue;
            }
            self.counters.peer_reports += 1;
            // Its variance, and what moving it on by `dt` adds (the manoeuvring model's).
            let r = sigma.max(0.01).powi(2) + c.manoeuvre_acceleration_sigma.powi(2) * dt.abs().powi(3) / 3.0;
            let member = h.vehicle_id;
            let known_id = self.member_ids.iter().find(|(v, _)| *v == member).map(|&(_, id)| id);
            let labelled = self.tracks.iter().position(|t| t.vehicle == member);
            let i = match labelled.or_else(|| self.nearest_unlabelled(&pose, dt, r)) {
                Some(i) => i,
                None if self.tracks.len() < MAX_TRACKS => {
                    let v_var = (0.5 * c.max_speed).powi(2);
                    let (x, p) =
                        (Vector4::new(pose.x, pose.y, 0.0, 0.0), Matrix4::from_diagonal(&Vector4::new(r, r, v_var, v_var)));
                    // Its id is given below, with its label.
                    self.tracks
                        .push(State { heading_resolved: true, ..State::born(0, x, p, pose.theta, heading_sigma, 1.0, now) });
                    self.counters.born += 1;
                    self.tracks.len() - 1
                }
                None => {
                    self.counters.full += 1;
                    continue;
                }
            };
            if self.tracks[i].vehicle != member {
                // Labelled now: a track born in this frame (or just now) takes the member's old id.
                let fresh = self.tracks[i].born_ns == now;
                let id = match known_id {
                    Some(id) if fresh => id,
                    _ if self.tracks[i].id == 0 => {
                        let id = self.next_id;
                        self.next_id = self.next_id.wrapping_add(1).max(1);
                        id
                    }
                    _ => self.tracks[i].id,
                };
                let before = self.tracks[i].id;
                for d in self.detection_tracks.iter_mut().filter(|d| before != 0 && **d == before) {
                    *d = id;
                }
                self.tracks[i].id = id;
                self.tracks[i].vehicle = member;
                let full = self.member_ids.len() == self.member_ids.capacity();
                match self.member_ids.iter_mut().find(|(v, _)| *v == member) {
                    Some(entry) => entry.1 = id,
                    None if !full => self.member_ids.push((member, id)),
                    None => {}
                }
            }
            let t = &mut self.tracks[i];
            let z = Vector2::new(pose.x + t.x[2] * dt, pose.y + t.x[3] * dt);
            correct_position(t, z, r);
            correct_heading(t, pose.theta + t.yaw_rate * dt, true, heading_sigma, &c);
            t.existence = 1.0;
        }
        self.write(out.header, out);
    }

    /// The unlabelled track nearest a member's reported `pose` (stamped `dt` before the tracks'
    /// time, of variance `r` per axis) inside the gate.
    fn nearest_unlabelled(&self, pose: &Pose2, dt: f64, r: f64) -> Option<usize> {
        let mut best: Option<(usize, f64)> = None;
        for (i, t) in self.tracks.iter().enumerate().filter(|(_, t)| t.vehicle == UNKNOWN_VEHICLE) {
            let s = t.p.fixed_view::<2, 2>(0, 0) + Matrix2::from_diagonal_element(r);
            let nu = Vector2::new(pose.x + t.x[2] * dt - t.x[0], pose.y + t.x[3] * dt - t.x[1]);
            let Some(inverse) = s.try_inverse() else { continue };
            let d2 = (nu.transpose() * inverse * nu)[0];
            if d2 <= self.config.gate && best.is_none_or(|(_, b)| d2 < b) {
                best = Some((i, d2));
            }
        }
        best.map(|(i, _)| i)
    }

    /// Writes into each detection of the last set [`update`](Self::update) took the id of the
    /// track it updated or started (after [`observe_peers`](Self::observe_peers), which may give
    /// a new track a member's id); 0 for one it refused.
    pub fn label(&self, set: &mut DetectionSet) {
        for (d, &id) in set.detections.as_mut_slice().iter_mut().zip(&self.detection_tracks) {
            d.track_id = id;
        }
    }

    fn write(&self, header: swarm_schemas::Header, out: &mut TrackSet) {
        out.header = header;
        out.tracks.clear();
        let now = self.last_ns.unwrap_or(header.stamp.ns);
        let c = &self.config;
        for t in self.tracks.iter().filter(|t| t.existence >= c.report_existence && position_sigma(&t.p) <= c.report_position_sigma) {
            let mut covariance = [0.0; 16];
            covariance.copy_from_slice(t.p.transpose().as_slice());
            let _ = out.tracks.push(Track {
                id: t.id,
                heading_resolved: t.heading_resolved as u8,
                loaded: t.loaded as u8,
                missed: t.missed,
                pose: Pose2::new(t.x[0], t.x[1], wrap_angle(t.heading)),
                velocity_x: t.x[2],
                velocity_y: t.x[3],
                yaw_rate: t.yaw_rate,
                covariance,
                heading_sigma: t.turn[(0, 0)].sqrt(),
                existence: t.existence,
                age_s: (now - t.born_ns) as f64 * 1e-9,
                known_from: t.known_from,
                vehicle: t.vehicle,
            });
        }
    }
}

/// Covariance intersection of two estimates of the same state (Julier and Uhlmann 1997): the
/// information-weighted mean under the weight that leaves the smallest trace, consistent however
/// much of their information the two share.
fn intersect(xa: Vector4<f64>, pa: Matrix4<f64>, xb: Vector4<f64>, pb: Matrix4<f64>) -> Option<(Vector4<f64>, Matrix4<f64>)> {
    let (ia, ib) = (pa.try_inverse()?, pb.try_inverse()?);
    let mut best: Option<(f64, f64, Matrix4<f64>)> = None;
    for k in 0..10 {
        let w = 0.05 + 0.1 * k as f64;
        let Some(p) = (w * ia + (1.0 - w) * ib).try_inverse() else { continue };
        if best.as_ref().is_none_or(|b| p.trace() < b.0) {
            best = Some((p.trace(), w, p));
        }
    }
    let (_, w, p) = best?;
    let x = p * (w * ia * xa + (1.0 - w) * ib * xb);
    Some((x, 0.5 * (p + p.transpose())))
}

fn position_sigma(p: &Matrix4<f64>) -> f64 {
    (0.5 * (p[(0, 0)] + p[(1, 1)])).max(0.0).sqrt()
}

/// Moves a track on by `dt` seconds: the interacting multiple model's mixing (Blom and
/// Bar-Shalom 1988) of a cruising and a manoeuvring constant-velocity model, each model's
/// prediction, and their combination.
fn predict(t: &mut State, dt: f64, c: &TrackConfig) {
    if dt <= 0.0 {
        return;
    }
    // Markov switching from the models' mean sojourn times.
    let stay = [(-dt / c.cruise_s).exp(), (-dt / c.manoeuvre_s).exp()];
    let switch = |from: usize, to: usize| if from == to { stay[from] } else { 1.0 - stay[from] };
    let predicted_mode = [0, 1].map(|j| (0..2).map(|i| switch(i, j) * t.mode[i]).sum::<f64>());
    let mut mixed = t.models;
    for (j, m) in mixed.iter_mut().enumerate() {
        let weights = [0, 1].map(|i| switch(i, j) * t.mode[i] / predicted_mode[j].max(1e-300));
        let x: Vector4<f64> = weights[0] * t.models[0].0 + weights[1] * t.models[1].0;
        let mut p = Matrix4::zeros();
        for i in 0..2 {
            let dx = t.models[i].0 - x;
            p += weights[i] * (t.models[i].1 + dx * dx.transpose());
        }
        *m = (x, p);
    }
    let mut f = Matrix4::identity();
    f[(0, 2)] = dt;
    f[(1, 3)] = dt;
    for (m, sigma) in mixed.iter_mut().zip([c.cruise_acceleration_sigma, c.manoeuvre_acceleration_sigma]) {
        // Continuous white acceleration of intensity σ² per axis.
        let q = sigma * sigma;
        let (a, b, d) = (q * dt.powi(3) / 3.0, q * dt.powi(2) / 2.0, q * dt);
        let noise = Matrix4::new(a, 0.0, b, 0.0, 0.0, a, 0.0, b, b, 0.0, d, 0.0, 0.0, b, 0.0, d);
        *m = (f * m.0, f * m.1 * f.transpose() + noise);
    }
    t.models = mixed;
    t.mode = predicted_mode;
    combine(t);
    t.heading += t.yaw_rate * dt;
    let f = Matrix2::new(1.0, dt, 0.0, 1.0);
    let qw = c.yaw_acceleration_sigma.powi(2);
    let noise = Matrix2::new(qw * dt.powi(3) / 3.0, qw * dt * dt / 2.0, qw * dt * dt / 2.0, qw * dt);
    t.turn = f * t.turn * f.transpose() + noise;
    t.existence *= c.survival_per_s.powf(dt);
}

/// The combined estimate: the models' mixture by their probabilities.
fn combine(t: &mut State) {
    let total = t.mode[0] + t.mode[1];
    t.mode = t.mode.map(|m| m / total);
    t.x = t.mode[0] * t.models[0].0 + t.mode[1] * t.models[1].0;
    let mut p = Matrix4::zeros();
    for i in 0..2 {
        let dx = t.models[i].0 - t.x;
        p += t.mode[i] * (t.models[i].1 + dx * dx.transpose());
    }
    t.p = p;
}

/// The innovation's covariance and the innovation of detection `d` for track `t`.
fn innovation(t: &State, d: &swarm_schemas::Detection, c: &TrackConfig) -> (Matrix2<f64>, Vector2<f64>) {
    let r = (d.position_sigma as f64).max(c.min_position_sigma).powi(2);
    let s = t.p.fixed_view::<2, 2>(0, 0).into_owned() + Matrix2::from_diagonal_element(r);
    (s, Vector2::new(d.map_pose.x - t.x[0], d.map_pose.y - t.x[1]))
}

/// Each model's Kalman update with detection `d`, the models' probabilities from their
/// likelihoods, and the heading's update.
fn correct(t: &mut State, d: &swarm_schemas::Detection, c: &TrackConfig) {
    let r = (d.position_sigma as f64).max(c.min_position_sigma).powi(2);
    correct_position(t, Vector2::new(d.map_pose.x, d.map_pose.y), r);
    correct_heading(t, d.map_pose.theta, d.heading_resolved != 0, d.heading_sigma as f64, c);
}

/// Each model's Kalman update with a position `z` of variance `r` per axis, and the models'
/// probabilities from their likelihoods.
fn correct_position(t: &mut State, z: Vector2<f64>, r: f64) {
    correct_pair(t, 0, z, r);
}

/// The same with a measurement `z` of the state's pair at `offset` (0 the position, 2 the
/// velocity).
fn correct_pair(t: &mut State, offset: usize, z: Vector2<f64>, r: f64) {
    for (m, mode) in t.models.iter_mut().zip(t.mode.iter_mut()) {
        let s = m.1.fixed_view::<2, 2>(offset, offset).into_owned() + Matrix2::from_diagonal_element(r);
        let Some(inverse) = s.try_inverse() else { continue };
        let nu = z - m.0.fixed_rows::<2>(offset);
        let ph = m.1.fixed_view::<4, 2>(0, offset).into_owned();
        let gain = ph * inverse;
        m.0 += gain * nu;
        m.1 -= gain * ph.transpose();
        m.1 = 0.5 * (m.1 + m.1.transpose());
        let likelihood = (-0.5 * (nu.transpose() * inverse * nu)[0]).exp() / (std::f64::consts::TAU * s.determinant().sqrt());
        *mode *= likelihood.max(1e-300);
    }
    combine(t);
}

/// The heading's update by a measured heading `z` of σ `sigma` (`resolved`: front and back told
/// apart), and its resolution by the direction of travel.
fn correct_heading(t: &mut State, mut z: f64, resolved: bool, sigma: f64, c: &TrackConfig) {
    // Heading: the measured one, turned by π where it cannot tell front from back and the track
    // can (or has kept one side so far); then a scalar Kalman update, which the yaw rate follows.
    if !resolved && wrap_angle(z - t.heading).abs() > std::f64::consts::FRAC_PI_2 {
        z += std::f64::consts::PI;
    }
    let innovation = wrap_angle(z - t.heading);
    let r = sigma.max(0.005).powi(2);
    let gain = t.turn.column(0) / (t.turn[(0, 0)] + r);
    t.heading += gain[0] * innovation;
    t.yaw_rate += gain[1] * innovation;
    t.turn -= gain * t.turn.row(0);
    t.heading_resolved |= resolved;
    // The direction of travel, once the vehicle clearly moves, is its heading.
    let (vx, vy) = (t.x[2], t.x[3]);
    let speed = vx.hypot(vy);
    let speed_sigma = (0.5 * (t.p[(2, 2)] + t.p[(3, 3)])).sqrt();
    if speed >= c.resolve_min_speed && speed >= c.resolve_speed_sigmas * speed_sigma {
        let travel = vy.atan2(vx);
        if wrap_angle(travel - t.heading).abs() > std::f64::consts::FRAC_PI_2 {
            t.heading += std::f64::consts::PI;
        }
        t.heading = wrap_angle(t.heading);
        t.heading_resolved = true;
    }
}

/// How likely the ego's scan `points` would have seen a vehicle of `radius` (m) at map pose
/// `at`: the share of the beams toward it that reach it (a return no nearer than its near side,
/// or none at all), 0 out of the field of view, beyond the range, or not wholly inside the
/// verifier's grid (`grid_half`, m each side of the ego: nothing is detected outside it). The
/// tracker's detection probability is this times the configured one: a vehicle hidden behind
/// another, or out of sight, coasts instead of dying.
pub fn visibility(points: &swarm_schemas::PointScan, at: &Pose2, radius: f64, grid_half: f64) -> f64 {
    let (u, v) = points.frame_pose.inverse().apply(at.x, at.y);
    if u.abs() > grid_half - radius || v.abs() > grid_half - radius {
        return 0.0;
    }
    // The target in the sensor's frame at the first beam.
    let sensor = points.frame_pose.compose(&points.sensor_pose);
    let (x, y) = sensor.inverse().apply(at.x, at.y);
    let distance = x.hypot(y);
    let near = distance - radius;
    if !(near.is_finite() && near > 0.0 && near < points.range_max as f64) || points.angle_increment <= 0.0 {
        return 0.0;
    }
    let bearing = y.atan2(x);
    let half = (radius / distance).min(1.0).asin();
    let increment = points.angle_increment as f64;
    let first = ((bearing - half - points.angle_min as f64) / increment).ceil().max(0.0);
    let last = ((bearing + half - points.angle_min as f64) / increment).floor().min(points.beam_count as f64 - 1.0);
    if last < first {
        return 0.0;
    }
    let (first, last) = (first as u16, last as u16);
    let beams = (last - first + 1) as usize;
    let all = points.points.as_slice();
    let start = all.partition_point(|p| p.beam < first);
    // A return well before the near side blocks the view (10 cm: a vehicle's edge is not flat).
    let blocked = all[start..].iter().take_while(|p| p.beam <= last).filter(|p| (p.range as f64) < near - 0.1).count();
    (beams - blocked.min(beams)) as f64 / beams as f64
}

/// How likely any of the fused `scans` (the ego's and the foreign ones rebased onto the ego's
/// frame) would have seen a vehicle at `at`: one minus the chance that every scan missed it, each
/// by [`visibility`]. A vehicle hidden from the ego but in a peer's view is expected to be
/// detected (the fusion's point), so a track left without its detection there dies.
pub fn visibility_in<'a>(
    scans: impl IntoIterator<Item = &'a swarm_schemas::PointScan>,
    at: &Pose2,
    radius: f64,
    grid_half: f64,
) -> f64 {
    1.0 - scans.into_iter().map(|s| 1.0 - visibility(s, at, radius, grid_half)).product::<f64>()
}

#[cfg(test)]
mod tests;

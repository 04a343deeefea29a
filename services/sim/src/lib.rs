//! LivingLab simulator (seed §4 reference scenario): a hall with walls, racks, a picking station
//! and vehicles circulating between rack and station, each carrying a laser scanner.
//!
//! Ray casting gives the true range of each beam; the [`BeamModel`](swarm_sensor_model::BeamModel)
//! turns it into a reading, rounded to the sensor's resolution. Each vehicle scans at its own
//! phase and has its own free-running clock (offset, drift); stamps are in fleet time with a
//! residual synchronisation error inside the published bound. Everything random is drawn from a
//! generator seeded by `(scenario seed, vehicle, scan number)`, so a scan is the same whatever
//! order scans are asked for in.
#![deny(missing_docs)]

mod generate;
pub mod odometry;
pub mod raycast;
mod scenario;

pub use generate::{generated, GENERATED_DEVELOPMENT, GENERATED_HELD_OUT};
pub use odometry::{OdometryErrorModel, SimOdometer};
pub use scenario::*;

use rand::{Rng, SeedableRng};
use raycast::{cast, push_box, Owner, Wall};
use swarm_schemas::{wrap_angle, FleetStamp, LaserScan, Odometry, Pose2, Twist2};

/// Where a vehicle is and what it carries at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleState {
    /// Vehicle id.
    pub id: u32,
    /// Pose in the map frame (centre of the footprint).
    pub pose: Pose2,
    /// Carrying a load.
    pub loaded: bool,
    /// Outline at scan height.
    pub footprint: Footprint,
}

/// Ground truth of one simulated scan.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ScanTruth {
    /// True acquisition time (s since the scenario start).
    pub time_s: f64,
    /// The scanning vehicle's free-running clock at acquisition (ns).
    pub local_clock_ns: i64,
    /// All vehicles at acquisition, the scanning one included.
    pub vehicles: Vec<VehicleState>,
    /// Per vehicle (same order as `vehicles`): beams whose true range ends on its outline.
    pub beams_on: Vec<usize>,
    /// Per vehicle: the mean instant (s since the scenario start) of the beams on it, the
    /// acquisition time when none is: where a vehicle was seen is where it was then.
    pub seen_at_s: Vec<f64>,
}

impl ScanTruth {
    /// Beams of this scan on vehicle `id`.
    pub fn beams_on_vehicle(&self, id: u32) -> usize {
        self.vehicles.iter().position(|v| v.id == id).map_or(0, |i| self.beams_on[i])
    }

    /// Mean instant (s) of this scan's beams on vehicle `id` (the acquisition time when none).
    pub fn seen_at(&self, id: u32) -> f64 {
        self.vehicles.iter().position(|v| v.id == id).and_then(|i| self.seen_at_s.get(i).copied()).unwrap_or(self.time_s)
    }

    /// State of vehicle `id`.
    pub fn vehicle(&self, id: u32) -> Option<&VehicleState> {
        self.vehicles.iter().find(|v| v.id == id)
    }
}

/// Runs a [`Scenario`].
pub struct Simulator {
    scenario: Scenario,
    static_walls: Vec<Wall>,
    walls: Vec<Wall>,
    /// Real outlines per vehicle (scenario order): `[unloaded, loaded]`, the configured ones
    /// unless the scenario has an outline mismatch.
    outlines: Vec<[Footprint; 2]>,
    /// Vehicle states during a sweep (scratch).
    scratch_states: Vec<VehicleState>,
}

impl Simulator {
    /// A simulator of `scenario`.
    pub fn new(scenario: Scenario) -> Self {
        let mut static_walls = Vec::new();
        let hall = scenario.hall;
        push_box(
            &mut static_walls,
            &Pose2::new(hall.length / 2.0, hall.width / 2.0, 0.0),
            hall.length,
            hall.width,
            Owner::Static,
        );
        for o in &scenario.obstacles {
            push_box(&mut static_walls, &Pose2::new(o.center[0], o.center[1], o.theta), o.size[0], o.size[1], Owner::Static);
        }
        let m = scenario.deviations.outline_mismatch;
        let outlines = scenario
            .vehicles
            .iter()
            .map(|v| {
                let mut rng =
                    rand::rngs::StdRng::seed_from_u64(scenario.seed ^ (v.id as u64).wrapping_mul(0xA076_1D64_78BD_642F));
                let mut off = |f: Footprint| Footprint {
                    length: f.length + m * rng.random_range(-1.0..=1.0),
                    width: f.width + m * rng.random_range(-1.0..=1.0),
                };
                [off(scenario.footprints.unloaded), off(scenario.footprints.loaded)]
            })
            .collect();
        Self { scenario, static_walls, walls: Vec::new(), outlines, scratch_states: Vec::new() }
    }

    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// Time (s) of scan `seq` of vehicle `id`.
    pub fn scan_time(&self, id: u32, seq: u64) -> f64 {
        let phase = self.scenario.vehicle(id).map_or(0.0, |v| v.scan_phase_s);
        phase + seq as f64 / self.scenario.sensor.scan_rate_hz
    }

    /// The scan of vehicle `id` nearest in time to `t`.
    pub fn nearest_scan(&self, id: u32, t: f64) -> u64 {
        let phase = self.scenario.vehicle(id).map_or(0.0, |v| v.scan_phase_s);
        ((t - phase) * self.scenario.sensor.scan_rate_hz).round().max(0.0) as u64
    }

    /// States of all vehicles at time `t` (s), into `out` (cleared first).
    pub fn vehicle_states(&self, t: f64, out: &mut Vec<VehicleState>) {
        out.clear();
        for (v, outlines) in self.scenario.vehicles.iter().zip(&self.outlines) {
            out.push(self.vehicle_state(v, outlines, t));
        }
    }

    /// Drives leg after leg at `speed` and turns in place at each waypoint at `turn_rate`, so
    /// headings change continuously (scans a few ms apart see nearly the same pose).
    fn vehicle_state(&self, v: &VehicleSpec, outlines: &[Footprint; 2], t: f64) -> VehicleState {
        let route = self.scenario.routes.iter().find(|r| r.name == v.route).expect("validated");
        let n = route.waypoints.len();
        let point = |i: usize| route.waypoints[i % n];
        let leg_len = |i: usize| {
            let (a, b) = (point(i), point(i + 1));
            (b[0] - a[0]).hypot(b[1] - a[1])
        };
        let heading = |i: usize| {
            let (a, b) = (point(i), point(i + 1));
            (b[1] - a[1]).atan2(b[0] - a[0])
        };
        let turn = |i: usize| wrap_angle(heading(i + 1) - heading(i));
        let state = |leg: usize, along: f64, theta: f64| {
            let (a, h) = (point(leg), heading(leg));
            let loaded = route.loaded[leg % n];
            VehicleState {
                id: v.id,
                pose: Pose2::new(a[0] + h.cos() * along, a[1] + h.sin() * along, wrap_angle(theta + v.heading_offset)),
                loaded,
                footprint: outlines[loaded as usize],
            }
        };
        if v.speed <= 0.0 {
            // Parked at `start` metres along the route.
            let mut s = v.start.rem_euclid((0..n).map(leg_len).sum::<f64>().max(1e-9));
            let mut leg = 0;
            while leg + 1 < n && s > leg_len(leg) {
                s -= leg_len(leg);
                leg += 1;
            }
            return state(leg, s, heading(leg));
        }
        let rate = v.turn_rate.max(1e-3);
        let cycle: f64 = (0..n).map(|i| leg_len(i) / v.speed + turn(i).abs() / rate).sum();
        // A kidnapping moves the vehicle on along its route at once.
        let carried: f64 = self
            .scenario
            .events
            .iter()
            .filter_map(|e| match *e {
                PoseEvent::Kidnap { vehicle, at_s, distance_m } if vehicle == v.id && t >= at_s => Some(distance_m / v.speed),
                _ => None,
            })
            .sum();
        let mut time = (v.start / v.speed + t + carried).rem_euclid(cycle.max(1e-9));
        for leg in 0..n {
            let drive = leg_len(leg) / v.speed;
            if time <= drive {
                return state(leg, time * v.speed, heading(leg));
            }
            time -= drive;
            let turning = turn(leg).abs() / rate;
            if time <= turning || leg + 1 == n {
                let done = (time / turning.max(1e-9)).min(1.0);
                return state(leg, leg_len(leg), heading(leg) + turn(leg) * done);
            }
            time -= turning;
        }
        unreachable!("time is within one cycle")
    }

    /// Simulates scan `seq` of vehicle `id` into `scan` and its ground truth into `truth`.
    pub fn scan(&mut self, id: u32, seq: u64, scan: &mut LaserScan, truth: &mut ScanTruth) {
        let mount = self.scenario.vehicle(id).expect("vehicle exists").mount;
        let t = self.scan_time(id, seq);
        self.scan_from(id, 0, &mount, seq, t, scan, truth);
    }

    /// Like [`Simulator::scan`] for any scanner on vehicle `id`: sensor `sensor_id` at `mount` in
    /// the vehicle frame, acquired at simulation time `t` (real-time sources pass the instant
    /// they actually run at). Its noise is drawn independently of other sensors'.
    #[allow(clippy::too_many_arguments)]
    pub fn scan_from(
        &mut self,
        id: u32,
        sensor_id: u32,
        mount: &Pose2,
        seq: u64,
        t: f64,
        scan: &mut LaserScan,
        truth: &mut ScanTruth,
    ) {
        let sc = &self.scenario;
        let spec = sc.vehicle(id).expect("vehicle exists");
        let (clock_drift_ppm, clock_offset_s) = (spec.clock_drift_ppm, spec.clock_offset_s); // not the spec: it owns strings
        let sensor = sc.sensor;
        let mut rng = rand::rngs::StdRng::seed_from_u64(
            sc.seed
                ^ (id as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
                ^ seq.wrapping_mul(0xD1B5_4A32_D192_ED03)
                ^ (sensor_id as u64).wrapping_mul(0x94D0_49BB_1331_11EB),
        );

        truth.time_s = t;
        truth.local_clock_ns = (((t * (1.0 + clock_drift_ppm * 1e-6)) + clock_offset_s) * 1e9) as i64;
        self.vehicle_states(t, &mut truth.vehicles);
        truth.beams_on.clear();
        truth.beams_on.resize(truth.vehicles.len(), 0);
        truth.seen_at_s.clear();
        truth.seen_at_s.resize(truth.vehicles.len(), 0.0);

        let me = *truth.vehicles.iter().find(|v| v.id == id).expect("vehicle exists");
        let m = *mount;

        // Localisation error: the same for every sensor of the vehicle at one instant, and drawn
        // from its own generator so that scenarios without it keep their scans.
        let d = sc.deviations;
        let mut believed = me.pose;
        if d.pose_sigma_xy > 0.0 || d.pose_sigma_theta > 0.0 {
            let instant_us = (t * 1e6).round() as i64 as u64;
            let mut pose_rng = rand::rngs::StdRng::seed_from_u64(
                sc.seed ^ (id as u64).wrapping_mul(0xE703_7ED1_A0B4_28DB) ^ instant_us.wrapping_mul(0x8EBC_6AF0_9C88_C6E3),
            );
            let mut normal = || swarm_sensor_model::standard_normal(&mut pose_rng);
            believed.x += d.pose_sigma_xy * normal();
            believed.y += d.pose_sigma_xy * normal();
            believed.theta = wrap_angle(believed.theta + d.pose_sigma_theta * normal());
        }
        let twist = self.twist(id, t);
        // The truth's covariance: the deviation's, and at least (1 mm, 0.01°)² so that it is one.
        let (vxy, vt) = (d.pose_sigma_xy.max(1e-3).powi(2), d.pose_sigma_theta.max(1e-4 * 1.745).powi(2));

        // Stamp: fleet time with a residual error kept inside the bound it is published with.
        let clock = sc.clock;
        let err = (clock.sync_sigma_s * swarm_sensor_model::standard_normal(&mut rng))
            .clamp(-0.95 * clock.error_bound_s, 0.95 * clock.error_bound_s);
        let time_increment = sensor.angle_increment / std::f64::consts::TAU / sensor.scan_rate_hz;
        *scan = LaserScan {
            header: swarm_schemas::Header {
                vehicle_id: id,
                sensor_id,
                sequence: seq,
                stamp: FleetStamp::new(clock.epoch_ns + ((t + err) * 1e9).round() as i64, (clock.error_bound_s * 1e9) as i64),
                sensor_mount: m,
                vehicle_pose: believed,
                vehicle_twist: twist,
                pose_covariance: [vxy, 0.0, 0.0, 0.0, vxy, 0.0, 0.0, 0.0, vt],
                localisation: swarm_schemas::LocalisationState::Tracking as u8,
                pose_source: swarm_schemas::PoseSource::SimulatorTruth as u8,
                reserved: [0; 6],
            },
            angle_min: sensor.angle_min as f32,
            angle_increment: sensor.angle_increment as f32,
            // The mirror turns once per scan period; a scan cast from one instant took no time.
            time_increment: if sensor.sweep { time_increment as f32 } else { 0.0 },
            scan_time: (1.0 / sensor.scan_rate_hz) as f32,
            range_min: sensor.range_min as f32,
            range_max: sensor.model.range_max as f32,
            ..*scan
        };
        scan.ranges.clear();
        scan.intensities.clear();
        scan.flags.clear();
        let model = &sensor.model;
        let mut sensor_pose = Pose2::default();
        let mut scratch = std::mem::take(&mut self.scratch_states);
        for i in 0..sensor.beams {
            // The world as the mirror meets it: every SWEEP_BLOCK beams (0.2 ms) the vehicles
            // move on, the scanning one too (at 1 m/s 0.2 mm; without `sweep`, one instant).
            if i == 0 || (sensor.sweep && i % SWEEP_BLOCK == 0) {
                let at = if sensor.sweep { t + i as f64 * time_increment } else { t };
                let states = if i == 0 {
                    &truth.vehicles
                } else {
                    self.vehicle_states(at, &mut scratch);
                    &scratch
                };
                self.walls.clear();
                self.walls.extend_from_slice(&self.static_walls);
                for v in states.iter() {
                    push_box(&mut self.walls, &v.pose, v.footprint.length, v.footprint.width, Owner::Vehicle(v.id));
                }
                let me = states.iter().find(|v| v.id == id).expect("vehicle exists").pose;
                let (c, s) = (me.theta.cos(), me.theta.sin());
                sensor_pose = Pose2::new(me.x + c * m.x - s * m.y, me.y + s * m.x + c * m.y, me.theta + m.theta);
            }
            let a = sensor_pose.theta + sensor.angle_min + i as f64 * sensor.angle_increment;
            let dir = (a.cos(), a.sin());
            let hit = cast((sensor_pose.x, sensor_pose.y), dir, &self.walls, Some(Owner::Vehicle(id)));
            let z_star = match hit {
                Some((t_hit, owner)) if t_hit <= model.range_max => {
                    if let Owner::Vehicle(v) = owner {
                        if let Some(k) = truth.vehicles.iter().position(|x| x.id == v) {
                            truth.beams_on[k] += 1;
                            truth.seen_at_s[k] += i as f64 * scan.time_increment as f64;
                        }
                    }
                    t_hit
                }
                _ => model.range_max,
            };
            let z = if z_star >= model.range_max {
                // Nothing to reflect: no return, except for the random component.
                if rng.random::<f64>() < model.z_rand {
                    rng.random::<f64>() * model.range_max
                } else {
                    model.range_max
                }
            } else {
                model.sample(z_star, &mut rng)
            };
            let z = quantise(z, sensor.resolution);
            let reading = if z >= model.range_max - model.max_range_tolerance { f32::INFINITY } else { z as f32 };
            // Cannot overflow: beams ≤ MAX_BEAMS is validated.
            let _ = scan.ranges.push(reading);
        }
        self.scratch_states = scratch;
        for (at, &n) in truth.seen_at_s.iter_mut().zip(&truth.beams_on) {
            *at = t + if n > 0 { *at / n as f64 } else { 0.0 };
        }
    }

    /// The true velocity of vehicle `id` at `t` in its own frame (over the next millisecond).
    pub fn twist(&self, id: u32, t: f64) -> Twist2 {
        const DT: f64 = 1e-3;
        let pose = |at: f64| {
            let i = self.scenario.vehicles.iter().position(|v| v.id == id).expect("vehicle exists");
            self.vehicle_state(&self.scenario.vehicles[i], &self.outlines[i], at).pose
        };
        let (a, b) = (pose(t), pose(t + DT));
        let (c, s) = (a.theta.cos(), a.theta.sin());
        let (dx, dy) = (b.x - a.x, b.y - a.y);
        Twist2 { vx: (c * dx + s * dy) / DT, vy: (-s * dx + c * dy) / DT, omega: wrap_angle(b.theta - a.theta) / DT }
    }

    /// The true pose of vehicle `id` at `t`.
    pub fn pose_of(&self, id: u32, t: f64) -> Option<Pose2> {
        let i = self.scenario.vehicles.iter().position(|v| v.id == id)?;
        Some(self.vehicle_state(&self.scenario.vehicles[i], &self.outlines[i], t).pose)
    }
}

impl Simulator {
    /// A wheel odometer for vehicle `id` with the scenario's error model, started at time 0.
    pub fn odometer(&self, id: u32) -> Option<SimOdometer> {
        Some(SimOdometer::new(self.scenario.odometry, id, self.scenario.seed, self.pose_of(id, 0.0)?, 0.0))
    }

    /// Advances `odometer` (of vehicle `id`) to `t` (s) along the vehicle's true path, with the
    /// scenario's slips on the way, and returns its message for `t`, stamped in fleet time.
    pub fn odometry(&self, id: u32, odometer: &mut SimOdometer, t: f64) -> Odometry {
        let from = odometer.time_s();
        for e in &self.scenario.events {
            if let PoseEvent::Slip { vehicle, at_s, distance_m } = *e {
                if vehicle == id && at_s > from && at_s <= t {
                    odometer.slip(Pose2::new(distance_m, 0.0, 0.0));
                }
            }
            if let PoseEvent::Kidnap { vehicle, at_s, .. } = *e {
                if vehicle == id && at_s > from && at_s <= t {
                    // Integrate up to the instant, then move the truth without the wheels.
                    let before = at_s - 1e-6;
                    odometer.integrate(before, |u| self.pose_of(id, u.min(before)).unwrap_or_default());
                    odometer.teleport(self.pose_of(id, at_s).unwrap_or_default());
                }
            }
        }
        let clock = self.scenario.clock;
        let bound = (clock.error_bound_s * 1e9) as i64;
        odometer.advance(t, |u| self.pose_of(id, u).unwrap_or_default(), clock.epoch_ns, bound)
    }
}

/// Beams cast from one instant of a sweep (at 25 Hz and 541 beams, 0.22 ms of it).
const SWEEP_BLOCK: usize = 4;

/// Real-time pacing of a simulated scanner with `phase_s` and `rate_hz`, at `t` seconds of
/// simulation time: the scan that is due now (`None` before the first), and the wait until the
/// next one is due.
pub fn pacing(t: f64, phase_s: f64, rate_hz: f64) -> (Option<u64>, std::time::Duration) {
    // A tick that fires a little early still counts for the scan it is meant for.
    let k = ((t - phase_s) * rate_hz + 1e-3).floor();
    let next = phase_s + (k + 1.0) / rate_hz;
    let due = (k >= 0.0).then_some(k as u64);
    (due, std::time::Duration::from_secs_f64((next - t).max(0.0)))
}

fn quantise(z: f64, resolution: f64) -> f64 {
    if resolution > 0.0 {
        (z / resolution).round() * resolution
    } else {
        z
    }
}

/// Inserts a vehicle outline into a recorded scan by ray casting (keeping the nearer range of
/// each beam) and returns how many beams now end on it. `pose` is the vehicle's centre in the
/// sensor frame; readings on it are drawn from `model` and rounded to `resolution`.
pub fn insert_vehicle<R: Rng>(
    scan: &mut LaserScan,
    pose: &Pose2,
    footprint: Footprint,
    model: &swarm_sensor_model::BeamModel,
    resolution: f64,
    rng: &mut R,
) -> usize {
    let mut walls = Vec::with_capacity(4);
    push_box(&mut walls, pose, footprint.length, footprint.width, Owner::Vehicle(u32::MAX));
    let mut hits = 0;
    for i in 0..scan.ranges.len() {
        let a = scan.beam_angle(i) as f64;
        if let Some((t, _)) = cast((0.0, 0.0), (a.cos(), a.sin()), &walls, None) {
            let current = scan.ranges[i];
            let valid = current.is_finite() && current > scan.range_min && current <= scan.range_max;
            if !valid || (t as f32) < current {
                let z = model.sample(t, rng).min(model.range_max);
                // A dropout reads as the recorded scanner's own no-echo value.
                let z = if z >= model.range_max - model.max_range_tolerance { scan.range_max as f64 } else { z };
                scan.ranges.as_mut_slice()[i] = quantise(z, resolution) as f32;
                hits += 1;
            }
        }
    }
    hits
}

/// Free space the built-in and generated scenarios keep around every vehicle (m): the
/// verifier's ring (0.12–0.20 m outside the outline) must see free space around a vehicle, as
/// around a vehicle in a real hall (aisles are planned wider than the vehicles).
pub const CLEARANCE: f64 = 0.25;

impl Simulator {
    /// The first instant (every 50 ms over the scenario's ego scans) at which a vehicle, grown
    /// by [`CLEARANCE`], leaves the hall or touches another vehicle or an obstacle; `None` when
    /// the scenario keeps every vehicle clear.
    pub fn clearance_problem(&self) -> Option<String> {
        let sc = &self.scenario;
        let obstacles: Vec<_> =
            sc.obstacles.iter().map(|o| corners(&Pose2::new(o.center[0], o.center[1], o.theta), o.size[0], o.size[1])).collect();
        let mut states = Vec::new();
        let duration = sc.ego_scans as f64 / sc.sensor.scan_rate_hz;
        let mut t = 0.0;
        while t < duration {
            self.vehicle_states(t, &mut states);
            let grown: Vec<_> = states
                .iter()
                .map(|v| corners(&v.pose, v.footprint.length + 2.0 * CLEARANCE, v.footprint.width + 2.0 * CLEARANCE))
                .collect();
            let bodies: Vec<_> = states.iter().map(|v| corners(&v.pose, v.footprint.length, v.footprint.width)).collect();
            for (i, a) in grown.iter().enumerate() {
                let id = states[i].id;
                if !a.iter().all(|c| c.0 > 0.0 && c.1 > 0.0 && c.0 < sc.hall.length && c.1 < sc.hall.width) {
                    return Some(format!("vehicle {id} leaves the hall at t = {t:.2}"));
                }
                if let Some(j) = bodies.iter().enumerate().position(|(j, b)| j != i && !sc.conflicts && overlap(a, b)) {
                    return Some(format!("vehicles {id} and {} come too close at t = {t:.2}", states[j].id));
                }
                if let Some(o) = sc.obstacles.iter().zip(&obstacles).find(|(_, b)| overlap(a, b)) {
                    return Some(format!("vehicle {id} comes too close to {} at t = {t:.2}", o.0.name));
                }
            }
            t += 0.05;
        }
        None
    }
}

/// Corners of a rectangle at `pose`.
fn corners(pose: &Pose2, length: f64, width: f64) -> [(f64, f64); 4] {
    let (c, s) = (pose.theta.cos(), pose.theta.sin());
    let (l, w) = (length / 2.0, width / 2.0);
    [(l, w), (-l, w), (-l, -w), (l, -w)].map(|(u, v)| (pose.x + c * u - s * v, pose.y + s * u + c * v))
}

/// Separating-axis test of two rectangles.
fn overlap(a: &[(f64, f64); 4], b: &[(f64, f64); 4]) -> bool {
    let axes = [(a[0], a[1]), (a[1], a[2]), (b[0], b[1]), (b[1], b[2])];
    axes.iter().all(|(p, q)| {
        let n = (q.1 - p.1, p.0 - q.0);
        let project = |r: &[(f64, f64); 4]| {
            let d: Vec<f64> = r.iter().map(|c| c.0 * n.0 + c.1 * n.1).collect();
            (d.iter().cloned().fold(f64::INFINITY, f64::min), d.iter().cloned().fold(f64::NEG_INFINITY, f64::max))
        };
        let (ra, rb) = (project(a), project(b));
        ra.1 > rb.0 && rb.1 > ra.0
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_scenario_parses_and_is_deterministic() {
        let sc = Scenario::livinglab();
        assert!(sc.vehicles.len() >= 5);
        let mut a = Simulator::new(sc.clone());
        let mut b = Simulator::new(sc);
        let (mut s1, mut s2) = (LaserScan::default(), LaserScan::default());
        let (mut t1, mut t2) = (ScanTruth::default(), ScanTruth::default());
        a.scan(0, 100, &mut s1, &mut t1);
        b.scan(1, 5, &mut s2, &mut t2); // other calls in between must not matter
        b.scan(0, 100, &mut s2, &mut t2);
        assert_eq!(s1, s2);
        assert_eq!(t1, t2);
        assert_eq!(s1.ranges.len(), 541);
    }

    #[test]
    fn a_vehicle_ahead_is_hit_at_its_true_range() {
        let mut sc = Scenario::livinglab();
        sc.sensor.model = swarm_sensor_model::BeamModel { z_hit: 1.0, z_short: 0.0, z_max: 0.0, z_rand: 0.0, ..sc.sensor.model };
        // Vehicle 1 parked 3 m ahead of vehicle 0 on the same leg.
        for v in sc.vehicles.iter_mut() {
            v.speed = 0.0;
            if v.id == 1 {
                v.start = 3.0;
            }
        }
        let mut sim = Simulator::new(sc);
        let mut scan = LaserScan::default();
        let mut truth = ScanTruth::default();
        sim.scan(0, 0, &mut scan, &mut truth);
        // Sensor 0.30 m ahead of centre 0; vehicle 1's rear face at 3.0 − 0.35 (loaded 0.8 → 0.40).
        let centre = scan.ranges[270];
        let expected = 3.0 - truth.vehicle(1).unwrap().footprint.length / 2.0 - 0.30;
        assert!((centre as f64 - expected).abs() < 0.025, "{centre} vs {expected}");
        assert!(truth.beams_on_vehicle(1) >= 10);
        assert_eq!(truth.beams_on_vehicle(0), 0, "own outline is not scanned");
    }

    #[test]
    fn pacing_names_the_due_scan_and_the_wait() {
        let (due, wait) = pacing(1.0005, -0.003, 25.0);
        assert_eq!(due, Some(25));
        assert!((wait.as_secs_f64() - (1.037 - 1.0005)).abs() < 1e-9);
        assert_eq!(pacing(0.0, 0.01, 25.0).0, None);
        assert_eq!(pacing(0.0399995, 0.0, 25.0).0, Some(1)); // 0.5 µs early still counts
    }

    #[test]
    fn stamps_carry_the_bound_and_stay_within_it() {
        let mut sim = Simulator::new(Scenario::livinglab());
        let (mut s, mut t) = (LaserScan::default(), ScanTruth::default());
        for seq in 0..200 {
            sim.scan(2, seq, &mut s, &mut t);
            let truth_ns = sim.scenario().clock.epoch_ns + (t.time_s * 1e9).round() as i64;
            assert!((s.header.stamp.ns - truth_ns).abs() <= s.header.stamp.error_bound_ns);
        }
    }

    #[test]
    fn built_in_scenarios_keep_vehicles_apart_and_clear_of_obstacles() {
        for (name, _, _) in BUILTIN_SCENARIOS {
            let sim = Simulator::new(Scenario::builtin(name).expect("listed"));
            assert_eq!(sim.clearance_problem(), None, "{name}");
        }
        // A conflict scenario's vehicles touch on purpose; unflagged, the check finds them.
        let mut crossing = Scenario::builtin("crossing").expect("listed");
        crossing.conflicts = false;
        let problem = Simulator::new(crossing).clearance_problem().expect("the crossing's vehicles meet");
        assert!(problem.contains("vehicles 0 and 1 come too close"), "{problem}");
    }

    #[test]
    fn the_clearance_check_finds_a_vehicle_that_drives_into_an_obstacle() {
        let mut sc = Scenario::livinglab();
        let v = sc.vehicles[0].clone();
        let route = sc.routes.iter().find(|r| r.name == v.route).unwrap();
        let [x, y] = route.waypoints[0];
        sc.obstacles.push(Obstacle { name: "in the way".into(), center: [x, y], size: [0.3, 0.3], theta: 0.0, mapped: false });
        let problem = Simulator::new(sc).clearance_problem().expect("a box on the route");
        assert!(problem.contains("in the way"), "{problem}");
    }

    #[test]
    fn deviations_change_what_vehicles_are_told_not_what_their_beams_see() {
        let plain = Scenario::livinglab();
        let mut deviating = plain.clone();
        deviating.deviations = Deviations {
            pose_sigma_xy: 0.02,
            pose_sigma_theta: 0.01,
            outline_mismatch: 0.03,
            map_offset: [0.1, -0.2],
            map_rotation: 0.01,
        };
        deviating.obstacles[0].mapped = false;
        // The map: the unmapped obstacle is gone, the rest moved.
        let (a, b) = (plain.static_segments(), deviating.static_segments());
        assert_eq!(a.len(), b.len() + 4);
        let (c, s) = (0.01f64.cos(), 0.01f64.sin());
        let p = a[0];
        assert!((b[0][0] - (c * p[0] - s * p[1] + 0.1)).abs() < 1e-12 && (b[0][1] - (s * p[0] + c * p[1] - 0.2)).abs() < 1e-12);
        // Poses in the headers are off by about σ; the truth is not; outlines stay within ±3 cm.
        let (mut sim_a, mut sim_b) = (Simulator::new(plain.clone()), Simulator::new(deviating));
        let (mut sa, mut sb, mut ta, mut tb) =
            (LaserScan::default(), LaserScan::default(), ScanTruth::default(), ScanTruth::default());
        let mut squared = 0.0;
        for seq in 0..400 {
            sim_a.scan(0, seq, &mut sa, &mut ta);
            sim_b.scan(0, seq, &mut sb, &mut tb);
            assert_eq!(sa.header.vehicle_pose, ta.vehicle(0).unwrap().pose, "no deviation: the header is the truth");
            let (told, real) = (sb.header.vehicle_pose, tb.vehicle(0).unwrap().pose);
            assert_eq!(real, ta.vehicle(0).unwrap().pose);
            squared += (told.x - real.x).powi(2);
            for v in &tb.vehicles {
                let nominal = plain.footprints.get(v.loaded);
                assert!((v.footprint.length - nominal.length).abs() <= 0.03 && (v.footprint.width - nominal.width).abs() <= 0.03);
            }
        }
        let sigma = (squared / 400.0).sqrt();
        assert!((0.015..0.025).contains(&sigma), "σ x = {sigma}");
        // The unmapped obstacle is still in the world: the scans see the same walls.
        let near: usize = sa.ranges.iter().zip(sb.ranges.iter()).filter(|(x, y)| (**x - **y).abs() < 0.1).count();
        assert!(near > 400, "{near} of 541 beams agree");
    }

    #[test]
    fn a_sideways_vehicle_moves_across_its_heading() {
        let mut sc = Scenario::livinglab();
        sc.vehicles[0].heading_offset = std::f64::consts::FRAC_PI_2;
        let sim = Simulator::new(sc);
        let (mut a, mut b) = (Vec::new(), Vec::new());
        sim.vehicle_states(1.0, &mut a);
        sim.vehicle_states(1.5, &mut b);
        let (p, q) = (a[0].pose, b[0].pose);
        let motion = (q.y - p.y).atan2(q.x - p.x);
        assert!((wrap_angle(p.theta - motion).abs() - std::f64::consts::FRAC_PI_2).abs() < 1e-9);
    }
}

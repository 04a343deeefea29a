//! Generated halls: random layouts built from the parts the built-in scenarios place by hand —
//! rack rows with loops around them, a dock with vehicles parked side by side, open floor at
//! the ends, unmapped pallets and boxes by the walls and on the floor, mapped pillars, vehicles
//! that drive sideways — with a deployed vehicle's deviations (localisation noise σ 2 cm /
//! 0.5°, outlines up to ±3 cm off, a map a little shifted and turned).
//!
//! A few hand-made halls are too few to choose parameters on without fitting them; a seed
//! range of generated halls gives many layouts of each kind. [`GENERATED_DEVELOPMENT`] seeds
//! may be used for choosing, [`GENERATED_HELD_OUT`] seeds only report how the choices carry
//! over. Every generated hall keeps [`CLEARANCE`](crate::CLEARANCE) free around each vehicle
//! (a draw that does not is drawn again).

use crate::{Deviations, Hall, Obstacle, Route, Scenario, ScenarioError, Simulator, VehicleSpec};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use std::ops::RangeInclusive;

/// Seeds of the generated halls parameters may be chosen on.
pub const GENERATED_DEVELOPMENT: RangeInclusive<u64> = 1..=8;
/// Seeds of the generated halls never used for choosing anything.
pub const GENERATED_HELD_OUT: RangeInclusive<u64> = 1001..=1008;

/// Ego scans of a generated hall (40 s at 25 Hz).
const EGO_SCANS: usize = 1000;
/// Free distance (m) an obstacle keeps from a route: half a turning vehicle's diagonal (0.52 m
/// for the loaded outline 3 cm too big), the clearance, a margin.
const ROUTE_KEEP_OUT: f64 = 0.52 + crate::CLEARANCE + 0.05;
/// Draws tried before giving up on a seed (each draw is checked by the simulator).
const DRAWS: u64 = 200;

/// The generated hall of `seed`: the same seed gives the same hall. An error if none of
/// `DRAWS` draws keeps every vehicle clear (seeds 1–5000 all find one within them).
pub fn generated(seed: u64) -> Result<Scenario, ScenarioError> {
    (0..DRAWS)
        .map(|draw| layout(seed, draw))
        .find(|sc| Simulator::new(sc.clone()).clearance_problem().is_none())
        .ok_or_else(|| ScenarioError::Invalid(format!("generated-{seed}: no layout keeps the vehicles clear in {DRAWS} draws")))
}

/// Rectangle (centre, length along x', width, heading) for the keep-out tests.
#[derive(Clone, Copy)]
struct Rect {
    x: f64,
    y: f64,
    length: f64,
    width: f64,
    theta: f64,
}

impl Rect {
    fn corners(&self) -> [(f64, f64); 4] {
        crate::corners(&swarm_schemas::Pose2::new(self.x, self.y, self.theta), self.length, self.width)
    }

    fn grown(&self, by: f64) -> Rect {
        Rect { length: self.length + 2.0 * by, width: self.width + 2.0 * by, ..*self }
    }

    /// The band a vehicle sweeps along the leg `a → b`, `keep` wide on each side and past each end.
    fn leg(a: [f64; 2], b: [f64; 2], keep: f64) -> Rect {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let length = dx.hypot(dy) + 2.0 * keep;
        Rect { x: (a[0] + b[0]) / 2.0, y: (a[1] + b[1]) / 2.0, length, width: 2.0 * keep, theta: dy.atan2(dx) }
    }

    fn overlaps(&self, other: &Rect) -> bool {
        crate::overlap(&self.corners(), &other.corners())
    }

    fn inside(&self, hall: &Hall, margin: f64) -> bool {
        self.corners().iter().all(|c| c.0 > margin && c.1 > margin && c.0 < hall.length - margin && c.1 < hall.width - margin)
    }
}

fn layout(seed: u64, draw: u64) -> Scenario {
    let mut rng = StdRng::seed_from_u64(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ draw.wrapping_mul(0xD1B5_4A32_D192_ED03));
    let base = Scenario::livinglab(); // sensor, outlines, clock: the project's vehicles
    let rows = rng.random_range(1..=3usize);
    let thickness = rng.random_range(1.0..1.3);
    let aisle = rng.random_range(3.0..3.8);
    let dock = rng.random_range(3.2..5.0); // open floor along the south wall, loop 0 along its top
    let row_length = rng.random_range(9.0..18.0);
    let end_gap = rng.random_range(1.4..2.2);
    let (west, east) = (rng.random_range(2.5..4.5), rng.random_range(2.5..4.5));
    let row_x0 = west + end_gap;
    let row_x1 = row_x0 + row_length;
    let row_y = |k: usize| dock + aisle / 2.0 + thickness / 2.0 + k as f64 * (thickness + aisle);
    let hall = Hall { length: row_x1 + end_gap + east, width: row_y(rows - 1) + thickness / 2.0 + aisle };

    let mut obstacles = Vec::new();
    let mut solid: Vec<Rect> = Vec::new(); // racks, pillars, pallets, boxes (as placed)
    for k in 0..rows {
        let rack = Rect { x: (row_x0 + row_x1) / 2.0, y: row_y(k), length: row_length, width: thickness, theta: 0.0 };
        obstacles.push(obstacle(format!("rack row {k}"), &rack, true));
        solid.push(rack);
    }

    // Loops around every other row (they share no aisle), a lane in the last aisle otherwise.
    let mut routes = Vec::new();
    let mut vehicles: Vec<VehicleSpec> = Vec::new();
    let (loop_x0, loop_x1) = (west, row_x1 + end_gap);
    let mut moving_routes = Vec::new();
    for k in (0..rows).step_by(2) {
        let (south, north) = (row_y(k) - thickness / 2.0 - aisle / 2.0, row_y(k) + thickness / 2.0 + aisle / 2.0);
        let mut waypoints = vec![[loop_x0, south], [loop_x1, south], [loop_x1, north], [loop_x0, north]];
        if rng.random_bool(0.5) {
            waypoints.reverse();
        }
        moving_routes.push((format!("loop {k}"), waypoints, true));
    }
    if rows % 2 == 0 {
        let y = row_y(rows - 1) + thickness / 2.0 + aisle / 2.0;
        let waypoints = vec![[row_x0, y - 0.55], [row_x1, y - 0.55], [row_x1, y + 0.55], [row_x0, y + 0.55]];
        moving_routes.push(("lane".into(), waypoints, false));
    }
    for (name, waypoints, sideways_allowed) in moving_routes {
        let perimeter: f64 = (0..waypoints.len())
            .map(|i| {
                let (a, b) = (waypoints[i], waypoints[(i + 1) % waypoints.len()]);
                (b[0] - a[0]).hypot(b[1] - a[1])
            })
            .sum();
        let count = rng.random_range(2..=3usize).min((perimeter / 6.0) as usize).max(1);
        let speed = rng.random_range(0.6..1.2);
        let offset = rng.random_range(0.0..perimeter);
        let sideways = sideways_allowed && rng.random_bool(0.4);
        for i in 0..count {
            let id = vehicles.len() as u32;
            let mut v = vehicle(id, &name, speed, (offset + i as f64 * perimeter / count as f64) % perimeter, &mut rng);
            if sideways && i == 1 {
                v.heading_offset = std::f64::consts::FRAC_PI_2;
            }
            vehicles.push(v);
        }
        let loaded = (0..waypoints.len()).map(|_| rng.random_bool(0.5)).collect();
        routes.push(Route { name, waypoints, loaded });
    }
    let keep_out: Vec<Rect> = routes
        .iter()
        .flat_map(|r| {
            let n = r.waypoints.len();
            (0..n).map(move |i| Rect::leg(r.waypoints[i], r.waypoints[(i + 1) % n], ROUTE_KEEP_OUT))
        })
        .collect();

    // Vehicles parked at the dock (side by side, some in a row of bays) and on open floor.
    let mut parked: Vec<Rect> = Vec::new();
    let bays = rng.random_range(0..=3usize);
    let mut x = rng.random_range(west + 0.8..hall.length - east - 3.5);
    for _ in 0..bays {
        let y = rng.random_range(0.72..1.1);
        let facing = if rng.random_bool(0.5) { -1.0 } else { 1.0 } * std::f64::consts::FRAC_PI_2; // to the wall or away
        park(&mut routes, &mut vehicles, &mut parked, [x, y], facing, &mut rng);
        x += rng.random_range(0.9..1.8);
    }
    if rng.random_bool(0.5) {
        let at = [rng.random_range(0.8..west - 0.6), rng.random_range(1.0..hall.width - 1.0)];
        let theta: f64 = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
        park(&mut routes, &mut vehicles, &mut parked, at, theta, &mut rng);
    }

    // Unmapped pallets and boxes, mapped pillars: by a wall or on open floor, never in a route's
    // band, apart from each other and from parked vehicles.
    let unmapped = rng.random_range(3..=7usize);
    let pillars = rng.random_range(0..=2usize);
    let mut placed = 0;
    for attempt in 0..400 {
        if placed == unmapped + pillars {
            break;
        }
        let pillar = placed >= unmapped;
        let kind = if pillar { 10 } else { rng.random_range(0..10) };
        let (size, name, pair) = match kind {
            0..=4 => ([1.2, 0.8], format!("pallet {attempt}"), false),
            5..=8 => (box_size(&base, &mut rng), format!("box {attempt}"), false),
            9 => ([1.2, 1.7], format!("pallet pair {attempt}"), true), // two pallets, split below
            _ => {
                let side = rng.random_range(0.3..0.5);
                ([side, side], format!("pillar {attempt}"), false)
            }
        };
        let turned = if rng.random_bool(0.6) { 0.0 } else { rng.random_range(-0.35..0.35) };
        let across = if rng.random_bool(0.5) { std::f64::consts::FRAC_PI_2 } else { 0.0 };
        let theta = turned + across;
        let mut r = Rect { x: 0.0, y: 0.0, length: size[0], width: size[1], theta };
        let (c, s) = (theta.cos().abs(), theta.sin().abs());
        let (half_x, half_y) = ((r.length * c + r.width * s) / 2.0, (r.length * s + r.width * c) / 2.0);
        let gap = rng.random_range(0.03..0.6);
        (r.x, r.y) = match rng.random_range(0..5) {
            0 => (rng.random_range(0.5..hall.length - 0.5), half_y + gap), // south wall
            1 => (rng.random_range(0.5..hall.length - 0.5), hall.width - half_y - gap), // north wall
            2 => (half_x + gap, rng.random_range(0.5..hall.width - 0.5)),  // west wall
            3 => (hall.length - half_x - gap, rng.random_range(0.5..hall.width - 0.5)), // east wall
            _ => (rng.random_range(0.5..hall.length - 0.5), rng.random_range(0.5..dock)), // dock floor
        };
        let pieces: Vec<Rect> = if pair {
            // Two pallets side by side, 5–20 cm apart.
            let apart = rng.random_range(0.05..0.2);
            let (c, s) = (theta.cos(), theta.sin());
            let shift = (0.8 + apart) / 2.0;
            [-1.0, 1.0]
                .iter()
                .map(|k| Rect { x: r.x - s * shift * k, y: r.y + c * shift * k, length: 1.2, width: 0.8, theta })
                .collect()
        } else {
            vec![r]
        };
        let clear = pieces.iter().all(|p| {
            p.inside(&hall, 0.02)
                && !keep_out.iter().any(|k| k.overlaps(p))
                && !solid.iter().any(|s| s.grown(0.1).overlaps(p))
                && !parked.iter().any(|v| v.grown(crate::CLEARANCE + 0.05).overlaps(p))
        });
        if clear {
            for (i, p) in pieces.iter().enumerate() {
                obstacles.push(obstacle(if pieces.len() > 1 { format!("{name}/{i}") } else { name.clone() }, p, pillar));
                solid.push(*p);
            }
            placed += 1;
        }
    }

    let moving: Vec<u32> = vehicles.iter().filter(|v| v.speed > 0.0 && v.id != 0).map(|v| v.id).collect();
    let mut peers: Vec<u32> = moving.iter().copied().filter(|_| rng.random_bool(0.6)).take(4).collect();
    if peers.is_empty() {
        peers.extend(moving.first());
    }
    if let Some(p) = vehicles.iter().find(|v| v.speed == 0.0) {
        if rng.random_bool(0.4) {
            peers.push(p.id);
        }
    }
    Scenario {
        name: format!("generated-{seed}"),
        seed: seed.wrapping_mul(7919).wrapping_add(draw),
        ego: 0,
        peers,
        share_peers: Vec::new(),
        ego_scans: EGO_SCANS,
        sensor: base.sensor,
        footprints: base.footprints,
        clock: base.clock,
        hall,
        obstacles,
        routes,
        vehicles,
        deviations: Deviations {
            pose_sigma_xy: 0.02,
            pose_sigma_theta: 0.5f64.to_radians(),
            outline_mismatch: 0.03,
            map_offset: [rng.random_range(-0.025..0.025), rng.random_range(-0.025..0.025)],
            map_rotation: rng.random_range(-0.002..0.002),
        },
        odometry: base.odometry,
        events: Vec::new(),
        conflicts: false,
    }
}

/// Boxes differ from every configured outline by at least this much in length or width (m): a
/// box of a vehicle's size is a vehicle to any detector that has no map of it.
const BOX_UNLIKE_OUTLINE: f64 = 0.15;

/// A box size (m) from 0.3 × 0.3 to 1.1 × 0.7, unlike every outline.
fn box_size(base: &Scenario, rng: &mut StdRng) -> [f64; 2] {
    let outlines = [base.footprints.unloaded, base.footprints.loaded];
    loop {
        let (a, b): (f64, f64) = (rng.random_range(0.3..1.1), rng.random_range(0.3..0.7));
        let (long, short) = (a.max(b), a.min(b));
        let like =
            |f: &crate::Footprint| (long - f.length).abs() < BOX_UNLIKE_OUTLINE && (short - f.width).abs() < BOX_UNLIKE_OUTLINE;
        if !outlines.iter().any(like) {
            return [a, b];
        }
    }
}

fn obstacle(name: String, r: &Rect, mapped: bool) -> Obstacle {
    Obstacle { name, center: [r.x, r.y], size: [r.length, r.width], theta: r.theta, mapped }
}

fn vehicle(id: u32, route: &str, speed: f64, start: f64, rng: &mut StdRng) -> VehicleSpec {
    VehicleSpec {
        id,
        route: route.into(),
        speed,
        start,
        turn_rate: 1.0,
        heading_offset: 0.0,
        mount: swarm_schemas::Pose2::new(0.30, 0.0, 0.0),
        scan_phase_s: rng.random_range(0.0..0.04),
        clock_offset_s: rng.random_range(-2.0..2.0),
        clock_drift_ppm: rng.random_range(-30.0..30.0),
    }
}

/// A vehicle parked at `at`, facing `theta` (a two-waypoint route it stands at the start of).
fn park(
    routes: &mut Vec<Route>,
    vehicles: &mut Vec<VehicleSpec>,
    parked: &mut Vec<Rect>,
    at: [f64; 2],
    theta: f64,
    rng: &mut StdRng,
) {
    let ahead = [at[0] + 0.5 * theta.cos(), at[1] + 0.5 * theta.sin()];
    let id = vehicles.len() as u32;
    let name = format!("parked {id}");
    let loaded = rng.random_bool(0.5);
    routes.push(Route { name: name.clone(), waypoints: vec![at, ahead], loaded: vec![loaded, loaded] });
    vehicles.push(vehicle(id, &name, 0.0, 0.0, rng));
    parked.push(Rect { x: at[0], y: at[1], length: 0.83, width: 0.63, theta });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generated_halls_are_valid_repeatable_and_differ() {
        let seeds: Vec<u64> = GENERATED_DEVELOPMENT.chain(GENERATED_HELD_OUT).collect();
        let halls: Vec<Scenario> = seeds.iter().map(|&s| generated(s).expect("a layout")).collect();
        for (seed, sc) in seeds.iter().zip(&halls) {
            // Valid as a scenario file is, and clear around every vehicle.
            let text = toml::to_string(sc).expect("serialises");
            let back = Scenario::from_toml(&text).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
            assert_eq!(Simulator::new(back).clearance_problem(), None, "seed {seed}");
            assert!(sc.obstacles.iter().any(|o| !o.mapped), "seed {seed}: unmapped obstacles");
            assert!(!sc.peers.is_empty() && sc.vehicles.len() >= 3, "seed {seed}");
        }
        assert_eq!(generated(3).unwrap(), halls[2], "the same seed, the same hall");
        let sizes: std::collections::BTreeSet<_> = halls.iter().map(|h| (h.hall.length * 10.0) as i64).collect();
        assert!(sizes.len() > seeds.len() / 2, "layouts differ: {sizes:?}");
        let parked = halls.iter().filter(|h| h.vehicles.iter().any(|v| v.speed == 0.0)).count();
        let sideways = halls.iter().filter(|h| h.vehicles.iter().any(|v| v.heading_offset != 0.0)).count();
        assert!(parked > 2 && sideways > 2, "parked in {parked}, sideways in {sideways} halls");
    }
}

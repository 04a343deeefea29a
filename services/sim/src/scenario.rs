//! Scenario format (TOML) and the built-in LivingLab default.

use serde::{Deserialize, Serialize};
use swarm_schemas::Pose2;
use swarm_sensor_model::BeamModel;

/// The built-in scenario, embedded so that a fresh machine needs no files.
pub const DEFAULT_SCENARIO_TOML: &str = include_str!("scenarios/livinglab.toml");

/// What a built-in scenario may be used for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScenarioRole {
    /// Parameters are chosen on it.
    Development,
    /// Never used for choosing parameters: it only reports how they carry over.
    HeldOut,
}

impl ScenarioRole {
    /// Word for reports.
    pub fn label(self) -> &'static str {
        match self {
            ScenarioRole::Development => "development",
            ScenarioRole::HeldOut => "held-out",
        }
    }
}

/// The built-in scenarios: name, role, TOML text.
pub const BUILTIN_SCENARIOS: [(&str, ScenarioRole, &str); 12] = [
    ("livinglab", ScenarioRole::Development, DEFAULT_SCENARIO_TOML),
    ("livinglab-deployed", ScenarioRole::Development, include_str!("scenarios/livinglab-deployed.toml")),
    ("pallet-yard", ScenarioRole::Development, include_str!("scenarios/pallet-yard.toml")),
    ("dock-lanes", ScenarioRole::Development, include_str!("scenarios/dock-lanes.toml")),
    ("open-floor", ScenarioRole::Development, include_str!("scenarios/open-floor.toml")),
    ("crossdock", ScenarioRole::HeldOut, include_str!("scenarios/crossdock.toml")),
    ("narrow-aisles", ScenarioRole::HeldOut, include_str!("scenarios/narrow-aisles.toml")),
    ("busy-floor", ScenarioRole::HeldOut, include_str!("scenarios/busy-floor.toml")),
    // Conflicts for the collision warning (issue 34), held out from every choice.
    ("crossing", ScenarioRole::HeldOut, include_str!("scenarios/crossing.toml")),
    ("head-on", ScenarioRole::HeldOut, include_str!("scenarios/head-on.toml")),
    ("overtaking", ScenarioRole::HeldOut, include_str!("scenarios/overtaking.toml")),
    ("blind-corner", ScenarioRole::HeldOut, include_str!("scenarios/blind-corner.toml")),
];

/// A whole simulated hall with its vehicles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Name shown in reports.
    pub name: String,
    /// Seed of all randomness: the same seed gives the same scans.
    pub seed: u64,
    /// Vehicle whose view is evaluated.
    pub ego: u32,
    /// Vehicles whose scans the ego receives and fuses.
    pub peers: Vec<u32>,
    /// Vehicles whose object lists (shared tracks) the ego receives; in an evaluation each runs
    /// its own perception and tracker on its own scans (none by default: the evaluation runs the
    /// ego's pipeline only).
    #[serde(default)]
    pub share_peers: Vec<u32>,
    /// Ego scans an evaluation runs.
    pub ego_scans: usize,
    /// The laser scanner every vehicle carries.
    pub sensor: SensorSpec,
    /// Vehicle outlines at scan height.
    pub footprints: Footprints,
    /// How well vehicle clocks are synchronised to fleet time.
    pub clock: ClockSpec,
    /// Hall outline: walls around `[0, length] × [0, width]` (m).
    pub hall: Hall,
    /// Fixed rectangular obstacles: racks, the picking station, pillars.
    #[serde(default)]
    pub obstacles: Vec<Obstacle>,
    /// Closed routes the vehicles circulate on.
    pub routes: Vec<Route>,
    /// The vehicles.
    pub vehicles: Vec<VehicleSpec>,
    /// How the world departs from what the vehicles are told (none by default).
    #[serde(default)]
    pub deviations: Deviations,
    /// Wheel odometry of every vehicle (the default error model when absent).
    #[serde(default)]
    pub odometry: crate::OdometryErrorModel,
    /// Things that happen to a vehicle's pose during the run (none by default).
    #[serde(default)]
    pub events: Vec<PoseEvent>,
    /// Vehicles drive into each other's outlines on purpose: a scenario of conflicts for the
    /// collision warning (simulated vehicles drive through each other). The clearance check then
    /// leaves pairs of vehicles alone; walls and obstacles it still checks.
    #[serde(default)]
    pub conflicts: bool,
}

/// Something that happens to a vehicle's pose (`[[events]]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum PoseEvent {
    /// At `at_s` the vehicle is carried `distance_m` further along its route without its wheels
    /// turning: its odometry knows nothing of it.
    Kidnap {
        /// Vehicle.
        vehicle: u32,
        /// When (s).
        at_s: f64,
        /// How far along its route (m).
        distance_m: f64,
    },
    /// At `at_s` the wheels spin `distance_m` further than the vehicle moves: its odometry
    /// reports that much more forward motion.
    Slip {
        /// Vehicle.
        vehicle: u32,
        /// When (s).
        at_s: f64,
        /// Extra forward travel reported (m).
        distance_m: f64,
    },
}

impl PoseEvent {
    /// The vehicle it happens to.
    pub fn vehicle(&self) -> u32 {
        match *self {
            Self::Kidnap { vehicle, .. } | Self::Slip { vehicle, .. } => vehicle,
        }
    }

    /// When (s).
    pub fn at_s(&self) -> f64 {
        match *self {
            Self::Kidnap { at_s, .. } | Self::Slip { at_s, .. } => at_s,
        }
    }
}

/// How the simulated world departs from what the vehicles are told: the errors a deployed
/// vehicle lives with. All zero by default (LivingLab's perfect hall).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Deviations {
    /// Localisation noise: σ of the error of a vehicle's pose in its scan headers along x and
    /// along y (m) …
    pub pose_sigma_xy: f64,
    /// … and of its heading (rad). Drawn anew for every instant a vehicle scans at (white: the
    /// harder case for fusion and for the track prior than a slowly drifting error).
    pub pose_sigma_theta: f64,
    /// The real outlines are off the configured ones (`[footprints]`) by up to this much in
    /// length and in width (m; uniform, drawn per vehicle and load state).
    pub outline_mismatch: f64,
    /// The vehicles' map (`Scenario::static_segments`) is shifted by this (m) …
    pub map_offset: [f64; 2],
    /// … after a rotation by this about the hall's origin (rad).
    pub map_rotation: f64,
}

/// Scanner geometry and noise.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorSpec {
    /// Beams per scan.
    pub beams: usize,
    /// Angle of the first beam (rad).
    pub angle_min: f64,
    /// Angle between beams (rad).
    pub angle_increment: f64,
    /// Smallest valid range (m).
    pub range_min: f64,
    /// Scans per second.
    pub scan_rate_hz: f64,
    /// Range resolution (m); readings are rounded to it (the S300 reports whole cm).
    pub resolution: f64,
    /// Beam model that turns true ranges into readings; its `range_max` is the sensor's.
    pub model: BeamModel,
    /// Cast every beam at its own instant (`stamp + i × time_increment`), the scanning vehicle
    /// and every other one moving during the sweep, as a real scanner's mirror does; `false`
    /// casts a whole scan from one instant (the scans before motion compensation existed).
    #[serde(default = "default_sweep")]
    pub sweep: bool,
}

fn default_sweep() -> bool {
    true
}

/// A rectangular outline.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Footprint {
    /// Along the heading (m).
    pub length: f64,
    /// Across the heading (m).
    pub width: f64,
}

/// Outlines of an unloaded and a loaded vehicle at scan height.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Footprints {
    /// Without load.
    pub unloaded: Footprint,
    /// With load (the load overhangs the chassis at scan height).
    pub loaded: Footprint,
}

impl Footprints {
    /// The outline for a load state.
    pub fn get(&self, loaded: bool) -> Footprint {
        if loaded {
            self.loaded
        } else {
            self.unloaded
        }
    }
}

/// Residual clock error after synchronisation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClockSpec {
    /// Fleet time (ns) at simulation time 0.
    pub epoch_ns: i64,
    /// Standard deviation of a stamp's true error (s).
    pub sync_sigma_s: f64,
    /// Error bound published with each stamp (s); true errors are kept within it.
    pub error_bound_s: f64,
}

/// Hall outline.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Hall {
    /// Extent along x (m).
    pub length: f64,
    /// Extent along y (m).
    pub width: f64,
}

/// A fixed rectangular obstacle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Obstacle {
    /// Name for reports.
    pub name: String,
    /// Centre (m).
    pub center: [f64; 2],
    /// Length along its heading and width (m).
    pub size: [f64; 2],
    /// Heading (rad).
    #[serde(default)]
    pub theta: f64,
    /// Whether the vehicles' map holds it; `false` for what the map does not know (pallets,
    /// boxes): the simulator's beams see it, `static_segments` leaves it out.
    #[serde(default = "yes")]
    pub mapped: bool,
}

fn yes() -> bool {
    true
}

/// A closed polyline route; leg `i` runs from waypoint `i` to `i + 1` (the last back to the first).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Route {
    /// Name vehicles refer to.
    pub name: String,
    /// Waypoints (m).
    pub waypoints: Vec<[f64; 2]>,
    /// Whether a vehicle carries a load on each leg (picked at the rack, dropped at the station).
    pub loaded: Vec<bool>,
}

/// One vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleSpec {
    /// Vehicle id (unique).
    pub id: u32,
    /// Route name.
    pub route: String,
    /// Speed along the route (m/s).
    pub speed: f64,
    /// Where the vehicle is at time 0: as far into its cycle as driving `start` metres at
    /// `speed` takes (m).
    pub start: f64,
    /// Rate of turning in place at waypoints (rad/s).
    #[serde(default = "default_turn_rate")]
    pub turn_rate: f64,
    /// Heading of the body relative to the direction of travel (rad): π/2 drives sideways, as
    /// an omnidirectional vehicle can.
    #[serde(default)]
    pub heading_offset: f64,
    /// Scanner mount pose in the vehicle frame.
    pub mount: Pose2,
    /// Time of the vehicle's first scan (s); scans follow at the sensor's rate.
    pub scan_phase_s: f64,
    /// Offset of the vehicle's free-running clock from fleet time at time 0 (s).
    pub clock_offset_s: f64,
    /// Frequency error of the vehicle's clock (parts per million).
    pub clock_drift_ppm: f64,
}

fn default_turn_rate() -> f64 {
    1.0
}

/// A scenario that cannot be simulated.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    /// Not valid TOML or not the scenario schema.
    #[error("scenario does not parse: {0}")]
    Parse(#[from] toml::de::Error),
    /// Parses but is inconsistent.
    #[error("invalid scenario: {0}")]
    Invalid(String),
}

impl Scenario {
    /// The built-in LivingLab scenario.
    pub fn livinglab() -> Self {
        Self::from_toml(DEFAULT_SCENARIO_TOML).expect("built-in scenario is valid")
    }

    /// The built-in scenario `name` (see [`BUILTIN_SCENARIOS`]).
    pub fn builtin(name: &str) -> Option<Self> {
        BUILTIN_SCENARIOS
            .iter()
            .find(|(n, _, _)| *n == name)
            .map(|(_, _, text)| Self::from_toml(text).expect("built-in scenarios are valid"))
    }

    /// Parses and validates a scenario.
    pub fn from_toml(text: &str) -> Result<Self, ScenarioError> {
        let s: Scenario = toml::from_str(text)?;
        s.validate()?;
        Ok(s)
    }

    /// The static geometry — hall walls and the outlines of mapped obstacles — as map-frame
    /// segments `[x0, y0, x1, y1]` (m): what a vehicle's localisation map holds, shifted and
    /// rotated by the scenario's map deviation.
    pub fn static_segments(&self) -> Vec<[f64; 4]> {
        let (l, w) = (self.hall.length, self.hall.width);
        let mut out = vec![[0.0, 0.0, l, 0.0], [l, 0.0, l, w], [l, w, 0.0, w], [0.0, w, 0.0, 0.0]];
        for o in self.obstacles.iter().filter(|o| o.mapped) {
            let (c, s) = (o.theta.cos(), o.theta.sin());
            let (hl, hw) = (o.size[0] / 2.0, o.size[1] / 2.0);
            let corner = |u: f64, v: f64| (o.center[0] + c * u - s * v, o.center[1] + s * u + c * v);
            let k = [corner(hl, hw), corner(-hl, hw), corner(-hl, -hw), corner(hl, -hw)];
            for i in 0..4 {
                let (a, b) = (k[i], k[(i + 1) % 4]);
                out.push([a.0, a.1, b.0, b.1]);
            }
        }
        let d = &self.deviations;
        let (c, s) = (d.map_rotation.cos(), d.map_rotation.sin());
        let moved = |x: f64, y: f64| (c * x - s * y + d.map_offset[0], s * x + c * y + d.map_offset[1]);
        for seg in &mut out {
            let (a, b) = (moved(seg[0], seg[1]), moved(seg[2], seg[3]));
            *seg = [a.0, a.1, b.0, b.1];
        }
        out
    }

    /// The vehicles' map frame in the world the simulator casts in: the map's deviation
    /// (`map_offset` after `map_rotation`), so that a true pose in map coordinates — what a
    /// perfect localisation in that map reports — is `map_from_world().compose(&truth)`.
    pub fn map_from_world(&self) -> Pose2 {
        let d = &self.deviations;
        Pose2::new(d.map_offset[0], d.map_offset[1], d.map_rotation)
    }

    /// The spec of vehicle `id`.
    pub fn vehicle(&self, id: u32) -> Option<&VehicleSpec> {
        self.vehicles.iter().find(|v| v.id == id)
    }

    // `!(x > 0.0)` on purpose: NaN fails every check.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    fn validate(&self) -> Result<(), ScenarioError> {
        let bad = |m: String| Err(ScenarioError::Invalid(m));
        self.sensor.model.validate().map_err(ScenarioError::Invalid)?;
        if self.sensor.beams == 0 || self.sensor.beams > swarm_schemas::MAX_BEAMS {
            return bad(format!("sensor.beams must be 1..={}, got {}", swarm_schemas::MAX_BEAMS, self.sensor.beams));
        }
        if !(self.sensor.scan_rate_hz > 0.0) || !(self.sensor.resolution >= 0.0) {
            return bad("sensor.scan_rate_hz must be > 0 and resolution ≥ 0".into());
        }
        self.odometry.validate().map_err(ScenarioError::Invalid)?;
        for e in &self.events {
            let distance = match *e {
                PoseEvent::Kidnap { distance_m, .. } | PoseEvent::Slip { distance_m, .. } => distance_m,
            };
            if self.vehicle(e.vehicle()).is_none() || !(e.at_s() >= 0.0) || !distance.is_finite() {
                return bad(format!("event {e:?}: needs a defined vehicle, at_s ≥ 0 and a finite distance"));
            }
        }
        let mut ids: Vec<u32> = self.vehicles.iter().map(|v| v.id).collect();
        ids.sort_unstable();
        if ids.windows(2).any(|w| w[0] == w[1]) {
            return bad("vehicle ids must be unique".into());
        }
        for id in std::iter::once(&self.ego).chain(&self.peers).chain(&self.share_peers) {
            if self.vehicle(*id).is_none() {
                return bad(format!("ego/peer vehicle {id} is not defined"));
            }
        }
        if self.share_peers.contains(&self.ego) {
            return bad("share_peers: the ego shares no list with itself".into());
        }
        for r in &self.routes {
            if r.waypoints.len() < 2 || r.loaded.len() != r.waypoints.len() {
                return bad(format!("route {}: needs ≥ 2 waypoints and one `loaded` flag per leg", r.name));
            }
        }
        for v in &self.vehicles {
            if !self.routes.iter().any(|r| r.name == v.route) {
                return bad(format!("vehicle {}: unknown route {}", v.id, v.route));
            }
            if !(v.speed >= 0.0) {
                return bad(format!("vehicle {}: speed must be ≥ 0", v.id));
            }
        }
        let d = &self.deviations;
        let finite = [d.map_offset[0], d.map_offset[1], d.map_rotation].iter().all(|v| v.is_finite());
        if !(d.pose_sigma_xy >= 0.0 && d.pose_sigma_theta >= 0.0 && d.outline_mismatch >= 0.0 && finite) {
            return bad("deviations: sigmas and outline_mismatch must be ≥ 0, map_offset and map_rotation numbers".into());
        }
        let smallest = self.footprints.unloaded.length.min(self.footprints.unloaded.width);
        if d.outline_mismatch >= smallest / 2.0 {
            return bad(format!(
                "deviations.outline_mismatch = {} must be below half the smallest outline side",
                d.outline_mismatch
            ));
        }
        Ok(())
    }
}

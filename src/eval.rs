//! `swarm eval`: runs a scenario in-process through the whole chain and computes the seed §4
//! figures against the simulator's ground truth. Definitions (also in docs/evaluation.md):
//!
//! - A candidate or detection is **correct** when its centre is within `match_distance` of a
//!   true vehicle and its heading within `match_heading` of the true one modulo π (front and back
//!   look alike, seed §3.2).
//! - **Candidate recall**: share of (ego scan, vehicle) cases with a correct candidate from the
//!   ego scan, among vehicles with ≥ `min_beams` ego beams on them; the headline figure is within
//!   6 m, the bands split it by distance (ego centre to vehicle centre) and loading.
//! - **Recall** (verified): among vehicles inside the grid with ≥ `min_beams` beams in the ego
//!   scan or a merged foreign scan, the share with a correct detection. **Precision**: share of
//!   detections that are correct (a detection of any real vehicle counts as correct).
//! - **Occluded**: vehicles no ego beam reaches but with ≥ `min_beams` beams in a merged foreign
//!   scan; recall with fusion vs with the ego scan alone.

use std::collections::BTreeMap;
use std::time::Instant;

use serde::Serialize;
use swarm_schemas::{wrap_angle, DetectionSet, LaserScan, Pose2};
use swarm_sim::{ScanTruth, Scenario, Simulator, VehicleState};

use crate::chain::{Chain, ChainConfig, ScanSlot as Slot};
use crate::stats::{percentile, poisson_upper_95};
use swarm_detect::gate::{GateCounts, MergeGate};
use swarm_detect::{CandidateScore, GridEvidence};

/// Distance bands of the report (m): 0–2, 2–4, 4–6, 6–8, 8+.
pub const BANDS: [(f64, f64, &str); 5] =
    [(0.0, 2.0, "0-2"), (2.0, 4.0, "2-4"), (4.0, 6.0, "4-6"), (6.0, 8.0, "6-8"), (8.0, f64::INFINITY, "8+")];

/// Options of an evaluation.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// Ego scans to run (default: the scenario's `ego_scans`).
    pub scans: Option<usize>,
    /// Beams a vehicle needs to count as visible.
    pub min_beams: usize,
    /// Largest centre distance of a correct match (m).
    pub match_distance: f64,
    /// Largest heading difference of a correct match, modulo π (rad).
    pub match_heading: f64,
    /// Merge-gate tolerance (ns).
    pub gate_tolerance_ns: i64,
    /// Show a progress bar.
    pub progress: bool,
    /// Give the verifier the scenario's static geometry as its map prior.
    pub static_map: bool,
    /// First ego scan (sequence number) to run.
    pub first_scan: u64,
    /// Detections made elsewhere (e.g. by a fleet's vehicle over the link), by ego scan
    /// sequence: scored instead of the in-process chain's fused detections. A scan missing here
    /// scores as a set without detections.
    pub external: Option<std::sync::Arc<BTreeMap<u64, Box<DetectionSet>>>>,
    /// Tracks made elsewhere (the fleet vehicle's detect stage), by ego scan sequence: scored,
    /// and warned on, instead of the in-process tracker's. A scan missing here has no tracks.
    pub external_tracks: Option<std::sync::Arc<BTreeMap<u64, Box<swarm_schemas::TrackSet>>>>,
    /// Ego scans (sequence numbers) that run the chain but are not scored: those a fleet's
    /// simulated scanner never took (its tick came late), which [`external`](Self::external)
    /// cannot have.
    pub unscored: std::sync::Arc<std::collections::BTreeSet<u64>>,
    /// Keep a picture of this ego scan (sequence number) in [`EvalReport::picture`].
    pub picture_scan: Option<u64>,
    /// Every vehicle is told the simulator's truth (plus the scenario's `pose_sigma_*`), as
    /// before localisation existed; otherwise each runs on its own odometry and localisation.
    pub truth_poses: bool,
    /// Place every beam by the vehicle's motion during the sweep (motion compensation).
    pub deskew: bool,
    /// The vehicles' localisation.
    pub localise: swarm_localise::LocaliseConfig,
    /// Keep every frame's tracking ground truth and tracks in [`EvalReport::mot_frames`].
    pub record_mot: bool,
    /// Fuse the object lists of the scenario's `share_peers` into the ego's tracks (each runs
    /// its own perception and tracker on its own scans).
    pub shared_lists: bool,
}

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            scans: None,
            min_beams: 10,
            match_distance: 0.15,
            match_heading: 10f64.to_radians(),
            gate_tolerance_ns: MergeGate::DEFAULT_TOLERANCE_NS,
            progress: false,
            static_map: true,
            first_scan: 0,
            external: None,
            external_tracks: None,
            unscored: Default::default(),
            picture_scan: None,
            truth_poses: false,
            deskew: true,
            localise: Default::default(),
            record_mot: false,
            shared_lists: true,
        }
    }
}

/// A vehicle whose object lists the ego receives: its own chain (its scan alone), tracker and
/// the lists' generation rules, as its detect and link stages run them.
struct Sharer {
    id: u32,
    chain: Chain,
    tracker: swarm_track::Tracker,
    generation: swarm_track::share::Generation,
    scan: Box<LaserScan>,
    truth: ScanTruth,
    set: Box<DetectionSet>,
    tracks: Box<swarm_schemas::TrackSet>,
    selected: Box<swarm_schemas::FixedVec<swarm_schemas::Track, { swarm_schemas::MAX_TRACKS }>>,
}

impl Sharer {
    fn new(id: u32, config: &ChainConfig, map: &[[f64; 4]]) -> Self {
        let mut chain = Chain::new(config);
        chain.set_map(map);
        Self {
            id,
            chain,
            tracker: swarm_track::Tracker::new(config.track),
            generation: swarm_track::share::Generation::new(swarm_track::share::ShareConfig::default()),
            scan: Box::default(),
            truth: ScanTruth::default(),
            set: Box::default(),
            tracks: Box::default(),
            selected: Box::default(),
        }
    }

    /// Its scan nearest `t`, perceived and tracked; the list it would send now, if one is due.
    fn perceive(
        &mut self,
        sim: &mut Simulator,
        t: f64,
        fleet: &mut crate::eval_localise::Fleet,
        track_radius: f64,
        grid_half: f64,
    ) -> Option<(i64, &[swarm_schemas::Track])> {
        let seq = sim.nearest_scan(self.id, t);
        sim.scan(self.id, seq, &mut self.scan, &mut self.truth);
        if let Some(v) = fleet.get_mut(&self.id) {
            let truth = self.truth.vehicle(self.id).expect("the sharer is simulated").pose;
            v.stamp(sim, seq, self.truth.time_s, &mut self.scan, &truth);
        }
        self.chain.reset();
        let pose = self.scan.header.vehicle_pose;
        let i = self.chain.transform(&self.scan, self.id, &pose).ok()?;
        self.chain.segment(i);
        self.chain.classify(i);
        let frame_pose = self.chain.frame_pose()?;
        self.chain.detect(&frame_pose, 1, &mut self.set);
        self.chain.verifier.remember(&frame_pose, &self.set);
        let slots = &self.chain.slots()[..1];
        let seen = |at: &Pose2| swarm_track::visibility_in(slots.iter().map(|s| &s.points), at, track_radius, grid_half);
        self.tracker.update(&self.set, seen, &mut self.tracks);
        let due = self.generation.select(self.tracks.header.stamp.ns, self.tracks.tracks.as_slice(), &mut self.selected);
        due.then(|| (self.tracks.header.stamp.ns, self.selected.as_slice()))
    }
}

/// The chain's configuration for a scenario: defaults, with the scenario's beam model and its
/// configured outlines (what the vehicles are told, not the real ones).
pub fn chain_config_for(scenario: &Scenario) -> ChainConfig {
    let mut config = ChainConfig::default();
    config.verify.model = scenario.sensor.model;
    let fp = scenario.footprints;
    config.classify.unloaded = swarm_classify::Outline { length: fp.unloaded.length, width: fp.unloaded.width };
    config.classify.loaded = swarm_classify::Outline { length: fp.loaded.length, width: fp.loaded.width };
    config
}

/// `n` scan phases uniform over `[0, period)` (s), deterministic per `seed` (splitmix64).
pub fn random_phases(seed: u64, n: usize, period: f64) -> Vec<f64> {
    let mut x = seed;
    (0..n)
        .map(|_| {
            x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = x;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            (z >> 11) as f64 / (1u64 << 53) as f64 * period
        })
        .collect()
}

/// A hit count over a number of cases.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Rate {
    /// Cases with success.
    pub hits: u64,
    /// Cases.
    pub cases: u64,
}

impl Rate {
    fn add(&mut self, hit: bool) {
        self.cases += 1;
        self.hits += hit as u64;
    }
    /// hits / cases (1 when there are no cases, shown with the count).
    pub fn value(&self) -> f64 {
        if self.cases == 0 {
            1.0
        } else {
            self.hits as f64 / self.cases as f64
        }
    }
}

/// Candidate recall of one distance band.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct BandRecall {
    /// Unloaded vehicles.
    pub unloaded: Rate,
    /// Loaded vehicles.
    pub loaded: Rate,
}

/// The report; `swarm eval --json` writes it.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// Scenario name.
    pub scenario: String,
    /// Ego scans evaluated.
    pub scans: usize,
    /// Candidate recall within 6 m (vehicles with ≥ min_beams ego beams).
    pub candidate_recall: f64,
    /// Candidate recall per distance band and loading.
    pub candidate_recall_by_band: BTreeMap<String, BandRecall>,
    /// Mean identity feature of correct candidates (ego scan).
    pub identity_correct_mean: f64,
    /// Mean identity feature of incorrect candidates (ego scan).
    pub identity_incorrect_mean: f64,
    /// Mean identity feature of correct candidates per band and loading: `band → [unloaded, loaded]`.
    pub identity_correct_by_band: BTreeMap<String, [f64; 2]>,
    /// Verified precision.
    pub precision: f64,
    /// Verified recall.
    pub recall: f64,
    /// Share of correct detections with the right loading.
    pub loaded_accuracy: f64,
    /// Median position error of correct detections (m).
    pub position_error_median_m: f64,
    /// 95th percentile position error (m).
    pub position_error_p95_m: f64,
    /// Median heading error modulo π (degrees).
    pub heading_error_median_deg: f64,
    /// Recall of occluded vehicles with fusion.
    pub occluded_recall_fused: f64,
    /// Recall of occluded vehicles from the ego scan alone.
    pub occluded_recall_ego_only: f64,
    /// Occluded cases.
    pub occluded_cases: u64,
    /// Detections made.
    pub detections: u64,
    /// Of them, correct ones (`precision` = this / `detections`).
    pub correct_detections: u64,
    /// Of the false ones, those whose centre lies inside a true vehicle's outline: that vehicle
    /// given the wrong size or orientation. The rest (`detections − correct − this`) stand on
    /// obstacles, walls or nothing.
    pub false_on_vehicles: u64,
    /// The cases behind `recall`: vehicles to find, and found.
    pub recall_counts: Rate,
    /// The cases behind `occluded_recall_fused`.
    pub occluded_counts: Rate,
    /// Candidates from ego scans.
    pub ego_candidates: u64,
    /// Merge-gate decisions on foreign scans.
    pub gate: GateCounts,
    /// Median compute time per scan (µs): transform, segment, classify per scan; detect per ego
    /// scan with its merged foreign scans.
    pub stage_us: BTreeMap<String, f64>,
    /// 99th percentile compute time per scan (µs).
    pub stage_p99_us: BTreeMap<String, f64>,
    /// Foreign scans fused whose stamped pose was off the truth by more than the transform's
    /// alignment reaches (`gate_first`, 0.25 m) or 5° (a kidnapped vehicle before it knows).
    pub merged_misplaced: u64,
    /// Foreign scans the gate merged and the verifier refused: returns past mapped walls
    /// (`[verify] map_through_share`).
    pub refused_through_map: u64,
    /// False detections in the frames where such a scan was merged.
    pub false_with_misplaced: u64,
    /// Localisation error per vehicle (id), with estimated poses; empty with `truth_poses`.
    pub localisation: BTreeMap<String, crate::eval_localise::LocalisationReport>,
    /// The tracker's figures against the simulator's trajectories.
    pub tracking: crate::eval_track::TrackingReport,
    /// The collision warning's figures against the trajectories.
    pub warning: crate::eval_warning::WarningReport,
    /// With [`EvalOptions::record_mot`]: the frames those figures come from, as CSV (`swarm eval
    /// --mot-frames`).
    #[serde(skip)]
    pub mot_frames: String,
    /// The ego frame asked for with [`EvalOptions::picture_scan`] (`swarm eval --svg`).
    #[serde(skip)]
    pub picture: Option<Scene>,
}

/// Heading difference modulo π (rad, in [0, π/2]).
pub fn heading_error_mod_pi(a: f64, b: f64) -> f64 {
    wrap_angle(2.0 * (a - b)).abs() / 2.0
}

/// Pose of `v` in the frame of `ego`.
fn in_frame(ego: &Pose2, v: &Pose2) -> Pose2 {
    let (c, s) = (ego.theta.cos(), ego.theta.sin());
    let (dx, dy) = (v.x - ego.x, v.y - ego.y);
    Pose2::new(c * dx + s * dy, -s * dx + c * dy, wrap_angle(v.theta - ego.theta))
}

/// One ego frame, everything in the ego vehicle's frame (m).
#[derive(Debug, Clone, Default)]
pub struct Scene {
    /// Caption.
    pub title: String,
    /// Half the side of the square drawn (m).
    pub half_side: f64,
    /// Static map segments `[x0, y0, x1, y1]`.
    pub map: Vec<[f64; 4]>,
    /// Scan points and the index of the scan they belong to (0: the ego scan).
    pub points: Vec<(f64, f64, usize)>,
    /// Vehicle candidates: pose, length, width.
    pub candidates: Vec<(Pose2, f64, f64)>,
    /// Verified vehicles: pose, length, width.
    pub detections: Vec<(Pose2, f64, f64)>,
    /// The true vehicles: pose, length, width, and whether a detection matched it.
    pub truths: Vec<(Pose2, f64, f64, bool)>,
}

struct Truth<'a> {
    vehicle: &'a VehicleState,
    local: Pose2,
    ego_beams: usize,
    foreign_beams: usize,
}

impl Truth<'_> {
    /// Whether `(x, y)` (ego frame) lies inside the vehicle's outline.
    fn holds(&self, x: f64, y: f64) -> bool {
        let (dx, dy) = (x - self.local.x, y - self.local.y);
        let (s, c) = self.local.theta.sin_cos();
        let (u, v) = (c * dx + s * dy, -s * dx + c * dy);
        let f = &self.vehicle.footprint;
        u.abs() <= f.length / 2.0 && v.abs() <= f.width / 2.0
    }

    /// One line for the debug output.
    fn describe(&self) -> String {
        let l = &self.local;
        format!(
            "truth {} ({:.2},{:.2},{:.0}°) loaded {} beams {}+{}",
            self.vehicle.id,
            l.x,
            l.y,
            l.theta.to_degrees(),
            self.vehicle.loaded,
            self.ego_beams,
            self.foreign_beams
        )
    }

    fn distance(&self) -> f64 {
        self.local.x.hypot(self.local.y)
    }
}

impl EvalOptions {
    /// Whether an estimate at `pose` (ego frame) is a correct one of `truth`.
    fn matches(&self, pose: &Pose2, truth: &Truth) -> bool {
        (pose.x - truth.local.x).hypot(pose.y - truth.local.y) <= self.match_distance
            && heading_error_mod_pi(pose.theta, truth.local.theta) <= self.match_heading
    }
}

fn band_of(distance: f64) -> &'static str {
    BANDS.iter().find(|b| distance >= b.0 && distance < b.1).expect("bands cover all").2
}

/// Everything counted over the scans, turned into the report at the end.
#[derive(Default)]
struct Tally {
    times: BTreeMap<&'static str, Vec<f64>>,
    candidate_recall: Rate,
    bands: BTreeMap<String, BandRecall>,
    identity_correct: (f64, u64),
    identity_incorrect: (f64, u64),
    identity_band: BTreeMap<String, [(f64, u64); 2]>,
    detections: u64,
    correct_detections: u64,
    false_on_vehicles: u64,
    loaded_right: u64,
    recall: Rate,
    occluded_fused: Rate,
    occluded_alone: Rate,
    position_errors: Vec<f64>,
    heading_errors: Vec<f64>,
    ego_candidates: u64,
}

impl Tally {
    fn new() -> Self {
        Self { bands: BANDS.iter().map(|b| (b.2.to_string(), BandRecall::default())).collect(), ..Default::default() }
    }

    fn time(&mut self, stage: &'static str, since: Instant, until: Instant) {
        self.times.entry(stage).or_default().push((until - since).as_secs_f64() * 1e6);
    }

    /// Candidate recall of the ego scan, per band and loading.
    fn candidates(&mut self, k: u64, ego: &Slot, truths: &[Truth], options: &EvalOptions, debug: bool) {
        let candidates = ego.candidates.candidates.as_slice();
        self.ego_candidates += candidates.len() as u64;
        for tr in truths.iter().filter(|tr| tr.ego_beams >= options.min_beams) {
            let hit = candidates.iter().any(|c| options.matches(&c.pose, tr));
            if tr.distance() <= 6.0 {
                self.candidate_recall.add(hit);
                if !hit && debug {
                    let near = candidates
                        .iter()
                        .map(|c| ((c.pose.x - tr.local.x).hypot(c.pose.y - tr.local.y), c))
                        .min_by(|a, b| a.0.total_cmp(&b.0));
                    eprintln!(
                        "CANDMISS scan {k}: {}; nearest candidate {:?}",
                        tr.describe(),
                        near.map(|(d, c)| format!(
                            "{d:.2} m ({:.2},{:.2},{:.0}°) loaded {}",
                            c.pose.x,
                            c.pose.y,
                            c.pose.theta.to_degrees(),
                            c.loaded
                        ))
                    );
                }
            }
            let entry = self.bands.get_mut(band_of(tr.distance())).expect("band exists");
            if tr.vehicle.loaded {
                entry.loaded.add(hit)
            } else {
                entry.unloaded.add(hit)
            }
        }
    }

    /// Identity features of the ego scan's correct and incorrect candidates.
    fn identities(&mut self, scores: &[CandidateScore], ego: &Slot, truths: &[Truth], options: &EvalOptions) {
        for score in scores.iter().filter(|s| s.scan == 0) {
            let c = &ego.candidates.candidates[score.candidate];
            match truths.iter().find(|tr| options.matches(&c.pose, tr)) {
                Some(tr) => {
                    self.identity_correct.0 += score.identity;
                    self.identity_correct.1 += 1;
                    let e = &mut self.identity_band.entry(band_of(tr.distance()).to_string()).or_default()
                        [tr.vehicle.loaded as usize];
                    e.0 += score.identity;
                    e.1 += 1;
                }
                None => {
                    self.identity_incorrect.0 += score.identity;
                    self.identity_incorrect.1 += 1;
                }
            }
        }
    }

    /// Precision and pose errors of the verified detections (each truth matched once).
    /// `why` describes a false positive's verified candidate for the debug listing.
    fn detections(
        &mut self,
        k: u64,
        fused: &DetectionSet,
        truths: &[Truth],
        options: &EvalOptions,
        debug: bool,
        why: impl Fn(&swarm_schemas::Detection) -> String,
    ) {
        self.detections += fused.detections.len() as u64;
        let mut used = vec![false; truths.len()];
        for d in fused.detections.iter() {
            let gap = |tr: &Truth| (d.pose.x - tr.local.x).hypot(d.pose.y - tr.local.y);
            let best = truths
                .iter()
                .enumerate()
                .filter(|(i, tr)| !used[*i] && options.matches(&d.pose, tr))
                .min_by(|a, b| gap(a.1).total_cmp(&gap(b.1)));
            if best.is_none() && truths.iter().any(|tr| tr.holds(d.pose.x, d.pose.y)) {
                self.false_on_vehicles += 1;
            }
            if best.is_none() && debug {
                if let Some(tr) = truths.iter().min_by(|a, b| gap(a).total_cmp(&gap(b))) {
                    eprintln!(
                        "FP scan {k}: det map ({:.2},{:.2},{:.1}°) ego ({:.2},{:.2},{:.1}°) loaded {} id {:.2} contrib {:?} {}; nearest {} at {:.2} m",
                        d.map_pose.x,
                        d.map_pose.y,
                        d.map_pose.theta.to_degrees(),
                        d.pose.x,
                        d.pose.y,
                        d.pose.theta.to_degrees(),
                        d.loaded,
                        d.identity,
                        d.contributors.as_slice(),
                        why(d),
                        tr.describe(),
                        gap(tr)
                    );
                }
            }
            if let Some((i, tr)) = best {
                if debug {
                    eprintln!("TP scan {k}: det ego ({:.2},{:.2}) id {:.2} {}; truth {}", d.pose.x, d.pose.y, d.identity, why(d), tr.describe());
                }
                used[i] = true;
                self.correct_detections += 1;
                self.loaded_right += (d.loaded == tr.vehicle.loaded as u8) as u64;
                self.position_errors.push(gap(tr));
                self.heading_errors.push(heading_error_mod_pi(d.pose.theta, tr.local.theta).to_degrees());
            }
        }
    }

    /// Recall of the vehicles inside the grid, and of the occluded ones with and without fusion.
    #[allow(clippy::too_many_arguments)]
    fn recall(
        &mut self,
        k: u64,
        fused: &DetectionSet,
        alone: &DetectionSet,
        truths: &[Truth],
        grid_half: f64,
        options: &EvalOptions,
        miss_report: impl Fn(&Truth) -> Option<String>,
    ) {
        let found = |set: &DetectionSet, tr: &Truth| set.detections.iter().any(|d| options.matches(&d.pose, tr));
        for tr in truths {
            if tr.local.x.abs() >= grid_half - 0.8 || tr.local.y.abs() >= grid_half - 0.8 {
                continue;
            }
            let found_fused = found(fused, tr);
            if tr.ego_beams + tr.foreign_beams >= options.min_beams {
                self.recall.add(found_fused);
                if !found_fused {
                    if let Some(why) = miss_report(tr) {
                        eprintln!("MISS scan {k}: {}; best correct candidate {why}", tr.describe());
                    }
                }
            }
            if tr.ego_beams == 0 && tr.foreign_beams >= options.min_beams {
                self.occluded_fused.add(found_fused);
                self.occluded_alone.add(found(alone, tr));
            }
        }
    }

    fn into_report(mut self, scenario: String, scans: usize, gate: GateCounts, picture: Option<Scene>) -> EvalReport {
        let mean = |(s, n): (f64, u64)| if n == 0 { f64::NAN } else { s / n as f64 };
        let stage_us = self.times.iter_mut().map(|(k, v)| (k.to_string(), percentile(v, 50.0))).collect();
        let stage_p99_us = self.times.iter_mut().map(|(k, v)| (k.to_string(), percentile(v, 99.0))).collect();
        let (detections, correct) = (self.detections, self.correct_detections);
        EvalReport {
            scenario,
            scans,
            candidate_recall: self.candidate_recall.value(),
            candidate_recall_by_band: self.bands,
            identity_correct_mean: mean(self.identity_correct),
            identity_incorrect_mean: mean(self.identity_incorrect),
            identity_correct_by_band: self.identity_band.into_iter().map(|(k, v)| (k, [mean(v[0]), mean(v[1])])).collect(),
            precision: if detections == 0 { 1.0 } else { correct as f64 / detections as f64 },
            recall: self.recall.value(),
            loaded_accuracy: if correct == 0 { f64::NAN } else { self.loaded_right as f64 / correct as f64 },
            position_error_median_m: percentile(&mut self.position_errors.clone(), 50.0),
            position_error_p95_m: percentile(&mut self.position_errors, 95.0),
            heading_error_median_deg: percentile(&mut self.heading_errors, 50.0),
            occluded_recall_fused: self.occluded_fused.value(),
            occluded_recall_ego_only: self.occluded_alone.value(),
            occluded_cases: self.occluded_fused.cases,
            detections,
            correct_detections: correct,
            false_on_vehicles: self.false_on_vehicles,
            recall_counts: self.recall,
            occluded_counts: self.occluded_fused,
            ego_candidates: self.ego_candidates,
            gate,
            stage_us,
            stage_p99_us,
            merged_misplaced: 0,
            refused_through_map: 0,
            false_with_misplaced: 0,
            localisation: BTreeMap::new(),
            tracking: Default::default(),
            warning: Default::default(),
            mot_frames: String::new(),
            picture,
        }
    }
}

/// `SWARM_EVAL_DUMP=k`: everything the chain made of ego scan k, on stderr (the verifier's scores
/// of every scan's candidates follow it).
fn dump_scan(truths: &[Truth], ego: &Slot) {
    for tr in truths {
        eprintln!("{}", tr.describe());
    }
    eprintln!("segments {:?} stats {:?}", ego.lines.segments, ego.segment_stats);
    for (i, l) in ego.lines.lines.iter().enumerate() {
        eprintln!(
            "line {i} seg {} pts {}..{} ({:.3},{:.3})-({:.3},{:.3}) len {:.3}",
            l.segment,
            l.first_point,
            l.last_point,
            l.start.x,
            l.start.y,
            l.end.x,
            l.end.y,
            l.length()
        );
    }
    for (i, p) in ego.points.points.iter().enumerate() {
        eprintln!("pt {i} beam {} r {:.3} ({:.3},{:.3})", p.beam, p.range, p.position.x, p.position.y);
    }
    for c in ego.candidates.candidates.iter() {
        eprintln!(
            "cand ({:.3},{:.3},{:.1}°) loaded {} shape {} lines {:?} size fit {:.2}",
            c.pose.x,
            c.pose.y,
            c.pose.theta.to_degrees(),
            c.loaded,
            c.shape,
            c.lines,
            c.size_fit_log
        );
    }
    for s in ego.candidates.structures.iter() {
        eprintln!("structure ({:.3},{:.3})-({:.3},{:.3})", s.start.x, s.start.y, s.end.x, s.end.y);
    }
}

/// The ego frame as a picture (`swarm eval --svg`): map, every scan's points, candidates,
/// detections and the true vehicles (found or not).
#[allow(clippy::too_many_arguments)]
fn scene(
    title: String,
    grid_half: f64,
    map: &[swarm_detect::MapSegment],
    ego_pose: &Pose2,
    chain: &Chain,
    chain_config: &ChainConfig,
    fused: &DetectionSet,
    truths: &[Truth],
    options: &EvalOptions,
) -> Scene {
    let outline = |loaded: bool| if loaded { chain_config.classify.loaded } else { chain_config.classify.unloaded };
    Scene {
        title,
        half_side: grid_half,
        map: map
            .iter()
            .map(|m| {
                let a = in_frame(ego_pose, &Pose2::new(m.x0, m.y0, 0.0));
                let b = in_frame(ego_pose, &Pose2::new(m.x1, m.y1, 0.0));
                [a.x, a.y, b.x, b.y]
            })
            .collect(),
        points: chain
            .slots()
            .iter()
            .enumerate()
            .flat_map(|(i, s)| s.points.points.iter().map(move |p| (p.position.x as f64, p.position.y as f64, i)))
            .collect(),
        candidates: chain
            .slots()
            .iter()
            .flat_map(|s| s.candidates.candidates.iter().map(|c| (c.pose, c.length as f64, c.width as f64)))
            .collect(),
        detections: fused
            .detections
            .iter()
            .map(|d| {
                let o = outline(d.loaded != 0);
                (d.pose, o.length, o.width)
            })
            .collect(),
        truths: truths
            .iter()
            .filter(|tr| tr.ego_beams + tr.foreign_beams >= options.min_beams)
            .map(|tr| {
                let f = tr.vehicle.footprint;
                (tr.local, f.length, f.width, fused.detections.iter().any(|d| options.matches(&d.pose, tr)))
            })
            .collect(),
    }
}

fn progress_bar(show: bool, scans: usize, name: &str) -> Option<indicatif::ProgressBar> {
    show.then(|| {
        let b = indicatif::ProgressBar::new(scans as u64);
        b.set_style(
            indicatif::ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} scans ({eta})")
                .expect("valid template")
                .progress_chars("=> "),
        );
        b.set_message(format!("eval {name}"));
        b
    })
}

/// Runs the evaluation: per ego scan, the peers' nearest scans through the merge gate, the chain
/// on what it admits (and on the ego scan alone, for the occluded figures), then the counts.
pub fn run(scenario: Scenario, chain_config: &ChainConfig, options: &EvalOptions) -> EvalReport {
    let scans = options.scans.unwrap_or(scenario.ego_scans);
    let ego_id = scenario.ego;
    let peers = scenario.peers.clone();
    let share_peers = if options.shared_lists { scenario.share_peers.clone() } else { Vec::new() };
    let gate = MergeGate::new(options.gate_tolerance_ns, peers.clone());
    let grid_half = chain_config.verify.grid.size / 2.0;
    let name = scenario.name.clone();
    let segments = if options.static_map { scenario.static_segments() } else { Vec::new() };
    let map = crate::map_segments(&segments);
    // The map the vehicles localise in: the hall's, even where the verifier goes without.
    let localisation_map = scenario.static_segments();
    let mut sim = Simulator::new(scenario);
    let mut fleet = crate::eval_localise::Fleet::new();
    if !options.truth_poses {
        for &id in std::iter::once(&ego_id).chain(&peers).chain(share_peers.iter().filter(|p| !peers.contains(p))) {
            if let Some(v) = crate::eval_localise::VehicleLocalisation::new(&sim, id, &localisation_map, options.localise) {
                fleet.insert(id, v);
            }
        }
    }
    let mut chain = Chain::new(chain_config);
    chain.set_map(&segments);
    let mut sharers: Vec<Sharer> = share_peers.iter().map(|&id| Sharer::new(id, chain_config, &segments)).collect();
    let mut ego_scan = Box::<LaserScan>::default();
    let mut peer_scans: Vec<Box<LaserScan>> = peers.iter().map(|_| Box::default()).collect();
    let mut ego_truth = ScanTruth::default();
    let mut peer_truths: Vec<ScanTruth> = peers.iter().map(|_| ScanTruth::default()).collect();
    let mut fused = Box::<DetectionSet>::default();
    let mut alone = Box::<DetectionSet>::default();
    let mut gate_counts = GateCounts::default();
    let mut tally = Tally::new();
    let mut picture = None;
    // The scenario's world frame in the map's (the truths are in the world's).
    let map_from_world = sim.scenario().map_from_world();
    let (misplaced_m, misplaced_rad) = (chain_config.align.gate_first, 5f64.to_radians());
    let (mut merged_misplaced, mut false_with_misplaced, mut refused_through_map) = (0u64, 0u64, 0u64);
    // The detect stage's tracker on every fused set, scored against the trajectories; pairs
    // correspond within half a metre, less than a vehicle length, so never with a neighbour.
    let mut tracker = swarm_track::Tracker::new(chain_config.track);
    let mut tracks = Box::<swarm_schemas::TrackSet>::default();
    let mut mot = crate::eval_track::MotAccumulator::new(0.5);
    mot.record(options.record_mot);
    let outline = swarm_track::warning::Rectangle {
        length: chain_config.classify.unloaded.length,
        width: chain_config.classify.unloaded.width,
    };
    let mut warnings = crate::eval_warning::WarningAccumulator::new(
        chain_config.warning.with_outlines(outline),
        1.0 / sim.scenario().sensor.scan_rate_hz,
    );
    let mut warning = Box::<swarm_schemas::CollisionWarning>::default();
    let mut ego_filter = swarm_track::ego::EgoFilter::new(chain_config.track);
    let track_radius = 0.5 * chain_config.classify.unloaded.length;
    let debug = std::env::var_os("SWARM_EVAL_DEBUG").is_some();
    let dump = std::env::var("SWARM_EVAL_DUMP").ok().and_then(|v| v.parse::<u64>().ok());
    let bar = progress_bar(options.progress, scans, &name);

    for k in options.first_scan..options.first_scan + scans as u64 {
        sim.scan(ego_id, k, &mut ego_scan, &mut ego_truth);
        if let Some(v) = fleet.get_mut(&ego_id) {
            let truth = ego_truth.vehicle(ego_id).expect("the ego is simulated").pose;
            v.stamp(&sim, k, ego_truth.time_s, &mut ego_scan, &truth);
        }
        // The odometry's twist, for the warning also where the beams are placed without it.
        let ego_twist = ego_scan.header.vehicle_twist;
        if !options.deskew {
            ego_scan.header.vehicle_twist = Default::default();
        }
        // What the ego believes (its localisation, with the scenario's noise, aligned to the map
        // by the chain) runs the chain; the truth is scored in the frame the ego really has.
        let reported_ego_pose = ego_scan.header.vehicle_pose;
        let true_ego_pose = ego_truth.vehicle(ego_id).expect("the ego is simulated").pose;
        let t = ego_truth.time_s;
        let mut merged: Vec<usize> = Vec::with_capacity(peers.len());
        let mut reports: Vec<usize> = Vec::with_capacity(peers.len());
        let mut misplaced: Vec<usize> = Vec::new();
        for (p, &peer) in peers.iter().enumerate() {
            let seq = sim.nearest_scan(peer, t);
            sim.scan(peer, seq, &mut peer_scans[p], &mut peer_truths[p]);
            if let Some(v) = fleet.get_mut(&peer) {
                let truth = peer_truths[p].vehicle(peer).expect("the peer is simulated").pose;
                v.stamp(&sim, seq, peer_truths[p].time_s, &mut peer_scans[p], &truth);
            }
            if !options.deskew {
                peer_scans[p].header.vehicle_twist = Default::default();
            }
            let decision = gate.check_scan(&ego_scan.header, &peer_scans[p].header);
            gate_counts.count(decision);
            if gate.admits_report(&ego_scan.header, &peer_scans[p].header) {
                reports.push(p);
            }
            if decision.is_ok() {
                merged.push(p);
                let truth = map_from_world.compose(&peer_truths[p].vehicle(peer).expect("the peer is simulated").pose);
                let stamped = peer_scans[p].header.vehicle_pose;
                let off = (stamped.x - truth.x).hypot(stamped.y - truth.y);
                if off > misplaced_m || swarm_schemas::wrap_angle(stamped.theta - truth.theta).abs() > misplaced_rad {
                    misplaced.push(p);
                }
            }
        }

        chain.reset();
        let scans_in: Vec<&LaserScan> = std::iter::once(&*ego_scan).chain(merged.iter().map(|&p| &*peer_scans[p])).collect();
        for scan in &scans_in {
            let t0 = Instant::now();
            let i = chain.transform(scan, ego_id, &reported_ego_pose).expect("simulated scans are valid");
            let t1 = Instant::now();
            chain.segment(i);
            let t2 = Instant::now();
            chain.classify(i);
            let t3 = Instant::now();
            tally.time("transform", t0, t1);
            tally.time("segment", t1, t2);
            tally.time("classify", t2, t3);
        }
        let ego_pose = chain.frame_pose().expect("the ego scan was added");
        // The ego alone first (for the occluded figures): the verifier keeps what the last
        // verification saw (structures, withheld vehicles) for `remember`, as in the pipeline,
        // where only the fused one runs.
        chain.detect(&ego_pose, 1, &mut alone);
        let t0 = Instant::now();
        let stats = chain.detect(&ego_pose, scans_in.len(), &mut fused);
        refused_through_map += stats.through_map as u64;
        // Merged by the gate but refused by the verifier (returns past mapped walls): not fused.
        let fused_misplaced = misplaced.iter().filter(|&&p| {
            let input = 1 + merged.iter().position(|&m| m == p).expect("misplaced scans are merged ones");
            stats.through_map_inputs & (1 << input) == 0
        });
        let misplaced_in_frame = fused_misplaced.count() as u64;
        if let Some(external) = &options.external {
            match external.get(&k) {
                Some(d) => *fused = **d,
                None => fused.detections.clear(),
            }
        }
        tally.time("detect", t0, Instant::now());
        let fused_scores: Vec<CandidateScore> = chain.verifier.scores().to_vec();
        let fused_evidence: Vec<GridEvidence> = if debug {
            fused_scores
                .iter()
                .map(|sc| {
                    let c = chain.slots()[sc.scan].candidates.candidates[sc.candidate];
                    chain.verifier.grid_evidence(&c)
                })
                .collect()
        } else {
            Vec::new()
        };
        // The fused set, not the ego-only one, is what the next frame remembers.
        chain.verifier.remember(&ego_pose, &fused);
        let fused_slots = &chain.slots()[..scans_in.len()];
        let seen = |at: &Pose2| swarm_track::visibility_in(fused_slots.iter().map(|s| &s.points), at, track_radius, grid_half);
        tracker.update(&fused, seen, &mut tracks);
        tracker.observe_peers(reports.iter().map(|&p| &peer_scans[p].header), &mut tracks);
        tracker.label(&mut fused);
        for sharer in &mut sharers {
            let id = sharer.id;
            if let Some((stamp, list)) = sharer.perceive(&mut sim, t, &mut fleet, track_radius, grid_half) {
                tracker.fuse_shared(id, stamp, list, &ego_pose, chain_config.classify.unloaded.length, &mut tracks);
            }
        }
        if let Some(external) = &options.external_tracks {
            match external.get(&k) {
                Some(t) => *tracks = **t,
                None => tracks.tracks.clear(),
            }
        }
        let ego_motion = ego_filter.update(ego_pose, &swarm_schemas::Header { vehicle_twist: ego_twist, ..ego_scan.header });
        swarm_track::warning::warn(warnings.config(), &ego_motion, tracks.tracks.as_slice(), &mut warning);
        if options.unscored.contains(&k) {
            if let Some(b) = &bar {
                b.inc(1);
            }
            continue;
        }

        // Ground truth of the other vehicles, in the ego frame.
        let truths: Vec<Truth> = ego_truth
            .vehicles
            .iter()
            .filter(|v| v.id != ego_id)
            .map(|v| {
                // Where it was when the beams that saw it were taken (a sweep lasts 30 ms): the
                // ego's beams', else the fused peers'.
                let (ego_beams, foreign_beams) = (
                    ego_truth.beams_on_vehicle(v.id),
                    merged.iter().map(|&p| peer_truths[p].beams_on_vehicle(v.id)).sum::<usize>(),
                );
                let seen_at = if ego_beams > 0 || foreign_beams == 0 {
                    ego_truth.seen_at(v.id)
                } else {
                    let weighted: f64 =
                        merged.iter().map(|&p| peer_truths[p].seen_at(v.id) * peer_truths[p].beams_on_vehicle(v.id) as f64).sum();
                    weighted / foreign_beams as f64
                };
                let seen = sim.pose_of(v.id, seen_at).unwrap_or(v.pose);
                Truth { vehicle: v, local: in_frame(&true_ego_pose, &seen), ego_beams, foreign_beams }
            })
            .collect();

        let objects: Vec<crate::eval_track::TruthObject> = truths
            .iter()
            .map(|tr| {
                let id = tr.vehicle.id;
                // Tracks stand at the set's stamp (the ego scan's first beam): so does their truth.
                let world = sim.pose_of(id, t).unwrap_or_else(|| true_ego_pose.compose(&tr.local));
                let (a, b) = (sim.pose_of(id, t - 0.02).unwrap_or(world), sim.pose_of(id, t + 0.02).unwrap_or(world));
                let (c, s) = (map_from_world.theta.cos(), map_from_world.theta.sin());
                let (vx, vy) = ((b.x - a.x) / 0.04, (b.y - a.y) / 0.04);
                let in_grid = tr.local.x.abs() < grid_half - 0.8 && tr.local.y.abs() < grid_half - 0.8;
                crate::eval_track::TruthObject {
                    id,
                    pose: map_from_world.compose(&world),
                    velocity: (c * vx - s * vy, s * vx + c * vy),
                    seen: in_grid && tr.ego_beams + tr.foreign_beams >= options.min_beams,
                    member: peers.contains(&id),
                }
            })
            .collect();
        mot.frame(&objects, tracks.tracks.as_slice());
        let true_ego = {
            let pose = |t: f64| map_from_world.compose(&sim.pose_of(ego_id, t).unwrap_or(true_ego_pose));
            let (a, b) = (pose(t - 0.02), pose(t + 0.02));
            swarm_track::warning::EgoMotion {
                pose: map_from_world.compose(&true_ego_pose),
                velocity: ((b.x - a.x) / 0.04, (b.y - a.y) / 0.04),
            }
        };
        let others: Vec<crate::eval_warning::TruthVehicle> =
            objects.iter().map(|o| crate::eval_warning::TruthVehicle { id: o.id, pose: o.pose, velocity: o.velocity }).collect();
        if warning.level != 0 && std::env::var_os("SWARM_WARNING_DEBUG").is_some() {
            let tr = tracks.tracks.as_slice().iter().find(|x| x.id == warning.track_id).copied().unwrap_or_default();
            let near = objects.iter().min_by(|a, b| {
                let d = |o: &crate::eval_track::TruthObject| (o.pose.x - tr.pose.x).hypot(o.pose.y - tr.pose.y);
                d(a).total_cmp(&d(b))
            });
            eprintln!(
                "t {t:.2} level {} track {} ttc {:.2} cpa {:.2} m at {:.2} s; ego ({:.2},{:.2}) v ({:.2},{:.2}) true v ({:.2},{:.2}); track ({:.2},{:.2},{:.0}°) v ({:.2},{:.2}) σ {:.3} missed {}; truth {:?}",
                warning.level, warning.track_id, warning.time_to_collision_s, warning.closest_approach_m, warning.closest_approach_s,
                ego_motion.pose.x, ego_motion.pose.y, ego_motion.velocity.0, ego_motion.velocity.1, true_ego.velocity.0, true_ego.velocity.1,
                tr.pose.x, tr.pose.y, tr.pose.theta.to_degrees(), tr.velocity_x, tr.velocity_y, tr.covariance[0].sqrt(), tr.missed,
                near.map(|o| (o.id, (o.pose.x * 100.0).round() / 100.0, (o.pose.y * 100.0).round() / 100.0, (o.velocity.0 * 100.0).round() / 100.0, (o.velocity.1 * 100.0).round() / 100.0))
            );
        }
        warnings.frame(t, swarm_schemas::WarningLevel::from_wire(warning.level).expect("written by warn"), &true_ego, &others);

        let ego_slot = &chain.slots()[0];
        if dump == Some(k) {
            // `SWARM_EVAL_DUMP_SLOT=i` dumps the i-th fused scan instead (0 the ego's, then the peers').
            let slot = std::env::var("SWARM_EVAL_DUMP_SLOT").ok().and_then(|s| s.parse::<usize>().ok()).unwrap_or(0);
            dump_scan(&truths, chain.slots().get(slot).unwrap_or(ego_slot));
            for sc in fused_scores.iter() {
                let c = &chain.slots()[sc.scan].candidates.candidates[sc.candidate];
                eprintln!(
                    "score scan {} ({:.3},{:.3},{:.1}°) loaded {} shape {} identity {:.2} support {:.1} against {} net {:.1} track {} ends seen {} corners past {} side continues {} verified {}",
                    sc.scan,
                    c.pose.x,
                    c.pose.y,
                    c.pose.theta.to_degrees(),
                    c.loaded,
                    c.shape,
                    sc.identity,
                    sc.support,
                    sc.against,
                    sc.net,
                    sc.continues_track,
                    sc.ends_seen,
                    sc.corners_past,
                    sc.side_continues,
                    sc.verified
                );
            }
        }
        tally.candidates(k, ego_slot, &truths, options, debug);
        tally.identities(&fused_scores, ego_slot, &truths, options);
        let why = |d: &swarm_schemas::Detection| {
            let gap = |sc: &&CandidateScore| {
                let c = &chain.slots()[sc.scan].candidates.candidates[sc.candidate];
                (c.pose.x - d.pose.x).hypot(c.pose.y - d.pose.y)
            };
            let best = fused_scores.iter().filter(|sc| sc.verified).min_by(|a, b| gap(a).total_cmp(&gap(b)));
            best.map_or(String::new(), |sc| {
                let slot = &chain.slots()[sc.scan];
                let c = &slot.candidates.candidates[sc.candidate];
                let sensor = &slot.points.sensor_pose;
                format!(
                    "shape {} track {} ends seen {} support {:.1} against {} empty {} deep {} from scan {} at {:.1} m",
                    c.shape,
                    sc.continues_track,
                    sc.ends_seen,
                    sc.support,
                    sc.against,
                    sc.empty_side,
                    sc.empty_side_deep,
                    sc.scan,
                    (c.pose.x - sensor.x).hypot(c.pose.y - sensor.y)
                )
            })
        };
        let false_before = tally.detections - tally.correct_detections;
        tally.detections(k, &fused, &truths, options, debug, why);
        if misplaced_in_frame > 0 {
            merged_misplaced += misplaced_in_frame;
            false_with_misplaced += tally.detections - tally.correct_detections - false_before;
        }
        let miss_report = |tr: &Truth| -> Option<String> {
            if !debug {
                return None;
            }
            let best = fused_scores
                .iter()
                .zip(&fused_evidence)
                .filter(|(sc, _)| options.matches(&chain.slots()[sc.scan].candidates.candidates[sc.candidate].pose, tr))
                .max_by(|a, b| a.0.identity.total_cmp(&b.0.identity));
            Some(format!(
                "{:?}",
                best.map(|(b, e)| {
                    let c = &chain.slots()[b.scan].candidates.candidates[b.candidate];
                    format!(
                        "scan {} id {:.2} sup {:.1} ag {:.1} grid {:.2} contributors {:b} ends seen {} side continues {} track {} {:?} cand ({:.3},{:.3},{:.1}°) loaded {} shape {}",
                        b.scan,
                        b.identity,
                        b.support,
                        b.against,
                        b.grid,
                        b.contributors,
                        b.ends_seen,
                        b.side_continues,
                        b.continues_track,
                        e,
                        c.pose.x,
                        c.pose.y,
                        c.pose.theta.to_degrees(),
                        c.loaded,
                        c.shape
                    )
                })
            ))
        };
        tally.recall(k, &fused, &alone, &truths, grid_half, options, miss_report);
        if options.picture_scan == Some(k) {
            let title = format!("{name}: ego scan {k}, vehicle {ego_id} (ego frame)");
            picture = Some(scene(title, grid_half, &map, &ego_pose, &chain, chain_config, &fused, &truths, options));
        }
        if let Some(b) = &bar {
            b.inc(1);
        }
    }
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let scored = scans - options.unscored.range(options.first_scan..options.first_scan + scans as u64).count();
    let mut report = tally.into_report(name, scored, gate_counts, picture);
    (report.merged_misplaced, report.false_with_misplaced) = (merged_misplaced, false_with_misplaced);
    report.refused_through_map = refused_through_map;
    report.localisation = fleet.iter().map(|(id, v)| (id.to_string(), v.report())).collect();
    report.tracking = mot.report();
    report.warning = warnings.report();
    report.mot_frames = mot.take_frames();
    report
}

/// The tracking table's columns, and a row's cells: one list for the text and the Markdown table.
const TRACKING_COLUMNS: [(&str, usize); 9] = [
    ("MOTA", 7),
    ("MOTP", 8),
    ("IDF1", 7),
    ("IDsw/1k", 9),
    ("members", 7),
    ("frag.", 8),
    ("v. med.", 9),
    ("v. p95", 9),
    ("heading", 9),
];

fn tracking_cells(m: &crate::eval_track::TrackingReport) -> [String; 9] {
    [
        format!("{:.4}", m.mota),
        format!("{:.1}cm", m.motp_m * 100.0),
        format!("{:.4}", m.idf1),
        format!("{:.2}", m.id_switches_per_1000),
        m.member_id_switches.to_string(),
        m.fragmentations.to_string(),
        format!("{:.3}m/s", m.velocity_error_median),
        format!("{:.3}m/s", m.velocity_error_p95),
        format!("{:.3}", m.heading_resolved_moving),
    ]
}

/// `swarm eval --all`: the tracking figures, one row per scenario.
pub fn print_tracking_rows(rows: &[(String, &str, EvalReport)]) {
    let line = |first: &str, cells: &mut dyn Iterator<Item = (String, usize)>| {
        let rest: Vec<String> = cells.map(|(c, w)| format!("{c:>w$}")).collect();
        println!("{first:<20} {}", rest.join(" "));
    };
    line("tracking", &mut TRACKING_COLUMNS.iter().map(|&(h, w)| (h.to_string(), w)));
    for (name, _, r) in rows {
        line(name, &mut tracking_cells(&r.tracking).into_iter().zip(TRACKING_COLUMNS.iter().map(|c| c.1)));
    }
    println!("(MOTA, MOTP, IDF1 against the simulator's trajectories; identity switches per 1000 track-frames, and how many were of fleet members; velocity error median and p95; share of moving tracks with the heading resolved)");
}

/// `swarm eval --all`: the collision warning's figures, one row per scenario, and the false
/// warnings pooled over the scenarios without conflicts.
pub fn print_warning_rows(rows: &[(String, &str, EvalReport)]) {
    println!(
        "{:<20} {:>9} {:>7} {:>9} {:>9} {:>9} {:>9}",
        "warning", "conflicts", "warned", "lead min", "episodes", "false", "false/h"
    );
    for (name, _, r) in rows {
        let w = &r.warning;
        println!(
            "{:<20} {:>9} {:>7} {:>8.2}s {:>9} {:>9} {:>9.1}",
            name, w.conflicts, w.warned, w.lead_min_s, w.episodes, w.false_warnings, w.false_per_vehicle_hour
        );
    }
    print_false_warnings_pooled(rows);
    println!("(a conflict: the ego's true outline touching another's; its lead: how long the warning had been raised before; false: a warning with no truth warning within warning_lead_s of it)");
}

/// The false warnings pooled over the `rows` without conflicts, with the rate they bound: no
/// false warning in `H` vehicle-hours bounds the rate below 3/H per hour (95 %, Poisson).
pub fn print_false_warnings_pooled(rows: &[(String, &str, EvalReport)]) {
    let free = rows.iter().map(|(_, _, r)| &r.warning).filter(|w| w.conflicts == 0);
    let (hours, false_warnings) = free.fold((0.0, 0), |(h, n), w| (h + w.vehicle_hours, n + w.false_warnings));
    println!(
        "conflict-free scenarios: {false_warnings} false warnings in {hours:.2} vehicle-hours ({:.1} per vehicle-hour; 95 % upper bound {:.1})",
        if hours > 0.0 { false_warnings as f64 / hours } else { 0.0 },
        poisson_upper_95(false_warnings) / hours
    );
}

/// `swarm eval --all`: one row per scenario.
pub fn print_rows(rows: &[(String, &str, EvalReport)]) {
    println!(
        "{:<20} {:<12} {:>5} {:>9} {:>7} {:>9} {:>6} {:>9} {:>9} {:>6} {:>7} {:>7}",
        "scenario",
        "role",
        "scans",
        "precision",
        "recall",
        "occluded",
        "cases",
        "pos. med.",
        "head.med.",
        "dets",
        "f.veh.",
        "f.other"
    );
    for (name, role, r) in rows {
        let loc = r.localisation_summary().map_or(String::new(), |(median, p99, heading, _)| {
            format!("   loc. {:>4.2} / {:>4.2} cm {:>5.3}°", median * 100.0, p99 * 100.0, heading)
        });
        println!(
            "{:<20} {:<12} {:>5} {:>9.4} {:>7.4} {:>9.4} {:>6} {:>7.1}cm {:>8.2}° {:>6} {:>7} {:>7}{loc}",
            name,
            role,
            r.scans,
            r.precision,
            r.recall,
            r.occluded_recall_fused,
            r.occluded_cases,
            r.position_error_median_m * 100.0,
            r.heading_error_median_deg,
            r.detections,
            r.false_on_vehicles,
            r.detections - r.correct_detections - r.false_on_vehicles
        );
    }
    if rows.iter().any(|(_, _, r)| !r.localisation.is_empty()) {
        println!("(loc.: localisation error of the worst vehicle, position median / p99, heading median; --truth-poses for the simulator's poses)");
    }
}

/// Every row's cases together: a hall where few vehicles pass weighs as little as it shows.
pub struct Pooled {
    /// Verified detections.
    pub detections: u64,
    /// Of them correct.
    pub correct: u64,
    /// Of the false ones, those on a true vehicle.
    pub on_vehicles: u64,
    /// Recall's hits and cases.
    pub recall: Rate,
    /// Occluded recall's hits and cases.
    pub occluded: Rate,
}

impl Pooled {
    /// The rows pooled.
    pub fn of(rows: &[(String, &str, EvalReport)]) -> Self {
        let mut p = Pooled { detections: 0, correct: 0, on_vehicles: 0, recall: Rate::default(), occluded: Rate::default() };
        for (_, _, r) in rows {
            (p.correct, p.detections, p.on_vehicles) =
                (p.correct + r.correct_detections, p.detections + r.detections, p.on_vehicles + r.false_on_vehicles);
            (p.recall.hits, p.recall.cases) = (p.recall.hits + r.recall_counts.hits, p.recall.cases + r.recall_counts.cases);
            (p.occluded.hits, p.occluded.cases) =
                (p.occluded.hits + r.occluded_counts.hits, p.occluded.cases + r.occluded_counts.cases);
        }
        p
    }

    /// Pooled precision (1 without detections).
    pub fn precision(&self) -> f64 {
        if self.detections == 0 {
            1.0
        } else {
            self.correct as f64 / self.detections as f64
        }
    }
}

/// `swarm eval --generated`: the mean and the worst of each figure over the rows.
pub fn print_mean_and_worst(rows: &[(String, &str, EvalReport)]) {
    let figures = |r: &EvalReport| [r.precision, r.recall, r.occluded_recall_fused];
    let mut mean = [0.0; 3];
    let mut worst = [f64::INFINITY; 3];
    for (_, _, r) in rows {
        for (k, v) in figures(r).into_iter().enumerate() {
            // A hall without occluded cases has no occluded figure (NaN): it counts for neither.
            if v.is_finite() {
                mean[k] += v;
                worst[k] = worst[k].min(v);
            }
        }
    }
    let counted = |k: usize| rows.iter().filter(|(_, _, r)| figures(r)[k].is_finite()).count().max(1) as f64;
    println!(
        "{:<20} {:<12} {:>5} {:>9.4} {:>7.4} {:>9.4}",
        "mean",
        "",
        "",
        mean[0] / counted(0),
        mean[1] / counted(1),
        mean[2] / counted(2)
    );
    println!("{:<20} {:<12} {:>5} {:>9.4} {:>7.4} {:>9.4}", "worst", "", "", worst[0], worst[1], worst[2]);
    let p = Pooled::of(rows);
    let (precision, recall, occluded, detections, correct, on_vehicles) =
        (p.precision(), p.recall, p.occluded, p.detections, p.correct, p.on_vehicles);
    println!(
        "{:<20} {:<12} {:>5} {:>9.4} {:>7.4} {:>9.4} {:>6} {:>9} {:>9} {:>6} {:>7} {:>7}",
        "pooled",
        "",
        "",
        precision,
        recall.value(),
        occluded.value(),
        occluded.cases,
        "",
        "",
        detections,
        on_vehicles,
        detections - correct - on_vehicles
    );
}

impl EvalReport {
    /// Human-readable table.
    /// The worst vehicle's localisation figures: position median, p99 (m), heading median (°),
    /// and the time any vehicle was not tracking (s); `None` with the simulator's poses.
    pub fn localisation_summary(&self) -> Option<(f64, f64, f64, f64)> {
        if self.localisation.is_empty() {
            return None;
        }
        let worst =
            |f: fn(&crate::eval_localise::LocalisationReport) -> f64| self.localisation.values().map(f).fold(0.0, f64::max);
        Some((
            worst(|l| l.position_median_m),
            worst(|l| l.position_p99_m),
            worst(|l| l.heading_median_deg),
            self.localisation.values().map(|l| l.time_not_tracking_s).sum(),
        ))
    }

    /// Prints the report.
    pub fn print(&self) {
        println!("scenario {}: {} ego scans", self.scenario, self.scans);
        if self.localisation.is_empty() {
            println!("poses: the simulator's (--truth-poses)");
        }
        for (id, l) in &self.localisation {
            println!(
                "localisation of vehicle {id}: position median {:.2} cm, p99 {:.2} cm, max {:.2} cm; heading median {:.3}°, p99 {:.3}°; not tracking {:.2} s, lost {} times, {} global searches",
                l.position_median_m * 100.0,
                l.position_p99_m * 100.0,
                l.position_max_m * 100.0,
                l.heading_median_deg,
                l.heading_p99_deg,
                l.time_not_tracking_s,
                l.lost,
                l.searches
            );
        }
        let m = &self.tracking;
        println!(
            "warning: {} conflicts, {} warned, leads {}; {} episodes ({} on the truth), {} false ({:.1} per vehicle-hour in {:.3} h)",
            self.warning.conflicts,
            self.warning.warned,
            self.warning.leads.iter().map(|(id, l)| format!("{l:.2} s (vehicle {id})")).collect::<Vec<_>>().join(", "),
            self.warning.episodes,
            self.warning.truth_episodes,
            self.warning.false_warnings,
            self.warning.false_per_vehicle_hour,
            self.warning.vehicle_hours
        );
        println!(
            "tracking: MOTA {:.4}, MOTP {:.3} m, IDF1 {:.4}; {} identity switches ({:.2} per 1000 track-frames; {} of fleet members), {} fragmentations, {} misses, {} false track-frames of {} objects; velocity error median {:.3} m/s, p95 {:.3}; heading resolved for {:.3} of moving tracks",
            m.mota,
            m.motp_m,
            m.idf1,
            m.id_switches,
            m.id_switches_per_1000,
            m.member_id_switches,
            m.fragmentations,
            m.misses,
            m.false_tracks,
            m.objects,
            m.velocity_error_median,
            m.velocity_error_p95,
            m.heading_resolved_moving
        );
        println!("candidate recall ≤ 6 m (≥ 10 beams): {:.4}", self.candidate_recall);
        println!("  band      unloaded             loaded               identity (unl./loaded)");
        for (band, r) in &self.candidate_recall_by_band {
            let id = self.identity_correct_by_band.get(band).copied().unwrap_or([f64::NAN; 2]);
            println!(
                "  {:<6} {:>7.4} ({:>6} cases) {:>7.4} ({:>6} cases)  {:.3} / {:.3}",
                band,
                r.unloaded.value(),
                r.unloaded.cases,
                r.loaded.value(),
                r.loaded.cases,
                id[0],
                id[1]
            );
        }
        println!("identity feature: correct {:.3}, incorrect {:.3}", self.identity_correct_mean, self.identity_incorrect_mean);
        println!(
            "verified: precision {:.4}, recall {:.4}, loading right {:.4}",
            self.precision, self.recall, self.loaded_accuracy
        );
        let false_ones = self.detections - self.correct_detections;
        println!(
            "false detections: {false_ones} of {}: {} on true vehicles (wrong outline or orientation), {} elsewhere",
            self.detections,
            self.false_on_vehicles,
            false_ones - self.false_on_vehicles
        );
        println!(
            "pose error: position median {:.4} m, p95 {:.4} m; heading median {:.3}° (mod 180°)",
            self.position_error_median_m, self.position_error_p95_m, self.heading_error_median_deg
        );
        println!(
            "occluded from the ego, seen by a peer ({} cases): recall fused {:.4}, ego only {:.4}",
            self.occluded_cases, self.occluded_recall_fused, self.occluded_recall_ego_only
        );
        println!(
            "merge gate: {} merged, rejected {} too old, {} future, {} unsynchronised, {} unknown, {} pose lost, {} pose uncertain",
            self.gate.merged,
            self.gate.too_old,
            self.gate.from_the_future,
            self.gate.clock_not_synchronised,
            self.gate.unknown_vehicle,
            self.gate.pose_lost,
            self.gate.pose_uncertain
        );
        if !self.localisation.is_empty() {
            println!(
                "fused with a misplaced pose (> 0.25 m or 5° off): {} scans, {} false detections in their frames; {} foreign scans refused for returns past mapped walls",
                self.merged_misplaced, self.false_with_misplaced, self.refused_through_map
            );
        }
        let times: Vec<String> =
            self.stage_us.iter().map(|(k, v)| format!("{k} {v:.1} (p99 {:.1})", self.stage_p99_us[k])).collect();
        println!("compute per scan, median µs: {}", times.join(", "));
    }
}

/// The scenario text `--scenario NAME` names: a built-in scenario, `generated-SEED` or a TOML
/// file; none: the built-in LivingLab.
pub fn scenario_text(name: Option<&str>) -> Result<String, String> {
    let Some(name) = name else { return Ok(swarm_sim::DEFAULT_SCENARIO_TOML.to_string()) };
    if let Some((_, _, text)) = swarm_sim::BUILTIN_SCENARIOS.iter().find(|(n, _, _)| *n == name) {
        return Ok(text.to_string());
    }
    if let Some(seed) = name.strip_prefix("generated-").and_then(|n| n.parse::<u64>().ok()) {
        let scenario = swarm_sim::generated(seed).map_err(|e| format!("--scenario {name}: {e}"))?;
        return toml::to_string(&scenario).map_err(|e| e.to_string());
    }
    std::fs::read_to_string(name)
        .map_err(|e| format!("--scenario {name}: not a built-in or generated-SEED scenario, and cannot read the file: {e}"))
}

/// The seeds of `--generated SET`: `development`, `held-out` or `A-B`.
pub fn generated_seeds(set: &str) -> Result<std::ops::RangeInclusive<u64>, String> {
    match set {
        "development" => Ok(swarm_sim::GENERATED_DEVELOPMENT),
        "held-out" => Ok(swarm_sim::GENERATED_HELD_OUT),
        range => match range.split_once('-').and_then(|(a, b)| Some((a.parse().ok()?, b.parse().ok()?))) {
            Some((a, b)) if a <= b => Ok(a..=b),
            _ => Err(format!("--generated {range}: development, held-out or seeds A-B")),
        },
    }
}

/// Whether a generated hall's seed is a development one (parameters may be chosen on it), a
/// held-out one, or neither.
pub fn generated_role(seed: u64) -> &'static str {
    if swarm_sim::GENERATED_DEVELOPMENT.contains(&seed) {
        "development"
    } else if swarm_sim::GENERATED_HELD_OUT.contains(&seed) {
        "held-out"
    } else {
        "other"
    }
}

/// `swarm eval --all --markdown`: the detection, tracking and warning figures of `rows` as three
/// Markdown tables — the text the docs include verbatim (a test regenerates it and compares).
pub fn markdown_tables(rows: &[(String, &str, EvalReport)], pooled: bool) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    s.push_str("| scenario | role | scans | precision | recall | occluded recall | position median | heading median | localisation median / p99 |\n");
    s.push_str("|---|---|---:|---:|---:|---:|---:|---:|---:|\n");
    for (name, role, r) in rows {
        let loc = r
            .localisation_summary()
            .map_or("truth".to_string(), |(median, p99, _, _)| format!("{:.2} / {:.2} cm", median * 100.0, p99 * 100.0));
        let _ = writeln!(
            s,
            "| {name} | {role} | {} | {:.4} | {:.4} | {:.4} | {:.1} cm | {:.2}° | {loc} |",
            r.scans,
            r.precision,
            r.recall,
            r.occluded_recall_fused,
            r.position_error_median_m * 100.0,
            r.heading_error_median_deg
        );
    }
    if pooled {
        let p = Pooled::of(rows);
        let scans: usize = rows.iter().map(|(_, _, r)| r.scans).sum();
        let _ = writeln!(
            s,
            "| pooled | | {scans} | {:.4} | {:.4} | {:.4} | | | |",
            p.precision(),
            p.recall.value(),
            p.occluded.value()
        );
    }
    let header: Vec<&str> = TRACKING_COLUMNS.iter().map(|c| c.0).collect();
    let _ = writeln!(s, "\n| tracking | {} |\n|---|{}", header.join(" | "), "---:|".repeat(header.len()));
    for (name, _, r) in rows {
        let _ = writeln!(s, "| {name} | {} |", tracking_cells(&r.tracking).join(" | "));
    }
    s.push_str("\n| warning | conflicts | warned | shortest lead | false warnings |\n");
    s.push_str("|---|---:|---:|---:|---:|\n");
    for (name, _, r) in rows {
        let w = &r.warning;
        let lead = if w.conflicts > 0 { format!("{:.2} s", w.lead_min_s) } else { "–".to_string() };
        let _ = writeln!(s, "| {name} | {} | {} | {lead} | {} |", w.conflicts, w.warned, w.false_warnings);
    }
    s
}

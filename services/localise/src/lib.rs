//! Localisation (the localise stage's algorithm): a vehicle's map pose from its wheel odometry
//! and its own scans matched against the map, with a covariance and a state that says when it is
//! lost instead of being silently wrong.
//!
//! Per scan: the [`PoseHistory`] predicts the pose at the scan's first beam from the last
//! estimate and the odometry since; the scan, motion-compensated by the odometry's twist, is
//! matched against the map by Gauss–Newton on point-to-segment distances
//! ([`swarm_transform::MapAligner`], the matcher the transform stage refines every scan with)
//! with the prediction as the prior; the result, its covariance from the match's information
//! matrix, goes back into the history. When too few beams lie on the map after the match for
//! `lost_after` scans in a row the vehicle is lost: its pose is then dead-reckoned, flagged
//! [`LocalisationState::Lost`] (peers refuse its scans), and a [`GlobalMatcher`] searches the
//! whole map until a pose fits again, which `confirm_after` good matches confirm.
#![deny(missing_docs)]

pub mod global;
pub mod history;

pub use global::{GlobalConfig, GlobalMatcher};
pub use history::{HistoryConfig, HistoryCounters, OdometryRejection, PoseAt, PoseError, PoseHistory};

use serde::{Deserialize, Serialize};
use swarm_schemas::{FleetStamp, LaserScan, LocalisationState, Odometry, Pose2, PoseSource, Twist2, VehiclePose, MAX_BEAMS};
use swarm_transform::{check_range, AlignConfig, MapAligner, Sweep};

/// Parameters of the localisation (`[localise]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LocaliseConfig {
    /// The scan-to-map matcher while tracking.
    pub matcher: AlignConfig,
    /// A match with fewer of its beams on the map than this share is bad (0.3: vehicles and
    /// unmapped goods around a vehicle in a busy hall can take more than half of its beams; a
    /// wrong pose is told by the beams through walls, `max_through_share`).
    pub min_match_share: f64,
    /// Bad matches in a row after which the vehicle is lost: 5 scans (0.2 s at 25 Hz).
    pub lost_after: u32,
    /// Good matches in a row that confirm a pose found by the global search: 3.
    pub confirm_after: u32,
    /// Floor of the prediction's σ in the match (m, rad): odometry's own covariance over one
    /// scan period is millimetres, which would freeze the pose against the map.
    pub prior_floor_sigma_xy: f64,
    /// … of its heading (rad).
    pub prior_floor_sigma_theta: f64,
    /// Beams whose errors count as independent (the match's covariance is scaled by
    /// `matched / independent_beams`): neighbouring beams share the map's error and the
    /// range bias along a wall, so 500 beams do not know the pose √500 times better than one.
    pub independent_beams: f64,
    /// A match with more of its tested beams than this share passing through a mapped wall is
    /// bad: light does not pass walls, so such a pose is wrong however well the rest fits (a
    /// pose shifted along a corridor fits the side walls and sees through the end ones).
    pub max_through_share: f64,
    /// How far past a mapped wall a return must lie to count as through it (m): the map's and
    /// the pose's errors and a wall's thickness stay below 0.3 m.
    pub through_margin: f64,
    /// A position σ beyond this (m) is lost, however the matches go.
    pub max_position_sigma: f64,
    /// Scans between two global searches while lost or in doubt (a search takes tens of
    /// milliseconds).
    pub search_every: u32,
    /// A good match whose share of beams on the map falls below this share of its long-run
    /// average puts the pose in doubt: augmented MCL's test of the short-term likelihood
    /// against the long-term one (Thrun et al., *Probabilistic Robotics* §8.3.5), with the
    /// short term one scan — a vehicle carried off along an aisle fits its old pose at once
    /// half as well (0.90 → 0.43 in LivingLab), while vehicles closing in hide the map over
    /// many scans. In doubt, the pose is published as unconfirmed (peers refuse it) and the
    /// map is searched: a pose elsewhere that fits clearly better is taken; the same pose found
    /// again clears the doubt.
    pub doubt_share_ratio: f64,
    /// Weight of each good match in the long-run average of the share (AMCL's
    /// `recovery_alpha_slow` default, 0.001: a time constant of 40 s at 25 Hz).
    pub share_average_rate: f64,
    /// The global search.
    pub global: GlobalConfig,
    /// The pose history.
    pub history: HistoryConfig,
}

impl Default for LocaliseConfig {
    fn default() -> Self {
        Self {
            // Every 3rd beam: 180 of an S300's, a third of the time of all of them, still
            // millimetres (AMCL by default uses 60 beams).
            matcher: AlignConfig {
                prior_sigma_xy: 0.05,
                prior_sigma_theta: 1f64.to_radians(),
                beam_stride: 3,
                ..AlignConfig::default()
            },
            min_match_share: 0.3,
            lost_after: 5,
            confirm_after: 3,
            prior_floor_sigma_xy: 0.01,
            prior_floor_sigma_theta: 0.2f64.to_radians(),
            independent_beams: 20.0,
            max_through_share: 0.1,
            through_margin: 0.3,
            max_position_sigma: 0.5,
            search_every: 5,
            doubt_share_ratio: 0.5,
            share_average_rate: 0.001,
            global: GlobalConfig::default(),
            history: HistoryConfig::default(),
        }
    }
}

impl LocaliseConfig {
    /// Refuses values the localisation cannot work with, naming the key.
    pub fn validate(&self) -> Result<(), String> {
        self.matcher.validate().map_err(|e| e.replace("align.", "localise.matcher."))?;
        self.global.validate().map_err(|e| format!("localise.{e}"))?;
        self.history.validate().map_err(|e| format!("localise.{e}"))?;
        swarm_schemas::validate::positive(
            "localise.",
            &[
                ("prior_floor_sigma_xy", self.prior_floor_sigma_xy),
                ("prior_floor_sigma_theta", self.prior_floor_sigma_theta),
                ("independent_beams", self.independent_beams),
                ("max_position_sigma", self.max_position_sigma),
                ("through_margin", self.through_margin),
            ],
        )?;
        if !(0.0..=1.0).contains(&self.max_through_share) {
            return Err(format!("localise.max_through_share = {}: must be in [0, 1]", self.max_through_share));
        }
        for (key, v) in [
            ("min_match_share", self.min_match_share),
            ("doubt_share_ratio", self.doubt_share_ratio),
            ("share_average_rate", self.share_average_rate),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(format!("localise.{key} = {v}: must be in [0, 1]"));
            }
        }
        if self.lost_after == 0 || self.confirm_after == 0 || self.search_every == 0 {
            return Err("localise.lost_after, confirm_after and search_every must be ≥ 1".into());
        }
        Ok(())
    }
}

/// What the localisation did, by outcome.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct LocaliseCounters {
    /// Scans matched with a good fit.
    pub good: u64,
    /// Scans whose match was bad (the pose then dead-reckoned).
    pub bad: u64,
    /// Scans refused: unusable geometry, not the vehicle's, or no pose to start from.
    pub refused: u64,
    /// Times the vehicle was found lost.
    pub lost: u64,
    /// Global searches run.
    pub searches: u64,
    /// Global searches that found a pose.
    pub found: u64,
    /// Global searches whose best pose had a look-alike elsewhere (not taken).
    pub ambiguous: u64,
    /// Good matches in doubt (`doubt_share_ratio`).
    pub doubted: u64,
    /// Poses taken from a search made in doubt: the vehicle was elsewhere.
    pub moved: u64,
}

/// One vehicle's localisation.
pub struct Localiser {
    config: LocaliseConfig,
    vehicle: u32,
    tracker: MapAligner,
    relocaliser: MapAligner,
    global: GlobalMatcher,
    history: PoseHistory,
    state: LocalisationState,
    bad_in_row: u32,
    good_in_row: u32,
    /// A bad match since the last good one saw beams through mapped walls.
    contradicted: bool,
    /// The long-run average of good matches' shares (none before the first).
    average_share: Option<f64>,
    /// The last good match was in doubt.
    in_doubt: bool,
    since_search: u32,
    counters: LocaliseCounters,
    table: Vec<(f64, f64)>,
    table_key: (f32, f32, usize),
    beams: Vec<(usize, f64, f64, f64)>,
    points: Vec<(f64, f64)>,
}

impl Localiser {
    /// The localisation of `vehicle` in the map `segments` `[x0, y0, x1, y1]`.
    pub fn new(vehicle: u32, segments: &[[f64; 4]], config: LocaliseConfig) -> Self {
        // The relocaliser reaches further: a global search's pose is a grid step off.
        let wide = AlignConfig { gate_first: 0.6, prior_sigma_xy: 0.3, prior_sigma_theta: 5f64.to_radians(), ..config.matcher };
        Self {
            config,
            vehicle,
            tracker: MapAligner::new(segments, config.matcher),
            relocaliser: MapAligner::new(segments, wide),
            global: GlobalMatcher::new(segments, config.global),
            history: PoseHistory::new(vehicle, config.history),
            state: LocalisationState::Initialising,
            bad_in_row: 0,
            good_in_row: 0,
            contradicted: false,
            average_share: None,
            in_doubt: false,
            since_search: u32::MAX,
            counters: LocaliseCounters::default(),
            table: Vec::with_capacity(MAX_BEAMS),
            table_key: (f32::NAN, f32::NAN, 0),
            beams: Vec::with_capacity(MAX_BEAMS),
            points: Vec::with_capacity(MAX_BEAMS),
        }
    }

    /// The state now.
    pub fn state(&self) -> LocalisationState {
        self.state
    }

    /// What it did so far.
    pub fn counters(&self) -> &LocaliseCounters {
        &self.counters
    }

    /// The pose history (estimates and odometry).
    pub fn history(&self) -> &PoseHistory {
        &self.history
    }

    /// Whether there is a map to localise in.
    pub fn has_map(&self) -> bool {
        !self.tracker.is_empty()
    }

    /// Starts from `pose` (map frame), where the vehicle's odometry started (its frame's origin),
    /// at `stamp`, with σ's `sigma_xy`, `sigma_theta`: an operator's or the configuration's
    /// initial pose, confirmed by the scans that follow.
    pub fn set_initial_pose(&mut self, pose: Pose2, stamp: FleetStamp, sigma_xy: f64, sigma_theta: f64) {
        let (vxy, vt) = (sigma_xy * sigma_xy, sigma_theta * sigma_theta);
        let initial = VehiclePose {
            vehicle_id: self.vehicle,
            state: LocalisationState::Initialising as u8,
            source: PoseSource::External as u8,
            stamp,
            pose,
            covariance: [vxy, 0.0, 0.0, 0.0, vxy, 0.0, 0.0, 0.0, vt],
            ..Default::default()
        };
        self.history.set_odometry_origin(&initial);
        self.state = LocalisationState::Initialising;
        self.good_in_row = 0;
    }

    /// Takes an odometry message (`now_ns`: the receiver's fleet time).
    pub fn add_odometry(&mut self, o: &Odometry, now_ns: i64) -> Result<(), OdometryRejection> {
        self.history.add_odometry(o, now_ns)
    }

    /// Localises the vehicle at the first beam of its own `scan`.
    pub fn localise(&mut self, scan: &LaserScan) -> VehiclePose {
        let stamp = scan.header.stamp;
        let mut out = VehiclePose {
            vehicle_id: self.vehicle,
            state: self.state as u8,
            source: PoseSource::Localisation as u8,
            stamp,
            scan_sequence: scan.header.sequence,
            covariance: swarm_schemas::UNKNOWN_POSE_COVARIANCE,
            ..Default::default()
        };
        if scan.header.vehicle_id != self.vehicle || !self.has_map() || !self.valid_beams(scan) {
            self.counters.refused += 1;
            return out;
        }
        let mut prediction = self.history.pose_at(stamp.ns);
        if prediction.is_err() && self.state != LocalisationState::Lost {
            // Nothing here to predict from (a restarted stage): the pose the scan was stamped
            // with, from the scanner's own history of this localisation's estimates, if trusted.
            let h = &scan.header;
            let trusted = h.localisation == LocalisationState::Tracking as u8
                && h.vehicle_pose.is_finite()
                && h.vehicle_twist.is_finite()
                && h.position_sigma() <= self.config.max_position_sigma;
            if trusted {
                prediction = Ok(PoseAt {
                    pose: h.vehicle_pose,
                    covariance: h.pose_covariance,
                    twist: h.vehicle_twist,
                    state: LocalisationState::Tracking,
                    source: PoseSource::Localisation,
                });
                self.state = LocalisationState::Tracking;
            }
        }
        let twist = prediction.map_or(Twist2::default(), |p| p.twist);
        let sweep = Sweep { twist, time_increment: Sweep::of(scan).time_increment };
        let mount = scan.header.sensor_mount;
        // No estimate at all: only a search can start it. A prediction refused otherwise (the
        // scan older than the odometry kept, or too far past it) counts as a bad match.
        let lost = self.state == LocalisationState::Lost || prediction == Err(PoseError::NoEstimate);
        let prediction = match prediction {
            Err(e) if !lost => {
                self.counters.bad += 1;
                self.bad_in_row += 1;
                if self.bad_in_row >= self.config.lost_after {
                    self.lose();
                }
                let _ = e;
                // The last estimate, flagged as unknown (peers refuse it): better than none.
                if let Some(last) = self.history.latest_estimate() {
                    (out.pose, out.twist) = (last.pose, last.twist);
                }
                out.state = self.state as u8;
                out.source = PoseSource::Odometry as u8;
                return out;
            }
            other => other,
        };
        if lost {
            // First where odometry says the vehicle is: a view hidden by vehicles for a few scans
            // loses the match, not the vehicle. Then, every `search_every` scans, the whole map.
            // Not when the map contradicted the pose (beams through walls): then it is wrong.
            // Near the dead-reckoned pose the prediction is the prior the estimate keeps (the
            // match itself starts from a weak one, to reach as far as a search's refinement).
            let nearby = if self.contradicted {
                None
            } else {
                prediction.ok().and_then(|p| self.relocalise_near(&p.pose, &mount, &sweep).map(|a| (a, self.information_of(&p))))
            };
            if let Some((found, prior)) = nearby.or_else(|| self.search(&mount, &sweep).map(|a| (a, weak_prior()))) {
                self.state = LocalisationState::Initialising;
                self.good_in_row = 1;
                self.bad_in_row = 0;
                // The prior inside the match was the weak one; the estimate's is `prior`.
                let found = swarm_transform::Alignment { information: found.information - weak_prior() + prior, ..found };
                out = self.estimate(out, &found, &prior, twist);
                self.history.add_estimate(&out);
                return out;
            }
            self.counters.bad += 1;
            // Dead reckoning from the last estimate, as far as the history reaches.
            if let Ok(p) = prediction {
                (out.pose, out.covariance, out.twist) = (p.pose, p.covariance, p.twist);
            }
            out.state = self.state as u8;
            out.source = PoseSource::Odometry as u8;
            return out;
        }
        let Ok(predicted) = prediction else { unreachable!("handled above") };
        let information = self.information_of(&predicted);
        let a = self.tracker.align_with_prior(&predicted.pose, &information, &mount, &sweep, self.beams.iter().copied());
        let through = if a.applied { self.through_share(&a.pose, &mount, &sweep) } else { 1.0 };
        let mut good = a.applied && a.match_share() >= self.config.min_match_share && through <= self.config.max_through_share;
        if good && self.state == LocalisationState::Tracking {
            match self.doubt(&a, &mount, &sweep) {
                Doubt::None => {}
                Doubt::Unresolved => good = false,
                Doubt::Elsewhere(found) => {
                    self.counters.moved += 1;
                    self.state = LocalisationState::Initialising;
                    self.good_in_row = 1;
                    self.bad_in_row = 0;
                    let weak = weak_prior();
                    out = self.estimate(out, &found, &weak, predicted.twist);
                    self.history.add_estimate(&out);
                    return out;
                }
            }
        }
        if good {
            self.counters.good += 1;
            self.contradicted = false;
            self.bad_in_row = 0;
            self.good_in_row = self.good_in_row.saturating_add(1);
            if self.state == LocalisationState::Initialising && self.good_in_row >= self.config.confirm_after {
                self.state = LocalisationState::Tracking;
            }
            out = self.estimate(out, &a, &information, predicted.twist);
        } else {
            self.counters.bad += 1;
            self.contradicted |= a.applied && through > self.config.max_through_share;
            self.good_in_row = 0;
            self.bad_in_row += 1;
            (out.pose, out.covariance, out.twist) = (predicted.pose, predicted.covariance, predicted.twist);
            out.source = PoseSource::Odometry as u8;
            out.match_share = a.match_share() as f32;
            out.matched = a.matched;
            if self.bad_in_row >= self.config.lost_after {
                self.lose();
            }
        }
        if swarm_schemas::position_sigma(&out.covariance) > self.config.max_position_sigma {
            self.lose();
        }
        out.state = self.state as u8;
        self.history.add_estimate(&out);
        if !good {
            // The map did not confirm the pose within the matcher's reach: to those who fuse it,
            // it is not known better than that (peers' gates refuse it from this scan on, before
            // it is found lost). The localisation itself goes on from the odometry's covariance:
            // a view hidden by vehicles for a few scans does not make the odometry worse.
            let reach = self.config.matcher.gate_first.powi(2);
            out.covariance[0] += reach;
            out.covariance[4] += reach;
            out.covariance[8] += self.config.matcher.prior_sigma_theta.powi(2);
        }
        out
    }

    /// Whether the good match `a` of a tracked vehicle is in doubt (its share of beams on the map
    /// fell below `doubt_share_ratio` of the long-run average), and what a global search made
    /// then says. Updates the average with matches not in doubt.
    fn doubt(&mut self, a: &swarm_transform::Alignment, mount: &Pose2, sweep: &Sweep) -> Doubt {
        let share = a.match_share();
        let average = *self.average_share.get_or_insert(share);
        if share >= self.config.doubt_share_ratio * average {
            self.in_doubt = false;
            self.average_share = Some(average + self.config.share_average_rate * (share - average));
            return Doubt::None;
        }
        self.counters.doubted += 1;
        if !self.in_doubt {
            self.in_doubt = true;
            self.since_search = u32::MAX; // search at once
        }
        let Some(found) = self.search(mount, sweep) else { return Doubt::Unresolved };
        let far = (found.pose.x - a.pose.x).hypot(found.pose.y - a.pose.y) > 1.0
            || swarm_schemas::wrap_angle(found.pose.theta - a.pose.theta).abs() > 10f64.to_radians();
        if !far {
            // Found where it was tracked: the view changed, not the place.
            self.in_doubt = false;
            self.average_share = Some(share);
            Doubt::None
        } else if found.match_share() > share + self.config.global.ambiguity_margin {
            self.in_doubt = false;
            self.average_share = Some(found.match_share());
            Doubt::Elsewhere(found)
        } else {
            Doubt::Unresolved
        }
    }

    /// The information (inverse covariance) of a prediction, its σ's at least the floors.
    fn information_of(&self, predicted: &PoseAt) -> nalgebra::Matrix3<f64> {
        let mut p = nalgebra::Matrix3::from_row_slice(&predicted.covariance);
        p[(0, 0)] += self.config.prior_floor_sigma_xy.powi(2);
        p[(1, 1)] += self.config.prior_floor_sigma_xy.powi(2);
        p[(2, 2)] += self.config.prior_floor_sigma_theta.powi(2);
        p.try_inverse().unwrap_or_else(nalgebra::Matrix3::zeros)
    }

    fn lose(&mut self) {
        if self.state != LocalisationState::Lost {
            self.counters.lost += 1;
        }
        self.state = LocalisationState::Lost;
        self.good_in_row = 0;
        self.since_search = u32::MAX;
    }

    /// The estimate of a good match made with the prior information `prior`. Its covariance is
    /// `(H / k + prior)⁻¹`: the beams' information `H` (the match's less its prior) discounted
    /// by `k = matched / independent_beams` (neighbouring beams' errors are not independent),
    /// the prior's not — along a direction the map does not fix (a long aisle) the estimate then
    /// stays as certain as the prediction, no more and no less.
    fn estimate(
        &self,
        mut out: VehiclePose,
        a: &swarm_transform::Alignment,
        prior: &nalgebra::Matrix3<f64>,
        twist: Twist2,
    ) -> VehiclePose {
        let scale = (a.matched as f64 / self.config.independent_beams).max(1.0);
        let beams = a.information - prior;
        let covariance = (beams / scale + prior).try_inverse().unwrap_or_else(|| nalgebra::Matrix3::identity() * 1e6);
        for r in 0..3 {
            for c in 0..3 {
                out.covariance[3 * r + c] = covariance[(r, c)];
            }
        }
        out.pose = a.pose;
        out.twist = twist;
        out.match_share = a.match_share() as f32;
        out.matched = a.matched;
        out.state = self.state as u8;
        out.source = PoseSource::Localisation as u8;
        out
    }

    /// Share of every 8th valid beam whose return lies more than `through_margin` beyond the
    /// first mapped wall on its ray from `pose`.
    fn through_share(&self, pose: &Pose2, mount: &Pose2, sweep: &Sweep) -> f64 {
        let (mut tested, mut through) = (0u32, 0u32);
        for &(beam, r, c, s) in self.beams.iter().step_by(8) {
            let origin = pose.compose(&sweep.motion(beam)).compose(mount);
            let direction = (origin.theta.cos() * c - origin.theta.sin() * s, origin.theta.sin() * c + origin.theta.cos() * s);
            tested += 1;
            let limit = r - self.config.through_margin;
            // The distance field finds where the ray comes near the map; the segments say whether
            // it crosses a wall there or passes beside one (a door's jamb, a wall it grazes).
            let from = (origin.x, origin.y);
            let mut start = 0.0;
            while start < limit {
                let Some(t) = self.global.ray_to_map(from, direction, start, limit) else { break };
                let near = global::FIELD_CELL * 2.0;
                if self.tracker.ray_crosses(from, direction, (t - near).max(0.0), (t + near).min(limit)) {
                    through += 1;
                    break;
                }
                start = t + near;
            }
        }
        if tested == 0 {
            0.0
        } else {
            through as f64 / tested as f64
        }
    }

    /// A match from `near` (the dead-reckoned pose) with the relocaliser's reach and a weak
    /// prior, taken when it fits as a global search's pose must.
    fn relocalise_near(&mut self, near: &Pose2, mount: &Pose2, sweep: &Sweep) -> Option<swarm_transform::Alignment> {
        let weak = weak_prior();
        let first = self.relocaliser.align_with_prior(near, &weak, mount, sweep, self.beams.iter().copied());
        let a = self.tracker.align_with_prior(&first.pose, &weak, mount, sweep, self.beams.iter().copied());
        let fits = a.applied
            && a.match_share() >= self.config.global.accept_share
            && self.through_share(&a.pose, mount, sweep) <= self.config.max_through_share;
        fits.then_some(a)
    }

    /// A global search over the map, every `search_every` scans; the refined best pose that fits.
    fn search(&mut self, mount: &Pose2, sweep: &Sweep) -> Option<swarm_transform::Alignment> {
        self.since_search = self.since_search.saturating_add(1);
        if self.since_search < self.config.search_every {
            return None;
        }
        self.since_search = 0;
        self.counters.searches += 1;
        self.points.clear();
        for &(beam, r, c, s) in &self.beams {
            let (x, y) = mount.apply(r * c, r * s);
            self.points.push(sweep.place(beam, x, y));
        }
        let candidates: Vec<Pose2> = self.global.search(&self.points).iter().map(|(_, p)| *p).collect();
        let weak = weak_prior();
        let mut fitting: Vec<swarm_transform::Alignment> = Vec::with_capacity(candidates.len());
        for c in &candidates {
            let first = self.relocaliser.align_with_prior(c, &weak, mount, sweep, self.beams.iter().copied());
            // Once more from where it went, with the tracking gate.
            let a = self.tracker.align_with_prior(&first.pose, &weak, mount, sweep, self.beams.iter().copied());
            if a.applied && self.through_share(&a.pose, mount, sweep) <= self.config.max_through_share {
                fitting.push(a);
            }
        }
        let best = *fitting.iter().max_by(|a, b| a.match_share().total_cmp(&b.match_share()))?;
        if best.match_share() < self.config.global.accept_share {
            return None;
        }
        // A look-alike elsewhere that fits nearly as well: this scan cannot tell them apart.
        let elsewhere = |a: &swarm_transform::Alignment| {
            (a.pose.x - best.pose.x).hypot(a.pose.y - best.pose.y) > 1.0
                || swarm_schemas::wrap_angle(a.pose.theta - best.pose.theta).abs() > 10f64.to_radians()
        };
        if fitting.iter().any(|a| elsewhere(a) && a.match_share() > best.match_share() - self.config.global.ambiguity_margin) {
            self.counters.ambiguous += 1;
            return None;
        }
        self.counters.found += 1;
        Some(best)
    }

    /// Collects the valid beams of `scan` as `(index, range, cos, sin)`; false when the scan's
    /// geometry is unusable.
    fn valid_beams(&mut self, scan: &LaserScan) -> bool {
        let ok = scan.ranges.is_consistent()
            && scan.angle_min.is_finite()
            && scan.angle_increment.is_finite()
            && scan.angle_increment != 0.0
            && scan.range_max.is_finite()
            && scan.range_min.is_finite()
            && scan.range_max > scan.range_min
            && scan.header.sensor_mount.is_finite();
        if !ok {
            return false;
        }
        let ranges = scan.ranges.as_slice();
        let key = (scan.angle_min, scan.angle_increment, ranges.len());
        if key != self.table_key {
            self.table.clear();
            for i in 0..ranges.len() {
                let a = scan.angle_min as f64 + i as f64 * scan.angle_increment as f64;
                self.table.push((a.cos(), a.sin()));
            }
            self.table_key = key;
        }
        self.beams.clear();
        let mut skipped = swarm_schemas::InvalidBeams::default();
        for (i, (&r, &(c, s))) in ranges.iter().zip(&self.table).enumerate() {
            if check_range(r, scan.range_min, scan.range_max, &mut skipped) {
                self.beams.push((i, r as f64, c, s));
            }
        }
        true
    }
}

#[cfg(test)]
mod tests;

/// What a doubt about a tracked pose came to.
enum Doubt {
    /// No doubt, or the same pose found again.
    None,
    /// The search found nothing that settles it: the match is not confirmed.
    Unresolved,
    /// A clearly better pose elsewhere: the vehicle is there.
    Elsewhere(swarm_transform::Alignment),
}

/// The prior of a relocalisation's and a search's refinement (σ 0.3 m, 5°): a start within the
/// matcher's reach, not a belief.
fn weak_prior() -> nalgebra::Matrix3<f64> {
    let (wxy, wt) = (0.3f64.powi(-2), 5f64.to_radians().powi(-2));
    nalgebra::Matrix3::from_diagonal(&nalgebra::Vector3::new(wxy, wxy, wt))
}

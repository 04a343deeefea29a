//! The verifier's parameters, each with its default and the range it must lie in.

use serde::{Deserialize, Serialize};
use swarm_sensor_model::BeamModel;

use crate::GridConfig;

/// Parameters of verification.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VerifyConfig {
    /// The occupancy grid.
    pub grid: GridConfig,
    /// Beam model of the scanners (σ of hits).
    pub model: BeamModel,
    /// Deviation of a real vehicle from its nominal rectangle, added to σ (m).
    pub outline_sigma: f64,
    /// Margin around the outline in which returns are unexplained (m).
    pub margin: f64,
    /// Returns in the margin closer than this to the outline are not held against it (m):
    /// single-side candidates are uncertain along the side by up to a beam spacing.
    pub margin_tolerance: f64,
    /// Beams through an outline seen from afar count against it only past this many beam
    /// spacings (at its range) inside its edge, if that is more than `margin_tolerance`, and so
    /// do returns in its margin: a far face's ends lie up to a spacing beyond its end points,
    /// so an outline of the right size may reach past them by that much. 0: `margin_tolerance`
    /// at every range.
    pub spacing_tolerance: f64,
    /// Grid ring around the outline: from this distance outside it (m) …
    pub ring_inner: f64,
    /// … to this one (m).
    pub ring_outer: f64,
    /// Occupied ring cells that reduce the grid term by a factor e.
    pub ring_cells_scale: f64,
    /// Interior cells are those this far inside the outline (m).
    pub interior_inset: f64,
    /// A cell is occupied above this log-odds.
    pub occupied_log_odds: f32,
    /// A cell is free below this log-odds (−0.8: two misses, so one stray long reading does not
    /// clear a vehicle).
    pub free_log_odds: f32,
    /// Identity feature a verified vehicle needs.
    pub threshold: f64,
    /// Supporting beams (sum of hit likelihoods) a verified vehicle needs.
    pub min_support: f64,
    /// Supporting beams a candidate that is not an L-shape needs to start a track (it
    /// continues none). A face alone is all a far box shows too; a vehicle seen that way is
    /// reported a few frames later, as it comes closer or its body shows.
    pub new_track_support: f64,
    /// A candidate that is not an L-shape and continues no track is not reported when beams
    /// of a supporting scan went clean through its body by a side other than the one seen best
    /// (`CandidateScore::empty_side`, as `empty_side_beams` counts them): at least one, and at
    /// least this share of its support. A far box's face with one beam in seven through where a
    /// vehicle's body would be starts no track; a vehicle seen from close by, on sixty beams,
    /// may clip its outline's corner with a few. A vehicle is reported once a frame shows its
    /// body free of such beams. 0 switches it off.
    pub new_track_empty_share: f64,
    /// A candidate that is not an L-shape and continues no track is not reported where a
    /// vehicle of the previous frame stands (centre within `suppression_radius`) turned by more
    /// than 45° (mod π) against it: that vehicle seen with another outline (its 0.7 m side taken
    /// for the other size's 0.6 m end). Its track coasts (`track_coast_frames`) and goes on when
    /// its own outline is back. The other size at the same heading (a vehicle loaded or unloaded
    /// there) and an L-shape, which shows the body, may still start a track there.
    pub new_track_conflict: bool,
    /// A candidate that is not an L-shape and continues no track is not reported while another
    /// outline turned by more than 45° (mod π) against it, centre within `suppression_radius`,
    /// explains the beams nearly as well: it passes `threshold` and `min_support` with a net
    /// evidence of at least this share of the candidate's. Seen from 8–10 m, a beam spacing of
    /// 7–9 cm leaves an unloaded vehicle's 0.7 m side and a loaded one's 0.6 m end a toss-up, and
    /// a track started on the toss keeps its outline (and its orientation along the motion). The
    /// vehicle is reported once one outline wins clearly, an L-shape shows the body, or a track
    /// is continued. Only for faces seen from farther than `new_track_rival_range`. Chosen on
    /// the development rows and generated halls 1–64 (0.7, 0.85 and 0.5 gave the same rows
    /// within 0.001). 0 switches it off.
    pub new_track_rival_share: f64,
    /// See `new_track_rival_share`: the range (m, from the nearest supporting sensor) beyond
    /// which it applies. Nearer, the beam spacing (≤ 5 cm at 6 m) is fine enough for the
    /// measured length to tell the 0.6 m end from the 0.7 m side, and the size fit decides.
    pub new_track_rival_range: f64,
    /// A vehicle is reported only where every outline scored at its place (centre within
    /// `suppression_radius`, whichever size and heading) lies inside the grid with its ring;
    /// nearer the edge it is tracked, not reported, so that one coming in is reported once its
    /// place is inside (or on, if its track's outline was chosen inside). At the grid's edge the
    /// outline that fits the grid was judged and its rival that reaches past the edge was not (a
    /// grid term of 0), so the one that fits won by default: a loaded vehicle's 0.6 m end at
    /// 9.5 m became an unloaded 0.7 m side turned by 90°, a track along the wrong axis. With the
    /// default outlines and grid, vehicles are reported up to about 9.3 m from the ego along x
    /// and y (`grid.size / 2` less the largest outline's half-diagonal and `ring_outer`). Chosen
    /// on the development rows and generated halls 1–64.
    pub whole_place_in_grid: bool,
    /// A face track whose body the beams keep going through is withheld (tracked, not
    /// reported): the beams through its body by a side other than the one seen best
    /// (`CandidateScore::empty_side`) and its support, summed over its frames with a memory of
    /// `seen_through_frames` (each frame's sums decay by `1 − 1/frames`), reach
    /// `seen_through_beams` and this share of the support. A box thinner than the outline, seen
    /// face-on, lets a beam in two or three frames past its back where the vehicle's body would
    /// be; a vehicle clips its outline's corner now and then. An L-shape (the body's depth
    /// seen) clears the sums. 0 switches it off.
    pub seen_through_share: f64,
    /// See `seen_through_share`: the summed beams through the body it needs.
    pub seen_through_beams: f64,
    /// See `seen_through_share`: the frames the sums remember (≥ 1).
    pub seen_through_frames: u32,
    /// Weight of a contradicting beam against a supporting one when ranking overlapping
    /// candidates: net evidence = (support − weight · against) · grid term.
    pub against_weight: f64,
    /// Ranking weight per [`CandidateShape`] (single side, L-shape, partial side, occluded
    /// side): when overlapping outlines explain the beams equally well, the
    /// one with more geometric evidence wins.
    pub shape_weight: [f64; 4],
    /// Candidates closer than this to an accepted one are the same vehicle (m).
    pub suppression_radius: f64,
    /// Ranking bonus (factor on the net evidence) of a candidate that continues a vehicle verified
    /// in the previous frame (centre within `track_radius`; oriented along the track's motion
    /// within `track_motion_heading` once it has moved `track_moving_after`, else the same outline
    /// within `track_still_heading` mod π); 1 switches it off.
    pub track_weight: f64,
    /// Track prior: a candidate continues a vehicle whose centre was this close (m); a detection
    /// continues a track as close (m).
    pub track_radius: f64,
    /// Track prior: a track that has moved this far (m) from its origin is moving.
    pub track_moving_after: f64,
    /// Track prior: heading tolerance (rad, mod π) along a moving track's motion.
    pub track_motion_heading: f64,
    /// Track prior: heading tolerance (rad, mod π) against a standing track's heading.
    pub track_still_heading: f64,
    /// Track prior: a track's origin stays at most this many frames back (the motion over ~0.3 s
    /// at 25 Hz beats the pose noise of one frame).
    pub track_origin_frames: u32,
    /// Track prior: a moving track's detections vote for an outline across its motion (+1) or
    /// along it (−1), clamped to ± this; above half of it the track drives sideways (an
    /// omnidirectional vehicle shows it frame after frame, one wrong frame does not turn a
    /// track). A track that starts to move after standing `track_origin_frames` or more begins
    /// one vote past half for the outline it stood with: a body does not turn as it starts,
    /// and a sideways driver seen standing at a corner then shows one face that the other size
    /// along its motion explains as well (`generated-14`). 1–127.
    pub track_across_votes: u32,
    /// Track prior: a track whose vehicle was not verified in a frame is kept this many frames
    /// more (it coasts where it was): one frame without a candidate (a scan in which the few
    /// beams on a vehicle at the edge of the view made no side) does not end a track that the
    /// next frames' partial views could only continue. 0 ends it at once. At most 25.
    pub track_coast_frames: u32,
    /// Pose refinement: candidates within this distance (m) …
    pub refine_radius: f64,
    /// … and this heading (rad, mod π) of an accepted one describe the same rectangle and join
    /// its inverse-variance average.
    pub refine_heading: f64,
    /// Candidates longer or wider than this (m) are refused unscored: no vehicle is, and a
    /// corrupt sample's 15 m outline would cost the verifier a large part of the grid.
    pub max_outline: f64,
    /// Ends of the outline: judge what the beams just past each end show (a side going on
    /// along its line rejects the candidate unless some scan sees past both ends; an end hidden
    /// by an occluder or the field of view needs a second scan or a track it continues). It
    /// removes most false vehicles in real recordings (CARMEN 263 → 20, LMS111 3 → 0); see docs/method.md.
    pub end_check: bool,
    /// With `end_check`: a candidate whose scans see past fewer than two of its corners (an
    /// occluder, the field of view or a run without returns hides an end in every view) is
    /// verified only when it continues a vehicle of the previous frame.
    pub ends_seen_required: bool,
    /// A candidate refused for ends unseen with one corner seen past is tracked, unreported;
    /// once its track moved `pending_motion` it is a vehicle (a piece of wall cut by the field
    /// of view or an occluder keeps its free end where it is).
    pub moving_ends_unseen: bool,
    /// How far such a track must move from its origin (m) to be a vehicle.
    pub pending_motion: f64,
    /// Ends of the outline: a run of this many beams without return past an end sees past it
    /// (nothing within range); a shorter run is a gap, judged by the return after it.
    pub end_beams: u32,
    /// Ends of the outline: a return past an end within this of the line of the side that
    /// ends there continues that side (a wall, not a vehicle's corner); farther behind it, the
    /// beam sees past the corner (m).
    pub end_tolerance: f64,
    /// Structure memory: sides too long for a vehicle ([`CandidateSet::structures`]) seen in
    /// this many frames (the current one included) join the static map prior; 0 switches it
    /// off. 1500: a minute at 25 Hz, longer than a lap of the development halls, so that a
    /// pallet's long face seen once still speaks for its end seen alone on the next pass. A
    /// remembered structure that beams later pass through is forgotten within 8 frames.
    ///
    /// [`CandidateSet::structures`]: swarm_schemas::CandidateSet::structures
    pub structure_frames: u32,
    /// Ends of the outline: a return on the line of the side continues it only this close to
    /// the corner (m); farther along (a grazing beam), the end is seen past.
    pub end_gap: f64,
    /// Ends of the outline: a return on the line of a side past its corner continues the side
    /// only when the next returns run along that line; a surface that crosses it there (a wall
    /// behind a vehicle whose side is seen at a grazing angle) leaves the end seen past.
    pub end_crossing: bool,
    /// Ends of the outline: a side seen within this angle of edge-on (rad) tells nothing by a
    /// return on its line past the corner — the beams run along that line and meet whatever
    /// lies beyond on it (a wall behind a vehicle parked or driving towards it): that end is
    /// left unknown instead of "the surface goes on". Chosen on the development scenarios.
    pub end_edge_on: f64,
    /// Ends of the outline: a candidate is in full view when its beams stopped in front of it
    /// (occluded) are at most this share of its support; only then do an L-shape's convex
    /// corner and one end seen past count as its extent seen (the other end may be hidden by
    /// what stands beyond it). Chosen on LivingLab, `livinglab-deployed` and the real fixtures.
    pub occluded_share: f64,
    /// Ends of the outline: an L-shape whose beams stopped in front of it end on vehicles
    /// verified this frame counts as in full view when the rest is within `occluded_share`.
    pub behind_vehicles: bool,
    /// A candidate with a side, other than the one a supporting scan sees best, through which at
    /// least this many beams of that scan go out of the whole outline without a return (no fewer
    /// than half of those crossing that side) has no body there: a vehicle's side seen at that
    /// angle gives returns (an L-shape), a box thinner than the outline or a board does not.
    /// 0 switches it off.
    pub empty_side_beams: u32,
    /// With `empty_side_beams`: for this many frames after a candidate was refused for a side
    /// seen empty (that many beams through it at least `margin_tolerance` deep), the same outline
    /// — the same size, centre within `suppression_radius`, heading within `track_still_heading`
    /// — is refused too: the same object seen from straight ahead, where a vehicle's sides hide
    /// in its front's shadow and nothing tells its face from a vehicle's front. 0 switches it
    /// off. Chosen on the real CARMEN log and the development scenarios (see docs/method.md).
    pub refusal_frames: u32,
    /// Static map prior: outline points within this of a map segment lie on the map (m).
    pub static_map_tolerance: f64,
    /// Static map prior: a vehicle keeps this much free space from mapped structure, so a
    /// candidate whose outline grown by it crosses the map (a segment, an occupied cell of an
    /// occupancy map, or a structure remembered from the scans) is something standing at a wall
    /// or rack, not a vehicle. The grid ring already asks `ring_inner`–`ring_outer` (0.12–0.20
    /// m) around the outline free where the beams see it; behind an object seen face-on they do
    /// not, and the map does: an unmapped box by a wall whose face is a vehicle's side. 0.15 m is
    /// `ring_outer` less `static_map_tolerance` (the map and the localisation a few centimetres
    /// off). 0 checks the body inset by `static_map_tolerance` instead (for vehicles that pass
    /// closer to racks).
    pub static_map_clearance: f64,
    /// Static map prior: a candidate with at least this share of its outline on the map is a
    /// piece of rack or wall, not a vehicle.
    pub static_map_share: f64,
    /// A foreign scan with more of its tested returns (every 8th) than this share lying past a
    /// mapped wall (by more than `map_through_margin`) is placed wrong — light does not pass
    /// walls — and is not fused (counted): a sender kidnapped before its localisation knows, a
    /// wrong pose or clock. The same test and default as the localisation's
    /// (`localise.max_through_share`); 0 switches it off.
    pub map_through_share: f64,
    /// How far past a mapped wall a return must lie to count (m): the map's and the poses'
    /// errors and a wall's thickness stay below 0.3 m (as `localise.through_margin`).
    pub map_through_margin: f64,
}

impl Default for VerifyConfig {
    fn default() -> Self {
        Self {
            grid: GridConfig::default(),
            model: BeamModel::sick_s300(),
            outline_sigma: 0.012,
            margin: 0.15,
            margin_tolerance: 0.05,
            spacing_tolerance: 0.5,
            ring_inner: 0.12,
            ring_outer: 0.20,
            ring_cells_scale: 4.0,
            interior_inset: 0.10,
            occupied_log_odds: 0.4,
            free_log_odds: -0.8,
            threshold: 0.7,
            min_support: 5.0,
            new_track_support: 7.0,
            new_track_empty_share: 0.1,
            new_track_conflict: true,
            new_track_rival_share: 0.85,
            new_track_rival_range: 6.0,
            whole_place_in_grid: true,
            seen_through_share: 0.08,
            seen_through_beams: 4.0,
            seen_through_frames: 16,
            against_weight: 3.0,
            shape_weight: [0.95, 1.0, 0.85, 0.85],
            suppression_radius: 0.45,
            max_outline: 3.0,
            end_check: true,
            ends_seen_required: true,
            moving_ends_unseen: true,
            pending_motion: 0.2,
            end_beams: 4,
            end_tolerance: 0.06,
            end_gap: 0.6,
            end_crossing: true,
            end_edge_on: 3f64.to_radians(),
            occluded_share: 0.25,
            behind_vehicles: true,
            structure_frames: 1500,
            empty_side_beams: 3,
            refusal_frames: 25,
            static_map_tolerance: 0.05,
            static_map_clearance: 0.15,
            static_map_share: 0.3,
            map_through_share: 0.1,
            map_through_margin: 0.3,
            track_weight: 2.0,
            track_radius: 0.25,
            track_moving_after: 0.08,
            track_motion_heading: 25f64.to_radians(),
            track_still_heading: 15f64.to_radians(),
            track_origin_frames: 8,
            track_across_votes: 6,
            track_coast_frames: 2,
            refine_radius: 0.1,
            refine_heading: 5f64.to_radians(),
        }
    }
}

impl VerifyConfig {
    /// Refuses values verification cannot work with, naming the key (`grid.resolution = 0`
    /// would ask for an infinite grid).
    pub fn validate(&self) -> Result<(), String> {
        let g = &self.grid;
        let positive = [
            ("grid.resolution", g.resolution),
            ("grid.size", g.size),
            ("outline_sigma", self.outline_sigma),
            ("ring_cells_scale", self.ring_cells_scale),
            ("suppression_radius", self.suppression_radius),
            ("max_outline", self.max_outline),
            ("model.sigma_hit", self.model.sigma_hit),
        ];
        for (key, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{key} = {v}: must be a positive number"));
            }
        }
        let cells = g.size / g.resolution;
        if cells > 8192.0 {
            return Err(format!("grid.size / grid.resolution = {cells:.0} cells per side: at most 8192"));
        }
        let non_negative = [
            ("margin", self.margin),
            ("margin_tolerance", self.margin_tolerance),
            ("spacing_tolerance", self.spacing_tolerance),
            ("ring_inner", self.ring_inner),
            ("ring_outer", self.ring_outer),
            ("interior_inset", self.interior_inset),
            ("min_support", self.min_support),
            ("new_track_support", self.new_track_support),
            ("new_track_empty_share", self.new_track_empty_share),
            ("new_track_rival_share", self.new_track_rival_share),
            ("new_track_rival_range", self.new_track_rival_range),
            ("against_weight", self.against_weight),
            ("track_weight", self.track_weight),
            ("track_radius", self.track_radius),
            ("track_moving_after", self.track_moving_after),
            ("pending_motion", self.pending_motion),
            ("track_motion_heading", self.track_motion_heading),
            ("track_still_heading", self.track_still_heading),
            ("refine_radius", self.refine_radius),
            ("refine_heading", self.refine_heading),
            ("map_through_share", self.map_through_share),
            ("map_through_margin", self.map_through_margin),
            ("end_tolerance", self.end_tolerance),
            ("end_gap", self.end_gap),
            ("end_edge_on", self.end_edge_on),
            ("occluded_share", self.occluded_share),
            ("static_map_tolerance", self.static_map_tolerance),
            ("static_map_share", self.static_map_share),
            ("static_map_clearance", self.static_map_clearance),
            ("seen_through_share", self.seen_through_share),
            ("seen_through_beams", self.seen_through_beams),
        ];
        for (key, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{key} = {v}: must be ≥ 0"));
            }
        }
        if self.seen_through_frames == 0 {
            return Err("seen_through_frames = 0: must be ≥ 1".into());
        }
        if self.track_origin_frames == 0 {
            return Err("track_origin_frames = 0: must be ≥ 1".into());
        }
        if !(1..=127).contains(&self.track_across_votes) {
            return Err(format!("track_across_votes = {}: must lie in 1…127", self.track_across_votes));
        }
        if self.track_coast_frames > 25 {
            return Err(format!("track_coast_frames = {}: at most 25 (a second)", self.track_coast_frames));
        }
        if self.ring_outer < self.ring_inner {
            return Err(format!("ring_outer = {} is inside ring_inner = {}", self.ring_outer, self.ring_inner));
        }
        if !(0.0..=1.0).contains(&self.threshold) {
            return Err(format!("threshold = {}: must lie in [0, 1]", self.threshold));
        }
        if let Some(w) = self.shape_weight.iter().find(|w| !(w.is_finite() && **w >= 0.0)) {
            return Err(format!("shape_weight: {w} must be ≥ 0"));
        }
        for (key, v) in [("log_odds_hit", g.log_odds_hit), ("log_odds_miss", g.log_odds_miss)] {
            if !v.is_finite() {
                return Err(format!("grid.{key} = {v}: must be a number"));
            }
        }
        if !(g.log_odds_min.is_finite() && g.log_odds_max.is_finite() && g.log_odds_min < g.log_odds_max) {
            return Err(format!("grid.log_odds_min = {} must be below grid.log_odds_max = {}", g.log_odds_min, g.log_odds_max));
        }
        Ok(())
    }
}

use rand::{Rng, SeedableRng};
use swarm_schemas::{Detection, DetectionSet, FleetStamp, Pose2, TrackSet};

use super::*;

const PERIOD_NS: i64 = 40_000_000;

/// A detection set at frame `k` (25 Hz) of vehicles at `poses`, each with 1 cm of noise and its
/// front and back unresolved (the heading given turned by π at random).
fn frame(k: i64, poses: &[Pose2], rng: &mut impl Rng) -> DetectionSet {
    let mut set = DetectionSet::default();
    set.header.stamp = FleetStamp::new(1_000_000_000 + k * PERIOD_NS, 0);
    for p in poses {
        let noise = |rng: &mut dyn rand::RngCore| (rng.random::<f64>() - 0.5) * 0.035;
        let flip = if rng.random::<bool>() { std::f64::consts::PI } else { 0.0 };
        let map_pose = Pose2::new(p.x + noise(rng), p.y + noise(rng), wrap_angle(p.theta + flip + 0.3 * noise(rng)));
        let _ = set.detections.push(Detection {
            map_pose,
            position_sigma: 0.01,
            heading_sigma: 0.02,
            identity: 0.9,
            ..Default::default()
        });
    }
    set
}

fn in_view(_: &Pose2) -> f64 {
    1.0
}

#[test]
fn a_moving_vehicle_keeps_one_track_with_its_velocity_and_heading() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(1);
    let mut tracker = Tracker::new(TrackConfig::default());
    let mut out = TrackSet::default();
    let mut ids = std::collections::BTreeSet::new();
    let mut errors = Vec::new();
    for k in 0..100 {
        // 1 m/s along a heading of 30°.
        let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
        let t = k as f64 * 0.04;
        let truth = Pose2::new(2.0 + c * t, 1.0 + s * t, 30f64.to_radians());
        tracker.update(&frame(k, &[truth], &mut rng), in_view, &mut out);
        if k == 0 {
            assert!(out.tracks.is_empty(), "one detection is not yet a vehicle");
        }
        ids.extend(out.tracks.as_slice().iter().map(|t| t.id));
        if k >= 25 {
            let tr = out.tracks.as_slice()[0];
            let speed_error = (tr.velocity_x - c).hypot(tr.velocity_y - s);
            assert!(speed_error < 0.1, "frame {k}: velocity error {speed_error}");
            errors.push(speed_error);
            assert_eq!(tr.heading_resolved, 1, "frame {k}: the travel resolves front and back");
            assert!(wrap_angle(tr.pose.theta - truth.theta).abs() < 2f64.to_radians(), "frame {k}: {}", tr.pose.theta);
            assert!((tr.pose.x - truth.x).hypot(tr.pose.y - truth.y) < 0.02);
        }
    }
    assert_eq!(ids.len(), 1, "one identity: {ids:?}");
    assert_eq!(tracker.counters().born, 1);
    errors.sort_by(f64::total_cmp);
    assert!(errors[errors.len() / 2] < 0.03, "velocity error median {}", errors[errors.len() / 2]);
}

#[test]
fn a_turning_vehicle_reports_its_yaw_rate() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(2);
    let mut tracker = Tracker::new(TrackConfig::default());
    let mut out = TrackSet::default();
    // 1 m/s on a circle of 2 m: 0.5 rad/s.
    for k in 0..150 {
        let t = k as f64 * 0.04;
        let a = 0.5 * t;
        let truth = Pose2::new(2.0 * a.sin(), 2.0 - 2.0 * a.cos(), a);
        tracker.update(&frame(k, &[truth], &mut rng), in_view, &mut out);
    }
    let tr = out.tracks.as_slice()[0];
    assert!((tr.yaw_rate - 0.5).abs() < 0.08, "yaw rate {}", tr.yaw_rate);
    let speed = tr.velocity_x.hypot(tr.velocity_y);
    assert!((speed - 1.0).abs() < 0.08, "speed {speed}");
}

#[test]
fn crossing_vehicles_keep_their_identities() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    let mut tracker = Tracker::new(TrackConfig::default());
    let mut out = TrackSet::default();
    let mut first_ids: Option<(u32, u32)> = None;
    for k in 0..150 {
        let t = k as f64 * 0.04;
        // Two vehicles crossing at right angles, 0.9 m apart at their closest.
        let a = Pose2::new(-3.0 + t, 0.0, 0.0);
        let b = Pose2::new(0.0, -3.0 + t + 0.9, std::f64::consts::FRAC_PI_2);
        tracker.update(&frame(k, &[a, b], &mut rng), in_view, &mut out);
        let tracks = out.tracks.as_slice();
        if tracks.len() == 2 {
            // The id of the track nearer to each vehicle.
            let near = |p: &Pose2| tracks.iter().min_by(|u, v| dist(&u.pose, p).total_cmp(&dist(&v.pose, p))).unwrap().id;
            let ids = (near(&a), near(&b));
            assert_ne!(ids.0, ids.1);
            assert_eq!(*first_ids.get_or_insert(ids), ids, "frame {k}: identities swapped");
        }
    }
    assert!(first_ids.is_some());
    assert_eq!(tracker.counters().born, 2);
}

fn dist(a: &Pose2, b: &Pose2) -> f64 {
    (a.x - b.x).hypot(a.y - b.y)
}

#[test]
fn a_hidden_vehicle_coasts_and_one_in_view_but_unseen_dies() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(4);
    for hidden in [true, false] {
        let mut tracker = Tracker::new(TrackConfig::default());
        let mut out = TrackSet::default();
        let mut id = None;
        for k in 0..100 {
            let truth = Pose2::new(k as f64 * 0.04, 0.0, 0.0);
            // Frames 40–64 (1 s) without a detection.
            let gap = (40..65).contains(&k);
            let poses = if gap { vec![] } else { vec![truth] };
            let p_d = |_: &Pose2| if gap && hidden { 0.0 } else { 1.0 };
            tracker.update(&frame(k, &poses, &mut rng), p_d, &mut out);
            if k == 39 {
                id = Some(out.tracks.as_slice()[0].id);
            }
            if k == 64 && hidden {
                let tr = out.tracks.as_slice()[0];
                assert_eq!(Some(tr.id), id, "coasting");
                assert!(dist(&tr.pose, &truth) < 0.1, "coasted to {:?}, truth {truth:?}", tr.pose);
                assert_eq!(tr.missed, 25);
            }
        }
        if hidden {
            assert_eq!(out.tracks.as_slice()[0].id, id.unwrap(), "the same identity after the occlusion");
            assert_eq!(tracker.counters().born, 1);
        } else {
            assert_eq!(tracker.counters().born, 2, "in view and unseen: the track died, a new one began");
            assert!(out.tracks.as_slice()[0].id != id.unwrap());
        }
    }
}

#[test]
fn a_track_hidden_for_long_is_kept_unreported_and_takes_its_vehicle_back() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let config = TrackConfig::default();
    let mut tracker = Tracker::new(config.clone());
    let mut out = TrackSet::default();
    let (mut id, mut withheld) = (None, 0);
    for k in 0..160 {
        // Standing at the origin; hidden (nothing could see it) in frames 40–119 (3.2 s).
        let truth = Pose2::new(0.0, 0.0, 0.0);
        let gap = (40..120).contains(&k);
        let poses = if gap { vec![] } else { vec![truth] };
        tracker.update(&frame(k, &poses, &mut rng), |_: &Pose2| if gap { 0.0 } else { 1.0 }, &mut out);
        if k == 39 {
            id = Some(out.tracks.as_slice()[0].id);
        }
        for t in out.tracks.as_slice() {
            let sigma = t.position_sigma();
            assert!(sigma <= config.report_position_sigma, "reported with σ {sigma:.2} m in frame {k}");
        }
        if gap && out.tracks.is_empty() {
            withheld += 1;
            assert_eq!(tracker.alive(), 1, "withheld, not deleted");
        }
    }
    assert!(withheld > 0, "the hidden track never grew uncertain enough to be withheld");
    assert_eq!(out.tracks.as_slice()[0].id, id.unwrap(), "the same identity after it was withheld");
    assert_eq!(tracker.counters().born, 1);
}

#[test]
fn a_single_false_detection_is_never_reported() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    let mut tracker = Tracker::new(TrackConfig::default());
    let mut out = TrackSet::default();
    for k in 0..20 {
        let poses = if k == 3 { vec![Pose2::new(5.0, 5.0, 0.0)] } else { vec![] };
        tracker.update(&frame(k, &poses, &mut rng), in_view, &mut out);
        assert!(out.tracks.is_empty(), "frame {k}");
    }
    assert_eq!(tracker.alive(), 0, "it died");
    assert_eq!((tracker.counters().born, tracker.counters().died), (1, 1));
}

#[test]
fn stale_sets_and_broken_detections_are_refused_and_counted() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(6);
    let mut tracker = Tracker::new(TrackConfig::default());
    let mut out = TrackSet::default();
    let truth = Pose2::new(1.0, 1.0, 0.0);
    for k in 0..5 {
        tracker.update(&frame(k, &[truth], &mut rng), in_view, &mut out);
    }
    let before = out.tracks.as_slice()[0];
    tracker.update(&frame(2, &[Pose2::new(3.0, 3.0, 0.0)], &mut rng), in_view, &mut out);
    assert_eq!(tracker.counters().stale, 1);
    assert_eq!(out.tracks.as_slice(), &[before], "a stale set changes nothing");
    let mut broken = frame(5, &[truth], &mut rng);
    let _ = broken.detections.push(Detection { map_pose: Pose2::new(f64::NAN, 0.0, 0.0), ..Default::default() });
    let _ = broken.detections.push(Detection { position_sigma: f32::INFINITY, ..broken.detections.as_slice()[0] });
    tracker.update(&broken, in_view, &mut out);
    assert_eq!(tracker.counters().invalid, 2);
    assert_eq!(tracker.alive(), 1);
    assert!(out.tracks.as_slice()[0].pose.is_finite());
}

#[test]
fn the_defaults_validate_and_bad_values_are_named() {
    assert_eq!(TrackConfig::default().validate(), Ok(()));
    let bad = TrackConfig { gate: f64::NAN, ..Default::default() };
    assert!(bad.validate().unwrap_err().contains("track.gate"));
    let bad = TrackConfig { birth_existence: 0.95, ..Default::default() };
    assert!(bad.validate().is_err());
}

#[test]
fn a_vehicle_behind_a_closer_return_is_not_visible() {
    use swarm_schemas::{PointScan, ScanPoint};
    // A 270° scan at the map origin, 541 beams; a wall 2 m ahead across beams 260–280 (±5°).
    let mut scan = PointScan {
        angle_min: -135f32.to_radians(),
        angle_increment: 0.5f32.to_radians(),
        range_max: 30.0,
        beam_count: 541,
        ..Default::default()
    };
    for beam in 0..541u16 {
        let range = if (260..=280).contains(&beam) { 2.0 } else { 20.0 };
        let _ = scan.points.push(ScanPoint { range, beam, ..Default::default() });
    }
    let radius = 0.45;
    assert_eq!(visibility(&scan, &Pose2::new(5.0, 0.0, 0.0), radius, 100.0), 0.0, "behind the wall");
    assert_eq!(visibility(&scan, &Pose2::new(1.5, 0.0, 0.0), radius, 100.0), 1.0, "before it");
    assert_eq!(visibility(&scan, &Pose2::new(0.0, 5.0, 0.0), radius, 100.0), 1.0, "to the left, in the open");
    assert_eq!(visibility(&scan, &Pose2::new(-5.0, 0.0, 0.0), radius, 100.0), 0.0, "behind the scanner");
    assert_eq!(visibility(&scan, &Pose2::new(40.0, 10.0, 0.0), radius, 100.0), 0.0, "beyond the range");
    assert_eq!(visibility(&scan, &Pose2::new(0.0, 5.0, 0.0), radius, 5.2), 0.0, "not wholly inside the grid");
    let half = visibility(&scan, &Pose2::new(5.0, 0.48, 0.0), radius, 100.0);
    assert!(half > 0.2 && half < 0.8, "half hidden: {half}");
}

fn out_of_view(_: &Pose2) -> f64 {
    0.0
}

#[test]
fn shared_objects_keep_a_vehicle_out_of_view_on_its_track_and_add_those_only_peers_see() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let mut tracker = Tracker::new(TrackConfig::default());
    let mut out = TrackSet::default();
    let ego = Pose2::new(0.0, 0.0, 0.0);
    let at = |k: i64| Pose2::new(3.0 + 0.04 * k as f64, 1.0, 0.0); // 1 m/s along x
    for k in 0..50 {
        tracker.update(&frame(k, &[at(k)], &mut rng), in_view, &mut out);
    }
    let own_id = out.tracks.as_slice()[0].id;
    // It leaves the ego's view for 10 s; peer 4 keeps reporting it, and a second vehicle at 20 m
    // only the peer sees, and the ego itself.
    for k in 50..300 {
        tracker.update(&frame(k, &[], &mut rng), out_of_view, &mut out);
        if k % 5 == 0 {
            let stamp = 1_000_000_000 + k * PERIOD_NS - 30_000_000;
            let mut covariance = [0.0; 16];
            for (i, v) in [(0, 0.0004), (5, 0.0004), (10, 0.0004), (15, 0.0004)] {
                covariance[i] = v;
            }
            let seen = |id: u32, p: Pose2, vx: f64| Track {
                id,
                pose: p,
                velocity_x: vx,
                covariance,
                existence: 0.99,
                heading_resolved: 1,
                ..Default::default()
            };
            let late = at(k).compose(&Pose2::new(-0.03, 0.0, 0.0));
            let list =
                [seen(11, late, 1.0), seen(12, Pose2::new(20.0, 5.0, 1.0), 0.0), seen(13, Pose2::new(0.05, 0.0, 0.0), 0.0)];
            tracker.fuse_shared(4, stamp, &list, &ego, 0.7, &mut out);
        }
    }
    let tracks = out.tracks.as_slice();
    let own = tracks.iter().find(|t| t.id == own_id).expect("the vehicle out of view kept its track");
    assert_eq!(own.known_from, 4);
    assert!((own.pose.x - at(299).x).abs() < 0.1, "{own:?}");
    let only_peer = tracks.iter().find(|t| (t.pose.x - 20.0).abs() < 0.2).expect("the vehicle only the peer sees");
    assert_eq!(only_peer.known_from, 4);
    assert!(!tracks.iter().any(|t| t.pose.x.hypot(t.pose.y) < 0.5), "the ego is not a track of its own");
    let c = tracker.counters();
    assert_eq!((c.shared_born, c.shared_ego, c.shared_refused), (1, 50, 0));
    assert_eq!(c.shared_fused, 50 + 49);
}

#[test]
fn the_same_information_shared_back_does_not_shrink_a_track() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(8);
    let mut tracker = Tracker::new(TrackConfig::default());
    let mut out = TrackSet::default();
    for k in 0..30 {
        tracker.update(&frame(k, &[Pose2::new(4.0, 0.0, 0.0)], &mut rng), in_view, &mut out);
    }
    let before = out.tracks.as_slice()[0];
    // A peer that fused our own track sends it back: covariance intersection keeps it about as
    // it was (a Kalman update would halve its variance; it shrinks by a few per cent, each model
    // meeting the two models' mixture).
    let echo = Track { id: 99, known_from: NOT_SHARED, ..before };
    tracker.fuse_shared(2, out.header.stamp.ns, &[echo], &Pose2::new(-5.0, 0.0, 0.0), 0.7, &mut out);
    let after = out.tracks.as_slice()[0];
    assert_eq!(after.id, before.id);
    assert!(after.covariance[0] >= 0.9 * before.covariance[0], "{} → {}", before.covariance[0], after.covariance[0]);
    assert!((after.pose.x - before.pose.x).abs() < 1e-4);
    // A list with a NaN, an absurd speed or a repeated id changes nothing and is counted.
    let mut nan = before;
    nan.velocity_y = f64::NAN;
    let fast = Track { velocity_x: 50.0, ..before };
    for bad in [vec![nan], vec![fast], vec![before, before]] {
        tracker.fuse_shared(2, 0, &bad, &Pose2::default(), 0.7, &mut out);
    }
    assert_eq!(tracker.counters().shared_refused, 3);
    assert_eq!(out.tracks.as_slice()[0].covariance, after.covariance);
}

/// A fleet member's own report at frame `k`: the header of a scan it shared.
fn report(vehicle: u32, k: i64, pose: Pose2) -> swarm_schemas::Header {
    swarm_schemas::Header {
        vehicle_id: vehicle,
        stamp: FleetStamp::new(1_000_000_000 + k * PERIOD_NS - 3_000_000, 0),
        vehicle_pose: pose,
        pose_covariance: [1e-6, 0.0, 0.0, 0.0, 1e-6, 0.0, 0.0, 0.0, 1e-5],
        ..Default::default()
    }
}

#[test]
fn a_fleet_member_keeps_its_id_through_a_silence_and_its_detections_carry_it() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let mut tracker = Tracker::new(TrackConfig::default());
    let mut out = TrackSet::default();
    let at = |k: i64| Pose2::new(1.0 + 0.04 * k as f64, 2.0, 0.0);
    // Detected and reporting: one track, labelled with the member, its id in the detections.
    let mut member_id = 0;
    for k in 0..50 {
        let mut set = frame(k, &[at(k)], &mut rng);
        tracker.update(&set, in_view, &mut out);
        tracker.observe_peers([&report(4, k, at(k))], &mut out);
        tracker.label(&mut set);
        assert_eq!(out.tracks.len(), 1, "frame {k}: the detection and the report are one vehicle");
        let t = out.tracks[0];
        assert_eq!((t.vehicle, t.heading_resolved), (4, 1), "frame {k}");
        assert_eq!(set.detections[0].track_id, t.id, "frame {k}");
        member_id = t.id;
    }
    // Neither detected nor reporting for 5 s: the track dies (its σ passes a vehicle length).
    for k in 50..175 {
        tracker.update(&frame(k, &[], &mut rng), |_| 0.0, &mut out);
    }
    assert!(out.tracks.is_empty() && tracker.alive() == 0, "the silent member's track died");
    // Back elsewhere: detected first (a new track), then its report names it: the old id.
    let far = Pose2::new(9.0, 5.0, 1.0);
    let mut set = frame(175, &[far], &mut rng);
    tracker.update(&set, in_view, &mut out);
    tracker.observe_peers([&report(4, 175, far)], &mut out);
    tracker.label(&mut set);
    assert_eq!(out.tracks.len(), 1);
    assert_eq!((out.tracks[0].id, out.tracks[0].vehicle), (member_id, 4), "the member's id again");
    assert_eq!(set.detections[0].track_id, member_id);
    // Another member never detected is a track at once (it says it is there).
    tracker.update(&frame(176, &[far], &mut rng), in_view, &mut out);
    tracker.observe_peers([&report(4, 176, far), &report(5, 176, Pose2::new(3.0, 8.0, 0.0))], &mut out);
    assert_eq!(out.tracks.len(), 2);
    let other = out.tracks.as_slice().iter().find(|t| t.vehicle == 5).expect("member 5 reported");
    assert!(other.id != member_id && other.existence == 1.0);
    assert_eq!(tracker.counters().peer_reports, 50 + 1 + 2);
}

#[test]
fn a_report_not_finite_or_beyond_the_horizon_is_refused_and_counted() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(8);
    let mut tracker = Tracker::new(TrackConfig::default());
    let mut out = TrackSet::default();
    tracker.update(&frame(0, &[], &mut rng), in_view, &mut out);
    let mut bad = report(4, 0, Pose2::new(f64::NAN, 0.0, 0.0));
    tracker.observe_peers([&bad], &mut out);
    bad = report(4, 0, Pose2::new(1.0, 0.0, 0.0));
    bad.pose_covariance[0] = f64::INFINITY;
    tracker.observe_peers([&bad], &mut out);
    // Half a second old: beyond the horizon (moved on, it would be less sure than a detection).
    let mut old = report(4, 0, Pose2::new(1.0, 0.0, 0.0));
    old.stamp.ns -= 500_000_000;
    assert!(TrackConfig::default().report_horizon_s() < 0.5);
    tracker.observe_peers([&old], &mut out);
    let c = tracker.counters();
    assert_eq!((c.peer_invalid, c.peer_stale, c.peer_reports, tracker.alive()), (2, 1, 0, 0));
}

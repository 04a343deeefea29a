use super::*;
use swarm_schemas::ros2::{self as ros, RosString};
use swarm_schemas::Header;

fn cdr<T: Serialize>(value: &T) -> Vec<u8> {
    cdr_encoding::to_vec::<T, byteorder::LittleEndian>(value).unwrap()
}

fn from_cdr<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> Result<T, String> {
    cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(bytes).map(|(v, _)| v).map_err(|e| e.to_string())
}

fn scan(n: usize) -> LaserScan {
    let mut s = LaserScan {
        header: Header {
            vehicle_id: 3,
            sensor_id: 1,
            stamp: FleetStamp::new(1_766_000_000_123_456_789, 2_000_000),
            sensor_mount: Pose2::new(0.3, 0.0, 0.1),
            vehicle_pose: Pose2::new(4.0, 5.0, 1.0),
            pose_covariance: [0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.001],
            localisation: LocalisationState::Tracking as u8,
            ..Default::default()
        },
        angle_min: -2.356,
        angle_increment: 0.0087,
        time_increment: 5.5e-5,
        scan_time: 0.04,
        range_min: 0.1,
        range_max: 30.0,
        ..Default::default()
    };
    for i in 0..n {
        s.ranges.push(1.0 + i as f32 * 0.01).unwrap();
    }
    s
}

#[test]
fn a_header_is_the_cdr_a_ros_2_node_writes() {
    let h = ros::Header { stamp: ros::Time { sec: 7, nanosec: 5 }, frame_id: RosString::new("v3").unwrap() };
    // sec, nanosec, then the string: length with its NUL, bytes, NUL.
    assert_eq!(cdr(&h), [7, 0, 0, 0, 5, 0, 0, 0, 3, 0, 0, 0, b'v', b'3', 0]);
    assert_eq!(from_cdr::<ros::Header>(&cdr(&h)).unwrap(), h);
}

#[test]
fn a_scan_goes_out_and_comes_back_beam_for_beam() {
    let s = scan(541);
    let mut out = ros::LaserScan::default();
    scan_out(&s, &mut out);
    assert_eq!(out.header.frame_id.as_str(), "v3/s1");
    assert_eq!(out.header.stamp, ros::Time { sec: 1_766_000_000, nanosec: 123_456_789 });
    assert!((out.angle_max - (s.angle_min + 540.0 * s.angle_increment)).abs() < 1e-6);
    let back: ros::LaserScan = from_cdr(&cdr(&out)).unwrap();
    assert_eq!(back, out);
    let mut again = LaserScan::default();
    scan_in(&back, s.header.stamp, &mut again).unwrap();
    assert_eq!(again.ranges.as_slice(), s.ranges.as_slice());
    assert_eq!((again.angle_min, again.angle_increment, again.range_max), (s.angle_min, s.angle_increment, s.range_max));
}

#[test]
fn a_sequence_or_string_beyond_the_capacity_is_refused_not_cut() {
    #[derive(Serialize)]
    struct Wide {
        header: ros::Header,
        numbers: [f32; 7],
        ranges: Vec<f32>,
        intensities: Vec<f32>,
    }
    let wide = |beams: usize| Wide { header: ros::Header::default(), numbers: [0.0; 7], ranges: vec![1.0; beams], intensities: vec![] };
    assert!(from_cdr::<ros::LaserScan>(&cdr(&wide(MAX_BEAMS))).is_ok());
    assert!(from_cdr::<ros::LaserScan>(&cdr(&wide(MAX_BEAMS + 1))).is_err());
    let long = "x".repeat(ros::MAX_ROS_STRING + 1);
    #[derive(Serialize)]
    struct H {
        sec: i32,
        nanosec: u32,
        frame_id: String,
    }
    assert!(from_cdr::<ros::Header>(&cdr(&H { sec: 0, nanosec: 0, frame_id: long })).is_err());
    // Truncated: every prefix of a scan fails to decode, none panics.
    let bytes = cdr(&wide(10));
    for cut in 0..bytes.len() {
        assert!(from_cdr::<ros::LaserScan>(&bytes[..cut]).is_err(), "{cut} bytes");
    }
}

#[test]
fn planar_covariances_take_the_x_y_yaw_places_of_ros_s_six_by_six() {
    let c = [1.0, 2.0, 3.0, 2.0, 4.0, 5.0, 3.0, 5.0, 6.0];
    let six = covariance6(&c);
    assert_eq!((six.0[0], six.0[1], six.0[5], six.0[7], six.0[11], six.0[35]), (1.0, 2.0, 3.0, 4.0, 5.0, 6.0));
    assert_eq!(six.0[14], 0.0); // z
    assert_eq!(covariance3(&six), c);
    assert_eq!(from_cdr::<ros::Covariance6>(&cdr(&six)).unwrap(), six);
    assert_eq!(cdr(&six).len(), 36 * 8); // a fixed array has no length
}

#[test]
fn a_yaw_survives_the_quaternion() {
    for yaw in [-3.1, -1.0, 0.0, 0.5, 3.1] {
        assert!((ros::Quaternion::from_yaw(yaw).yaw() - yaw).abs() < 1e-12);
    }
}

#[test]
fn stamps_from_the_past_the_future_or_no_clock_are_refused_by_reason() {
    let s = Ros2Settings::default();
    let now = 1_766_000_000_000_000_000;
    let t = |ns: i64| ros::Time::from_ns(ns);
    assert_eq!(check_stamp(&t(now - 10_000_000), now, &s), Ok(now - 10_000_000));
    assert_eq!(check_stamp(&t(now - 600_000_000), now, &s), Err(Rejection::Stale));
    assert_eq!(check_stamp(&t(now + 5_900_000), now, &s), Ok(now + 5_900_000));
    assert_eq!(check_stamp(&t(now + 6_100_000), now, &s), Err(Rejection::Future));
    // Decades old: a driver on a clock that never synchronised.
    assert_eq!(check_stamp(&ros::Time { sec: 10, nanosec: 0 }, now, &s), Err(Rejection::Stale));
    assert_eq!(check_stamp(&ros::Time { sec: 1_766_000_000, nanosec: 1_000_000_000 }, now, &s), Err(Rejection::BadStamp));
    let bound = incoming_bound(&FleetStamp::new(now, 2_000_000), &s);
    assert_eq!(bound.error_bound_ns, 3_000_000);
    assert_eq!(incoming_bound(&FleetStamp::new(now, FleetStamp::UNSYNCHRONISED), &s).error_bound_ns, FleetStamp::UNSYNCHRONISED);
}

#[test]
fn a_scan_that_describes_no_scan_is_refused_and_nan_beams_pass_as_beams() {
    let mut good = ros::LaserScan::default();
    scan_out(&scan(541), &mut good);
    let stamp = FleetStamp::new(1, 1);
    let mut out = LaserScan::default();
    let refused = |change: &dyn Fn(&mut ros::LaserScan)| {
        let mut m = good;
        change(&mut m);
        scan_in(&m, stamp, &mut LaserScan::default()).unwrap_err()
    };
    assert_eq!(refused(&|m| m.angle_increment = 0.0), Rejection::Geometry);
    assert_eq!(refused(&|m| m.angle_min = f32::NAN), Rejection::Geometry);
    assert_eq!(refused(&|m| m.range_max = m.range_min), Rejection::Geometry);
    assert_eq!(refused(&|m| m.angle_max += 0.1), Rejection::Geometry);
    assert_eq!(refused(&|m| m.intensities.copy_from_slice(&[1.0; 3]).unwrap()), Rejection::Geometry);
    assert_eq!(refused(&|m| m.ranges.clear()), Rejection::Geometry);
    assert_eq!(refused(&|m| m.ranges.copy_from_slice(&[f32::NAN; 541]).unwrap()), Rejection::NoValidBeam);
    let mut some_nan = good;
    let mut ranges = [2.0f32; 541];
    ranges[..100].fill(f32::NAN);
    ranges[100] = f32::INFINITY;
    some_nan.ranges.copy_from_slice(&ranges).unwrap();
    scan_in(&some_nan, stamp, &mut out).unwrap();
    assert_eq!(out.ranges.len(), 541);
    assert!(out.ranges.as_slice()[0].is_nan());
}

#[test]
fn odometry_increments_come_from_the_motion_and_go_forward_only() {
    let mut odom = OdometryIn::default();
    let alphas = Ros2Settings::default().odometry_alphas;
    let msg = |x: f64, yaw: f64| ros::Odometry {
        pose: ros::PoseWithCovariance {
            pose: ros::Pose { position: ros::Point { x, y: 0.0, z: 0.0 }, orientation: ros::Quaternion::from_yaw(yaw) },
            ..Default::default()
        },
        ..Default::default()
    };
    let first = odom.accept(&msg(0.0, 0.0), 3, FleetStamp::new(1_000, 1), &alphas).unwrap();
    assert_eq!((first.sequence, first.increment_covariance), (1, [0.0; 9]));
    let second = odom.accept(&msg(1.0, 0.0), 3, FleetStamp::new(2_000, 1), &alphas).unwrap();
    assert!((second.increment_covariance[0] - 2.5e-5).abs() < 1e-12); // (5 mm)² after a metre
    assert!((second.increment_covariance[8] - 3e-6).abs() < 1e-12);
    assert_eq!(odom.accept(&msg(2.0, 0.0), 3, FleetStamp::new(2_000, 1), &alphas).unwrap_err(), Rejection::OutOfOrder);
    assert_eq!(odom.accept(&msg(f64::NAN, 0.0), 3, FleetStamp::new(3_000, 1), &alphas).unwrap_err(), Rejection::NotFinite);
    let mut with_twist_covariance = msg(1.5, 0.0);
    with_twist_covariance.twist.covariance = covariance6(&[0.04, 0.0, 0.0, 0.0, 0.04, 0.0, 0.0, 0.0, 0.01]);
    let third = odom.accept(&with_twist_covariance, 3, FleetStamp::new(500_002_000, 1), &alphas).unwrap();
    assert!((third.increment_covariance[0] - 0.04 * 0.25).abs() < 1e-9); // σ_v² · dt², dt = 0.5 s
}

#[test]
fn a_localiser_pose_becomes_the_vehicle_s_external_pose() {
    let mut m = ros::PoseWithCovarianceStamped::default();
    m.pose.pose = pose(&Pose2::new(2.0, 3.0, 0.7));
    m.pose.covariance = covariance6(&[0.01, 0.0, 0.0, 0.0, 0.02, 0.0, 0.0, 0.0, 0.003]);
    let p = pose_in(&m, 3, FleetStamp::new(5, 1)).unwrap();
    assert_eq!((p.vehicle_id, p.source, p.state), (3, PoseSource::External as u8, LocalisationState::Tracking as u8));
    assert!((p.pose.theta - 0.7).abs() < 1e-12 && p.covariance[4] == 0.02);
    m.pose.covariance.0[0] = f64::NAN;
    assert_eq!(pose_in(&m, 3, FleetStamp::new(5, 1)).unwrap_err(), Rejection::NotFinite);
    let back = pose_out(&p);
    assert_eq!(back.header.frame_id.as_str(), "map");
}

#[test]
fn tf_places_the_vehicle_in_the_map_and_the_sensor_on_the_vehicle() {
    let mut tf = ros::TfMessage::default();
    tf_of_scan(&scan(10), &mut tf);
    let t = tf.transforms.as_slice();
    assert_eq!(t.len(), 2);
    assert_eq!((t[0].header.frame_id.as_str(), t[0].child_frame_id.as_str()), ("map", "v3"));
    assert_eq!((t[1].header.frame_id.as_str(), t[1].child_frame_id.as_str()), ("v3", "v3/s1"));
    assert_eq!(t[1].transform.translation.x, 0.3);
    let mut lost = scan(10);
    lost.header.localisation = LocalisationState::Lost as u8;
    tf_of_scan(&lost, &mut tf);
    assert_eq!(tf.transforms.len(), 1); // no map → vehicle from a pose that must not be used
}

#[test]
fn settings_a_bridge_cannot_run_with_are_refused_with_their_key() {
    let ok: Ros2Settings = toml::from_str("scans = [{ topic = \"/scan\", sensor = 0 }]\nodometry = \"/odom\"").unwrap();
    ok.validate().unwrap();
    for (text, says) in [
        ("domain_id = 233", "domain_id"),
        ("namespace = \"swarm\"", "namespace"),
        ("node_name = \"a/b\"", "node_name"),
        ("odometry = \"/odom/\"", "/odom/"),
        ("max_age_s = -1", "max_age_s"),
        ("scans = [{ topic = \"/a\", sensor = 0 }, { topic = \"/b\", sensor = 0 }]", "twice"),
    ] {
        let s: Ros2Settings = toml::from_str(text).unwrap();
        let e = s.validate().unwrap_err();
        assert!(e.contains(says), "{text}: {e}");
    }
    assert_eq!(ok.discovery_range, crate::DiscoveryRange::Subnet); // ROS 2's default
    let local: Ros2Settings = toml::from_str("discovery_range = \"localhost\"").unwrap();
    assert_eq!(local.discovery_range, crate::DiscoveryRange::Localhost);
    let e = toml::from_str::<Ros2Settings>("discovery_range = \"lan\"").unwrap_err().to_string();
    assert!(e.contains("subnet") && e.contains("localhost"), "{e}");
    assert_eq!(Ros2Settings::split_topic("/a/b/scan"), ("/a/b".into(), "scan".into()));
    assert_eq!(Ros2Settings::split_topic("scan"), ("/".into(), "scan".into()));
}

#[test]
fn frame_ids_are_formatted_in_place() {
    assert_eq!(frame(format_args!("v{}/s{}", 12, 3)).as_str(), "v12/s3");
    assert_eq!(frame(format_args!("{}", "x".repeat(65))).as_str(), "");
}

#[test]
fn tracks_become_a_cleared_box_and_label_each_for_rviz() {
    let mut set = TrackSet::default();
    for (id, vehicle, loaded) in [(4, 2, 0), (9, swarm_schemas::UNKNOWN_VEHICLE, 1)] {
        set.tracks
            .push(swarm_schemas::Track { id, vehicle, loaded, pose: Pose2::new(1.0, 2.0, 0.5), existence: 1.0, ..Default::default() })
            .unwrap();
    }
    let mut m = ros::MarkerArray::default();
    markers_out(&set, [[0.7, 0.5], [0.9, 0.6]], Some(9), &mut m);
    let markers = m.markers.as_slice();
    assert_eq!(markers.len(), 5);
    assert_eq!((markers[0].action, markers[0].ns.as_str()), (3, "tracks"));
    assert_eq!((markers[1].r#type, markers[1].id, markers[1].scale.x), (1, 4, 0.7));
    assert_eq!(markers[2].text.as_str(), "v2 #4");
    assert_eq!((markers[3].scale.x, markers[3].color.r), (0.9, 0.9)); // loaded, warned
    assert_eq!(markers[4].text.as_str(), "#9");
    let back: ros::MarkerArray = from_cdr(&cdr(&m)).unwrap();
    assert_eq!(back, m);
}

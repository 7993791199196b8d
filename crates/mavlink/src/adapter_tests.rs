//! Tests of the MAVLink ↔ core adapter: frame conventions, units, validation.

#![allow(deprecated)]

use super::*;
use approx::assert_relative_eq;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn odometry_msg() -> ODOMETRY_DATA {
    let mut cov = [0.0f32; 21];
    cov[0] = f32::NAN;
    let mut vel_cov = [0.0f32; 21];
    vel_cov[0] = f32::NAN;
    ODOMETRY_DATA {
        time_usec: 2_500_000,
        x: 1.0,
        y: 2.0,
        z: -3.0,
        q: [1.0, 0.0, 0.0, 0.0],
        pose_covariance: cov,
        velocity_covariance: vel_cov,
        frame_id: MavFrame::MAV_FRAME_LOCAL_FRD,
        child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        reset_counter: 2,
        estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_VIO,
        quality: 80,
        ..Default::default()
    }
}

/// Quaternion (w, x, y, z) of a NED yaw.
fn q_yaw_ned(yaw_rad: f32) -> [f32; 4] {
    [(yaw_rad / 2.0).cos(), 0.0, 0.0, (yaw_rad / 2.0).sin()]
}

#[test]
fn odometry_ned_frd_becomes_enu_flu() {
    let s = odometry_from_mavlink(&odometry_msg()).unwrap();
    assert_eq!(s.time_s, 2.5);
    // 1 m north, 2 m east, 3 m up.
    assert_relative_eq!(s.p_world_m, Vector3::new(2.0, 1.0, 3.0));
    // Facing north is yaw +90° in ENU.
    assert_relative_eq!(s.yaw_rad(), FRAC_PI_2, epsilon = 1e-6);
    assert_eq!(s.pose_covariance, None);
    assert_eq!(
        (s.reset_counter, s.quality),
        (2, OdometryQuality::Percent(80))
    );

    // Facing east (NED yaw 90°) is ENU yaw 0; forward and right speeds map to +x and −y.
    let mut m = odometry_msg();
    m.q = q_yaw_ned(std::f32::consts::FRAC_PI_2);
    m.vx = 1.5;
    m.vy = 0.5;
    m.vz = -0.25; // climbing
    m.yawspeed = 0.1; // turning right
    let s = odometry_from_mavlink(&m).unwrap();
    assert_relative_eq!(s.yaw_rad(), 0.0, epsilon = 1e-6);
    assert_relative_eq!(s.v_body_mps, Vector3::new(1.5, -0.5, 0.25), epsilon = 1e-6);
    assert_relative_eq!(
        s.omega_body_radps,
        Vector3::new(0.0, 0.0, -0.1),
        epsilon = 1e-6
    );
    // The body's left axis points north when facing east.
    let left = s.r_world_body * Vector3::y();
    assert_relative_eq!(left, Vector3::new(0.0, 1.0, 0.0), epsilon = 1e-6);
}

#[test]
fn odometry_covariance_is_rotated_into_enu() {
    let mut m = odometry_msg();
    // var(north) 4, var(east) 1, var(down) 9, cov(north, down) 0.5, var(yaw) 0.01.
    let mut cov = [0.0f32; 21];
    cov[0] = 4.0; // (0,0)
    cov[2] = 0.5; // (0,2)
    cov[6] = 1.0; // (1,1)
    cov[11] = 9.0; // (2,2)
    cov[15] = 0.02; // (3,3)
    cov[18] = 0.03; // (4,4)
    cov[20] = 0.01; // (5,5)
    m.pose_covariance = cov;
    let c = odometry_from_mavlink(&m).unwrap().pose_covariance.unwrap();
    assert_relative_eq!(c[(0, 0)], 1.0); // east
    assert_relative_eq!(c[(1, 1)], 4.0); // north
    assert_relative_eq!(c[(2, 2)], 9.0); // up
    assert_relative_eq!(c[(1, 2)], -0.5); // north-up = −(north-down)
    assert_relative_eq!(c[(2, 1)], -0.5);
    // Attitude errors are rotation vectors about world axes: about east is NED's pitch axis.
    assert_relative_eq!(c[(3, 3)], 0.03, epsilon = 1e-9);
    assert_relative_eq!(c[(4, 4)], 0.02, epsilon = 1e-9);
    assert_relative_eq!(c[(5, 5)], 0.01, epsilon = 1e-9);
    m.pose_covariance[7] = f32::NAN;
    let err = odometry_from_mavlink(&m).unwrap_err();
    assert!(
        err.to_string().contains("ODOMETRY.pose_covariance = NaN"),
        "{err}"
    );
    m.pose_covariance[7] = 0.0;
    m.pose_covariance[6] = -1.0;
    let err = odometry_from_mavlink(&m).unwrap_err().to_string();
    assert!(err.contains("ODOMETRY.pose_covariance = -1"), "{err}");
}

#[test]
fn odometry_round_trips_through_the_encoder() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for _ in 0..50 {
        let r = Rotation3::from_euler_angles(
            rng.random_range(-0.5..0.5),
            rng.random_range(-0.5..0.5),
            rng.random_range(-PI..PI),
        );
        let a = Matrix6::from_fn(|_, _| rng.random_range(-1.0..1.0));
        let cov = a * a.transpose() + Matrix6::identity() * 0.1;
        let s = OdometrySample {
            time_s: 12.345_678,
            p_world_m: Vector3::new(
                rng.random_range(-50.0..50.0),
                rng.random_range(-50.0..50.0),
                10.0,
            ),
            r_world_body: r,
            v_body_mps: Vector3::new(1.0, -0.5, 0.2),
            omega_body_radps: Vector3::new(0.01, 0.02, -0.3),
            pose_covariance: Some(cov),
            reset_counter: 9,
            quality: OdometryQuality::Percent(55),
        };
        let msg = odometry_to_mavlink(&s).unwrap();
        let Some(MavMessage::ODOMETRY(o)) = msg.as_standard() else {
            panic!("{msg:?}")
        };
        assert_eq!(
            (o.frame_id, o.child_frame_id),
            (MavFrame::MAV_FRAME_LOCAL_NED, MavFrame::MAV_FRAME_BODY_FRD)
        );
        let back = odometry_from_mavlink(o).unwrap();
        // The same numbers labelled LOCAL_FRD (ArduPilot's label) read the same.
        let mut frd = o.clone();
        frd.frame_id = MavFrame::MAV_FRAME_LOCAL_FRD;
        assert_eq!(odometry_from_mavlink(&frd).unwrap(), back);
        assert_relative_eq!(back.time_s, s.time_s, epsilon = 1e-6);
        assert_relative_eq!(back.p_world_m, s.p_world_m, epsilon = 1e-4);
        assert_relative_eq!(
            back.r_world_body.matrix(),
            s.r_world_body.matrix(),
            epsilon = 1e-6
        );
        assert_relative_eq!(back.v_body_mps, s.v_body_mps, epsilon = 1e-6);
        assert_relative_eq!(back.omega_body_radps, s.omega_body_radps, epsilon = 1e-6);
        assert_relative_eq!(back.pose_covariance.unwrap(), cov, epsilon = 1e-5);
        assert_eq!(
            (back.reset_counter, back.quality),
            (9, OdometryQuality::Percent(55))
        );
    }
}

#[test]
fn bad_odometry_names_the_field_and_value() {
    let mut m = odometry_msg();
    m.x = f32::NAN;
    assert!(matches!(
        odometry_from_mavlink(&m),
        Err(AdapterError::NotFinite {
            field: "ODOMETRY.x",
            ..
        })
    ));
    let mut m = odometry_msg();
    m.quality = 101;
    let e = odometry_from_mavlink(&m).unwrap_err();
    assert_eq!(e.to_string(), "ODOMETRY.quality = 101 is outside [-1, 100]");
    let mut m = odometry_msg();
    m.q = [0.5, 0.0, 0.0, 0.0];
    assert!(
        odometry_from_mavlink(&m)
            .unwrap_err()
            .to_string()
            .contains("ODOMETRY.q (norm) = 0.5")
    );
    let mut m = odometry_msg();
    m.frame_id = MavFrame::MAV_FRAME_LOCAL_ENU;
    let e = odometry_from_mavlink(&m).unwrap_err().to_string();
    assert!(e.contains("ODOMETRY.frame_id = MAV_FRAME_LOCAL_ENU"), "{e}");
    let mut m = odometry_msg();
    m.quality = -1;
    assert_eq!(
        odometry_from_mavlink(&m).unwrap().quality,
        OdometryQuality::Failed
    );
}

fn observation_msg() -> LANDMARK_OBSERVATION_DATA {
    LANDMARK_OBSERVATION_DATA {
        time_usec: 1_000_000,
        track_id: 42,
        camera_id: 1,
        frame: LandmarkObservationFrame::LANDMARK_OBSERVATION_FRAME_CAMERA_FRD,
        range: 12.0,
        azimuth: 0.3,
        elevation: -0.1,
        covariance: [0.25, 0.01, 0.002, 1e-3, 0.0004, 2e-3],
        x: f32::NAN,
        y: f32::NAN,
        z: f32::NAN,
        quality: 70,
    }
}

#[test]
fn detection_flips_azimuth_and_point_into_flu() {
    let d = detection_from_mavlink(&observation_msg()).unwrap();
    assert_eq!(
        (d.track_id, d.camera_id, d.frame),
        (42, 1, DetectionFrame::Camera)
    );
    assert_relative_eq!(d.range_m.unwrap(), 12.0);
    // 0.3 rad to the right is −0.3 rad (positive left) in FLU; elevation is unchanged.
    assert_relative_eq!(d.azimuth_rad, -0.3, epsilon = 1e-7);
    assert_relative_eq!(d.elevation_rad, -0.1, epsilon = 1e-7);
    let c = d.covariance.unwrap();
    assert_relative_eq!(c[(0, 1)], -0.01, epsilon = 1e-9);
    assert_relative_eq!(c[(1, 2)], -0.0004, epsilon = 1e-9);
    assert_relative_eq!(c[(0, 2)], 0.002, epsilon = 1e-9);
    assert_eq!(d.p_frame_m, None);
    assert_eq!(d.quality_percent, Some(70));

    // A point and its bearing agree in both conventions.
    let p_frd = Vector3::new(10.0f32, 2.0, -1.0); // ahead, right, above
    let mut m = observation_msg();
    m.azimuth = p_frd.y.atan2(p_frd.x);
    m.elevation = (-p_frd.z).atan2(p_frd.x.hypot(p_frd.y));
    m.range = p_frd.norm();
    (m.x, m.y, m.z) = (p_frd.x, p_frd.y, p_frd.z);
    let d = detection_from_mavlink(&m).unwrap();
    let p = d.p_frame_m.unwrap();
    assert_relative_eq!(p, Vector3::new(10.0, -2.0, 1.0), epsilon = 1e-6);
    assert_relative_eq!(d.azimuth_rad, p.y.atan2(p.x), epsilon = 1e-6);
    assert_relative_eq!(d.elevation_rad, p.z.atan2(p.x.hypot(p.y)), epsilon = 1e-6);
}

#[test]
fn detection_round_trips_and_bearing_only_is_allowed() {
    let d = detection_from_mavlink(&observation_msg()).unwrap();
    let msg = detection_to_mavlink(&d).unwrap();
    let back = detection_from_mavlink(msg.as_landmark_observation().unwrap()).unwrap();
    assert_relative_eq!(back.azimuth_rad, d.azimuth_rad, epsilon = 1e-7);
    assert_relative_eq!(
        back.covariance.unwrap(),
        d.covariance.unwrap(),
        epsilon = 1e-9
    );
    assert_eq!((back.track_id, back.time_s), (42, 1.0));

    let mut m = observation_msg();
    m.range = f32::NAN;
    m.covariance[0] = f32::NAN;
    m.quality = 0;
    let d = detection_from_mavlink(&m).unwrap();
    assert_eq!(
        (d.range_m, d.covariance, d.quality_percent),
        (None, None, None)
    );
    let wire = detection_to_mavlink(&d).unwrap();
    let w = wire.as_landmark_observation().unwrap();
    assert!(w.range.is_nan() && w.covariance[0].is_nan() && w.x.is_nan());
}

#[test]
fn bad_detections_name_the_field_and_value() {
    let mut m = observation_msg();
    m.range = -1.0;
    assert_eq!(
        detection_from_mavlink(&m).unwrap_err().to_string(),
        format!(
            "LANDMARK_OBSERVATION.range = -1 is outside [0, {}]",
            f64::MAX
        )
    );
    let mut m = observation_msg();
    m.azimuth = 4.0;
    assert!(
        detection_from_mavlink(&m)
            .unwrap_err()
            .to_string()
            .starts_with("LANDMARK_OBSERVATION.azimuth = 4 ")
    );
    let mut m = observation_msg();
    m.elevation = f32::INFINITY;
    assert!(matches!(
        detection_from_mavlink(&m),
        Err(AdapterError::NotFinite {
            field: "LANDMARK_OBSERVATION.elevation",
            ..
        })
    ));
    let mut m = observation_msg();
    (m.x, m.y) = (1.0, 2.0); // z still NaN: a partial point
    assert!(matches!(
        detection_from_mavlink(&m),
        Err(AdapterError::NotFinite {
            field: "LANDMARK_OBSERVATION.z",
            ..
        })
    ));
    let mut m = observation_msg();
    m.quality = 200;
    assert!(
        detection_from_mavlink(&m)
            .unwrap_err()
            .to_string()
            .contains("quality = 200")
    );
    let mut d = detection_from_mavlink(&observation_msg()).unwrap();
    d.time_s = f64::NAN;
    assert!(matches!(
        detection_to_mavlink(&d),
        Err(AdapterError::NotFinite {
            field: "Detection.time_s",
            ..
        })
    ));
}

fn zurich() -> GeodeticOrigin {
    GeodeticOrigin::from_deg_e7(473_977_420, 85_455_940, 488_000).unwrap()
}

/// Great-circle distance on a sphere of the mean Earth radius: an independent check.
fn haversine_m(lat1: f64, lon1: f64, lat2: f64, lon2: f64) -> f64 {
    let (p1, p2) = (lat1.to_radians(), lat2.to_radians());
    let dp = p2 - p1;
    let dl = (lon2 - lon1).to_radians();
    let a = (dp / 2.0).sin().powi(2) + p1.cos() * p2.cos() * (dl / 2.0).sin().powi(2);
    2.0 * 6_371_008.8 * a.sqrt().asin()
}

#[test]
fn tangent_plane_agrees_with_great_circle_distances() {
    let o = zurich();
    let (lat, lon) = o.enu_to_lat_lon_deg_e7(300.0, 400.0).unwrap();
    assert!(
        lat > 473_977_420 && lon > 85_455_940,
        "north-east of the origin"
    );
    let d = haversine_m(
        o.lat_deg,
        o.lon_deg,
        f64::from(lat) * 1e-7,
        f64::from(lon) * 1e-7,
    );
    assert!((d - 500.0).abs() < 1.5, "{d}");
    // 1 km north is about 0.008993° at this latitude (meridian radius ~6.37e6 m).
    let (lat, lon) = o.enu_to_lat_lon_deg_e7(0.0, 1000.0).unwrap();
    assert_eq!(lon, 85_455_940);
    assert!((f64::from(lat - 473_977_420) * 1e-7 - 0.008_993).abs() < 0.000_01);
    // Round trip to within the degE7 quantum (~1.1 cm).
    for (e, n) in [(0.0, 0.0), (-750.0, 1234.5), (2000.0, -3000.0)] {
        let (lat, lon) = o.enu_to_lat_lon_deg_e7(e, n).unwrap();
        let (e2, n2) = o.lat_lon_deg_e7_to_enu(lat, lon).unwrap();
        assert!(
            (e2 - e).abs() < 0.01 && (n2 - n).abs() < 0.012,
            "{e},{n} -> {e2},{n2}"
        );
    }
    assert!(
        GeodeticOrigin::new(95.0, 0.0, 0.0)
            .unwrap_err()
            .to_string()
            .contains("GeodeticOrigin.lat_deg = 95")
    );
    assert!(matches!(
        o.enu_to_lat_lon_deg_e7(f64::NAN, 0.0),
        Err(AdapterError::NotFinite {
            field: "east_m",
            ..
        })
    ));
}

#[test]
fn waypoints_become_global_relative_alt_items_and_back() {
    let o = zurich();
    let wp = Waypoint {
        p_world_m: Vector3::new(30.0, -40.0, 15.0),
        yaw_rad: Some(0.0), // facing east
        hold_s: 2.0,
        acceptance_radius_m: 1.5,
    };
    let item = waypoint_to_mission_item(&wp, 3, &o).unwrap();
    assert_eq!(item.frame, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT);
    assert_eq!(item.command, MavCmd::MAV_CMD_NAV_WAYPOINT);
    assert_eq!(
        (item.seq, item.z, item.param1, item.param2),
        (3, 15.0, 2.0, 1.5)
    );
    assert_relative_eq!(item.param4, 90.0, epsilon = 1e-4); // east is heading 90°
    let back = mission_item_to_waypoint(&item, &o).unwrap();
    assert_relative_eq!(back.p_world_m, wp.p_world_m, epsilon = 0.012);
    assert_relative_eq!(back.yaw_rad.unwrap(), 0.0, epsilon = 1e-6);
    // North-facing is heading 0 and yaw π/2; west wraps to ±π.
    let north = Waypoint {
        yaw_rad: Some(FRAC_PI_2),
        ..wp.clone()
    };
    assert_relative_eq!(
        waypoint_to_mission_item(&north, 0, &o).unwrap().param4,
        0.0,
        epsilon = 1e-4
    );
    let mut item_w = item.clone();
    item_w.param4 = 270.0;
    assert_relative_eq!(
        mission_item_to_waypoint(&item_w, &o)
            .unwrap()
            .yaw_rad
            .unwrap(),
        PI,
        epsilon = 1e-6
    );

    let items = mission_items(
        &[wp.clone(), Waypoint::at(Vector3::new(0.0, 10.0, 5.0))],
        &o,
    )
    .unwrap();
    assert_eq!(items.len(), 3);
    assert_eq!(
        (items[0].seq, items[0].frame),
        (0, MavFrame::MAV_FRAME_GLOBAL_INT)
    );
    assert_eq!(
        (items[0].x, items[0].y, items[0].z),
        (473_977_420, 85_455_940, 488.0)
    );
    assert_eq!(
        mission_item_to_waypoint(&items[0], &o).unwrap().p_world_m,
        Vector3::zeros()
    );
    assert_eq!((items[2].seq, items[2].param4.is_nan()), (2, true));

    let mut land = item.clone();
    land.command = MavCmd::MAV_CMD_NAV_LAND;
    assert!(
        mission_item_to_waypoint(&land, &o)
            .unwrap_err()
            .to_string()
            .contains("MAV_CMD_NAV_LAND")
    );
    let mut local = item;
    local.frame = MavFrame::MAV_FRAME_LOCAL_NED;
    assert!(matches!(
        mission_item_to_waypoint(&local, &o),
        Err(AdapterError::UnsupportedFrame { .. })
    ));
    let bad = Waypoint { hold_s: -1.0, ..wp };
    assert!(
        waypoint_to_mission_item(&bad, 1, &o)
            .unwrap_err()
            .to_string()
            .contains("Waypoint.hold_s = -1")
    );
}

#[test]
fn origin_messages_round_trip_in_integer_units() {
    let o = zurich();
    let set = set_gps_global_origin_message(&o, 1, 5);
    let Some(MavMessage::SET_GPS_GLOBAL_ORIGIN(m)) = set.as_standard() else {
        panic!("{set:?}")
    };
    assert_eq!(
        (m.latitude, m.longitude, m.altitude, m.target_system),
        (473_977_420, 85_455_940, 488_000, 1)
    );
    assert_eq!(origin_from_set_gps_global_origin(m).unwrap(), o);
    let ans = gps_global_origin_message(&o, 5);
    let Some(MavMessage::GPS_GLOBAL_ORIGIN(g)) = ans.as_standard() else {
        panic!("{ans:?}")
    };
    assert_eq!(origin_from_gps_global_origin(g).unwrap(), o);
    let mut bad = m.clone();
    bad.latitude = 950_000_000;
    assert!(
        origin_from_set_gps_global_origin(&bad)
            .unwrap_err()
            .to_string()
            .contains("lat_deg = 95")
    );
}

#[test]
fn waypoint_uploader_sends_home_plus_waypoints() {
    use crate::mission::{MissionServer, MissionServerConfig, Sender, UploadResult};
    let o = zurich();
    let wps = [
        Waypoint::at(Vector3::new(10.0, 0.0, 5.0)),
        Waypoint::at(Vector3::new(10.0, 10.0, 5.0)),
    ];
    let mut up = waypoint_uploader(UploaderConfig::default(), &wps, &o).unwrap();
    let mut server = MissionServer::new(MissionServerConfig::default());
    let mut to_vehicle = up.start(0.0);
    for _ in 0..10 {
        let mut to_gcs = Vec::new();
        for m in to_vehicle.drain(..) {
            to_gcs.extend(server.on_message(Sender::new(255, 190), &m, 0.0));
        }
        for m in to_gcs {
            to_vehicle.extend(up.on_message(Sender::new(1, 1), &m, 0.0));
        }
    }
    assert_eq!(up.result(), Some(&UploadResult::Success));
    let plan = server.plan(MavMissionType::MAV_MISSION_TYPE_MISSION);
    assert_eq!(plan.len(), 3);
    let back = mission_item_to_waypoint(&plan[2], &o).unwrap();
    assert_relative_eq!(back.p_world_m, wps[1].p_world_m, epsilon = 0.012);
}

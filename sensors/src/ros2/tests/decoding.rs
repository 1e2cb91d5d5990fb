//! How a well-formed bag becomes frames: the colour and depth encodings, the camera model
//! (rectified or refused for distortion), depth registered, reprojected or resampled into the
//! colour camera, and poses from the TF tree or an odometry topic.

use super::*;

#[test]
fn a_clean_bag_gives_every_frame_with_its_tf_pose() {
    let (_d, p) = bag("clean", &Spec::default());
    let mut src = Ros2Source::open(&p, Ros2Options::default()).unwrap();
    let plan = src.plan().clone();
    assert_eq!(
        (plan.color.topic.as_str(), plan.depth.topic.as_str()),
        ("/cam/color/image_raw", "/cam/depth/image_raw")
    );
    assert_eq!(
        (plan.info_topic.as_str(), plan.fixed_frame.as_str(), plan.camera_frame.as_str()),
        ("/cam/color/camera_info", "map", CAM)
    );
    assert!(plan.unregistered.is_none());
    let frames = drain(&mut src);
    assert_eq!(frames.len(), 10);
    for (i, (m, c, d)) in frames.iter().enumerate() {
        assert_eq!(m.stamp_ns, T0 + i as u64 * DT);
        assert!(close(m, &expected(i)), "frame {i}: {:?}", m.world_from_camera);
        assert_eq!((m.intrinsics.fx_px, m.intrinsics.cx_px, m.depth_m_per_unit), (5.0, 1.5, 0.001));
        assert_eq!(c, &color_bytes("rgb8", i).0);
        assert_eq!(d[5], (1005 + i) as u16);
    }
    assert_eq!(src.counters().frames, 10);
    assert!(src.truth().is_none(), "no simulation topics, no truth");
}

#[test]
fn colour_and_depth_encodings() {
    // The first pixel's bytes are 0, 3, 6 (and 9).
    for (enc, want) in
        [("bgr8", [6u8, 3, 0]), ("rgba8", [0, 3, 6]), ("bgra8", [6, 3, 0]), ("mono8", [0, 0, 0])]
    {
        let (_d, p) =
            bag("enc", &Spec { color_encoding: enc, depth_encoding: "32FC1", n: 3, ..Spec::default() });
        let frames = drain(&mut Ros2Source::open(&p, Ros2Options::default()).unwrap());
        assert_eq!(frames.len(), 3, "{enc}");
        assert_eq!(frames[0].1[..3], want, "{enc}");
        // 32FC1 metres → millimetres.
        assert_eq!(frames[2].2[5], 1007, "{enc}");
    }
}

#[test]
fn distortion_is_refused_unless_rectified() {
    let (_d, p) = bag("dist", &Spec { distortion: vec![0.1, -0.05, 0.0, 0.0, 0.0], ..Spec::default() });
    let e = open_err(&p, Ros2Options::default());
    assert!(
        e.ends_with(
            "/cam/color/camera_info: distortion \"plumb_bob\" [0.1, -0.05, 0.0, 0.0, 0.0] is not zero; Vigil does not \
             undistort: record rectified images (image_proc's image_rect) and pass --ros2-rectified to use the \
             projection matrix P"
        ),
        "{e}"
    );
    let mut src = Ros2Source::open(&p, Ros2Options { rectified: true, ..Ros2Options::default() }).unwrap();
    assert_eq!(src.plan().intrinsics.fx_px, 6.0, "P, not K");
    assert_eq!(drain(&mut src).len(), 10);
}

#[test]
fn unregistered_depth_needs_an_extrinsic_and_is_then_reprojected() {
    let spec = Spec { depth_frame: "depth_optical", ..Spec::default() };
    let (_d, p) = bag("unreg", &spec);
    let e = open_err(&p, Ros2Options::default());
    assert!(
        e.contains(
            "depth /cam/depth/image_raw is in frame \"depth_optical\", colour /cam/color/image_raw in \"cam_optical\" \
             (not registered), and no extrinsic is available: /tf_static has no chain between the two frames"
        ),
        "{e}"
    );
    let (_d, p) = bag("unreg-ok", &Spec { depth_extrinsic: true, ..spec.clone() });
    let mut src = Ros2Source::open(&p, Ros2Options::default()).unwrap();
    let u = src.plan().unregistered.clone().unwrap();
    assert!((u.color_from_depth.translation.x - 0.05).abs() < 1e-12);
    let frames = drain(&mut src);
    assert_eq!(frames.len(), 10);
    assert!(frames[0].2.iter().any(|&v| v > 0));
    // Without the depth camera's CameraInfo there is nothing to reproject with.
    let (_d, p) = bag("unreg-noinfo", &Spec { depth_extrinsic: true, depth_info: false, ..spec });
    let e = open_err(&p, Ros2Options::default());
    assert!(e.contains("and there is no CameraInfo of the depth camera to resample it with"), "{e}");
}

#[test]
fn depth_of_another_size_is_resampled() {
    let (_d, p) = bag("size", &Spec { depth_size: (2, 2), ..Spec::default() });
    let mut src = Ros2Source::open(&p, Ros2Options::default()).unwrap();
    assert_eq!(src.plan().unregistered.as_ref().map(|u| u.size_px), Some((2, 2)));
    let frames = drain(&mut src);
    assert_eq!(frames.len(), 10);
    assert!(frames[0].2.iter().filter(|&&v| v > 0).count() >= 4);
}

#[test]
fn poses_from_an_odometry_topic() {
    let (_d, p) = bag("odom", &Spec { odometry: true, ..Spec::default() });
    let opts = Ros2Options { pose_topic: Some("/odom".into()), ..Ros2Options::default() };
    let mut src = Ros2Source::open(&p, opts).unwrap();
    assert_eq!(src.plan().fixed_frame, "odom");
    let frames = drain(&mut src);
    assert_eq!(frames.len(), 10);
    for (i, (m, _, _)) in frames.iter().enumerate() {
        assert!(close(m, &(odom_from_base(i) * optical())), "frame {i}");
    }
    let e = open_err(
        &p,
        Ros2Options { pose_topic: Some("/cam/color/camera_info".into()), ..Ros2Options::default() },
    );
    assert!(e.ends_with("pose topic /cam/color/camera_info is sensor_msgs/msg/CameraInfo, not geometry_msgs/msg/PoseStamped or nav_msgs/msg/Odometry"), "{e}");
}

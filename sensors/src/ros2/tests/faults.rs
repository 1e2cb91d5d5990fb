//! What a faulty bag does: refusals at open that name the reason (unknown encodings, no pose,
//! no camera info, bad options), frames skipped and counted (missing TF, stamps out of order,
//! damaged images), a truncated bag read up to the damage, and queues that stay bounded.

use super::*;

#[test]
fn unknown_encodings_are_refused_naming_the_topic() {
    let (_d, p) = bag("yuv", &Spec { color_encoding: "yuv422", ..Spec::default() });
    let e = open_err(&p, Ros2Options::default());
    assert!(
        e.ends_with(
            "bag.mcap: topic /cam/color/image_raw: encoding \"yuv422\" is not supported (colour: rgb8, bgr8, rgba8, bgra8, mono8)"
        ),
        "{e}"
    );
    // A depth topic named explicitly that is not depth.
    let (_d, p) = bag("notdepth", &Spec::default());
    let opts = Ros2Options { depth_topic: Some("/cam/color/image_raw".into()), ..Ros2Options::default() };
    let e = open_err(&p, opts);
    assert!(e.contains("topic /cam/color/image_raw: encoding \"rgb8\" is not depth"), "{e}");
}

#[test]
fn unknown_compressed_format_mid_bag_stops_with_the_topic() {
    let dir = TempDir::new("gif");
    let p = dir.join("bag.mcap");
    let mut b = BagWriter::new(&p);
    b.put(
        "/tf_static",
        msgs::TF_MESSAGE,
        T0,
        &msgs::TfMessage { transforms: vec![tf("map", CAM, T0, &optical())] },
    );
    let mut jpeg = Vec::new();
    jpeg_encoder::Encoder::new(&mut jpeg, 90).encode(&[9u8; 48], 4, 3, jpeg_encoder::ColorType::Rgb).unwrap();
    for i in 0..3u64 {
        let ns = T0 + i * DT;
        b.put("/cam/color/camera_info", msgs::CAMERA_INFO, ns, &info(ns, CAM, (W, H), &[]));
        let c = CompressedImage { header: header(ns, CAM), format: "jpeg".into(), data: Bytes(&jpeg) };
        b.put("/cam/color/image_raw/compressed", msgs::COMPRESSED_IMAGE, ns, &c);
        let (d, step) = depth_bytes("16UC1", (W, H), 0);
        let (enc, data) = if i == 2 { ("8UC3", vec![0u8; 36]) } else { ("16UC1", d) };
        let img = Image {
            header: header(ns, CAM),
            height: H,
            width: W,
            encoding: enc.into(),
            is_bigendian: 0,
            step,
            data: Bytes(&data),
        };
        b.put("/cam/depth/image_raw", msgs::IMAGE, ns, &img);
    }
    b.finish();
    let mut src = Ros2Source::open(&p, Ros2Options::default()).unwrap();
    let l = src.layout();
    let (mut c, mut d) = (vec![0u8; l.color_len()], vec![0u8; l.depth_len()]);
    assert!(src.next_into(&mut c, &mut d).unwrap().is_some());
    assert!(c.iter().all(|&v| v.abs_diff(9) < 8), "JPEG colour {c:?}");
    assert!(src.next_into(&mut c, &mut d).unwrap().is_some());
    let e = src.next_into(&mut c, &mut d).unwrap_err();
    assert!(matches!(e, SourceError::Dataset(_)));
    assert!(
        e.to_string().ends_with(
            "topic /cam/depth/image_raw: encoding \"8UC3\" is not a depth encoding (depth: 16UC1, mono16, 32FC1)"
        ),
        "{e}"
    );
}

#[test]
fn missing_tf_is_counted_and_the_frame_skipped() {
    // A gap in the middle (two frames without /tf) and no /tf for the last frame.
    let (_d, p) = bag("tfgap", &Spec { skip_tf: vec![4, 5, 9], ..Spec::default() });
    // Default: a 100 ms gap is interpolated across (tf2 would too); the end is not.
    let mut src = Ros2Source::open(&p, Ros2Options::default()).unwrap();
    let frames = drain(&mut src);
    assert_eq!(frames.len(), 9);
    assert!(close(&frames[4].0, &expected(4)) || frames[4].0.stamp_ns == T0 + 4 * DT);
    assert_eq!(src.counters().missing_tf, 1);
    let reason = src.counters().first_missing_tf.clone().unwrap();
    assert!(
        reason.starts_with(
            "TF odom -> base_link has no sample at or after 1297000000 ns yet (newest 1264000000 ns)"
        ),
        "{reason}"
    );
    // With a 50 ms gap limit the two frames in the gap are skipped too.
    let opts = Ros2Options { max_tf_gap_s: 0.05, ..Ros2Options::default() };
    let mut src = Ros2Source::open(&p, opts).unwrap();
    let frames = drain(&mut src);
    let stamps: Vec<u64> = frames.iter().map(|f| (f.0.stamp_ns - T0) / DT).collect();
    assert_eq!(stamps, [0, 1, 2, 3, 6, 7, 8]);
    assert_eq!(src.counters().missing_tf, 3);
    let reason = src.counters().first_missing_tf.clone().unwrap();
    assert_eq!(
        reason,
        "TF odom -> base_link has a gap of 0.099 s around 1132000000 ns (at most 0.050 s is interpolated)"
    );
    for (m, _, _) in &frames {
        let i = ((m.stamp_ns - T0) / DT) as usize;
        assert!(close(m, &expected(i)), "frame {i}");
    }
}

#[test]
fn a_bag_without_any_pose_fails_at_open_with_the_reason() {
    let (_d, p) = bag("notf", &Spec { skip_tf: (0..10).collect(), ..Spec::default() });
    let e = open_err(&p, Ros2Options { fixed_frame: Some("odom".into()), ..Ros2Options::default() });
    assert!(
        e.contains(
            "no frames: 0 frames from 41 messages; 10 frames without TF skipped (first: no TF chain from \"odom\" \
             to \"cam_optical\""
        ),
        "{e}"
    );
    // Without a fixed frame named and no map/odom in the tree, the open says so.
    let e = open_err(&p, Ros2Options::default());
    assert!(e.ends_with("the TF tree has neither map nor odom (frames: base_link, cam_optical); name the fixed frame with --ros2-fixed-frame"), "{e}");
}

#[test]
fn out_of_order_stamps_are_skipped_and_counted() {
    let (_d, p) = bag("order", &Spec { backwards: Some(5), ..Spec::default() });
    let mut src = Ros2Source::open(&p, Ros2Options::default()).unwrap();
    let frames = drain(&mut src);
    let stamps: Vec<u64> = frames.iter().map(|f| (f.0.stamp_ns - T0) / DT).collect();
    assert_eq!(stamps, [0, 1, 2, 3, 4, 6, 7, 8, 9]);
    let c = src.counters();
    assert_eq!((c.out_of_order, c.unpaired_depth), (1, 1));
    assert_eq!(
        c.summary(),
        "9 frames from 51 messages; 1 out-of-order images skipped (first: /cam/color/image_raw: stamp \
         1.131000000 s is not after the previous image's 1.132000000 s)"
    );
    assert!(frames.windows(2).all(|w| w[0].0.stamp_ns < w[1].0.stamp_ns));
}

#[test]
fn a_damaged_image_is_skipped_and_counted() {
    let (_d, p) = bag("short", &Spec { short_color: Some(3), ..Spec::default() });
    let mut src = Ros2Source::open(&p, Ros2Options::default()).unwrap();
    assert_eq!(drain(&mut src).len(), 9);
    assert_eq!(src.counters().bad_images, 1);
}

#[test]
fn a_truncated_bag_is_read_up_to_the_damage() {
    let (d, p) = bag("cut", &Spec { n: 40, ..Spec::default() });
    let whole = std::fs::read(&p).unwrap();
    let cut = d.join("cut.mcap");
    std::fs::write(&cut, &whole[..whole.len() * 6 / 10]).unwrap();
    let mut src = Ros2Source::open(&cut, Ros2Options::default()).unwrap();
    let frames = drain(&mut src);
    assert!(frames.len() > 5 && frames.len() < 40, "{} frames", frames.len());
    for (m, _, _) in &frames {
        let i = ((m.stamp_ns - T0) / DT) as usize;
        assert!(close(m, &expected(i)));
    }
    assert!(src.counters().summary().contains("; the bag is damaged, read up to it: after "));
    let t = src.counters().truncated.clone().unwrap();
    assert!(t.starts_with("after ") && t.contains("MCAP file ended in the middle of a record"), "{t}");
    // Cut inside the first chunk: nothing to read at all.
    std::fs::write(&cut, &whole[..200]).unwrap();
    let e = open_err(&cut, Ros2Options::default());
    assert!(
        e.ends_with(
            "cut.mcap: not a readable MCAP file: after 0 messages: MCAP file ended in the middle of a record"
        ),
        "{e}"
    );
    std::fs::write(&cut, b"not a bag at all").unwrap();
    let e = open_err(&cut, Ros2Options::default());
    assert!(e.ends_with("cut.mcap: not a readable MCAP file: Bad magic number"), "{e}");
}

#[test]
fn missing_camera_info_is_refused() {
    let (_d, p) = bag("noinfo", &Spec { camera_info: false, depth_info: false, ..Spec::default() });
    let e = open_err(&p, Ros2Options::default());
    assert!(
        e.ends_with(
            "no sensor_msgs/msg/CameraInfo beside /cam/color/image_raw (looked for one in \"/cam/color\"; CameraInfo \
             topics: none); name it with --ros2-camera-info-topic"
        ),
        "{e}"
    );
}

#[test]
fn queues_stay_bounded_when_tf_never_comes() {
    // 200 frames of 640x480 without TF after the first: every image waits for TF until the
    // byte bound decides it; the source never holds more than the bound.
    let dir = TempDir::new("bound");
    let p = dir.join("bag.mcap");
    let mut b = BagWriter::new(&p);
    let (w, h) = (640u32, 480u32);
    let px = vec![7u8; (w * h * 3) as usize];
    let dp = vec![1u8; (w * h * 2) as usize];
    let statics = msgs::TfMessage { transforms: vec![tf("odom", "base_link", T0, &Isometry3::identity())] };
    b.put("/tf_static", msgs::TF_MESSAGE, T0, &statics);
    for i in 0..200u64 {
        let ns = T0 + i * DT;
        if i == 0 {
            b.put(
                "/tf",
                msgs::TF_MESSAGE,
                ns,
                &msgs::TfMessage { transforms: vec![tf("base_link", CAM, ns, &optical())] },
            );
        }
        let mut ci = info(ns, CAM, (w, h), &[]);
        ci.k = [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0];
        b.put("/cam/color/camera_info", msgs::CAMERA_INFO, ns, &ci);
        let c = Image {
            header: header(ns, CAM),
            height: h,
            width: w,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: w * 3,
            data: Bytes(&px),
        };
        b.put("/cam/color/image_raw", msgs::IMAGE, ns, &c);
        let d = Image {
            header: header(ns, CAM),
            height: h,
            width: w,
            encoding: "16UC1".into(),
            is_bigendian: 0,
            step: w * 2,
            data: Bytes(&dp),
        };
        b.put("/cam/depth/image_raw", msgs::IMAGE, ns, &d);
    }
    b.finish();
    let opts = Ros2Options { max_buffer_bytes: 8 << 20, tf_wait_s: 3600.0, ..Ros2Options::default() };
    let mut src = Ros2Source::open(&p, opts).unwrap();
    let frames = drain(&mut src);
    assert_eq!(frames.len(), 1);
    let c = src.counters();
    assert_eq!(c.missing_tf, 199);
    assert!(c.forced_by_bound > 150, "{c:?}");
}

#[test]
fn options_are_checked() {
    let (_d, p) = bag("opts", &Spec { n: 2, ..Spec::default() });
    let e = open_err(&p, Ros2Options { slop_s: -1.0, ..Ros2Options::default() });
    assert_eq!(e, "invalid ROS 2 bag options: slop -1 s must be between 0 and 3600 s");
    let e = open_err(&p, Ros2Options { max_buffer_bytes: 10, ..Ros2Options::default() });
    assert_eq!(e, "invalid ROS 2 bag options: buffer of 10 bytes is below 1 MiB");
}

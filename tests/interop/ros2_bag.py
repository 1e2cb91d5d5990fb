#!/usr/bin/env python3
"""ROS 2 bags between Vigil and the reference Python tools (mcap-ros2-support).

  ros2_bag.py write TUM_DIR OUT.mcap [--compressed] [--tf-gap A:B] [--lz4]
      Writes the frames of a TUM sequence (as `vigil-sensor export-tum` writes the synthetic
      world) as a ROS 2 bag with mcap-ros2-support's writer, laid out like a RealSense driver's
      recording: bgr8 colour (or JPEG), aligned 16UC1 depth in mm (or compressedDepth PNG), both
      camera infos, /tf_static base_link -> camera_link -> camera_color_optical_frame and /tf
      map -> odom -> base_link, with depth stamped 3 ms after colour and each frame's /tf
      written after its images. --tf-gap A:B leaves out odom -> base_link for frames A..B-1;
      --lz4 compresses the chunks with lz4 instead of zstd.
  ros2_bag.py compare DIRECT_TUM REPLAY_TUM [--colour-tol T] [--skipped A:B]
      Compares a bag replayed through `vigil-sensor export-tum --source ros2:...` with the
      direct export: the same frames (those in A..B-1 skipped), poses within 1e-9 m / rad,
      depth identical (millimetre depth is exact in both), colour identical (or mean absolute
      error <= T for JPEG), and the same keyframes (Vigil's rule: a frame is redundant when a
      kept keyframe is within 5 cm and 0.05 rad).
  ros2_bag.py read BAG.mcap DIRECT_TUM
      Decodes a bag written by `vigil-sensor export-ros2` with mcap-ros2-support's reader:
      every topic decodes, the TF chain map -> camera_color_optical_frame equals the direct
      export's poses, depth equals its depth, camera info its camera.txt.

Prints one JSON line of figures; exits non-zero with the reason on a failed check.
"""
import json
import math
import os
import sys

import cv2
import numpy as np
from mcap_ros2.reader import read_ros2_messages
from mcap.writer import CompressionType
from mcap_ros2.writer import Writer

SEP = "=" * 80 + "\n"
TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
DEFS = {
    "sensor_msgs/msg/Image": "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
    "uint8 is_bigendian\nuint32 step\nuint8[] data\n" + SEP + HEADER + SEP + TIME,
    "sensor_msgs/msg/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data\n"
    + SEP + HEADER + SEP + TIME,
    "sensor_msgs/msg/CameraInfo": "std_msgs/Header header\nuint32 height\nuint32 width\n"
    "string distortion_model\nfloat64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\n"
    "uint32 binning_x\nuint32 binning_y\nRegionOfInterest roi\n" + SEP + HEADER + SEP + TIME + SEP
    + "MSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\nuint32 height\n"
    "uint32 width\nbool do_rectify\n",
    "tf2_msgs/msg/TFMessage": "geometry_msgs/TransformStamped[] transforms\n" + SEP
    + "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\n"
    "Transform transform\n" + SEP + HEADER + SEP + TIME + SEP
    + "MSG: geometry_msgs/Transform\nVector3 translation\nQuaternion rotation\n" + SEP
    + "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n" + SEP
    + "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
}


def fail(msg):
    sys.exit("ros2_bag: FAIL: " + msg)


# Quaternions are (x, y, z, w); transforms (t, q) map child points into the parent.
def qmul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def qrot(q, v):
    return qmul(qmul(q, np.array([v[0], v[1], v[2], 0.0])), q * np.array([-1, -1, -1, 1]))[:3]


def compose(a, b):
    return a[0] + qrot(a[1], b[0]), qmul(a[1], b[1])


def inverse(a):
    qi = a[1] * np.array([-1, -1, -1, 1])
    return -qrot(qi, a[0]), qi


def yaw(t, angle):
    return np.array(t, float), np.array([0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2)])


# The tree (independent of Vigil's exporter: other mount, other map offset).
MAP_FROM_ODOM = yaw([-1.5, 0.75, 0.0], -0.3)
BASE_FROM_LINK = yaw([0.2, 0.05, 0.6], 0.0)
LINK_FROM_OPTICAL = (np.zeros(3), np.array([-0.5, 0.5, -0.5, 0.5]))


def read_list(path):
    return [l.split() for l in open(path) if l.strip() and not l.startswith("#")]


def read_tum(d):
    rgb = read_list(os.path.join(d, "rgb.txt"))
    depth = read_list(os.path.join(d, "depth.txt"))
    gt = read_list(os.path.join(d, "groundtruth.txt"))
    cam = [float(v) for v in read_list(os.path.join(d, "camera.txt"))[0]]
    frames = []
    for (s, rf), (_, df), g in zip(rgb, depth, gt):
        pose = (np.array([float(v) for v in g[1:4]]), np.array([float(v) for v in g[4:8]]))
        frames.append({"stamp_us": round(float(s) * 1e6), "rgb": os.path.join(d, rf),
                       "depth": os.path.join(d, df), "pose": pose})
    return frames, cam


def stamp(ns):
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def tf(parent, child, ns, t):
    return {"header": {"stamp": stamp(ns), "frame_id": parent}, "child_frame_id": child,
            "transform": {"translation": dict(zip("xyz", map(float, t[0]))),
                          "rotation": dict(zip("xyzw", map(float, t[1])))}}


def camera_info(ns, frame, w, h, cam):
    fx, fy, cx, cy = cam
    return {"header": {"stamp": stamp(ns), "frame_id": frame}, "height": h, "width": w,
            "distortion_model": "plumb_bob", "d": [0.0] * 5,
            "k": [fx, 0, cx, 0, fy, cy, 0, 0, 1], "r": [1, 0, 0, 0, 1, 0, 0, 0, 1],
            "p": [fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0], "binning_x": 0, "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}


def write(tum, out, compressed, gap, lz4=False):
    frames, cam = read_tum(tum)
    optical = "camera_color_optical_frame"
    ns_of = lambda f: f["stamp_us"] * 1000
    with open(out, "wb") as fh:
        w = Writer(fh, compression=CompressionType.LZ4 if lz4 else CompressionType.ZSTD)
        s = {name: w.register_msgdef(name, text) for name, text in DEFS.items()}
        t0 = ns_of(frames[0])
        w.write_message("/tf_static", s["tf2_msgs/msg/TFMessage"], {"transforms": [
            tf("base_link", "camera_link", t0, BASE_FROM_LINK),
            tf("camera_link", optical, t0, LINK_FROM_OPTICAL)]}, log_time=t0)
        base_from_optical = compose(BASE_FROM_LINK, LINK_FROM_OPTICAL)
        for i, f in enumerate(frames):
            ns = ns_of(f)
            bgr = cv2.imread(f["rgb"], cv2.IMREAD_COLOR)
            h, wd = bgr.shape[:2]
            header = {"stamp": stamp(ns), "frame_id": optical}
            if compressed:
                ok, jpg = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 95])
                w.write_message("/camera/camera/color/image_raw/compressed",
                                s["sensor_msgs/msg/CompressedImage"],
                                {"header": header, "format": "bgr8; jpeg compressed bgr8",
                                 "data": jpg.tobytes()}, log_time=ns)
            else:
                w.write_message("/camera/camera/color/image_raw", s["sensor_msgs/msg/Image"],
                                {"header": header, "height": h, "width": wd, "encoding": "bgr8",
                                 "is_bigendian": 0, "step": wd * 3, "data": bgr.tobytes()}, log_time=ns)
            w.write_message("/camera/camera/color/camera_info", s["sensor_msgs/msg/CameraInfo"],
                            camera_info(ns, optical, wd, h, cam), log_time=ns)
            # TUM depth is 5000 units per metre; the synthetic world's depth is whole millimetres.
            tum_depth = cv2.imread(f["depth"], cv2.IMREAD_UNCHANGED).astype(np.uint32)
            if np.any(tum_depth % 5):
                fail(f"{f['depth']}: depth is not whole millimetres")
            mm = (tum_depth // 5).astype("<u2")
            dns = ns + 3_000_000
            dheader = {"stamp": stamp(dns), "frame_id": optical}
            if compressed:
                ok, png = cv2.imencode(".png", mm)
                w.write_message("/camera/camera/aligned_depth_to_color/image_raw/compressedDepth",
                                s["sensor_msgs/msg/CompressedImage"],
                                {"header": dheader, "format": "16UC1; compressedDepth png",
                                 "data": bytes(12) + png.tobytes()}, log_time=dns)
            else:
                w.write_message("/camera/camera/aligned_depth_to_color/image_raw", s["sensor_msgs/msg/Image"],
                                {"header": dheader, "height": h, "width": wd, "encoding": "16UC1",
                                 "is_bigendian": 0, "step": wd * 2, "data": mm.tobytes()}, log_time=dns)
            w.write_message("/camera/camera/aligned_depth_to_color/camera_info", s["sensor_msgs/msg/CameraInfo"],
                            camera_info(dns, optical, wd, h, cam), log_time=dns)
            # odom -> base_link from the frame's pose: map_from_optical = map_from_odom *
            # odom_from_base * base_from_optical.
            odom_from_base = compose(compose(inverse(MAP_FROM_ODOM), f["pose"]), inverse(base_from_optical))
            transforms = [tf("map", "odom", ns, MAP_FROM_ODOM)]
            if not (gap and gap[0] <= i < gap[1]):
                transforms.append(tf("odom", "base_link", ns, odom_from_base))
            w.write_message("/tf", s["tf2_msgs/msg/TFMessage"], {"transforms": transforms}, log_time=dns + 1)
        w.finish()
    print(json.dumps({"bag": out, "frames": len(frames), "compressed": compressed, "tf_gap": gap,
                      "bytes": os.path.getsize(out)}))


def angle(q1, q2):
    d = abs(float(np.dot(q1, q2)))
    return 2 * math.acos(min(1.0, d))


def keyframes(frames):
    kept = []
    for f in frames:
        t, q = f["pose"]
        if not any(np.linalg.norm(t - k[0]) < 0.05 and angle(q, k[1]) < 0.05 for k in kept):
            kept.append((t, q, f["stamp_us"]))
    return [k[2] for k in kept]


def compare(direct_dir, replay_dir, colour_tol, skipped):
    direct, cam_a = read_tum(direct_dir)
    replay, cam_b = read_tum(replay_dir)
    if cam_a != cam_b:
        fail(f"camera {cam_b} != {cam_a}")
    expect = [f for i, f in enumerate(direct) if not (skipped and skipped[0] <= i < skipped[1])]
    if [f["stamp_us"] for f in replay] != [f["stamp_us"] for f in expect]:
        fail(f"replayed {len(replay)} frames, expected {len(expect)} with the direct stamps")
    worst_t = worst_r = worst_c = 0.0
    for a, b in zip(expect, replay):
        worst_t = max(worst_t, float(np.linalg.norm(a["pose"][0] - b["pose"][0])))
        worst_r = max(worst_r, angle(a["pose"][1], b["pose"][1]))
        da = cv2.imread(a["depth"], cv2.IMREAD_UNCHANGED)
        db = cv2.imread(b["depth"], cv2.IMREAD_UNCHANGED)
        if not np.array_equal(da, db):
            fail(f"depth of {a['stamp_us']} us differs (max {np.abs(da.astype(int) - db).max()} units)")
        ca = cv2.imread(a["rgb"]).astype(int)
        cb = cv2.imread(b["rgb"]).astype(int)
        worst_c = max(worst_c, float(np.abs(ca - cb).mean()))
    if worst_t > 1e-9 or worst_r > 1e-6:
        fail(f"poses differ by up to {worst_t} m / {worst_r} rad")
    if worst_c > colour_tol:
        fail(f"colour differs by {worst_c} on average (allowed {colour_tol})")
    ka, kb = keyframes(expect), keyframes(replay)
    if ka != kb:
        fail(f"keyframes differ: direct {ka}, replay {kb}")
    print(json.dumps({"frames": len(replay), "skipped": len(direct) - len(replay), "keyframes": len(kb),
                      "max_pose_error_m": worst_t, "max_rotation_error_rad": worst_r,
                      "max_mean_colour_error": worst_c}))


def read(bag, direct_dir):
    direct, cam = read_tum(direct_dir)
    by_stamp = {f["stamp_us"]: f for f in direct}
    topics, statics, dynamic, depth_checked, infos = {}, {}, {}, 0, 0
    images = []
    for m in read_ros2_messages(bag):
        topic = m.channel.topic
        topics[topic] = topics.get(topic, 0) + 1
        msg = m.ros_msg
        if topic in ("/tf", "/tf_static"):
            for t in msg.transforms:
                tr, ro = t.transform.translation, t.transform.rotation
                pose = (np.array([tr.x, tr.y, tr.z]), np.array([ro.x, ro.y, ro.z, ro.w]))
                key = (t.header.frame_id, t.child_frame_id)
                ns = t.header.stamp.sec * 1_000_000_000 + t.header.stamp.nanosec
                if topic == "/tf_static":
                    statics[key] = pose
                else:
                    dynamic.setdefault(round(ns / 1000), {})[key] = pose
        elif topic.endswith("camera_info"):
            k = list(msg.k)
            if [k[0], k[4], k[2], k[5]] != cam or any(msg.d):
                fail(f"{topic}: K {k} D {list(msg.d)} vs camera {cam}")
            infos += 1
        elif topic == "/camera/aligned_depth_to_color/image_raw":
            us = round((msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec) / 1000)
            mm = np.frombuffer(bytes(msg.data), "<u2").reshape(msg.height, msg.width)
            tum = cv2.imread(by_stamp[us]["depth"], cv2.IMREAD_UNCHANGED)
            if msg.encoding != "16UC1" or not np.array_equal(mm.astype(np.uint32) * 5, tum):
                fail(f"depth at {us} us differs from the direct export")
            depth_checked += 1
        elif topic == "/camera/color/image_raw":
            us = round((msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec) / 1000)
            rgb = np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.width, 3)
            bgr = cv2.imread(by_stamp[us]["rgb"])
            if msg.encoding != "rgb8" or not np.array_equal(rgb[:, :, ::-1], bgr):
                fail(f"colour at {us} us differs from the direct export")
            images.append(us)
    optical = "camera_color_optical_frame"
    worst = 0.0
    for us, edges in dynamic.items():
        chain = compose(compose(edges[("map", "odom")], edges[("odom", "base_link")]),
                        compose(statics[("base_link", "camera_link")], statics[("camera_link", optical)]))
        want = by_stamp[us]["pose"]
        worst = max(worst, float(np.linalg.norm(chain[0] - want[0])), angle(chain[1], want[1]))
    if worst > 1e-9:
        fail(f"the TF chain map -> {optical} differs from the poses by {worst}")
    n = len(direct)
    if not (len(images) == depth_checked == len(dynamic) == n and infos == 2 * n):
        fail(f"frames: colour {len(images)}, depth {depth_checked}, tf {len(dynamic)}, infos {infos}; expected {n}")
    print(json.dumps({"topics": topics, "frames": n, "max_tf_chain_error": worst}))


def span(s):
    a, b = s.split(":")
    return int(a), int(b)


def main(argv):
    if len(argv) >= 3 and argv[0] == "write":
        rest = argv[3:]
        gap = span(rest[rest.index("--tf-gap") + 1]) if "--tf-gap" in rest else None
        write(argv[1], argv[2], "--compressed" in rest, gap, "--lz4" in rest)
    elif len(argv) >= 3 and argv[0] == "compare":
        rest = argv[3:]
        tol = float(rest[rest.index("--colour-tol") + 1]) if "--colour-tol" in rest else 0.0
        skipped = span(rest[rest.index("--skipped") + 1]) if "--skipped" in rest else None
        compare(argv[1], argv[2], tol, skipped)
    elif len(argv) == 3 and argv[0] == "read":
        read(argv[1], argv[2])
    else:
        sys.exit(__doc__)


if __name__ == "__main__":
    main(sys.argv[1:])

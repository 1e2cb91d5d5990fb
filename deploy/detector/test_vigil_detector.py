"""Unit tests of the Python detector adapter without shared memory: the layout mirror, the
validation of what arrives, the matching of notices with frames (explicit times), the mask
conversion, the colour model, the configuration and the model loader.

Run: python3 -m unittest deploy/detector/test_vigil_detector.py (needs numpy; not iceoryx2).
tests/interop/run runs it; tests/interop/python_detector.sh then runs the process against the
real agent and sensor.
"""

import ctypes
import logging
import os
import sys
import tempfile
import tomllib
import unittest
import zlib

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import vigil_detector as D  # noqa: E402
import vigil_layout as L  # noqa: E402
import vigil_models as M  # noqa: E402

# The rejects these tests provoke are logged as warnings; the counters are what is checked.
logging.getLogger("vigil_detector").setLevel(logging.ERROR)

W, H = 8, 6


def cfg(**detector):
    c = D.merge_config({})
    c["detector"].update(detector)
    return c


def frame_header(frame_id, stream_id=7, w=W, h=H, crc=0):
    f = L.FrameHeader()
    f.layout_version = L.LAYOUT_VERSION
    f.color_format = L.COLOR_FORMAT_RGB8
    f.depth_format = L.DEPTH_FORMAT_U16
    f.frame_id = frame_id
    f.stream_id = stream_id
    f.width_px, f.height_px = w, h
    f.depth_m_per_unit = 0.001
    f.color_offset_bytes, f.color_len_bytes = 0, w * h * 3
    f.depth_offset_bytes, f.depth_len_bytes = w * h * 3, w * h * 2
    f.payload_crc32 = crc
    return f


def payload(red_box=True, depth_mm=1500):
    rgb = np.full((H, W, 3), 128, dtype=np.uint8)
    if red_box:
        rgb[1:4, 2:5] = (200, 20, 15)
    depth = np.full((H, W), depth_mm, dtype="<u2")
    return rgb.tobytes() + depth.tobytes()


def feed(state, header, data):
    return state.on_frame(header, len(data), lambda off, n: data[off : off + n])


def notice(frame_id, stream_id=7, run_id=3, crc=0, version=L.LAYOUT_VERSION):
    n = L.KeyframeNotice()
    n.layout_version = version
    n.frame_id, n.stream_id, n.run_id, n.payload_crc32 = frame_id, stream_id, run_id, crc
    return n


def queries(state, texts, version=5):
    state.on_queries(L.encode_queries(version, texts))


class Layout(unittest.TestCase):
    def test_sizes_offsets_and_names(self):
        self.assertEqual(ctypes.sizeof(L.FrameHeader), 184)
        self.assertEqual(L.FrameHeader.depth_m_per_unit.offset, 56)
        self.assertEqual(L.FrameHeader.world_from_camera_quat_xyzw.offset, 120)
        self.assertEqual(L.FrameHeader.depth_len_bytes.offset, 176)
        self.assertEqual(L.DetectionHeader.mask_count.offset, 56)
        self.assertEqual(L.KeyframeNotice.world_from_camera_translation_m.offset, 48)
        self.assertEqual(L.QuerySet.texts.offset, 16)
        self.assertEqual(L.FrameHeader.type_name(), "vigil_FrameHeader")
        self.assertEqual(L.QuerySet.type_name(), "vigil_QuerySet")

    def test_queries_round_trip_and_rejects(self):
        v, texts = L.decode_queries(L.encode_queries(9, ["red things", " trash "]))
        self.assertEqual((v, texts), (9, ["red things", "trash"]))
        q = L.encode_queries(1, ["a"])
        q.layout_version = L.LAYOUT_VERSION + 1
        self.assertEqual(L.decode_queries(q), ("layout_version", None))
        q = L.encode_queries(1, ["a"])
        q.count = L.MAX_QUERIES + 1
        self.assertEqual(L.decode_queries(q), ("count", None))
        q = L.encode_queries(1, ["a"])
        q.texts[0][0] = 0xFF
        self.assertEqual(L.decode_queries(q), ("utf8", None))
        q = L.encode_queries(1, ["a"])
        q.count = 2
        self.assertEqual(L.decode_queries(q), ("empty_text", None))
        with self.assertRaises(ValueError):
            L.encode_queries(1, ["x" * (L.MAX_QUERY_BYTES + 1)])

    def test_frame_checks(self):
        n = W * H * 5
        self.assertIsNone(L.check_frame(frame_header(1), n, 4096))
        bad = frame_header(1)
        bad.layout_version = 0
        self.assertEqual(L.check_frame(bad, n, 4096), "layout_version")
        bad = frame_header(1)
        bad.color_format = 2
        self.assertEqual(L.check_frame(bad, n, 4096), "format")
        self.assertEqual(L.check_frame(frame_header(1, w=0), n, 4096), "dimensions")
        self.assertEqual(L.check_frame(frame_header(1), n, 4), "dimensions")
        bad = frame_header(1)
        bad.depth_len_bytes -= 2
        self.assertEqual(L.check_frame(bad, n, 4096), "lengths")
        self.assertEqual(L.check_frame(frame_header(1), n - 1, 4096), "offsets")
        bad = frame_header(1)
        bad.depth_offset_bytes = 2**63
        self.assertEqual(L.check_frame(bad, n, 4096), "offsets")


class Matching(unittest.TestCase):
    def test_frame_then_notice_answers_with_the_notice_ids(self):
        s = D.State(cfg(downscale=2))
        queries(s, ["red things", "unknown thing"])
        self.assertTrue(feed(s, frame_header(10), payload()))
        s.on_notice(notice(10), now=0.0)
        job = s.next_ready(0.0)
        self.assertIsNotNone(job)
        header, masks = s.answer(M.ColourThresholdModel(), job)
        self.assertEqual((header.frame_id, header.stream_id, header.run_id), (10, 7, 3))
        self.assertEqual((header.query_set_version, header.mask_count), (5, 2))
        self.assertEqual((header.mask_width_px, header.mask_height_px), (W // 2, H // 2))
        self.assertEqual(header.layout_version, L.LAYOUT_VERSION)
        self.assertEqual(masks.shape, (2, H // 2, W // 2))
        self.assertEqual(masks.dtype, np.uint8)
        # Mask pixel (y, x) samples frame pixel (2y, 2x): the red box covers rows 1-3, cols 2-4.
        red = masks[0] > 127
        expect = np.zeros((H // 2, W // 2), dtype=bool)
        expect[1, 1:3] = True
        np.testing.assert_array_equal(red, expect)
        self.assertEqual(int(masks[1].max()), 0, "no range for the unknown query: empty mask")
        self.assertEqual(s.c.detections_published, 0, "publishing is the ports' job")

    def test_notice_waits_for_its_frame_then_expires(self):
        s = D.State(cfg(keyframe_wait_ms=100))
        queries(s, ["red things"])
        s.on_notice(notice(4), now=0.0)
        self.assertIsNone(s.next_ready(0.05))
        feed(s, frame_header(4), payload())
        self.assertIsNotNone(s.next_ready(0.06))
        s.on_notice(notice(5), now=1.0)
        self.assertIsNone(s.next_ready(1.05))
        self.assertIsNone(s.next_ready(1.2))
        self.assertEqual(s.c.keyframes_no_frame, 1)
        self.assertEqual(len(s.pending), 0)

    def test_evicted_or_skipped_frame_is_gone_at_once(self):
        s = D.State(cfg(frame_ring_frames=2))
        queries(s, ["red things"])
        for i in range(1, 4):
            feed(s, frame_header(i), payload())
        self.assertEqual(s.c.frames_evicted, 1)
        s.on_notice(notice(1), now=0.0)  # evicted
        s.on_notice(notice(9, stream_id=8), now=0.0)  # other stream, not yet here: waits
        self.assertIsNone(s.next_ready(0.0))
        self.assertEqual(s.c.keyframes_frame_gone, 1)
        self.assertEqual(len(s.pending), 1)
        s.on_notice(notice(3), now=0.0)
        self.assertEqual(s.next_ready(0.0)[0].frame_id, 3)

    def test_bounds_and_rejects_are_counted(self):
        s = D.State(cfg(max_pending_keyframes=2))
        for i in range(3):
            s.on_notice(notice(100 + i), now=0.0)
        self.assertEqual(s.c.keyframes_pending_overflow, 1)
        self.assertEqual([n.frame_id for n, _ in s.pending], [101, 102])
        s.on_notice(notice(1, version=9), now=0.0)
        self.assertEqual(s.c.keyframes_rejected, 1)
        bad = frame_header(1)
        bad.width_px = 0
        self.assertFalse(feed(s, bad, payload()))
        self.assertEqual(s.c.frames_rejected, 1)
        self.assertEqual(s.c.rejects["frame_dimensions"], 1)
        # No query set: the keyframe is counted, not answered.
        feed(s, frame_header(101), payload())
        s.pending.clear()
        s.on_notice(notice(101), now=0.0)
        self.assertIsNone(s.next_ready(0.0))
        self.assertEqual(s.c.keyframes_no_queries, 1)
        bad_q = L.encode_queries(1, ["a"])
        bad_q.layout_version = 0
        self.assertFalse(s.on_queries(bad_q))
        self.assertEqual(s.c.query_sets_rejected, 1)

    def test_checksums(self):
        data = payload()
        n = W * H * 3
        crc = zlib.crc32(data[n:], zlib.crc32(data[:n])) & 0xFFFFFFFF
        self.assertEqual(crc, zlib.crc32(data) & 0xFFFFFFFF)
        s = D.State(cfg())
        queries(s, ["red things"])
        feed(s, frame_header(1, crc=crc), data)
        s.on_notice(notice(1, crc=crc), now=0.0)
        self.assertIsNotNone(s.next_ready(0.0), "a matching CRC passes")
        feed(s, frame_header(2, crc=crc ^ 1), data)
        s.on_notice(notice(2, crc=crc ^ 1), now=0.0)
        self.assertIsNone(s.next_ready(0.0))
        self.assertEqual(s.c.keyframes_checksum, 1)
        feed(s, frame_header(3, crc=crc), data)
        s.on_notice(notice(3, crc=crc ^ 2), now=0.0)
        self.assertIsNone(s.next_ready(0.0))
        self.assertEqual(s.c.keyframes_crc_mismatch, 1)

    def test_a_failing_or_lying_model_costs_the_keyframe_only(self):
        class Boom:
            name = "boom"
            full_resolution = True

            def segment(self, rgb, depth_m, queries):
                raise RuntimeError("CUDA out of memory")

        class Short:
            name = "short"
            full_resolution = True

            def segment(self, rgb, depth_m, queries):
                return [np.zeros((H, W), np.float32)]

        s = D.State(cfg())
        queries(s, ["a", "b"])
        feed(s, frame_header(1), payload())
        s.on_notice(notice(1), now=0.0)
        job = s.next_ready(0.0)
        self.assertIsNone(s.answer(Boom(), job))
        self.assertEqual(s.c.model_errors, 1)
        self.assertIsNone(s.answer(Short(), job))
        self.assertEqual(s.c.model_output_rejected, 1)
        self.assertEqual(s.c.rejects["model_mask_count"], 1)


class Masks(unittest.TestCase):
    def test_conversion_and_rejects(self):
        f = np.array([[0.0, 0.5], [1.0, 2.0]], dtype=np.float32)
        out, why = D.masks_to_u8([f], 1, 2, 2, 2, 2)
        self.assertIsNone(why)
        self.assertEqual(out.tolist(), [[[0, 128], [255, 255]]])
        out, _ = D.masks_to_u8([np.ones((4, 4), bool)], 1, 4, 4, 2, 2)
        self.assertEqual(out.tolist(), [[[255, 255], [255, 255]]])
        up, _ = D.masks_to_u8([np.array([[0, 255]], np.uint8)], 1, 4, 4, 4, 2)
        self.assertEqual(up[0].tolist(), [[0, 0, 255, 255], [0, 0, 255, 255]])
        self.assertEqual(D.masks_to_u8([f], 2, 2, 2, 2, 2)[1], "model_mask_count")
        self.assertEqual(D.masks_to_u8([np.zeros(4)], 1, 2, 2, 2, 2)[1], "model_mask_shape")
        self.assertEqual(D.masks_to_u8([np.zeros((3, 3))], 1, 2, 2, 2, 2)[1], "model_mask_shape")
        two = [np.zeros((2, 2)), np.zeros((1, 2))]
        self.assertEqual(D.masks_to_u8(two, 2, 2, 2, 2, 2)[1], "model_mask_shape")
        nan = np.array([[np.nan]], np.float32)
        self.assertEqual(D.masks_to_u8([nan], 1, 2, 2, 1, 1)[1], "model_mask_nonfinite")
        self.assertEqual(D.masks_to_u8([np.zeros((1, 1), np.int64)], 1, 2, 2, 1, 1)[1], "model_mask_dtype")
        self.assertEqual(D.mask_size(640, 480, 2), (320, 240))
        self.assertEqual(D.mask_size(3, 3, 8), (1, 1))


class Colour(unittest.TestCase):
    def test_hsv_and_wrapping_ranges(self):
        px = np.array([[[255, 0, 0], [0, 255, 0], [0, 0, 255], [255, 255, 0], [128, 128, 128]]], np.uint8)
        h, s, v = M.rgb_to_hsv(px)
        np.testing.assert_allclose(h[0], [0, 120, 240, 60, 0], atol=1e-3)
        np.testing.assert_allclose(s[0], [1, 1, 1, 1, 0], atol=1e-6)
        m = M.ColourThresholdModel()
        hues = {350: (230, 30, 60), 5: (230, 45, 30), 30: (140, 85, 40)}  # red, red, wood
        rgb = np.array([list(hues.values())], np.uint8)
        red, green, blue, yellow = m.segment(rgb, np.ones((1, 3), np.float32), [e["text"] for e in M.DEFAULT_COLOUR_QUERIES])
        self.assertGreater(red[0, 0], 0.9)
        self.assertGreater(red[0, 1], 0.9)
        for mask in (red, green, blue, yellow):
            self.assertLess(mask[0, 2], 0.5, "shelf wood is none of the default colours")
        no_depth = m.segment(rgb, np.zeros((1, 3), np.float32), ["Red Things "])[0]
        self.assertEqual(float(no_depth.max()), 0.0)

    def test_bad_colour_config_is_a_clear_error(self):
        for bad in (
            [{"text": "x", "hue_deg": [0.0], "min_saturation": 0.5, "min_value": 0.5}],
            [{"text": "x", "hue_deg": [0.0, 400.0], "min_saturation": 0.5, "min_value": 0.5}],
            [{"text": "x", "hue_deg": [0.0, 10.0], "min_saturation": 1.5, "min_value": 0.5}],
            [{"text": "", "hue_deg": [0.0, 10.0], "min_saturation": 0.5, "min_value": 0.5}],
            [{"text": "x", "hue_deg": [0.0, 10.0], "min_saturation": 0.5, "min_value": 0.5, "hue": 1}],
        ):
            with self.assertRaises(M.ModelUnavailable):
                M.load_model("colour", {}, {"query": bad})


class Config(unittest.TestCase):
    def test_documented_file_equals_defaults(self):
        with open(os.path.join(HERE, "detector.toml"), "rb") as f:
            doc = tomllib.load(f)
        self.assertEqual(doc, D.DEFAULTS)
        self.assertEqual(D.merge_config(doc), D.DEFAULTS)

    def test_rejects(self):
        for bad in (
            {"detector": {"nope": 1}},
            {"nope": {}},
            {"detector": {"downscale": "2"}},
            {"detector": {"downscale": True}},
            {"detector": {"downscale": 0}},
            {"detector": {"frame_ring_frames": 100000}},
            {"detector": {"status_interval_s": -1.0}},
            {"detector": {"service_prefix": "a b"}},
            {"detector": {"service_prefix": "a//b"}},
            {"detector": {"service_prefix": ""}},
            {"detector": {"service_prefix": "vigil/\u00fc"}},
        ):
            with self.assertRaises(D.ConfigError, msg=str(bad)):
                D.merge_config(bad)
        self.assertEqual(D.merge_config({"detector": {"status_interval_s": 1}})["detector"]["status_interval_s"], 1)
        self.assertEqual(D.merge_config({"detector": {"service_prefix": "vigil/truck-7/"}})["detector"]["service_prefix"], "vigil/truck-7")


class Models(unittest.TestCase):
    def test_sam3_without_weights_refuses_to_start(self):
        with self.assertRaisesRegex(M.ModelUnavailable, "weights"):
            M.load_model("sam3", {"weights": ""}, {})
        with tempfile.TemporaryDirectory() as empty:
            with self.assertRaisesRegex(M.ModelUnavailable, "config.json"):
                M.load_model("sam3", {"weights": empty}, {})

    def test_named_class_and_unknown_names(self):
        m = M.load_model("vigil_models:ColourThresholdModel", {"options": {"soft_sv": 0.0}}, {})
        self.assertEqual(m.soft_sv, 0.0)
        with self.assertRaises(M.ModelUnavailable):
            M.load_model("no_such_module_here:Model", {}, {})
        with self.assertRaises(M.ModelUnavailable):
            M.load_model("yolo", {}, {})


if __name__ == "__main__":
    unittest.main()

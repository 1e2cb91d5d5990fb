#!/usr/bin/env python3
"""vigil_detector: a Vigil detector process in Python, over the iceoryx2 Python bindings.

Speaks the same detector protocol as `vigil-sim-detector` (sensors/src/detector/process.rs), on
the services under `--prefix` (layout in README.md and vigil_layout.py):

    frames     [u8] + FrameHeader      in   (RGB8 + u16 depth; copied, the sample freed at once)
    queries    QuerySet, history 1     in   (the active text queries and their version)
    keyframes  KeyframeNotice          in   (the agent kept this frame: answer it)
    detections [u8] + DetectionHeader  out  (one u8 likelihood mask per query, back to back)

and the wake-up events beside them: it sleeps on `frames/ready` and `keyframes/ready` (at most
`poll_ms` while a notice waits for its frame, else IDLE_WAKE_S) and notifies `detections/ready`
after every answer, so the agent fuses it at once.

Everything held is bounded: the last `frame_ring_frames` frames (a notice finds its frame there),
at most `max_pending_keyframes` notices waiting up to `keyframe_wait_ms` for their frame (at the
bound the oldest is dropped), one query set. Every reject and drop has a counter (see Counters)
and a rate-limited log line (the 1st, 2nd, 4th, 8th... of each kind). Nothing queues without a
bound: iceoryx2's own buffers overwrite their oldest samples when this process lags.

Shutdown: SIGTERM or SIGINT -> stop taking input -> log the counters -> release the ports ->
print the one-line JSON summary on stdout (the only thing written there) -> exit 0. A model that
fails on one frame costs that keyframe (counted), never the process.

Model: `colour` (built in), `sam3` (weights needed) or `package.module:Class`; see vigil_models.
"""

import argparse
import collections
import ctypes
import json
import logging
import math
import os
import signal
import sys
import time
import tomllib
import zlib

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import vigil_layout as L  # noqa: E402
import vigil_models  # noqa: E402

log = logging.getLogger("vigil_detector")

NODE_NAME = "vigil-py-detector"
# Most messages taken from one input per loop turn, so no input starves the others.
DRAIN_LIMIT = 64
# Longest sleep when no notice waits (ipc_types::services::IDLE_WAKE): wake-ups end it earlier.
IDLE_WAKE_S = 0.1

# Every key of the configuration with its default. deploy/detector/detector.toml spells them out
# with comments; test_vigil_detector.py checks the file parses to exactly these values.
DEFAULTS = {
    "detector": {
        # Service prefix shared with the sensor and the agent.
        "service_prefix": "vigil/default",
        # Masks at 1/downscale of the frame's width and height (1 = full resolution).
        "downscale": 2,
        # Frames kept to answer notices; each costs width*height*5 bytes (1.5 MB at 640x480).
        "frame_ring_frames": 8,
        # Notices waiting for their frame at most; beyond, the oldest is dropped (counted).
        "max_pending_keyframes": 16,
        # How long a notice waits for its frame, milliseconds.
        "keyframe_wait_ms": 500,
        # Sleep of the loop when there is nothing to do, milliseconds.
        "poll_ms": 5,
        # Largest accepted frame side, pixels (the agent's ingest.max_width_px).
        "max_side_px": 4096,
        # Recompute the payload CRC-32 of each answered keyframe when the sensor stamped one.
        "verify_checksum": True,
        # Seconds between INFO status lines on stderr; 0 = none.
        "status_interval_s": 5.0,
    },
    "model": {
        # colour | sam3 | package.module:Class
        "name": "colour",
        # sam3: directory with config.json and the checkpoint of facebook/sam3.
        "weights": "",
        "device": "cuda",
        "score_threshold": 0.3,
        "mask_threshold": 0.5,
        # package.module:Class: keyword arguments of its constructor.
        "options": {},
    },
    "colour": {
        "soft_hue_deg": vigil_models.DEFAULT_SOFT_HUE_DEG,
        "soft_sv": vigil_models.DEFAULT_SOFT_SV,
        "query": vigil_models.DEFAULT_COLOUR_QUERIES,
    },
}


class ConfigError(Exception):
    """The configuration is unusable (unknown key, wrong type, out of range)."""


class StartError(Exception):
    """The iceoryx2 node or a port could not be created (often: incompatible service settings)."""


def merge_config(user):
    """DEFAULTS overlaid with `user` (a parsed TOML table); unknown keys are errors."""
    cfg = json.loads(json.dumps(DEFAULTS))
    for section, values in user.items():
        if section not in cfg:
            raise ConfigError("unknown section [%s]" % section)
        if not isinstance(values, dict):
            raise ConfigError("[%s] must be a table" % section)
        for key, v in values.items():
            if key not in cfg[section]:
                raise ConfigError("unknown key %s.%s" % (section, key))
            want = type(DEFAULTS[section][key])
            ok = isinstance(v, want) or (want is float and isinstance(v, int) and not isinstance(v, bool))
            if not ok or (want is int and isinstance(v, bool)):
                raise ConfigError("%s.%s must be %s" % (section, key, want.__name__))
            cfg[section][key] = v
    d = cfg["detector"]
    # The same rule as ipc_types::ServiceNames::new, so both sides accept the same prefixes.
    prefix = d["service_prefix"].rstrip("/")
    segments = prefix.split("/")
    if not prefix or not all(seg and all(c.isascii() and (c.isalnum() or c in "_.-") for c in seg) for seg in segments):
        raise ConfigError(
            "invalid service prefix %r: use '/'-separated segments of [A-Za-z0-9_.-]" % d["service_prefix"]
        )
    d["service_prefix"] = prefix
    bounds = {
        "downscale": (1, 16),
        "frame_ring_frames": (1, 256),
        "max_pending_keyframes": (1, 4096),
        "keyframe_wait_ms": (1, 60000),
        "poll_ms": (1, 1000),
        "max_side_px": (1, 16384),
    }
    for key, (lo, hi) in bounds.items():
        if not lo <= d[key] <= hi:
            raise ConfigError("detector.%s = %s is out of range [%s, %s]" % (key, d[key], lo, hi))
    if not (math.isfinite(d["status_interval_s"]) and d["status_interval_s"] >= 0):
        raise ConfigError("detector.status_interval_s must be >= 0")
    return cfg


class Counters:
    """Everything the detector counts; printed in status lines and the exit summary."""

    NAMES = (
        "frames_received",  # frame samples taken from `frames`
        "frames_rejected",  # of them unusable (see rejects: frame_*)
        "frames_evicted",  # pushed out of the ring by newer frames (normal for non-keyframes)
        "query_sets_received",
        "query_sets_rejected",
        "keyframes_received",
        "keyframes_rejected",  # bad layout version
        "keyframes_no_queries",  # no (or an empty) query set active
        "keyframes_frame_gone",  # frame left the ring or was never received (lost)
        "keyframes_no_frame",  # waited keyframe_wait_ms, frame did not come
        "keyframes_pending_overflow",  # dropped at max_pending_keyframes
        "keyframes_crc_mismatch",  # notice and frame disagree on the CRC (a different frame)
        "keyframes_checksum",  # payload does not match the sensor's CRC
        "model_errors",  # the model raised
        "model_output_rejected",  # wrong mask count, shape, dtype or non-finite values
        "detections_published",
        "publish_failures",  # loan or send failed
        "receive_errors",
        "model_time_ms_total",
        "model_time_ms_max",
    )

    def __init__(self):
        for n in self.NAMES:
            setattr(self, n, 0)
        self.rejects = collections.Counter()

    def reject(self, counter, reason, detail=""):
        """Counts a reject and logs the 1st, 2nd, 4th, 8th... of each reason."""
        setattr(self, counter, getattr(self, counter) + 1)
        self.rejects[reason] += 1
        n = self.rejects[reason]
        if n & (n - 1) == 0:
            log.warning("rejected (%s, %d so far) %s", reason, n, detail)

    def as_dict(self):
        d = {n: getattr(self, n) for n in self.NAMES}
        d["model_time_ms_total"] = round(d["model_time_ms_total"], 3)
        d["model_time_ms_max"] = round(d["model_time_ms_max"], 3)
        d["rejects"] = dict(sorted(self.rejects.items()))
        return d


class Frame:
    """A frame copied out of shared memory."""

    __slots__ = ("header", "color", "depth")

    def __init__(self, header, color, depth):
        self.header = header
        self.color = color
        self.depth = depth


def mask_size(width_px, height_px, downscale):
    """Mask resolution for a frame (the same rule as sensors' mask_size)."""
    f = max(1, downscale)
    return max(1, width_px // f), max(1, height_px // f)


def resample(mask, out_w, out_h):
    """Nearest-neighbour resampling of a 2-D array to (out_h, out_w)."""
    h, w = mask.shape
    if (w, h) == (out_w, out_h):
        return mask
    ys = (np.arange(out_h) * h) // out_h
    xs = (np.arange(out_w) * w) // out_w
    return mask[ys[:, None], xs[None, :]]


def masks_to_u8(masks, n_queries, frame_w, frame_h, out_w, out_h):
    """The model's masks as one contiguous u8 buffer for the wire, or (None, reason)."""
    if not isinstance(masks, (list, tuple)) or len(masks) != n_queries:
        return None, "model_mask_count"
    shape = None
    out = np.empty((n_queries, out_h, out_w), dtype=np.uint8)
    for i, m in enumerate(masks):
        m = np.asarray(m)
        if m.ndim != 2 or m.shape[0] == 0 or m.shape[1] == 0:
            return None, "model_mask_shape"
        if shape is None:
            shape = m.shape
        if m.shape != shape or m.shape[0] > frame_h or m.shape[1] > frame_w:
            return None, "model_mask_shape"
        if m.dtype == np.uint8:
            u = m
        elif np.issubdtype(m.dtype, np.floating):
            if not np.all(np.isfinite(m)):
                return None, "model_mask_nonfinite"
            u = np.rint(np.clip(m, 0.0, 1.0) * 255.0).astype(np.uint8)
        elif m.dtype == np.bool_:
            u = m.astype(np.uint8) * 255
        else:
            return None, "model_mask_dtype"
        out[i] = resample(u, out_w, out_h)
    return out, None


class State:
    """Frames ring, pending notices, the active query set and the counters; no ports, so the
    matching rules are tested with explicit times (test_vigil_detector.py)."""

    def __init__(self, cfg):
        d = cfg["detector"]
        self.downscale = d["downscale"]
        self.wait_s = d["keyframe_wait_ms"] / 1000.0
        self.max_side = d["max_side_px"]
        self.verify = d["verify_checksum"]
        self.frames = collections.deque(maxlen=d["frame_ring_frames"])
        self.pending = collections.deque()
        self.max_pending = d["max_pending_keyframes"]
        self.queries = None  # (version, [texts])
        self.c = Counters()

    # -- inputs ---------------------------------------------------------------------------
    def on_frame(self, header, payload_len, read):
        """A frame sample: `read(offset, n)` copies bytes out of it. Returns True when kept."""
        self.c.frames_received += 1
        why = L.check_frame(header, payload_len, self.max_side)
        if why is not None:
            self.c.reject(
                "frames_rejected",
                "frame_" + why,
                "frame %d of stream %d" % (header.frame_id, header.stream_id),
            )
            return False
        color = read(header.color_offset_bytes, header.color_len_bytes)
        depth = read(header.depth_offset_bytes, header.depth_len_bytes)
        if len(self.frames) == self.frames.maxlen:
            self.c.frames_evicted += 1
        self.frames.append(Frame(header, color, depth))
        return True

    def on_queries(self, qs):
        self.c.query_sets_received += 1
        version, texts = L.decode_queries(qs)
        if texts is None:
            self.c.reject("query_sets_rejected", "queries_" + version)
            return False
        if self.queries is None or self.queries[0] != version:
            log.info("query set %d: %s", version, texts)
        self.queries = (version, texts)
        return True

    def on_notice(self, notice, now):
        self.c.keyframes_received += 1
        why = L.check_notice(notice)
        if why is not None:
            self.c.reject("keyframes_rejected", "keyframe_" + why, "frame %d" % notice.frame_id)
            return
        if len(self.pending) >= self.max_pending:
            old, _ = self.pending.popleft()
            self.c.reject("keyframes_pending_overflow", "keyframe_pending_overflow", "frame %d" % old.frame_id)
        self.pending.append((notice, now))

    # -- matching -------------------------------------------------------------------------
    def _find(self, stream_id, frame_id):
        newest_of_stream = None
        for f in reversed(self.frames):
            h = f.header
            if h.stream_id == stream_id:
                if h.frame_id == frame_id:
                    return f, False
                if newest_of_stream is None:
                    newest_of_stream = h.frame_id
        # Frames of a stream come in order: a newer one already here means ours is gone.
        return None, newest_of_stream is not None and newest_of_stream > frame_id

    def next_ready(self, now):
        """The next (notice, frame, query version, texts) to answer, or None. Notices that cannot
        be answered any more are counted and dropped on the way."""
        kept = collections.deque()
        job = None
        while self.pending:
            notice, since = self.pending.popleft()
            frame, gone = self._find(notice.stream_id, notice.frame_id)
            tag = "frame %d of stream %d" % (notice.frame_id, notice.stream_id)
            if frame is None:
                if gone:
                    self.c.reject("keyframes_frame_gone", "keyframe_frame_gone", tag)
                elif now - since > self.wait_s:
                    self.c.reject("keyframes_no_frame", "keyframe_no_frame", tag)
                else:
                    kept.append((notice, since))
                continue
            if not self.queries or not self.queries[1]:
                self.c.reject("keyframes_no_queries", "keyframe_no_queries", tag)
                continue
            h = frame.header
            if notice.payload_crc32 and h.payload_crc32 and notice.payload_crc32 != h.payload_crc32:
                self.c.reject("keyframes_crc_mismatch", "keyframe_crc_mismatch", tag)
                continue
            if self.verify and h.payload_crc32:
                crc = zlib.crc32(frame.depth, zlib.crc32(frame.color)) & 0xFFFFFFFF
                if crc != h.payload_crc32:
                    self.c.reject("keyframes_checksum", "keyframe_checksum", tag)
                    continue
            job = (notice, frame, self.queries[0], list(self.queries[1]))
            break
        kept.extend(self.pending)
        self.pending = kept
        return job

    def answer(self, model, job):
        """Runs the model on a job: (DetectionHeader, u8 masks array) or None (counted)."""
        notice, frame, version, texts = job
        h = frame.header
        w, hh = h.width_px, h.height_px
        mw, mh = mask_size(w, hh, self.downscale)
        rgb = np.frombuffer(frame.color, dtype=np.uint8).reshape(hh, w, 3)
        depth = np.frombuffer(frame.depth, dtype="<u2").reshape(hh, w)
        if not getattr(model, "full_resolution", True) and (mw, mh) != (w, hh):
            ys = (np.arange(mh) * hh) // mh
            xs = (np.arange(mw) * w) // mw
            rgb = rgb[ys[:, None], xs[None, :]]
            depth = depth[ys[:, None], xs[None, :]]
        depth_m = depth.astype(np.float32) * np.float32(h.depth_m_per_unit)
        t0 = time.perf_counter()
        try:
            masks = model.segment(np.ascontiguousarray(rgb), depth_m, texts)
        except Exception as e:  # a model bug or a bad frame costs this keyframe only
            self.c.model_errors += 1
            self.c.rejects["model_error"] += 1
            n = self.c.model_errors
            if n & (n - 1) == 0:
                log.warning("model %s failed on frame %d (%d so far): %r", model.name, notice.frame_id, n, e)
            return None
        ms = (time.perf_counter() - t0) * 1000.0
        self.c.model_time_ms_total += ms
        self.c.model_time_ms_max = max(self.c.model_time_ms_max, ms)
        out, why = masks_to_u8(masks, len(texts), w, hh, mw, mh)
        if out is None:
            self.c.reject("model_output_rejected", why, "frame %d" % notice.frame_id)
            return None
        d = L.DetectionHeader()
        d.layout_version = L.LAYOUT_VERSION
        d.mask_format = L.MASK_FORMAT_U8_LIKELIHOOD
        d.frame_id = notice.frame_id
        d.stream_id = notice.stream_id
        d.run_id = notice.run_id
        d.query_set_version = version
        d.stamp_ns = time.time_ns()
        d.mask_width_px = mw
        d.mask_height_px = mh
        d.mask_count = len(texts)
        d.reserved = 0
        return d, out


class Ports:
    """The iceoryx2 node and ports, with the knobs of ipc_types/src/services.rs."""

    def __init__(self, iox2, prefix):
        self.iox2 = iox2
        builder = iox2.NodeBuilder.new().signal_handling_mode(iox2.SignalHandlingMode.Disabled)
        builder = builder.name(iox2.NodeName.new(NODE_NAME))
        self.node = builder.create(iox2.ServiceType.Ipc)
        try:
            self.node.try_cleanup_dead_nodes()
        except Exception as e:  # cleanup is best effort; a failure is logged, not fatal
            log.info("cleanup of dead iceoryx2 nodes failed: %r", e)
        u8 = iox2.Slice[ctypes.c_uint8]

        def name(leaf):
            return iox2.ServiceName.new("%s/%s" % (prefix, leaf))

        frames = (
            self.node.service_builder(name("frames"))
            .publish_subscribe(u8)
            .user_header(L.FrameHeader)
            .max_publishers(L.FRAMES_MAX_PUBLISHERS)
            .max_subscribers(L.FRAMES_MAX_SUBSCRIBERS)
            .subscriber_max_buffer_size(L.FRAMES_SUBSCRIBER_BUFFER)
            .subscriber_max_borrowed_samples(L.FRAMES_MAX_BORROWED)
            .history_size(0)
            .enable_safe_overflow(True)
            .open_or_create()
        )
        self.frames = frames.subscriber_builder().create()
        keyframes = (
            self.node.service_builder(name("keyframes"))
            .publish_subscribe(L.KeyframeNotice)
            .max_publishers(L.KEYFRAMES_MAX_PUBLISHERS)
            .max_subscribers(L.KEYFRAMES_MAX_SUBSCRIBERS)
            .subscriber_max_buffer_size(L.KEYFRAMES_SUBSCRIBER_BUFFER)
            .subscriber_max_borrowed_samples(L.KEYFRAMES_MAX_BORROWED)
            .history_size(0)
            .enable_safe_overflow(True)
            .open_or_create()
        )
        self.keyframes = keyframes.subscriber_builder().buffer_size(L.KEYFRAMES_SUBSCRIBER_BUFFER).create()
        queries = (
            self.node.service_builder(name("queries"))
            .publish_subscribe(L.QuerySet)
            .max_publishers(L.QUERIES_MAX_PUBLISHERS)
            .max_subscribers(L.QUERIES_MAX_SUBSCRIBERS)
            .subscriber_max_buffer_size(L.QUERIES_SUBSCRIBER_BUFFER)
            .subscriber_max_borrowed_samples(L.QUERIES_MAX_BORROWED)
            .history_size(L.QUERIES_HISTORY)
            .enable_safe_overflow(True)
            .open_or_create()
        )
        self.queries = queries.subscriber_builder().create()
        self.detections_service = (
            self.node.service_builder(name("detections"))
            .publish_subscribe(u8)
            .user_header(L.DetectionHeader)
            .max_publishers(L.DETECTIONS_MAX_PUBLISHERS)
            .max_subscribers(L.DETECTIONS_MAX_SUBSCRIBERS)
            .subscriber_max_buffer_size(L.DETECTIONS_SUBSCRIBER_BUFFER)
            .subscriber_max_borrowed_samples(L.DETECTIONS_MAX_BORROWED)
            .history_size(0)
            .enable_safe_overflow(True)
            .open_or_create()
        )
        # Created on the first answer, sized for it; PowerOfTwo grows it for larger query sets.
        self.detections = None

        def event(leaf, notifiers, listeners):
            return (
                self.node.service_builder(name(leaf))
                .event()
                .max_notifiers(notifiers)
                .max_listeners(listeners)
                .open_or_create()
            )

        self.detections_ready = event(
            "detections/ready", L.DETECTIONS_READY_MAX_NOTIFIERS, L.DETECTIONS_READY_MAX_LISTENERS
        ).notifier_builder().create()
        self.listeners = [
            event("keyframes/ready", L.KEYFRAMES_READY_MAX_NOTIFIERS, L.KEYFRAMES_READY_MAX_LISTENERS)
            .listener_builder()
            .create(),
            event("frames/ready", L.FRAMES_READY_MAX_NOTIFIERS, L.FRAMES_READY_MAX_LISTENERS)
            .listener_builder()
            .create(),
        ]
        # Signals stay Python's (the stop flag); the timeout bounds every wait.
        self.waitset = (
            iox2.WaitSetBuilder.new().signal_handling_mode(iox2.SignalHandlingMode.Disabled).create(iox2.ServiceType.Ipc)
        )
        self.guards = [self.waitset.attach_notification(x) for x in self.listeners]

    def _receive(self, sub, state, what):
        try:
            return sub.receive()
        except Exception as e:
            state.c.receive_errors += 1
            n = state.c.receive_errors
            if n & (n - 1) == 0:
                log.warning("%s receive failed (%d so far): %r", what, n, e)
            return None

    def drain(self, state, now):
        """Takes what has arrived, frames first (a notice's frame precedes it). True if any."""
        got = False
        for _ in range(DRAIN_LIMIT):
            s = self._receive(self.frames, state, "frames")
            if s is None:
                break
            got = True
            try:
                header = L.FrameHeader.from_buffer_copy(ctypes.string_at(s.user_header_ptr, L.FRAME_HEADER_SIZE))
                payload = s.payload()
                base = payload.as_ptr()
                state.on_frame(header, payload.len(), lambda off, n: ctypes.string_at(base + off, n))
            finally:
                # Never hold the sensor's memory: release the sample now, not at garbage collection.
                s.delete()
        newest = None
        for _ in range(DRAIN_LIMIT):
            s = self._receive(self.queries, state, "queries")
            if s is None:
                break
            got = True
            newest = L.QuerySet.from_buffer_copy(ctypes.string_at(s.payload_ptr, L.QUERY_SET_SIZE))
            s.delete()
        if newest is not None:
            state.on_queries(newest)
        for _ in range(DRAIN_LIMIT):
            s = self._receive(self.keyframes, state, "keyframes")
            if s is None:
                break
            got = True
            notice = L.KeyframeNotice.from_buffer_copy(ctypes.string_at(s.payload_ptr, L.KEYFRAME_NOTICE_SIZE))
            s.delete()
            state.on_notice(notice, now)
        return got

    def publish(self, state, header, masks):
        iox2 = self.iox2
        n = masks.nbytes
        if self.detections is None:
            try:
                self.detections = (
                    self.detections_service.publisher_builder()
                    .initial_max_slice_len(max(1, n))
                    .allocation_strategy(iox2.AllocationStrategy.PowerOfTwo)
                    .max_loaned_samples(1)
                    .create()
                )
            except Exception as e:  # the only fatal error after start: nowhere to answer
                raise StartError("detections publisher: %r" % e) from e
            log.info("detections publisher created (%d bytes per answer)", n)
        try:
            sample = self.detections.loan_slice_uninit(n)
            ctypes.memmove(sample.user_header_ptr, ctypes.byref(header), L.DETECTION_HEADER_SIZE)
            ctypes.memmove(sample.payload_ptr, masks.ctypes.data, n)
            sample.assume_init().send()
        except Exception as e:
            state.c.publish_failures += 1
            k = state.c.publish_failures
            if k & (k - 1) == 0:
                log.warning("detection for frame %d not sent (%d so far): %r", header.frame_id, k, e)
            return
        state.c.detections_published += 1
        try:
            self.detections_ready.notify()
        except Exception as e:  # a wake-up carries no data: the agent's tick still drains
            log.debug("detections/ready not notified: %r", e)

    def wait(self, timeout_s):
        """Sleeps until a frame or a notice is announced, or `timeout_s`; consumes the wake-ups."""
        try:
            self.waitset.wait_and_process_with_timeout(self.iox2.Duration.from_secs_f64(timeout_s))
        except Exception as e:  # interrupted by a signal: the loop looks at the stop flag next
            log.debug("wait cut short: %r", e)
        for x in self.listeners:
            try:
                x.try_wait()
            except Exception as e:
                log.debug("wake-up not consumed: %r", e)


def status_line(state, model):
    c = state.c
    log.info(
        "model %s: frames %d (rejected %d), keyframes %d, published %d, frame gone %d, no frame %d, "
        "model errors %d, model ms max %.1f, rejects %s",
        model.name,
        c.frames_received,
        c.frames_rejected,
        c.keyframes_received,
        c.detections_published,
        c.keyframes_frame_gone,
        c.keyframes_no_frame,
        c.model_errors,
        c.model_time_ms_max,
        dict(c.rejects),
    )


def run(cfg, stop):
    """Runs until `stop()` is true. Returns the summary dict."""
    import iceoryx2 as iox2  # noqa: PLC0415 (the layout and the models work without it)

    d = cfg["detector"]
    model = vigil_models.load_model(cfg["model"]["name"], cfg["model"], cfg["colour"])
    if isinstance(model, vigil_models.ColourThresholdModel):
        log.info("colour model queries: %s", sorted(model.ranges))
    state = State(cfg)
    try:
        ports = Ports(iox2, d["service_prefix"])
    except Exception as e:  # iceoryx2 raises one exception class per failing call
        raise StartError("iceoryx2 services under %r: %r" % (d["service_prefix"], e)) from e
    log.info(
        "python detector ready: prefix %s, model %s, downscale %d, ring %d frames",
        d["service_prefix"],
        model.name,
        d["downscale"],
        d["frame_ring_frames"],
    )
    start = time.monotonic()
    last_status = start
    warned_unknown = None
    poll_s = d["poll_ms"] / 1000.0
    every = d["status_interval_s"]
    reason = "signal"
    while not stop():
        now = time.monotonic()
        busy = ports.drain(state, now)
        job = state.next_ready(time.monotonic())
        if job is not None:
            busy = True
            if isinstance(model, vigil_models.ColourThresholdModel) and warned_unknown != job[2]:
                unknown = [q for q in job[3] if not model.knows(q)]
                if unknown:
                    log.warning("colour model has no range for %s: their masks stay empty", unknown)
                warned_unknown = job[2]
            answer = state.answer(model, job)
            if answer is not None:
                ports.publish(state, *answer)
        if every > 0 and time.monotonic() - last_status >= every:
            status_line(state, model)
            last_status = time.monotonic()
        if not busy:
            ports.wait(poll_s if state.pending else IDLE_WAKE_S)
    log.info("detector stopping (%s)", reason)
    status_line(state, model)
    summary = {
        "stop_reason": reason,
        "model": model.name,
        "elapsed_s": round(time.monotonic() - start, 3),
        "counters": state.c.as_dict(),
    }
    # Release the ports before the node (iceoryx2 removes what this process created).
    ports.detections = None
    # The WaitSet's guards go before the WaitSet, the WaitSet before its listeners.
    ports.guards = None
    ports.waitset = None
    ports.listeners = None
    del ports
    return summary


def load_config(args):
    user = {}
    if args.config:
        try:
            with open(args.config, "rb") as f:
                user = tomllib.load(f)
        except (OSError, tomllib.TOMLDecodeError) as e:
            raise ConfigError("cannot read %s: %s" % (args.config, e)) from e
    overrides = {
        ("detector", "service_prefix"): args.prefix,
        ("detector", "downscale"): args.downscale,
        ("detector", "status_interval_s"): args.log_every,
        ("model", "name"): args.model,
        ("model", "weights"): args.weights,
        ("model", "device"): args.device,
    }
    for (section, key), v in overrides.items():
        if v is not None:
            user.setdefault(section, {})[key] = v
    return merge_config(user)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--config", help="TOML file (every key optional; see detector.toml)")
    p.add_argument("--prefix", help="service prefix (detector.service_prefix)")
    p.add_argument("--model", help="colour | sam3 | package.module:Class (model.name)")
    p.add_argument("--weights", help="model weights directory (model.weights)")
    p.add_argument("--device", help="model device, e.g. cuda or cpu (model.device)")
    p.add_argument("--downscale", type=int, help="mask downscale factor (detector.downscale)")
    p.add_argument("--log-every", type=float, help="seconds between status lines, 0 = none")
    p.add_argument("--print-default-config", action="store_true", help="print the defaults as JSON")
    args = p.parse_args(argv)
    logging.basicConfig(
        level=os.environ.get("VIGIL_DETECTOR_LOG", "INFO").upper(),
        stream=sys.stderr,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    if args.print_default_config:
        print(json.dumps(DEFAULTS, indent=2))
        return 0
    stopping = []

    def on_signal(signum, _frame):
        if not stopping:
            log.info("signal %d: stopping", signum)
        stopping.append(signum)

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        cfg = load_config(args)
        summary = run(cfg, lambda: bool(stopping))
    except (ConfigError, StartError, vigil_models.ModelUnavailable) as e:
        log.error("%s", e)
        return 2
    print(json.dumps(summary, sort_keys=True), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Vigil's shared-memory message layout, mirrored in ctypes (the Python side of `ipc_types`).

Every structure here is a byte-for-byte copy of a `#[repr(C)]` Rust struct in `ipc_types/src/`
with the same iceoryx2 type name (`type_name()`), so iceoryx2 accepts the Python and the Rust
ports as the same service types. `ipc_types/tests/python_layout.rs` parses the `_fields_` lists
of this file and fails when a field's name, order, offset or type differs from the Rust struct,
or when a constant below differs from its Rust counterpart; the asserts at the end of this file
fail at import when the ctypes sizes differ from the sizes the Rust side asserts at compile time.
Change both sides together and bump LAYOUT_VERSION on both.

This module depends on the standard library only (ctypes), so the layout can be checked and
decoded without iceoryx2 installed. The validation functions return a reject reason (a short
stable string, used as a counter name) or None; they never raise on bad input.
"""

import ctypes

# ipc_types::LAYOUT_VERSION: every receiver rejects other versions.
LAYOUT_VERSION = 2
# ipc_types::frame::COLOR_FORMAT_RGB8 / DEPTH_FORMAT_U16.
COLOR_FORMAT_RGB8 = 1
DEPTH_FORMAT_U16 = 1
# ipc_types::detection::MASK_FORMAT_U8_LIKELIHOOD.
MASK_FORMAT_U8_LIKELIHOOD = 1
# ipc_types::queries::MAX_QUERIES / MAX_QUERY_BYTES.
MAX_QUERIES = 16
MAX_QUERY_BYTES = 64

# Sizes the Rust side asserts at compile time (`const _: () = assert!(size_of::<..>() == ..)`).
FRAME_HEADER_SIZE = 184
DETECTION_HEADER_SIZE = 64
KEYFRAME_NOTICE_SIZE = 104
QUERY_SET_SIZE = 1040

# Quality of service of each service, as ipc_types/src/services.rs creates them. iceoryx2 fixes
# these when the first process creates a service; an opener with other values may be refused
# (overflow behaviour must match exactly), so whoever starts first, every process agrees.
FRAMES_MAX_PUBLISHERS = 2
FRAMES_MAX_SUBSCRIBERS = 3
FRAMES_SUBSCRIBER_BUFFER = 4
FRAMES_MAX_BORROWED = 2
DETECTIONS_MAX_PUBLISHERS = 2
DETECTIONS_MAX_SUBSCRIBERS = 3
DETECTIONS_SUBSCRIBER_BUFFER = 16
DETECTIONS_MAX_BORROWED = 2
KEYFRAMES_MAX_PUBLISHERS = 2
KEYFRAMES_MAX_SUBSCRIBERS = 4
KEYFRAMES_SUBSCRIBER_BUFFER = 64
KEYFRAMES_MAX_BORROWED = 4
QUERIES_MAX_PUBLISHERS = 2
QUERIES_MAX_SUBSCRIBERS = 4
QUERIES_SUBSCRIBER_BUFFER = 4
QUERIES_MAX_BORROWED = 2
QUERIES_HISTORY = 1
# Wake-up event services beside the data services (LAYOUT_VERSION 2): the detector listens on
# `frames/ready` and `keyframes/ready` and notifies `detections/ready` after every answer.
FRAMES_READY_MAX_NOTIFIERS = 4
FRAMES_READY_MAX_LISTENERS = 4
KEYFRAMES_READY_MAX_NOTIFIERS = 2
KEYFRAMES_READY_MAX_LISTENERS = 4
DETECTIONS_READY_MAX_NOTIFIERS = 2
DETECTIONS_READY_MAX_LISTENERS = 3


class FrameHeader(ctypes.Structure):
    """ipc_types::FrameHeader: user header of one RGB-D frame on `<prefix>/frames`."""

    _fields_ = [
        ("layout_version", ctypes.c_uint32),
        ("color_format", ctypes.c_uint32),
        ("frame_id", ctypes.c_uint64),
        ("stream_id", ctypes.c_uint64),
        ("run_id", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("width_px", ctypes.c_uint32),
        ("height_px", ctypes.c_uint32),
        ("depth_format", ctypes.c_uint32),
        ("payload_crc32", ctypes.c_uint32),
        ("depth_m_per_unit", ctypes.c_double),
        ("fx_px", ctypes.c_double),
        ("fy_px", ctypes.c_double),
        ("cx_px", ctypes.c_double),
        ("cy_px", ctypes.c_double),
        ("world_from_camera_translation_m", ctypes.c_double * 3),
        ("world_from_camera_quat_xyzw", ctypes.c_double * 4),
        ("color_offset_bytes", ctypes.c_uint64),
        ("color_len_bytes", ctypes.c_uint64),
        ("depth_offset_bytes", ctypes.c_uint64),
        ("depth_len_bytes", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        return "vigil_FrameHeader"


class DetectionHeader(ctypes.Structure):
    """ipc_types::DetectionHeader: user header of one answer on `<prefix>/detections`."""

    _fields_ = [
        ("layout_version", ctypes.c_uint32),
        ("mask_format", ctypes.c_uint32),
        ("frame_id", ctypes.c_uint64),
        ("stream_id", ctypes.c_uint64),
        ("run_id", ctypes.c_uint64),
        ("query_set_version", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("mask_width_px", ctypes.c_uint32),
        ("mask_height_px", ctypes.c_uint32),
        ("mask_count", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
    ]

    @staticmethod
    def type_name() -> str:
        return "vigil_DetectionHeader"


class KeyframeNotice(ctypes.Structure):
    """ipc_types::KeyframeNotice: payload of `<prefix>/keyframes` (the agent kept this frame)."""

    _fields_ = [
        ("layout_version", ctypes.c_uint32),
        ("payload_crc32", ctypes.c_uint32),
        ("frame_id", ctypes.c_uint64),
        ("stream_id", ctypes.c_uint64),
        ("run_id", ctypes.c_uint64),
        ("stamp_ns", ctypes.c_uint64),
        ("keyframe_index", ctypes.c_uint64),
        ("world_from_camera_translation_m", ctypes.c_double * 3),
        ("world_from_camera_quat_xyzw", ctypes.c_double * 4),
    ]

    @staticmethod
    def type_name() -> str:
        return "vigil_KeyframeNotice"


class QuerySet(ctypes.Structure):
    """ipc_types::QuerySet: payload of `<prefix>/queries` (history 1), the active text queries."""

    _fields_ = [
        ("layout_version", ctypes.c_uint32),
        ("count", ctypes.c_uint32),
        ("version", ctypes.c_uint64),
        ("texts", ctypes.c_uint8 * 64 * 16),
    ]

    @staticmethod
    def type_name() -> str:
        return "vigil_QuerySet"


# The sizes Rust asserts; a ctypes edit that changes them fails here, at import.
assert ctypes.sizeof(FrameHeader) == FRAME_HEADER_SIZE, ctypes.sizeof(FrameHeader)
assert ctypes.sizeof(DetectionHeader) == DETECTION_HEADER_SIZE, ctypes.sizeof(DetectionHeader)
assert ctypes.sizeof(KeyframeNotice) == KEYFRAME_NOTICE_SIZE, ctypes.sizeof(KeyframeNotice)
assert ctypes.sizeof(QuerySet) == QUERY_SET_SIZE, ctypes.sizeof(QuerySet)
for _t in (FrameHeader, DetectionHeader, KeyframeNotice, QuerySet):
    assert ctypes.alignment(_t) == 8, (_t.__name__, ctypes.alignment(_t))
assert QuerySet.texts.size == MAX_QUERIES * MAX_QUERY_BYTES


def check_frame(h: FrameHeader, payload_len: int, max_side_px: int):
    """Why a frame cannot be used (a counter name), or None. Mirrors the agent's ingest checks
    that matter to a detector: versions, formats, sizes, offsets inside the payload."""
    if h.layout_version != LAYOUT_VERSION:
        return "layout_version"
    if h.color_format != COLOR_FORMAT_RGB8 or h.depth_format != DEPTH_FORMAT_U16:
        return "format"
    w, hh = h.width_px, h.height_px
    if w == 0 or hh == 0 or w > max_side_px or hh > max_side_px:
        return "dimensions"
    if h.color_len_bytes != w * hh * 3 or h.depth_len_bytes != w * hh * 2:
        return "lengths"
    for off, n in ((h.color_offset_bytes, h.color_len_bytes), (h.depth_offset_bytes, h.depth_len_bytes)):
        if off + n > payload_len:
            return "offsets"
    return None


def check_notice(n: KeyframeNotice):
    """Why a keyframe notice cannot be used, or None."""
    if n.layout_version != LAYOUT_VERSION:
        return "layout_version"
    return None


def decode_queries(q: QuerySet):
    """(version, [texts]) of a query set, or (reason, None) when it is unusable.

    Unlike the Rust side (which skips a bad entry), a set with an entry that is not UTF-8 is
    rejected whole: masks must be in the set's order, one per declared query."""
    if q.layout_version != LAYOUT_VERSION:
        return "layout_version", None
    if q.count > MAX_QUERIES:
        return "count", None
    texts = []
    for i in range(q.count):
        raw = bytes(q.texts[i])
        raw = raw.split(b"\0", 1)[0]
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            return "utf8", None
        if not text.strip():
            return "empty_text", None
        texts.append(text)
    return q.version, texts


def encode_queries(version: int, texts) -> QuerySet:
    """A QuerySet for `texts` (tests and tools). Raises ValueError on what Rust refuses."""
    if len(texts) > MAX_QUERIES:
        raise ValueError("%d queries, at most %d" % (len(texts), MAX_QUERIES))
    q = QuerySet()
    q.layout_version = LAYOUT_VERSION
    q.version = version
    q.count = len(texts)
    for i, t in enumerate(texts):
        b = t.strip().encode("utf-8")
        if not b or len(b) > MAX_QUERY_BYTES:
            raise ValueError("query %r is empty or longer than %d bytes" % (t, MAX_QUERY_BYTES))
        ctypes.memmove(ctypes.addressof(q.texts[i]), b, len(b))
    return q

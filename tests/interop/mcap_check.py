#!/usr/bin/env python3
"""Independent check of Vigil's run logs with the reference MCAP readers.

  mcap_check.py finished FILE            every channel decodes (CRCs validated; mcap-protobuf-support from the
                                         file's own descriptors, foxglove-schemas-protobuf's
                                         precompiled classes, json); every JSON message is valid
                                         under its channel's jsonschema (the jsonschema package,
                                         draft 7); image sizes, transform
                                         count, cluster boxes vs the status, metadata, summary
  mcap_check.py patrol FILE SENT         a finished patrol judged by a VLM: as `finished`, and its
                                         verdicts and VLM exchanges are there and valid (every
                                         exchange answered, every verdict decided, SENT exchanges:
                                         as many as the agent says it had)
  mcap_check.py crashed FILE EXPECTED    a SIGKILLed agent's file: NonSeekingReader reads
                                         EXPECTED messages (those of the closed chunks)
  mcap_check.py recovered FILE           `vigil logs recover` output: a seeking reader with the
                                         summary reads it whole

Prints one JSON line of figures; exits non-zero with the reason on a failed check.
"""
import json
import math
import struct
import sys
from collections import Counter

import cv2
import numpy as np

from jsonschema import Draft7Validator
from mcap.reader import NonSeekingReader, make_reader
from mcap_protobuf.decoder import DecoderFactory
from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

TYPED = {
    "foxglove.CameraCalibration": CameraCalibration,
    "foxglove.CompressedImage": CompressedImage,
    "foxglove.FrameTransform": FrameTransform,
    "foxglove.Log": Log,
    "foxglove.PointCloud": PointCloud,
    "foxglove.RawImage": RawImage,
    "foxglove.SceneUpdate": SceneUpdate,
}


def fail(msg):
    sys.exit("mcap_check: FAIL: " + msg)


def jpeg_size(data):
    """(width, height) from the SOF marker of a baseline or progressive JPEG."""
    if data[:2] != b"\xff\xd8":
        return None
    i = 2
    while i + 9 < len(data):
        if data[i] != 0xFF:
            return None
        marker, length = data[i + 1], struct.unpack(">H", data[i + 2:i + 4])[0]
        if marker in (0xC0, 0xC1, 0xC2):
            h, w = struct.unpack(">HH", data[i + 5:i + 9])
            return w, h
        i += 2 + length
    return None


def finished(path, patrol=None):
    factory = DecoderFactory()
    verdicts, exchanges = [], []
    decoders = {}
    validators = {}
    validated = Counter()
    topics = Counter()
    keyframes = {}
    color, depth, transforms = [], [], 0
    scenes, statuses, logs, clouds = [], [], 0, 0
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            fail("no summary / statistics in a finished file")
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        for schema, channel, message in reader.iter_messages():
            topics[channel.topic] += 1
            if channel.message_encoding == "protobuf":
                key = schema.id
                if key not in decoders:
                    decoders[key] = factory.decoder_for("protobuf", schema)
                dynamic = decoders[key](message.data)
                typed = TYPED[schema.name].FromString(message.data)
                if dynamic.SerializeToString() != typed.SerializeToString():
                    fail("%s: dynamic and precompiled decodes differ" % channel.topic)
                msg = typed
            elif channel.message_encoding == "json":
                if schema is None or schema.encoding != "jsonschema":
                    fail("%s: JSON channel without a jsonschema" % channel.topic)
                msg = json.loads(message.data)
                if schema.id not in validators:
                    doc = json.loads(schema.data)
                    Draft7Validator.check_schema(doc)
                    if doc.get("title") != schema.name:
                        fail("%s: schema %s titled %r" % (channel.topic, schema.name, doc.get("title")))
                    validators[schema.id] = Draft7Validator(doc)
                errors = sorted(validators[schema.id].iter_errors(msg), key=lambda e: list(e.path))
                if errors:
                    e = errors[0]
                    fail("%s: message %d not valid under %s: %s at %s (%d errors)"
                         % (channel.topic, message.sequence, schema.name, e.message,
                            "/".join(map(str, e.path)), len(errors)))
                validated[schema.name] += 1
            else:
                fail("%s: unexpected encoding %s" % (channel.topic, channel.message_encoding))
            t = channel.topic
            if t == "/vigil/keyframe":
                keyframes[message.sequence] = msg
            elif t == "/vigil/keyframe/color":
                color.append((message.sequence, msg))
            elif t == "/vigil/keyframe/depth":
                depth.append((message.sequence, msg))
            elif t == "/tf":
                transforms += 1
                q = msg.rotation
                if abs(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w - 1) > 1e-3:
                    fail("non-unit rotation in /tf")
            elif t == "/vigil/clusters":
                scenes.append(msg)
            elif t == "/vigil/status":
                statuses.append(msg)
            elif t == "/vigil/log":
                logs += 1
            elif t == "/vigil/verdicts":
                verdicts.append(msg)
            elif t == "/vigil/vlm":
                exchanges.append(msg)
            elif t.startswith("/vigil/map_points/"):
                clouds += 1
                if len(msg.data) != msg.point_stride * (len(msg.data) // max(msg.point_stride, 1)):
                    fail("point cloud data not a multiple of its stride")
    if summary.statistics.message_count != sum(topics.values()):
        fail("statistics say %d messages, read %d" % (summary.statistics.message_count, sum(topics.values())))
    for name in ("vigil.run", "vigil.config"):
        if name not in metadata:
            fail("metadata record %s missing" % name)
    if not keyframes:
        fail("no keyframes")
    for seq, img in color:
        k = keyframes.get(seq)
        size = jpeg_size(img.data)
        if img.format != "jpeg" or k is None or size != (k["width_px"], k["height_px"]):
            fail("keyframe colour %s: jpeg size %s vs %s" % (seq, size, k and (k["width_px"], k["height_px"])))
    nonzero_depth = 0
    for seq, img in depth:
        k = keyframes.get(seq)
        d = k["depth_decimation"]
        w, h = -(-k["width_px"] // d), -(-k["height_px"] // d)
        # A 16-bit grayscale PNG (foxglove.CompressedImage), decoded by OpenCV: an independent
        # PNG decoder, as a Foxglove user's tools would use.
        px = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_UNCHANGED)
        if img.format != "png" or px is None or px.dtype != np.uint16 or px.shape != (h, w):
            fail("keyframe depth %s: format %s, decoded %s (want %dx%d uint16)"
                 % (seq, img.format, None if px is None else (px.shape, px.dtype), w, h))
        if px.any():
            nonzero_depth += 1
    # A keyframe facing nothing in range has no depth; most see something.
    if nonzero_depth < len(depth) // 2:
        fail("only %d of %d keyframe depth images have a pixel of depth" % (nonzero_depth, len(depth)))
    if transforms < len(keyframes):
        fail("%d transforms for %d keyframes" % (transforms, len(keyframes)))
    if not scenes or not statuses:
        fail("no cluster scene or status")
    # The last snapshot: scene boxes are the status's clusters.
    scene, status = scenes[-1], statuses[-1]
    boxes = {}
    for e in scene.entities:
        if len(e.cubes) != 1:
            fail("entity %s has %d cubes" % (e.id, len(e.cubes)))
        c = e.cubes[0]
        for v in (c.pose.position.x, c.pose.position.y, c.pose.position.z, c.size.x, c.size.y, c.size.z):
            if not math.isfinite(v):
                fail("non-finite box")
        boxes[e.id] = c
    for cl in status["clusters"]:
        c = boxes.get("%s/%s" % (cl["query"], cl["cluster_id"]))
        if c is None:
            fail("status cluster %s/%s has no box" % (cl["query"], cl["cluster_id"]))
        centre = [(a + b) / 2 for a, b in zip(cl["min_m"], cl["max_m"])]
        got = [c.pose.position.x, c.pose.position.y, c.pose.position.z]
        if max(abs(a - b) for a, b in zip(centre, got)) > 1e-9:
            fail("box centre %s != status %s" % (got, centre))
    if len(boxes) != len(status["clusters"]):
        fail("%d boxes vs %d status clusters" % (len(boxes), len(status["clusters"])))
    if logs == 0:
        fail("no log lines")
    needed = ["vigil.Keyframe", "vigil.Detection", "vigil.AgentStatus"]
    if patrol is not None:
        needed += ["vigil.Verdict", "vigil.VlmExchange"]
        if len(exchanges) != patrol:
            fail("%d VLM exchanges in the log, the agent had %d" % (len(exchanges), patrol))
        for v in verdicts:
            if v["state"] not in ("Changed", "Unchanged", "Unverified"):
                fail("verdict %s/%s left %r" % (v["query"], v["cluster_id"], v["state"]))
        if not any(v["decided_by"] == "vlm" for v in verdicts):
            fail("no verdict decided by the VLM in a patrol that asked it")
        failed = [x for x in exchanges if not x["ok"]]
        if failed:
            fail("%d VLM exchanges failed, first: %s" % (len(failed), failed[0].get("error")))
    for name in needed:
        if validated[name] == 0:
            fail("no %s message validated" % name)
    return {
        "messages": sum(topics.values()),
        "keyframes": len(keyframes),
        "color_images": len(color),
        "depth_images": len(depth),
        "transforms": transforms,
        "cluster_boxes": len(boxes),
        "point_clouds": clouds,
        "log_lines": logs,
        "verdicts": len(verdicts),
        "vlm_verdicts": sum(v["decided_by"] == "vlm" for v in verdicts),
        "vlm_exchanges": len(exchanges),
        "json_validated": dict(sorted(validated.items())),
        "topics": dict(sorted(topics.items())),
    }


def crashed(path, expected):
    n, topics, error = 0, Counter(), None
    with open(path, "rb") as f:
        try:
            for _schema, channel, _message in NonSeekingReader(f).iter_messages(log_time_order=False):
                n += 1
                topics[channel.topic] += 1
        except Exception as e:  # the truncated tail
            error = "%s: %s" % (type(e).__name__, e)
    if n != expected:
        fail("NonSeekingReader read %d messages, the closed chunks hold %d (%s)" % (n, expected, error))
    if topics["/vigil/keyframe"] == 0:
        fail("no keyframe survived the kill")
    return {"messages": n, "keyframes": topics["/vigil/keyframe"], "tail": error}


def recovered(path):
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        if summary is None:
            fail("recovered file has no summary")
        n = sum(1 for _ in reader.iter_messages())
    if n != summary.statistics.message_count:
        fail("recovered: %d messages read, statistics say %d" % (n, summary.statistics.message_count))
    return {"messages": n, "chunks": summary.statistics.chunk_count}


def main():
    mode, path = sys.argv[1], sys.argv[2]
    if mode == "finished":
        out = finished(path)
    elif mode == "patrol":
        out = finished(path, patrol=int(sys.argv[3]))
    elif mode == "crashed":
        out = crashed(path, int(sys.argv[3]))
    elif mode == "recovered":
        out = recovered(path)
    else:
        fail("unknown mode " + mode)
    print(json.dumps({"mode": mode, "file": path, **out}))


if __name__ == "__main__":
    main()

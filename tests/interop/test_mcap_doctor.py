"""Tests of tests/interop/mcap_doctor.py: small MCAP files from the Python `mcap` writer pass
clean, and each specific corruption is reported with its own message.

  target/interop-venv/bin/python -m unittest -v tests/interop/test_mcap_doctor.py
"""
import contextlib
import io
import json
import os
import struct
import sys
import tempfile
import unittest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import mcap_doctor as md  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap.writer import CompressionType, Writer  # noqa: E402


def build(compression=CompressionType.ZSTD, chunk_size=400, data_crcs=True, messages=60):
    """Bytes of a valid MCAP: 2 schemas, 3 channels, messages in several chunks, one
    attachment, one metadata record, every index and summary offset."""
    out = io.BytesIO()
    w = Writer(out, chunk_size=chunk_size, compression=compression, enable_data_crcs=data_crcs)
    w.start(profile="", library="test_mcap_doctor")
    s1 = w.register_schema("a.Pose", "jsonschema", b'{"type":"object"}')
    s2 = w.register_schema("a.Log", "jsonschema", b'{"type":"object","x":1}')
    chans = [w.register_channel("/pose", "json", s1), w.register_channel("/log", "json", s2, {"k": "v"}),
             w.register_channel("/raw", "json", s1)]
    for i in range(messages):
        c = chans[i % 3]
        w.add_message(c, log_time=1000 + 10 * i, publish_time=1000 + 10 * i, sequence=i,
                      data=b'{"i":%d,"pad":"%s"}' % (i, b"x" * (i % 7)))
    w.add_attachment(create_time=5, log_time=1005, name="cal.json", media_type="application/json", data=b"{}")
    w.add_metadata("run", {"site": "office"})
    w.finish()
    return bytearray(out.getvalue())


def recs(buf, start=8):
    """(offset, opcode, content length) of the top-level records (a test helper only)."""
    out, pos = [], start
    while pos + 9 <= len(buf):
        op = buf[pos]
        (n,) = struct.unpack_from("<Q", buf, pos + 1)
        out.append((pos, op, n))
        if op == md.OP_FOOTER:
            break
        pos += 9 + n
    return out


def first(buf, op):
    return next(r for r in recs(buf) if r[1] == op)


def doctor(buf, **kw):
    with tempfile.NamedTemporaryFile(suffix=".mcap", delete=False) as f:
        f.write(bytes(buf))
        path = f.name
    try:
        return md.check_file(path, **kw)
    finally:
        os.unlink(path)


def messages(rep, kind="errors"):
    return [e["message"] for e in rep[kind]]


class CleanFiles(unittest.TestCase):
    def test_zstd_lz4_none_pass_clean(self):
        for comp in (CompressionType.ZSTD, CompressionType.LZ4, CompressionType.NONE):
            with self.subTest(compression=comp):
                buf = build(comp)
                rep = doctor(buf)
                self.assertEqual(rep["errors"], [])
                self.assertEqual(rep["warnings"], [])
                self.assertTrue(rep["ok"])
                # the doctor's own parse agrees with the reference reader
                r = make_reader(io.BytesIO(bytes(buf)))
                n = sum(1 for _ in r.iter_messages())
                s = r.get_summary()
                self.assertEqual(rep["counts"]["messages"], n)
                self.assertEqual(rep["counts"]["chunks"], len(s.chunk_indexes))
                self.assertGreater(rep["counts"]["chunks"], 3)
                self.assertEqual(rep["counts"]["attachments"], 1)
                self.assertEqual(rep["counts"]["metadata"], 1)

    def test_cli_exit_status_and_json(self):
        buf = build()
        with tempfile.TemporaryDirectory() as d:
            good, bad = os.path.join(d, "good.mcap"), os.path.join(d, "bad.mcap")
            with open(good, "wb") as f:
                f.write(bytes(buf))
            with open(bad, "wb") as f:
                f.write(bytes(buf[: len(buf) // 2]))
            out, err = io.StringIO(), io.StringIO()
            with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                self.assertEqual(md.main([good, "--json"]), 0)
                self.assertEqual(md.main([bad]), 1)
                self.assertEqual(md.main([os.path.join(d, "missing.mcap")]), 2)
            self.assertTrue(json.loads(out.getvalue().split("\n}\n")[0] + "\n}")["ok"])
            self.assertIn("Doctor command failed: encountered 1 errors", out.getvalue())
            self.assertIn("cannot read", err.getvalue())


class Corruptions(unittest.TestCase):
    def test_flipped_byte_in_uncompressed_chunk_is_a_crc_error(self):
        buf = build(CompressionType.NONE)
        off, _, n = first(buf, md.OP_CHUNK)
        buf[off + 9 + n - 3] ^= 0x01  # inside the last message's payload
        errs = messages(doctor(buf))
        self.assertTrue(any(e.startswith("invalid CRC:") for e in errs), errs)
        # the data section CRC sees it too
        self.assertTrue(any(e.startswith("Data section CRC mismatch") for e in errs), errs)

    def test_flipped_byte_in_zstd_chunk_is_reported(self):
        buf = build(CompressionType.ZSTD)
        off, _, n = first(buf, md.OP_CHUNK)
        buf[off + 9 + n - 6] ^= 0x5A  # inside the compressed stream
        errs = messages(doctor(buf))
        self.assertTrue(any(e.startswith(("invalid CRC:", "Could not decompress", "Uncompressed chunk data size"))
                            for e in errs), errs)

    def test_truncated_mid_record_is_fatal(self):
        buf = build()
        off, _, n = recs(buf)[5]
        rep = doctor(buf[: off + 9 + n // 2])
        self.assertTrue(rep["fatal"])
        self.assertTrue(any(e.startswith("Failed to read next token") for e in messages(rep)), messages(rep))

    def test_truncated_at_record_boundary_lacks_data_end_and_footer(self):
        buf = build()
        off = first(buf, md.OP_DATA_END)[0]
        errs = messages(doctor(buf[:off]))
        self.assertIn("File does not contain a DataEnd record (last record was Metadata)", errs)
        self.assertIn("File does not contain a Footer record (last record was Metadata)", errs)

    def test_missing_trailing_magic(self):
        errs = messages(doctor(build()[:-8]))
        self.assertTrue(any("magic" in e for e in errs), errs)

    def test_wrong_statistics_message_count(self):
        buf = build()
        off = first(buf, md.OP_STATISTICS)[0]
        (count,) = struct.unpack_from("<Q", buf, off + 9)
        struct.pack_into("<Q", buf, off + 9, count + 1)
        errs = messages(doctor(buf))
        self.assertIn("Statistics has message count %d, but actual number of messages is %d" % (count + 1, count), errs)
        self.assertTrue(any(e.startswith("Summary CRC mismatch") for e in errs), errs)

    def test_wrong_statistics_chunk_count(self):
        buf = build()
        off = first(buf, md.OP_STATISTICS)[0]
        # message_count u64, schema_count u16, channel_count u32, attachment u32, metadata u32, chunk u32
        pos = off + 9 + 8 + 2 + 4 + 4 + 4
        (chunks,) = struct.unpack_from("<I", buf, pos)
        struct.pack_into("<I", buf, pos, chunks - 1)
        errs = messages(doctor(buf))
        self.assertIn("Statistics has chunk_count %d, but the file has %d" % (chunks - 1, chunks), errs)

    def test_chunk_index_offset_off_by_one(self):
        buf = build()
        off = first(buf, md.OP_CHUNK_INDEX)[0]
        pos = off + 9 + 16  # after message_start_time, message_end_time
        (start,) = struct.unpack_from("<Q", buf, pos)
        struct.pack_into("<Q", buf, pos, start + 1)
        errs = messages(doctor(buf))
        self.assertTrue(any(e.startswith("Chunk index points to offset %d" % (start + 1)) for e in errs), errs)
        # and the chunk at the real offset has no index now
        self.assertTrue(any("chunks have no chunk index" in e for e in errs), errs)

    def test_chunk_index_times_and_sizes(self):
        buf = build()
        off = first(buf, md.OP_CHUNK_INDEX)[0]
        (t0,) = struct.unpack_from("<Q", buf, off + 9)
        struct.pack_into("<Q", buf, off + 9, t0 + 1)
        errs = messages(doctor(buf))
        self.assertTrue(any(e.endswith("but its chunk index has message start time %d" % (t0 + 1)) for e in errs), errs)

    def test_message_index_pointing_elsewhere(self):
        buf = build(CompressionType.NONE)
        off, _, _ = first(buf, md.OP_MESSAGE_INDEX)
        # channel_id u16, then u32 byte length, then (timestamp u64, offset u64) entries
        pos = off + 9 + 2 + 4 + 8
        (moff,) = struct.unpack_from("<Q", buf, pos)
        struct.pack_into("<Q", buf, pos, moff + 3)
        rep = doctor(buf)
        errs, warns = messages(rep), messages(rep, "warnings")
        self.assertTrue(any("where no message record starts" in e for e in errs), errs)
        self.assertTrue(any(w.startswith("No MessageIndex entry found for message channel") for w in warns), warns)

    def test_message_index_wrong_timestamp(self):
        buf = build(CompressionType.NONE)
        off, _, _ = first(buf, md.OP_MESSAGE_INDEX)
        pos = off + 9 + 2 + 4
        (ts,) = struct.unpack_from("<Q", buf, pos)
        struct.pack_into("<Q", buf, pos, ts + 1)
        errs = messages(doctor(buf))
        self.assertTrue(any(e.startswith("MessageIndex entry for channel") and "has timestamp %d" % (ts + 1) in e
                            for e in errs), errs)

    def test_chunk_message_end_time(self):
        buf = build(CompressionType.NONE)
        off = first(buf, md.OP_CHUNK)[0]
        (t1,) = struct.unpack_from("<Q", buf, off + 9 + 8)
        struct.pack_into("<Q", buf, off + 9 + 8, t1 + 7)
        errs = messages(doctor(buf))
        self.assertIn("Chunk.message_end_time %d does not match the latest message log time %d" % (t1 + 7, t1), errs)

    def test_summary_offset_and_footer(self):
        buf = build()
        so = first(buf, md.OP_SUMMARY_OFFSET)[0]
        (g,) = struct.unpack_from("<Q", buf, so + 9 + 1)
        struct.pack_into("<Q", buf, so + 9 + 1, g + 2)
        errs = messages(doctor(buf))
        self.assertTrue(any(e.startswith("Summary Offset for") for e in errs), errs)
        buf = build()
        foot = first(buf, md.OP_FOOTER)[0]
        (ss,) = struct.unpack_from("<Q", buf, foot + 9)
        struct.pack_into("<Q", buf, foot + 9, ss + 9)
        errs = messages(doctor(buf))
        self.assertTrue(any(e.startswith("Footer.summary_start %d" % (ss + 9)) for e in errs), errs)

    def test_attachment_and_metadata_index(self):
        buf = build()
        ai = first(buf, md.OP_ATTACHMENT_INDEX)[0]
        (length,) = struct.unpack_from("<Q", buf, ai + 9 + 8)
        struct.pack_into("<Q", buf, ai + 9 + 8, length - 1)
        mi = first(buf, md.OP_METADATA_INDEX)[0]
        (moff,) = struct.unpack_from("<Q", buf, mi + 9)
        struct.pack_into("<Q", buf, mi + 9, moff - 1)
        errs = messages(doctor(buf))
        self.assertTrue(any(e.startswith("AttachmentIndex 'cal.json'") and "has length %d" % (length - 1) in e for e in errs), errs)
        self.assertTrue(any(e.startswith("MetadataIndex 'run' points to offset %d" % (moff - 1)) for e in errs), errs)

    def test_attachment_crc(self):
        buf = build()
        off, _, n = first(buf, md.OP_ATTACHMENT)
        buf[off + 9 + n - 5] ^= 0xFF  # last byte of the attachment data
        errs = messages(doctor(buf))
        self.assertTrue(any(e.startswith("Attachment 'cal.json'") and "CRC" in e for e in errs), errs)

    def test_channel_redefined_differently(self):
        # A second data-section Channel record with ID 1 and another topic, written by hand
        # right after the Header (before the schemas: also an unknown-schema error).
        buf = build(CompressionType.NONE)
        hdr_off, _, hn = recs(buf)[0]
        topic, enc = b"/other", b"json"
        body = struct.pack("<HH", 1, 1) + struct.pack("<I", len(topic)) + topic + struct.pack("<I", len(enc)) + enc + struct.pack("<I", 0)
        rec = bytes([md.OP_CHANNEL]) + struct.pack("<Q", len(body)) + body
        at = hdr_off + 9 + hn
        bad = buf[:at] + rec + buf[at:]
        errs = messages(doctor(bad))
        self.assertIn("Encountered Channel (1) with unknown Schema (1)", errs)
        self.assertTrue(any(e.startswith("Two channel records with same ID 1 but different topics") for e in errs), errs)

    def test_doctor_only_leaves_out_spec_checks(self):
        # without a data section CRC, which doctor would check
        buf = build(CompressionType.NONE, data_crcs=False)
        off, _, _ = first(buf, md.OP_MESSAGE_INDEX)
        pos = off + 9 + 2 + 4 + 8
        (moff,) = struct.unpack_from("<Q", buf, pos)
        struct.pack_into("<Q", buf, pos, moff + 3)
        rep = doctor(buf, doctor_only=True)
        self.assertEqual(rep["errors"], [])  # mcap doctor itself only warns here
        self.assertTrue(rep["warnings"])

    def test_message_out_of_order_is_a_warning_unless_strict(self):
        out = io.BytesIO()
        w = Writer(out, compression=CompressionType.NONE)
        w.start(library="t")
        c = w.register_channel("/x", "json", w.register_schema("s", "jsonschema", b"{}"))
        for t in (10, 30, 20):
            w.add_message(c, log_time=t, publish_time=t, data=b"{}")
        w.finish()
        buf = bytearray(out.getvalue())
        rep = doctor(buf)
        self.assertEqual(rep["errors"], [])
        self.assertTrue(any("is less than the latest log time 30" in m for m in messages(rep, "warnings")))
        rep = doctor(buf, strict_order=True)
        self.assertTrue(any("is less than the latest log time 30" in m for m in messages(rep)))


if __name__ == "__main__":
    unittest.main()

#!/usr/bin/env python3
"""Independent structural validator of MCAP files: a Python port of `mcap doctor`.

The official `mcap doctor` (Go, github.com/foxglove/mcap go/cli/mcap/cmd/doctor.go) cannot be
installed on this machine, so this is a port of its checks (read from two versions of that
file: the later one adds the data section and summary CRCs and counts messages outside
chunks per channel; the messages below are its messages), plus the
structural rules of the MCAP specification that doctor leaves out (tagged "spec"). The file is
parsed here record by record (opcode, length, fields); the `mcap` Python package is not used
for reading, only `zstandard` and `lz4` (its dependencies) to decompress chunks.

  mcap_doctor.py [--json] [--strict-message-order] [--doctor-only] FILE

Checks (every one reports an error unless marked warning):
  doctor (ported):
    - leading magic; a record that runs past the end of the file (fatal, as the Go lexer);
      a missing DataEnd or Footer record
    - Header: empty library (warning), a profile other than "", ros1, ros2 (warning)
    - Schema: ID 0; empty encoding with data (error) or without (warning); the same ID with a
      different name, encoding or data; a duplicate in the data section (warning); a summary
      schema absent from the data section
    - Channel: the same ID with a different schema ID, topic, encoding or metadata; a
      duplicate in the data section (warning); a summary channel absent from the data
      section; a schema ID that was not defined before
    - Chunk: unsupported compression, failed decompression, decompressed size !=
      uncompressed_size, CRC mismatch (when the CRC is not 0), records other than Schema,
      Channel, Message inside, message_start_time/message_end_time != earliest/latest log
      time of its messages
    - Message: channel not defined before; log time lower than the latest seen (warning, error
      with --strict-message-order); outside a chunk lower than the previous one
    - Message Index: no chunk before it; duplicate for a channel (warning); entry timestamp !=
      message log time; a message without index record / entry (warning); message indexes in
      a file with messages outside chunks (warning)
    - Chunk Index: several for one chunk; the offset does not hold a chunk; chunk_length,
      message start/end time, compression, compressed and uncompressed size != the chunk's;
      channels (and their schemas) of indexed chunks not repeated in the summary section
      (doctor also demands a summary record for schema 0, which means "no schema" and has no
      record; that case is left out here)
    - Statistics: several records; message count, per-channel message counts, message
      start/end time != the file's
    - DataEnd data_section_crc (when not 0) != CRC32 of the file up to the DataEnd record;
      Footer summary_crc (when not 0) != CRC32 from the first record after DataEnd (the
      Footer when none) through Footer.summary_offset_start
  spec (beyond doctor):
    - the trailing magic after the Footer, nothing after it; Header the first record only
    - records in the wrong section (e.g. a Chunk Index in the data section, a Message in the
      summary section); unknown public opcodes (warning; 0x80 and up are private)
    - every Message Index entry points at a Message of its channel with that log time
      (doctor only warns about the message left without an entry)
    - Chunk Index message_index_offsets point at this chunk's Message Index records of those
      channels, message_index_length spans them; a chunk without a chunk index when other
      chunks have one (error) or when there is no chunk index at all (warning)
    - Statistics schema, channel, attachment, metadata and chunk counts; a count for a channel
      without messages
    - Footer summary_start = the first record after DataEnd (0 when none), summary_offset_start
      = the first Summary Offset record (0 when none), summary_crc (when not 0)
    - every Summary Offset group: in the summary section, on record boundaries, only records
      of its opcode, one group per opcode and every summary opcode covered
    - Attachment CRC (when not 0); Attachment Index and Metadata Index offset/length point
      at such a record with the same times, size, name, media type; attachments and metadata
      without an index (warning when the file has no such index at all)

Bounds: the file is memory-mapped (not read into memory); one chunk is decompressed at a time
and a chunk whose uncompressed_size exceeds --max-chunk-bytes (default 1 GiB) is reported and
not decompressed; at most --max-reports (default 1000) messages are kept per kind, the rest
counted.

Output: one line per problem as doctor prints them, then a summary line; --json prints one
JSON object instead ({"file", "errors", "warnings", "counts", "ok"}), each problem with its
"check" ("doctor" or "spec"). Exit status 1 when there is an error, 2 on a usage/IO error.
"""
import argparse
import io
import json
import mmap
import struct
import sys
import zlib

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 0x07, 0x08, 0x09, 0x0A
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = 0x0B, 0x0C, 0x0D, 0x0E, 0x0F
OP_NAMES = {
    OP_HEADER: "Header", OP_FOOTER: "Footer", OP_SCHEMA: "Schema", OP_CHANNEL: "Channel",
    OP_MESSAGE: "Message", OP_CHUNK: "Chunk", OP_MESSAGE_INDEX: "MessageIndex",
    OP_CHUNK_INDEX: "ChunkIndex", OP_ATTACHMENT: "Attachment",
    OP_ATTACHMENT_INDEX: "AttachmentIndex", OP_STATISTICS: "Statistics",
    OP_METADATA: "Metadata", OP_METADATA_INDEX: "MetadataIndex",
    OP_SUMMARY_OFFSET: "SummaryOffset", OP_DATA_END: "DataEnd",
}
DATA_OPS = {OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX, OP_ATTACHMENT,
            OP_METADATA, OP_DATA_END}
SUMMARY_OPS = {OP_SCHEMA, OP_CHANNEL, OP_CHUNK_INDEX, OP_ATTACHMENT_INDEX, OP_STATISTICS,
               OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_FOOTER}
U64_MAX = 2**64 - 1


def opname(op):
    return OP_NAMES.get(op, "opcode 0x%02x" % op if op is not None else "none")


class ParseError(Exception):
    """A record's content is shorter than its fields."""


class Fields:
    """Little-endian field reader over one record's content."""

    def __init__(self, buf):
        self.b, self.i = buf, 0

    def take(self, n):
        if n < 0 or self.i + n > len(self.b):
            raise ParseError("field of %d bytes at %d runs past the record end (%d)" % (n, self.i, len(self.b)))
        v = self.b[self.i:self.i + n]
        self.i += n
        return v

    def u8(self):
        return self.take(1)[0]

    def u16(self):
        return struct.unpack("<H", self.take(2))[0]

    def u32(self):
        return struct.unpack("<I", self.take(4))[0]

    def u64(self):
        return struct.unpack("<Q", self.take(8))[0]

    def string(self):
        raw = bytes(self.take(self.u32()))
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as e:
            raise ParseError("string is not UTF-8: %s" % e)

    def bytes32(self):
        return bytes(self.take(self.u32()))

    def bytes64(self):
        return self.take(self.u64())

    def entries(self, read_one):
        """A length-prefixed (u32 bytes) sequence of entries."""
        n = self.u32()
        sub = Fields(self.take(n))
        out = []
        while sub.i < len(sub.b):
            out.append(read_one(sub))
        return out

    def rest(self):
        return self.take(len(self.b) - self.i)


def parse(op, c):
    """Parses the content of a record with opcode op into a dict (trailing bytes are allowed,
    as the spec lets records grow fields at the end)."""
    f = Fields(c)
    if op == OP_HEADER:
        return {"profile": f.string(), "library": f.string()}
    if op == OP_FOOTER:
        return {"summary_start": f.u64(), "summary_offset_start": f.u64(), "summary_crc": f.u32()}
    if op == OP_SCHEMA:
        return {"id": f.u16(), "name": f.string(), "encoding": f.string(), "data": f.bytes32()}
    if op == OP_CHANNEL:
        return {"id": f.u16(), "schema_id": f.u16(), "topic": f.string(), "message_encoding": f.string(),
                "metadata": dict(f.entries(lambda s: (s.string(), s.string())))}
    if op == OP_MESSAGE:
        return {"channel_id": f.u16(), "sequence": f.u32(), "log_time": f.u64(), "publish_time": f.u64()}
    if op == OP_CHUNK:
        return {"message_start_time": f.u64(), "message_end_time": f.u64(), "uncompressed_size": f.u64(),
                "uncompressed_crc": f.u32(), "compression": f.string(), "records": f.bytes64()}
    if op == OP_MESSAGE_INDEX:
        return {"channel_id": f.u16(), "records": f.entries(lambda s: (s.u64(), s.u64()))}
    if op == OP_CHUNK_INDEX:
        return {"message_start_time": f.u64(), "message_end_time": f.u64(), "chunk_start_offset": f.u64(),
                "chunk_length": f.u64(),
                "message_index_offsets": dict(f.entries(lambda s: (s.u16(), s.u64()))),
                "message_index_length": f.u64(), "compression": f.string(), "compressed_size": f.u64(),
                "uncompressed_size": f.u64()}
    if op == OP_ATTACHMENT:
        start = f.i
        d = {"log_time": f.u64(), "create_time": f.u64(), "name": f.string(), "media_type": f.string()}
        d["data_size"] = len(f.bytes64())
        d["crc_end"] = f.i
        d["crc"] = f.u32()
        d["crc_start"] = start
        return d
    if op == OP_ATTACHMENT_INDEX:
        return {"offset": f.u64(), "length": f.u64(), "log_time": f.u64(), "create_time": f.u64(),
                "data_size": f.u64(), "name": f.string(), "media_type": f.string()}
    if op == OP_STATISTICS:
        return {"message_count": f.u64(), "schema_count": f.u16(), "channel_count": f.u32(),
                "attachment_count": f.u32(), "metadata_count": f.u32(), "chunk_count": f.u32(),
                "message_start_time": f.u64(), "message_end_time": f.u64(),
                "channel_message_counts": dict(f.entries(lambda s: (s.u16(), s.u64())))}
    if op == OP_METADATA:
        return {"name": f.string(), "metadata": dict(f.entries(lambda s: (s.string(), s.string())))}
    if op == OP_METADATA_INDEX:
        return {"offset": f.u64(), "length": f.u64(), "name": f.string()}
    if op == OP_SUMMARY_OFFSET:
        return {"group_opcode": f.u8(), "group_start": f.u64(), "group_length": f.u64()}
    if op == OP_DATA_END:
        return {"data_section_crc": f.u32()}
    return {}


class Truncated(Exception):
    """A record header or content runs past the end of the buffer."""


def records(buf, start):
    """Yields (offset, opcode, content) from buf[start:]; raises Truncated at a record that
    does not fit."""
    pos, end = start, len(buf)
    while pos < end:
        if pos + 9 > end:
            raise Truncated("record header at offset %d needs 9 bytes, %d left" % (pos, end - pos))
        op = buf[pos]
        (n,) = struct.unpack_from("<Q", buf, pos + 1)
        if n > end - pos - 9:
            raise Truncated("%s record at offset %d has length %d, %d bytes left"
                            % (opname(op), pos, n, end - pos - 9))
        yield pos, op, buf[pos + 9:pos + 9 + n]
        pos += 9 + n


def read_record_at(buf, off):
    """(opcode, content) of the record at file offset off, or raises Truncated."""
    if off + 9 > len(buf):
        raise Truncated("no record header at offset %d (file is %d bytes)" % (off, len(buf)))
    op = buf[off]
    (n,) = struct.unpack_from("<Q", buf, off + 1)
    if n > len(buf) - off - 9:
        raise Truncated("record at offset %d has length %d, %d bytes left" % (off, n, len(buf) - off - 9))
    return op, buf[off + 9:off + 9 + n]


def decompress(compression, data, limit):
    """Decompressed bytes (at most limit + 1, so that a larger output is detected)."""
    if compression == "":
        return bytes(data)
    if compression == "zstd":
        import zstandard
        r = zstandard.ZstdDecompressor().stream_reader(io.BytesIO(data), read_across_frames=True)
    elif compression == "lz4":
        import lz4.frame
        r = lz4.frame.LZ4FrameFile(io.BytesIO(data), mode="rb")
    else:
        raise ValueError("unsupported")
    out = bytearray()
    while len(out) <= limit:
        b = r.read(min(1 << 20, limit + 1 - len(out)))
        if not b:
            break
        out += b
    return bytes(out)


class Doctor:
    def __init__(self, buf, strict_order=False, doctor_only=False, max_chunk=1 << 30, max_reports=1000):
        self.buf = buf
        self.strict_order = strict_order
        self.doctor_only = doctor_only
        self.max_chunk = max_chunk
        self.max_reports = max_reports
        self.errors, self.warnings = [], []
        self.dropped = {"errors": 0, "warnings": 0}
        self.schemas = {}  # data section schemas by ID
        self.channels = {}  # data section channels by ID
        self.summary_schema_ids, self.summary_channel_ids = set(), set()
        self.chunk_channels = {}  # chunk offset -> channel IDs of its messages
        self.chunk_indexes = {}  # chunk offset -> chunk index
        self.chunk_offsets = []  # offsets of the data section's chunks
        self.chunk_msg_index = {}  # chunk offset -> ({channel: message index offset}, span length)
        self.in_summary = False
        self.message_count = 0
        self.channel_counts = {}
        self.min_log = U64_MAX
        self.max_log = 0
        self.statistics = None
        self.attachments = {}  # offset -> parsed attachment (+ "length")
        self.metadata = {}  # offset -> parsed metadata (+ "length")
        self.attachment_indexes, self.metadata_indexes = [], []
        self.all_schema_ids, self.all_channel_ids = set(), set()
        self.counts = {"records": 0, "chunks": 0, "messages": 0}

    # ---- reporting -------------------------------------------------------------------------
    def _add(self, kind, check, msg):
        lst = self.errors if kind == "errors" else self.warnings
        if len(lst) >= self.max_reports:
            self.dropped[kind] += 1
            return
        lst.append({"check": check, "message": msg})

    def error(self, msg, check="doctor"):
        if check == "spec" and self.doctor_only:
            return
        self._add("errors", check, msg)

    def warn(self, msg, check="doctor"):
        if check == "spec" and self.doctor_only:
            return
        self._add("warnings", check, msg)

    # ---- schema / channel (doctor examineSchema / examineChannel) --------------------------
    def examine_schema(self, s):
        if s["encoding"] == "":
            if len(s["data"]) == 0:
                self.warn("Schema with ID: %d, Name: %s has empty Encoding and Data fields" % (s["id"], json.dumps(s["name"])))
            else:
                self.error("Schema with ID: %d has empty Encoding but Data contains: %r" % (s["id"], s["data"][:64]))
        if s["id"] == 0:
            self.error("Schema.ID 0 is reserved. Do not make Schema records with ID 0.")
        prev = self.schemas.get(s["id"])
        if prev is not None:
            if s["name"] != prev["name"]:
                self.error("Two schema records with same ID %d but different names (%r != %r)" % (s["id"], s["name"], prev["name"]))
            if s["encoding"] != prev["encoding"]:
                self.error("Two schema records with same ID %d but different encodings (%r != %r)" % (s["id"], s["encoding"], prev["encoding"]))
            if s["data"] != prev["data"]:
                self.error("Two schema records with different data present with same ID %d" % s["id"])
        self.all_schema_ids.add(s["id"])
        if self.in_summary:
            if prev is None:
                self.error("Schema with id %d in summary section does not exist in data section" % s["id"])
            self.summary_schema_ids.add(s["id"])
        else:
            if prev is not None:
                self.warn("Duplicate schema records in data section with ID %d" % s["id"])
            self.schemas[s["id"]] = s

    def examine_channel(self, c):
        prev = self.channels.get(c["id"])
        if prev is not None:
            if c["schema_id"] != prev["schema_id"]:
                self.error("Two channel records with same ID %d but different schema IDs (%d != %d)" % (c["id"], c["schema_id"], prev["schema_id"]))
            if c["topic"] != prev["topic"]:
                self.error("Two channel records with same ID %d but different topics (%r != %r)" % (c["id"], c["topic"], prev["topic"]))
            if c["message_encoding"] != prev["message_encoding"]:
                self.error("Two channel records with same ID %d but different message encodings (%r != %r)" % (c["id"], c["message_encoding"], prev["message_encoding"]))
            if c["metadata"] != prev["metadata"]:
                self.error("Two channel records with different metadata present with same ID %d" % c["id"])
        self.all_channel_ids.add(c["id"])
        if self.in_summary:
            if prev is None:
                self.error("Channel with ID %d in summary section does not exist in data section" % c["id"])
            self.summary_channel_ids.add(c["id"])
        else:
            if prev is not None:
                self.warn("Duplicate channel records in data section with ID %d" % c["id"])
            self.channels[c["id"]] = c
        if c["schema_id"] != 0 and c["schema_id"] not in self.schemas:
            self.error("Encountered Channel (%d) with unknown Schema (%d)" % (c["id"], c["schema_id"]))

    def topic(self, channel_id):
        ch = self.channels.get(channel_id)
        return json.dumps(ch["topic"]) if ch else "<unknown channel %d>" % channel_id

    # ---- chunk (doctor examineChunk) --------------------------------------------------------
    def examine_chunk(self, chunk, start, msg_indexes):
        referenced = set()
        self.chunk_channels[start] = referenced
        comp = chunk["compression"]
        if comp not in ("", "zstd", "lz4"):
            self.error("Unsupported compression format: %r" % comp)
            return
        if chunk["uncompressed_size"] > self.max_chunk:
            self.error("Chunk at offset %d: uncompressed_size %d exceeds the limit %d; not decompressed"
                       % (start, chunk["uncompressed_size"], self.max_chunk), "spec")
            return
        try:
            raw = decompress(comp, chunk["records"], chunk["uncompressed_size"])
        except Exception as e:  # any decoder failure is a finding about the file
            self.error("Could not decompress: %s" % e)
            return
        if len(raw) != chunk["uncompressed_size"]:
            self.error("Uncompressed chunk data size != Chunk.uncompressed_size")
            return
        if chunk["uncompressed_crc"] != 0:
            crc = zlib.crc32(raw)
            if crc != chunk["uncompressed_crc"]:
                self.error("invalid CRC: %x != %x" % (crc, chunk["uncompressed_crc"]))
                return
        cmin, cmax, n = U64_MAX, 0, 0
        msg_at = {}  # offset in chunk -> (channel, log time)
        try:
            for pos, op, c in records(raw, 0):
                try:
                    rec = parse(op, c) if op in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE) else None
                except ParseError as e:
                    self.error("Failed to parse %s in chunk at offset %d: %s" % (opname(op), start, e))
                    continue
                if op == OP_SCHEMA:
                    self.examine_schema(rec)
                elif op == OP_CHANNEL:
                    self.examine_channel(rec)
                elif op == OP_MESSAGE:
                    cid, t = rec["channel_id"], rec["log_time"]
                    referenced.add(cid)
                    msg_at[pos] = (cid, t)
                    if cid not in self.channels:
                        self.error("Got a Message record for channel: %d before a channel record." % cid)
                    if t < self.max_log:
                        s = "Message.log_time %d on %s is less than the latest log time %d" % (t, self.topic(cid), self.max_log)
                        (self.error if self.strict_order else self.warn)(s)
                    cmin, cmax = min(cmin, t), max(cmax, t)
                    self.max_log = max(self.max_log, t)
                    n += 1
                    self.message_count += 1
                    self.counts["messages"] += 1
                    self.channel_counts[cid] = self.channel_counts.get(cid, 0) + 1
                    mi = msg_indexes.get(cid)
                    if mi is not None:
                        ts = mi["by_offset"].get(pos)
                        if ts is None:
                            self.warn("No MessageIndex entry found for message channel %d with log time %d at offset %d" % (cid, t, pos))
                        elif ts != t:
                            self.error("MessageIndex entry for channel %d at offset %d has timestamp %d, but message has timestamp %d" % (cid, pos, ts, t))
                    else:
                        self.warn("No MessageIndex record found for channel %d" % cid)
                else:
                    self.error("Illegal record in chunk: %d" % op)
        except Truncated as e:
            self.error("Failed to read next token in chunk at offset %d: %s" % (start, e))
        # spec: every index entry names a message of its channel at that offset
        for cid, mi in msg_indexes.items():
            for ts, off in mi["records"]:
                m = msg_at.get(off)
                if m is None:
                    self.error("MessageIndex for channel %d of chunk at offset %d has an entry at offset %d where no message record starts" % (cid, start, off), "spec")
                elif m[0] != cid:
                    self.error("MessageIndex for channel %d of chunk at offset %d has an entry at offset %d, a message of channel %d" % (cid, start, off, m[0]), "spec")
        if n:
            if cmin != chunk["message_start_time"]:
                self.error("Chunk.message_start_time %d does not match the earliest message log time %d" % (chunk["message_start_time"], cmin))
            if cmax != chunk["message_end_time"]:
                self.error("Chunk.message_end_time %d does not match the latest message log time %d" % (chunk["message_end_time"], cmax))
            self.min_log = min(self.min_log, cmin)
            self.max_log = max(self.max_log, cmax)

    # ---- the file (doctor Examine) ----------------------------------------------------------
    def examine(self):
        buf = self.buf
        if bytes(buf[:8]) != MAGIC:
            self.error("Failed to read next token: invalid magic bytes %r" % bytes(buf[:8]))
            return self.report(fatal=True)
        last_op, data_end, data_end_off, footer, footer_off = None, None, None, None, None
        outside_chunk, last_msg_time = False, 0
        last_chunk, last_chunk_off, last_chunk_mi, mi_offsets, mi_end = None, None, None, None, None
        header_seen = False
        summary_records = []  # (offset, opcode, total length) after DataEnd, before Footer
        fatal = False
        it = records(buf, 8)
        while True:
            try:
                off, op, c = next(it)
            except StopIteration:
                break
            except Truncated as e:
                self.error("Failed to read next token: %s" % e)
                fatal = True
                break
            self.counts["records"] += 1
            if op != OP_MESSAGE_INDEX and last_chunk is not None:
                self.examine_chunk(last_chunk, last_chunk_off, last_chunk_mi)
                self.chunk_msg_index[last_chunk_off] = (mi_offsets, mi_end - (last_chunk_off + 9 + last_chunk_len))
                last_chunk = last_chunk_mi = None
            last_op = op
            # spec: section placement
            if off == 8 and op != OP_HEADER:
                self.error("The first record is a %s, not a Header" % opname(op), "spec")
            elif op == OP_HEADER and off != 8:
                self.error("Header record at offset %d is not the first record" % off, "spec")
            elif op != OP_HEADER and op < 0x80:
                if op not in OP_NAMES:
                    self.warn("Unknown record %s at offset %d (skipped)" % (opname(op), off), "spec")
                elif not self.in_summary and op not in DATA_OPS and op != OP_FOOTER:
                    self.error("%s record at offset %d in the data section" % (opname(op), off), "spec")
                elif self.in_summary and op not in SUMMARY_OPS:
                    self.error("%s record at offset %d in the summary section" % (opname(op), off), "spec")
            if self.in_summary and op != OP_FOOTER and footer is None:
                summary_records.append((off, op, 9 + len(c)))
            if footer is not None:
                self.error("%s record at offset %d after the Footer" % (opname(op), off), "spec")
            try:
                rec = parse(op, c)
            except ParseError as e:
                self.error("Failed to parse %s at offset %d: %s" % (opname(op), off, e))
                continue
            if op == OP_HEADER:
                header_seen = True
                if rec["library"] == "":
                    self.warn("Set the Header.library field to a value that identifies the software that produced the file.")
                if rec["profile"] not in ("", "ros1", "ros2"):
                    self.warn("Header.profile field %s is not a well-known profile." % json.dumps(rec["profile"]))
            elif op == OP_FOOTER:
                footer, footer_off = rec, off
                # the trailing magic: the Go lexer reads it after the Footer
                tail = bytes(buf[off + 9 + len(c):])
                if tail[:8] != MAGIC:
                    self.error("Failed to read next token: invalid magic bytes after the Footer: %r" % tail[:8])
                elif len(tail) > 8:
                    self.error("%d bytes after the trailing magic" % (len(tail) - 8), "spec")
                break
            elif op == OP_SCHEMA:
                self.examine_schema(rec)
            elif op == OP_CHANNEL:
                self.examine_channel(rec)
            elif op == OP_MESSAGE:
                outside_chunk = True
                cid, t = rec["channel_id"], rec["log_time"]
                if cid not in self.channels:
                    self.error("Got a Message record for channel: %d before a channel info." % cid)
                if t < last_msg_time:
                    self.error("Message.log_time %d on %s is less than the previous message record time %d" % (t, self.topic(cid), last_msg_time))
                last_msg_time = t
                self.min_log, self.max_log = min(self.min_log, t), max(self.max_log, t)
                self.message_count += 1
                self.counts["messages"] += 1
                self.channel_counts[cid] = self.channel_counts.get(cid, 0) + 1
            elif op == OP_CHUNK:
                self.counts["chunks"] += 1
                last_chunk, last_chunk_off, last_chunk_len = rec, off, len(c)
                last_chunk_mi, mi_offsets, mi_end = {}, {}, off + 9 + len(c)
                if not self.in_summary:
                    self.chunk_offsets.append(off)
            elif op == OP_MESSAGE_INDEX:
                if outside_chunk:
                    self.warn("Message index in file has message records outside chunks. Indexed readers will miss these messages.")
                if last_chunk is None:
                    self.error("Message index for channel %d found before a chunk record" % rec["channel_id"])
                else:
                    cid = rec["channel_id"]
                    if cid in last_chunk_mi:
                        self.warn("Duplicate message index found for channel %d" % cid)
                    else:
                        rec["by_offset"] = {o: ts for ts, o in rec["records"]}
                        last_chunk_mi[cid] = rec
                        mi_offsets[cid] = off
                    mi_end = off + 9 + len(c)
            elif op == OP_CHUNK_INDEX:
                if outside_chunk:
                    self.warn("Message index in file has message records outside chunks. Indexed readers will miss these messages.")
                if rec["chunk_start_offset"] in self.chunk_indexes:
                    self.error("Multiple chunk indexes found for chunk at offset %d" % rec["chunk_start_offset"])
                self.chunk_indexes[rec["chunk_start_offset"]] = rec
            elif op == OP_ATTACHMENT:
                rec["length"] = 9 + len(c)
                self.attachments[off] = rec
                if rec["crc"] != 0:
                    crc = zlib.crc32(c[rec["crc_start"]:rec["crc_end"]])
                    if crc != rec["crc"]:
                        self.error("Attachment %r at offset %d: CRC %x != %x" % (rec["name"], off, crc, rec["crc"]), "spec")
            elif op == OP_ATTACHMENT_INDEX:
                self.attachment_indexes.append(rec)
            elif op == OP_STATISTICS:
                if self.statistics is not None:
                    self.error("File contains multiple Statistics records")
                self.statistics = rec
            elif op == OP_METADATA:
                rec["length"] = 9 + len(c)
                self.metadata[off] = rec
            elif op == OP_METADATA_INDEX:
                self.metadata_indexes.append(rec)
            elif op == OP_SUMMARY_OFFSET:
                pass  # checked against the footer below
            elif op == OP_DATA_END:
                data_end, data_end_off = rec, off
                self.in_summary = True
        if last_chunk is not None:
            self.examine_chunk(last_chunk, last_chunk_off, last_chunk_mi)
            self.chunk_msg_index[last_chunk_off] = (mi_offsets, mi_end - (last_chunk_off + 9 + last_chunk_len))
        if fatal:
            return self.report(fatal=True)
        if data_end is None:
            self.error("File does not contain a DataEnd record (last record was %s)" % opname(last_op))
        if footer is None:
            self.error("File does not contain a Footer record (last record was %s)" % opname(last_op))
        if not header_seen:
            self.error("File does not contain a Header record", "spec")
        self.check_chunk_indexes()
        self.check_statistics()
        self.check_data_end(data_end, data_end_off)
        if footer is not None:
            self.check_footer(footer, footer_off, data_end_off, summary_records)
        self.check_attachment_metadata_indexes()
        return self.report()

    def check_chunk_indexes(self):
        for off, ci in sorted(self.chunk_indexes.items()):
            for cid in sorted(self.chunk_channels.get(off, ())):
                if cid not in self.summary_channel_ids:
                    self.error("Indexed chunk at offset %d contains messages referencing channel (%d) not duplicated in summary section" % (off, cid))
                ch = self.channels.get(cid)
                if ch is None:
                    continue
                # doctor also demands schema 0 ("no schema") in the summary; the spec has no
                # record for it, so that case is left out here.
                if ch["schema_id"] != 0 and ch["schema_id"] not in self.summary_schema_ids:
                    self.error("Indexed chunk at offset %d contains messages referencing schema (%d) not duplicated in summary section" % (off, ch["schema_id"]))
            try:
                op, c = read_record_at(self.buf, off)
            except Truncated as e:
                self.error("Chunk index points to offset %d but encountered error reading at that offset: %s" % (off, e))
                continue
            if op != OP_CHUNK:
                self.error("Chunk index points to offset %d but the record at this offset is a %s" % (off, opname(op)))
                continue
            if ci["chunk_length"] != 9 + len(c):
                self.error("Chunk index %d length mismatch: %d vs %d." % (off, ci["chunk_length"], 9 + len(c)))
                continue
            try:
                ch = parse(OP_CHUNK, c)
            except ParseError as e:
                self.error("Chunk index points to offset %d but encountered error parsing the chunk at that offset: %s" % (off, e))
                continue
            if ch["message_start_time"] != ci["message_start_time"]:
                self.error("Chunk at offset %d has message start time %d, but its chunk index has message start time %d" % (off, ch["message_start_time"], ci["message_start_time"]))
            if ch["message_end_time"] != ci["message_end_time"]:
                self.error("Chunk at offset %d has message end time %d, but its chunk index has message end time %d" % (off, ch["message_end_time"], ci["message_end_time"]))
            if ch["compression"] != ci["compression"]:
                self.error("Chunk at offset %d has compression %r, but its chunk index has compression %r" % (off, ch["compression"], ci["compression"]))
            if len(ch["records"]) != ci["compressed_size"]:
                self.error("Chunk at offset %d has data length %d, but its chunk index has compressed size %d" % (off, len(ch["records"]), ci["compressed_size"]))
            if ch["uncompressed_size"] != ci["uncompressed_size"]:
                self.error("Chunk at offset %d has uncompressed size %d, but its chunk index has uncompressed size %d" % (off, ch["uncompressed_size"], ci["uncompressed_size"]))
            # spec: the message index offsets and length
            if off not in self.chunk_msg_index:
                continue
            actual, span = self.chunk_msg_index[off]
            if ci["message_index_offsets"] != actual:
                self.error("Chunk index for chunk at offset %d has message index offsets %s, but the message index records after the chunk are at %s"
                           % (off, dict(sorted(ci["message_index_offsets"].items())), dict(sorted(actual.items()))), "spec")
            if ci["message_index_length"] != span:
                self.error("Chunk index for chunk at offset %d has message_index_length %d, but its message index records span %d bytes"
                           % (off, ci["message_index_length"], span), "spec")
        missing = [o for o in self.chunk_offsets if o not in self.chunk_indexes]
        if missing:
            if self.chunk_indexes:
                self.error("%d chunks have no chunk index (first at offset %d); indexed readers miss their messages" % (len(missing), missing[0]), "spec")
            else:
                self.warn("The file has %d chunks and no chunk index; only a linear scan reads it" % len(missing), "spec")

    def check_statistics(self):
        st = self.statistics
        if st is None:
            return
        if self.message_count > 0:
            if st["message_start_time"] != self.min_log:
                self.error("Statistics has message start time %d, but the minimum message start time is %d" % (st["message_start_time"], self.min_log))
            if st["message_end_time"] != self.max_log:
                self.error("Statistics has message end time %d, but the maximum message end time is %d" % (st["message_end_time"], self.max_log))
        if st["message_count"] != self.message_count:
            self.error("Statistics has message count %d, but actual number of messages is %d" % (st["message_count"], self.message_count))
        for cid, n in sorted(self.channel_counts.items()):
            if st["channel_message_counts"].get(cid, 0) != n:
                self.error("Statistics has message count %d for channel %d, but actual number of messages is %d" % (st["channel_message_counts"].get(cid, 0), cid, n))
        for cid, n in sorted(st["channel_message_counts"].items()):
            if cid not in self.channel_counts and n != 0:
                self.error("Statistics has message count %d for channel %d, which has no messages" % (n, cid), "spec")
        for key, actual in (("schema_count", len(self.all_schema_ids)), ("channel_count", len(self.all_channel_ids)),
                            ("attachment_count", len(self.attachments)), ("metadata_count", len(self.metadata)),
                            ("chunk_count", len(self.chunk_offsets))):
            if st[key] != actual:
                self.error("Statistics has %s %d, but the file has %d" % (key, st[key], actual), "spec")

    def check_data_end(self, data_end, off):
        if data_end is None or data_end["data_section_crc"] == 0:
            return
        crc = zlib.crc32(self.buf[:off])
        if crc != data_end["data_section_crc"]:
            self.error("Data section CRC mismatch: %x != %x" % (data_end["data_section_crc"], crc))

    def check_footer(self, footer, footer_off, data_end_off, summary_records):
        ss, sos = footer["summary_start"], footer["summary_offset_start"]
        first_summary = summary_records[0][0] if summary_records else 0
        if ss != first_summary:
            self.error("Footer.summary_start %d, but the summary section starts at %d" % (ss, first_summary), "spec")
        offsets = [r for r in summary_records if r[1] == OP_SUMMARY_OFFSET]
        first_offset = offsets[0][0] if offsets else 0
        if sos != first_offset:
            self.error("Footer.summary_offset_start %d, but the first Summary Offset record is at %d" % (sos, first_offset), "spec")
        if offsets:
            after = [r for r in summary_records if r[0] > first_offset and r[1] != OP_SUMMARY_OFFSET]
            if after:
                self.error("%s record at offset %d inside the summary offset section" % (opname(after[0][1]), after[0][0]), "spec")
        if footer["summary_crc"] != 0:
            start = ss if ss != 0 else footer_off
            crc = zlib.crc32(self.buf[start:footer_off + 9 + 16])
            if crc != footer["summary_crc"]:
                self.error("Summary CRC mismatch: %x != %x" % (footer["summary_crc"], crc))
        # summary offset groups
        by_off = {r[0]: r for r in summary_records}
        grouped = {}
        for off, _, _ in offsets:
            try:
                so = parse(OP_SUMMARY_OFFSET, read_record_at(self.buf, off)[1])
            except (ParseError, Truncated):
                continue
            g, start, length = so["group_opcode"], so["group_start"], so["group_length"]
            if g in grouped:
                self.error("Two Summary Offset records for %s" % opname(g), "spec")
            grouped[g] = (start, length)
            pos, end, bad = start, start + length, None
            while pos < end:
                r = by_off.get(pos)
                if r is None or r[1] == OP_SUMMARY_OFFSET:
                    bad = "no summary record starts at offset %d" % pos
                    break
                if r[1] != g:
                    bad = "a %s record at offset %d" % (opname(r[1]), pos)
                    break
                pos += r[2]
            if bad is None and pos != end:
                bad = "the group ends at %d inside a record (record boundary %d)" % (end, pos)
            if bad:
                self.error("Summary Offset for %s (start %d, length %d): %s" % (opname(g), start, length, bad), "spec")
        if offsets:
            present = {r[1] for r in summary_records if r[1] != OP_SUMMARY_OFFSET}
            for g in sorted(present - set(grouped)):
                self.warn("The summary section has %s records but no Summary Offset for them" % opname(g), "spec")

    def check_attachment_metadata_indexes(self):
        for kind, idx, recs, fields in (
                ("Attachment", self.attachment_indexes, self.attachments, ("log_time", "create_time", "data_size", "name", "media_type")),
                ("Metadata", self.metadata_indexes, self.metadata, ("name",))):
            seen = set()
            for ix in idx:
                r = recs.get(ix["offset"])
                if r is None:
                    self.error("%sIndex %r points to offset %d, where no %s record starts" % (kind, ix["name"], ix["offset"], kind), "spec")
                    continue
                seen.add(ix["offset"])
                if ix["length"] != r["length"]:
                    self.error("%sIndex %r at offset %d has length %d, the record is %d bytes" % (kind, ix["name"], ix["offset"], ix["length"], r["length"]), "spec")
                for k in fields:
                    if ix[k] != r[k]:
                        self.error("%sIndex at offset %d has %s %r, the record has %r" % (kind, ix["offset"], k, ix[k], r[k]), "spec")
            missing = sorted(set(recs) - seen)
            if missing:
                if idx:
                    self.error("%d %s records have no index (first at offset %d)" % (len(missing), kind, missing[0]), "spec")
                else:
                    self.warn("%d %s records and no %s index in the summary" % (len(missing), kind, kind), "spec")

    def report(self, fatal=False):
        self.counts["chunk_indexes"] = len(self.chunk_indexes)
        self.counts["schemas"] = len(self.all_schema_ids)
        self.counts["channels"] = len(self.all_channel_ids)
        self.counts["attachments"] = len(self.attachments)
        self.counts["metadata"] = len(self.metadata)
        return {"errors": self.errors, "warnings": self.warnings, "dropped": self.dropped,
                "fatal": fatal, "counts": self.counts,
                "ok": not self.errors and not self.dropped["errors"]}


def check_file(path, **kw):
    with open(path, "rb") as f:
        size = f.seek(0, 2)
        if size == 0:
            d = Doctor(b"", **kw)
            return dict(d.examine(), file=path)
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as m:
            buf = memoryview(m)
            d = Doctor(buf, **kw)
            try:
                rep = d.examine()
            finally:
                # the doctor's views into the map must go before the map closes
                del d
                buf.release()
    return dict(rep, file=path)


def main(argv=None):
    ap = argparse.ArgumentParser(description="Check an MCAP file structure (a Python port of `mcap doctor`).")
    ap.add_argument("file")
    ap.add_argument("--json", action="store_true", help="print a JSON report")
    ap.add_argument("--strict-message-order", action="store_true", help="require that messages have a monotonic log time")
    ap.add_argument("--doctor-only", action="store_true", help="only the checks of mcap doctor, not the extra spec checks")
    ap.add_argument("--max-chunk-bytes", type=int, default=1 << 30, help="largest uncompressed chunk decompressed")
    ap.add_argument("--max-reports", type=int, default=1000, help="problems kept per kind (the rest counted)")
    a = ap.parse_args(argv)
    try:
        rep = check_file(a.file, strict_order=a.strict_message_order, doctor_only=a.doctor_only,
                         max_chunk=a.max_chunk_bytes, max_reports=a.max_reports)
    except OSError as e:
        print("mcap_doctor: cannot read %s: %s" % (a.file, e), file=sys.stderr)
        return 2
    if a.json:
        print(json.dumps(rep, indent=1))
    else:
        for w in rep["warnings"]:
            print("warning: %s%s" % (w["message"], " [spec]" if w["check"] == "spec" else ""))
        for e in rep["errors"]:
            print("error: %s%s" % (e["message"], " [spec]" if e["check"] == "spec" else ""))
        ne = len(rep["errors"]) + rep["dropped"]["errors"]
        nw = len(rep["warnings"]) + rep["dropped"]["warnings"]
        c = rep["counts"]
        print("mcap_doctor: %s: %d errors, %d warnings (%d records, %d chunks, %d messages, %d chunk indexes)"
              % (a.file, ne, nw, c["records"], c["chunks"], c["messages"], c["chunk_indexes"]))
        if ne:
            print("Doctor command failed: encountered %d errors" % ne)
    return 0 if rep["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())

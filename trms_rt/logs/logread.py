"""Reading MCAP logs: check a file, iterate it in bounded memory, recover a killed or damaged one.

Every chunk is checked against its CRC before its messages are used. A damaged chunk (a bit
flipped on disk, a bad copy) is skipped and named in a "problem" record, with the log times it
held, and reading goes on with the next chunk: damage costs that chunk's messages, and wrong
values never pass on silently into a report, an identification or a recovered file.

The writing half is :mod:`trms_rt.logs.recorder`; this module and it are the only users of mcap.
"""

from __future__ import annotations

import datetime
import heapq
import io
import json
import os
import zlib
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, NamedTuple

from trms_rt._version import __version__
from trms_rt.errors import LogError
from trms_rt.logs.recorder import SCHEMAS, TOPICS

MCAP_MAGIC = b"\x89MCAP0\r\n"
RECORD_SIZE_LIMIT = 1 << 30  # bytes; a damaged length field must not make the reader allocate 4 GiB
CHUNK_SIZE_LIMIT = 64 << 20  # bytes a chunk may hold uncompressed (the recorder writes 512 KiB chunks)
MERGE_LIMIT = 100_000  # messages held to merge overlapping chunks in log-time order
RECORDER_LIBRARY = "trms-rt"  # Header.library prefix of a file the recorder wrote
RECORDER_CHANNELS = dict(enumerate(TOPICS, 1))  # the ids the recorder's writer gives its channels


@dataclass
class LogContents:
    """A decoded log: messages per topic (JSON objects, in log order) and the file's facts."""

    messages: dict[str, list[dict]] = field(default_factory=dict)
    metadata: dict[str, dict] = field(default_factory=dict)
    attachments: dict[str, bytes] = field(default_factory=dict)
    indexed: bool = True
    problems: list[str] = field(default_factory=list)


class LogRecord(NamedTuple):
    """One item of a log, as :func:`iter_log` yields it.

    ``kind`` is "message" (``name`` = topic, ``value`` = the JSON object, ``log_time_ns``),
    "metadata" (``value`` a dict), "attachment" (``value`` bytes), "problem" (``name`` = text;
    ``value`` False for a log without index) or "damaged" (``name`` = text: a chunk whose
    messages were skipped).
    """

    kind: str
    name: str
    value: Any = None
    log_time_ns: int = 0
    raw: Any = None  # the mcap record (messages: for rewriting)

    @property
    def is_problem(self) -> bool:
        """A "problem" or "damaged" record: something a tool reading the log should say."""
        return self.kind in ("problem", "damaged")


def check_mcap(path: str | Path) -> None:
    """Raise :class:`LogError` unless ``path`` is a readable regular file that starts like an MCAP file."""
    p = Path(path)
    try:
        if not p.exists():
            link = " (a symlink to nowhere, or a symlink loop)" if p.is_symlink() else ""
            raise LogError(f"{p}: not found{link}")
    except OSError as exc:  # a symlink loop, a name too long
        raise LogError(f"{p}: cannot be opened ({exc.strerror or exc})") from None
    if not p.is_file():
        raise LogError(f"{p}: not a regular file; give an .mcap log")
    try:
        with open(p, "rb") as fh:
            head = fh.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise LogError(f"{p}: cannot be read ({exc.strerror})") from None
    if head != MCAP_MAGIC:
        raise LogError(
            f"{p}: not an MCAP file (it does not start with the MCAP magic); give a log "
            "written by `--log FILE.mcap` or `trms-rt serve`"
        )


def _decode(topic: str, data: bytes, bad: Counter) -> dict | None:
    try:
        obj = json.loads(data)
    except (ValueError, RecursionError):  # UnicodeDecodeError is a ValueError
        bad[topic] += 1
        return None
    if not isinstance(obj, dict):
        bad[topic] += 1
        return None
    return obj


def _utc(ns: int) -> str:
    try:
        return datetime.datetime.fromtimestamp(ns / 1e9, datetime.UTC).isoformat(timespec="milliseconds")
    except (OverflowError, OSError, ValueError):  # a damaged header's times
        return f"{ns} ns"


def _damaged(chunk_offset: int, start_ns: int, end_ns: int, exc: BaseException) -> LogRecord:
    return LogRecord(
        "damaged",
        f"chunk at byte {chunk_offset} (log time {_utc(start_ns)} to {_utc(end_ns)}) is damaged "
        f"({exc.__class__.__name__}{': ' + str(exc)[:120] if str(exc) else ''}): its messages were skipped, "
        "the rest of the log was read",
    )


def _decompressed(chunk: Any) -> Any:
    """``chunk`` with its records uncompressed, in at most :data:`CHUNK_SIZE_LIMIT` bytes of memory.

    The mcap reader allocates what the chunk's ``uncompressed_size`` claims before it decompresses
    (2 GB for a 61 KB file that claims so); here the claim is bounded first, and the output is cut
    at the bound whatever the data expands to.
    """
    import dataclasses

    claim = int(chunk.uncompressed_size)
    if not 0 <= claim <= CHUNK_SIZE_LIMIT:
        raise ValueError(f"the chunk claims {claim} bytes uncompressed, over the {CHUNK_SIZE_LIMIT} a chunk may hold")
    if chunk.compression == "zstd":
        import zstandard

        # streamed: a frame that expands past the claim is cut at claim + 1 bytes and refused below
        with zstandard.ZstdDecompressor().stream_reader(io.BytesIO(chunk.data), read_across_frames=True) as reader:
            raw = _read_up_to(reader, claim + 1)
    elif chunk.compression == "lz4":
        import lz4.frame

        raw = lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=claim + 1)
    elif chunk.compression == "":
        raw = chunk.data
    else:
        raise ValueError(f"unknown chunk compression {chunk.compression[:20]!r}")
    if len(raw) != claim:
        raise ValueError(f"the chunk holds {len(raw)} bytes uncompressed where it claims {claim}")
    return dataclasses.replace(chunk, compression="", data=raw)


def _read_up_to(reader: Any, limit: int) -> bytes:
    parts, got = [], 0
    while got < limit:
        block = reader.read(min(limit - got, 1 << 20))
        if not block:
            break
        parts.append(block)
        got += len(block)
    return b"".join(parts)


def _chunk_messages(chunk: Any, channels: dict[int, str]) -> list[LogRecord]:
    """The messages of one chunk after its CRC check (channels found in it are added to ``channels``)."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import breakup_chunk

    out = []
    for r in breakup_chunk(_decompressed(chunk), validate_crc=True):
        if isinstance(r, Channel):
            channels[r.id] = r.topic
        elif isinstance(r, Message):
            out.append(LogRecord("message", channels.get(r.channel_id, "?"), r.data, r.log_time, r))
    return out


def _summary(fh: IO[bytes]) -> tuple[Any, str]:
    """The file's summary section (channels, chunk index) after its CRC check, or (None, why not)."""
    from mcap.reader import make_reader

    try:
        size = fh.seek(0, os.SEEK_END)
        if size < 2 * len(MCAP_MAGIC) + 29:
            return None, "no footer"
        fh.seek(size - len(MCAP_MAGIC) - 29)  # the footer: opcode, length, two offsets and the summary CRC
        footer = fh.read(29)
        start = int.from_bytes(footer[9:17], "little")
        stored = int.from_bytes(footer[25:29], "little")
        if footer[0] != 0x02 or not 0 < start <= size - len(MCAP_MAGIC) - 29:
            return None, "no footer"
        if stored:  # CRC of everything from the summary's start through the footer's offset fields
            fh.seek(start)
            crc, left = 0, size - len(MCAP_MAGIC) - 4 - start
            while left > 0:  # in blocks: a damaged offset may point anywhere in a large file
                block = fh.read(min(left, 1 << 20))
                if not block:
                    break
                crc, left = zlib.crc32(block, crc), left - len(block)
            if crc != stored:
                return None, "the index (summary section) is damaged"
        fh.seek(0)
        return make_reader(fh).get_summary(), ""
    except Exception:  # a bad summary: the mcap reader's own exception types
        return None, "the index (summary section) cannot be read"
    finally:
        fh.seek(0)


def _iter_indexed(fh: IO[bytes], summary: Any) -> Iterator[LogRecord]:
    """Messages through the chunk index, merged in log-time order; each chunk read and checked alone."""
    from mcap.records import Attachment, Chunk

    channels = {cid: ch.topic for cid, ch in summary.channels.items()}
    heap: list[tuple[int, int, LogRecord]] = []
    seq = 0
    overlapped = False
    for ci in sorted(summary.chunk_indexes, key=lambda c: (c.message_start_time, c.chunk_start_offset)):
        while heap and (heap[0][0] < ci.message_start_time or len(heap) > MERGE_LIMIT):
            # chunks whose times overlap without end would hold every message: past the bound, the
            # earliest held goes out, and the order is said to be approximate
            overlapped = overlapped or heap[0][0] >= ci.message_start_time
            yield heapq.heappop(heap)[2]
        try:
            chunk, _ = _record_at(fh, ci.chunk_start_offset, ci.chunk_length, Chunk)
            for rec in _chunk_messages(chunk, channels):
                heapq.heappush(heap, (rec.log_time_ns, seq, rec))
                seq += 1
        except Exception as exc:  # CRC, decompression, a bad record: the mcap reader's and zstd's own types
            yield _damaged(ci.chunk_start_offset, ci.message_start_time, ci.message_end_time, exc)
    while heap:
        yield heapq.heappop(heap)[2]
    if overlapped:
        yield LogRecord(
            "problem",
            f"chunks overlap in log time beyond {MERGE_LIMIT} messages: some messages are out of time order "
            "(not written by trms-rt's recorder?)",
        )
    yield from _metadata(fh)
    for ai in summary.attachment_indexes:
        try:
            a, raw = _record_at(fh, ai.offset, ai.length, Attachment)
            stored = int.from_bytes(raw[-4:], "little")  # the mcap reader skips this check
            if stored and zlib.crc32(raw[9:-4]) != stored:
                raise ValueError("CRC mismatch")
        except Exception as exc:  # the mcap reader's own types
            yield LogRecord("problem", f"attachment {ai.name[:60]!r} is damaged ({exc}): skipped")
            continue
        yield LogRecord("attachment", a.name, a.data, raw=a)


def _record_at(fh: IO[bytes], offset: int, length: int, kind: type) -> tuple[Any, bytes]:
    """The ``kind`` record the index puts at ``offset`` (``length`` bytes with its framing), and its bytes.

    Only ``length`` bytes are read: a damaged length field inside cannot make the reader allocate more.
    """
    from mcap.stream_reader import StreamReader

    if not 9 < length <= RECORD_SIZE_LIMIT:
        raise ValueError(f"indexed length {length}")
    fh.seek(offset)
    raw = fh.read(length)
    rec = next(iter(StreamReader(io.BytesIO(raw), skip_magic=True, emit_chunks=True, record_size_limit=length).records))
    if not isinstance(rec, kind):
        raise ValueError(f"a {rec.__class__.__name__} record where the index puts a {kind.__name__}")
    return rec, raw


def _metadata(fh: IO[bytes]) -> Iterator[LogRecord]:
    from mcap.reader import make_reader

    fh.seek(0)
    try:
        for m in make_reader(fh).iter_metadata():
            yield LogRecord("metadata", m.name, dict(m.metadata))
    except Exception as exc:  # the mcap reader's own types
        yield LogRecord("problem", f"the log's metadata is damaged ({exc.__class__.__name__}): skipped")


def _iter_stream(fh: IO[bytes]) -> Iterator[LogRecord]:
    """Every record front to back (a log without index); a damaged chunk is skipped, a damaged framing ends it."""
    from mcap.records import Attachment, Channel, Chunk, Header, Message, Metadata
    from mcap.stream_reader import StreamReader

    channels: dict[int, str] = {}
    recorder_file = False
    reader = StreamReader(fh, skip_magic=False, emit_chunks=True, record_size_limit=RECORD_SIZE_LIMIT)
    try:
        for rec in reader.records:
            if isinstance(rec, Header):
                recorder_file = rec.library.startswith(RECORDER_LIBRARY)
            elif isinstance(rec, Chunk):
                try:
                    msgs = _chunk_messages(rec, channels)
                except Exception as exc:  # CRC, decompression: the chunk's own damage
                    # the reader has just read the whole record: it started its length before here
                    size = 9 + 40 + len(rec.compression.encode()) + len(rec.data)
                    yield _damaged(fh.tell() - size, rec.message_start_time, rec.message_end_time, exc)
                    continue
                for m in msgs:
                    if m.name == "?" and recorder_file:
                        # the chunk that declared the channels was the damaged one: the recorder's ids are fixed
                        m = m._replace(name=RECORDER_CHANNELS.get(m.raw.channel_id, "?"))
                    yield m
            elif isinstance(rec, Channel):
                channels[rec.id] = rec.topic
            elif isinstance(rec, Message):
                yield LogRecord("message", channels.get(rec.channel_id, "?"), rec.data, rec.log_time, rec)
            elif isinstance(rec, Metadata):
                yield LogRecord("metadata", rec.name, dict(rec.metadata))
            elif isinstance(rec, Attachment):
                yield LogRecord("attachment", rec.name, rec.data, raw=rec)  # the stream reader drops its CRC
    except Exception as exc:  # the truncated tail of a killed file, or damage: the mcap reader's own types
        yield LogRecord("problem", f"file ends in a truncated or damaged record ({exc.__class__.__name__})")


def iter_log(path: str | Path) -> Iterator[LogRecord]:
    """Every item of a log in order, JSON messages decoded, in bounded memory.

    A log with an index is read chunk by chunk through it, in log-time order; otherwise (a
    killed writer) front to back, and a "problem" record says so first. A damaged chunk gives
    a "damaged" record and its messages are skipped. Messages that are not JSON objects
    (another tool's log) are skipped and counted in a "problem" record at the end.

    Raises
    ------
    LogError
        Not an MCAP file, or it cannot be read.
    """
    check_mcap(path)
    bad: Counter = Counter()
    with open(path, "rb") as fh:
        summary, why = _summary(fh)
        if summary is not None and summary.chunk_indexes:
            items = _iter_indexed(fh, summary)
        else:
            if why == "no footer":
                yield LogRecord(
                    "problem",
                    "file was not finished (no index): killed while logging? `trms-rt log recover` rewrites it",
                    False,
                )
            elif why:
                yield LogRecord("problem", f"{why}: read front to back; `trms-rt log recover` rewrites it", False)
            items = _iter_stream(fh)
        for rec in items:
            if rec.kind == "message":
                obj = _decode(rec.name, rec.value, bad)
                if obj is not None:
                    yield rec._replace(value=obj)
            else:
                yield rec
    for topic, n in sorted(bad.items()):
        yield LogRecord("problem", f"{n} message(s) on {topic} are not JSON objects (not a trms-rt channel?): skipped")


def read_log(path: str | Path, keep: Callable[[str, dict], bool] | None = None) -> LogContents:
    """A whole log in memory (``keep(topic, message)`` limits which messages are held).

    A damaged chunk is one of :attr:`LogContents.problems`.

    Raises
    ------
    LogError
        Not an MCAP file, or it cannot be read.
    """
    out = LogContents()
    for rec in iter_log(path):
        if rec.kind == "message":
            if keep is None or keep(rec.name, rec.value):
                out.messages.setdefault(rec.name, []).append(rec.value)
        elif rec.kind == "metadata":
            out.metadata[rec.name] = rec.value
        elif rec.kind == "attachment":
            out.attachments[rec.name] = rec.value
        else:
            if rec.value is False:
                out.indexed = False
            out.problems.append(rec.name)
    return out


def recover(src: str | Path, dst: str | Path) -> dict:
    """Rewrite a killed (unindexed) or damaged log into an indexed one; returns what was kept and lost.

    Damaged chunks are left out (``damaged_chunks`` in the result lists them); everything
    before and after them is kept. ``dst`` is written beside itself as a temporary file,
    fsynced, then linked into place (:func:`trms_rt.newfile.publish_new`): an interrupted
    recovery leaves no half file, a file made at ``dst`` meanwhile is never replaced, and the
    input is never written. When no message could be recovered, ``dst`` is not created.

    Raises
    ------
    LogError
        ``src`` is not an MCAP file; ``dst`` is ``src`` (same file, link or symlink), exists,
        is not in an existing directory, or cannot be written.
    """
    from mcap.writer import CompressionType, Writer

    from trms_rt.newfile import publish_new, temp_beside

    src, dst = Path(src), Path(dst)
    check_mcap(src)
    if dst.exists() or dst.is_symlink():
        if dst.exists() and os.path.samefile(src, dst):
            raise LogError(
                f"{dst} is the input {src} (or a link to it); recovering onto the input would "
                "destroy it: give a new file name"
            )
        raise LogError(f"{dst} already exists; give a new file name (nothing is overwritten)")
    if not dst.parent.is_dir():
        raise LogError(f"{dst}: directory {dst.parent} does not exist; create it or give another path")
    topics: dict[str, int] = {}
    counts: dict[str, int] = {}
    damaged: list[str] = []
    last_ns = 0
    truncated = False
    tmp = temp_beside(dst)
    try:
        with open(tmp, "xb") as fh:
            w = Writer(fh, compression=CompressionType.ZSTD)
            w.start(profile="", library=f"trms-rt {__version__} (recovered)")
            for topic, schema in SCHEMAS.items():
                sid = w.register_schema(name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode())
                topics[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            with open(src, "rb") as sfh:
                for rec in _iter_stream(sfh):
                    if rec.kind == "message":
                        if rec.name not in topics:
                            continue
                        msg = rec.raw
                        w.add_message(
                            topics[rec.name],
                            log_time=msg.log_time,
                            data=msg.data,
                            publish_time=msg.publish_time,
                            sequence=msg.sequence,
                        )
                        counts[rec.name] = counts.get(rec.name, 0) + 1
                        last_ns = max(last_ns, msg.log_time)
                    elif rec.kind == "metadata":
                        w.add_metadata(rec.name, rec.value)
                    elif rec.kind == "attachment":
                        a = rec.raw
                        w.add_attachment(
                            create_time=a.create_time,
                            log_time=a.log_time,
                            name=a.name,
                            media_type=a.media_type,
                            data=a.data,
                        )
                    elif rec.kind == "damaged":
                        damaged.append(rec.name)
                    else:
                        truncated = True
            w.finish()
            fh.flush()
            os.fsync(fh.fileno())
        if counts:  # nothing recovered: no output file at all
            publish_new(tmp, dst)
    except FileExistsError:
        raise LogError(f"{dst} was made while this ran; nothing is overwritten: give a new file name") from None
    except OSError as exc:
        raise LogError(f"cannot write {dst}: {exc.strerror or exc}; nothing was written") from None
    finally:
        if tmp.exists():
            tmp.unlink()
    return {"messages": counts, "last_log_time_ns": last_ns, "truncated_tail": truncated, "damaged_chunks": damaged}

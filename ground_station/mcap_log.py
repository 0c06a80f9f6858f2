"""Crash-tolerant MCAP logging for the ground station.

:class:`McapLog` wraps :class:`mcap.writer.Writer` on a file path and computes
a valid MCAP file from a stream of timestamped messages: channels are
registered once per topic (schemas once per name), messages are grouped into
compressed chunks, and the summary section (statistics, chunk/metadata/
attachment indexes) is written by :meth:`McapLog.close`.  Log times are the
simulation clock in integer nanoseconds.

Durability: ``mcap.writer.Writer`` keeps the open chunk in memory until it
exceeds ``chunk_size``, so on its own a killed process loses the whole open
chunk.  :meth:`McapLog.flush` therefore ends the open chunk early (a complete
Chunk record plus its MessageIndex records), flushes the file object and
``os.fsync``-s it.  Every write checks the wall clock and flushes once
``flush_interval_s`` has passed since the last flush, so a SIGKILL (or power
loss, thanks to fsync) loses at most about ``flush_interval_s`` of data.
Writes from several threads (e.g. Zenoh callbacks) are serialised by a lock.

A file whose writer died has no summary or footer.  :func:`iter_records_tolerant`
reads one anyway: it finds the end of the last complete top-level record and
streams the records before it (chunks decoded, CRCs checked);
:func:`read_messages_tolerant` resolves them to ``(schema, channel, message)``
tuples and :func:`recover` rewrites them into a new, finalised file.
"""

from __future__ import annotations

import json
import os
import struct
import threading
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import IO, Any, BinaryIO

from mcap.exceptions import EndOfFile, InvalidMagic, McapError
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    DataEnd,
    Footer,
    McapRecord,
    Message,
    Metadata,
    Schema,
)
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

__all__ = [
    "McapLog",
    "available_compressions",
    "default_compression",
    "TolerantReadResult",
    "complete_prefix_length",
    "iter_records_tolerant",
    "read_messages_tolerant",
    "recover",
]

MCAP_MAGIC = b"\x89MCAP0\r\n"
_UINT64_MAX = 2**64 - 1
_LIBRARY = "soundseek-ground-station"

_COMPRESSIONS = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}


def available_compressions() -> list[str]:
    """Chunk compressions usable with the installed mcap, best first."""
    out = []
    try:
        import zstandard  # noqa: F401  (a dependency of mcap >= 1.0)

        out.append("zstd")
    except ImportError:
        pass
    try:
        import lz4.frame  # noqa: F401  (a dependency of mcap >= 1.0)

        out.append("lz4")
    except ImportError:
        pass
    out.append("none")
    return out


def default_compression() -> str:
    """``"zstd"`` when available (best ratio, Foxglove's default), else ``"lz4"``, else ``"none"``."""
    return available_compressions()[0]


def _uint64(value: int, what: str) -> int:
    v = int(value)
    if not 0 <= v <= _UINT64_MAX:
        raise ValueError(f"{what} must be a uint64 nanosecond count, got {value!r}")
    return v


def _json_default(obj: Any) -> Any:
    if hasattr(obj, "tolist"):  # numpy arrays and scalars
        return obj.tolist()
    if hasattr(obj, "item"):
        return obj.item()
    raise TypeError(f"Object of type {type(obj).__name__} is not JSON serializable")


def _json_bytes(obj: Any) -> bytes:
    return json.dumps(obj, separators=(",", ":"), ensure_ascii=False, allow_nan=False,
                      default=_json_default).encode("utf-8")


class McapLog:
    """An MCAP file being written, flushed durably every ``flush_interval_s``.

    :param path: file to create (truncated if it exists).
    :param chunk_size: uncompressed bytes after which a chunk is closed even
        between flushes.
    :param compression: ``"zstd"``, ``"lz4"``, ``"none"`` or ``None``
        (= :func:`default_compression`).
    :param flush_interval_s: wall-clock seconds between automatic flushes
        triggered by writes; ``0`` flushes after every write, ``None``
        disables automatic flushing.
    :param profile: MCAP header profile (empty: none).

    Use as a context manager or call :meth:`close`; an unclosed file is still
    readable with :func:`read_messages_tolerant` up to its last flush.
    """

    def __init__(self, path: str | os.PathLike[str], *, chunk_size: int = 1 << 20,
                 compression: str | None = None, flush_interval_s: float | None = 0.5,
                 profile: str = "", library: str = _LIBRARY) -> None:
        comp = default_compression() if compression is None else str(compression).lower()
        if comp == "":
            comp = "none"
        if comp not in _COMPRESSIONS:
            raise ValueError(f"unknown compression {compression!r}; expected one of {sorted(_COMPRESSIONS)}")
        if comp not in available_compressions():
            raise ValueError(f"compression {comp!r} is not available with the installed packages")
        if int(chunk_size) <= 0:
            raise ValueError("chunk_size must be positive")
        if flush_interval_s is not None and flush_interval_s < 0:
            raise ValueError("flush_interval_s must be >= 0 or None")

        self._path = os.fspath(path)
        self._compression = comp
        self._chunk_size = int(chunk_size)
        self._flush_interval_s = flush_interval_s
        self._lock = threading.RLock()
        self._closed = False
        self._channels: dict[str, tuple[int, str, str | None]] = {}  # topic -> (id, msg enc, schema name)
        self._schemas: dict[str, tuple[int, str, bytes]] = {}  # name -> (id, encoding, data)
        self._counts: dict[str, int] = {}
        self._durable_counts: dict[str, int] = {}
        self._file: BinaryIO = open(self._path, "wb")
        try:
            self._writer = Writer(self._file, chunk_size=self._chunk_size,
                                  compression=_COMPRESSIONS[comp])
            self._writer.start(profile=profile, library=library)
            self._sync()
        except BaseException:
            self._file.close()
            raise
        self._last_flush = time.monotonic()

    # ------------------------------------------------------------------ info
    @property
    def path(self) -> str:
        return self._path

    @property
    def compression(self) -> str:
        return self._compression

    @property
    def chunk_size(self) -> int:
        return self._chunk_size

    @property
    def flush_interval_s(self) -> float | None:
        return self._flush_interval_s

    @property
    def closed(self) -> bool:
        return self._closed

    def counts(self) -> dict[str, int]:
        """Messages written so far, per topic (every registered topic appears)."""
        with self._lock:
            return dict(self._counts)

    def durable_counts(self) -> dict[str, int]:
        """Per-topic message counts as of the last completed flush (or close)."""
        with self._lock:
            return dict(self._durable_counts)

    @property
    def durable_count(self) -> int:
        """Total messages on disk (fsync-ed) as of the last completed flush."""
        with self._lock:
            return sum(self._durable_counts.values())

    def topics(self) -> list[str]:
        with self._lock:
            return list(self._channels)

    def channel_id(self, topic: str) -> int:
        """The MCAP channel id of a registered ``topic`` (KeyError otherwise)."""
        with self._lock:
            return self._channels[topic][0]

    # ---------------------------------------------------------- registration
    def channel(self, topic: str, *, message_encoding: str, schema_name: str | None = None,
                schema_encoding: str | None = None, schema_data: bytes = b"",
                metadata: Mapping[str, str] | None = None) -> int:
        """Register ``topic`` (once; later calls return the cached id).

        A schema is registered once per ``schema_name`` and shared by every
        channel naming it; ``schema_name=None`` means a schemaless channel.
        Re-registering a topic or a schema name with different parameters
        raises ``ValueError``.
        """
        with self._lock:
            self._check_open()
            if topic in self._channels:
                cid, enc, sname = self._channels[topic]
                if enc != message_encoding or sname != schema_name:
                    raise ValueError(
                        f"topic {topic!r} already registered with message_encoding={enc!r}, "
                        f"schema_name={sname!r}")
                if schema_name is not None:
                    self._schema_id(schema_name, schema_encoding, schema_data)  # consistency check
                return cid
            if schema_name is None:
                if schema_data or schema_encoding:
                    raise ValueError("schema_encoding/schema_data given without schema_name")
                schema_id = 0
            else:
                schema_id = self._schema_id(schema_name, schema_encoding, schema_data)
            md = {str(k): str(v) for k, v in (metadata or {}).items()}
            cid = self._writer.register_channel(topic=topic, message_encoding=message_encoding,
                                                schema_id=schema_id, metadata=md)
            self._channels[topic] = (cid, message_encoding, schema_name)
            self._counts[topic] = 0
            self._durable_counts.setdefault(topic, 0)
            return cid

    def _schema_id(self, name: str, encoding: str | None, data: bytes) -> int:
        data = bytes(data)
        if encoding is None:
            if data:
                raise ValueError(f"schema {name!r}: schema_data given without schema_encoding")
            encoding = ""
        if name in self._schemas:
            sid, enc, sdata = self._schemas[name]
            if enc != encoding or sdata != data:
                raise ValueError(f"schema {name!r} already registered with different encoding/data")
            return sid
        sid = self._writer.register_schema(name=name, encoding=encoding, data=data)
        self._schemas[name] = (sid, encoding, data)
        return sid

    # ---------------------------------------------------------------- writes
    def write(self, topic: str, log_time_ns: int, data: bytes, publish_time_ns: int | None = None) -> None:
        """Append one message to ``topic`` (which must be registered: KeyError otherwise).

        ``publish_time_ns`` defaults to ``log_time_ns``; the MCAP sequence
        number is the per-topic message index (mod 2**32).
        """
        if isinstance(data, str):
            raise TypeError("data must be bytes; use write_json for objects")
        with self._lock:
            self._check_open()
            try:
                cid = self._channels[topic][0]
            except KeyError:
                raise KeyError(f"unknown topic {topic!r}: register it with channel() first") from None
            lt = _uint64(log_time_ns, "log_time_ns")
            pt = lt if publish_time_ns is None else _uint64(publish_time_ns, "publish_time_ns")
            n = self._counts[topic]
            self._writer.add_message(channel_id=cid, log_time=lt, data=bytes(data),
                                     publish_time=pt, sequence=n & 0xFFFFFFFF)
            self._counts[topic] = n + 1
            self._maybe_flush_locked()

    def write_json(self, topic: str, log_time_ns: int, obj: Any, publish_time_ns: int | None = None) -> None:
        """:meth:`write` of ``obj`` as compact UTF-8 JSON (NaN/inf raise ValueError)."""
        self.write(topic, log_time_ns, _json_bytes(obj), publish_time_ns)

    def metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Add a Metadata record ``name`` with string keys and values."""
        for k, v in data.items():
            if not isinstance(k, str) or not isinstance(v, str):
                raise TypeError(f"metadata {name!r}: keys and values must be str, got {k!r}: {v!r}")
        with self._lock:
            self._check_open()
            self._writer.add_metadata(name=name, data=dict(data))
            self._maybe_flush_locked()

    def attachment(self, name: str, media_type: str, data: bytes, log_time_ns: int = 0,
                   create_time_ns: int = 0) -> None:
        """Add an Attachment record (e.g. the run's config file)."""
        with self._lock:
            self._check_open()
            self._writer.add_attachment(create_time=_uint64(create_time_ns, "create_time_ns"),
                                        log_time=_uint64(log_time_ns, "log_time_ns"),
                                        name=name, media_type=media_type, data=bytes(data))
            self._maybe_flush_locked()

    # ------------------------------------------------------------ durability
    def maybe_flush(self) -> bool:
        """Flush if ``flush_interval_s`` has passed since the last flush.

        Writes call this themselves; a node that may go quiet can call it from
        a timer so the tail of the log does not wait for the next write.
        Returns whether a flush happened.
        """
        with self._lock:
            if self._closed:
                return False
            return self._maybe_flush_locked()

    def _maybe_flush_locked(self) -> bool:
        iv = self._flush_interval_s
        if iv is None or time.monotonic() - self._last_flush < iv:
            return False
        self._flush_locked()
        return True

    def flush(self) -> None:
        """Make everything written so far durable and readable after a crash.

        Ends the open chunk (writing it and its message indexes), flushes the
        file object and fsyncs the file.  No-op after :meth:`close`.
        """
        with self._lock:
            if self._closed:
                return
            self._flush_locked()

    def _flush_locked(self) -> None:
        w = self._writer
        if hasattr(w, "flush"):  # mcap >= 1.2: ends the chunk, writes, flushes the stream
            w.flush()
        else:  # older mcap: end the chunk through the private method
            w._Writer__finalize_chunk()  # type: ignore[attr-defined]
        self._sync()
        self._durable_counts = dict(self._counts)
        self._last_flush = time.monotonic()

    def _sync(self) -> None:
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        """Write the summary section and footer, fsync and close; idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._writer.finish()
                self._sync()
                self._durable_counts = dict(self._counts)
            finally:
                self._file.close()

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"McapLog {self._path!r} is closed")

    def __enter__(self) -> McapLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return (f"McapLog({self._path!r}, {state}, compression={self._compression!r}, "
                f"topics={len(self._channels)}, messages={sum(self._counts.values())})")


# ----------------------------------------------------------------------------
# Reading files that were not closed (crash recovery)
# ----------------------------------------------------------------------------


def complete_prefix_length(f: IO[bytes]) -> int:
    """Byte length of the longest prefix of ``f`` made of complete top-level records.

    Walks the record headers (opcode, uint64 length) from the magic on and
    stops at the first record that runs past the end of the file, at a zero
    opcode (a zero-filled tail), or at a footer whose closing magic is
    missing.  For a complete file this is the file size.  ``f`` must be seekable.
    """
    f.seek(0, os.SEEK_END)
    size = f.tell()
    f.seek(0)
    if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        raise InvalidMagic(b"")
    pos = len(MCAP_MAGIC)
    while True:
        head = f.read(9)
        if len(head) < 9:
            return pos
        opcode, length = struct.unpack("<BQ", head)
        end = pos + 9 + length
        if opcode == 0 or end > size:
            return pos
        if opcode == Opcode.FOOTER:
            f.seek(end)
            return end + len(MCAP_MAGIC) if f.read(len(MCAP_MAGIC)) == MCAP_MAGIC else pos
        f.seek(end)
        pos = end


class _Bounded:
    """Read-only view of the first ``limit`` bytes of a file object."""

    def __init__(self, f: IO[bytes], limit: int) -> None:
        self._f, self._left = f, limit

    def read(self, n: int = -1) -> bytes:
        if n is None or n < 0 or n > self._left:
            n = self._left
        data = self._f.read(n)
        self._left -= len(data)
        return data


@dataclass
class TolerantReadResult:
    """How far :func:`iter_records_tolerant` got (filled in as it runs)."""

    file_bytes: int = 0
    valid_bytes: int = 0
    complete: bool = False  # the file has its DataEnd record (was closed properly)
    error: str | None = None  # a damaged record inside the complete prefix, if any


def iter_records_tolerant(path: str | os.PathLike[str], *, validate_crcs: bool = True,
                          result: TolerantReadResult | None = None) -> Iterator[McapRecord]:
    """Stream the data-section records of an MCAP file, finished or not.

    Chunks are decoded into their Schema/Channel/Message records (CRC-checked
    if ``validate_crcs``).  Iteration ends at the DataEnd record of a closed
    file, or at the truncation point of a crashed one; a damaged record
    inside the complete prefix also ends it and is described in
    ``result.error``.  The summary section is not read.
    """
    res = result if result is not None else TolerantReadResult()
    with open(path, "rb") as f:
        f.seek(0, os.SEEK_END)
        res.file_bytes = f.tell()
        res.valid_bytes = complete_prefix_length(f)
        f.seek(0)
        reader = StreamReader(_Bounded(f, res.valid_bytes), validate_crcs=validate_crcs,  # type: ignore[arg-type]
                              record_size_limit=None)
        records = reader.records
        while True:
            try:
                record = next(records)
            except (StopIteration, EndOfFile):
                return
            except (McapError, ValueError, struct.error) as e:
                # ValueError covers CRCValidationError and zstd/lz4 decompression errors
                res.error = f"{type(e).__name__}: {e}"
                return
            if isinstance(record, DataEnd):
                res.complete = True
                return
            if isinstance(record, Footer):
                return
            yield record


def read_messages_tolerant(path: str | os.PathLike[str], *, topics: set[str] | None = None,
                           validate_crcs: bool = True, result: TolerantReadResult | None = None,
                           ) -> Iterator[tuple[Schema | None, Channel, Message]]:
    """``(schema, channel, message)`` in file order from a finished or truncated file."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    for rec in iter_records_tolerant(path, validate_crcs=validate_crcs, result=result):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is None:
                raise McapError(f"message on unknown channel {rec.channel_id}")
            if topics is not None and ch.topic not in topics:
                continue
            yield (schemas.get(ch.schema_id) if ch.schema_id else None), ch, rec


def recover(src: str | os.PathLike[str], dst: str | os.PathLike[str], **log_kwargs: Any) -> TolerantReadResult:
    """Rewrite what survives of ``src`` into a finalised MCAP file ``dst``.

    Schemas, channels, messages (with their log and publish times),
    metadata and attachments are copied in order; the result says how much of
    ``src`` was usable.  ``log_kwargs`` go to :class:`McapLog`.
    """
    res = TolerantReadResult()
    schemas: dict[int, Schema] = {}
    topic_of: dict[int, str] = {}
    log_kwargs.setdefault("flush_interval_s", None)
    with McapLog(dst, **log_kwargs) as out:
        for rec in iter_records_tolerant(src, result=res):
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                s = schemas.get(rec.schema_id) if rec.schema_id else None
                out.channel(rec.topic, message_encoding=rec.message_encoding,
                            schema_name=s.name if s else None,
                            schema_encoding=s.encoding if s else None,
                            schema_data=s.data if s else b"", metadata=rec.metadata)
                topic_of[rec.id] = rec.topic
            elif isinstance(rec, Message):
                out.write(topic_of[rec.channel_id], rec.log_time, rec.data, rec.publish_time)
            elif isinstance(rec, Metadata):
                out.metadata(rec.name, rec.metadata)
            elif isinstance(rec, Attachment):
                out.attachment(rec.name, rec.media_type, rec.data, rec.log_time, rec.create_time)
    return res

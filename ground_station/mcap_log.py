"""Crash-tolerant MCAP logging for the ground station.

:class:`McapLog` writes an MCAP file through foxglove-sdk's public writer (``foxglove.open_mcap``,
a Rust core) in compressed chunks; :meth:`McapLog.close` writes the summary section. Log times are
the simulation clock in integer nanoseconds. The SDK's conventions hold: a channel is written with
its first message, a message's publish time is its log time and its sequence number counts its
channel's messages from 1, and a channel without a schema refers to an empty Schema record (the
MCAP spec's "no schema available"; the readers below return None for it).

Every ``flush_interval_s`` of wall time (checked on each write, and by :meth:`McapLog.maybe_flush`
for a timer) the open chunk is ended and written, then the file is fsync-ed outside the lock, so a
SIGKILL (or a power loss) loses at most about ``flush_interval_s`` of messages.

A file whose writer died has no summary or footer: :func:`iter_records_tolerant` reads one anyway
(up to the end of its last complete record, chunks decoded, CRCs checked),
:func:`read_messages_tolerant` resolves the records to ``(schema, channel, message)`` tuples and
:func:`recover` rewrites them into a new, finalised file.
"""

from __future__ import annotations

import json
import os
import struct
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import IO, Any

import foxglove
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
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

_COMPRESSIONS = {"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, "none": None}


def available_compressions() -> list[str]:
    """Chunk compressions of the writer, best first."""
    return list(_COMPRESSIONS)


def default_compression() -> str:
    """``"zstd"``: the best ratio, and Foxglove's default."""
    return "zstd"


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
    return json.dumps(
        obj, separators=(",", ":"), ensure_ascii=False, allow_nan=False, default=_json_default
    ).encode("utf-8")


def _write_options(compression, chunk_size, zstd_level, profile) -> MCAPWriteOptions:
    comp = default_compression() if compression is None else (str(compression).lower() or "none")
    if comp not in _COMPRESSIONS:
        raise ValueError(
            f"unknown compression {compression!r}; expected one of {sorted(_COMPRESSIONS)}"
        )
    if int(chunk_size) <= 0:
        raise ValueError("chunk_size must be positive")
    level = int(zstd_level or 0) if comp == "zstd" else 0  # 0: the compressor's default
    return MCAPWriteOptions(
        compression=_COMPRESSIONS[comp],
        chunk_size=int(chunk_size),
        compression_level=level,
        profile=profile,
    )


class LogWriteError(OSError):
    """The log cannot be written any more (a full disk, most often): the first failure's
    reason, the file, the space left on its file system and how much of it is readable."""

    def __init__(self, path: str, cause: BaseException) -> None:
        self.path = path
        self.cause = (
            f"{cause.strerror}" if isinstance(cause, OSError) and cause.strerror else str(cause)
        )
        try:
            st = os.statvfs(os.path.dirname(os.path.abspath(path)))
            self.free_bytes: int | None = st.f_bavail * st.f_frsize
        except OSError:
            self.free_bytes = None
        if not isinstance(cause, OSError) and self.free_bytes is not None:
            if self.free_bytes < 1 << 20:  # the writer's error names no errno: say what it is
                self.cause = f"no space left on the device; {self.cause}"
        self.valid_bytes: int | None = None
        self.measure()
        super().__init__(getattr(cause, "errno", None), self.cause)

    def measure(self) -> int | None:
        """How many bytes of the file are complete records now (None: unreadable)."""
        try:
            with open(self.path, "rb") as f:
                self.valid_bytes = complete_prefix_length(f)
        except (OSError, McapError):
            self.valid_bytes = None
        return self.valid_bytes

    def line(self) -> str:
        """The one line a user reads."""
        free = "unknown" if self.free_bytes is None else f"{self.free_bytes} bytes"
        kept = (
            ""
            if self.valid_bytes is None
            else f"; its first {self.valid_bytes} bytes are a readable log (recover it with "
            f"`soundseek inspect {self.path} --recover FIXED.mcap`)"
        )
        return f"cannot write {self.path} ({self.cause}; space left there: {free}){kept}"


#: the space held beside a log while it is written, given back when it closes (:class:`Reserve`)
RESERVE_BYTES = 256 * 1024


class Reserve:
    """``size`` bytes of disk held in ``directory`` by an unlinked file, so that the files a run
    writes after its log (``summary.json``, a few kB) still fit when the log has filled the
    disk. :meth:`release` gives the space back; so does the process's end, even a SIGKILL (the
    file has no name). Where the space cannot be had, it holds nothing and says nothing."""

    def __init__(self, directory, size: int = RESERVE_BYTES) -> None:
        self._fd = None
        try:
            fd = os.open(os.fspath(directory), os.O_TMPFILE | os.O_RDWR, 0o600)
        except (AttributeError, OSError):  # no O_TMPFILE here: a named file, unlinked at once
            try:
                path = os.path.join(os.fspath(directory), f".soundseek-reserve-{os.getpid()}")
                fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_RDWR, 0o600)
                os.unlink(path)
            except OSError:
                return
        try:
            os.posix_fallocate(fd, 0, size)
        except (AttributeError, OSError):
            os.close(fd)
            return
        self._fd = fd

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def bytes_log(channel: foxglove.Channel):
    """The call that logs ``(data: bytes, log_time_ns)`` on ``channel``: the SDK's
    ``BaseChannel.log`` (typed in its stubs), under ``Channel.log``'s checks of what it was
    given, which bytes always pass; ``Channel.log`` itself where an SDK has no such method."""
    base = getattr(channel, "base", None)
    log = getattr(base, "log", None)
    if callable(log):
        return log
    return lambda data, log_time: channel.log(data, log_time=log_time)


class McapLog:
    """An MCAP file being written, flushed durably every ``flush_interval_s``.

    It holds :data:`RESERVE_BYTES` of the disk beside the file (:class:`Reserve`) until it is
    closed, so that a full disk still leaves room for the run's summary.

    :param path: file to create (truncated if it exists).
    :param chunk_size: uncompressed bytes after which a chunk is closed even between flushes.
    :param compression: ``"zstd"``, ``"lz4"``, ``"none"`` or ``None`` (= :func:`default_compression`).
    :param zstd_level: the zstd level (None: zstd's default, 3).
    :param flush_interval_s: wall-clock seconds between automatic flushes triggered by writes;
        ``0`` flushes after every write, ``None`` disables automatic flushing.
    :param background_flush: a timer thread calls :meth:`maybe_flush`; writes then flush only as
        a fallback, after twice ``flush_interval_s``.
    :param profile: MCAP header profile (empty: none).
    :param clock: the wall clock the flush interval is measured on, in seconds
        (``time.monotonic``; tests pass their own).

    Use as a context manager or call :meth:`close`; an unclosed file is still
    readable with :func:`read_messages_tolerant` up to its last flush.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        chunk_size: int = 1 << 20,
        compression: str | None = None,
        zstd_level: int | None = None,
        flush_interval_s: float | None = 0.5,
        background_flush: bool = False,
        profile: str = "",
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        options = _write_options(compression, chunk_size, zstd_level, profile)
        if flush_interval_s is not None and flush_interval_s < 0:
            raise ValueError("flush_interval_s must be >= 0 or None")
        self._path = os.fspath(path)
        self._clock = clock
        self._flush_interval_s = flush_interval_s
        self._write_flush_s = (
            None
            if flush_interval_s is None
            else flush_interval_s * (2.0 if background_flush else 1.0)
        )
        self._lock = threading.RLock()
        self._sync_lock = threading.Lock()
        self._closed = False
        self.failed: LogWriteError | None = None  # the first write failure, if any
        self._channels: dict[str, tuple[str, str | None]] = {}  # topic -> (msg enc, schema name)
        self._log: dict[str, Any] = {}  # topic -> its channel's log
        self._schemas: dict[str, tuple[str, bytes]] = {}  # name -> (encoding, data)
        self._counts: dict[str, int] = {}
        self._durable_counts: dict[str, int] = {}
        self._context = foxglove.Context()
        try:
            self._writer = foxglove.open_mcap(
                self._path, allow_overwrite=True, context=self._context, writer_options=options
            )
            self._fd = os.open(self._path, os.O_RDONLY)  # for fsync
            self._writer.flush()
            os.fsync(self._fd)
        except RuntimeError as exc:  # the writer's I/O failed (FoxgloveError): e.g. a full disk
            raise LogWriteError(self._path, exc) from None
        self._reserve = Reserve(os.path.dirname(os.path.abspath(self._path)))
        self._last_flush = self._clock()

    # ------------------------------------------------------------------ info
    @property
    def path(self) -> str:
        return self._path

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

    def channel_info(self, topic: str) -> dict:
        """How ``topic`` was registered: the keyword arguments of :meth:`channel` (without
        metadata), e.g. to register the same channel elsewhere. KeyError if it was not."""
        with self._lock:
            enc, name = self._channels[topic]
            s_enc, s_data = (
                self._schemas.get(name, (None, b"")) if name is not None else (None, b"")
            )
            return {
                "message_encoding": enc,
                "schema_name": name,
                "schema_encoding": s_enc,
                "schema_data": s_data,
            }

    # ---------------------------------------------------------- registration
    def channel(
        self,
        topic: str,
        *,
        message_encoding: str,
        schema_name: str | None = None,
        schema_encoding: str | None = None,
        schema_data: bytes = b"",
        metadata: Mapping[str, str] | None = None,
    ) -> None:
        """Register ``topic`` (once; later calls with the same parameters do nothing).

        A schema is registered once per ``schema_name`` and shared by every
        channel naming it; ``schema_name=None`` means a schemaless channel.
        Re-registering a topic or a schema name with different parameters
        raises ``ValueError``. The writer numbers the file's channels as their
        first messages come.
        """
        with self._lock:
            self._check_open()
            if schema_name is None and (schema_data or schema_encoding):
                raise ValueError("schema_encoding/schema_data given without schema_name")
            schema = self._schema(schema_name, schema_encoding, schema_data)
            if topic in self._channels:
                enc, sname = self._channels[topic]
                if enc != message_encoding or sname != schema_name:
                    raise ValueError(
                        f"topic {topic!r} already registered with message_encoding={enc!r}, "
                        f"schema_name={sname!r}"
                    )
                return
            ch = foxglove.Channel(
                topic,
                message_encoding=message_encoding,
                schema=schema,
                context=self._context,
                metadata={str(k): str(v) for k, v in (metadata or {}).items()},
            )
            self._channels[topic] = (message_encoding, schema_name)
            self._log[topic] = bytes_log(ch)
            self._counts[topic] = 0
            self._durable_counts.setdefault(topic, 0)

    def _schema(self, name: str | None, encoding: str | None, data: bytes) -> foxglove.Schema:
        """The SDK schema for ``name`` (the empty one for None), checked against earlier uses."""
        data = bytes(data)
        if name is None:
            return foxglove.Schema(name="", encoding="", data=b"")
        if encoding is None:
            if data:
                raise ValueError(f"schema {name!r}: schema_data given without schema_encoding")
            encoding = ""
        if self._schemas.setdefault(name, (encoding, data)) != (encoding, data):
            raise ValueError(f"schema {name!r} already registered with different encoding/data")
        return foxglove.Schema(name=name, encoding=encoding, data=data)

    # ---------------------------------------------------------------- writes
    def write(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """Append one message to ``topic`` (which must be registered: KeyError otherwise)."""
        if isinstance(data, str):
            raise TypeError("data must be bytes; use write_json for objects")
        if topic not in self._log:
            raise KeyError(f"unknown topic {topic!r}: register it with channel() first")
        self.append(topic, _uint64(log_time_ns, "log_time_ns"), bytes(data))

    def append(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """:meth:`write` without its checks: ``log_time_ns`` a uint64 int, ``data`` bytes."""
        with self._lock:
            if self._closed or self.failed is not None:
                self._check_open()
            try:
                self._log[topic](data, log_time_ns)
            except (RuntimeError, OSError) as exc:  # the writer's I/O failed (FoxgloveError)
                raise self._failure(exc) from None
            self._counts[topic] += 1
            iv = self._write_flush_s
            if iv is None or self._clock() - self._last_flush < iv:
                return
            counts = self._flush_locked()
        self._sync(counts)

    def write_json(self, topic: str, log_time_ns: int, obj: Any) -> None:
        """:meth:`write` of ``obj`` as compact UTF-8 JSON (NaN/inf raise ValueError)."""
        self.write(topic, log_time_ns, _json_bytes(obj))

    def metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Add a Metadata record ``name`` with string keys and values (none if ``data`` is empty)."""
        for k, v in data.items():
            if not isinstance(k, str) or not isinstance(v, str):
                raise TypeError(f"metadata {name!r}: keys and values must be str, got {k!r}: {v!r}")
        with self._lock:
            self._check_open()
            try:
                self._writer.write_metadata(name, dict(data))
            except (RuntimeError, OSError) as exc:
                raise self._failure(exc) from None

    def attachment(
        self, name: str, media_type: str, data: bytes, log_time_ns: int = 0, create_time_ns: int = 0
    ) -> None:
        """Add an Attachment record (e.g. the run's config file)."""
        with self._lock:
            self._check_open()
            self._writer.attach(
                log_time=_uint64(log_time_ns, "log_time_ns"),
                create_time=_uint64(create_time_ns, "create_time_ns"),
                name=name,
                media_type=media_type,
                data=bytes(data),
            )

    # ------------------------------------------------------------ durability
    def maybe_flush(self) -> bool:
        """Flush if ``flush_interval_s`` has passed since the last flush (for a timer thread).

        Returns whether a flush happened.
        """
        with self._lock:
            iv = self._flush_interval_s
            if self._closed or iv is None or self._clock() - self._last_flush < iv:
                return False
            counts = self._flush_locked()
        self._sync(counts)
        return True

    def flush(self) -> None:
        """Make everything written so far durable and readable after a crash.

        Ends the open chunk (writing it and its message indexes) and fsyncs the file.
        No-op after :meth:`close`.
        """
        with self._lock:
            if self._closed:
                return
            counts = self._flush_locked()
        self._sync(counts)

    def _flush_locked(self) -> dict[str, int]:
        """End and write the open chunk (lock held); the counts it holds."""
        if self.failed is not None:
            raise self.failed
        try:
            self._writer.flush()
        except (RuntimeError, OSError) as exc:
            raise self._failure(exc) from None
        self._last_flush = self._clock()
        return dict(self._counts)

    def _sync(self, counts: dict[str, int]) -> None:
        """fsync outside the lock (writers wait for the write, not the disk); ``counts`` are durable."""
        with self._sync_lock:
            if self._closed:
                return
            try:
                os.fsync(self._fd)
            except OSError as exc:  # the writer is intact: a later flush may work (not kept)
                raise LogWriteError(self._path, exc) from None
        with self._lock:
            for topic, n in counts.items():
                if n > self._durable_counts.get(topic, 0):
                    self._durable_counts[topic] = n

    def close(self) -> None:
        """Write the summary section and footer, fsync and close; idempotent."""
        with self._sync_lock, self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                if self.failed is None:
                    self._writer.close()
                    os.fsync(self._fd)
                    self._durable_counts = dict(self._counts)
            except (RuntimeError, OSError) as exc:
                raise self._failure(exc) from None
            finally:
                if self.failed is not None:  # the writer cannot finish: let it go quietly
                    try:
                        self._writer.close()
                    except (RuntimeError, OSError):
                        pass
                os.close(self._fd)
                self._reserve.release()  # the summary's room, now that the log is done

    def _failure(self, exc: BaseException) -> LogWriteError:
        """The log's first write failure (kept: every later write raises it again)."""
        if self.failed is None:
            self.failed = LogWriteError(self._path, exc)
        return self.failed

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"McapLog {self._path!r} is closed")
        if self.failed is not None:
            raise self.failed

    def __enter__(self) -> McapLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return (
            f"McapLog({self._path!r}, {state}, topics={len(self._channels)}, "
            f"messages={sum(self._counts.values())})"
        )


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


def iter_records_tolerant(
    path: str | os.PathLike[str],
    *,
    validate_crcs: bool = True,
    result: TolerantReadResult | None = None,
) -> Iterator[McapRecord]:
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
        reader = StreamReader(
            _Bounded(f, res.valid_bytes),
            validate_crcs=validate_crcs,  # type: ignore[arg-type]
            record_size_limit=None,
        )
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


def _empty(schema: Schema) -> bool:
    """Whether ``schema`` is the empty one that stands for "no schema"."""
    return not (schema.name or schema.encoding or schema.data)


def read_messages_tolerant(
    path: str | os.PathLike[str],
    *,
    topics: set[str] | None = None,
    validate_crcs: bool = True,
    result: TolerantReadResult | None = None,
) -> Iterator[tuple[Schema | None, Channel, Message]]:
    """``(schema, channel, message)`` in file order from a finished or truncated file."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    for rec in iter_records_tolerant(path, validate_crcs=validate_crcs, result=result):
        if isinstance(rec, Schema):
            if not _empty(rec):
                schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is None:
                raise McapError(f"message on unknown channel {rec.channel_id}")
            if topics is not None and ch.topic not in topics:
                continue
            yield schemas.get(ch.schema_id), ch, rec


def recover(
    src: str | os.PathLike[str], dst: str | os.PathLike[str], **log_kwargs: Any
) -> TolerantReadResult:
    """Rewrite what survives of ``src`` into a finalised MCAP file ``dst``.

    Schemas, channels, messages (with their log times; publish times and
    sequence numbers are the writer's), metadata and attachments are copied in
    order; the result says how much of ``src`` was usable.  ``log_kwargs`` go
    to :class:`McapLog`.
    """
    res = TolerantReadResult()
    schemas: dict[int, Schema] = {}
    topic_of: dict[int, str] = {}
    log_kwargs.setdefault("flush_interval_s", None)
    with McapLog(dst, **log_kwargs) as out:
        for rec in iter_records_tolerant(src, result=res):
            if isinstance(rec, Schema):
                if not _empty(rec):
                    schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                s = schemas.get(rec.schema_id)
                out.channel(
                    rec.topic,
                    message_encoding=rec.message_encoding,
                    schema_name=s.name if s else None,
                    schema_encoding=s.encoding if s else None,
                    schema_data=s.data if s else b"",
                    metadata=rec.metadata,
                )
                topic_of[rec.id] = rec.topic
            elif isinstance(rec, Message):
                out.write(topic_of[rec.channel_id], rec.log_time, rec.data)
            elif isinstance(rec, Metadata):
                out.metadata(rec.name, rec.metadata)
            elif isinstance(rec, Attachment):
                out.attachment(rec.name, rec.media_type, rec.data, rec.log_time, rec.create_time)
    return res

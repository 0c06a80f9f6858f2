"""The ground station's MCAP file: :class:`~ground_station.mcap_log.McapLog` with a fast write path.

A run log takes tens of thousands of small messages per second. ``mcap.writer.Writer.add_message``
builds a ``Message`` record object, writes it field by field through a ``RecordBuilder`` and updates
the statistics and the chunk's message index; that is most of the ground station's time per message.
:meth:`RunLog.write_id` does the same bookkeeping on the same ``Writer`` (mcap 1.x) with one
``struct.pack`` per message, so the file is byte for byte what ``Writer.add_message`` would have
written (``tests/test_recorder.py`` compares the two). If the installed mcap does not have the
internals it relies on, it falls back to ``Writer.add_message``.

With ``background_compression`` (the default) a full chunk is compressed by a worker thread —
zstd and lz4 release the GIL — while the writer goes on filling the next one; chunks are written
in order as soon as they are ready, and every flush (and the close) waits for them, so what a
flush made durable is the same as without it. That writer also leaves the per-message
bookkeeping of ``Writer`` (statistics, the chunk's time range) to the chunk's end, where it is
computed from the chunk's message index in one go: same values. The bytes are those of ``Writer``
too, as long as no metadata or attachment is added between a chunk's end and its write (they
come before the chunk then, which MCAP allows), and the zstd level is ``Writer``'s (3, the
default; ``zstd_level`` trades the ratio for speed: level 1 compresses about 3 times faster,
to about 11 % more bytes on a run's messages).

Flushing (an open chunk is ended and fsync-ed every ``flush_interval_s``; with
``background_flush`` the fsync happens in :meth:`RunLog.maybe_flush`, called by a timer thread,
outside the lock) and closing are otherwise :class:`McapLog`'s.
"""
from __future__ import annotations

import array
import collections
import concurrent.futures
import itertools
import os
import zlib
import struct
import sys
import threading
import time
from typing import Any, Optional

from mcap.opcode import Opcode
from mcap.records import Chunk, ChunkIndex, MessageIndex
from mcap.writer import CompressionType, IndexType, Writer

from ground_station.mcap_log import McapLog

_MSG_HEAD = struct.Struct("<BQHIQQ")   # opcode, record length, channel, sequence, log, publish time
_MESSAGE = int(Opcode.MESSAGE)
_LITTLE = sys.byteorder == "little" and array.array("Q").itemsize == 8


class _Index(MessageIndex):
    """A MessageIndex that serialises its (time, offset) pairs in one go (same bytes)."""

    def write(self, stream) -> None:
        recs = self.records
        if not _LITTLE:
            return MessageIndex.write(self, stream)
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(recs) * 16)
        stream.write(array.array("Q", itertools.chain.from_iterable(recs)).tobytes())
        stream.finish_record()


_tls = threading.local()


def _compress(kind, data: bytes, crc: bool, level=None) -> tuple:
    """(compression name, compressed bytes, crc32 of data) as ``Writer`` computes them (zstd at
    ``level``; None: zstandard's default, 3, which is what ``Writer`` uses)."""
    if kind == CompressionType.ZSTD:
        lvl = 3 if level is None else int(level)
        cs = getattr(_tls, "zstd", None)
        if cs is None:
            cs = _tls.zstd = {}
        c = cs.get(lvl)
        if c is None:
            import zstandard
            c = cs[lvl] = zstandard.ZstdCompressor(level=lvl)   # level 3 = zstandard.compress()
        name, out = "zstd", c.compress(data)
    elif kind == CompressionType.LZ4:
        import lz4.frame
        name, out = "lz4", lz4.frame.compress(data)
    else:
        name, out = "", data
    return name, out, (zlib.crc32(data) if crc else 0)


class _BackgroundChunkWriter(Writer):
    """A ``Writer`` whose chunks are compressed by a worker thread and written in order.

    Every method runs under the owning :class:`RunLog`'s lock; the worker only compresses.
    """

    _gs_pool: concurrent.futures.ThreadPoolExecutor
    _gs_pending: collections.deque

    def _Writer__finalize_chunk(self) -> None:
        cb = self._Writer__chunk_builder
        if not cb:
            return
        indices = cb.message_indices
        if not indices:
            return
        # the statistics and the chunk's time range, which Writer updates per message, for the
        # whole chunk at once from its message index (same values: counts add up, min and max)
        stats = self._Writer__statistics
        counts = stats.channel_message_counts
        total = 0
        lo = hi = None
        for cid, index in indices.items():
            recs = index.records
            total += len(recs)
            counts[cid] += len(recs)
            a, b = min(recs)[0], max(recs)[0]
            if lo is None or a < lo:
                lo = a
            if hi is None or b > hi:
                hi = b
        if stats.message_count == 0 or lo < stats.message_start_time:
            stats.message_start_time = lo
        if hi > stats.message_end_time:
            stats.message_end_time = hi
        stats.message_count += total
        stats.chunk_count += 1
        data = cb.end()
        job = (len(data), lo, max(hi, 0), dict(indices))
        cb.reset()
        fut = self._gs_pool.submit(_compress, self._Writer__compression, data,
                                   self._Writer__enable_crcs, self._gs_level)
        self._gs_pending.append((fut, job))
        self._gs_write_ready(block=False)

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                    sequence: int = 0) -> None:
        """``Writer.add_message`` (same bytes); the statistics are counted when the chunk ends."""
        cb = self._Writer__chunk_builder
        index = cb.message_indices.get(channel_id)
        if index is None:
            index = cb.message_indices[channel_id] = _Index(channel_id=channel_id, records=[])
        buf = cb.record_writer._buffer
        offset = buf.tell()
        index.records.append((log_time, offset))
        buf.write(_MSG_HEAD.pack(_MESSAGE, 22 + len(data), channel_id, sequence, log_time,
                                 publish_time))
        buf.write(data)
        if offset + 31 + len(data) > self._Writer__chunk_size:
            self._Writer__finalize_chunk()

    def _gs_write_ready(self, block: bool) -> None:
        pending = self._gs_pending
        while pending and (block or pending[0][0].done()):
            fut, (size, start, end, indices) = pending.popleft()
            name, compressed, crc = fut.result()
            self._gs_write_chunk(name, compressed, crc, size, start, end, indices)

    def _gs_write_chunk(self, name, compressed, crc, size, start, end, indices) -> None:
        # the second half of Writer.__finalize_chunk (mcap 1.x), unchanged
        stream = self._Writer__stream
        rb = self._Writer__record_builder
        chunk = Chunk(compression=name, data=compressed, message_start_time=start,
                      message_end_time=end, uncompressed_crc=crc, uncompressed_size=size)
        self._Writer__flush()
        chunk_start_offset = stream.tell()
        chunk.write(rb)
        chunk_size = rb.count
        chunk_index = ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=chunk_start_offset,
            chunk_length=chunk_size, message_index_offsets={}, message_index_length=0,
            compression=name, compressed_size=len(compressed), uncompressed_size=size)
        self._Writer__flush()
        message_index_start_offset = stream.tell()
        if self._Writer__index_types & IndexType.MESSAGE:
            for cid, index in indices.items():
                chunk_index.message_index_offsets[cid] = message_index_start_offset + rb.count
                index.write(rb)
        chunk_index.message_index_length = rb.count
        self._Writer__flush()
        self._Writer__chunk_indices.append(chunk_index)

    def flush(self) -> None:
        self._Writer__finalize_chunk()
        self._gs_write_ready(block=True)
        self._Writer__flush()
        self._Writer__stream.flush()

    def finish(self) -> None:
        self._Writer__finalize_chunk()
        self._gs_write_ready(block=True)
        super().finish()


class RunLog(McapLog):
    """An :class:`McapLog` with :meth:`write_id`, a fast append to a registered channel.

    :param background_flush: a timer thread calls :meth:`maybe_flush`; writes then flush only as
        a fallback (after twice ``flush_interval_s``).
    :param background_compression: compress full chunks in a worker thread (module docstring).
    :param zstd_level: the zstd level of the worker's compression (None: 3, ``Writer``'s).
    """

    def __init__(self, path, *, background_flush: bool = False,
                 background_compression: bool = True, zstd_level: Optional[int] = None,
                 **kwargs: Any) -> None:
        super().__init__(path, **kwargs)
        self.zstd_level = zstd_level
        self._pool = None
        if background_compression and _can_background(self._writer):
            self._pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="mcap-zip")
            w = self._writer
            w.__class__ = _BackgroundChunkWriter
            w._gs_pool = self._pool
            w._gs_pending = collections.deque()
            w._gs_level = zstd_level
        self._fast = _fast_internals(self._writer)
        # with the background writer, write_id leaves the statistics to the chunk's end (its
        # add_message)
        self._lazy = None
        if self._fast is not None and self._pool is not None:
            self._lazy = self._writer.add_message
        self._sync_lock = threading.Lock()
        self.background_flush = background_flush

    @property
    def background_compression(self) -> bool:
        return self._pool is not None

    @property
    def fast(self) -> bool:
        """Whether :meth:`write_id` uses the fast path (else ``Writer.add_message``)."""
        return self._fast is not None

    def write_id(self, topic: str, channel_id: int, log_time_ns: int, data: bytes) -> None:
        """Append ``data`` (bytes) to ``topic``, whose id is ``channel_id`` (from :meth:`channel`).

        ``log_time_ns`` must be a non-negative int (it is also the publish time); no checks are
        made beyond those of :meth:`McapLog.write` that matter for a valid file.
        """
        with self._lock:
            if self._closed:
                raise ValueError(f"McapLog {self._path!r} is closed")
            counts = self._counts
            n = counts[topic]
            counts[topic] = n + 1
            lazy = self._lazy
            if lazy is not None:
                # a background writer counts the statistics when the chunk ends
                lazy(channel_id, log_time_ns, data, log_time_ns, n & 0xFFFFFFFF)
            elif self._fast is None:
                self._writer.add_message(channel_id=channel_id, log_time=log_time_ns, data=data,
                                         publish_time=log_time_ns, sequence=n & 0xFFFFFFFF)
            else:
                writer, stats, builder, finalize = self._fast
                lt = log_time_ns
                if stats.message_count == 0:
                    stats.message_start_time = lt
                elif lt < stats.message_start_time:
                    stats.message_start_time = lt
                if lt > stats.message_end_time:
                    stats.message_end_time = lt
                stats.channel_message_counts[channel_id] += 1
                stats.message_count += 1
                if builder.num_messages == 0:
                    builder.message_start_time = lt
                elif lt < builder.message_start_time:
                    builder.message_start_time = lt
                if lt > builder.message_end_time:
                    builder.message_end_time = lt
                index = builder.message_indices.get(channel_id)
                if index is None:
                    index = builder.message_indices[channel_id] = _Index(
                        channel_id=channel_id, records=[])
                buf = builder.record_writer._buffer
                offset = buf.tell()
                index.records.append((lt, offset))
                builder.num_messages += 1
                buf.write(_MSG_HEAD.pack(_MESSAGE, 22 + len(data), channel_id, n & 0xFFFFFFFF,
                                         lt, lt))
                buf.write(data)
                if offset + 31 + len(data) > self._chunk_size:
                    finalize()
            iv = self._write_flush_s
            if iv is not None and time.monotonic() - self._last_flush >= iv:
                self._flush_locked()

    @property
    def background_flush(self) -> bool:
        """Whether a timer thread flushes (:meth:`maybe_flush`); writes then flush only as a
        fallback, after twice ``flush_interval_s``."""
        return self._background_flush

    @background_flush.setter
    def background_flush(self, value: bool) -> None:
        self._background_flush = bool(value)
        iv = self._flush_interval_s
        self._write_flush_s = None if iv is None else (2.0 * iv if value else iv)

    def maybe_flush(self) -> bool:
        """Flush if ``flush_interval_s`` has passed since the last flush (for a timer thread).

        The chunk is ended and written under the lock; the fsync runs after it is released, so
        writers only wait for the (short) write, not for the disk.
        """
        with self._lock:
            iv = self._flush_interval_s
            if self._closed or iv is None or time.monotonic() - self._last_flush < iv:
                return False
            w = self._writer
            if hasattr(w, "flush"):
                w.flush()
            else:
                w._Writer__finalize_chunk()  # type: ignore[attr-defined]
            self._file.flush()
            self._last_flush = time.monotonic()
            counts = dict(self._counts)
        with self._sync_lock:
            if self._closed:
                return True
            os.fsync(self._file.fileno())
        with self._lock:
            for topic, n in counts.items():
                if n > self._durable_counts.get(topic, 0):
                    self._durable_counts[topic] = n
        return True

    def close(self) -> None:
        with self._sync_lock:
            try:
                super().close()
            finally:
                if self._pool is not None:
                    self._pool.shutdown(wait=True)


def _fast_internals(writer):
    """(writer, statistics, chunk builder, maybe_finalize_chunk) of an mcap 1.x Writer, or None."""
    try:
        stats = writer._Writer__statistics
        builder = writer._Writer__chunk_builder
        finalize = writer._Writer__maybe_finalize_chunk
        buf = builder.record_writer._buffer
        if not (hasattr(buf, "tell") and hasattr(buf, "write")
                and isinstance(builder.message_indices, dict)
                and hasattr(builder, "num_messages") and hasattr(stats, "channel_message_counts")):
            return None
        if writer._Writer__chunk_size is None:
            return None
    except AttributeError:
        return None
    return writer, stats, builder, finalize


def _can_background(writer) -> bool:
    """Whether ``writer`` is a plain mcap 1.x Writer with the internals the worker path needs."""
    names = ("_Writer__chunk_builder", "_Writer__statistics", "_Writer__compression",
             "_Writer__enable_crcs", "_Writer__stream", "_Writer__record_builder",
             "_Writer__index_types", "_Writer__chunk_indices", "_Writer__flush")
    return type(writer) is Writer and all(hasattr(writer, n) for n in names) and \
        writer._Writer__chunk_builder is not None

"""The ground station's MCAP file: :class:`~ground_station.mcap_log.McapLog` with a fast write path.

A run log takes tens of thousands of small messages per second. ``mcap.writer.Writer.add_message``
builds a ``Message`` record object, writes it field by field through a ``RecordBuilder`` and updates
the statistics and the chunk's message index; that is most of the ground station's time per message.
:meth:`RunLog.write_id` does the same bookkeeping on the same ``Writer`` (mcap 1.x) with one
``struct.pack`` per message, so the file is byte for byte what ``Writer.add_message`` would have
written (``tests/test_recorder.py`` compares the two). If the installed mcap does not have the
internals it relies on, it falls back to ``Writer.add_message``.

Chunking, compression, flushing (an open chunk is ended and fsync-ed every ``flush_interval_s``)
and closing are :class:`McapLog`'s.
"""
from __future__ import annotations

import struct
import time
from typing import Any

from mcap.opcode import Opcode
from mcap.records import MessageIndex

from ground_station.mcap_log import McapLog

_MSG_HEAD = struct.Struct("<BQHIQQ")   # opcode, record length, channel, sequence, log, publish time
_MESSAGE = int(Opcode.MESSAGE)


class RunLog(McapLog):
    """An :class:`McapLog` with :meth:`write_id`, a fast append to a registered channel."""

    def __init__(self, path, **kwargs: Any) -> None:
        super().__init__(path, **kwargs)
        self._fast = _fast_internals(self._writer)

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
            n = self._counts[topic]
            self._counts[topic] = n + 1
            fast = self._fast
            if fast is None:
                self._writer.add_message(channel_id=channel_id, log_time=log_time_ns, data=data,
                                         publish_time=log_time_ns, sequence=n & 0xFFFFFFFF)
            else:
                writer, stats, builder, finalize = fast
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
                    index = builder.message_indices[channel_id] = MessageIndex(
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
            iv = self._flush_interval_s
            if iv is not None and time.monotonic() - self._last_flush >= iv:
                self._flush_locked()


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

"""A run's messages as data: capture them from an in-memory run or a log, publish them again.

Used by the ground-station benchmark and crash tests (a real ground-station process fed with a
real run's messages at a chosen rate), and handy to feed a live ground station from a log:

    msgs = messages_from_log("runs/x/run.mcap", run="local")
    with ZenohBus(make_config("peer", connect=[endpoint])) as bus:
        publish(bus, msgs, rate=5000)
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable

from soundseek.core import wire


class Capture:
    """A recorder that keeps every valid message the ground station saw, in arrival order."""

    def __init__(self) -> None:
        self.messages: list = []

    def record(self, key: str, payload: bytes, msg) -> None:
        self.messages.append((key, bytes(payload)))

    def rejected(self, key: str, reason: str, payload=None) -> None:
        pass

    def finish(self, summary: dict) -> None:
        self.summary = summary

    def close(self) -> None:
        pass


def capture_run(scenario, run: str = "local") -> tuple:
    """(messages [(key, payload), ...], summary) of an in-memory run of ``scenario``."""
    from soundseek.runtime.engines.memory import run_memory

    cap = Capture()
    summary = run_memory(scenario, run=run, recorder=cap)
    return cap.messages, summary


def messages_from_log(path, run: str) -> list:
    """The wire messages of a ``run.mcap`` as [(key, payload), ...] (file order), each payload
    the MessagePack of the message the log keeps as JSON (``ground_station.wire_json``)."""
    from ground_station import wire_json
    from ground_station.mcap_log import read_messages_tolerant

    base = wire.prefix(run)
    out = []
    for schema, channel, message in read_messages_tolerant(path):
        kind = wire_json.kind_of_schema(schema.name) if schema is not None else None
        if kind is not None:
            msg = wire_json.to_struct(kind, message.data)
            out.append((base + channel.topic, wire.pack(msg)))
        elif channel.message_encoding == "msgpack":  # an older log: the bytes as they came
            out.append((base + channel.topic, bytes(message.data)))
    return out


def publish(
    bus,
    messages: Iterable,
    rate: float | None = None,
    batch: int = 200,
    progress: Callable[[int, float], None] | None = None,
) -> float:
    """Publish ``messages`` [(key, payload), ...] on ``bus``, at ``rate`` per second if given
    (paced per ``batch``), else as fast as the bus takes them; ``progress(count, monotonic time)``
    is called after every batch. Returns the monotonic time the first message was published."""
    put = bus.publish
    t0 = time.monotonic()
    n = 0
    for key, payload in messages:
        put(key, payload)
        n += 1
        if n % batch == 0:
            now = time.monotonic()
            if progress is not None:
                progress(n, now)
            if rate:
                ahead = t0 + n / rate - now
                if ahead > 0:
                    time.sleep(ahead)
    if progress is not None:
        progress(n, time.monotonic())
    return t0

"""A disk that fills during a run (issues 14.6, 17.7): the ground station's log keeps a readable
prefix, and its idle flusher keeps working after a failed flush."""

import errno
import os
import time

from ground_station import mcap_log
from ground_station.mcap_log import TolerantReadResult, read_messages_tolerant
from ground_station.node import GroundStation, MessageCounts
from ground_station.recorder import Recorder
from soundseek.core import wire
from soundseek.core.params import paper_single
from soundseek.model.metrics import tick_time

RUN = "full"


def _state(s, seq, tick, n=4):
    """The world's state at ``tick`` of ``s`` (its sim time exactly as the world computes it)."""
    t = tick_time(tick, s.physics.steps_per_period, s.physics.ts)
    return wire.encode(
        "world_state",
        "world",
        seq,
        t,
        tick=tick,
        pos=[[0.0, 0.0]] * n,
        vel=[[0.0, 0.0]] * n,
        modes=[0.0] * n,
        sources=[[1.0, 2.0]],
        silent=[],
    )


def _wait(what, ok, timeout=10.0):
    deadline = time.monotonic() + timeout
    while not ok():
        assert time.monotonic() < deadline, what
        time.sleep(0.01)


def test_the_idle_flusher_keeps_flushing_after_a_failed_flush(tmp_path, monkeypatch):
    s = paper_single()
    counts = MessageCounts()
    rec = Recorder(tmp_path / "run.mcap", s, RUN, counts=counts, flush_interval_s=0.05)
    gs = GroundStation(s, RUN, recorder=rec, counts=counts)
    try:
        gs.handle_raw(wire.key_world_state(RUN), _state(s, 1, 10))
        _wait("first idle flush", lambda: rec.log.durable_counts().get("/world/state", 0) == 1)
        real_fsync, failures = os.fsync, []

        def full_once(fd):
            if not failures:
                failures.append(fd)
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return real_fsync(fd)

        monkeypatch.setattr(mcap_log.os, "fsync", full_once)
        gs.handle_raw(wire.key_world_state(RUN), _state(s, 2, 20))
        _wait("the failing flush", lambda: failures)
        # no further message, no call from this thread: only the idle flusher can make it durable
        _wait(
            "the idle flusher stopped after one failed flush",
            lambda: rec.log.durable_counts().get("/world/state", 0) == 2,
        )
        assert rec._flusher.is_alive()
        ts = [
            m.log_time
            for _s, c, m in read_messages_tolerant(tmp_path / "run.mcap")
            if c.topic == "/world/state"
        ]
        step = s.physics.steps_per_period * s.physics.ts
        assert ts == [round(10 * step * 1e9), round(20 * step * 1e9)]
    finally:
        monkeypatch.undo()
        rec.close()
    res = TolerantReadResult()
    list(read_messages_tolerant(tmp_path / "run.mcap", result=res))
    assert res.complete

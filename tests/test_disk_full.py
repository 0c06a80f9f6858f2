"""A disk that fills during a run (issues 14.6, 17.7): the ground station's log keeps a readable
prefix, and its idle flusher keeps working after a failed flush."""

import errno
import json
import os
import time

import pytest

from ground_station import mcap_log
from ground_station.mcap_log import TolerantReadResult, read_messages_tolerant
from ground_station.node import GroundStation, MessageCounts
from ground_station.recorder import Recorder, RecorderOptions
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
    rec = Recorder(
        tmp_path / "run.mcap", s, RUN, RecorderOptions(flush_interval_s=0.05), counts=counts
    )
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


@pytest.mark.needs("private_mount")
@pytest.mark.parametrize("bus", ["memory", pytest.param("zenoh", marks=pytest.mark.slow)])
def test_a_disk_that_fills_stops_the_run_in_one_line_and_keeps_a_readable_log(tmp_path, bus):
    """``--out`` on a 4 MB tmpfs (in a mount namespace of its own, gone with the run; what is
    left on it is copied out for the checks). With ``--bus zenoh`` the ground station process
    says it (its last line, repeated by ``soundseek run``) and the launcher stops the run."""
    import shlex
    import subprocess
    import sys

    disk, kept = tmp_path / "disk", tmp_path / "kept"
    disk.mkdir()
    kept.mkdir()
    run = [sys.executable, "-m", "soundseek", "run", "--scenario", "multi", "--log", "full"]
    run += ["--duration", "200", "--bus", bus, "--out", str(disk)]
    script = (
        f"mount -t tmpfs -o size=4m none {disk} && {shlex.join(run)}; rc=$?; "
        f"cp {disk}/run.mcap {disk}/summary.json {kept}/ 2>/dev/null; exit $rc"
    )
    r = subprocess.run(
        ["unshare", "-m", "sh", "-c", script], capture_output=True, text=True, timeout=600
    )
    assert r.returncode == 4, r.stderr
    assert "Traceback" not in r.stderr
    said = [line for line in r.stderr.splitlines() if f"cannot write {disk}/run.mcap" in line]
    assert len(said) == 1, r.stderr
    assert "no space left on the device" in said[0] and "space left there: " in said[0]
    assert said[0].endswith("the run stops")
    summary = json.loads((kept / "summary.json").read_text())
    assert summary["incomplete"] is True and summary["interrupted"] is True
    assert summary["log_error"]
    assert 0 < summary["sim_time"] < 200
    res = TolerantReadResult()
    states = [
        m
        for _s, c, m in read_messages_tolerant(kept / "run.mcap", result=res)
        if c.topic == "/world/state"
    ]
    assert states and not res.complete and res.error is None
    # the torn tail was cut off: the file is its valid prefix, every byte of it whole records
    assert res.valid_bytes == res.file_bytes > 0, (res.valid_bytes, res.file_bytes)


@pytest.mark.needs("private_mount")
def test_a_log_holds_room_for_the_summary_until_it_closes(tmp_path):
    """On a 1 MB tmpfs: with a log open, a file written until the disk is full leaves the room
    the log holds (:data:`mcap_log.RESERVE_BYTES`); once the log is closed, a summary-sized
    file still fits (before the reserve, whether it fit depended on where the log tore)."""
    import subprocess
    import sys

    disk = tmp_path / "disk"
    disk.mkdir()
    code = (
        "import errno, os, sys\n"
        "from ground_station.mcap_log import McapLog, RESERVE_BYTES\n"
        "d = sys.argv[1]\n"
        "log = McapLog(os.path.join(d, 'run.mcap'))\n"
        "fd = os.open(os.path.join(d, 'filler'), os.O_CREAT | os.O_WRONLY)\n"
        "try:\n"
        "    while True:\n"
        "        os.write(fd, b'x' * 4096)\n"
        "except OSError as e:\n"
        "    assert e.errno == errno.ENOSPC, e\n"
        "os.close(fd)\n"
        "try:\n"
        "    open(os.path.join(d, 'probe'), 'wb', buffering=0).write(b'z' * 8192)\n"
        "    sys.exit('the disk was not full')\n"
        "except OSError as e:\n"
        "    assert e.errno == errno.ENOSPC, e\n"
        "os.unlink(os.path.join(d, 'probe'))\n"
        "log.close()\n"
        "with open(os.path.join(d, 'summary.json'), 'wb', buffering=0) as f:\n"
        "    f.write(b'y' * (RESERVE_BYTES - 16 * 1024))\n"
        "print('fits', sorted(os.listdir(d)))\n"
    )
    script = f'mount -t tmpfs -o size=1m none {disk} && {sys.executable} -c "$0" {disk}'
    r = subprocess.run(
        ["unshare", "-m", "sh", "-c", script, code], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "fits ['filler', 'run.mcap', 'summary.json']", r.stdout

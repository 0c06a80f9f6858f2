"""Small helpers shared by the tests (a module beside them, imported by name)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import msgpack
import msgspec
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent

#: what ``msgpack.unpackb`` raises on bytes that are not one msgpack value: its own errors (bad
#: format, extra data, too deep), ValueError (a bad UTF-8 string, a non-str map key under
#: strict_map_key) and TypeError (an unhashable map key)
UNPACK_ERRORS = (msgpack.UnpackException, ValueError, TypeError)


def plain(v):
    """A decoded value with its numpy arrays and tuples as lists (nested), for comparisons."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, dict):
        return {k: plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    return v


def as_doc(msg) -> dict:
    """A decoded message as a plain dict (its kind included, absent optional fields left out)."""
    return plain(msgspec.to_builtins(msg))


def unpacked_verdict(run: str, key: str, payload) -> tuple:
    """(accepted, plain dict or None): the wire contract's verdict by another road.

    msgpack-python unpacks the map (each field once, nothing after it) and ``msgspec.convert``
    checks it against the Struct the key's kind declares; then the sender the key names.
    """
    from soundseek.core import wire

    if not isinstance(payload, bytes) or len(payload) > wire.MAX_PAYLOAD:
        return False, None
    try:
        doc = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except UNPACK_ERRORS:
        return False, None
    info = wire.kind_of_key(run, key)
    if (
        not isinstance(doc, dict)
        or wire.map_size(payload) != len(doc)
        or info is None
        or doc.get("kind") != info[0]
    ):
        return False, None
    try:
        msg = msgspec.convert(doc, wire.SCHEMAS[info[0]])
    except msgspec.ValidationError:
        return False, None
    sender = (
        "world" if info[0] in ("sense", "world_state", "world_end", "log", "control") else info[1]
    )
    if type(msg.sender) is not type(sender) or msg.sender != sender:
        return False, None
    return True, as_doc(msg)


# ---------------------------------------------------------------- the command line, waiting
def run_soundseek(*args, timeout: float = 600, cwd=ROOT, env=None) -> subprocess.CompletedProcess:
    """``python -m soundseek ARGS`` run to its end (text output captured, status not checked)."""
    return subprocess.run(
        [sys.executable, "-m", "soundseek", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
        env=env,
        check=False,
    )


def wait_until(pred, what: str, limit: float = 120.0, every: float = 0.02):
    """Poll ``pred()`` until it returns something true (returned); fail naming ``what`` after
    ``limit`` seconds (a bound only a hang reaches: the condition is what a test asserts)."""
    deadline = time.monotonic() + limit
    while True:
        got = pred()
        if got:
            return got
        if time.monotonic() > deadline:
            pytest.fail(f"{what}: not within {limit} s", pytrace=False)
        time.sleep(every)


# ---------------------------------------------------------------- logs
def read_log_strict(path) -> tuple:
    """(summary section, {topic: [message], in file order}) of a finished MCAP file, read by
    mcap's own strict readers: the stream reader walks every record from the opening magic to
    the closing one (CRCs checked; a torn or unfinished file raises), and the seeking reader
    finds the summary section through the footer. The counts the summary states must be the
    stream's."""
    from mcap.reader import NonSeekingReader, make_reader

    by_topic: dict = {}
    with open(path, "rb") as f:
        reader = NonSeekingReader(f, validate_crcs=True)
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            by_topic.setdefault(channel.topic, []).append(message)
    with open(path, "rb") as f:
        summary = make_reader(f, validate_crcs=True).get_summary()
    assert summary is not None and summary.statistics is not None, f"{path}: no summary section"
    counts = {
        summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()
    }
    assert counts == {t: len(ms) for t, ms in by_topic.items()}, f"{path}: counts disagree"
    return summary, by_topic


# ---------------------------------------------------------------- processes
def child_commands(pid: int) -> dict:
    """{child pid: its argv} of the processes whose parent is ``pid`` now (from /proc)."""
    out = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as fh:
                ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
            if ppid != pid:
                continue
            with open(f"/proc/{entry}/cmdline", "rb") as fh:
                argv = [w.decode() for w in fh.read().split(b"\0") if w]
        except (OSError, ValueError, IndexError):
            continue
        if argv:
            out[int(entry)] = argv
    return out


def loss_sim_time(err: str, summary: dict, agent: int) -> float:
    """The one sim time a lost agent has: the supervisor's line (``agent N exited with … at
    sim time T s``), the summary's ``agents_lost`` entry and its ``agents_missing`` detail
    (``left at sim time T s``) must all say the same T (two decimals, as printed)."""
    import re

    said = re.search(rf"agent {agent} exited with \S+ at sim time (\d+\.\d\d) s", err)
    assert said is not None, err
    [lost] = [x for x in summary["agents_lost"] if x["agent"] == agent]
    [missing] = [x for x in summary["agents_missing"] if x["agent"] == agent]
    assert f"{lost['at_sim_time']:.2f}" == said.group(1), (lost, said.group(0))
    assert f"left at sim time {said.group(1)} s" in missing["detail"], (missing, said.group(0))
    return float(said.group(1))

"""The log levels (``--log full|standard|light``, ground_station.log_levels): which channels each
keeps, smaller files for lower levels, and the same summary (digest, counts) at every level.

Real runs through the in-memory engine (a multi-source run with detections and a single-source
run, whose formation sends readings), each at the three levels; then ``soundseek plot`` on the
light logs, and ``--log`` through the command line.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcap.reader import make_reader
from support import run_soundseek as _cli  # (helper module beside this file)

from ground_station import log_levels
from ground_station.recorder import Recorder, RecorderOptions
from soundseek.app.plot import plot_run
from soundseek.core.params import paper_multi, paper_single
from soundseek.runtime.engines import memory

RUN = "local"
DERIVED = {"/scene", "/scene/trails", "/tf", "/log", "/plot/messages", "/summary"}


def multi_scenario():
    return paper_multi(2, seed=5).replace(
        multi__duration=40.0,
        multi__targets=((27.0, 26.0), (-20.0, 10.0)),
        physics__control_period_ms=100,
    )


def single_scenario():
    return paper_single(0.01, 100.0, seed=3, time_limit=5.0).replace(
        physics__control_period_ms=10, single__target=(1.5, 2.0)
    )


def read(path) -> dict:
    with open(path, "rb") as f:
        r = make_reader(f, validate_crcs=True)
        summary = r.get_summary()
        counts = summary.statistics.channel_message_counts
        topics = {ch.topic: counts.get(cid, 0) for cid, ch in summary.channels.items()}
        meta = {m.name: m.metadata for m in r.iter_metadata()}
        summaries = [json.loads(m.data) for _s, _c, m in r.iter_messages(topics=["/summary"])]
    return {
        "topics": topics,
        "metadata": meta,
        "bytes": Path(path).stat().st_size,
        "summary": summaries,
    }


def _without_wall_time(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k != "wall_time"}


@pytest.fixture(scope="module", params=["multi", "single"])
def runs(request, tmp_path_factory):
    s = multi_scenario() if request.param == "multi" else single_scenario()
    out = {}
    for level in log_levels.LEVELS:
        path = tmp_path_factory.mktemp(f"{request.param}-{level}") / "run.mcap"
        summary = memory.run_memory(
            s, run=RUN, recorder=Recorder(path, s, RUN, RecorderOptions(level=level))
        )
        out[level] = (path, summary, read(path))
    return request.param, s, out


def test_every_level_gives_the_same_summary(runs):
    _kind, _s, out = runs
    full = _without_wall_time(out["full"][1])
    for level in log_levels.LEVELS:
        assert _without_wall_time(out[level][1]) == full
        # and the same /summary in the file (the station counts what it does not keep)
        (in_file,) = out[level][2]["summary"]
        assert _without_wall_time(in_file) == full, level
    assert full["messages_total"]["missed"] == 0


def test_which_channels_each_level_keeps(runs):
    kind, _s, out = runs
    summary = out["full"][1]
    received = {"/" + k: c["received"] for k, c in summary["messages"].items()}
    assert any(t.startswith("/world/sense/") for t in received)
    assert any(t.endswith("/cmd") for t in received)
    if kind == "single":
        assert any(t.startswith("/formation/reading/") for t in received)
    low_rate = {
        t
        for t in received
        if t in ("/world/state", "/world/end", "/world/log")
        or t.endswith(("/status", "/final"))
        or t.startswith("/map/areas/")
    }
    assert {"/world/state", "/world/end"} <= low_rate
    for level, left_out in log_levels.LEFT_OUT.items():
        _path, _summary, log = out[level]
        topics = log["topics"]
        raw = {t for t in topics if t in received}
        kept = {
            t
            for t in received
            if not any(t.startswith(p) or t.endswith(p) for p in _prefixes(left_out))
        }
        assert raw == kept, level
        assert low_rate <= raw
        for t in raw:  # what is kept is kept whole
            assert topics[t] == received[t]
        assert DERIVED <= set(topics)
        assert log["metadata"]["soundseek"]["log_level"] == level
        assert json.loads(log["metadata"]["summary"]["digest"]) == summary["digest"]
    assert not any("/sense/" in t for t in out["standard"][2]["topics"])
    assert any(t.endswith("/cmd") for t in out["standard"][2]["topics"])
    assert not any(
        "/sense/" in t or t.endswith("/cmd") or "/reading/" in t for t in out["light"][2]["topics"]
    )


def _prefixes(kinds) -> list:
    return [
        {"sense": "/world/sense/", "cmd": "/cmd", "reading": "/formation/reading/"}[k]
        for k in kinds
    ]


def test_lower_levels_are_smaller(runs):
    _kind, _s, out = runs
    sizes = {level: out[level][2]["bytes"] for level in log_levels.LEVELS}
    assert sizes["light"] < sizes["standard"] < sizes["full"], sizes


def test_plot_works_on_every_level(runs, tmp_path):
    _kind, _s, out = runs
    for level in log_levels.LEVELS:
        paths = plot_run(out[level][0], tmp_path / level)
        assert len(paths) == 2 and all(Path(p).stat().st_size > 0 for p in paths)


def test_log_option_on_the_command_line(tmp_path):
    r = _cli("run", "--scenario", "multi", "--duration", "3", "--log", "light", "--out", tmp_path)
    assert r.returncode == 0, r.stderr
    log = read(tmp_path / "run.mcap")
    assert log["metadata"]["soundseek"]["log_level"] == "light"
    assert "/world/state" in log["topics"] and not any(t.endswith("/cmd") for t in log["topics"])
    bad = _cli("run", "--log", "huge", "--out", tmp_path, timeout=60)
    assert bad.returncode == 2 and "argument --log: invalid choice: 'huge'" in bad.stderr

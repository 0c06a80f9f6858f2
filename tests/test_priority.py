"""The processes' CPU priority (``world|agent|ground-station --priority``, ``run --gs-priority``,
``run --agent-priority``)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from soundseek.app.cli import make_parser
from soundseek.app.commands.run import run_options
from soundseek.runtime.orchestration.launcher import agent_priority, gs_priority
from soundseek.runtime.processes.loops import set_priority
from soundseek.runtime.processes.priority import PRIORITIES

_PROBE = """
import os, sys
from soundseek.runtime.processes.loops import set_priority
set_priority(sys.argv[1])
print(os.nice(0), os.sched_getscheduler(0))
"""


def _after(priority: str) -> tuple:
    out = subprocess.run(
        [sys.executable, "-c", _PROBE, priority],
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    ).stdout.split()
    return int(out[0]), int(out[1])


def test_normal_leaves_the_process_alone():
    assert _after("normal") == (os.nice(0), os.sched_getscheduler(0))


def test_low_is_nice_19():
    nice, policy = _after("low")
    assert nice == 19
    assert policy == os.sched_getscheduler(0)


@pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="no SCHED_IDLE on this platform")
def test_idle_is_sched_idle():
    _nice, policy = _after("idle")
    assert policy == os.SCHED_IDLE


def test_threads_started_later_inherit_it():
    probe = """
import os, sys, threading
from soundseek.runtime.processes.loops import set_priority
set_priority("low")
seen = []
t = threading.Thread(target=lambda: seen.append(os.nice(0)))
t.start(); t.join()
print(seen[0])
"""
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=60
    ).stdout
    assert int(out) == 19


def test_unknown_priority_is_an_error():
    with pytest.raises(ValueError, match="unknown priority"):
        set_priority("realtime")


def test_cli_options_and_default():
    ap = make_parser()
    run = ap.parse_args(["run", "--out", "x", "--bus", "zenoh"])
    assert run.gs_priority is None  # (by the clock: gs_priority)
    gs = ap.parse_args(["ground-station", "--out", "x", "--priority", "idle"])
    assert gs.priority == "idle"
    assert ap.parse_args(["ground-station", "--out", "x"]).priority == "normal"
    assert set(PRIORITIES) == {"normal", "low", "idle"}
    with pytest.raises(SystemExit):
        ap.parse_args(["run", "--out", "x", "--gs-priority", "high"])


def test_every_process_takes_a_priority():
    ap = make_parser()
    for argv in (["world"], ["agent", "--id", "0"]):
        assert ap.parse_args(argv).priority == "normal"
        assert ap.parse_args([*argv, "--priority", "low"]).priority == "low"


def test_priorities_follow_the_clock_unless_told():
    ap = make_parser()
    base = ["run", "--out", "x", "--bus", "zenoh"]

    def chosen(*argv):
        opts = run_options(ap.parse_args([*base, *argv]))
        return agent_priority(opts), gs_priority(opts)

    # lockstep: the agents are the critical path, the station takes what is left
    assert chosen() == ("normal", "low")
    # realtime at the robots' own pace: nothing starves beside other load
    assert chosen("--clock", "realtime") == ("normal", "normal")
    assert chosen("--clock", "realtime", "--speed", "0.5") == ("normal", "normal")
    # faster than real time: the world, the clock, first
    assert chosen("--clock", "realtime", "--speed", "1.5") == ("idle", "low")
    assert chosen("--clock", "realtime", "--speed", "20", "--agent-priority", "normal") == (
        "normal",
        "low",
    )
    assert chosen("--agent-priority", "idle", "--gs-priority", "normal") == ("idle", "normal")


def test_run_options_carry_the_command_line_and_its_defaults():
    from soundseek.runtime.orchestration.launcher import RunOptions

    ap = make_parser()
    assert run_options(ap.parse_args(["run", "--out", "x"])) == RunOptions()
    opts = run_options(
        ap.parse_args(
            [
                "run",
                "--out",
                "x",
                "--bus",
                "zenoh",
                "--run",
                "r1",
                "--clock",
                "realtime",
                "--speed",
                "20",
                "--listen",
                "tcp/0.0.0.0:7447",
                "--gs-priority",
                "idle",
            ]
        )
    )
    assert opts == RunOptions(
        run="r1", clock="realtime", speed=20.0, listen=("tcp/0.0.0.0:7447",), gs_priority="idle"
    )

"""The one process group of ``run --bus zenoh`` and ``up``: how it follows real child processes
and which exit status an outcome gives (deploy/README.md, "Exit statuses"), without a run.

The children here are plain Python processes that end as the case needs (a status, a SIGKILL);
the runs themselves, through both commands, are in tests/test_supervisor.py,
tests/test_run_plan.py and tests/test_agent_crash.py.
"""

import json
import signal
import subprocess
import sys

import pytest

from soundseek.runtime.orchestration.group import ProcessGroup, Supervisor
from soundseek.runtime.orchestration.supervision import Crashes, RestartPolicy
from soundseek.runtime.processes.exits import (
    EXIT_ABANDONED,
    EXIT_FAILED,
    EXIT_INCOMPLETE,
    EXIT_INTERRUPTED,
    EXIT_OK,
)


def _child(end: str) -> subprocess.Popen:
    """A real process that ends as ``end`` says: ``"0"``, ``"3"``, … or ``"kill"``; ``"late
    0"``: status 0 a second later (after the others here have ended)."""
    late = end.startswith("late ")
    end = end.removeprefix("late ")
    code = "import time; time.sleep(1.0); " if late else ""
    code += (
        "import os, signal; os.kill(os.getpid(), signal.SIGKILL)"
        if end == "kill"
        else f"raise SystemExit({int(end)})"
    )
    return subprocess.Popen([sys.executable, "-c", code])


def _supervisor(tmp_path, ends: dict, summary: dict | None = None, whole_run=False):
    """A supervisor of processes named as ``ends``' keys, each ending as its value."""
    group = ProcessGroup(tmp_path / "logs")
    for name, end in ends.items():
        group.procs[name] = _child(end)
    if summary is not None:
        (tmp_path / "summary.json").write_text(json.dumps(summary))
    agents = {int(n[5:]): ["agent", "--id", n[5:]] for n in ends if n.startswith("agent")}
    said: list = []
    sup = Supervisor(
        group,
        agents,
        Crashes(RestartPolicy(), 0.0),
        None,
        said.append,
        lockstep=True,
        whole_run=whole_run,
        out=tmp_path,
    )
    return sup, said


def _outcome(sup) -> int:
    interrupted: list = []
    sup.follow(interrupted)
    sup.shut_down()
    sup.settle()
    return sup.status(interrupted, sup.summary())


def test_an_agents_host_is_complete_when_every_agent_ends_well(tmp_path):
    sup, said = _supervisor(tmp_path, {"agent0": "0", "agent1": "0"})
    assert _outcome(sup) == EXIT_OK, said
    assert sup.lost() == []


def test_an_agent_killed_on_its_host_makes_the_host_incomplete_and_is_reported(tmp_path):
    sup, said = _supervisor(tmp_path, {"agent0": "0", "agent1": "kill"})
    assert _outcome(sup) == EXIT_INCOMPLETE, said
    assert sup.lost() == [1]
    assert "agent1-lost" in sup.group.procs and "agent1" not in sup.group.procs
    assert any(line.startswith("agent 1 exited with SIGKILL") for line in said), said


def test_the_worlds_host_gives_the_worlds_status(tmp_path):
    sup, said = _supervisor(tmp_path, {"world": "4", "agent0": "4"})
    assert _outcome(sup) == EXIT_ABANDONED, said  # (the world gave up: not stopped by us)
    assert sup.failure is None


def test_a_world_that_fails_stops_every_process_here(tmp_path):
    group_ends = {"world": "1"}
    sup, said = _supervisor(tmp_path, group_ends)
    sup.group.procs["agent0"] = subprocess.Popen(
        [sys.executable, "-c", "import time; time.sleep(60)"]
    )
    sup.names.append("agent0")
    sup.agents[0] = ["agent"]
    assert _outcome(sup) == EXIT_FAILED, said
    assert sup.failure == "world failed"
    assert sup.group.procs["agent0"].returncode == -signal.SIGTERM  # stopped, not waited for
    assert any("the world process exited with status 1" in line for line in said), said


@pytest.mark.parametrize(
    ("summary", "status"),
    [
        ({"digest": "d", "incomplete": False}, EXIT_OK),
        ({"digest": "d", "incomplete": True}, EXIT_INCOMPLETE),
        ({"digest": None, "abandoned": "the world gave up", "incomplete": True}, EXIT_ABANDONED),
    ],
)
def test_the_stations_host_gives_what_its_summary_says(tmp_path, summary, status):
    ends = {"ground_station": "3" if summary["incomplete"] else "0"}
    if summary.get("abandoned"):
        ends = {"ground_station": "4"}
    sup, said = _supervisor(tmp_path, ends, summary)
    assert _outcome(sup) == status, said
    assert sup.failure is None


def test_a_station_that_ends_without_its_summary_is_a_failure(tmp_path):
    sup, said = _supervisor(tmp_path, {"ground_station": "kill"})
    assert _outcome(sup) == EXIT_FAILED, said
    assert sup.failure == "ground station lost"
    assert any("the ground station exited with SIGKILL before the run ended" in x for x in said)


def test_where_the_whole_run_is_here_an_agent_lost_before_the_start_stops_it(tmp_path):
    """The lockstep world waits for every agent: one gone before the run began stops the run
    (status 1); on a host that holds only part of the run the world decides, not the host."""
    sup, said = _supervisor(tmp_path, {"agent0": "kill"}, whole_run=True)
    assert _outcome(sup) == EXIT_FAILED, said
    assert "exited before the run began" in sup.failure
    part, said = _supervisor(tmp_path / "part", {"agent0": "kill"}, whole_run=False)
    assert _outcome(part) == EXIT_INCOMPLETE and part.failure is None, said


def test_a_signal_is_130_whatever_else_happened(tmp_path):
    sup, _ = _supervisor(tmp_path, {"agent0": "kill"})
    assert sup.status([signal.SIGINT], None) == EXIT_INTERRUPTED


def test_after_a_signal_every_process_stops_at_once(tmp_path):
    """A signal ends the following and every process is stopped then (SIGTERM), not given the
    normal end's grace to finish by itself: a child that would end well 3 s later is stopped;
    after a normal end the same child is waited for and ends by itself."""

    def late_child() -> subprocess.Popen:
        return subprocess.Popen([sys.executable, "-c", "import time; time.sleep(3)"])

    for signalled in (True, False):
        sup, said = _supervisor(tmp_path / str(signalled), {"world": "0"})
        sup.group.procs["agent0"] = late_child()
        sup.agents[0] = ["agent"]  # (not followed: started after the supervisor)
        interrupted = [signal.SIGINT] if signalled else []
        sup.follow(interrupted)
        sup.shut_down()
        rc = sup.group.procs["agent0"].returncode
        assert rc == (-signal.SIGTERM if signalled else 0), (signalled, rc, said)


def test_the_stations_host_merges_its_own_lost_agents_with_those_told_by_other_hosts(tmp_path):
    """On the station's host with agents of its own, ``summary.json`` keeps the losses other
    hosts' supervisors told the station and adds this host's, in agent order."""
    from soundseek.core.params import Scenario
    from soundseek.runtime.engines.memory import run_memory

    doc = run_memory(Scenario(seed=1).replace(multi__duration=1.0))
    told = {"agent": 3, "how": "status 1", "at_sim_time": 0.5, "at_wall_time": 2.0}
    doc = dict(doc, agents_lost=[dict(told, restarts=0, finished=False)], incomplete=True)
    sup, said = _supervisor(tmp_path, {"ground_station": "late 0", "agent1": "kill"}, doc)
    assert _outcome(sup) == EXIT_INCOMPLETE, said
    merged = json.loads((tmp_path / "summary.json").read_text())["agents_lost"]
    assert [(x["agent"], x["how"]) for x in merged] == [(1, "SIGKILL"), (3, "status 1")]

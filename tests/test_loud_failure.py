"""A distributed run cannot fail silently (issue 14): real router, real processes on loopback.

* an agent given another scenario refuses the run: it, the world and the ground station exit
  with status 3, and the summary is ``incomplete`` with the agent's reason (also in ``/log``);
* an agent that never joins: the world gives up and tells the others, which exit (status 4)
  instead of waiting, and the station writes a summary naming the agent;
* an agent killed by hand mid-run (no faults file): incomplete, status 3, the reason ``left``;
* an agent (or station) whose world never comes gives up after ``--world-timeout``, saying
  whom it waited for every few seconds;
* a ground station given another scenario than the world's stops at once (status 3).

Every wait of these tests is bounded; a process still running at its bound fails the test.
"""

import json
import os
import signal
import subprocess
import time

import pytest
from mcap.reader import make_reader

from soundseek.core import wire
from soundseek.core.bus import ALIVE
from soundseek.core.params import Scenario
from soundseek.runtime.orchestration.group import ProcessGroup
from soundseek.runtime.orchestration.launcher import wait_port
from soundseek.runtime.transport import zconfig
from soundseek.runtime.transport.zenoh_bus import ZenohBus

RUN = "loud"


class Run:
    """A router and the processes of one hand-started run, as a user would start them."""

    def __init__(self, tmp_path, duration: float = 3.0) -> None:
        self.out = tmp_path
        self.launch = ProcessGroup(tmp_path / "logs")
        self.endpoint = zconfig.free_tcp_endpoint()
        router = self.launch.start("router", ["router", "--listen", self.endpoint])
        wait_port(self.endpoint, proc=router)
        self.scenario = tmp_path / "scenario.json"
        s = Scenario().replace(multi__duration=duration, physics__control_period_ms=10)
        self.scenario.write_text(json.dumps(s.to_dict()))
        self.gs_out = tmp_path / "gs"

    def client(self) -> list:
        return ["--connect", self.endpoint, "--run", RUN]

    def world(self, *extra):
        return self.launch.start(
            "world", ["world", *self.client(), "--scenario-file", str(self.scenario), *extra]
        )

    def gs(self, *extra):
        return self.launch.start(
            "gs", ["ground-station", *self.client(), "--out", str(self.gs_out), *extra]
        )

    def agent(self, a: int, *extra):
        return self.launch.start(f"agent{a}", ["agent", *self.client(), "--id", str(a), *extra])

    def wait(self, name: str, timeout: float) -> int:
        try:
            return self.launch.procs[name].wait(timeout)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{name} still running after {timeout:.0f} s:\n{self.logs()}")

    def log(self, name: str) -> str:
        return (self.launch.logs / f"{name}.log").read_text(errors="replace")

    def logs(self) -> str:
        return "\n".join(f"--- {n}\n{self.log(n)[-1500:]}" for n in self.launch.procs)

    def summary(self) -> dict:
        return json.loads((self.gs_out / "summary.json").read_text())

    def log_lines(self) -> list:
        with open(self.gs_out / "run.mcap", "rb") as f:
            return [
                json.loads(m.data)["message"]
                for _s, ch, m in make_reader(f).iter_messages(topics=["/log"])
            ]

    def wait_alive(self, role: str, idents: set, limit: float = 120.0) -> None:
        """Until every one of ``idents`` of ``role`` has declared its liveliness token (it is
        connected to the router and in the run), as a client of the router sees it."""
        bus = ZenohBus(zconfig.make_config("client", [self.endpoint], None, None))
        try:
            bus.watch_alive(wire.key_alive(RUN, role) + "/**")
            seen, deadline = set(), time.monotonic() + limit
            while not idents <= seen:
                assert time.monotonic() < deadline, f"{role} {idents - seen} never came up"
                d = bus.recv(0.2)
                if d is not None and d.kind == ALIVE:
                    seen.add(d.key.split("/")[-2])  # .../alive/ROLE/IDENT/PID
        finally:
            bus.close()

    def close(self) -> None:
        self.launch.stop()


@pytest.fixture
def run(tmp_path):
    r = Run(tmp_path)
    yield r
    r.close()


@pytest.mark.slow
def test_an_agent_with_another_scenario_fails_the_run_loudly(run):
    run.gs()  # no scenario: fetched from the world
    for a in range(3):
        run.agent(a)
    other = run.out / "other.json"
    doc = json.loads(run.scenario.read_text())
    doc["multi"]["duration"] = 4.0
    other.write_text(json.dumps(doc))
    run.agent(3, "--scenario-file", str(other))
    run.world()
    rcs = {n: run.wait(n, 120.0) for n in ("agent3", "world", "gs", "agent0", "agent1", "agent2")}
    assert rcs == {"agent3": 3, "world": 3, "gs": 3, "agent0": 0, "agent1": 0, "agent2": 0}, (
        run.logs()
    )
    assert "agent 3: this host's scenario differs from the world's" in run.log("agent3")
    assert "agent 3 refused the run" in run.log("world")
    assert "agent 3 is missing from the end of the run: refused the run" in run.log("world")
    assert "agent 3 refused the run" in run.log("gs")
    s = run.summary()
    assert s["incomplete"] is True and s["agents_reporting"] == [0, 1, 2]
    assert s["reason"] == "duration"
    assert [(m["agent"], m["reason"]) for m in s["agents_missing"]] == [(3, "refused")]
    lines = run.log_lines()
    assert any(x.startswith("agent 3 refused the run") for x in lines), lines
    assert any(x.startswith("agent 3 missing from the run: ") for x in lines), lines


@pytest.mark.slow
def test_an_agent_that_never_joins_makes_the_world_give_up_and_tell_everyone(run):
    run.gs()
    for a in range(3):  # given the scenario, so that they are up before the world
        run.agent(a, "--scenario-file", str(run.scenario))
    run.wait_alive("agent", {"0", "1", "2"})
    t0 = time.monotonic()
    run.world("--join-timeout", "3")
    rcs = {n: run.wait(n, 60.0) for n in ("world", "gs", "agent0", "agent1", "agent2")}
    elapsed = time.monotonic() - t0
    assert rcs == {"world": 4, "gs": 4, "agent0": 4, "agent1": 4, "agent2": 4}, run.logs()
    assert elapsed < 60.0
    assert "gave up after 3 s waiting for agent 3" in run.log("world")
    for name in ("gs", "agent0"):
        assert "the world gave up after 3 s waiting for agent 3; exiting with status 4" in (
            run.log(name)
        ), run.log(name)
    s = run.summary()
    assert s["incomplete"] is True and s["digest"] is None and s["reason"] == "abandoned"
    assert s["agents_missing"] == [{"agent": 3, "reason": "never joined", "detail": s["abandoned"]}]
    assert "agent 3 missing from the run: " in " ".join(run.log_lines())


@pytest.mark.slow
def test_an_agent_killed_by_hand_is_a_failure_not_a_scripted_fault(run):
    from soundseek.core import wire
    from soundseek.runtime.transport.zenoh_bus import ZenohBus

    run.gs()
    for a in range(4):
        run.agent(a)
    watcher = ZenohBus(zconfig.make_config("client", [run.endpoint], None, None))
    watcher.subscribe(wire.key_world_state(RUN))
    run.world()
    deadline = time.monotonic() + 120.0
    while watcher.recv(0.2) is None:  # the run is under way
        assert time.monotonic() < deadline, run.logs()
    watcher.close()
    victim = run.launch.procs["agent2"]
    os.kill(victim.pid, signal.SIGKILL)  # our own process, by pid
    rcs = {n: run.wait(n, 120.0) for n in ("world", "gs", "agent0", "agent1", "agent3")}
    assert rcs == {"world": 3, "gs": 3, "agent0": 0, "agent1": 0, "agent3": 0}, run.logs()
    s = run.summary()
    assert s["incomplete"] is True and s["agents_reporting"] == [0, 1, 3]
    (missing,) = s["agents_missing"]
    assert missing["agent"] == 2 and missing["reason"] == "left"
    assert "did not come back" in missing["detail"]
    assert "agent 2 is missing from the end of the run: left at sim time" in run.log("world")


@pytest.mark.slow
def test_nobody_waits_forever_for_a_world_that_never_comes(run):
    t0 = time.monotonic()
    run.agent(0, "--world-timeout", "6")
    run.gs("--world-timeout", "6")
    assert run.wait("agent0", 60.0) == 4 and run.wait("gs", 60.0) == 4, run.logs()
    assert time.monotonic() - t0 < 60.0
    for name, who in (("agent0", "agent 0"), ("gs", "ground-station")):
        text = run.log(name)
        assert f"soundseek {who}: waiting for the world of run 'loud' at {run.endpoint}" in text
        assert f"soundseek {who}: gave up after 6 s waiting for the world of run 'loud'" in text


@pytest.mark.slow
def test_a_ground_station_with_another_scenario_stops_at_once(run):
    run.world("--join-timeout", "8")  # (it says whom it waits for every 5 s: once, here)
    other = run.out / "other.json"
    doc = json.loads(run.scenario.read_text())
    doc["seed"] = 7
    other.write_text(json.dumps(doc))
    # whether the station asks before the world serves (then again when the world's token
    # comes) or after, it finds the other scenario
    run.gs("--scenario-file", str(other))
    assert run.wait("gs", 60.0) == 3, run.logs()
    assert "soundseek ground-station: this host's scenario differs from the world's" in (
        run.log("gs")
    )
    # the world, which never got its station, gives up (and says whom it waited for)
    assert run.wait("world", 60.0) == 4, run.logs()  # (EXIT_ABANDONED)
    assert "waiting for agent 0, agent 1, agent 2, agent 3" in run.log("world")
    assert "gave up after 8 s waiting for agent 0, agent 1, agent 2, agent 3" in run.log("world")

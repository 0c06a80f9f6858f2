"""An agent process that dies does not end a ``soundseek run --bus zenoh``: real runs, real
processes, an agent SIGKILLed by its pid mid-run (issue 18)."""

import json
import os
import signal
import subprocess
import sys
import time

import msgpack
import pytest
from support import loss_sim_time

from soundseek.core import wire
from soundseek.core.bus import PUT
from soundseek.core.params import Scenario
from soundseek.runtime.orchestration.launcher import wait_port
from soundseek.runtime.transport import zconfig
from soundseek.runtime.transport.zenoh_bus import ZenohBus

# sources next to agent 0's start (30, 30) and agent 2's (-30, -30): both detect within 12 s of
# sim time, so there is a shared map before the kill (and a restarted agent has one to fetch);
# a control period of FAST_MS: a tenth of the ticks for the same sim time (what is tested here
# is the processes' lives, which the period does not change); the restarts keep 10 ms
NEAR = dict(multi__n_targets=2, multi__targets=((28.0, 30.0), (-30.0, -28.0)))
FAST_MS = 100
INCOMPLETE = 3  # `soundseek run`'s exit status for a run that lost an agent for good


class Run:
    """``soundseek run --bus zenoh`` in its own process, followed from outside over
    ``--listen`` (the world's snapshots: sim time and the braked agents)."""

    def __init__(
        self, tmp_path, name: str, duration: float, *extra: str, period_ms: int = FAST_MS
    ) -> None:
        self.out = tmp_path / name
        scen = tmp_path / f"{name}-scenario.json"
        s = Scenario(seed=2).replace(
            multi__duration=duration, physics__control_period_ms=period_ms, **NEAR
        )
        scen.write_text(json.dumps(s.to_dict()))
        endpoint = zconfig.free_tcp_endpoint()
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "soundseek",
                "run",
                "--scenario-file",
                str(scen),
                "--bus",
                "zenoh",
                "--run",
                name,
                "--listen",
                endpoint,
                "--out",
                str(self.out),
                *extra,
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        self.bus = None
        wait_port(endpoint, timeout=60, proc=self.proc)
        self.bus = ZenohBus(zconfig.make_config("client", [endpoint], None, None))
        self.bus.subscribe(wire.key_world_state(name))
        self.states = []  # (sim time, silent ids)

    def pump(self) -> None:
        d = self.bus.recv(0.05)
        while d is not None:
            if d.kind == PUT:
                doc = msgpack.unpackb(d.payload, raw=False)
                self.states.append((doc["t"], set(doc["silent"])))
            d = self.bus.recv(0)

    def wait_until(self, ok, what: str, limit: float = 120.0) -> None:
        deadline = time.monotonic() + limit
        while not ok():
            assert self.proc.poll() is None, f"the run ended before {what}: {self.stderr()}"
            assert time.monotonic() < deadline, f"{what}: not within {limit} s"
            self.pump()

    def wait_sim(self, t: float) -> float:
        self.wait_until(lambda: self.states and self.states[-1][0] >= t, f"sim time {t}")
        return self.states[-1][0]

    def agent_pid(self, agent: int) -> int:
        """The pid of the live agent process with id ``agent`` (a child of the launcher)."""
        pids = [
            pid
            for pid in _children(self.proc.pid)
            if _command(_cmdline(pid)) == "agent" and _flag(_cmdline(pid), "--id") == str(agent)
        ]
        assert len(pids) == 1, pids
        return pids[0]

    def kill_agent(self, agent: int) -> int:
        pid = self.agent_pid(agent)
        os.kill(pid, signal.SIGKILL)  # our own grandchild, by its pid
        return pid

    def finish(self, limit: float = 180.0):
        """(exit status, stderr, summary or None) once the run has ended."""
        _out, err = self.proc.communicate(timeout=limit)
        self._err = err
        path = self.out / "summary.json"
        return self.proc.returncode, err, json.loads(path.read_text()) if path.exists() else None

    def stderr(self) -> str:
        if self.proc.poll() is not None and not hasattr(self, "_err"):
            self._err = self.proc.stderr.read()
        return getattr(self, "_err", "")

    def close(self) -> None:
        if self.bus is not None:
            self.bus.close()
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.communicate(timeout=30)


def _children(pid: int) -> list:
    kids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as fh:
                    if int(fh.read().rsplit(")", 1)[1].split()[1]) == pid:
                        kids.append(int(entry))
            except (OSError, ValueError, IndexError):
                pass
    return kids


def _cmdline(pid: int) -> list:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            return [w.decode() for w in fh.read().split(b"\0") if w]
    except OSError:
        return []


def _command(argv: list):
    """The soundseek command of a node process's argv (``python [-P] -m soundseek agent …``)."""
    return argv[argv.index("soundseek") + 1] if "soundseek" in argv[:-1] else None


def _flag(argv: list, name: str):
    return argv[argv.index(name) + 1] if name in argv else None


@pytest.fixture
def runs():
    started = []
    yield lambda *a, **kw: started.append(Run(*a, **kw)) or started[-1]
    for r in started:
        r.close()


@pytest.mark.slow
def test_killed_agent_the_run_goes_on_and_the_summary_names_it(tmp_path, runs):
    run = runs(tmp_path, "crash", 30.0)
    t_kill = run.wait_sim(15.0)
    run.kill_agent(2)
    rc, err, summary = run.finish()
    assert rc == INCOMPLETE, err
    assert "agent 2 exited with SIGKILL at sim time" in err, err
    assert "the world brakes it and the run goes on without it" in err
    assert "interrupted" not in err and "every process stopped" not in err
    assert "before the run ended" not in err  # the station ended normally (status 3, a summary)
    assert summary is not None and summary["sim_time"] == pytest.approx(30.0)
    assert summary["incomplete"] is True
    assert summary["agents_reporting"] == [0, 1, 3]
    [lost] = summary["agents_lost"]
    assert lost["agent"] == 2 and lost["how"] == "SIGKILL" and lost["restarts"] == 0
    assert lost["finished"] is False
    assert t_kill <= lost["at_sim_time"] <= t_kill + 5.0
    loss_sim_time(err, summary, 2)  # one sim time for the event: the line, lost, missing
    assert summary["restart_events"] == []
    assert summary["restart_policy"] == {"restart": "never", "delay": 1.0, "max_restarts": 3}
    # the survivors' replicas (agents_reporting) hold the same map, agent 2's detection in it
    assert summary["replicas_equal"] is True
    assert len(summary["detections"]) == 2
    assert "agent 2 left" in (run.out / "logs" / "world.log").read_text()


@pytest.mark.slow
def test_with_restart_on_failure_the_agent_comes_back_and_rejoins(tmp_path, runs):
    run = runs(
        tmp_path, "respawn", 60.0, "--restart", "on-failure", "--restart-delay", "0.5", period_ms=10
    )
    t_kill = run.wait_sim(15.0)
    old = run.kill_agent(2)
    rc, err, summary = run.finish()
    assert rc == 0, err
    assert "agent 2 exited with SIGKILL" in err and "restarting it in 0.5 s (restart 1 of 3)" in err
    assert "agent 2 rejoined at sim time" in err, err
    assert summary["incomplete"] is False
    assert summary["agents_reporting"] == [0, 1, 2, 3]
    [lost] = summary["agents_lost"]
    assert lost["agent"] == 2 and lost["how"] == "SIGKILL" and lost["restarts"] == 1
    assert lost["finished"] is True
    [event] = summary["restart_events"]
    assert event["agent"] == 2 and event["restart"] == 1 and event["after"] == "SIGKILL"
    assert event["wall_time"] > lost["at_wall_time"]
    assert t_kill <= event["sim_time"] <= event["rejoined_at_sim_time"] < 60.0
    # the newcomer fetched the map by query: every replica ends equal
    assert summary["replicas_equal"] is True
    assert len(summary["detections"]) == 2
    world_log = (run.out / "logs" / "world.log").read_text()
    assert "agent 2 left" in world_log and "agent 2 joined" in world_log
    assert old not in _children(run.proc.pid)


@pytest.mark.slow  # (the policy's bound; the default run keeps the restart that works)
def test_a_restart_that_keeps_failing_stops_at_its_maximum(tmp_path, runs):
    run = runs(
        tmp_path,
        "relapse",
        80.0,
        "--restart",
        "on-failure",
        "--restart-delay",
        "0.2",
        "--max-restarts",
        "1",
        period_ms=10,
    )
    run.wait_sim(10.0)
    run.kill_agent(2)
    # the restart is back in the run (the world no longer brakes it), then it dies again
    run.wait_until(lambda: any(2 in silent for _t, silent in run.states), "agent 2 braked")
    braked = len(run.states)
    run.wait_until(
        lambda: any(2 not in silent for _t, silent in run.states[braked:]), "agent 2 back"
    )
    run.kill_agent(2)
    rc, err, summary = run.finish()
    assert rc == INCOMPLETE, err
    assert "it was restarted 1 times (--max-restarts 1)" in err, err
    assert summary["agents_reporting"] == [0, 1, 3] and summary["incomplete"] is True
    [lost] = summary["agents_lost"]
    assert lost["restarts"] == 1 and lost["finished"] is False
    assert len(summary["restart_events"]) == 1
    assert summary["sim_time"] == pytest.approx(80.0)


@pytest.mark.slow
def test_with_every_agent_gone_the_run_stops(tmp_path, runs):
    run = runs(tmp_path, "wipeout", 500.0)
    run.wait_sim(5.0)
    pids = [run.kill_agent(a) for a in range(4)]
    rc, err, summary = run.finish(limit=60)
    assert rc == 1 and summary is None
    assert "every agent process is gone: stopping every process" in err, err
    assert all(
        not os.path.exists(f"/proc/{pid}") or open(f"/proc/{pid}/stat").read().split()[2] == "Z"
        for pid in pids
    )


@pytest.mark.slow
def test_a_scripted_kill_is_not_a_failure(tmp_path, runs):
    faults = tmp_path / "kill.toml"
    faults.write_text("[[kill]]\nagent = 2\nat = 15.0\n")
    run = runs(tmp_path, "scripted", 25.0, "--faults", str(faults))
    rc, err, summary = run.finish()
    assert rc == 0, err
    assert "exited with" not in err
    assert summary["incomplete"] is False and summary["agents_lost"] == []
    assert summary["agents_reporting"] == [0, 1, 3]
    assert "agent 2 left" in (run.out / "logs" / "world.log").read_text()


def test_restart_needs_the_zenoh_bus(tmp_path):
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "soundseek",
            "run",
            "--restart",
            "on-failure",
            "--duration",
            "1",
            "--out",
            str(tmp_path / "m"),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode != 0 and "--restart needs --bus zenoh" in r.stderr

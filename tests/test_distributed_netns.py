"""Issue 3, "Across machines": one soundseek command per (virtual) host.

Every test builds a virtual LAN of network namespaces (``tests/netns.py``): host h0 runs the
router, the others run the world, the ground station and the agents as Zenoh clients of it, each
with the command line ``deploy/README.md`` gives for a real machine (minus its optional
``--config deploy/zenoh/client.json5``)::

    h0:  python -m soundseek router --listen tcp/<h0>:7447
    hW:  python -m soundseek world ZENOH RUN
    hG:  python -m soundseek ground-station ZENOH RUN --out DIR
    hA:  python -m soundseek agent --connect tcp/<h0>:7447 --run netns --id I

    with ZENOH = --mode client --connect tcp/<h0>:7447, RUN = --run netns --scenario-file F;
    the agents are given no scenario: they fetch the world's.

``test_plan_across_hosts_matches_memory`` instead runs one ``soundseek up PLAN --host hN`` per
host, from one plan file.

The checks: the digest of a run across hosts equals the in-memory run's (both scenarios), the
world waits for agents started after it, a world whose agent never comes gives up naming it, and
an agent killed mid-run is braked while the others go on, and rejoins when started again.

Packets stay inside the namespaces (the root namespace has no route to the LAN); every process
is started through ``Host.popen`` and killed by the harness, by pid / process group, on exit.
Skipped, with the harness's reason, where namespaces are unavailable (not root, no iproute2).
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import netns  # (helper module beside this file)
import pytest

from soundseek.core.params import Scenario, paper_single  # noqa: E402
from soundseek.runtime.engines.memory import run_memory  # noqa: E402

pytestmark = [pytest.mark.netns, pytest.mark.needs("netns")]

PORT = 7447
RUN_TIMEOUT = 60.0  # wall seconds a whole run may take here (they take 4..20 s)


class Deployment(netns.Deployment):
    """The processes of one run on a virtual LAN; the router is on ``hosts[0]``."""

    def __init__(self, hosts, tmp: Path, scenario: Scenario, run: str = "netns") -> None:
        super().__init__(hosts, tmp, scenario, run, port=PORT, timeout=RUN_TIMEOUT)

    def all_logs(self, tail: int = 2000) -> str:
        return super().all_logs(tail)

    def agent(self, host, ident: int, name: str | None = None):
        """An agent with nothing but the router, the run and its id: it fetches the scenario."""
        argv = ["agent", "--connect", self.endpoint, "--run", self.run, "--id", str(ident)]
        return self.start(name or f"agent{ident}", host, *argv)


def multi_scenario(duration: float = 10.0) -> Scenario:
    return Scenario().replace(multi__duration=duration)


def single_scenario() -> Scenario:
    return paper_single().replace(single__time_limit=10.0, physics__control_period_ms=10)


# ------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_multi_across_hosts_matches_memory(tmp_path):
    """7 hosts (router, world, GS, 4 agents); the world starts first and waits for the agents."""
    s = multi_scenario()
    with netns.virtual_lan(7) as hosts:
        t0 = time.monotonic()
        d = Deployment(hosts, tmp_path, s)
        world = d.world(hosts[1])
        gs = d.ground_station(hosts[2])
        expected = run_memory(s)["digest"]  # meanwhile, in this process
        time.sleep(max(0.0, 3.0 - (time.monotonic() - t0)))
        assert world.poll() is None, f"the world did not wait for its agents:\n{d.all_logs()}"
        assert gs.poll() is None and not (d.out / "summary.json").exists()
        for a in range(4):
            d.agent(hosts[3 + a], a)
        summary = d.summary()
        for name in ("world", "agent0", "agent1", "agent2", "agent3"):
            assert d.wait(name, 15.0) == 0, f"{name} failed:\n{d.all_logs()}"
    assert summary["bus"] == "zenoh" and summary["run"] == "netns"
    assert summary["reason"] == "duration" and summary["sim_time"] == pytest.approx(10.0)
    assert summary["agents_reporting"] == [0, 1, 2, 3] and not summary["incomplete"]
    assert summary["messages_total"]["missed"] == 0
    assert summary["messages_total"]["rejected"] == 0
    assert summary["digest"] == expected


@pytest.mark.slow
def test_single_across_hosts_matches_memory(tmp_path):
    """6 hosts (router; world and GS together; 4 agents); agents first, the world last."""
    s = single_scenario()
    with netns.virtual_lan(6) as hosts:
        d = Deployment(hosts, tmp_path, s)
        for a in range(4):
            d.agent(hosts[2 + a], a)
        d.ground_station(hosts[1])
        d.world(hosts[1])
        expected = run_memory(s)["digest"]
        summary = d.summary()
        assert d.wait("world", 15.0) == 0, d.all_logs()
    assert summary["scenario"] == "single" and summary["control_period_ms"] == 10
    assert summary["agents_reporting"] == [0, 1, 2, 3] and not summary["incomplete"]
    assert summary["digest"] == expected


@pytest.mark.slow
def test_world_names_the_missing_agent(tmp_path):
    """Agent 2 never comes: the world gives up after --join-timeout, naming agent 2 only."""
    with netns.virtual_lan(6) as hosts:
        d = Deployment(hosts, tmp_path, multi_scenario())
        d.ground_station(hosts[1])
        for a, h in ((0, 2), (1, 3), (3, 4)):  # given the scenario, so here before the world
            netns.Deployment.agent(d, hosts[h], a)
        d.wait_alive(hosts[1], "ground station, 3 agents")
        t0 = time.monotonic()
        d.world(hosts[5], "--join-timeout", "3")
        rc = d.wait("world", 30.0)
        elapsed = time.monotonic() - t0
        text = d.log("world")
        # told by the world, the others do not wait on: they exit, and the station writes
        # what did not happen
        rcs = {name: d.wait(name, 20.0) for name in ("gs", "agent0", "agent1", "agent3")}
        elapsed_all = time.monotonic() - t0
    assert rc == 4, text  # EXIT_ABANDONED, as the others
    assert "soundseek world: gave up after 3 s waiting for agent 2" in text
    assert "agent 0" not in text and "agent 1" not in text and "agent 3" not in text
    assert "ground station" not in text
    assert elapsed >= 3.0  # it waited its join timeout (how much longer: the machine's load)
    assert rcs == {"gs": 4, "agent0": 4, "agent1": 4, "agent3": 4}, d.all_logs()
    assert elapsed_all < 30.0  # told at once, not after their 120 s --world-timeout
    assert "the world gave up after 3 s waiting for agent 2" in d.log("agent0")
    summary = json.loads((d.out / "summary.json").read_text())
    assert summary["incomplete"] is True and summary["digest"] is None
    assert summary["agents_missing"] == [
        {"agent": 2, "reason": "never joined", "detail": summary["abandoned"]}
    ]


@pytest.mark.slow
def test_plan_across_hosts_matches_memory(tmp_path):
    """One plan file; on each of 5 hosts one `soundseek up PLAN --host hN`: the router host,
    the world and ground-station host, and three agent hosts (two agents on one of them)."""
    s = multi_scenario(duration=5.0)
    with netns.virtual_lan(5) as hosts:
        endpoint = f"tcp/{hosts[0].addr}:{PORT}"
        plan = tmp_path / "plan.toml"
        plan.write_text(
            f"""
run = "netns-plan"
scenario = "scenario.json"
router = ["{endpoint}"]
out = "{tmp_path / "out"}"
[hosts.h0]
router = true
[hosts.h1]
world = true
ground_station = true
[hosts.h2]
agents = "0-1"
[hosts.h3]
agents = [2]
[hosts.h4]
agents = "3"
"""
        )
        (tmp_path / "scenario.json").write_text(json.dumps(s.to_dict()))
        root = Path(__file__).resolve().parents[1]
        procs = {}
        for i, h in enumerate(hosts):
            with open(tmp_path / f"up-h{i}.log", "wb") as fh:
                procs[i] = h.popen(
                    [sys.executable, "-m", "soundseek", "up", str(plan), "--host", f"h{i}"],
                    stdout=fh,
                    stderr=subprocess.STDOUT,
                    cwd=root,
                )
        expected = run_memory(s)["digest"]
        rcs = {}
        for i, p in procs.items():
            try:
                rcs[i] = p.wait(RUN_TIMEOUT + 30)
            except subprocess.TimeoutExpired:
                rcs[i] = None
        logs = "\n".join(
            f"--- {f.name}\n{f.read_text(errors='replace')[-2000:]}"
            for f in sorted(tmp_path.glob("up-h*.log")) + sorted(tmp_path.glob("out/logs/*.log"))
        )
    assert rcs == {0: 0, 1: 0, 2: 0, 3: 0, 4: 0}, logs
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["agents_reporting"] == [0, 1, 2, 3] and not summary["incomplete"]
    assert summary["digest"] == expected


@pytest.mark.slow  # (tests/test_distributed.py does the same on loopback in the default run)
def test_lost_agent_is_braked_and_a_restarted_one_rejoins(tmp_path):
    """Agent 2's process is killed mid-run: the world brakes it and the others go on; started
    again on its host, it rejoins from the next period and the run completes with all four."""
    s = multi_scenario(duration=60.0)
    with netns.virtual_lan(7) as hosts:
        d = Deployment(hosts, tmp_path, s)
        d.ground_station(hosts[2])
        for a in range(4):
            d.agent(hosts[3 + a], a)
        obs = d.observer(hosts[2], 300)  # t = 3 s of 60
        d.world(hosts[1])
        netns.wait_for_output(obs, "REACHED", timeout=RUN_TIMEOUT)
        victim = d.procs["agent2"]
        os.kill(victim.pid, signal.SIGKILL)  # our own process, by pid
        victim.wait(5.0)
        netns.wait_for_output(obs, "SILENT 2", timeout=10.0)
        d.agent(hosts[5], 2, name="agent2-restarted")
        out = netns.wait_for_output(obs, "BACK 2", timeout=RUN_TIMEOUT)
        summary = d.summary()
        for name in ("world", "agent0", "agent1", "agent2-restarted", "agent3"):
            assert d.wait(name, 15.0) == 0, f"{name} failed:\n{d.all_logs()}"
        world_log = d.log("world")
    left = re.search(r"agent 2 left at t=([0-9.]+) s: braking it", world_log)
    joined = re.search(r"agent 2 joined at t=([0-9.]+) s", world_log)
    assert left and joined, world_log
    left_tick, joined_tick = round(float(left.group(1)) * 100), round(float(joined.group(1)) * 100)
    assert 300 <= left_tick < joined_tick < 6000, out
    assert "missed the deadline" not in world_log, world_log
    assert summary["reason"] == "duration" and summary["sim_time"] == pytest.approx(60.0)
    assert summary["agents_reporting"] == [0, 1, 2, 3] and not summary["incomplete"]
    counts = {k: v["received"] for k, v in summary["messages"].items()}
    assert counts["agent/0/cmd"] == 6000
    # agent 2 drove up to the tick it was lost at, and again from the period after it joined
    assert counts["world/sense/2"] == pytest.approx(left_tick + 6000 - joined_tick, abs=2)

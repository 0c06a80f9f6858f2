"""``soundseek up PLAN.toml``: a run plan started on this machine (real router, real processes),
and the plan's checks (one line, exit status 2)."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from support import child_commands
from support import run_soundseek as _cli  # (helper module beside this file)

from soundseek.core.params import Scenario
from soundseek.runtime.engines.memory import run_memory
from soundseek.runtime.orchestration.plan import PlanError, load_plan, parse_ids
from soundseek.runtime.transport import zconfig

ROOT = Path(__file__).resolve().parents[1]


def _plan(tmp_path, hosts: str, duration: float = 3.0, extra: str = "") -> Path:
    endpoint = zconfig.free_tcp_endpoint()
    text = f"""
run = "plan-test"
router = ["{endpoint}"]
out = "{tmp_path / "out"}"
join_timeout = 60
{extra}
[scenario]
kind = "multi"
[scenario.physics]
control_period_ms = 10
[scenario.multi]
duration = {duration}
{hosts}
"""
    p = tmp_path / "plan.toml"
    p.write_text(text)
    return p


@pytest.mark.slow
def test_up_runs_every_process_here_and_gives_the_memory_digest(tmp_path):
    plan = _plan(
        tmp_path,
        """
[hosts.base]
router = true
world = true
ground_station = true
[hosts.robots]
agents = "0-3"
""",
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "soundseek", "up", str(plan)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    started = {}  # pid -> argv of every process `up` started, as the kernel has it
    try:
        while proc.poll() is None:
            started.update(child_commands(proc.pid))
            time.sleep(0.02)
        _out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    expected = run_memory(Scenario().replace(multi__duration=3.0))["digest"]
    assert summary["digest"] == expected and summary["incomplete"] is False
    assert summary["agents_reporting"] == [0, 1, 2, 3]
    # the agents and the station were started with only --connect, --run (and --id): they
    # fetched the scenario from the world
    by_role = {}
    for argv in started.values():
        if "soundseek" in argv[:-1]:
            role = argv[argv.index("soundseek") + 1]
            by_role.setdefault(role, []).append(argv)
    assert sorted(by_role) == ["agent", "ground-station", "router", "world"], by_role
    agent_ids = sorted(argv[argv.index("--id") + 1] for argv in by_role["agent"])
    assert agent_ids == ["0", "1", "2", "3"]
    for argv in by_role["agent"] + by_role["ground-station"]:
        assert "--connect" in argv and "--run" in argv, argv
        assert not any(w.startswith("--scenario") for w in argv), argv
    assert any(w.startswith("--scenario") for w in by_role["world"][0])  # the world serves it
    for name in ("router", "world", "ground_station", "agent0", "agent3"):
        assert f"started {name} (pid" in err
    assert (tmp_path / "out" / "logs" / "agent2.log").exists()


def test_plan_checks(tmp_path):
    good = """
[hosts.base]
router = true
world = true
ground_station = true
agents = "0-3"
"""
    assert load_plan(_plan(tmp_path, good)).hosts["base"].agents == (0, 1, 2, 3)
    bad = {
        "[hosts.base]\nrouter = true\nworld = true\nground_station = true\nagents = '0-2'\n": (
            "no host runs agent 3"
        ),
        good + "[hosts.other]\nagents = [3]\n": "agent 3 is on two hosts",
        "[hosts.base]\nrouter = true\nground_station = true\nagents = '0-3'\n": (
            "exactly one host must run the world (none does)"
        ),
        good.replace("agents", "robots"): "hosts.base: unknown key 'robots' (known: agents,",
        good + "[hosts.base2]\nrestart = 'always'\n": (
            "hosts.base2.restart must be one of 'never', 'on-failure', got 'always'"
        ),
    }
    for hosts, needle in bad.items():
        with pytest.raises(PlanError, match=re.escape(needle)):
            load_plan(_plan(tmp_path, hosts))
    with pytest.raises(PlanError, match="bad agent range"):
        parse_ids("0-x", "hosts.a")
    assert parse_ids("0-1,3", "h") == (0, 1, 3) and parse_ids([2, "4-5"], "h") == (2, 4, 5)
    r = _cli("up", _plan(tmp_path, good.replace("world = true", "")))
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "exactly one host must run the world" in r.stderr and "Traceback" not in r.stderr
    r = _cli("up", _plan(tmp_path, good), "--host", "nowhere")
    assert r.returncode == 2 and "no host 'nowhere' in the plan (its hosts: base)" in r.stderr


@pytest.mark.slow  # a whole run with a crash and a restart: a minute or more on 2 loaded cores
def test_up_restarts_an_agent_of_an_on_failure_host(tmp_path):
    plan = _plan(
        tmp_path,
        """
[hosts.base]
router = true
world = true
ground_station = true
agents = [0, 2, 3]
[hosts.robot]
agents = [1]
restart = "on-failure"
restart_delay = 0.5
max_restarts = 2
""",
        duration=60.0,
    )
    proc = subprocess.Popen(
        [sys.executable, "-m", "soundseek", "up", str(plan)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        pid = None
        seen = []
        for line in proc.stderr:  # ends when up exits
            seen.append(line)
            m = re.search(r"started agent1 \(pid (\d+)\)", line)
            if m and pid is None:
                pid = int(m.group(1))
            if pid and any("started world" in x for x in seen):
                break
        assert pid, "".join(seen)
        # kill it once the run is under way (a world snapshot past 2 s of sim time)
        from soundseek.core import wire
        from soundseek.runtime.transport.zenoh_bus import ZenohBus

        endpoint = load_plan(plan).router[0]
        watcher = ZenohBus(zconfig.make_config("client", [endpoint], None, None))
        watcher.subscribe(wire.key_world_state("plan-test"))
        deadline = time.monotonic() + 300
        t = 0.0
        while t < 2.0:
            assert time.monotonic() < deadline and proc.poll() is None, "".join(seen)
            d = watcher.recv(0.2)
            if d is not None:
                t = wire.decode(d.payload).t
        watcher.close()
        os.kill(pid, signal.SIGKILL)  # a process this test started (through up), by pid
        out, err = proc.communicate(timeout=400)
    finally:
        if proc.poll() is None:
            proc.kill()
    err = "".join(seen) + err
    # (the line of run --bus zenoh: which agent, how, the sim time the world braked it)
    assert "agent 1 exited with SIGKILL at sim time " in err, err
    assert ": restarting it in 0.5 s (restart 1 of 2)" in err, err
    assert err.count("started agent1 (pid") == 2, err
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["agents_reporting"] == [0, 1, 2, 3], err
    assert proc.returncode == 0 and "complete run 'plan-test'" in out, (out, err)


@pytest.mark.slow  # a whole faulty run through up: a minute or more on 2 loaded cores
def test_up_carries_out_the_faults_files_kill_and_restart(tmp_path):
    from soundseek.core.faults import load_faults

    faults = tmp_path / "faults.toml"
    faults.write_text("[[kill]]\nagent = 1\nat = 2.0\nrestart_after = 1.0\n")
    plan = _plan(
        tmp_path,
        """
[hosts.base]
router = true
world = true
ground_station = true
agents = "0-3"
""",
        duration=6.0,
        extra=f'faults = "{faults}"',
    )
    r = _cli("up", plan, timeout=400)
    assert r.returncode == 0, r.stderr
    assert "agent 1 killed at sim time 2.00 s (the faults file)" in r.stderr
    assert r.stderr.count("started agent1 (pid") == 2, r.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    s = Scenario().replace(multi__duration=6.0)
    expected = run_memory(s, faults=load_faults(faults, 4, 6.0))["digest"]
    assert summary["agents_reporting"] == [0, 1, 2, 3] and not summary["incomplete"]
    assert summary["digest"] == expected

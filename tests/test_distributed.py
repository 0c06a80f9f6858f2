"""The distributed runtime on loopback: world, agents and ground station as separate processes."""

import json
import os
import signal
import subprocess
import sys
import time

import msgpack
import pytest
from support import read_log_strict
from support import run_soundseek as _cli

from soundseek.core import wire
from soundseek.core.bus import PUT
from soundseek.core.params import Scenario, paper_single
from soundseek.runtime.orchestration.group import ProcessGroup
from soundseek.runtime.orchestration.launcher import scenario_args, wait_port
from soundseek.runtime.transport import zconfig
from soundseek.runtime.transport.zenoh_bus import ZenohBus


# (the single-source run in the slow tier: the default tier keeps one run over Zenoh)
@pytest.mark.parametrize("kind", ["multi", pytest.param("single", marks=pytest.mark.slow)])
def test_zenoh_lockstep_equals_memory(tmp_path, kind):
    args = ["--scenario", kind, "--duration", "8" if kind == "multi" else "6", "--seed", "4"]
    z = _cli("run", *args, "--bus", "zenoh", "--out", str(tmp_path / "z"))
    assert z.returncode == 0, z.stderr
    m = _cli("run", *args, "--bus", "memory", "--out", str(tmp_path / "m"))
    assert m.returncode == 0, m.stderr
    sz = json.loads((tmp_path / "z" / "summary.json").read_text())
    sm = json.loads((tmp_path / "m" / "summary.json").read_text())
    assert sz["bus"] == "zenoh" and sm["bus"] == "memory"
    assert sz["digest"] == sm["digest"]
    assert sz["messages_total"]["missed"] == 0 and sz["messages_total"]["rejected"] == 0
    assert (tmp_path / "z" / "run.mcap").stat().st_size > 0
    # the launcher starts the ground station at low priority (--gs-priority default), and with
    # it the station still missed nothing (above)
    gs_log = (tmp_path / "z" / "logs" / "ground_station.log").read_text()
    assert "priority low (nice 19)" in gs_log


class Watcher:
    """An outside Zenoh client following world snapshots: (wall time, sim time, silent ids)."""

    def __init__(self, endpoint: str, run: str) -> None:
        self.bus = ZenohBus(zconfig.make_config("client", [endpoint], None, None))
        self.bus.subscribe(wire.key_world_state(run))
        self.bus.subscribe(wire.key_world_end(run))
        self.states = []
        self.ended = False

    def pump(self, timeout=0.05):
        d = self.bus.recv(timeout)
        while d is not None:
            if d.kind == PUT:
                doc = msgpack.unpackb(d.payload, raw=False)
                if doc["kind"] == "world_state":
                    self.states.append((time.monotonic(), doc["t"], doc["silent"], doc))
                elif doc["kind"] == "world_end":
                    self.ended = True
            d = self.bus.recv(0)

    def wait_sim(self, t, limit=120.0):
        deadline = time.monotonic() + limit
        while not self.states or self.states[-1][1] < t:
            assert time.monotonic() < deadline, f"sim time {t} not reached"
            self.pump()

    def close(self):
        self.bus.close()


def _start_run(tmp_path, s, run):
    out = tmp_path / run
    out.mkdir()
    scen = out / "scenario.json"
    scen.write_text(json.dumps(s.to_dict()))
    endpoint = zconfig.free_tcp_endpoint()
    launch = ProcessGroup(out / "logs")
    launch.start("router", ["router", "--listen", endpoint])
    wait_port(endpoint)
    common = scenario_args(scen, run, endpoint)
    launch.start("ground_station", ["ground-station", *common, "--out", str(out)])
    for a in range(s.n_agents):
        launch.start(f"agent{a}", ["agent", *common, "--id", str(a)])
    return out, endpoint, launch, common


@pytest.mark.slow  # (the default run keeps test_agent_crash's restart: killed, rejoins, map)
def test_killed_agent_is_braked_and_rejoins_with_the_map(tmp_path):
    # a source next to agent 0's start: agent 0 detects early, so there is a map to rejoin with
    s = Scenario(seed=2).replace(
        multi__n_targets=2,
        multi__targets=((27.0, 26.0), (-20.0, 10.0)),
        multi__duration=150.0,
        physics__control_period_ms=100,  # (10 ticks a sim second: the same story, sooner)
    )
    out, endpoint, launch, common = _start_run(tmp_path, s, "killtest")
    watcher = Watcher(endpoint, "killtest")
    try:
        launch.start("world", ["world", *common, "--deadline", "5"])
        watcher.wait_sim(20.0)
        victim = launch.procs["agent2"]
        t_kill = watcher.states[-1][1]
        victim.send_signal(signal.SIGKILL)
        victim.wait()
        deadline = time.monotonic() + 30
        while not any(2 in st[2] for st in watcher.states):
            assert time.monotonic() < deadline, "the world never declared agent 2 silent"
            watcher.pump()
        first_silent = next(st for st in watcher.states if 2 in st[2])
        assert first_silent[1] - t_kill <= 0.5  # braked within 0.5 s of sim time
        # the failsafe brakes it: its speed decays (u = -10 v)
        watcher.wait_sim(first_silent[1] + 1.0)
        v_then = first_silent[3]["vel"][2]
        v_later = [st for st in watcher.states if st[1] >= first_silent[1] + 1.0][0][3]["vel"][2]
        assert (v_later[0] ** 2 + v_later[1] ** 2) <= 1e-3 * max(
            1e-12, v_then[0] ** 2 + v_then[1] ** 2
        ) + 1e-12
        # restart it with the same id: it rejoins and the run completes
        launch.start("agent2", ["agent", *common, "--id", "2"])
        deadline = time.monotonic() + 60
        while not any(st[1] > first_silent[1] and 2 not in st[2] for st in watcher.states):
            assert time.monotonic() < deadline, "agent 2 did not rejoin"
            watcher.pump()
        gs = launch.procs["ground_station"]
        gs.wait(300)
        summary = json.loads((out / "summary.json").read_text())
        assert summary["agents_reporting"] == [0, 1, 2, 3]
        assert summary["detections"], "agent 0 should have detected the nearby source"
        assert summary["replicas_equal"] is True
        assert summary["sim_time"] == pytest.approx(150.0)
    finally:
        watcher.close()
        launch.stop()


def _realtime_run(out, duration: float, speed: float, *extra: str):
    """``soundseek run --clock realtime --speed SPEED`` of a ``duration`` s multi run, watched
    from outside over --listen: (the watcher's (wall, sim, ...) snapshots, summary, scenario)."""
    s = Scenario(seed=1).replace(multi__duration=duration)
    out.mkdir()
    scen = out / "scenario.json"
    scen.write_text(json.dumps(s.to_dict()))
    endpoint = zconfig.free_tcp_endpoint()
    args = ["run", "--scenario-file", scen, "--bus", "zenoh", "--clock", "realtime"]
    args += ["--speed", speed, "--run", "rt", "--listen", endpoint, "--out", out, *extra]
    run = subprocess.Popen(
        [sys.executable, "-m", "soundseek", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    watcher = None
    try:
        wait_port(endpoint, proc=run)
        watcher = Watcher(endpoint, "rt")
        deadline = time.monotonic() + 300  # a hang bound: the pace is asserted apart, if at all
        while not watcher.ended:
            assert run.poll() in (None, 0), run.stderr.read()
            assert time.monotonic() < deadline, "the world's end never came"
            watcher.pump()
        _, err = run.communicate(timeout=300)
        assert run.returncode == 0, err
        return watcher.states, json.loads((out / "summary.json").read_text()), s
    finally:
        if watcher is not None:
            watcher.close()
        if run.poll() is None:
            run.terminate()
            run.wait(30)


@pytest.mark.slow
def test_realtime_clock_runs_the_agents_idle_and_ends_on_time(tmp_path):
    # the user's path: `soundseek run --clock realtime`. At speed 20 the four agents want more
    # than two cores; the launcher starts them at idle priority (and the ground station at low)
    # so the world, the clock, keeps its pace. How well it keeps it depends on the machine and its
    # load: that is the slow test below, not this one
    # (the station at normal priority: at nice 19 on a machine loaded far past its cores it may
    # take longer to come up than the world waits for it, 30 s)
    states, summary, s = _realtime_run(tmp_path / "rt", 10.0, 20, "--gs-priority", "normal")
    sims = [t for _w, t, *_ in states]
    assert sims == sorted(sims) and sims[-1] - sims[0] > 5.0
    assert summary["sim_time"] == pytest.approx(10.0) and summary["reason"] == "duration"
    for a in range(s.n_agents):
        log_text = (tmp_path / "rt" / "logs" / f"agent{a}.log").read_text()
        assert "soundseek agent: priority idle (SCHED_IDLE)" in log_text


#: the bound on the measured sim/wall ratio at --speed 20 (see the test)
PACE_TOLERANCE = 0.005


@pytest.mark.slow
def test_realtime_clock_keeps_its_pace(tmp_path):
    """sim/wall = 20 at --speed 20, over 10 wall seconds watched from outside.

    The ratio is the slope of a least-squares line through the (wall time the watcher got a
    snapshot, its sim time) points: about 2000 snapshots over 10 s, so a delivery jitter of
    tens of milliseconds on each point moves the slope by well under 1 %. The bound, 0.5 %, is
    20 times the worst deviation of five measured runs (about 40 of their standard deviations):
    room for a busier machine than theirs, and still 20 times tighter than the old 10 %. The
    runs and every later measurement of this pace: benchmarks/HISTORY.md, "The realtime world's
    pace".
    """
    states, summary, _s = _realtime_run(tmp_path / "rt", 200.0, 20)
    assert summary["sim_time"] == pytest.approx(200.0)
    ratio = pace(states)
    assert abs(ratio - 20.0) <= PACE_TOLERANCE * 20.0, f"sim/wall ratio {ratio:.3f}"


def pace(states) -> float:
    """The least-squares slope of sim time over the watcher's wall time."""
    w = [x[0] for x in states]
    t = [x[1] for x in states]
    mw, mt = sum(w) / len(w), sum(t) / len(t)
    return sum((a - mw) * (b - mt) for a, b in zip(w, t)) / sum((a - mw) ** 2 for a in w)


@pytest.mark.slow
def test_world_names_missing_agents(tmp_path):
    s = Scenario().replace(multi__duration=5.0)
    out, endpoint, launch, common = _start_run(tmp_path, s, "missing")
    try:
        launch.stop(["agent3"])
        world = launch.start("world", ["world", *common, "--join-timeout", "3"])
        assert world.wait(30) == 4  # EXIT_ABANDONED: it gave up waiting for its members
        assert "agent 3" in launch.tail("world")
    finally:
        launch.stop()


def _descendants(pid):
    kids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as fh:
                ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if ppid == pid:
            kids.append(int(entry))
    return kids


def _stop_all(proc, children) -> None:
    """A launcher that did not end in time is killed, and so are the children it leaves (our
    own processes, by pid; only while they are still soundseek processes), so that a failing
    test never leaves a run going on for minutes behind it."""
    if proc.poll() is None:
        proc.kill()
        proc.wait()
    for pid in children:
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                mine = b"soundseek" in f.read()
            if mine:
                os.kill(pid, signal.SIGKILL)
        except (OSError, ProcessLookupError):
            pass


def _assert_gone(pids) -> None:
    """Every one of ``pids`` has exited (gone, or a zombie awaiting its parent)."""
    for pid in pids:
        assert (
            not os.path.exists(f"/proc/{pid}") or open(f"/proc/{pid}/stat").read().split()[2] == "Z"
        )


def _logged_topics(out) -> set:
    from ground_station.mcap_log import read_messages_tolerant

    return {ch.topic for _s, ch, _m in read_messages_tolerant(out / "run.mcap")}


def _start_long_run(out):
    """``soundseek run --bus zenoh`` with 1000 s of sim time (minutes of wall time), returned once
    it is under way (its log grows), with its child pids."""
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "soundseek",
            "run",
            "--bus",
            "zenoh",
            "--scenario",
            "multi",
            "--duration",
            "1000",
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60
    while not ((out / "run.mcap").exists() and (out / "run.mcap").stat().st_size > 20000):
        if time.monotonic() > deadline:
            _stop_all(proc, _descendants(proc.pid))
            raise AssertionError("the run never started")
        time.sleep(0.1)
    return proc, _descendants(proc.pid)


@pytest.mark.slow
def test_sigterm_stops_every_process_and_leaves_a_readable_log(tmp_path):
    out = tmp_path / "term"
    proc, children = _start_long_run(out)
    try:
        assert len(children) == 7  # router, ground station, 4 agents, world
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=60)
        _assert_gone(children)
    finally:
        _stop_all(proc, children)
    _assert_closed_with_a_partial_summary(out)


def _assert_closed_with_a_partial_summary(out) -> None:
    """The log is a finished MCAP file (mcap's strict readers, every record to the closing
    magic, the summary section) ending in a partial ``/summary`` marked interrupted."""
    _summary, by_topic = read_log_strict(out / "run.mcap")
    assert {"/world/state", "/agent/0/cmd"} <= set(by_topic)
    (partial,) = [json.loads(m.data) for m in by_topic["/summary"]]
    assert partial["interrupted"] is True and partial["incomplete"] is True
    assert 0 < partial["sim_time"] < 1000


@pytest.mark.slow
def test_single_source_leader_loss_stops_the_formation(tmp_path):
    """Losing leader 1 hands coordination to leader 3; with a member's readings missing the
    formation stops and listens (it cannot measure a DoA with three members)."""
    s = paper_single(0.01, 100.0, seed=0, time_limit=20.0).replace(
        physics__control_period_ms=10, single__target=(3.0, 4.0)
    )
    out, endpoint, launch, common = _start_run(tmp_path, s, "lead")
    watcher = Watcher(endpoint, "lead")
    try:
        launch.start("world", ["world", *common])
        watcher.wait_sim(5.0)
        launch.procs["agent0"].send_signal(signal.SIGKILL)
        launch.procs["agent0"].wait()
        watcher.wait_sim(watcher.states[-1][1] + 8.0)
        late = watcher.states[-1][3]
        assert 0 in late["silent"]
        assert late["modes"][2] == 0.0  # leader 3 (id 2) reports the formation listening
        launch.procs["ground_station"].wait(120)
        summary = json.loads((out / "summary.json").read_text())
        assert summary["agents_reporting"] == [1, 2, 3]
    finally:
        watcher.close()
        launch.stop()


@pytest.mark.slow
def test_agent_with_another_scenario_is_refused(tmp_path):
    s = Scenario().replace(multi__duration=5.0)
    out, endpoint, launch, common = _start_run(tmp_path, s, "fp")
    try:
        launch.stop(["agent3"])
        bad = launch.start("agent3x", ["agent", *common, "--id", "3", "--seed", "1"])
        launch.start("world", ["world", *common, "--deadline", "2"])
        assert bad.wait(60) == 3
        assert "scenario differs from the world's" in launch.tail("agent3x")
    finally:
        launch.stop()


@pytest.mark.slow
def test_frozen_agent_is_braked_then_readmitted(tmp_path):
    # (10 ticks a sim second: the same story in a tenth of the ticks)
    s = Scenario(seed=3).replace(multi__duration=20.0, physics__control_period_ms=100)
    out, endpoint, launch, common = _start_run(tmp_path, s, "freeze")
    watcher = Watcher(endpoint, "freeze")
    try:
        launch.start("world", ["world", *common, "--deadline", "1"])
        watcher.wait_sim(5.0)
        frozen = launch.procs["agent1"]
        frozen.send_signal(signal.SIGSTOP)
        t_stop = watcher.states[-1][1]
        deadline = time.monotonic() + 30
        while not any(1 in st[2] for st in watcher.states):
            assert time.monotonic() < deadline, "the world never braked the frozen agent"
            watcher.pump()
        braked_at = next(st[1] for st in watcher.states if 1 in st[2])
        assert braked_at >= t_stop
        frozen.send_signal(signal.SIGCONT)
        deadline = time.monotonic() + 30
        while not any(st[1] > braked_at and 1 not in st[2] for st in watcher.states):
            assert time.monotonic() < deadline, "the agent was not readmitted"
            watcher.pump()
        launch.procs["ground_station"].wait(120)
        summary = json.loads((out / "summary.json").read_text())
        assert summary["agents_reporting"] == [0, 1, 2, 3]
    finally:
        if launch.procs["agent1"].poll() is None:
            launch.procs["agent1"].send_signal(signal.SIGCONT)
        watcher.close()
        launch.stop()


def _run_and_kill(out, role: str):
    """A long run whose child with ``role`` in its command line is SIGKILLed once the run is
    under way; (return code, stderr) once it ended, which must be within 30 s of the kill: so it
    was stopped, not finished."""
    proc, children = _start_long_run(out)
    try:
        victim = [
            pid
            for pid in children
            if role.encode() in open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")
        ]
        assert len(victim) == 1
        os.kill(victim[0], signal.SIGKILL)  # our own child, by its pid
        _out, err = proc.communicate(timeout=30)
        _assert_gone(children)
    finally:
        _stop_all(proc, children)
    return proc.returncode, err


@pytest.mark.slow
def test_a_lost_ground_station_stops_the_run_at_once_and_says_so(tmp_path):
    """The log is the run's output: with the ground station gone before the end, the launcher
    stops every process at once (rather than letting the search go on unlogged) and names what
    happened; what was logged until then stays readable."""
    out = tmp_path / "gslost"
    rc, err = _run_and_kill(out, "ground-station")
    assert rc != 0
    assert "the ground station exited with SIGKILL before the run ended" in err, err
    assert not (out / "summary.json").exists()
    assert {"/world/state", "/agent/0/cmd"} <= _logged_topics(out)


@pytest.mark.slow
def test_a_lost_world_stops_the_run_at_once_and_the_log_is_closed(tmp_path):
    """Without the world the agents would wait for senses forever: the launcher stops them at
    once, and the ground station closes the log with a partial summary."""
    out = tmp_path / "worldlost"
    rc, err = _run_and_kill(out, "world")
    assert rc != 0
    assert "the world process exited with SIGKILL" in err, err
    _assert_closed_with_a_partial_summary(out)

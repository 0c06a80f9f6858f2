"""The supervisor of ``soundseek run --bus zenoh`` and ``soundseek up`` (issue 24): real runs, real
processes, a real router.

Scripted kills and restarts follow the faults file at the world's sim time, announced by the
world as typed control messages: nothing another party publishes can kill or restart a process.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from support import loss_sim_time, run_soundseek, wait_until

from soundseek.core import wire
from soundseek.core.bus import PUT
from soundseek.core.faults import load_faults
from soundseek.core.params import Scenario
from soundseek.runtime.engines.memory import run_memory
from soundseek.runtime.orchestration.launcher import wait_port
from soundseek.runtime.transport import zconfig
from soundseek.runtime.transport.zenoh_bus import ZenohBus

DURATION = 20.0


@pytest.fixture
def procs():
    started = []
    yield started
    for p in started:  # only what this test started, by its Popen
        if p.poll() is None:
            p.terminate()
            try:
                p.communicate(timeout=60)
            except subprocess.TimeoutExpired:
                p.kill()
                p.communicate(timeout=30)


@pytest.mark.slow
def test_forged_world_log_lines_and_controls_kill_nothing(tmp_path, procs):
    """A faults file kills agent 1 at 15 s; from 2 s of sim time on an outsider publishes, on
    the world's keys, log lines "kill agent 1" / "restart agent 1" at the world's current time
    and control messages killing agent 1 at its scheduled tick: agent 1 dies at 15 s, and the
    run's digest is the memory run's."""
    run = "forged"
    s = Scenario(seed=2).replace(multi__duration=DURATION)
    scen = tmp_path / "scenario.json"
    scen.write_text(json.dumps(s.to_dict()))
    faults = tmp_path / "kill.toml"
    faults.write_text("[[kill]]\nagent = 1\nat = 15.0\n")
    endpoint = zconfig.free_tcp_endpoint()
    out = tmp_path / "out"
    proc = subprocess.Popen(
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
            run,
            "--faults",
            str(faults),
            "--listen",
            endpoint,
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    procs.append(proc)
    wait_port(endpoint, timeout=60, proc=proc)
    bus = ZenohBus(zconfig.make_config("client", [endpoint], None, None))
    forged = 0
    try:
        bus.subscribe(wire.key_world_state(run))
        latest = [None]

        def snapshot_past(t: float):
            d = bus.recv(0.05)
            while d is not None:
                if d.kind == PUT:
                    latest[0] = wire.decode_on_key(run, d.key, d.payload)
                d = bus.recv(0)
            assert proc.poll() is None, proc.communicate()
            return latest[0] is not None and latest[0].t >= t

        wait_until(lambda: snapshot_past(2.0), "sim time 2 s", limit=180)
        kill_tick = 1500  # 15 s at the 10 ms period
        seq = 10_000
        while proc.poll() is None:
            snapshot_past(0.0)
            now = latest[0]
            if now is None or now.tick >= kill_tick - 20:
                break  # (the real kill is near: what follows would be no test of forgery)
            for text in ("kill agent 1", "restart agent 1"):
                seq += 1
                bus.publish(
                    wire.key_world_log(run),
                    wire.encode("log", "world", seq, now.t, level=3, text=text),
                )
            seq += 1
            bus.publish(
                wire.key_world_control(run),
                wire.encode(
                    "control",
                    "world",
                    seq,
                    kill_tick * s.physics.steps_per_period * s.physics.ts,
                    tick=kill_tick,
                    kill=[1],
                    restart=[],
                ),
            )
            forged += 3
    finally:
        bus.close()
    _out, err = proc.communicate(timeout=300)
    assert forged >= 30, f"only {forged} forged messages were sent: {err}"
    assert proc.returncode == 0, err
    summary = json.loads((out / "summary.json").read_text())
    expected = run_memory(s, faults=load_faults(faults, s.n_agents, s.end_time))
    assert summary["digest"] == expected["digest"], err
    assert err.count("killed at sim time") == 1, err
    assert "agent 1 killed at sim time 15.00 s (the faults file)" in err, err
    assert summary["agents_reporting"] == [0, 2, 3] and summary["agents_lost"] == []


def _snapshot(s, run: str, tick: int, seq: int, silent=()) -> bytes:
    from soundseek.core import initial

    n = s.n_agents
    return wire.encode(
        "world_state",
        "world",
        seq,
        tick * s.physics.steps_per_period * s.physics.ts,
        tick=tick,
        pos=[[0.0, 0.0]] * n,
        vel=[[0.0, 0.0]] * n,
        modes=[None] * n,
        sources=initial.sources(s).tolist(),
        silent=list(silent),
    )


def test_the_follower_asks_when_an_agent_left_without_waiting_for_the_answer():
    """A snapshot shows agent 2 braked: the follower asks the world when it left (its one sim
    time for that event) in a thread, so the supervisor's loop goes on while the world answers
    (0.3 s here; up to a second when it does not). The loss waits for the answer and then says
    the world's time, not the later snapshot's."""
    import time

    from soundseek.runtime.orchestration.follow import WorldFollower
    from soundseek.runtime.orchestration.supervision import Crashes, RestartPolicy
    from soundseek.runtime.processes.run_description import WorldInfo, key_run_info

    run = "asking"
    s = Scenario(seed=2).replace(multi__duration=DURATION)
    endpoint, stop_router = _router_thread()
    info = WorldInfo(s)

    def slowly(_key):
        time.sleep(0.3)
        return info.payload()

    world = ZenohBus(zconfig.make_config("client", [endpoint], None, None))
    follower = WorldFollower(endpoint, run, s)
    try:
        world.serve(key_run_info(run), slowly)
        sent = [0]

        def snapshot(silent=()):
            sent[0] += 1
            world.publish(
                wire.key_world_state(run), _snapshot(s, run, 10 * sent[0], sent[0], silent)
            )
            time.sleep(0.02)
            follower.pump()
            return follower.view.states > 0

        wait_until(snapshot, "the follower's first snapshot", limit=10)
        seen = follower.view.t
        left = info.lost[2] = round(seen + 0.05, 9)  # (between it and the next snapshot)
        crashes = Crashes(RestartPolicy(), started=time.monotonic())
        noticed = time.monotonic()
        crashes.exited(2, "SIGKILL", noticed)
        world.publish(
            wire.key_world_state(run), _snapshot(s, run, 10 * sent[0] + 10, sent[0] + 1, [2])
        )
        wait_until(lambda: follower.pump() is not None and 2 in follower.view.silent, "braked")
        assert 2 in follower.view.asking  # the pump that saw it did not wait for the answer
        assert crashes.report(follower.view, noticed) == []  # nor does the loss: it waits
        wait_until(lambda: follower.pump() is not None and not follower.view.asking, "answer")
        [line] = crashes.report(follower.view, noticed)
        assert line.startswith(f"agent 2 exited with SIGKILL at sim time {left:.2f} s"), line
        assert follower.view.since[2] == left and follower.view.t > left
    finally:
        follower.close()
        world.close()
        stop_router()


def _router_thread():
    """A Zenoh router in a thread of this process on a free loopback port: (its endpoint, a
    function that stops it)."""
    import threading

    from soundseek.runtime.transport.router import run_router

    endpoint = zconfig.free_tcp_endpoint()
    stop, sessions = threading.Event(), []
    config = zconfig.make_config("router", listen=[endpoint])
    router = threading.Thread(target=run_router, daemon=True, args=(config, stop, sessions.append))
    router.start()
    wait_until(lambda: bool(sessions), "the router", limit=10)

    def stop_router():
        stop.set()
        router.join(timeout=10)
        assert not router.is_alive()

    return endpoint, stop_router


def test_a_loss_told_after_the_station_wrote_its_summary_still_reaches_it(tmp_path):
    """``up`` across hosts: an agent's host tells its loss (and restart) after the station has
    written ``summary.json`` (the agent died after its final state, say). The station's host
    hears the word too, and completes the file with it as the station would have."""
    from soundseek.runtime.orchestration.follow import WorldFollower
    from soundseek.runtime.orchestration.group import ProcessGroup, Supervisor
    from soundseek.runtime.orchestration.supervision import Crashes, RestartPolicy

    run = "late"
    s = Scenario(seed=2).replace(multi__duration=DURATION)
    endpoint, stop_router = _router_thread()
    robots = ZenohBus(zconfig.make_config("client", [endpoint], None, None))
    follower = WorldFollower(endpoint, run, s)
    station = {"scenario": "multi", "seed": 2, "version": "0", "bus": "zenoh", "run": run}
    station |= {"sim_time": 20.0, "tick": 2000, "reason": "duration", "control_period_ms": 10}
    station |= {"digest": "d", "agents_reporting": [0, 1, 2, 3], "incomplete": False}
    station |= {"messages": {}, "messages_total": {}, "wall_time": 9.5}
    (tmp_path / "summary.json").write_text(json.dumps(station))
    group = ProcessGroup(tmp_path / "logs")
    group.procs["ground_station"] = subprocess.Popen([sys.executable, "-c", "pass"])
    group.procs["ground_station"].wait()
    policy = Crashes(RestartPolicy(), 0.0)
    sup = Supervisor(
        group, {}, policy, follower, print, lockstep=True, whole_run=False, out=tmp_path
    )
    try:
        assert sup.summary() == station  # nothing told: the station's file as it is
        event = wire.Restarted(restart=1, after="status 1", wall_time=12.25, sim_time=19.96)
        word = wire.encode(
            "lost",
            2,
            1,
            0.0,
            how="SIGKILL",
            at_wall_time=13.5,
            restarts=1,
            at_sim_time=19.99,
            restart_events=[event],
        )

        def heard() -> bool:
            robots.publish(wire.key_lost(run, 2), word)
            follower.pump()
            return 2 in follower.lost_words

        wait_until(heard, "the robots' word", limit=10)
        done = sup.summary()
        assert done["agents_lost"] == [
            {
                "agent": 2,
                "how": "SIGKILL",
                "at_sim_time": 19.99,
                "at_wall_time": 13.5,
                "restarts": 1,
                "finished": True,
            }
        ]
        [told] = done["restart_events"]
        assert (told["agent"], told["sim_time"], told["rejoined_at_sim_time"]) == (2, 19.96, None)
        assert done["incomplete"] is False and done["digest"] == "d"
        assert json.loads((tmp_path / "summary.json").read_text()) == done
        assert sup.summary() == done  # (told once: the same file again)
    finally:
        follower.close()
        robots.close()
        stop_router()


def test_the_world_announces_kills_as_typed_controls_the_follower_guard_bounds():
    """The world's announcer turns its node's kills into one control message per tick, at the
    faults file's tick; the follower's guard takes a control only within one snapshot period of
    the world's clock (a forgery for the kill's tick, sent early, is refused and changes
    nothing)."""
    from types import SimpleNamespace

    from soundseek.core.faults import parse_faults
    from soundseek.runtime.orchestration.follow import FollowerGuard
    from soundseek.runtime.processes.scripted import KILL, RESTART, Announcer, scripted_schedule

    run = "announce"
    s = Scenario(seed=2).replace(multi__duration=DURATION)
    doc = {"kill": [{"agent": 1, "at": 15.0, "restart_after": 0.05}, {"agent": 2, "at": 15.0}]}
    plan = parse_faults(doc, s.n_agents, s.end_time)
    schedule = scripted_schedule(plan, s)
    assert [(e.action, e.agent, e.tick, e.t) for ev in schedule.values() for e in ev] == [
        (KILL, 1, 1500, 15.0),
        (KILL, 2, 1500, 15.0),
        (RESTART, 1, 1505, 15.05),
    ]
    node = SimpleNamespace(actions=[("kill", 1), ("kill", 2)], tick=1500, time=15.0)
    [(key, payload)] = Announcer(run, s, plan).drain(node)
    assert node.actions == [] and key == wire.key_world_control(run)
    msg = wire.decode_on_key(run, key, payload)
    assert (msg.tick, msg.kill, msg.restart, msg.sender) == (1500, [1, 2], [], "world")
    with pytest.raises(wire.WireError):  # the world's key: no agent may send on it
        wire.decode_on_key(run, key, payload.replace(b"world", b"x" * 5))

    guard = FollowerGuard(s, run)
    state = wire.key_world_state(run)
    guard.admit(state, wire.decode_on_key(run, state, _snapshot(s, run, 200, 20)))
    with pytest.raises(wire.WireError, match="ahead of the world's clock"):
        guard.admit(key, msg)  # 13 s of sim time early
    for tick in range(210, 1500, 10):  # the real snapshots, every 100 ms of sim time
        guard.admit(state, wire.decode_on_key(run, state, _snapshot(s, run, tick, tick // 10)))
    assert guard.admit(key, msg)  # the real one, at its tick (the refusal changed nothing)
    with pytest.raises(wire.WireError, match="replayed or old"):
        guard.admit(key, msg)


# ------------------------------------------------------------------ the router, checked first
def _plan(tmp_path, endpoint: str, extra: str = "", hosts: str = "") -> Path:
    hosts = (
        hosts
        or """
[hosts.base]
router = true
world = true
ground_station = true
agents = "0-3"
"""
    )
    p = tmp_path / "plan.toml"
    p.write_text(
        f"""
run = "router-check"
router = ["{endpoint}"]
out = "{tmp_path / "out"}"
join_timeout = 20
world_timeout = 20
{extra}
[scenario]
kind = "multi"
[scenario.multi]
duration = 2.0
{hosts}
"""
    )
    return p


def _kill_agent_2_past(endpoint: str, t: float, up: subprocess.Popen, *others) -> None:
    """Once run router-check's world is past sim time ``t`` (every ``up`` still running),
    SIGKILL agent 2, a child of ``up``, by its pid."""
    import signal

    from test_agent_crash import _children, _cmdline, _command, _flag

    bus = ZenohBus(zconfig.make_config("client", [endpoint], None, None))
    try:
        bus.subscribe(wire.key_world_state("router-check"))
        latest = [0.0]

        def past() -> bool:
            d = bus.recv(0.05)
            while d is not None:
                if d.kind == PUT:
                    latest[0] = wire.decode_on_key("router-check", d.key, d.payload).t
                d = bus.recv(0)
            assert all(p.poll() is None for p in (up, *others))
            return latest[0] >= t

        wait_until(past, f"sim time {t:g} s", limit=240)
    finally:
        bus.close()
    [pid] = [
        p
        for p in _children(up.pid)
        if _command(_cmdline(p)) == "agent" and _flag(_cmdline(p), "--id") == "2"
    ]
    os.kill(pid, signal.SIGKILL)  # our own grandchild, by its pid


@pytest.mark.parametrize("holder", ["listener", "zenoh router"])
def test_up_with_the_routers_port_taken_starts_nothing_and_names_the_holder(tmp_path, holder):
    """The plan's router port is held by a plain TCP listener, or by another Zenoh router (say a
    robot's ``rmw_zenohd``): ``up`` says so in one line naming the endpoint and what holds it,
    starts nothing and ends non-zero, well within 45 s."""
    import socket
    import time

    import zenoh

    endpoint = zconfig.free_tcp_endpoint()
    host, port = endpoint[len("tcp/") :].rsplit(":", 1)
    held = None
    if holder == "listener":
        held = socket.socket()
        held.bind((host, int(port)))
        held.listen()
    else:
        held = zenoh.open(zconfig.make_config("router", None, [endpoint], None))
    try:
        t0 = time.monotonic()
        r = run_soundseek("up", _plan(tmp_path, endpoint), timeout=120)
        took = time.monotonic() - t0
    finally:
        held.close()
    assert r.returncode == 2, r.stderr
    assert took < 45.0
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, r.stderr
    assert f"the router's endpoint {endpoint} is taken by" in lines[0]
    what = "a listener that does not speak Zenoh" if holder == "listener" else "a Zenoh router"
    assert what in lines[0] and f"pid {os.getpid()}" in lines[0], lines[0]
    assert "started" not in r.stderr and not (tmp_path / "out" / "logs" / "world.log").exists()


@pytest.mark.slow
def test_a_plan_that_uses_someone_elses_router_says_so(tmp_path, procs):
    """``external_router = true``: no host runs a router, ``up`` says whose router it uses; a plan
    that runs one as well is refused."""
    from soundseek.runtime.orchestration.plan import PlanError, load_plan

    endpoint = zconfig.free_tcp_endpoint()
    hosts = """
[hosts.base]
world = true
ground_station = true
agents = "0-3"
"""
    with pytest.raises(PlanError, match="external_router = true"):
        load_plan(_plan(tmp_path, endpoint, "external_router = true"))
    with pytest.raises(PlanError, match="exactly one host must run the router"):
        load_plan(_plan(tmp_path, endpoint, hosts=hosts))
    router = subprocess.Popen(
        [sys.executable, "-m", "soundseek", "router", "--listen", endpoint],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    procs.append(router)
    wait_port(endpoint, timeout=60, proc=router)

    r = run_soundseek(
        "up", _plan(tmp_path, endpoint, "external_router = true", hosts=hosts), timeout=300
    )
    assert r.returncode == 0, r.stderr
    assert f"using the router someone else runs at {endpoint} (router " in r.stderr, r.stderr
    assert "started router" not in r.stderr


@pytest.mark.slow
def test_an_agent_that_cannot_reach_its_router_says_so_within_10_s(procs):
    """``soundseek agent --connect tcp/HOST:PORT`` where nothing listens (the default peer mode
    opens without it): one line naming the endpoint and what to check, within about 10 s of its
    start (15 s here: the start-up itself takes seconds on two loaded cores)."""
    import selectors
    import time

    endpoint = zconfig.free_tcp_endpoint()
    p = subprocess.Popen(
        [sys.executable, "-m", "soundseek", "agent", "--connect", endpoint, "--run", "x"]
        + ["--id", "0"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    procs.append(p)
    t0 = time.monotonic()
    sel = selectors.DefaultSelector()
    sel.register(p.stderr, selectors.EVENT_READ)
    said = []
    while time.monotonic() - t0 < 15.0 and not any("cannot reach" in x for x in said):
        if sel.select(timeout=0.5):
            said.append(p.stderr.readline())
    took = time.monotonic() - t0
    p.kill()  # (our own child, by its Popen: it would wait for the world 120 s)
    line = next((x for x in said if "cannot reach" in x), None)
    assert line is not None, said
    assert took < 15.0 and f"cannot reach {endpoint}" in line and "check that the router" in line


@pytest.mark.slow
def test_kill_9_of_an_agent_under_up_is_what_it_is_under_run(tmp_path, procs):
    """An agent SIGKILLed by its pid mid-run: ``up`` ends with status 3 and fills
    ``agents_lost`` as ``run --bus zenoh`` does (tests/test_agent_crash.py asserts the same of
    ``run``), with one line saying which agent, how and at what sim time."""
    endpoint = zconfig.free_tcp_endpoint()
    plan = _plan(tmp_path, endpoint).read_text().replace("duration = 2.0", "duration = 30.0")
    (tmp_path / "plan.toml").write_text(plan)
    up = subprocess.Popen(
        [sys.executable, "-m", "soundseek", "up", str(tmp_path / "plan.toml")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    procs.append(up)
    wait_port(endpoint, timeout=60, proc=up)
    _kill_agent_2_past(endpoint, 10.0, up)
    _out, err = up.communicate(timeout=300)
    assert up.returncode == 3, err
    assert "agent 2 exited with SIGKILL at sim time" in err, err
    assert "the world brakes it and the run goes on without it" in err
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["incomplete"] is True and summary["agents_reporting"] == [0, 1, 3]
    [lost] = summary["agents_lost"]
    assert lost["agent"] == 2 and lost["how"] == "SIGKILL" and lost["restarts"] == 0
    assert lost["finished"] is False and 10.0 <= lost["at_sim_time"] <= 15.0
    assert lost["at_sim_time"] == round(lost["at_sim_time"], 2)  # on the tick grid, no noise
    loss_sim_time(err, summary, 2)  # one sim time for the event: the line, lost, missing
    assert summary["restart_events"] == []
    assert summary["restart_policy"] == {"restart": "never", "delay": 1.0, "max_restarts": 3}


def _two_hosts_kill_agent_2(tmp_path, procs, duration: float, robots_extra: str = "") -> tuple:
    """``up --host base`` (router, world, station) and ``up --host robots`` (the agents, with
    ``robots_extra`` in their host's table) on loopback; agent 2 SIGKILLed on the robots' host
    past sim time 10 s. (robots' status, its stderr, base's status, its stderr, the summary)."""
    endpoint = zconfig.free_tcp_endpoint()
    hosts = f"""
[hosts.base]
router = true
world = true
ground_station = true
[hosts.robots]
agents = "0-3"
{robots_extra}
"""
    plan = _plan(tmp_path, endpoint, hosts=hosts).read_text()
    (tmp_path / "plan.toml").write_text(plan.replace("duration = 2.0", f"duration = {duration}"))

    def up(host: str) -> subprocess.Popen:
        p = subprocess.Popen(
            [sys.executable, "-m", "soundseek", "up", str(tmp_path / "plan.toml"), "--host", host],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        procs.append(p)
        return p

    base = up("base")
    wait_port(endpoint, timeout=60, proc=base)
    robots = up("robots")
    _kill_agent_2_past(endpoint, 10.0, robots, base)
    _out, robots_err = robots.communicate(timeout=300)
    _out, base_err = base.communicate(timeout=300)
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    return robots.returncode, robots_err, base.returncode, base_err, summary


@pytest.mark.slow
def test_kill_9_of_an_agent_on_another_host_reaches_the_stations_summary(tmp_path, procs):
    """Two hosts on loopback (``up --host base``: router, world, station; ``up --host
    robots``: the agents): agent 2 SIGKILLed on the robots' host gives both hosts status 3 and
    the station's ``summary.json`` the same ``agents_lost`` entry as ``run`` would, told by the
    robots' supervisor; one sim time for the event on both hosts."""
    robots_rc, robots_err, base_rc, base_err, summary = _two_hosts_kill_agent_2(
        tmp_path, procs, 30.0
    )
    assert robots_rc == 3, robots_err
    assert base_rc == 3, base_err
    assert summary["incomplete"] is True and summary["agents_reporting"] == [0, 1, 3]
    [lost] = summary["agents_lost"]
    assert lost["agent"] == 2 and lost["how"] == "SIGKILL" and lost["restarts"] == 0
    assert lost["finished"] is False and 10.0 <= lost["at_sim_time"] <= 15.0
    loss_sim_time(robots_err, summary, 2)  # the robots' line, agents_lost, agents_missing
    counts = summary["messages"]["agent/2/lost"]
    assert counts["received"] == 1 and counts["rejected"] == 0


@pytest.mark.slow
def test_a_restart_on_another_host_reaches_the_stations_summary(tmp_path, procs):
    """As above, with the robots' host restarting its agents (``restart = "on-failure"``):
    agent 2 comes back, both hosts end 0, and the station's ``summary.json`` has the restart
    event its host's supervisor told it, as ``run`` writes one (after the kill, rejoined)."""
    robots_rc, robots_err, base_rc, base_err, summary = _two_hosts_kill_agent_2(
        tmp_path, procs, 40.0, 'restart = "on-failure"\nrestart_delay = 0.5'
    )
    assert robots_rc == 0, robots_err
    assert base_rc == 0, base_err
    assert "agent 2 rejoined at sim time" in robots_err, robots_err
    assert summary["incomplete"] is False and summary["agents_reporting"] == [0, 1, 2, 3]
    [lost] = summary["agents_lost"]
    assert lost["agent"] == 2 and lost["restarts"] == 1 and lost["finished"] is True
    [event] = summary["restart_events"]
    assert event["agent"] == 2 and event["restart"] == 1 and event["after"] == "SIGKILL"
    assert event["wall_time"] > lost["at_wall_time"]
    assert lost["at_sim_time"] <= event["sim_time"] <= event["rejoined_at_sim_time"] < 40.0
    said = f"agent 2 rejoined at sim time {event['rejoined_at_sim_time']:.2f} s"
    assert said in robots_err, robots_err  # one sim time for the rejoin too
    assert summary["messages"]["agent/2/lost"]["rejected"] == 0


@pytest.mark.slow
def test_ctrl_c_ends_a_zenoh_run_with_130_and_says_what_was_kept(tmp_path, procs):
    """SIGINT to ``run --bus zenoh`` mid-run: status 130, every process stopped, and one line
    naming what was kept (run.mcap with its interrupted /summary), no unrelated log line."""
    import signal

    from test_agent_crash import _children

    s = Scenario(seed=2).replace(multi__duration=300.0)
    scen = tmp_path / "scenario.json"
    scen.write_text(json.dumps(s.to_dict()))
    endpoint = zconfig.free_tcp_endpoint()
    out = tmp_path / "out"
    run = subprocess.Popen(
        [sys.executable, "-m", "soundseek", "run", "--scenario-file", str(scen), "--bus"]
        + ["zenoh", "--run", "ctrlc", "--listen", endpoint, "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    procs.append(run)
    wait_port(endpoint, timeout=60, proc=run)
    bus = ZenohBus(zconfig.make_config("client", [endpoint], None, None))
    try:
        bus.subscribe(wire.key_world_state("ctrlc"))
        got = []

        def past(t: float) -> bool:
            d = bus.recv(0.05)
            while d is not None:
                if d.kind == PUT:
                    got.append(wire.decode_on_key("ctrlc", d.key, d.payload).t)
                d = bus.recv(0)
            assert run.poll() is None, run.communicate()
            return bool(got) and got[-1] >= t

        wait_until(lambda: past(2.0), "sim time 2 s", limit=240)
    finally:
        bus.close()
    kids = _children(run.pid)
    run.send_signal(signal.SIGINT)
    _out, err = run.communicate(timeout=120)
    assert run.returncode == 130, err
    last = err.strip().splitlines()[-1]
    assert "interrupted: every process stopped; kept: " in last, err
    assert str(out / "run.mcap") in last and "priority" not in last
    assert not (out / "summary.json").exists()
    assert all(not os.path.exists(f"/proc/{k}") for k in kids)


@pytest.mark.slow
def test_up_relays_whom_the_world_waits_for_and_why_it_gave_up(tmp_path):
    """``up --host base`` of a plan whose agents' host never comes: the world's waiting lines
    and its giving up reach ``up``'s terminal (not only logs/world.log); status 4."""
    endpoint = zconfig.free_tcp_endpoint()
    hosts = """
[hosts.base]
router = true
world = true
ground_station = true
[hosts.robots]
agents = "0-3"
"""
    plan = _plan(tmp_path, endpoint, hosts=hosts).read_text()
    (tmp_path / "plan.toml").write_text(plan.replace("join_timeout = 20", "join_timeout = 8"))
    r = run_soundseek("up", tmp_path / "plan.toml", "--host", "base", timeout=300)
    assert r.returncode == 4, r.stderr
    assert "soundseek world: waiting for agent 0, agent 1, agent 2, agent 3 (" in r.stderr
    assert "soundseek world: gave up after 8 s waiting for agent 0" in r.stderr, r.stderr
    # its end says the run was abandoned, and why (not "digest None")
    assert "run 'router-check' abandoned: the world gave up after 8 s waiting for" in r.stdout
    assert "digest None" not in r.stdout + r.stderr


def test_a_station_whose_world_never_comes_leaves_no_empty_out(tmp_path):
    """A ground station that gives up waiting for its world (exit 4) removes the ``--out`` it
    made for the run (an existing one it keeps: ``rmdir`` removes only an empty directory, and
    only one this process made)."""
    endpoint = zconfig.free_tcp_endpoint()  # nobody listens there
    made = tmp_path / "new" / "out"
    r = run_soundseek(
        "ground-station", "--connect", endpoint, "--run", "nobody", "--out", str(made),
        "--world-timeout", "2", timeout=120,
    )  # fmt: skip
    assert r.returncode == 4, r.stderr
    assert "gave up after 2 s waiting for the world of run 'nobody'" in r.stderr, r.stderr
    assert not made.exists() and made.parent.exists()

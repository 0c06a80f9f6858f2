"""``soundseek status``: against a live run (a real, secured ``soundseek run --bus zenoh``, its
router reachable on a loopback TLS endpoint); it lists the run, its processes, the world's time and each
agent's mode, publishes nothing, and exits."""

import re
import signal
import subprocess
import sys
import time

import pytest
import zenoh
from support import run_soundseek as _cli  # (helper module beside this file)

from soundseek.core import wire
from soundseek.runtime.transport import secure, zconfig
from soundseek.runtime.transport.zenoh_bus import ZenohBus


@pytest.mark.slow
def test_status_of_a_live_run(tmp_path):
    # a secured run (mutual TLS, the router's access control): status connects as `tool`
    endpoint = zconfig.free_tcp_endpoint(protocol="tls")
    certs = tmp_path / "out" / "secure"  # where `run --secure` makes the run's certificates
    run = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "soundseek",
            "run",
            "--bus",
            "zenoh",
            "--run",
            "st",
            "--duration",
            "300",
            "--secure",
            "--listen",
            endpoint,
            "--out",
            str(tmp_path / "out"),
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        watcher = None
        deadline = time.monotonic() + 120
        while watcher is None:  # the router listens on the endpoint once it is up
            assert run.poll() is None and time.monotonic() < deadline
            if not (certs / "tool.pem").exists():
                time.sleep(0.5)
                continue
            try:
                tls = secure.tls_files(certs, "tool")
                watcher = ZenohBus(zconfig.make_config("client", [endpoint], tls=tls))
            except zenoh.ZError:  # the router is not listening yet
                time.sleep(0.5)
        watcher.subscribe(wire.key_world_state("st"))
        while watcher.recv(0.2) is None:  # the run is under way
            assert run.poll() is None and time.monotonic() < deadline
        # every run on the router (one), then the run by name
        for args in ([], ["--run", "st"]):
            r = _cli("status", "--connect", endpoint, "--certs", str(certs), *args)
            assert r.returncode == 0, r.stderr
            out = r.stdout
            assert "run st: alive: world, ground station, 4 agents" in out, out
            m = re.search(r"world: running, tick (\d+), sim time ([0-9.]+) s of 300.00 s", out)
            assert m and int(m.group(1)) > 0, out
            for a in range(4):
                assert re.search(
                    rf"agent {a}: alive, (listening|moving), last status [0-9.]+ s ago", out
                ), out
            # one snapshot: the world, asked last, is not behind any status heard (lockstep)
            heard = [float(x) for x in re.findall(r"\(sim time ([0-9.]+) s\)", out)]
            assert len(heard) == 4 and float(m.group(2)) >= max(heard), out
        # a run that is not there
        r = _cli("status", "--connect", endpoint, "--certs", str(certs), "--run", "nothere")
        assert r.returncode == 1 and "run nothere: alive: 0 agents" in r.stdout
        assert "world: no answer" in r.stdout
        # without a certificate the secured router is not reachable: one line, not a traceback
        r = _cli("status", "--connect", endpoint, "--run", "st")
        assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr
        assert len(r.stderr.strip().splitlines()) == 1, r.stderr
        watcher.close()
    finally:
        run.send_signal(signal.SIGTERM)  # our own process, by pid
        run.wait(60)


def test_status_of_an_unreachable_router_is_one_line():
    r = _cli("status", "--connect", zconfig.free_tcp_endpoint())
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "cannot reach the router at tcp/127.0.0.1:" in r.stderr
    assert "Traceback" not in r.stderr
    r = _cli("status", "--connect", "tcp/127.0.0.1:1", "--run", "a/b")
    assert r.returncode == 2 and "bad run name" in r.stderr


@pytest.mark.slow
def test_status_piped_to_a_reader_that_leaves_is_not_a_traceback(tmp_path):
    """``soundseek status … | head -1``: the reader has closed the pipe before status prints
    (a real router with no run on it: status prints one line, to a pipe nobody reads)."""
    import os

    from soundseek.runtime.orchestration.group import ProcessGroup
    from soundseek.runtime.orchestration.launcher import wait_port

    endpoint = zconfig.free_tcp_endpoint()
    launch = ProcessGroup(tmp_path / "logs")
    r_fd, w_fd = os.pipe()
    os.close(r_fd)  # a reader that has already gone
    try:
        wait_port(endpoint, proc=launch.start("router", ["router", "--listen", endpoint]))
        p = subprocess.run(
            [sys.executable, "-m", "soundseek", "status", "--connect", endpoint],
            stdout=w_fd,
            stderr=subprocess.PIPE,
            text=True,
            timeout=60,
        )
    finally:
        os.close(w_fd)
        launch.stop()
    assert p.returncode == 1 and "Traceback" not in p.stderr, p.stderr


def test_survey_asks_again_while_the_router_has_not_answered():
    """A just-opened session on a loaded machine: the first liveliness query and the first
    run-description query find nobody; survey asks again (within its patience) and reports the
    run, instead of "no soundseek run" (seen under a busy neighbour)."""
    from soundseek.core.params import Scenario
    from soundseek.runtime.processes import run_description, status

    info = run_description.WorldInfo(Scenario(), None, clock="lockstep", speed=1.0)

    class Late:
        """Answers only from its third question of each kind on."""

        def __init__(self):
            self.asked = {"alive": 0, "info": 0}

        def alive_now(self, keyexpr, timeout=5.0):
            self.asked["alive"] += 1
            return [] if self.asked["alive"] < 3 else ["soundseek/late/alive/world/0/1"]

        def query(self, keyexpr, timeout=1.0):
            self.asked["info"] += 1
            return [] if self.asked["info"] < 3 else [(keyexpr, info.payload(keyexpr))]

        def watch_alive(self, keyexpr):
            pass

        def subscribe(self, keyexpr):
            pass

        def recv(self, timeout=None):
            time.sleep(timeout or 0)

    bus = Late()
    runs = status.survey(bus, None, listen=0.1)
    assert bus.asked == {"alive": 3, "info": 3}
    assert list(runs) == ["late"] and runs["late"].alive("world")
    assert runs["late"].info is not None and runs["late"].info["state"] == "joining"


def test_the_snapshot_is_one_moment_a_world_that_answers_is_alive():
    """While the world runs, its tick and sim time are asked after the agents' statuses are
    heard, so they are no older than any of them (status showed the world's sim time 3 s behind
    the agents'); and a world that answered is listed alive even when its liveliness token has
    not reached the survey ("alive: ground station, 0 agents" above "world: joining")."""
    from types import SimpleNamespace

    from soundseek.core.bus import PUT, Delivery
    from soundseek.core.params import Scenario
    from soundseek.runtime.processes import run_description, status

    node = SimpleNamespace(tick=0, time=0.0, live=[0], modes=[0.0])
    info = run_description.WorldInfo(Scenario(), None, node=node)

    class Running:
        """A run whose world advances a period each time the survey reads its inbox; agent 0
        sends a status each period."""

        def alive_now(self, keyexpr, timeout=5.0):
            return ["soundseek/r/alive/gs/0/7", "soundseek/r/alive/agent/0/8"]  # no world token

        def query(self, keyexpr, timeout=1.0):
            return [(keyexpr, info.payload(keyexpr))]

        def watch_alive(self, keyexpr):
            pass

        def subscribe(self, keyexpr):
            pass

        def recv(self, timeout=None):
            time.sleep(min(timeout or 0, 0.01))
            node.tick += 10
            node.time = node.tick / 100
            fields = dict(mode=0.0, mu_s=0.0, P=1.0, K=0.0, mu_theta=0.0, switches=0)
            payload = wire.encode(
                "status", 0, node.tick, node.time, tick=node.tick, role="explorer",
                detections=0, p=(0.0, 0.0), **fields,
            )  # fmt: skip
            return Delivery(PUT, wire.key_status("r", 0), payload)

    runs = status.survey(Running(), "r", listen=0.3)
    heard = [msg.t for _wall, msg in runs["r"].statuses.values()]
    assert heard and runs["r"].info["sim_time"] >= max(heard) > 0
    lines = status.report(runs, "tcp/127.0.0.1:7447")
    assert lines[0] == "run r: alive: world, ground station, 1 agent", lines
    assert lines[1].startswith("  world: joining, tick "), lines

"""No silent hang (runtime.processes.watchdog): a process whose loop stops coming back to its bus says so
and ends with status 1; one whose loop keeps coming back is left alone.

Each case is a real Python process running :class:`Watchdog` around a loop of its own: the
loop counts its returns as ``ZenohBus.recv`` does, then stops coming back the way the realtime
world once did (a wait on a lock that nobody releases: the GIL is free), or while holding the
GIL (a regular expression that backtracks for ever: the watchdog's thread cannot run, and
faulthandler's timer ends the process)."""

from __future__ import annotations

import re
import subprocess
import sys
import textwrap

import pytest

from soundseek.runtime.processes import exits, run_description, watchdog
from soundseek.runtime.transport import zconfig

SCRIPT = """
import re, threading, time
from soundseek.runtime.processes.watchdog import Watchdog

beats = [0]
with Watchdog("agent 7", lambda: beats[0], stall_s=1.0, backstop_s=1.0):
    t_end = time.monotonic() + {loop_s}
    while time.monotonic() < t_end:  # a loop that comes back to its bus every 10 ms
        beats[0] += 1
        time.sleep(0.01)
    {then}
time.sleep(2.5)  # (after the loop: the watchdog is disarmed; its bounds are 1 + 1 s)
print("done", flush=True)
"""
#: where the stuck loop is, as a stack names it
STUCK_AT = f'File "<string>", line {SCRIPT.splitlines().index("    {then}") + 1} in <module>'


def _run(then: str, loop_s: float = 1.5) -> subprocess.CompletedProcess:
    code = textwrap.dedent(SCRIPT).format(loop_s=loop_s, then=then)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)


def test_a_loop_stuck_on_a_lock_is_said_and_ends_the_process_with_status_1():
    p = _run("lock = threading.Lock(); lock.acquire(); lock.acquire()")
    assert p.returncode == exits.EXIT_FAILED, p
    assert "done" not in p.stdout
    first = p.stderr.splitlines()[0]
    assert re.fullmatch(
        r"soundseek agent 7: no progress for [12] s \(its loop has not come back to its bus\): "
        r"ending with status 1; every thread's stack follows",
        first,
    ), p.stderr
    # the stacks: the main thread waits in the lock's acquire, on the script's line
    assert "Current thread" in p.stderr or "Thread 0x" in p.stderr, p.stderr
    assert STUCK_AT in p.stderr, p.stderr


@pytest.mark.slow
def test_a_loop_that_holds_the_gil_is_ended_by_faulthandlers_timer():
    p = _run("re.match(r'(a+)+$', 'a' * 64 + 'b')  # (backtracks for ever, holding the GIL)")
    assert p.returncode == 1, p
    assert "done" not in p.stdout
    assert "Timeout (0:00:02)!" in p.stderr, p.stderr
    assert STUCK_AT in p.stderr, p.stderr


def test_a_loop_that_keeps_coming_back_is_left_alone():
    """Two and a half times the stall bound of a loop that comes back every 10 ms, then 2.5 s of
    no loop at all after the block: the watchdog and faulthandler's timer are both disarmed."""
    p = _run("pass", loop_s=2.5)
    assert p.returncode == 0 and p.stdout == "done\n", p
    assert p.stderr == "", p.stderr


def test_the_stall_bound_is_set_by_the_environment(monkeypatch, capsys):
    monkeypatch.setenv(watchdog.STALL_ENV, "12.5")
    assert (
        run_description.seconds_from_env(watchdog.STALL_ENV, 60.0, "ending a stuck process after")
        == 12.5
    )
    monkeypatch.setenv(watchdog.STALL_ENV, "soon")
    assert (
        run_description.seconds_from_env(watchdog.STALL_ENV, 60.0, "ending a stuck process after")
        == 60.0
    )
    assert capsys.readouterr().err == (
        "soundseek: SOUNDSEEK_STALL_S='soon' is not a positive number of seconds: ending a stuck "
        "process after 60 s\n"
    )


#: a real ``soundseek agent`` process (the command line's whole path), whose bus stops
#: returning at its 30th ``recv`` of the loop: a wait on a lock nobody releases, as the realtime
#: world's ``SimpleQueue.get`` once did
AGENT = """
import sys, threading
from soundseek.runtime.transport.zenoh_bus import ZenohBus
from soundseek.app.cli import main

plain = ZenohBus.recv
stuck = threading.Lock()

def recv(self, timeout=None):
    if self.beats >= 30:
        stuck.acquire(); stuck.acquire()
    return plain(self, timeout)

ZenohBus.recv = recv
sys.exit(main(sys.argv[1:]))
"""


def test_a_real_agent_whose_bus_stops_returning_ends_with_status_1(tmp_path):
    """The agent's loop (given its scenario, it waits for the world by ``recv`` with a timeout)
    runs inside the watchdog: the stuck bus ends the process in about the stall bound, with
    the line and the stacks; the world's absence alone would have kept it 120 s."""
    import os

    env = dict(os.environ, **{watchdog.STALL_ENV: "2"})
    args = ["agent", "--id", "0", "--run", "wd", "--duration", "5", "--listen"]
    args += [zconfig.free_tcp_endpoint()]
    p = subprocess.run(
        [sys.executable, "-c", AGENT, *args], capture_output=True, text=True, timeout=120, env=env
    )
    assert p.returncode == exits.EXIT_FAILED, p
    said = [line for line in p.stderr.splitlines() if "no progress" in line]
    assert len(said) == 1 and said[0].startswith("soundseek agent 0: no progress for "), p.stderr
    assert "in recv" in p.stderr, p.stderr  # the stack shows where it is stuck

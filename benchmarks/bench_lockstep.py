"""Speed of the distributed lockstep (``soundseek run --bus zenoh``) against the Zenoh floor.

    python benchmarks/bench_lockstep.py [--quick] [--configs 4:10,4:1,16:10,32:10,single:4:10]
                                        [--repeats R] [--rounds 2000] [--ticks 2000] [--repo DIR]
                                        [--parts floor,lockstep,variants,trace,profile,model]
                                        [--cpus 0,1] [--json out.json] [--keep]

In one run it

1. builds, for every configuration (N agents, control period), the real steady-state ``sense``
   and ``cmd`` payloads (an in-process world and N agents run for a few ticks), so the floor
   moves the same bytes as the run;
2. (floor) measures the **fan-out round-trip floor**: one publisher process puts the sense
   payload on each of N keys, N responder processes reply at once with the cmd payload (no
   decoding, no work: callback -> queue -> main thread -> put, the pattern of ``ZenohBus``), the
   publisher waits for all N replies; median period of ``--rounds`` back-to-back rounds after 100
   warm-up rounds (the publisher starts once it has seen every responder's liveliness token).
   Topologies: ``router`` (clients of a Python router on loopback, as ``run --bus zenoh``) and
   ``peer`` (responders connect straight to the publisher); for the first configuration, with
   ``variants``, also ``router+gs`` (plus a passive subscriber of ``**``: the ground station's
   transport load), ``router-ll``/``peer-ll`` (``transport/unicast/lowlatency``, QoS off) and
   ``router-fifo``/``peer-ll-fifo`` (FIFO-channel handlers read by the main thread) and
   ``router-batch`` (the N senses of a round in one put that every responder takes: what
   batching the world's senses per period would give; measured no faster than ``router``);
3. (lockstep) runs the **soundseek lockstep** right after its floor, as the launcher does:
   router, ground station, N agents and the world as ``python -m soundseek`` processes,
   clients of the router on a free loopback port, multicast off; the world waits for everyone's
   liveliness token before tick 0. The world runs in a thin wrapper that timestamps every tick
   (``WorldNode._advance`` of this run, not of the CLI's in-memory warm-up); the period is taken
   over the ticks after the first 10 %, so start-up is excluded. The CPU time of every process is
   sampled from ``/proc`` and reported over the same window, as cores used and as CPU µs per
   tick (the number that depends least on what else runs on the machine);
4. (variants, first configuration) the same lockstep with flags only, no code change: peer
   mode (the router kept as rendezvous), lowlatency transport (a json5 ``--config`` for every
   process), both, the ground station at normal priority and at ``SCHED_IDLE`` (it runs at
   nice 19 otherwise, as ``run --bus zenoh`` starts it), and no ground station
   (``world --no-wait-gs``); a variant that fails (e.g. a start-up that never completes) is
   reported and the others still run;
5. (trace, first configuration) world and agents timestamp every Zenoh callback delivery, every
   ``recv`` return and every put; the report gives the median of each stage of a tick along the
   chain of the agent whose command came last;
6. (profile, first configuration) cProfile of the world, agent 0 and the ground station while
   they are in the lockstep: top functions by own time, cumulative µs per tick of the stages;
7. (model, with floor; first configuration, every repeat) the **work model**: the router floor
   with a passive subscriber of everything (the ground station's transport) in which the
   publisher burns, before each round, the CPU time the world's tick costs in one warm process,
   and every responder, before each reply, what agent 0's tick costs so (both measured in this
   run by replaying a captured in-memory run through the nodes' own receive path,
   :func:`inprocess_costs`). It estimates what the lockstep would take if running as separate
   processes cost the nodes nothing beyond their in-process work, to compare with the goal. Not
   a strict bound: on this VM a process that spins wakes faster than one that idles, and once
   the model came out below its own floor;
8. prints the table ``scenario, N, period, floor, lockstep, ratio, sim/wall`` (goal: ratio <= 1.5
   at N = 4), the CPU table, the memory table (VmRSS / VmHWM of every process, sampled from
   ``/proc/<pid>/status`` about once a second) and the rest.

A configuration is ``N:PERIOD_MS`` (multi-source, N explorers), ``multi:N:PERIOD_MS`` or
``single:4:PERIOD_MS`` (the single-source formation of four). ``--repeats R`` measures every
configuration's floor and lockstep R times, adjacent, and reports medians.

``--repo DIR`` runs the lockstep processes from another soundseek tree (e.g. a patched copy under
/tmp) to measure a change before making it; the floor does not depend on it. All endpoints are
``tcp/127.0.0.1:<free port>``, multicast scouting is off, every process is started and stopped by
this script by pid. ``--cpus 0`` (or ``0,1``…) runs this script and everything it starts on
those cores only. ``--quick`` is a smoke test (N = 4, 10 ms, 300 rounds and ticks, floor and
lockstep only). The machine may be shared: the load average is printed with every measurement.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import pstats
import queue
import signal
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

from common import LiveWatcher, free_port, inboxes, loadavg, replay  # noqa: E402

#: the ground station's priority in ``soundseek run --bus zenoh`` (its ``--gs-priority`` default)
GS_PRIORITY = "low"


def _sched_idle() -> None:
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))


_PRIORITY_SETTERS = {"normal": None, "low": lambda: os.nice(19), "idle": _sched_idle}
GOAL = 1.5
CLK_TCK = os.sysconf("SC_CLK_TCK")
DEFAULT_CONFIGS = "4:10,4:1,16:10,32:10"
PFX = "bench"


# ====================================================================== helpers
def free_endpoint() -> str:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


def wait_port(endpoint: str, timeout: float = 20.0) -> None:
    """Wait until the router accepts TCP connections (polls a connect, as the launcher does)."""
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    deadline = time.monotonic() + timeout
    while True:
        try:
            with socket.create_connection((host, int(port)), timeout=0.2):
                return
        except OSError:
            if time.monotonic() > deadline:
                raise TimeoutError(f"nothing listens on {endpoint}")
            time.sleep(0.01)


def cpu_seconds(pid: int):
    """utime + stime of a live process [s], None once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / CLK_TCK
    except (OSError, IndexError, ValueError):
        return None


def memory_kb(pid: int) -> dict:
    """VmRSS and VmHWM [kB] of a live process (empty once it is gone)."""
    out = {}
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith(("VmRSS:", "VmHWM:")):
                    name, value = line.split(":", 1)
                    out[name] = int(value.split()[0])
    except (OSError, ValueError):
        return {}
    return out


def memory_groups(memory: dict) -> dict:
    """Per role: VmRSS (max sampled) and VmHWM [kB]; agents: the median, max and sum over them."""
    groups: dict = {}
    agents = [m for name, m in memory.items() if name.startswith("agent")]
    for name, m in memory.items():
        if not name.startswith("agent"):
            groups[name] = dict(m)
    if agents:
        groups["agent"] = {
            "rss_kb": statistics.median(m["rss_kb"] for m in agents),
            "hwm_kb": statistics.median(m["hwm_kb"] for m in agents),
            "rss_max_kb": max(m["rss_kb"] for m in agents),
            "rss_sum_kb": sum(m["rss_kb"] for m in agents),
            "count": len(agents),
        }
    groups["total_rss_kb"] = sum(m["rss_kb"] for m in memory.values())
    return groups


def tree_state(repo: Path) -> str:
    """The commit and the locally modified files of the measured tree (read-only git calls)."""
    try:
        head = subprocess.run(
            ["git", "-C", str(repo), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
        # --no-optional-locks: status must not even refresh the index
        dirty = subprocess.run(
            [
                "git",
                "--no-optional-locks",
                "-C",
                str(repo),
                "status",
                "--short",
                "--untracked-files=no",
            ],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.split("\n")
        dirty = [line.split()[-1] for line in dirty if line.strip()]
        return f"{head or 'not a git tree'}" + (f" + modified {', '.join(dirty)}" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


class Procs:
    """Processes started by this script, stopped by pid only; CPU sampled from /proc."""

    def __init__(self, logdir: Path, env: dict, cwd: Path) -> None:
        self.logdir = logdir
        self.env = env
        self.cwd = cwd
        self.procs: dict = {}
        self.samples: list = []  # (monotonic, {name: cpu_s})
        self.memory: dict = {}  # name -> {"rss_kb": max VmRSS sampled, "hwm_kb": last VmHWM}

    def start(self, name: str, argv: list, priority: str = "normal") -> subprocess.Popen:
        """Start ``python argv``; ``priority`` low = nice 19, idle = SCHED_IDLE (what the
        launcher's ``--gs-priority`` does, applied here from outside so that any tree runs so)."""
        fh = open(self.logdir / f"{name}.log", "wb")
        p = subprocess.Popen(
            [sys.executable, *argv],
            stdout=fh,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=self.env,
            cwd=str(self.cwd),
            preexec_fn=_PRIORITY_SETTERS[priority],
        )
        fh.close()
        self.procs[name] = p
        return p

    def sample(self) -> None:
        now = time.monotonic()
        self.samples.append(
            (now, {n: cpu_seconds(p.pid) for n, p in self.procs.items() if p.poll() is None})
        )
        if len(self.samples) % 10 == 1:  # memory about once a second
            for n, p in self.procs.items():
                if p.poll() is None:
                    mem = memory_kb(p.pid)
                    if mem:
                        old = self.memory.setdefault(n, {"rss_kb": 0, "hwm_kb": 0})
                        old["rss_kb"] = max(old["rss_kb"], mem.get("VmRSS", 0))
                        old["hwm_kb"] = max(old["hwm_kb"], mem.get("VmHWM", 0))

    def wait(self, names, timeout: float, poll: float = 0.1) -> bool:
        """Wait for the named processes to exit, sampling CPU meanwhile; False on timeout."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.sample()
            if all(self.procs[n].poll() is not None for n in names):
                return True
            time.sleep(poll)
        return False

    def failed(self) -> list:
        return [n for n, p in self.procs.items() if p.poll() not in (None, 0)]

    def stop(self, names=None, grace: float = 5.0) -> None:
        names = list(self.procs) if names is None else names
        for n in names:
            p = self.procs[n]
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace
        for n in names:
            p = self.procs[n]
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()

    def tail(self, name: str, lines: int = 12) -> str:
        try:
            text = (self.logdir / f"{name}.log").read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])

    def cpu_window(self, t0: float, t1: float) -> dict:
        """CPU seconds each process used in [t0, t1] (nearest samples inside the window)."""
        inside = [(t, c) for t, c in self.samples if t0 <= t <= t1]
        if len(inside) < 2:
            return {}
        (ta, ca), (tb, cb) = inside[0], inside[-1]
        out = {n: cb[n] - ca[n] for n in ca if ca.get(n) is not None and cb.get(n) is not None}
        out["_wall"] = tb - ta
        out["_t0"], out["_t1"] = ta, tb
        return out


def summarise_periods(periods: list) -> dict:
    s = sorted(periods)
    n = len(s)
    return {
        "n": n,
        "median_us": statistics.median(s) * 1e6,
        "mean_us": statistics.fmean(s) * 1e6,
        "p10_us": s[n // 10] * 1e6,
        "p90_us": s[(9 * n) // 10] * 1e6,
        "p99_us": s[min(n - 1, (99 * n) // 100)] * 1e6,
    }


def spin_cpu(seconds: float) -> None:
    """Burn ``seconds`` of this thread's CPU time (a stand-in for a node's work: CPU time, so
    that a preempted spin takes as much CPU as the work would, however long the wait)."""
    end = time.thread_time() + seconds
    while time.thread_time() < end:
        pass


# ====================================================================== payloads
def real_payloads(n: int, period_ms: int, ticks: int = 30, kind: str = "multi") -> tuple:
    """(sense bytes for agent 0, cmd bytes of agent 0) after ``ticks`` in-process ticks."""
    from soundseek.core import wire
    from soundseek.runtime.engines.replay import capture_run

    s = lockstep_scenario(n, period_ms, ticks, kind)
    msgs, _summary = capture_run(s, run="local")
    sense_key, cmd_key = wire.key_sense("local", 0), wire.key_cmd("local", 0)
    sense = [p for k, p in msgs if k == sense_key]
    cmd = [p for k, p in msgs if k == cmd_key]
    return sense[-1], cmd[-1]


def inprocess_costs(n: int, period_ms: int, ticks: int = 600, kind: str = "multi") -> dict:
    """CPU µs per tick of the world's and of agent 0's receive path in this one process, warm.

    An in-memory run of the lockstep scenario is captured, then replayed twice (the first pass
    compiles and warms up) into a fresh world node (every command it received) and a fresh
    agent 0 (every message it received), through the nodes' own receive path
    (``soundseek.core.node.dispatch``: decode, guard, step, encode), back to back; the second pass's
    CPU time over its ticks. What a node's tick costs with hot caches and no other process.
    """
    from agent.node import agent_node
    from world.node import WorldNode

    s = lockstep_scenario(n, period_ms, ticks, kind)
    cmds, mine = inboxes(s)
    out = {}
    for role, make, inbox in (
        ("world", lambda: WorldNode(s, "local"), cmds),
        ("agent", lambda: agent_node(s, "local", 0), mine),
    ):
        for _pass in range(2):
            node = make()
            if role == "world":
                node.start()
            cpu = sum(replay(node, inbox))
        out[role] = cpu / max(1, node.tick) * 1e6
    return out


# ====================================================================== floor: child processes
def _zconf(mode: str, connect=None, listen=None, lowlatency: bool = False, no_listen=False):
    from soundseek.runtime.transport.zconfig import make_config

    conf = make_config(mode, connect, listen, lowlatency=lowlatency)  # multicast off
    if connect:
        conf.insert_json5("connect/timeout_ms", "-1")  # retry until the other side is up
    if no_listen:
        conf.insert_json5("listen/endpoints", "[]")
    return conf


def floor_responder(a) -> int:
    import zenoh

    conf = _zconf(a.mode, a.connect, a.listen, a.lowlatency, no_listen=a.mode == "peer")
    reply = Path(a.reply).read_bytes()
    work = (a.work_us or 0.0) * 1e-6
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    # batch: every responder takes the one message of a round (all the senses in one)
    key = f"{PFX}/senses" if a.batch else f"{PFX}/sense/{a.id}"
    with zenoh.open(conf) as z:
        if a.fifo:  # the main thread takes samples straight from Zenoh's channel
            sub = z.declare_subscriber(key, zenoh.handlers.FifoChannel(1024))
            held = [sub]
        else:  # ZenohBus's pattern: callback thread -> SimpleQueue -> main thread
            held = [z.declare_subscriber(key, lambda s: inbox.put(bytes(s.payload)))]

        def on_pub(sample):  # the publisher left: stop
            if sample.kind == zenoh.SampleKind.DELETE:
                inbox.put(None)

        held.append(z.liveliness().declare_subscriber(f"{PFX}/alive/pub/**", on_pub, history=True))
        pub = z.declare_publisher(
            f"{PFX}/cmd/{a.id}", congestion_control=zenoh.CongestionControl.BLOCK
        )
        # declared last: alive means subscribed; held, since a dropped token is undeclared
        held.append(z.liveliness().declare_token(f"{PFX}/alive/resp/{a.id}/{os.getpid()}"))
        while a.fifo:
            p = bytes(sub.recv().payload)
            if p == b"stop":
                return 0
            if work:
                spin_cpu(work)
            pub.put(p[:8] + reply)
        while True:
            try:
                p = inbox.get(timeout=120.0)
            except queue.Empty:
                return 3
            if p is None or p == b"stop":
                return 0
            if work:
                spin_cpu(work)
            pub.put(p[:8] + reply)


def floor_listener(a) -> int:
    """A passive subscriber of everything (the ground station's transport load, no decoding)."""
    import zenoh

    conf = _zconf(a.mode, a.connect, a.listen, a.lowlatency, no_listen=a.mode == "peer")
    inbox: queue.SimpleQueue = queue.SimpleQueue()
    with zenoh.open(conf) as z:
        held = [z.declare_subscriber(f"{PFX}/**", lambda s: inbox.put(bytes(s.payload)))]

        def on_pub(sample):
            if sample.kind == zenoh.SampleKind.DELETE:
                inbox.put(None)

        held.append(z.liveliness().declare_subscriber(f"{PFX}/alive/pub/**", on_pub, history=True))
        held.append(z.liveliness().declare_token(f"{PFX}/alive/gs/0/{os.getpid()}"))
        count = 0
        while True:
            try:
                p = inbox.get(timeout=120.0)
            except queue.Empty:
                return 3
            if p is None:
                return 0
            count += 1


def floor_publisher(a) -> int:
    import zenoh

    conf = _zconf(a.mode, a.connect, a.listen, a.lowlatency)
    body = Path(a.payload).read_bytes()
    n, want_gs = a.n, a.gs
    replies: queue.SimpleQueue = queue.SimpleQueue()
    events: queue.SimpleQueue = queue.SimpleQueue()
    result = {"ok": False}
    with zenoh.open(conf) as z:
        if a.fifo:
            sub = z.declare_subscriber(f"{PFX}/cmd/*", zenoh.handlers.FifoChannel(4096))
            held = [sub]

            def get_reply(timeout: float):
                s = sub.try_recv()
                if s is None and timeout >= 5.0:  # measuring: block (a lost reply hangs
                    s = sub.recv()  # until the orchestrator's timeout)
                end = time.monotonic() + timeout
                while s is None:
                    if time.monotonic() > end:
                        raise queue.Empty
                    time.sleep(0.0002)
                    s = sub.try_recv()
                return bytes(s.payload)
        else:
            held = [z.declare_subscriber(f"{PFX}/cmd/*", lambda s: replies.put(bytes(s.payload)))]

            def get_reply(timeout: float):
                return replies.get(timeout=timeout)

        if a.batch:  # one put of all N senses per round, to every responder
            pubs = [
                z.declare_publisher(
                    f"{PFX}/senses", congestion_control=zenoh.CongestionControl.BLOCK
                )
            ]
            body = body * n
        else:
            pubs = [
                z.declare_publisher(
                    f"{PFX}/sense/{i}", congestion_control=zenoh.CongestionControl.BLOCK
                )
                for i in range(n)
            ]
        held.append(
            z.liveliness().declare_subscriber(
                f"{PFX}/alive/**",
                lambda s: events.put((s.kind == zenoh.SampleKind.PUT, str(s.key_expr))),
                history=True,
            )
        )
        # readiness: every responder's (and the listener's) liveliness token
        alive: set = set()
        deadline = time.monotonic() + a.join_timeout
        while True:
            resp = {k for k in alive if "/alive/resp/" in k}
            gs = any("/alive/gs/" in k for k in alive)
            if len(resp) >= n and (gs or not want_gs):
                break
            try:
                put, key = events.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                Path(a.result).write_text(
                    json.dumps({"ok": False, "error": "join timeout", "alive": len(alive)})
                )
                return 2
            (alive.add if put else alive.discard)(key)
        held.append(z.liveliness().declare_token(f"{PFX}/alive/pub/0/{os.getpid()}"))

        work = (a.work_us or 0.0) * 1e-6

        def round_trip(r: int, timeout: float) -> bool:
            if work:
                spin_cpu(work)
            tag = struct.pack("<q", r)
            msg = tag + body
            for p in pubs:
                p.put(msg)
            got = 0
            end = time.monotonic() + timeout
            while got < n:
                try:
                    rep = get_reply(max(0.0, end - time.monotonic()) if timeout < 5.0 else timeout)
                except queue.Empty:
                    return False
                if rep[:8] == tag:
                    got += 1
            return True

        # warm-up: a subscriber declaration may still be travelling when its token arrives
        r = 0
        ok_streak, tries = 0, 0
        while ok_streak < a.warmup and tries < a.warmup + 50:
            r += 1
            tries += 1
            ok_streak = ok_streak + 1 if round_trip(r, 0.5) else 0
        if ok_streak < a.warmup:
            Path(a.result).write_text(json.dumps({"ok": False, "error": "no steady replies"}))
            return 2
        periods = []
        cpu0 = time.process_time()
        t_start = time.perf_counter()
        for _ in range(a.rounds):
            r += 1
            t0 = time.perf_counter()
            if not round_trip(r, 5.0):
                Path(a.result).write_text(json.dumps({"ok": False, "error": f"round {r} lost"}))
                return 2
            periods.append(time.perf_counter() - t0)
        t_end = time.perf_counter()
        result = {
            "ok": True,
            "periods": periods,
            "t0": t_start,
            "t1": t_end,
            "pub_cpu_s": time.process_time() - cpu0,
        }
        for p in pubs:
            p.put(b"stop")
    Path(a.result).write_text(json.dumps(result))
    return 0


# ====================================================================== floor: orchestration
def run_floor(
    n: int,
    period_ms: int,
    topology: str,
    payloads: tuple,
    rounds: int,
    work: Path,
    warmup: int = 100,
    work_us: tuple = (0.0, 0.0),
) -> dict:
    """topology: router | peer, optionally with +gs (a passive subscriber of everything), -ll
    (lowlatency transport), -fifo (FIFO-channel handlers read by the main thread), -batch (all
    the senses of a round in one message on one key), +work (the publisher burns ``work_us[0]``
    µs of CPU before each round, every responder ``work_us[1]`` before each reply: the world's
    and an agent's in-process tick)."""
    tag = f"floor-{topology}-n{n}-p{period_ms}"
    d = work / tag
    d.mkdir(parents=True, exist_ok=True)
    (d / "sense.bin").write_bytes(payloads[0])
    (d / "cmd.bin").write_bytes(payloads[1])
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    procs = Procs(d, env, REPO)
    me = str(Path(__file__).resolve())
    ll = ["--lowlatency"] if "-ll" in topology else []
    ll += ["--fifo"] if "-fifo" in topology else []
    ll += ["--batch"] if "-batch" in topology else []
    gs = "+gs" in topology
    pub_work = ["--work-us", str(work_us[0])] if "+work" in topology else []
    resp_work = ["--work-us", str(work_us[1])] if "+work" in topology else []
    try:
        if topology.startswith("router"):
            ep = free_endpoint()
            procs.start("router", ["-m", "soundseek", "router", "--listen", ep])
            wait_port(ep)
            pub_net = ["--mode", "client", "--connect", ep]
            resp_net = ["--mode", "client", "--connect", ep]
        else:
            ep = free_endpoint()
            pub_net = ["--mode", "peer", "--listen", ep]
            resp_net = ["--mode", "peer", "--connect", ep]
        for i in range(n):
            procs.start(
                f"resp{i}",
                [
                    me,
                    "_floor_responder",
                    *resp_net,
                    *ll,
                    "--id",
                    str(i),
                    "--reply",
                    str(d / "cmd.bin"),
                    *resp_work,
                ],
            )
        if gs:
            procs.start("listener", [me, "_floor_listener", *resp_net, *ll])
        res_file = d / "result.json"
        procs.start(
            "publisher",
            [
                me,
                "_floor_publisher",
                *pub_net,
                *ll,
                "--n",
                str(n),
                "--payload",
                str(d / "sense.bin"),
                "--rounds",
                str(rounds),
                "--warmup",
                str(warmup),
                "--result",
                str(res_file),
                *(["--gs"] if gs else []),
                *pub_work,
            ],
        )
        if not procs.wait(["publisher"], timeout=120 + rounds * n * 0.005):
            raise RuntimeError(f"{tag}: the publisher did not finish")
        res = json.loads(res_file.read_text()) if res_file.exists() else {"ok": False}
        if not res.get("ok"):
            raise RuntimeError(f"{tag}: {res.get('error')}\n{procs.tail('publisher')}")
        others = [x for x in procs.procs if x not in ("router", "publisher")]
        procs.wait(others, timeout=10)
        cpu = procs.cpu_window(res["t0"], res["t1"])
    finally:
        procs.stop([x for x in procs.procs if x != "router"])
        if "router" in procs.procs:
            procs.stop(["router"])
    out = summarise_periods(res["periods"])
    groups = _cpu_groups(cpu)
    per_round = (res["t1"] - res["t0"]) / len(res["periods"])
    out.update(
        topology=topology,
        n=n,
        period_ms=period_ms,
        sense_bytes=len(payloads[0]),
        cmd_bytes=len(payloads[1]),
        cpu=groups,
        cpu_per_round_us={k: round(v * per_round * 1e6) for k, v in groups.items()},
    )
    return out


# ====================================================================== lockstep: world wrapper
def node_wrapper(a, rest: list) -> int:
    """Run ``soundseek.app.cli`` ``rest`` in this process, timestamping world ticks / profiling.

    The profiler runs only while the node is in the lockstep: the world from ``start()`` to
    ``_end()``, an agent from its first message to its final, the ground station from its first
    sample to ``finish()``; imports, start-up, the join wait and the linger are left out.
    """
    stamps: list = []
    prof = None
    # only the node of this run counts: the CLI warms its kernels up first with an in-memory
    # run (run name "warmup") of the same node classes
    run = rest[rest.index("--run") + 1] if "--run" in rest else "local"
    if a.profile:
        import cProfile

        prof = cProfile.Profile()
    if a.stamps:
        import world.node as wn

        orig = wn.WorldNode._advance

        def _advance(self, _orig=orig, _now=time.perf_counter, _cpu=time.process_time):
            if self.run == run:
                stamps.append((_now(), _cpu()))
            return _orig(self)

        wn.WorldNode._advance = _advance
    if prof is not None:
        role = rest[0]
        if role == "world":
            import world.node as wn

            cls, first, last = wn.WorldNode, "start", "_end"
        elif role == "agent":
            import agent.node as an

            cls, first, last = an.Agent, "handle", "_final"
        else:
            import ground_station.node as gn

            cls, first, last = gn.GroundStation, "handle_raw", "finish"
        state = {"on": False, "done": False}
        f_orig, l_orig = getattr(cls, first), getattr(cls, last)

        def first_call(self, *args, _f=f_orig, **kw):
            if not state["on"] and not state["done"] and self.run == run:
                state["on"] = True
                prof.enable()
            return _f(self, *args, **kw)

        def last_call(self, *args, _l=l_orig, **kw):
            try:
                return _l(self, *args, **kw)
            finally:
                if state["on"] and self.run == run:
                    prof.disable()
                    state["on"], state["done"] = False, True

        setattr(cls, first, first_call)
        setattr(cls, last, last_call)
    events: list = []
    if a.trace:
        _install_trace(events)
    from soundseek.app import cli

    try:
        rc = cli.main(rest)
    finally:
        if prof is not None:
            prof.disable()
            prof.dump_stats(a.profile)
        if a.stamps:
            Path(a.stamps).write_text(json.dumps(stamps))
        if a.trace:
            Path(a.trace).write_text(json.dumps(events))
    return rc


class _TracingQueue(queue.SimpleQueue):
    """The bus inbox, noting when Zenoh's callback thread delivered each data sample."""

    events: list = []

    def put(self, item, block=True, timeout=None):
        if isinstance(item, tuple) and item[1].kind == "put":
            self.events.append(("in", item[1].key, time.perf_counter()))
        super().put(item, block, timeout)


def _install_trace(events: list) -> None:
    """Timestamp every arrival (callback), every recv() return and every publish of the bus."""
    from soundseek.core.bus import PUT
    from soundseek.runtime.transport import zenoh_bus

    _TracingQueue.events = events
    cls = zenoh_bus.ZenohBus
    init, recv, publish = cls.__init__, cls.recv, cls.publish

    def __init__(self, *args, **kw):
        init(self, *args, **kw)
        self._inbox = _TracingQueue()  # before any subscription binds its put

    def traced_recv(self, timeout=None):
        d = recv(self, timeout)
        if d is not None and d.kind == PUT:
            events.append(("got", d.key, time.perf_counter()))
        return d

    def traced_publish(self, key, payload):
        t0 = time.perf_counter()
        publish(self, key, payload)
        events.append(("pub", key, t0, time.perf_counter()))

    cls.__init__, cls.recv, cls.publish = __init__, traced_recv, traced_publish


# ====================================================================== lockstep: orchestration
def lockstep_scenario(n: int, period_ms: int, ticks: int, kind: str = "multi"):
    """The default scenario of ``kind`` ("multi": n explorers; "single": the formation of four)
    with the control period and a run of ``ticks`` periods."""
    from soundseek.core.params import SINGLE, Scenario

    if kind == "single":
        if n != 4:
            raise ValueError("the single-source scenario has 4 agents")
        return Scenario(kind=SINGLE).replace(
            physics__control_period_ms=period_ms, single__time_limit=ticks * period_ms / 1000.0
        )
    return Scenario().replace(
        multi__n_agents=n,
        physics__control_period_ms=period_ms,
        multi__duration=ticks * period_ms / 1000.0,
    )


def run_lockstep(
    n: int,
    period_ms: int,
    ticks: int,
    work: Path,
    repo: Path,
    *,
    mode: str = "client",
    lowlatency: bool = False,
    gs: bool = True,
    profile: bool = False,
    trace: bool = False,
    gs_priority: str = GS_PRIORITY,
    join_timeout: float = 0.0,
    label: str = "",
    kind: str = "multi",
    scenario=None,
    live: bool = False,
) -> dict:
    """One lockstep run of ``scenario`` (default: :func:`lockstep_scenario` of ``kind``); with
    ``live``, the ground station serves its live view and one real Foxglove client reads it."""
    label = (
        label
        or f"lockstep-{kind}-n{n}-p{period_ms}-{mode}{'-ll' if lowlatency else ''}"
        f"{'' if gs else '-nogs'}"
        f"{f'-gs{gs_priority}' if gs_priority != GS_PRIORITY else ''}"
        f"{'-prof' if profile else ''}{'-trace' if trace else ''}{'-live' if live else ''}"
    )
    d = work / label
    d.mkdir(parents=True, exist_ok=True)
    s = scenario if scenario is not None else lockstep_scenario(n, period_ms, ticks, kind)
    scen = d / "scenario.json"
    scen.write_text(json.dumps(s.to_dict(), indent=1))
    env = dict(os.environ, PYTHONPATH=str(repo) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    procs = Procs(d, env, repo)
    me = str(Path(__file__).resolve())
    ep = free_endpoint()
    extra_cfg = []
    if lowlatency:
        cfg = d / "lowlatency.json5"
        cfg.write_text("{transport: {unicast: {lowlatency: true, qos: {enabled: false}}}}\n")
        extra_cfg = ["--config", str(cfg)]
    run = "bench"

    def net() -> list:
        if mode == "client":
            return ["--mode", "client", "--connect", ep, *extra_cfg]
        # peers: the router is only the rendezvous; each peer listens on its own loopback port
        return ["--mode", "peer", "--connect", ep, "--listen", free_endpoint(), *extra_cfg]

    common = ["--scenario-file", str(scen), "--run", run]
    stamps = d / "world_stamps.json"
    watcher = None
    try:
        t_launch = time.monotonic()
        procs.start("router", ["-m", "soundseek", "router", "--listen", ep, *extra_cfg])
        wait_port(ep)
        if gs:
            gs_argv = ["ground-station", *common, *net(), "--out", str(d)]
            if live:
                port = free_port()
                gs_argv += ["--live", f"127.0.0.1:{port}"]
            if profile:
                procs.start(
                    "ground_station",
                    [me, "_node", "--profile", str(d / "gs.prof"), "--", *gs_argv],
                    priority=gs_priority,
                )
            else:
                procs.start("ground_station", ["-m", "soundseek", *gs_argv], priority=gs_priority)
            if live:
                watcher = LiveWatcher(port)  # connects while the others start
        for i in range(n):
            if profile and i == 0:
                procs.start(
                    f"agent{i}",
                    [
                        me,
                        "_node",
                        "--profile",
                        str(d / "agent0.prof"),
                        "--",
                        "agent",
                        *common,
                        *net(),
                        "--id",
                        str(i),
                    ],
                )
            elif trace:
                procs.start(
                    f"agent{i}",
                    [
                        me,
                        "_node",
                        "--trace",
                        str(d / f"trace_agent{i}.json"),
                        "--",
                        "agent",
                        *common,
                        *net(),
                        "--id",
                        str(i),
                    ],
                )
            else:
                procs.start(
                    f"agent{i}", ["-m", "soundseek", "agent", *common, *net(), "--id", str(i)]
                )
        # join timeout: 32 agent processes take a while to start on 2 cores; a world that gives
        # up prints who it never saw (a peer-mode start-up once hung that way)
        world_argv = [
            "world",
            *common,
            *net(),
            "--join-timeout",
            str(join_timeout or 60 + 4 * n),
            "--deadline",
            "30",
        ]
        if not gs:
            world_argv.append("--no-wait-gs")
        procs.start(
            "world",
            [
                me,
                "_node",
                "--stamps",
                str(stamps),
                *(["--profile", str(d / "world.prof")] if profile else []),
                *(["--trace", str(d / "trace_world.json")] if trace else []),
                "--",
                *world_argv,
            ],
        )
        finished = procs.wait(["world"], timeout=300 + ticks * n * 0.01, poll=0.1)
        if not finished:
            raise RuntimeError(f"{label}: the world did not finish\n{procs.tail('world')}")
        bad = procs.failed()
        if bad:
            raise RuntimeError(f"{label}: {bad} failed\n{procs.tail(bad[0])}")
        rest = [x for x in procs.procs if x != "router"]
        if not procs.wait(rest, timeout=60 + n):
            raise RuntimeError(
                f"{label}: {[x for x in rest if procs.procs[x].poll() is None]} did not exit"
            )
        t_done = time.monotonic()
        bad = procs.failed()
        if bad:
            raise RuntimeError(f"{label}: {bad} failed\n{procs.tail(bad[0])}")
    finally:
        if watcher is not None:
            watcher.stop()
        procs.stop([x for x in procs.procs if x != "router"])
        if "router" in procs.procs:
            procs.stop(["router"])
    if watcher is not None and (watcher.error or not watcher.frames):
        raise RuntimeError(f"{label}: the live client got nothing ({watcher.error})")
    st = json.loads(stamps.read_text())
    if len(st) < 20:
        raise RuntimeError(f"{label}: only {len(st)} ticks timestamped")
    skip = max(5, len(st) // 10)
    steady = st[skip:]
    periods = [b[0] - a[0] for a, b in zip(steady, steady[1:])]
    out = summarise_periods(periods)
    w0, w1 = steady[0][0], steady[-1][0]
    ticks_w = len(steady) - 1
    out["wall_per_tick_us"] = (w1 - w0) / ticks_w * 1e6
    out["sim_over_wall"] = (period_ms / 1000.0) / ((w1 - w0) / ticks_w)
    out["world_cpu_per_tick_us"] = (steady[-1][1] - steady[0][1]) / ticks_w * 1e6
    cpu = procs.cpu_window(w0, w1)
    out["cpu"] = _cpu_groups(cpu)
    # CPU per tick (µs, summed over the processes of a role): unlike wall times, it hardly
    # depends on what else the machine runs
    if cpu:
        in_win = sum(1 for t, _c in steady if cpu["_t0"] <= t <= cpu["_t1"])
        out["cpu_per_tick_us"] = {
            k: round(v * cpu["_wall"] / max(1, in_win) * 1e6) for k, v in out["cpu"].items()
        }
    else:
        out["cpu_per_tick_us"] = {}
    out["startup_s"] = st[0][0] - t_launch if st else None
    out["memory"] = memory_groups(procs.memory)
    out.update(
        scenario=s.kind,
        n=n,
        period_ms=period_ms,
        mode=mode,
        lowlatency=lowlatency,
        gs=gs,
        ticks=len(st),
        total_wall_s=t_done - t_launch,
        label=label,
        dir=str(d),
        live_frames=watcher.frames if watcher is not None else None,
    )
    if gs and (d / "summary.json").exists():
        summ = json.loads((d / "summary.json").read_text())
        out["gs_tick"] = summ.get("tick")
        out["gs_wall_time"] = summ.get("wall_time")
        out["digest"] = summ.get("digest")
        out["messages_total"] = summ.get("messages_total")
    if trace:
        out["trace"] = trace_breakdown(d, n, run, skip)
    if profile:
        out["profiles"] = {
            "world": str(d / "world.prof"),
            "agent0": str(d / "agent0.prof"),
            "gs": str(d / "gs.prof"),
        }
    return out


def trace_breakdown(d: Path, n: int, run: str, skip: int) -> dict:
    """Median µs of each stage of a tick, from the traced world and agents.

    Tick k: the world's ``_advance`` starts (its last cmd of tick k-1 was handled) -> it publishes
    sense k to every agent -> agent i's callback queues it ("in") -> its loop takes it ("got")
    -> it computes and publishes cmd k -> the world's callback queues it -> its loop takes it ->
    decode + handle; after the last agent's cmd the next ``_advance`` starts.
    """
    world = json.loads((d / "trace_world.json").read_text())
    stamps = [t for t, _c in json.loads((d / "world_stamps.json").read_text())]
    pre = f"soundseek/{run}/"

    def seq(evts, kind, key):
        return [e for e in evts if e[0] == kind and e[1] == key]

    sense_pub = {i: seq(world, "pub", pre + f"world/sense/{i}") for i in range(n)}
    cmd_in = {i: seq(world, "in", pre + f"agent/{i}/cmd") for i in range(n)}
    cmd_got = {i: seq(world, "got", pre + f"agent/{i}/cmd") for i in range(n)}
    agents = {i: json.loads((d / f"trace_agent{i}.json").read_text()) for i in range(n)}
    s_in = {i: seq(agents[i], "in", pre + f"world/sense/{i}") for i in range(n)}
    s_got = {i: seq(agents[i], "got", pre + f"world/sense/{i}") for i in range(n)}
    c_pub = {i: seq(agents[i], "pub", pre + f"agent/{i}/cmd") for i in range(n)}
    # a lockstep node reads its critical input straight from Zenoh's channel (ZenohBus direct
    # mode): no callback, so "publish -> callback" is publish -> loop and "callback -> loop" 0
    direct = not any(s_in.values()) and not any(cmd_in.values())
    if direct:
        s_in, cmd_in = s_got, cmd_got
    ticks = min(
        [len(stamps) - 1]
        + [
            len(x)
            for x in (*sense_pub.values(), *cmd_got.values(), *s_got.values(), *c_pub.values())
        ]
    )
    stages = {
        k: []
        for k in (
            "world: advance + encode + publish all sense",
            "sense: publish -> agent callback",
            "agent: callback -> loop",
            "agent: decode + compute + encode",
            "agent: put cmd",
            "cmd: publish -> world callback",
            "world: callback -> loop",
            "world: last cmd taken -> next advance",
            "period",
        )
    }
    last_agent = []
    for k in range(max(skip, 1), ticks - 1):
        # sense k is published by the _advance that starts at stamps[k-1] (tick 0 by start())
        t_adv = stamps[k - 1]
        t_pub_end = max(sense_pub[i][k][3] for i in range(n))
        stages["world: advance + encode + publish all sense"].append(t_pub_end - t_adv)
        last = max(range(n), key=lambda i: cmd_got[i][k][2])
        last_agent.append(last)
        i = last
        stages["sense: publish -> agent callback"].append(s_in[i][k][2] - sense_pub[i][k][3])
        stages["agent: callback -> loop"].append(s_got[i][k][2] - s_in[i][k][2])
        stages["agent: decode + compute + encode"].append(c_pub[i][k][2] - s_got[i][k][2])
        stages["agent: put cmd"].append(c_pub[i][k][3] - c_pub[i][k][2])
        stages["cmd: publish -> world callback"].append(cmd_in[i][k][2] - c_pub[i][k][3])
        stages["world: callback -> loop"].append(cmd_got[i][k][2] - cmd_in[i][k][2])
        stages["world: last cmd taken -> next advance"].append(stamps[k] - cmd_got[i][k][2])
        stages["period"].append(stamps[k] - stamps[k - 1])
    out = {name: statistics.median(v) * 1e6 for name, v in stages.items() if v}
    out["_direct"] = direct
    out["_ticks"] = len(stages["period"])
    out["_last_agent_share"] = {i: last_agent.count(i) / len(last_agent) for i in range(n)}
    # when the world starts publishing vs. the order: how long the fan-out itself takes
    fan = [
        max(sense_pub[i][k][3] for i in range(n)) - min(sense_pub[i][k][2] for i in range(n))
        for k in range(max(skip, 1), ticks - 1)
    ]
    out["_world publish of N senses (first put start -> last put end)"] = (
        statistics.median(fan) * 1e6
    )
    return out


def _cpu_groups(cpu: dict) -> dict:
    """CPU cores used per role over the window (1.0 = one core busy all the time)."""
    wall = cpu.get("_wall")
    if not wall:
        return {}
    groups: dict = {}
    for name, sec in cpu.items():
        if name.startswith("_"):
            continue
        role = (
            "agents"
            if name.startswith("agent")
            else "responders"
            if name.startswith("resp")
            else name
        )
        groups[role] = groups.get(role, 0.0) + sec / wall
    groups["total"] = sum(groups.values())
    return {k: round(v, 3) for k, v in groups.items()}


# ====================================================================== profile report
CATEGORIES = [
    ("wait for messages (bus.recv / queue)", ("SimpleQueue", "zenoh_bus.py:", "recv")),
    ("decode + validate (wire.decode)", ("wire.py",)),
    ("msgpack pack", ("msgpack",)),
    ("zenoh put", ("'put' of", "publish")),
    ("numba kernels (physics, explorer)", ("CPUDispatcher", "numba", "dispatcher")),
]


def profile_report(path: str, top: int = 14) -> str:
    st = pstats.Stats(path)
    total = st.total_tt
    rows = []
    for (fn, line, name), (cc, nc, tt, ct, callers) in st.stats.items():
        rows.append((tt, ct, nc, f"{Path(fn).name}:{line}({name})" if line else name))
    rows.sort(reverse=True)
    lines = [
        f"  total {total:.2f} s; top by own time:",
        f"  {'own s':>7} {'own %':>6} {'cum s':>7} {'calls':>8}  function",
    ]
    for tt, ct, nc, label in rows[:top]:
        lines.append(f"  {tt:7.3f} {100 * tt / total:5.1f}% {ct:7.3f} {nc:8d}  {label}")
    return "\n".join(lines)


def profile_cum(path: str, names: list) -> dict:
    """Cumulative seconds of functions whose label contains one of ``names`` (first match)."""
    st = pstats.Stats(path)
    out = {}
    for want in names:
        best = 0.0
        for (fn, line, name), (cc, nc, tt, ct, callers) in st.stats.items():
            label = f"{Path(fn).name}:{line}({name})" if line else name
            if want in label:
                best = max(best, ct)
        out[want] = best
    out["_total"] = st.total_tt
    return out


# ====================================================================== main
def parse_configs(text: str) -> list:
    """``N:PERIOD`` (multi-source), ``multi:N:PERIOD`` or ``single:4:PERIOD`` items ->
    [(kind, N, period_ms), ...]."""
    out = []
    for item in text.split(","):
        parts = item.strip().split(":")
        kind = "multi"
        if parts[0] in ("multi", "single"):
            kind = parts.pop(0)
        n = int(parts[0])
        p = int(parts[1]) if len(parts) > 1 and parts[1] else 10
        if kind == "single" and n != 4:
            raise SystemExit(f"config {item!r}: the single-source scenario has 4 agents")
        out.append((kind, n, p))
    return out


def config_name(kind: str, n: int, p: int) -> str:
    return f"{kind} N={n:2d} period={p:2d} ms"


def default_ticks(n: int, base: int) -> int:
    """Steady-state ticks per lockstep run: ``base`` at N = 4, fewer for big teams."""
    return max(300, base * 4 // max(4, n)) if n > 4 else base


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0].startswith("_"):
        return _child(argv)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--configs",
        default=None,
        help=f"[multi:|single:]N:PERIOD_MS,... (default {DEFAULT_CONFIGS})",
    )
    ap.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="floor + lockstep runs per configuration (medians reported)",
    )
    ap.add_argument("--rounds", type=int, default=2000, help="floor rounds per measurement")
    ap.add_argument(
        "--ticks",
        type=int,
        default=2000,
        help="lockstep ticks at N=4 (fewer for larger N, at least 300)",
    )
    ap.add_argument("--repo", default=str(REPO), help="soundseek tree for the lockstep processes")
    ap.add_argument(
        "--parts",
        default="floor,lockstep,variants,trace,profile",
        help="which parts to run (comma-separated subset of the default, plus "
        "'model' (with 'floor'): the floor with the nodes' in-process work, and 'live': "
        "the first configuration without and with a live-view client, --repeats pairs)",
    )
    ap.add_argument("--cpus", help="run everything on these cores only (e.g. 0 or 0,1)")
    ap.add_argument("--no-variants", action="store_true", help="same as leaving out 'variants'")
    ap.add_argument("--no-profile", action="store_true", help="same as leaving out 'profile'")
    ap.add_argument("--quick", action="store_true", help="smoke test")
    ap.add_argument("--keep", action="store_true", help="keep the work directory")
    ap.add_argument("--json", help="write all results here")
    a = ap.parse_args(argv)
    if a.quick:
        a.configs = a.configs or "4:10"
        a.rounds, a.ticks = min(a.rounds, 300), min(a.ticks, 300)
        a.no_variants = a.no_profile = True
    configs = parse_configs(a.configs or DEFAULT_CONFIGS)
    parts = set(a.parts.split(","))
    if a.no_variants:
        parts.discard("variants")
    if a.no_profile:
        parts.discard("profile")
    if a.quick:
        parts &= {"floor", "lockstep", "model"}
    if a.cpus:
        # inherited by every process this script starts (they are all its children)
        os.sched_setaffinity(0, {int(c) for c in a.cpus.split(",")})
    repo = Path(a.repo).resolve()
    work = Path(tempfile.mkdtemp(prefix="bench_lockstep_"))
    sys.path.insert(0, str(REPO))
    print(
        f"bench_lockstep: {platform.python_version()}, {os.cpu_count()} cores (runs on "
        f"{sorted(os.sched_getaffinity(0))}), load {loadavg()}, repo {repo}, work {work}",
        flush=True,
    )
    results: dict = {
        "machine": {
            "cores": os.cpu_count(),
            "python": platform.python_version(),
            "load_start": loadavg(),
            "tree": tree_state(repo),
        },
        "floor": [],
        "lockstep": [],
        "variants": [],
        "trace": None,
        "profile": {},
        "model": None,
        "live": [],
        "cpus": sorted(os.sched_getaffinity(0)),
    }
    t_all = time.monotonic()
    try:
        # -------------------------------------------- floor and lockstep, adjacent per config
        # (the machine may be shared: measuring each floor right before its lockstep keeps the
        # two under the same load, so the ratio means something)
        for i, (kind, n, p) in enumerate(configs):
            payloads = real_payloads(n, p, kind=kind) if "floor" in parts else None
            for rep in range(a.repeats):
                tag = f" run {rep + 1}/{a.repeats}" if a.repeats > 1 else ""
                if "floor" in parts:
                    topologies = ["router", "peer"]
                    if i == 0 and rep == 0 and "variants" in parts:
                        topologies += [
                            "router+gs",
                            "router-ll",
                            "peer-ll",
                            "router-fifo",
                            "peer-ll-fifo",
                            "router-batch",
                        ]
                    if i == 0 and "model" in parts:
                        if results["model"] is None:
                            results["model"] = inprocess_costs(n, p, kind=kind)
                            print(
                                f"in-process CPU per tick (warm, one process): world "
                                f"{results['model']['world']:.0f} us, agent "
                                f"{results['model']['agent']:.0f} us",
                                flush=True,
                            )
                        topologies += ["router+gs+work"]
                    for topo in topologies:
                        wk = (
                            (results["model"]["world"], results["model"]["agent"])
                            if "+work" in topo
                            else (0.0, 0.0)
                        )
                        r = run_floor(n, p, topo, payloads, a.rounds, work, work_us=wk)
                        r["scenario"] = kind
                        results["floor"].append(r)
                        print(
                            f"floor {topo:9s} {config_name(kind, n, p)}{tag} "
                            f"({r['sense_bytes']} B out, {r['cmd_bytes']} B back): median "
                            f"{r['median_us']:7.0f} us, p90 {r['p90_us']:7.0f} us, cpu "
                            f"{r['cpu'].get('total', 0):.2f} cores  [load {loadavg()}]",
                            flush=True,
                        )
                if "lockstep" in parts:
                    r = run_lockstep(
                        n,
                        p,
                        default_ticks(n, a.ticks),
                        work,
                        repo,
                        kind=kind,
                        label=f"lockstep-{kind}-n{n}-p{p}-r{rep}",
                    )
                    results["lockstep"].append(r)
                    mem = r.get("memory", {})
                    print(
                        f"lockstep {config_name(kind, n, p)}{tag}: median {r['median_us']:7.0f}"
                        f" us, mean {r['mean_us']:7.0f} us, sim/wall {r['sim_over_wall']:.2f}, "
                        f"cpu {r['cpu'].get('total', 0):.2f} cores, {r['ticks']} ticks, "
                        f"start-up {r['startup_s']:.1f} s, agent RSS "
                        f"{mem.get('agent', {}).get('rss_kb', 0) / 1024:.0f} MB  "
                        f"[load {loadavg()}]",
                        flush=True,
                    )
        # ------------------------------------------------------------- live view
        k0, n0, p0 = configs[0]
        if "live" in parts:
            results["live"] = []
            for rep in range(a.repeats):
                pair = {}
                for live in (False, True):
                    r = run_lockstep(
                        n0,
                        p0,
                        default_ticks(n0, a.ticks),
                        work,
                        repo,
                        kind=k0,
                        live=live,
                        label=f"live-{k0}-n{n0}-p{p0}-r{rep}{'-client' if live else '-none'}",
                    )
                    pair["client" if live else "none"] = r
                    print(
                        f"lockstep {config_name(k0, n0, p0)} run {rep + 1}/{a.repeats} "
                        f"{'with a live client' if live else 'no live view'}: median "
                        f"{r['median_us']:7.0f} us, CPU "
                        f"{r['cpu_per_tick_us'].get('total', 0)} us/tick"
                        + (f", client got {r['live_frames']} frames" if live else "")
                        + f"  [load {loadavg()}]",
                        flush=True,
                    )
                results["live"].append(
                    {
                        "none_us": pair["none"]["median_us"],
                        "client_us": pair["client"]["median_us"],
                        "ratio": pair["client"]["median_us"] / pair["none"]["median_us"],
                        "none_cpu_us": pair["none"]["cpu_per_tick_us"].get("total"),
                        "client_cpu_us": pair["client"]["cpu_per_tick_us"].get("total"),
                        "frames": pair["client"]["live_frames"],
                    }
                )
        # ---------------------------------------------------------------- variants
        if "variants" in parts:
            for mode, ll, gs, prio in (
                ("peer", False, True, GS_PRIORITY),
                ("client", True, True, GS_PRIORITY),
                ("peer", True, True, GS_PRIORITY),
                ("client", False, True, "normal"),
                ("client", False, True, "idle"),
                ("client", False, False, GS_PRIORITY),
                ("peer", True, False, GS_PRIORITY),
            ):
                try:
                    r = run_lockstep(
                        n0,
                        p0,
                        a.ticks,
                        work,
                        repo,
                        mode=mode,
                        lowlatency=ll,
                        gs=gs,
                        gs_priority=prio,
                        kind=k0,
                    )
                except RuntimeError as exc:  # record it, keep measuring the others
                    results["variants"].append(
                        {
                            "label": f"{mode}{'-ll' if ll else ''}{'' if gs else '-nogs'}",
                            "failed": str(exc),
                        }
                    )
                    print(f"variant {mode} ll={ll} gs={gs} FAILED: {exc}", flush=True)
                    continue
                results["variants"].append(r)
                print(
                    f"variant {r['label']}: median {r['median_us']:7.0f} us, mean "
                    f"{r['mean_us']:7.0f} us, cpu {r['cpu'].get('total', 0):.2f} cores  "
                    f"[load {loadavg()}]",
                    flush=True,
                )
        # ---------------------------------------------------------------- trace
        if "trace" in parts:
            r = run_lockstep(n0, p0, a.ticks, work, repo, trace=True, kind=k0)
            results["trace"] = r
            print(f"traced run: median {r['median_us']:7.0f} us  [load {loadavg()}]", flush=True)
        # ---------------------------------------------------------------- profile
        if "profile" in parts:
            r = run_lockstep(n0, p0, a.ticks, work, repo, profile=True, kind=k0)
            results["profile"] = {
                "run": {k: v for k, v in r.items() if k != "cpu"},
                "world": profile_report(r["profiles"]["world"]),
                "agent0": profile_report(r["profiles"]["agent0"]),
                "gs": profile_report(r["profiles"]["gs"]),
            }
            for role in ("world", "agent0", "gs"):
                results["profile"][role + "_cum"] = profile_cum(
                    r["profiles"][role],
                    [
                        "runtime.py",
                        "(recv)",
                        "(dispatch)",
                        "(decode)",
                        "(encode)",
                        "(publish)",
                        "(_advance)",
                        "(_sense)",
                        "(_state)",
                        "(_explorer_tick)",
                        "(handle)",
                        "(_status)",
                        "(_is_first_match)",
                        "(handle_raw)",
                        "(record)",
                        "recorder.py",
                    ],
                )
    finally:
        results["machine"]["load_end"] = loadavg()
        results["machine"]["bench_wall_s"] = round(time.monotonic() - t_all, 1)
        results["aggregate"] = aggregate(results)
        if a.json:
            Path(a.json).write_text(json.dumps(results, indent=1, default=str))
    print_report(results)
    if not a.keep and not a.json:
        import shutil

        shutil.rmtree(work, ignore_errors=True)
    else:
        print(f"work directory: {work}")
    return 0


def aggregate(res: dict) -> list:
    """One row per configuration (scenario, N, period): medians over its repeated runs."""
    rows: dict = {}
    for r in res["lockstep"]:
        key = (r.get("scenario", "multi"), r["n"], r["period_ms"])
        rows.setdefault(key, {"runs": [], "floor": {}})["runs"].append(r)
    for f in res["floor"]:
        key = (f.get("scenario", "multi"), f["n"], f["period_ms"])
        if key in rows:
            rows[key]["floor"].setdefault(f["topology"], []).append(f)
    out = []
    nan = float("nan")

    def med(items, get):
        vals = [get(x) for x in items]
        vals = [v for v in vals if v is not None]
        return statistics.median(vals) if vals else nan

    for (kind, n, p), g in rows.items():
        runs = g["runs"]
        row = {
            "scenario": kind,
            "n": n,
            "period_ms": p,
            "repeats": len(runs),
            "median_us": med(runs, lambda r: r["median_us"]),
            "mean_us": med(runs, lambda r: r["mean_us"]),
            "sim_over_wall": med(runs, lambda r: r["sim_over_wall"]),
            "cores": med(runs, lambda r: r["cpu"].get("total")),
            "runs_median_us": [round(r["median_us"]) for r in runs],
        }
        for topo in ("router", "peer"):
            fl = g["floor"].get(topo, [])
            row[f"floor_{topo}_us"] = med(fl, lambda f: f["median_us"]) if fl else nan
            row[f"floor_{topo}_cpu_us"] = (
                med(fl, lambda f: f["cpu_per_round_us"].get("total")) if fl else nan
            )
        # the ratio of each run to the floor measured right before it, then the median
        fr = g["floor"].get("router", [])
        ratios = [r["median_us"] / f["median_us"] for r, f in zip(runs, fr)]
        row["ratio"] = statistics.median(ratios) if ratios else nan
        row["cpu_per_tick_us"] = {
            k: med(runs, lambda r, k=k: r.get("cpu_per_tick_us", {}).get(k))
            for k in ("world", "agents", "ground_station", "router", "total")
        }
        mems = [r.get("memory", {}) for r in runs]
        row["memory"] = {
            role: {
                "rss_kb": med(mems, lambda m, role=role: m.get(role, {}).get("rss_kb")),
                "hwm_kb": med(mems, lambda m, role=role: m.get(role, {}).get("hwm_kb")),
            }
            for role in ("world", "agent", "ground_station", "router")
        }
        out.append(row)
    return out


def model_rows(res: dict) -> list:
    """Each work-model floor with the router floor of its repeat (the last one before it)."""
    out = []
    for i, r in enumerate(res["floor"]):
        if "+work" not in r["topology"] or not res.get("model"):
            continue
        near = [
            f
            for f in res["floor"][:i]
            if f["topology"] == "router" and (f["n"], f["period_ms"]) == (r["n"], r["period_ms"])
        ]
        if near:
            out.append(
                {
                    "n": r["n"],
                    "period_ms": r["period_ms"],
                    "model_us": r["median_us"],
                    "floor_us": near[-1]["median_us"],
                    "ratio": r["median_us"] / near[-1]["median_us"],
                    "cpu_us": r["cpu_per_round_us"].get("total", 0),
                }
            )
    return out


def print_report(res: dict) -> None:
    rows = aggregate(res)
    res["aggregate"] = rows
    print()
    print(
        f"machine: {res['machine']['cores']} cores, load {res['machine']['load_start']} -> "
        f"{res['machine'].get('load_end')}, bench {res['machine'].get('bench_wall_s')} s; "
        f"tree {res['machine'].get('tree')}"
    )
    print()
    print(
        "| scenario | N | period | runs | floor router µs | floor peer µs | lockstep µs (median) | "
        "mean µs | ratio (lockstep/floor router) | sim/wall | CPU cores used | goal |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        n = r["n"]
        goal = (
            ("met" if r["ratio"] <= GOAL else "missed")
            if n == 4 and r["scenario"] == "multi" and r["ratio"] == r["ratio"]
            else "-"
        )
        print(
            f"| {r['scenario']} | {n} | {r['period_ms']} ms | {r['repeats']} | "
            f"{r['floor_router_us']:.0f} | {r['floor_peer_us']:.0f} | "
            f"{r['median_us']:.0f} | {r['mean_us']:.0f} | {r['ratio']:.2f} | "
            f"{r['sim_over_wall']:.2f} | {r['cores']:.2f} | {goal} |"
        )
    print()
    print(
        "CPU per tick over the steady window (µs of CPU, all threads; a role's processes "
        "summed), against the floor's CPU per round (router topology):"
    )
    print(
        "| scenario | N | period | world | agents (sum) | ground station | router | total | "
        "floor total | cores used |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        c = r["cpu_per_tick_us"]
        print(
            f"| {r['scenario']} | {r['n']} | {r['period_ms']} ms | {c['world']:.0f} | "
            f"{c['agents']:.0f} | {c['ground_station']:.0f} | {c['router']:.0f} | "
            f"{c['total']:.0f} | {r['floor_router_cpu_us']:.0f} | "
            f"{r['cores']:.2f} of {res['machine']['cores']} |"
        )
    print()
    print(
        "Memory per process (VmRSS, the largest sampled about once a second, and VmHWM, the "
        "peak, from /proc/<pid>/status; agent: the median over the agent processes), MB:"
    )
    print(
        "| scenario | N | period | agent RSS | agent HWM | world RSS | world HWM | "
        "ground station RSS | ground station HWM | router RSS |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        m = r["memory"]

        def mb(role, f):
            v = m[role][f]
            return f"{v / 1024:.0f}" if v == v else "-"

        print(
            f"| {r['scenario']} | {r['n']} | {r['period_ms']} ms | {mb('agent', 'rss_kb')} | "
            f"{mb('agent', 'hwm_kb')} | {mb('world', 'rss_kb')} | {mb('world', 'hwm_kb')} | "
            f"{mb('ground_station', 'rss_kb')} | {mb('ground_station', 'hwm_kb')} | "
            f"{mb('router', 'rss_kb')} |"
        )
    extra = [r for r in res["floor"] if r["topology"] not in ("router", "peer")]
    if extra:
        print()
        print("floor variants:")
        for r in res["floor"]:
            if (r["n"], r["period_ms"], r.get("scenario")) == (
                extra[0]["n"],
                extra[0]["period_ms"],
                extra[0].get("scenario"),
            ):
                print(
                    f"  {r['topology']:12s} N={r['n']} period={r['period_ms']} ms: median "
                    f"{r['median_us']:.0f} µs (p90 {r['p90_us']:.0f}), CPU per round "
                    f"{r['cpu_per_round_us'].get('total', 0):.0f} µs"
                )
    rows = model_rows(res)
    if rows:
        m = res["model"]
        print()
        print(
            f"work model (N={rows[0]['n']}, period {rows[0]['period_ms']} ms): the router "
            f"floor with a passive subscriber of everything (the ground station's transport), "
            f"the publisher burning the world's in-process CPU per tick ({m['world']:.0f} µs) "
            f"before each round and every responder an agent's ({m['agent']:.0f} µs) before "
            f"each reply:"
        )
        for r in rows:
            print(
                f"  {r['model_us']:.0f} µs against the router floor's {r['floor_us']:.0f} µs "
                f"of the same repeat = {r['ratio']:.2f}× (goal for the lockstep: <= {GOAL}×),"
                f" CPU per round {r['cpu_us']:.0f} µs"
            )
    if res.get("live"):
        pairs = res["live"]
        print()
        print(
            "the live view (ground station --live, one real Foxglove client subscribed to "
            "/scene, /tf, /log) against none, back to back:"
        )
        print()
        print("| pair | no live view µs | with a client µs | ratio | CPU µs/tick none | with |")
        print("|---|---|---|---|---|---|")
        for i, r in enumerate(pairs):
            print(
                f"| {i + 1} | {r['none_us']:.0f} | {r['client_us']:.0f} | {r['ratio']:.3f} | "
                f"{r['none_cpu_us']} | {r['client_cpu_us']} |"
            )
        ratios = sorted(r["ratio"] for r in pairs)
        print(
            f"\nmedian ratio {statistics.median(ratios):.3f} over {len(pairs)} pairs "
            "(goal: within 10 %)"
        )
    ok_variants = [r for r in res["variants"] if not r.get("failed")]
    if ok_variants:
        base = res["lockstep"][0] if res["lockstep"] else ok_variants[0]
        print()
        print(
            f"lockstep variants at N={base['n']}, period {base['period_ms']} ms "
            "(flags only, no code change):"
        )
        print("| variant | median µs | mean µs | vs default | CPU µs per tick | cores used |")
        print("|---|---|---|---|---|---|")
        for r in ([base] if res["lockstep"] else []) + res["variants"]:
            if r.get("failed"):
                first = r["failed"].splitlines()[0]
                print(f"| {r['label']} | failed: {first} | | | | |")
                continue
            print(
                f"| {r['label']} | {r['median_us']:.0f} | {r['mean_us']:.0f} | "
                f"{r['median_us'] / base['median_us']:.2f} | "
                f"{r.get('cpu_per_tick_us', {}).get('total', 0):.0f} | "
                f"{r['cpu'].get('total', 0):.2f} |"
            )
    if res.get("trace"):
        tr = res["trace"]["trace"]
        print()
        print(
            f"where a tick goes (traced run N={res['trace']['n']}, period "
            f"{res['trace']['period_ms']} ms, {tr['_ticks']} ticks; medians along the chain of "
            "the agent whose cmd came last; the stages do not add up exactly to the median "
            "period):"
        )
        for name, v in tr.items():
            if not name.startswith("_"):
                print(f"  {name:45s} {v:7.0f} µs")
        print(
            f"  {'(world: put of N senses, first start -> last end)':45s} "
            f"{tr['_world publish of N senses (first put start -> last put end)']:7.0f} µs"
        )
        if tr.get("_direct"):
            print("  (direct receive, no callback: 'publish -> callback' is publish -> loop)")
        print(
            "  last agent share: "
            + ", ".join(f"agent {k}: {v:.0%}" for k, v in tr["_last_agent_share"].items())
        )
    if res.get("profile"):
        pr = res["profile"]
        ticks = pr["run"]["ticks"]
        print()
        print(
            f"profile (cProfile, N={pr['run']['n']}, {ticks} ticks; profiled period median "
            f"{pr['run']['median_us']:.0f} µs):"
        )
        for role in ("world", "agent0", "gs"):
            cum = pr[role + "_cum"]
            per = {k: v / ticks * 1e6 for k, v in cum.items() if not k.startswith("_")}
            print(
                f" {role}: cumulative µs per tick: "
                + ", ".join(f"{k.strip('()')} {v:.0f}" for k, v in per.items() if v > 0)
            )
            print(pr[role])


def _child(argv: list) -> int:
    role = argv[0]
    if role == "_node":
        sep = argv.index("--")
        ap = argparse.ArgumentParser()
        ap.add_argument("--stamps")
        ap.add_argument("--profile")
        ap.add_argument("--trace")
        return node_wrapper(ap.parse_args(argv[1:sep]), argv[sep + 1 :])
    ap = argparse.ArgumentParser()
    ap.add_argument("--mode", required=True)
    ap.add_argument("--connect", action="append")
    ap.add_argument("--listen", action="append")
    ap.add_argument("--lowlatency", action="store_true")
    ap.add_argument("--fifo", action="store_true")
    ap.add_argument("--batch", action="store_true")
    ap.add_argument("--id", type=int)
    ap.add_argument("--reply")
    ap.add_argument("--n", type=int)
    ap.add_argument("--payload")
    ap.add_argument("--rounds", type=int)
    ap.add_argument("--warmup", type=int, default=100)
    ap.add_argument("--result")
    ap.add_argument("--gs", action="store_true")
    ap.add_argument("--work-us", type=float, default=0.0)
    ap.add_argument("--join-timeout", type=float, default=300.0)
    a = ap.parse_args(argv[1:])
    sys.path.insert(0, str(REPO))
    fn = {
        "_floor_responder": floor_responder,
        "_floor_publisher": floor_publisher,
        "_floor_listener": floor_listener,
    }[role]
    return fn(a)


if __name__ == "__main__":
    sys.exit(main())

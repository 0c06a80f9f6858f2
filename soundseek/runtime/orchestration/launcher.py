"""``soundseek run --bus zenoh``: a whole run as separate OS processes on this machine.

It starts a Zenoh router on a free loopback port (plus any ``--listen`` endpoints, so outside
clients can join), then the ground station, every agent and the world as clients of it, waits for
the run to end and returns the ground station's summary. Ctrl-C or SIGTERM stops every process it
started (by pid), the ground station last so that the log is complete. Each process writes its
output to ``DIR/logs/<name>.log``.

A world or a ground station that dies stops the run. An agent that dies does not: the world
brakes it, the others go on, and the launcher reports it, restarts it if ``--restart
on-failure`` says so, and adds what happened to ``summary.json`` (see
:mod:`soundseek.runtime.orchestration.supervision`).

With ``--secure`` the router listens on ``tls/127.0.0.1:<port>`` with mutual TLS and the access
control of :func:`soundseek.runtime.transport.secure.access_control`, and every process connects with its own
certificate (``--certs DIR``: the ones given, else new ones made in ``DIR/secure/``); the
launcher's own progress follower uses the subscribe-only ``tool`` identity.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from soundseek.core.summary import complete
from soundseek.runtime.orchestration.supervision import Crashes, RestartPolicy
from soundseek.runtime.processes.exits import (
    EXIT_FAILED,
    EXIT_INCOMPLETE,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    LOG_FAILED,
)
from soundseek.runtime.processes.kernel_cache import child_command, ensure_compiled
from soundseek.runtime.processes.scripted import KILL
from soundseek.runtime.transport import zconfig


@dataclass(frozen=True)
class RunOptions:
    """How ``run --bus zenoh`` starts its processes; the defaults are the command line's."""

    run: str = "local"  # the run name (the key prefix)
    clock: str = "lockstep"  # or "realtime"
    speed: float = 1.0  # (realtime) sim/wall ratio
    deadline: float = 5.0  # (lockstep) wall seconds before a silent agent brakes
    listen: tuple = ()  # more router endpoints, for outside clients
    gs_priority: str | None = None  # None: by the clock (see gs_priority)
    agent_priority: str | None = None  # None: by the clock (see agent_priority)
    secure: bool = False
    certs: str | None = None  # existing certificates (implies secure)
    log: str = "standard"  # the ground station's --log level
    live: str | None = None  # the ground station's --live HOST:PORT
    restart: RestartPolicy = field(default_factory=RestartPolicy)  # agents that die


class Launch:
    """The processes of one run, by name, each writing to ``OUT/logs/<name>.log``."""

    def __init__(self, out: Path) -> None:
        self.out = out
        self.logs = out / "logs"
        self.logs.mkdir(parents=True, exist_ok=True)
        self.procs: dict = {}

    def start(self, name: str, argv: list) -> subprocess.Popen:
        fh = open(self.logs / f"{name}.log", "wb")
        proc = subprocess.Popen(
            [*child_command(), *argv],  # the installed package, not the cwd's
            stdout=fh,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
        )
        fh.close()
        self.procs[name] = proc
        return proc

    def stop(self, names=None, grace: float = 5.0) -> None:
        """SIGTERM the named processes (all by default), then SIGKILL what is left."""
        names = list(self.procs) if names is None else names
        for n in names:
            p = self.procs.get(n)
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + grace
        for n in names:
            p = self.procs.get(n)
            if p is None:
                continue
            try:
                p.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()

    def kill(self, name: str) -> None:
        """SIGKILL ``name`` (a scripted fault); it is kept as ``<name>-killed``."""
        p = self.procs.get(name)
        if p is None:
            return
        if p.poll() is None:
            p.kill()
            p.wait()
        self.retire(name, "killed")

    def retire(self, name: str, why: str) -> None:
        """Keep the ended process ``name`` as ``<name>-<why>`` (numbered from the second on), so
        that ``name`` can be started again."""
        p = self.procs.pop(name, None)
        if p is None:
            return
        new, k = f"{name}-{why}", 1
        while new in self.procs:
            k += 1
            new = f"{name}-{why}{k}"
        self.procs[new] = p

    def tail(self, name: str, lines: int = 15) -> str:
        try:
            text = (self.logs / f"{name}.log").read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.splitlines()[-lines:])


def wait_port(endpoint: str, timeout: float = 10.0, proc=None) -> None:
    """Wait until something accepts TCP connections on ``tcp/HOST:PORT`` (or ``tls/…``, which
    runs over TCP); with ``proc``, give up as soon as that process has exited."""
    host, port = endpoint.split("/", 1)[1].rsplit(":", 1)
    deadline = time.monotonic() + timeout
    while True:
        try:
            with socket.create_connection((host.strip("[]"), int(port)), timeout=0.2):
                return
        except OSError:
            if proc is not None and proc.poll() is not None:
                raise RuntimeError(
                    f"the router exited ({exit_status(proc.returncode)}) before opening {endpoint}"
                ) from None
            if time.monotonic() > deadline:
                raise TimeoutError(f"the router did not open {endpoint} within {timeout} s")
            time.sleep(0.02)


def scenario_args(scenario_file: Path, run: str, endpoint: str) -> list:
    return [
        "--scenario-file",
        str(scenario_file),
        "--run",
        run,
        "--mode",
        "client",
        "--connect",
        endpoint,
    ]


#: the memory one node process of a run holds of its own (private, resident): numba's library,
#: the kernels, a Zenoh session; measured with some room (benchmarks/HISTORY.md)
NODE_MB = 80


def _available_mb() -> float | None:
    """The memory this machine can give new processes (Linux's MemAvailable), None if unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) / 1024
    except (OSError, ValueError, IndexError):
        pass
    return None


def too_many_processes(n_agents: int, others: int, available_mb: float | None = None) -> str | None:
    """Why this machine cannot carry ``n_agents`` agent processes beside ``others`` more (the
    world, the station, the router), said before anything starts; None if it can. Its memory
    available bounds the count at ``NODE_MB`` each."""
    available = _available_mb() if available_mb is None else available_mb
    if available is None:
        return None
    need = (n_agents + others) * NODE_MB
    if need <= available:
        return None
    most = max(int(available // NODE_MB) - others, 0)
    return (
        f"{n_agents} agent processes need about {need / 1024:.1f} GB ({NODE_MB} MB each, "
        f"with {others} more processes); this machine has {available / 1024:.1f} GB available: "
        f"it carries at most {most} agents as processes (--bus memory runs a team of any size "
        "in one process; `soundseek up --host` spreads one over machines)"
    )


def prepare_certs(opts: RunOptions, out: Path, n_agents: int):
    """The certificates directory of a ``--secure`` run (made if needed); None if not secure.

    Raises :class:`soundseek.runtime.transport.secure.SecureError` with what to do when they cannot be had.
    """
    if not (opts.secure or opts.certs):
        return None
    from soundseek.runtime.transport import secure

    if opts.certs:
        certs = Path(opts.certs)
        missing = secure.missing_certs(certs, n_agents)
        if missing:
            raise secure.SecureError(
                f"{certs} lacks the certificates of {', '.join(missing)}; make them with "
                f"`soundseek certs --out {certs} --agents {n_agents}` (it keeps the CA and the "
                "valid ones)"
            )
    else:
        certs = out / "secure"
        secure.make_certs(certs, n_agents)
    for extra in opts.listen:
        if not extra.startswith(zconfig.SECURE_PROTOCOLS):
            raise secure.SecureError(
                f"--listen {extra}: a secured run listens on tls/HOST:PORT only"
            )
    return certs.resolve()


def faster_than_real_time(opts: RunOptions) -> bool:
    """A realtime clock at ``--speed`` above 1: every process wants that many times the CPU
    time it needs on a real robot, and the world, the clock, must come first."""
    return opts.clock == "realtime" and opts.speed > 1.0


def agent_priority(opts: RunOptions) -> str:
    """The agents' CPU priority in ``run --bus zenoh``: ``--agent-priority``, or by the clock.

    Normal in lockstep (the world waits for every agent, so the agents are the critical path)
    and in realtime at ``--speed`` 1 or below (the agents are the robots' controllers: beside
    other load, at low priority they would starve and their commands come too late to act).
    Idle (``SCHED_IDLE``) faster than real time: the world is the clock there; agents that
    cannot keep up on a shared machine (at ``--speed 20`` four agents want more than two cores)
    would otherwise take its CPU time and slow the clock down (even at nice 19 they did), while
    with the world first they are merely late, which the realtime clock handles (commands held,
    then the failsafe).
    """
    if opts.agent_priority is not None:
        return opts.agent_priority
    return "idle" if faster_than_real_time(opts) else "normal"


def gs_priority(opts: RunOptions) -> str:
    """The ground station's CPU priority in ``run --bus zenoh``: ``--gs-priority``, or by the
    clock. Low in lockstep (it takes the CPU time the lockstep leaves and catches up while the
    world waits for commands) and faster than real time (the world first, as for the agents);
    normal in realtime at ``--speed`` 1 or below, where nothing waits for it and at low priority
    beside other load it fell minutes behind the world."""
    if opts.gs_priority is not None:
        return opts.gs_priority
    return "normal" if opts.clock == "realtime" and not faster_than_real_time(opts) else "low"


def exit_status(returncode: int) -> str:
    """A child's exit as a person reads it: ``status 3``, or ``SIGKILL`` for a signal."""
    if returncode < 0:
        try:
            return signal.Signals(-returncode).name
        except ValueError:
            return f"signal {-returncode}"
    return f"status {returncode}"


@dataclass(frozen=True)
class Outcome:
    """How a ``run --bus zenoh`` ended: its exit status (:mod:`soundseek.runtime.processes.run_description`'s
    table) and the summary (None when none was written)."""

    status: int
    summary: dict | None = None


def run_distributed(s, opts: RunOptions, out: Path, progress=None, faults=None) -> Outcome:
    """Run ``s`` as one OS process per node: the ground station's summary, completed with the
    agents lost (:meth:`Crashes.fields`), and the exit status (a failure is said)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    from soundseek.runtime.transport.router import check_free
    from soundseek.runtime.transport.secure import SecureError

    try:
        certs = prepare_certs(opts, out, s.n_agents)
    except SecureError as exc:
        print(f"soundseek run: {exc}", file=sys.stderr)
        return Outcome(EXIT_USAGE)
    taken = check_free(opts.listen)  # before anything starts
    if taken is not None:
        _say(taken)
        return Outcome(EXIT_USAGE)
    crowded = too_many_processes(s.n_agents, 3)
    if crowded is not None:
        _say(crowded)
        return Outcome(EXIT_USAGE)
    ensure_compiled(s, _say)  # once here, not once per process
    (out / "scenario.json").write_text(json.dumps(s.to_dict(), indent=1))
    summary_path = out / "summary.json"
    if summary_path.exists():
        summary_path.unlink()
    launch = Launch(out)
    crashes = Crashes(opts.restart, time.monotonic())
    interrupted: list = []
    previous = {
        sig: signal.signal(sig, lambda signum, _frame: interrupted.append(signum))
        for sig in (signal.SIGINT, signal.SIGTERM)
    }
    try:
        endpoint = _start_router(launch, opts, certs, s.n_agents)
        if endpoint is None:
            return Outcome(EXIT_USAGE)
        agent_argv = _start_nodes(launch, s, opts, endpoint, certs, faults)
        follower = _follower(opts, endpoint, certs, s, faults)
        sup = _Supervisor(
            launch, follower, crashes, agent_argv, s.n_agents, lockstep=opts.clock != "realtime"
        )
        sup.run(progress, interrupted)
        _shut_down(launch, interrupted)
        sup.settle()
        follower.close()
        launch.stop(["router"])
    finally:
        launch.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    signalled = any(isinstance(x, int) for x in interrupted)  # (failures said so)
    if not summary_path.exists():
        if signalled:
            _say(f"interrupted: every process stopped; {_kept(launch)}")
            return Outcome(EXIT_INTERRUPTED)
        _say(
            f"no summary was written; see the logs in {launch.logs}:\n"
            f"{launch.tail('ground_station')}"
        )
        return Outcome(EXIT_FAILED)
    summary = json.loads(summary_path.read_text())
    summary = complete(summary, **crashes.fields(summary))
    tmp = summary_path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(summary, indent=1))
    tmp.replace(summary_path)
    if signalled:
        _say(f"interrupted: every process stopped; the summary of the run: {summary_path}")
        return Outcome(EXIT_INTERRUPTED, summary)
    if summary.get("log_error"):  # the ground station's log failed (a full disk)
        return Outcome(LOG_FAILED, summary)
    return Outcome(EXIT_INCOMPLETE if summary.get("incomplete") else EXIT_OK, summary)


def _kept(launch: Launch) -> str:
    """What an interrupted run keeps, in words."""
    mcap = launch.out / "run.mcap"
    if mcap.exists():
        return (
            f"kept: {mcap} (what was logged, its /summary marked interrupted) and the logs "
            f"in {launch.logs}; no summary.json (the run did not end)"
        )
    return f"kept: the logs in {launch.logs}"


def _start_router(launch: Launch, opts: RunOptions, certs, n_agents: int) -> str | None:
    """A router on a free loopback port (and ``opts.listen``): its endpoint, or None (said why)."""
    endpoint = zconfig.free_tcp_endpoint(protocol="tcp" if certs is None else "tls")
    argv = ["router", "--listen", endpoint]
    for extra in opts.listen:
        argv += ["--listen", extra]
    if certs is not None:
        argv += ["--certs", str(certs), "--run", opts.run, "--agents", str(n_agents)]
    router = launch.start("router", argv)
    try:
        wait_port(endpoint, timeout=30.0, proc=router)  # (python starts slowly on busy cores)
    except (RuntimeError, TimeoutError) as exc:
        print(f"soundseek run: {exc}:\n{launch.tail('router')}", file=sys.stderr)
        return None
    return endpoint


def _start_nodes(
    launch: Launch, s, opts: RunOptions, endpoint: str, certs, faults
) -> Callable[[int], list]:
    """The ground station, every agent and the world, as clients of the router; returns the
    command line of agent ``a`` (to restart it)."""
    out = launch.out
    common = scenario_args(out / "scenario.json", opts.run, endpoint)
    if certs is not None:
        common += ["--certs", str(certs)]  # each process picks its own identity
    if faults is not None:
        faults_file = out / "faults.toml"
        faults_file.write_text(faults.source)
        common += ["--faults", str(faults_file)]
    live = ["--live", opts.live] if opts.live else []
    launch.start(
        "ground_station",
        [
            "ground-station",
            *common,
            "--out",
            str(out),
            "--priority",
            gs_priority(opts),
            "--log",
            opts.log,
            *live,
        ],
    )
    agent_common = [*common, "--priority", agent_priority(opts)]

    def agent_argv(a: int) -> list:
        return ["agent", *agent_common, "--id", str(a)]

    for a in range(s.n_agents):
        launch.start(f"agent{a}", agent_argv(a))
    launch.start(
        "world",
        [
            "world",
            *common,
            "--clock",
            opts.clock,
            "--speed",
            str(opts.speed),
            "--deadline",
            str(opts.deadline),
        ],
    )
    return agent_argv


def _follower(opts: RunOptions, endpoint: str, certs, s, faults):
    """A follower of the world: sim times for the reports, scripted kills, the progress line."""
    from soundseek.runtime.orchestration.follow import WorldFollower

    tls = None
    if certs is not None:
        from soundseek.runtime.transport.secure import TOOL, tls_files

        tls = tls_files(certs, TOOL)
    return WorldFollower(endpoint, opts.run, s, faults, tls)


def _say(line: str) -> None:
    """One line on stderr (over the progress line, on a terminal)."""
    lead = "\r\x1b[K" if sys.stderr.isatty() else ""
    print(f"{lead}soundseek run: {line}", file=sys.stderr, flush=True)


class _Supervisor:
    """Follows the run's processes until the ground station ends, a process the run cannot do
    without fails, or a signal comes: the progress line, the scripted kills and restarts, and
    the agents lost (reported, restarted by the policy) — real processes, real signals."""

    def __init__(
        self,
        launch: Launch,
        follower,
        crashes: Crashes,
        agent_argv: Callable[[int], list],
        n_agents: int,
        lockstep: bool,
    ) -> None:
        self.launch = launch
        self.follower = follower
        self.crashes = crashes
        self.agent_argv = agent_argv
        self.n_agents = n_agents
        self.lockstep = lockstep

    def run(self, progress, interrupted: list) -> None:
        gs = self.launch.procs["ground_station"]
        while not interrupted:
            t, actions = self.follower.pump()
            if t is not None and progress is not None:
                progress(t)
            self._scripted(actions)
            if gs.poll() is not None:
                # the log is gone early (or failed: a full disk; its summary says so); an
                # incomplete run's station ends with EXIT_INCOMPLETE after its summary
                ended = gs.returncode in (0, EXIT_INCOMPLETE)
                if not ended or not (self.launch.out / "summary.json").exists():
                    if gs.returncode == LOG_FAILED:  # its one line says why (a full disk)
                        _say(self.launch.tail("ground_station", 1))
                    _say(
                        f"the ground station exited with {exit_status(gs.returncode)} before "
                        f"the run ended: stopping every process; "
                        f"{self.launch.out / 'run.mcap'} keeps what it had logged"
                    )
                    interrupted.append("ground station lost")
                else:
                    self._notice_exits(time.monotonic())  # agents lost at the very end
                return
            failure = _world_failure(self.launch) or self._agents()
            if failure is not None:
                interrupted.append(failure)
                return
            time.sleep(0.05)

    def _scripted(self, events) -> None:
        """The faults file's kills and restarts, as the world carries them out (typed, guarded
        and checked against the faults file by the follower)."""
        for e in events:
            name = f"agent{e.agent}"
            if e.action == KILL:
                self.crashes.scripted_kill(e.agent)
                self.launch.kill(name)
                _say(f"agent {e.agent} killed at sim time {e.t:.2f} s (the faults file)")
                continue
            p = self.launch.procs.get(name)
            if p is not None and p.poll() is None:  # (its kill came too late: start it anew)
                self.launch.kill(name)
            self.launch.retire(name, "lost")
            self.crashes.scripted_restart(e.agent, self.follower.view)
            self.launch.start(name, self.agent_argv(e.agent))
            _say(f"agent {e.agent} restarted at sim time {e.t:.2f} s (the faults file)")

    def _agents(self) -> str | None:
        """Notice the agents that died, report them, restart those the policy restarts; why the
        run must stop, if it must."""
        view, now, crashes = self.follower.view, time.monotonic(), self.crashes
        running = self._notice_exits(now)
        for line in crashes.report(view, now) + crashes.rejoins(view):
            _say(line)
        for a in crashes.restarts_due(view, now):
            self.launch.start(f"agent{a}", self.agent_argv(a))
            running.add(a)
        reason = crashes.stop_reason(running, view, self.lockstep)
        if reason is not None:
            _say(f"{reason}: stopping every process")
        return reason

    def _notice_exits(self, now: float) -> set:
        """Record the agent processes that ended in error since the last call; the ids of
        those still running."""
        running = set()
        for a in range(self.n_agents):
            p = self.launch.procs.get(f"agent{a}")
            if p is None:
                continue
            rc = p.poll()
            if rc is None:
                running.add(a)
            elif rc != 0:
                self.crashes.exited(a, exit_status(rc), now)
                self.launch.retire(f"agent{a}", "lost")
        return running

    def settle(self) -> None:
        """Report the losses still waiting for the world's word (the run is over)."""
        self.follower.pump()
        for line in self.crashes.report(self.follower.view, float("inf")):
            _say(line)


def _world_failure(launch: Launch) -> str | None:
    """The world process exited in error (the agents would wait for it forever); an end with
    agents missing (:data:`~soundseek.runtime.processes.exits.EXIT_INCOMPLETE`) is not one."""
    p = launch.procs["world"]
    if p.poll() not in (None, 0, EXIT_INCOMPLETE):
        _say(
            f"the world process exited with {exit_status(p.returncode)}: stopping every "
            f"process:\n"
            f"{launch.tail('world')}"
        )
        return "world failed"
    return None


def _shut_down(launch: Launch, interrupted: list) -> None:
    """The world and the agents first, the ground station (the log) last."""
    others = [n for n in launch.procs if n not in ("ground_station", "router")]
    if interrupted:
        launch.stop(others)
        launch.stop(["ground_station"])
        return
    for n in others:
        try:
            launch.procs[n].wait(15.0)
        except subprocess.TimeoutExpired:
            launch.stop([n])

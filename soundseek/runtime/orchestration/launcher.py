"""``soundseek run --bus zenoh``: a whole run as separate OS processes on this machine.

It starts a Zenoh router on a free loopback port (plus any ``--listen`` endpoints, so outside
clients can join), then the ground station, every agent and the world as clients of it, waits for
the run to end and returns the ground station's summary. The processes are started, followed and
stopped by the process group ``soundseek up`` uses
(:mod:`soundseek.runtime.orchestration.group`), with every process on this host. Ctrl-C or
SIGTERM stops every process it started (by pid), the ground station last so that the log is
complete. Each process writes its output to ``DIR/logs/<name>.log``.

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
import socket
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from soundseek.runtime.orchestration.group import (
    ROUTER,
    STATION,
    WORLD,
    ProcessGroup,
    Supervisor,
    agent_name,
    exit_status,
    stop_on_signals,
)
from soundseek.runtime.orchestration.supervision import Crashes, RestartPolicy
from soundseek.runtime.processes.exits import EXIT_INTERRUPTED, EXIT_USAGE
from soundseek.runtime.processes.kernel_cache import ensure_compiled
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
    keep_audio: tuple = ()  # the ground station's --keep-audio agents
    live: str | None = None  # the ground station's --live HOST:PORT
    restart: RestartPolicy = field(default_factory=RestartPolicy)  # agents that die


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


@dataclass(frozen=True)
class Outcome:
    """How a ``run --bus zenoh`` ended: its exit status (:mod:`soundseek.runtime.processes.run_description`'s
    table) and the summary (None when none was written)."""

    status: int
    summary: dict | None = None


def run_distributed(s, opts: RunOptions, out: Path, progress=None, faults=None) -> Outcome:
    """Run ``s`` as one OS process per node, every process on this host, through the process
    group ``up`` uses (:mod:`soundseek.runtime.orchestration.group`): the ground station's
    summary, completed with the agents lost (:meth:`Crashes.fields`), and the exit status (a
    failure is said)."""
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
    group = ProcessGroup(out / "logs")
    crashes = Crashes(opts.restart, time.monotonic())
    with stop_on_signals() as interrupted:
        try:
            endpoint = _start_router(group, opts, certs, s.n_agents)
            if endpoint is None:
                return Outcome(EXIT_USAGE)
            agents = _start_nodes(group, out, s, opts, endpoint, certs, faults)
            follower = _follower(opts, endpoint, certs, s, faults)
            sup = Supervisor(
                group,
                agents,
                crashes,
                follower,
                _say,
                lockstep=opts.clock != "realtime",
                whole_run=True,
                out=out,
            )
            sup.follow(interrupted, progress)
            sup.shut_down()
            sup.settle()
            follower.close()
            group.stop([ROUTER])
        finally:
            group.stop()
    summary = sup.summary()
    status = sup.status(interrupted, summary)
    if status == EXIT_INTERRUPTED:
        where = f"the summary of the run: {summary_path}" if summary else sup.kept()
        _say(f"interrupted: every process stopped; {where}")
    elif summary is None:
        _say(f"no summary was written; see the logs in {group.logs}:\n{group.tail(STATION)}")
    return Outcome(status, summary)


def _start_router(group: ProcessGroup, opts: RunOptions, certs, n_agents: int) -> str | None:
    """A router on a free loopback port (and ``opts.listen``): its endpoint, or None (said why)."""
    endpoint = zconfig.free_tcp_endpoint(protocol="tcp" if certs is None else "tls")
    argv = ["router", "--listen", endpoint]
    for extra in opts.listen:
        argv += ["--listen", extra]
    if certs is not None:
        argv += ["--certs", str(certs), "--run", opts.run, "--agents", str(n_agents)]
    router = group.start(ROUTER, argv)
    try:
        wait_port(endpoint, timeout=30.0, proc=router)  # (python starts slowly on busy cores)
    except (RuntimeError, TimeoutError) as exc:
        print(f"soundseek run: {exc}:\n{group.tail(ROUTER)}", file=sys.stderr)
        return None
    return endpoint


def _start_nodes(
    group: ProcessGroup, out: Path, s, opts: RunOptions, endpoint: str, certs, faults
) -> dict:
    """The ground station, every agent and the world, as clients of the router; returns agent
    id -> its command line (to restart it)."""
    common = scenario_args(out / "scenario.json", opts.run, endpoint)
    if certs is not None:
        common += ["--certs", str(certs)]  # each process picks its own identity
    if faults is not None:
        faults_file = out / "faults.toml"
        faults_file.write_text(faults.source)
        common += ["--faults", str(faults_file)]
    live = ["--live", opts.live] if opts.live else []
    if opts.keep_audio:
        live += ["--keep-audio", ",".join(map(str, opts.keep_audio))]
    group.start(
        STATION,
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
    agents = {a: ["agent", *agent_common, "--id", str(a)] for a in range(s.n_agents)}
    for a, argv in agents.items():
        group.start(agent_name(a), argv)
    group.start(
        WORLD,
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
    return agents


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

"""The ``soundseek`` command line: runs, the paper's tables, plots, and the distributed processes."""

from __future__ import annotations

import argparse
import logging
import math
import os
import sys
from pathlib import Path

from soundseek import __version__
from soundseek.core import params
from soundseek.runtime import zconfig
from soundseek.runtime.priority import PRIORITIES

CLOCKS = ("lockstep", "realtime")
#: the exit status of ``run`` whose summary was written but lacks an agent's final state (an
#: agent process was lost and did not come back)
INCOMPLETE = 3


# ------------------------------------------------------------------ checks of option values
def _checked(kind, ok, expected: str):
    """An option type: ``kind(text)`` if ``ok`` accepts it, else argparse's one-line error."""

    def convert(text: str):
        try:
            value = kind(text)
        except ValueError:
            value = None
        if value is None or not ok(value):
            raise argparse.ArgumentTypeError(f"expected {expected}, not {text!r}")
        return value

    return convert


_positive = _checked(float, lambda v: 0 < v < math.inf, "a positive number")
_seed = _checked(int, lambda v: v >= 0, "a whole number >= 0")
_count = _seed
_seconds = _checked(float, lambda v: 0 <= v < math.inf, "a number of seconds >= 0")


def _directory(text: str) -> str:
    if Path(text).exists() and not Path(text).is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a file, not a directory")
    return text


def _bad_input(message: str) -> SystemExit:
    """A one-line error for bad input (print it, then raise what this returns): exit status 2."""
    print(message, file=sys.stderr)
    return SystemExit(2)


def _out_dir(path: str, command: str) -> Path:
    """``--out``, made if need be and checked writable (a file made and removed in it), so
    that a directory the run cannot write is one line before the run starts."""
    import tempfile

    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise _bad_input(f"soundseek {command}: cannot make --out {path}: {exc.strerror}")
    try:
        with tempfile.TemporaryFile(dir=out, prefix=".soundseek-write-check-"):
            pass
    except OSError as exc:
        raise _bad_input(f"soundseek {command}: cannot write in --out {path}: {exc.strerror}")
    return out


# ------------------------------------------------------------------ the scenario
def build_scenario(args) -> params.Scenario:
    """The scenario from --scenario-file (if any), then the command-line overrides."""
    try:
        if args.scenario_file:
            s = params.load_scenario(args.scenario_file, kind=args.scenario)
        else:
            s = params.Scenario(kind=args.scenario or params.MULTI)
        kind = s.kind
        changes = {}
        if args.seed is not None:
            changes["seed"] = args.seed
        if args.control_period is not None:
            changes["physics__control_period_ms"] = args.control_period
        if args.doa_noise is not None:
            changes["estimation__doa_noise"] = args.doa_noise
        if kind == params.MULTI:
            if args.targets is not None:
                changes["multi__n_targets"] = args.targets
                changes["multi__targets"] = None
            if args.agents is not None:
                changes["multi__n_agents"] = args.agents
            if args.duration is not None:
                changes["multi__duration"] = args.duration
        else:
            if args.targets not in (None, 1):
                raise ValueError("the single-source scenario has exactly one target")
            if args.agents not in (None, 4):
                raise ValueError("the single-source scenario is a formation of exactly 4 agents")
            if args.duration is not None:
                changes["single__time_limit"] = args.duration
        # the measurement noise (SPEC, eq. 4) is every agent's, in both scenarios
        if args.sigma_d2 is not None:
            changes["estimation__sigma_d2"] = args.sigma_d2
        if args.k_theta is not None:
            changes["estimation__k_theta"] = args.k_theta
        if getattr(args, "sensing", None) is not None:
            changes["sensing__mode"] = args.sensing
        s = s.replace(**changes) if changes else s
        if s.sensing.audio:  # (imported here: the compiled kernels load with it)
            from soundseek.model import audio

            audio.check_inputs(s)
        return s
    except (ValueError, TypeError) as exc:
        raise _bad_input(f"soundseek: bad scenario: {exc}")


def _faults(args, s):
    """The fault plan of ``--faults FILE`` (None without), checked before anything starts."""
    if not args.faults:
        return None
    from soundseek.core.faults import FaultsError, load_faults

    try:
        return load_faults(args.faults, s.n_agents, s.end_time)
    except FaultsError as exc:
        raise _bad_input(f"soundseek: bad faults file: {exc}")


# ------------------------------------------------------------------ shared option groups
def _add_run_args(p) -> None:
    """The scenario, the run's name and its faults: every command that takes part in a run."""
    p.add_argument(
        "--scenario",
        choices=[params.SINGLE, params.MULTI],
        default=None,
        help="which setup of the paper (default: multi, or the scenario file's)",
    )
    p.add_argument("--scenario-file", help="TOML/JSON scenario (see deploy/scenarios/)")
    p.add_argument("--targets", type=int, help="number of sources (multi)")
    p.add_argument("--agents", type=int, help="number of explorers (multi; default 4)")
    p.add_argument("--seed", type=int, help="run seed (default 0)")
    p.add_argument(
        "--duration",
        type=float,
        help="sim seconds: run length (multi, default 1000) or time limit (single)",
    )
    p.add_argument(
        "--control-period",
        type=int,
        metavar="MS",
        help="control period in ms, a whole number of 1 ms physics steps (default 10)",
    )
    p.add_argument("--doa-noise", choices=params.SAMPLERS, help="DoA noise sampler")
    p.add_argument("--sigma-d2", type=float, help="step noise variance σ_d² [m²] (default 0.01)")
    p.add_argument("--k-theta", type=float, help="DoA concentration k_θ (default 100)")
    p.add_argument(
        "--sensing",
        choices=params.SENSINGS,
        help="ideal: the paper's intensities and noisy DoA (default); audio: microphone frames, "
        "DoA and intensities estimated from them (needs a control period that holds a frame)",
    )
    p.add_argument("--run", default="local", help="run name (the key prefix)")
    p.add_argument("--faults", metavar="FILE.toml", help="communication faults to inject")


def _add_clock_args(p, zenoh_only: bool = False) -> None:
    """``--clock``, ``--speed`` and ``--deadline`` (``zenoh_only``: for ``--bus zenoh``)."""
    z = "zenoh, " if zenoh_only else ""
    p.add_argument(
        "--clock",
        choices=CLOCKS,
        default="lockstep",
        help=f"({z}default lockstep) lockstep: a period advances when every live "
        "agent's command has come, deterministic; realtime: wall-clock paced",
    )
    p.add_argument(
        "--speed", type=_positive, default=1.0, help=f"({z}realtime) sim/wall ratio (default 1)"
    )
    p.add_argument(
        "--deadline",
        type=float,
        default=5.0,
        help=f"({z}lockstep) wall seconds a tick waits for a live agent's command "
        "before braking that agent (default 5)",
    )


def _add_node_args(p) -> None:
    """What every node process takes: the run, the Zenoh flags and its CPU priority."""
    _add_run_args(p)
    zconfig.add_zenoh_args(p)
    p.add_argument(
        "--priority",
        choices=PRIORITIES,
        default="normal",
        help="CPU priority of this process: normal; low (nice 19); idle "
        "(Linux SCHED_IDLE: only CPU time nothing else wants). On a shared "
        "machine a ground station at low priority slows the lockstep down "
        "less, and agents at low priority let a realtime world keep its "
        "pace",
    )


def _add_log_args(p) -> None:
    """``--log`` and ``--live``: what the ground station keeps and what it serves live."""
    from ground_station import levels

    p.add_argument(
        "--log",
        choices=levels.LEVELS,
        default=levels.DEFAULT,
        help="what run.mcap keeps (default standard): full, every message; standard, "
        "all but the per-period sense messages; light, what Foxglove shows and "
        "the low-rate raw channels. Every level gives the same summary",
    )
    from ground_station.live import DEFAULT_HOST, DEFAULT_PORT

    p.add_argument(
        "--live",
        metavar="[HOST:]PORT",
        nargs="?",
        const=f"{DEFAULT_HOST}:{DEFAULT_PORT}",
        help="serve the run live over the Foxglove WebSocket protocol while it runs "
        f"(Foxglove: Open connection, ws://HOST:PORT); --live alone: {DEFAULT_HOST}:"
        f"{DEFAULT_PORT}, as Foxglove's bridge; HOST defaults to {DEFAULT_HOST}. Any other "
        "host serves every live channel to whoever can reach it, without authentication",
    )


def _live_address(args, command: str):
    """(host, port) of ``--live`` (None without it); a bad one: a one-line error, exit 2."""
    if args.live is None:
        return None
    from ground_station.live import LiveError, parse_address

    try:
        return parse_address(args.live)
    except LiveError as exc:
        raise _bad_input(f"soundseek {command}: --live {args.live}: {exc}")


def _start_live(args, command: str):
    """The :class:`~ground_station.live.LiveView` of ``--live`` (None without it), serving
    before the run starts; a bad address or a taken port: a one-line error, exit 2."""
    address = _live_address(args, command)
    if address is None:
        return None
    from ground_station.live import LiveError, LiveView

    try:
        view = LiveView(*address)
    except LiveError as exc:
        raise _bad_input(f"soundseek {command}: --live {args.live}: {exc}")
    _say_live(command, view.host, view.url)
    return view


def _say_live(command: str, host: str, url: str) -> None:
    from ground_station.live import exposure_warning

    warning = exposure_warning(host)
    if warning:
        print(f"soundseek {command}: {warning}", file=sys.stderr)
    print(
        f"live view: {url}  (Foxglove: Open connection > {url}; layout "
        "deploy/foxglove/soundseek-layout.json)",
        flush=True,
    )


# ------------------------------------------------------------------ run
def _add_run(sub) -> None:
    p = sub.add_parser("run", help="run one scenario end to end and write summary.json")
    _add_run_args(p)
    p.add_argument("--out", required=True, type=_directory, help="output directory")
    _add_log_args(p)
    p.add_argument(
        "--bus",
        choices=["memory", "zenoh"],
        default="memory",
        help="memory: all nodes in this process; zenoh: one OS process each",
    )
    p.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="(zenoh) also make the run reachable on this endpoint",
    )
    _add_clock_args(p, zenoh_only=True)
    p.add_argument(
        "--gs-priority",
        choices=PRIORITIES,
        default=None,
        help="(zenoh) CPU priority of the ground-station process (default: low, nice 19, "
        "with the lockstep clock, so that on a shared machine the log takes the CPU time "
        "the lockstep leaves, and faster than real time; normal in realtime at --speed 1 "
        "or below; see `soundseek ground-station --help`)",
    )
    p.add_argument(
        "--agent-priority",
        choices=PRIORITIES,
        default=None,
        help="(zenoh) CPU priority of the agent processes (default: normal; idle with the "
        "realtime clock above --speed 1, so that the world, which is the clock, never "
        "waits for a core behind agents that cannot keep up)",
    )
    p.add_argument(
        "--secure",
        action="store_true",
        help="(zenoh) mutual TLS and the router's access control, each process "
        "with its own certificate (see deploy/secure/README.md)",
    )
    p.add_argument(
        "--certs",
        metavar="DIR",
        help="(implies --secure) existing certificates from `soundseek certs` "
        "(default: new ones in OUT/secure/)",
    )
    _add_restart_args(p)
    p.set_defaults(func=_cmd_run)


def _add_restart_args(p) -> None:
    """What ``run --bus zenoh`` does with an agent process that dies (see README, "Distributed
    runs")."""
    from soundseek.runtime.supervision import NEVER, RESTART_POLICIES

    p.add_argument(
        "--restart",
        choices=RESTART_POLICIES,
        default=NEVER,
        help="(zenoh) an agent process that dies (a non-zero exit or a signal): "
        "never (default) leaves it braked where it stopped and the run goes on "
        "without it; on-failure starts it again, and it rejoins with the "
        "team's map. Either way the summary names it",
    )
    p.add_argument(
        "--restart-delay",
        type=_seconds,
        default=1.0,
        metavar="SECONDS",
        help="(zenoh, on-failure) wall seconds before a restart (default 1)",
    )
    p.add_argument(
        "--max-restarts",
        type=_count,
        default=3,
        metavar="N",
        help="(zenoh, on-failure) restarts per agent; then the run goes on without it (default 3)",
    )


def run_options(args):
    """The :class:`~soundseek.runtime.launcher.RunOptions` of ``run --bus zenoh``."""
    from soundseek.runtime.launcher import RunOptions
    from soundseek.runtime.supervision import RestartPolicy

    return RunOptions(
        run=args.run,
        clock=args.clock,
        speed=args.speed,
        deadline=args.deadline,
        listen=tuple(args.listen or ()),
        gs_priority=args.gs_priority,
        agent_priority=args.agent_priority,
        secure=args.secure,
        certs=args.certs,
        log=args.log,
        live=getattr(args, "live_address", None),
        restart=RestartPolicy(args.restart, args.restart_delay, args.max_restarts),
    )


def _cmd_run(args) -> int:
    from soundseek.app.progress import Progress

    s = build_scenario(args)
    plan = _faults(args, s)
    if (args.secure or args.certs) and args.bus != "zenoh":
        raise SystemExit("soundseek run: --secure and --certs need --bus zenoh")
    if args.restart != "never" and args.bus != "zenoh":
        raise SystemExit(
            "soundseek run: --restart needs --bus zenoh (in one process nothing can die alone)"
        )
    from soundseek.app.inputs import not_for_memory_bus

    why = not_for_memory_bus(args)
    if why is not None:
        raise _bad_input(f"soundseek run: {why}")
    out = _out_dir(args.out, "run")
    live = _start_live(args, "run") if args.bus == "memory" else _check_live(args)
    prog = Progress(1, f"run {s.kind}", sim_total=s.end_time)
    if args.bus == "memory":
        from ground_station.mcap_log import LogWriteError
        from ground_station.node import MessageCounts
        from ground_station.recorder import Recorder, RecorderOptions
        from soundseek.runtime.engine import run_memory
        from soundseek.runtime.logfail import stop_on_log_failure

        counts = MessageCounts()
        rec = None
        try:
            rec = Recorder(
                out / "run.mcap",
                s,
                args.run,
                RecorderOptions(level=args.log),
                counts=counts,
                live=live,
            )
            summary = run_memory(
                s,
                run=args.run,
                out_dir=out,
                recorder=rec,
                counts=counts,
                progress=lambda t: prog.update(0, t),
                faults=plan,
            )
        except LogWriteError as exc:  # a full disk: the run stops, what fits is kept
            prog.close()
            return stop_on_log_failure(exc, rec, out, "run")
        finally:
            if live is not None:
                live.close()
    else:
        from soundseek.runtime.launcher import run_distributed

        outcome = run_distributed(
            s, run_options(args), out, progress=lambda t: prog.update(0, t), faults=plan
        )
        prog.close()
        if outcome.summary is not None:
            _print_summary(outcome.summary, out)
        return outcome.status
    prog.close()
    if summary is None:
        return 1
    _print_summary(summary, out)
    if summary.get("log_error"):  # the ground station's log failed (a full disk)
        from soundseek.runtime.logfail import LOG_FAILED

        return LOG_FAILED
    return INCOMPLETE if summary.get("incomplete") else 0


def _check_live(args) -> None:
    """``run --bus zenoh --live``: the ground-station process serves it; checked here first, so
    that a bad address or a taken port stops the run before it starts (exit 2)."""
    address = _live_address(args, "run")
    if address is None:
        return
    from ground_station.live import LiveError, check_address

    host, port = address
    if port == 0:
        raise _bad_input("soundseek run: --live with --bus zenoh needs a port number (not 0)")
    try:
        check_address(host, port)
    except LiveError as exc:
        raise _bad_input(f"soundseek run: --live {args.live}: {exc}")
    args.live_address = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
    _say_live("run", host, f"ws://{args.live_address}")


def _print_summary(summary: dict, out: Path) -> None:
    for m in summary.get("agents_missing", ()):
        print(f"agent {m['agent']} missing from the run: {m['detail']}")
    if summary.get("abandoned") or "digest" not in summary:
        if summary.get("abandoned"):
            print(f"run abandoned: {summary['abandoned']}")
        else:  # the run stopped before its end (its log failed)
            print(f"run stopped at sim time {summary.get('sim_time', 0.0):.3f} s")
        print(f"summary: {out / 'summary.json'}")
        return
    if summary["scenario"] == params.SINGLE:
        ts = summary.get("t_s")
        res = f"t_s = {ts:.3f} s" if ts is not None else "not converged"
        print(
            f"single source: {res}, {summary.get('switches')} switches, final distance "
            f"{summary.get('final_distance'):.4f} m, sim time {summary['sim_time']:.1f} s"
        )
    else:
        print(
            f"multi source: located {summary['located']} of {len(summary['targets'])} targets, "
            f"{len(summary['detections'])} detections, {len(summary['areas'])} explored areas, "
            f"sim time {summary['sim_time']:.1f} s"
        )
    print(f"digest {summary['digest']}")
    from soundseek.app.faultlines import fault_lines

    for line in fault_lines(summary.get("faults")):
        print(line)
    for lost in summary.get("agents_lost", ()):
        fate = "came back" if lost["finished"] else "did not come back"
        print(
            f"agent {lost['agent']} lost ({lost['how']}), restarted {lost['restarts']} "
            f"times, {fate}"
        )
    if summary.get("incomplete"):
        print(
            f"incomplete: agents reporting {summary['agents_reporting']} (exit status {INCOMPLETE})"
        )
    print(f"summary: {out / 'summary.json'}")
    if (out / "run.mcap").exists():
        print(
            f"log: {out / 'run.mcap'}  (open it in Foxglove: File > Open local file; "
            f"figures: soundseek plot {out / 'run.mcap'} --out {out})"
        )


# ------------------------------------------------------------------ the node processes
def _node_process(args, name: str, ident=None):
    """The :class:`~soundseek.runtime.processes.NodeProcess` of a world, agent or ground station."""
    from soundseek.runtime.processes import NodeProcess
    from soundseek.runtime.secure import identity_warning, process_identity

    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(message)s")
    if name == "world" or _scenario_given(args):
        s = build_scenario(args)
        plan = _faults(args, s)
    else:  # fetched from the world once the session is open
        if args.faults:
            raise _bad_input(
                f"soundseek {name}: --faults needs the scenario too (or neither: both are "
                "fetched from the world)"
            )
        s = plan = None
    identity = process_identity(name, ident)  # with --certs DIR: world, ground-station, agent-<id>
    try:
        config = zconfig.config_from_args(args, identity=identity)
        tls = zconfig.tls_from_args(args, identity)
    except ValueError as exc:
        raise SystemExit(f"soundseek {name}: {exc}")
    warning = identity_warning(tls, identity) if tls is not None else None
    if warning:
        print(f"soundseek {name}: warning: {warning}", file=sys.stderr)
    return NodeProcess(
        name,
        args.run,
        s,
        config,
        faults=plan,
        connect=tuple(args.connect or ()),
        priority=args.priority,
        world_timeout=getattr(args, "world_timeout", 120.0),
    )


#: the options that make up a scenario (a node given none of them fetches the world's)
_SCENARIO_OPTIONS = (
    "scenario",
    "scenario_file",
    "targets",
    "agents",
    "seed",
    "duration",
    "control_period",
    "doa_noise",
    "sigma_d2",
    "k_theta",
    "sensing",
)


def _scenario_given(args) -> bool:
    return any(getattr(args, o, None) is not None for o in _SCENARIO_OPTIONS)


def _add_world_timeout(p) -> None:
    p.add_argument(
        "--world-timeout",
        type=_positive,
        default=120.0,
        metavar="SECONDS",
        help="wall seconds to wait for the world (its scenario, its run) before giving up "
        "with exit status 4; said every 5 s while waiting (default 120). Without a "
        "scenario of its own, the process fetches the world's",
    )


def _add_world(sub) -> None:
    p = sub.add_parser("world", help="the world process (bodies, sources, acoustics, clock)")
    _add_node_args(p)
    p.add_argument(
        "--join-timeout",
        type=float,
        default=30.0,
        help="wall seconds to wait at start for every expected agent (and the ground "
        "station) before giving up, naming the missing ones (default 30)",
    )
    p.add_argument("--no-wait-gs", action="store_true", help="start without a ground station")
    _add_clock_args(p)
    p.set_defaults(func=_cmd_world)


def _cmd_world(args) -> int:
    from soundseek.runtime.processes import WorldOptions, run_world
    from world.node import WorldNode

    proc = _node_process(args, "world")
    realtime = args.clock == "realtime"
    opts = WorldOptions(
        realtime=realtime,
        speed=args.speed,
        deadline=args.deadline,
        join_timeout=args.join_timeout,
        wait_for_gs=not args.no_wait_gs,
    )
    return run_world(
        proc,
        lambda proc: WorldNode(proc.scenario, proc.run, realtime=realtime, faults=proc.faults),
        opts,
    )


def _add_agent(sub) -> None:
    p = sub.add_parser("agent", help="one agent process")
    _add_node_args(p)
    p.add_argument("--id", type=int, required=True, help="agent id, 0-based")
    _add_world_timeout(p)
    p.set_defaults(func=_cmd_agent)


def _cmd_agent(args) -> int:
    from agent.node import agent_node
    from soundseek.runtime.engine import agent_faults
    from soundseek.runtime.processes import run_agent

    proc = _node_process(args, "agent", args.id)

    def build(proc):
        faults = agent_faults(proc.faults, proc.scenario.seed, args.id)
        try:
            return agent_node(proc.scenario, proc.run, args.id, fault_model=faults)
        except ValueError as exc:
            raise SystemExit(f"soundseek agent: {exc}")

    return run_agent(proc, build, args.id)


def _add_ground_station(sub) -> None:
    p = sub.add_parser("ground-station", help="the ground-station process (log, summary)")
    _add_node_args(p)
    p.add_argument(
        "--out", required=True, type=_directory, help="directory for run.mcap and summary.json"
    )
    _add_log_args(p)
    _add_world_timeout(p)
    p.set_defaults(func=_cmd_ground_station)


def _cmd_ground_station(args) -> int:
    from ground_station.node import GroundStation, MessageCounts
    from ground_station.recorder import Recorder, RecorderOptions
    from soundseek.runtime.processes import run_ground_station

    proc = _node_process(args, "ground-station")
    out = _out_dir(args.out, "ground-station")
    if args.live is not None:  # the live server's threads take the station's CPU priority
        from soundseek.runtime.priority import set_priority

        set_priority(args.priority)
    live = _start_live(args, "ground-station")

    def build(proc):
        counts = MessageCounts()
        rec = Recorder(
            out / "run.mcap",
            proc.scenario,
            proc.run,
            RecorderOptions(level=args.log),
            counts=counts,
            live=live,
        )
        return GroundStation(
            proc.scenario,
            proc.run,
            out_dir=out,
            recorder=rec,
            counts=counts,
            faults=proc.faults,
            bus_name="zenoh",
        )

    try:
        return run_ground_station(proc, build)
    finally:
        if live is not None:
            live.close()


# ------------------------------------------------------------------ a run plan, a run's status
def _add_up(sub) -> None:
    p = sub.add_parser("up", help="start a run plan's processes (one host's, or all here)")
    p.add_argument("plan", metavar="PLAN.toml", help="the run plan (see deploy/plans/)")
    p.add_argument("--host", help="start this host's processes only (default: all, here)")
    p.set_defaults(func=_cmd_up)


def _cmd_up(args) -> int:
    from soundseek.runtime.plan import PlanError, load_plan, up

    try:
        plan = load_plan(args.plan)
        hosts = [plan.host(args.host).name] if args.host else sorted(plan.hosts)
    except PlanError as exc:
        raise _bad_input(f"soundseek up: {args.plan}: {exc}")
    return up(plan, hosts)


def _add_status(sub) -> None:
    p = sub.add_parser(
        "status", help="the runs on a router: processes alive, the world's time, each agent"
    )
    p.add_argument(
        "--connect",
        action="append",
        required=True,
        metavar="ENDPOINT",
        help="the router, e.g. tcp/10.0.0.1:7447 (repeatable)",
    )
    p.add_argument("--run", help="this run only (default: every run the router carries)")
    p.add_argument("--config", metavar="FILE.json5", help="Zenoh configuration file")
    p.add_argument(
        "--listen-time",
        type=_positive,
        default=1.0,
        metavar="SECONDS",
        help="how long to hear the agents' status messages (default 1)",
    )
    p.add_argument(
        "--watch",
        type=_positive,
        metavar="SECONDS",
        help="print it again every SECONDS until Ctrl-C (default: once)",
    )
    zconfig.add_tls_args(p)  # a secured router (--certs DIR: the `tool` identity by default)
    p.set_defaults(func=_cmd_status)


def _cmd_status(args) -> int:
    import time

    import zenoh

    from soundseek.runtime.status import report, survey
    from soundseek.runtime.zenoh_bus import ZenohBus

    if args.run is not None:
        try:
            from soundseek.core.wire import prefix

            prefix(args.run)
        except ValueError as exc:
            raise _bad_input(f"soundseek status: --run: {exc}")
    where = ", ".join(args.connect)
    try:
        tls = zconfig.tls_from_args(args, "tool")
        config = zconfig.make_config("client", args.connect, None, args.config, tls=tls)
    except ValueError as exc:
        raise _bad_input(f"soundseek status: {exc}")
    try:
        while True:
            try:
                bus = ZenohBus(config)
            except zenoh.ZError as exc:
                why = str(exc).split(" at /")[0].strip()  # (not the Rust source location)
                raise _bad_input(f"soundseek status: cannot reach the router at {where}: {why}")
            try:
                runs = survey(bus, args.run, listen=args.listen_time)
            finally:
                bus.close()
            print("\n".join(report(runs, where)), flush=True)
            if args.watch is None:
                return 0 if any(any(st.tokens.values()) for st in runs.values()) else 1
            time.sleep(args.watch)
            print()
    except KeyboardInterrupt:
        return 0


# ------------------------------------------------------------------ router and certificates
def _add_router(sub) -> None:
    p = sub.add_parser("router", help="a Zenoh router for deployments across machines")
    zconfig.add_zenoh_args(p)
    p.add_argument(
        "--run",
        dest="acl_run",
        action="append",
        metavar="NAME",
        help="(with --certs) run name the access control is written for "
        "(repeatable; default local)",
    )
    p.add_argument(
        "--agents",
        dest="acl_agents",
        type=int,
        default=4,
        metavar="N",
        help="(with --certs) agents 0..N-1 get an identity in the access control (default 4)",
    )
    p.set_defaults(func=_cmd_router)


def _cmd_router(args) -> int:
    import zenoh

    from soundseek.runtime.router import run_router

    acl = None
    try:
        tls = zconfig.tls_from_args(args, "router")
        if tls is not None:
            from soundseek.runtime.secure import access_control

            acl = access_control(args.acl_run or ["local"], args.acl_agents)
        elif args.acl_run or args.acl_agents != 4:
            raise ValueError("--run and --agents set the access control, which needs --certs")
        config = zconfig.config_from_args(args, identity="router", acl=acl, mode="router")
    except ValueError as exc:
        raise SystemExit(f"soundseek router: {exc}")
    try:
        return run_router(config)
    except zenoh.ZError as exc:  # e.g. the port is already in use
        raise SystemExit(f"soundseek router: cannot start: {exc}")


def _add_certs(sub) -> None:
    p = sub.add_parser(
        "certs",
        help="a development CA and one certificate per process "
        "(mutual TLS, see deploy/secure/README.md)",
    )
    p.add_argument(
        "--out",
        default="deploy/secure/certs",
        type=_directory,
        help="directory for the CA, certificates and keys (default "
        "deploy/secure/certs, git-ignored); kept ones are reused",
    )
    p.add_argument(
        "--agents",
        type=int,
        default=4,
        metavar="N",
        help="identities agent-0 .. agent-(N-1) (default 4)",
    )
    p.add_argument(
        "--ip",
        action="append",
        metavar="IP",
        help="another address of the router for its certificate (repeatable; "
        "127.0.0.1 is always in)",
    )
    p.add_argument(
        "--dns",
        action="append",
        metavar="NAME",
        help="another DNS name of the router for its certificate (repeatable; "
        "localhost is always in)",
    )
    p.add_argument("--days", type=int, default=365, help="validity (default 365)")
    p.add_argument(
        "--force",
        action="store_true",
        help="make a new CA and new certificates even if valid ones exist",
    )
    p.add_argument(
        "--run",
        default="local",
        help="run name of the Zenoh configs written to OUT/zenoh/ (default local)",
    )
    p.add_argument(
        "--router-host",
        default="127.0.0.1",
        help="router address in the client configs of OUT/zenoh/ (default 127.0.0.1)",
    )
    p.add_argument("--port", type=int, default=7447, help="router port in OUT/zenoh/ configs")
    p.set_defaults(func=_cmd_certs)


def _cmd_certs(args) -> int:
    from soundseek.runtime import secure

    out = Path(args.out)
    try:
        report = secure.make_certs(
            out,
            args.agents,
            ips=args.ip or (),
            dns=args.dns or (),
            days=args.days,
            force=args.force,
        )
        configs = secure.write_configs(
            out / "zenoh",
            out.resolve(),
            args.run,
            args.agents,
            router_host=args.router_host,
            port=args.port,
        )
    except (secure.SecureError, ValueError) as exc:
        raise SystemExit(f"soundseek certs: {exc}")
    created = [n for n, what in report.items() if what == "created"]
    kept = [n for n, what in report.items() if what == "kept"]
    if created:
        print(f"created in {out}: {', '.join(created)}")
    if kept:
        print(f"kept (still valid): {', '.join(kept)}")
    print(
        f"zenoh configs for run {args.run!r}: {configs[0].parent}/"
        "{router,world,ground-station,agent-I,tool}.json5"
    )
    print(
        f"copy {out / 'ca.pem'} and a host's own <identity>.pem/.key to each host; "
        f"{out / 'ca.key'} stays here"
    )
    return 0


# ------------------------------------------------------------------ the paper's tables, plots
def _add_table1(sub) -> None:
    p = sub.add_parser("table1", help="the paper's Table 1 (convergence time)")
    p.add_argument("--out", required=True, type=_directory, help="directory for table1.csv")
    p.add_argument("--seeds", type=int, default=1, help="seeds per cell (default 1)")
    p.add_argument("--cells", help="S2:K,... (default: all 15 cells of the paper)")
    p.add_argument("--doa-noise", choices=params.SAMPLERS, default="wrapped-normal")
    _add_pool_options(p)
    p.add_argument("--time-limit", type=_positive, default=2e4, help="sim seconds per run")
    p.set_defaults(func=_cmd_table1)


def _cmd_table1(args) -> int:
    from soundseek.app import tables

    try:
        cells = tables.parse_cells(args.cells) if args.cells else None
    except ValueError as exc:
        raise SystemExit(f"soundseek table1: {exc}")
    if args.seeds < 1:
        raise SystemExit("soundseek table1: --seeds must be at least 1")
    rows = _with_pool(
        "table1",
        tables.table1,
        args.out,
        seeds=args.seeds,
        cells=cells,
        sampler=args.doa_noise,
        jobs=args.jobs,
        time_limit=args.time_limit,
        cluster=args.cluster,
    )
    print(tables.format_table1(rows))
    print(f"wrote {Path(args.out) / 'table1.csv'}")
    return 0


def _add_table2(sub) -> None:
    p = sub.add_parser("table2", help="the paper's Table 2 (located targets)")
    p.add_argument("--out", required=True, type=_directory, help="directory for table2.csv")
    p.add_argument("--runs", type=int, default=10, help="seeds per number of targets (default 10)")
    p.add_argument("--targets", default="3-8", help="N or A-B (default 3-8)")
    p.add_argument("--seed", type=_seed, default=0, help="seed of the first run")
    _add_pool_options(p)
    p.set_defaults(func=_cmd_table2)


def _cmd_table2(args) -> int:
    from soundseek.app import tables

    try:
        targets = tables.parse_targets(args.targets)
    except ValueError as exc:
        raise SystemExit(f"soundseek table2: {exc}")
    if args.runs < 1:
        raise SystemExit("soundseek table2: --runs must be at least 1")
    rows = _with_pool(
        "table2",
        tables.table2,
        args.out,
        runs=args.runs,
        targets=targets,
        seed=args.seed,
        jobs=args.jobs,
        cluster=args.cluster,
    )
    print(tables.format_table2(rows))
    print(f"wrote {Path(args.out) / 'table2.csv'}")
    return 0


def _add_robustness(sub) -> None:
    p = sub.add_parser("robustness", help="what peer-link loss and partitions cost the search")
    p.add_argument(
        "--out", required=True, type=_directory, help="directory for robustness.csv and figures"
    )
    p.add_argument(
        "--seeds", "--runs", dest="seeds", type=int, default=20, help="seeds per configuration"
    )
    p.add_argument("--preset", default="dropout", help="dropout (default), paper, paper100 or long")
    p.add_argument(
        "--configs",
        help="comma-separated configuration or group names (dropout, sharing; default: all)",
    )
    p.add_argument("--seed", type=_seed, default=0, help="seed of the first run")
    p.add_argument("--duration", type=_positive, help="sim seconds per run (default: preset's)")
    p.add_argument(
        "--report", action="store_true", help="no runs: tables and figures of the CSV in --out"
    )
    _add_pool_options(p)
    p.set_defaults(func=_cmd_robustness)


def _add_pool_options(p) -> None:
    p.add_argument("--jobs", type=int, default=None, help="local processes (default: all cores)")
    p.add_argument(
        "--cluster",
        metavar="ADDRESS",
        help="Dask scheduler, e.g. tcp://host:8786 (default: $DASK_SCHEDULER_ADDRESS, else local)",
    )


def _with_pool(command: str, fn, *args, cluster=None, **kw):
    """fn(*args, cluster=…, **kw) with a bad cluster address as a one-line error."""
    from soundseek.runtime.pool import PoolError, cluster_address

    try:
        return fn(*args, cluster=cluster_address(cluster), **kw)
    except PoolError as exc:
        raise _bad_input(f"soundseek {command}: {exc}")


def _cmd_robustness(args) -> int:
    from soundseek.app import robustness, stats
    from soundseek.runtime.pool import PoolError, cluster_address

    try:
        if args.report:
            rows = robustness.report(args.out, args.preset)
        else:
            rows = robustness.robustness(
                args.out,
                seeds=args.seeds,
                preset=args.preset,
                names=args.configs,
                jobs=args.jobs,
                seed=args.seed,
                cluster=cluster_address(args.cluster),
                duration=args.duration,
            )
    except (robustness.SweepError, PoolError) as exc:
        raise _bad_input(f"soundseek robustness: {exc}")
    except Exception as exc:  # the cluster gave up on a run (e.g. every worker lost)
        print(
            f"soundseek robustness: the sweep stopped: {type(exc).__name__}: {exc}; "
            "finished runs are in the CSV, run the command again to finish",
            file=sys.stderr,
        )
        return 1
    print(stats.format_table(rows, robustness.header_of(rows)))
    print(f"wrote {Path(args.out) / 'robustness_tables.md'} (every table) and the figures")
    return 0


def _add_plot(sub) -> None:
    p = sub.add_parser("plot", help="draw the paper's figures from a run's log")
    p.add_argument("log", help="RUN.mcap or a run directory")
    p.add_argument("--out", required=True, type=_directory, help="directory for the figures (PNG)")
    p.set_defaults(func=_cmd_plot)


def _cmd_plot(args) -> int:
    from mcap.exceptions import McapError

    from soundseek.app.loginfo import log_path, not_mcap, truncation_warning
    from soundseek.app.plot import load_run, plot_run

    src = log_path(args.log, "plot")
    try:
        why = not_mcap(src)
        if why is not None:
            raise _bad_input(f"soundseek plot: {src} is not a readable MCAP log ({why})")
        run = load_run(src)
        if not run["complete"]:
            line = truncation_warning(src, run["messages"], run["last_time"], run["error"])
            print(line, file=sys.stderr)
        paths = plot_run(src, args.out, run=run)
    except ValueError as exc:
        raise SystemExit(f"soundseek plot: {exc}")
    except McapError as exc:
        raise _bad_input(f"soundseek plot: {src} is not a readable MCAP log ({exc})")
    for p in paths:
        print(p)
    return 0


def _add_calibrate(sub) -> None:
    from soundseek.app import calibrate

    p = sub.add_parser(
        "calibrate",
        help="the audio front end's DoA error over distances and SNRs: the k_θ and outlier "
        "rate its estimator should use",
    )
    _add_run_args(p)
    calibrate.add_arguments(p)
    p.set_defaults(func=_calibrate)


def _calibrate(args) -> int:
    from soundseek.app import calibrate

    args.sensing = "audio"
    if args.control_period is None:  # no run: any period that holds a frame
        args.control_period = 5000
    return calibrate.command(build_scenario(args), args)


# ------------------------------------------------------------------ the command
def make_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="soundseek", description=__doc__)
    from soundseek.app import loginfo

    ap.add_argument("--version", action="version", version=f"soundseek {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)
    for add in (
        _add_run,
        _add_world,
        _add_agent,
        _add_ground_station,
        _add_up,
        _add_status,
        _add_router,
        _add_certs,
        _add_table1,
        _add_table2,
        _add_robustness,
        _add_plot,
        _add_calibrate,
        loginfo.add_parser,
    ):
        add(sub)
    return ap


def main(argv=None) -> int:
    args = make_parser().parse_args(argv)
    try:
        return args.func(args)
    except BrokenPipeError:  # the reader left (`soundseek status | head`): no traceback
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # (Python flushes stdout again at exit)
        return 1


if __name__ == "__main__":
    sys.exit(main())

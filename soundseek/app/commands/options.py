"""What several subcommands share: checks of option values, the scenario and faults options
and the scenario they build, the clock's, a node process's, the log's, the live view's and
the pool's options."""

from __future__ import annotations

import argparse
import logging
import math
import sys
from pathlib import Path

from soundseek.core import params
from soundseek.core.declared import agent_ranges
from soundseek.runtime.processes.priority import PRIORITIES
from soundseek.runtime.transport import zconfig


def checked(kind, ok, expected: str):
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


positive = checked(float, lambda v: 0 < v < math.inf, "a positive number")
seed = checked(int, lambda v: v >= 0, "a whole number >= 0")
count = seed
seconds = checked(float, lambda v: 0 <= v < math.inf, "a number of seconds >= 0")


def directory(text: str) -> str:
    if Path(text).exists() and not Path(text).is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a file, not a directory")
    return text


def bad_input(message: str) -> SystemExit:
    """A one-line error for bad input (print it, then raise what this returns): exit status 2."""
    print(message, file=sys.stderr)
    return SystemExit(2)


def out_dir(path: str, command: str) -> Path:
    """``--out``, made if need be and checked writable (a file made and removed in it), so
    that a directory the run cannot write is one line before the run starts."""
    import tempfile

    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise bad_input(f"soundseek {command}: cannot make --out {path}: {exc.strerror}")
    try:
        with tempfile.TemporaryFile(dir=out, prefix=".soundseek-write-check-"):
            pass
    except OSError as exc:
        raise bad_input(f"soundseek {command}: cannot write in --out {path}: {exc.strerror}")
    return out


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
        raise bad_input(f"soundseek: bad scenario: {exc}")


def fault_plan(args, s):
    """The fault plan of ``--faults FILE`` (None without), checked before anything starts."""
    if not args.faults:
        return None
    from soundseek.core.faults import FaultsError, load_faults

    try:
        return load_faults(args.faults, s.n_agents, s.end_time)
    except FaultsError as exc:
        raise bad_input(f"soundseek: bad faults file: {exc}")


def add_run_args(p) -> None:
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


def add_clock_args(p, zenoh_only: bool = False) -> None:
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
        "--speed", type=positive, default=1.0, help=f"({z}realtime) sim/wall ratio (default 1)"
    )
    p.add_argument(
        "--deadline",
        type=float,
        default=5.0,
        help=f"({z}lockstep) wall seconds a tick waits for a live agent's command "
        "before braking that agent (default 5)",
    )


def add_node_args(p) -> None:
    """What every node process takes: the run, the Zenoh flags and its CPU priority."""
    add_run_args(p)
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


def add_log_args(p) -> None:
    """``--log`` and ``--live``: what the ground station keeps and what it serves live."""
    from ground_station import log_levels

    p.add_argument(
        "--log",
        choices=log_levels.LEVELS,
        default=log_levels.DEFAULT,
        help="what run.mcap keeps (default standard): full, every message; standard, "
        "all but the per-period sense messages; light, what Foxglove shows and "
        "the low-rate raw channels. Every level gives the same summary",
    )
    p.add_argument(
        "--keep-audio",
        metavar="IDS",
        help="(audio sensing, --log full) the agents whose senses keep their microphone "
        "frames in run.mcap, e.g. 0,2 or 0-1,3; every other sense is logged without them "
        "(frames are about 24 KB per agent and period)",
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


def keep_audio(args, s, command: str) -> frozenset:
    """``--keep-audio`` checked against ``--log`` and the run's scenario ``s`` (None: not known
    yet, a ground station that fetches it): the agents whose senses keep their frames (empty
    without it); bad input is a one-line error, exit 2."""
    text = getattr(args, "keep_audio", None)
    if text is None:
        return frozenset()
    where = f"soundseek {command}: --keep-audio {text}"
    try:
        ids = agent_ranges(text)
    except ValueError as exc:
        raise bad_input(f"{where}: {exc}")
    if args.log != "full":
        raise bad_input(
            f"{where}: frames are in the senses, which only --log full keeps (this is "
            f"--log {args.log})"
        )
    if s is None:
        return frozenset(ids)
    outside = [a for a in ids if a >= s.n_agents]
    if outside:
        raise bad_input(
            f"{where}: agent {outside[0]} is not in this team of {s.n_agents} (0..{s.n_agents - 1})"
        )
    if not s.sensing.audio:
        raise bad_input(
            f"{where}: this run has no microphone frames (they come with --sensing audio)"
        )
    return frozenset(ids)


def live_address(args, command: str):
    """(host, port) of ``--live`` (None without it); a bad one: a one-line error, exit 2."""
    if args.live is None:
        return None
    from ground_station.live import LiveError, parse_address

    try:
        return parse_address(args.live)
    except LiveError as exc:
        raise bad_input(f"soundseek {command}: --live {args.live}: {exc}")


def start_live(args, command: str):
    """The :class:`~ground_station.live.LiveView` of ``--live`` (None without it), serving
    before the run starts; a bad address or a taken port: a one-line error, exit 2."""
    address = live_address(args, command)
    if address is None:
        return None
    from ground_station.live import LiveError, LiveView

    try:
        view = LiveView(*address)
    except LiveError as exc:
        raise bad_input(f"soundseek {command}: --live {args.live}: {exc}")
    say_live(command, view.host, view.url)
    return view


def say_live(command: str, host: str, url: str) -> None:
    from ground_station.live import exposure_warning

    warning = exposure_warning(host)
    if warning:
        print(f"soundseek {command}: {warning}", file=sys.stderr)
    print(
        f"live view: {url}  (Foxglove: Open connection > {url}; layout "
        "deploy/foxglove/soundseek-layout.json)",
        flush=True,
    )


def check_live(args) -> None:
    """``run --bus zenoh --live``: the ground-station process serves it; checked here first, so
    that a bad address or a taken port stops the run before it starts (exit 2)."""
    address = live_address(args, "run")
    if address is None:
        return
    from ground_station.live import LiveError, check_address

    host, port = address
    if port == 0:
        raise bad_input("soundseek run: --live with --bus zenoh needs a port number (not 0)")
    try:
        check_address(host, port)
    except LiveError as exc:
        raise bad_input(f"soundseek run: --live {args.live}: {exc}")
    args.live_address = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
    say_live("run", host, f"ws://{args.live_address}")


def node_process(args, name: str, ident=None):
    """The :class:`~soundseek.runtime.processes.loops.NodeProcess` of a world, agent or ground station."""
    from soundseek.runtime.processes.loops import NodeProcess
    from soundseek.runtime.transport.secure import identity_warning, process_identity

    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(message)s")
    if name == "world" or scenario_given(args):
        s = build_scenario(args)
        plan = fault_plan(args, s)
    else:  # fetched from the world once the session is open
        if args.faults:
            raise bad_input(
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
SCENARIO_OPTIONS = (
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


def scenario_given(args) -> bool:
    return any(getattr(args, o, None) is not None for o in SCENARIO_OPTIONS)


def add_world_timeout(p) -> None:
    p.add_argument(
        "--world-timeout",
        type=positive,
        default=120.0,
        metavar="SECONDS",
        help="wall seconds to wait for the world (its scenario, its run) before giving up "
        "with exit status 4; said every 5 s while waiting (default 120). Without a "
        "scenario of its own, the process fetches the world's",
    )


def add_pool_options(p) -> None:
    p.add_argument("--jobs", type=int, default=None, help="local processes (default: all cores)")
    p.add_argument(
        "--cluster",
        metavar="ADDRESS",
        help="Dask scheduler, e.g. tcp://host:8786 (default: $DASK_SCHEDULER_ADDRESS, else local)",
    )


def with_pool(command: str, fn, *args, cluster=None, **kw):
    """fn(*args, cluster=…, **kw) with a bad cluster address as a one-line error."""
    from soundseek.runtime.engines.pool import PoolError, cluster_address

    try:
        return fn(*args, cluster=cluster_address(cluster), **kw)
    except PoolError as exc:
        raise bad_input(f"soundseek {command}: {exc}")


CLOCKS = ("lockstep", "realtime")

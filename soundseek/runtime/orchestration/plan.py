"""``soundseek up PLAN.toml [--host NAME]``: a run plan, and the processes of one host of it.

A plan names the run, its scenario (a file, or an inline ``[scenario]`` table), the router's
endpoint(s), the clock, and which host runs which processes::

    run = "field"
    scenario = "scenarios/multi.toml"     # relative to the plan; or a [scenario] table
    router = ["tcp/10.0.0.1:7447"]        # what the clients connect to
    clock = "lockstep"                    # or "realtime" (and speed = X)
    out = "runs/field"                    # the ground station's directory

    [hosts.base]
    router = true                         # listens on `listen` (default: the router endpoints)
    world = true
    ground_station = true
    [hosts.robot0]
    agents = "0-1"                        # ids, a list or ranges "0-1,3"
    restart = "on-failure"                # never (default) | on-failure
    restart_delay = 1.0
    max_restarts = 3

Only the world is given the scenario (and the faults file): the agents and the ground station
are started with ``--connect``, ``--run`` (and ``--id``) alone and fetch it from the world.
On each host, ``up --host NAME`` starts that host's processes (the router first), follows them
(restarting agents as the host's policy says, killing and restarting them as the world's
scripted faults say) and exits when they have, through the process group ``run --bus zenoh``
uses (:mod:`soundseek.runtime.orchestration.group`, which also gives the exit status). Without
``--host`` every process runs on this machine.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import msgspec

from soundseek.core import wire
from soundseek.core.declared import InputError, agent_ranges, decode
from soundseek.core.params import Scenario, ScenarioFile, load_scenario
from soundseek.core.params import from_file as scenario_from_file
from soundseek.runtime.orchestration.group import (
    ROUTER,
    STATION,
    WORLD,
    LogRelay,
    ProcessGroup,
    Supervisor,
    agent_name,
    stop_on_signals,
)
from soundseek.runtime.orchestration.supervision import (
    NEVER,
    RESTART_POLICIES,
    Crashes,
    RestartPolicy,
)
from soundseek.runtime.processes.exits import EXIT_ABANDONED, EXIT_INTERRUPTED, EXIT_USAGE
from soundseek.runtime.transport.router import check_free

CLOCKS = ("lockstep", "realtime")
_ROLES = ("router", "world", "ground_station")


@dataclass(frozen=True)
class Host:
    name: str
    router: bool = False
    world: bool = False
    ground_station: bool = False
    agents: tuple = ()
    restart: str = NEVER
    restart_delay: float = 1.0
    max_restarts: int = 3


@dataclass(frozen=True)
class Plan:
    path: Path
    run: str
    scenario: Scenario
    router: tuple  # endpoints the clients connect to
    listen: tuple  # endpoints the router listens on
    clock: str = "lockstep"
    speed: float = 1.0
    deadline: float = 5.0
    join_timeout: float = 60.0
    world_timeout: float = 120.0
    faults: Path | None = None
    out: Path = Path("runs/local")
    logs: Path = Path("runs/local/logs")
    log: str = "standard"
    keep_audio: tuple = ()  # agents whose senses keep their frames (audio, log full)
    hosts: dict = field(default_factory=dict)  # name -> Host
    external_router: bool = False  # the router at `router` is someone else's: no host runs one

    def host(self, name: str) -> Host:
        if name not in self.hosts:
            raise PlanError(
                f"no host {name!r} in the plan (its hosts: {', '.join(sorted(self.hosts))})"
            )
        return self.hosts[name]


class PlanError(InputError):
    """A plan that cannot be run (the text says what to fix)."""


# ------------------------------------------------------------------ the plan file, declared
Endpoint = Annotated[str, msgspec.Meta(pattern="/", description="e.g. 'tcp/10.0.0.1:7447'")]
Endpoints = Endpoint | Annotated[tuple[Endpoint, ...], msgspec.Meta(min_length=1)]
AgentIds = int | str | tuple[int | str, ...]


class _Table(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A table of a plan: unknown keys are refused."""


class HostFile(_Table):
    """[hosts.NAME]: the processes one host runs, and its agents' restart policy."""

    router: bool = False
    world: bool = False
    ground_station: bool = False
    agents: Annotated[AgentIds, msgspec.Meta(description="ids, a list or ranges '0-1,3'")] = ()
    restart: Literal[RESTART_POLICIES] = NEVER
    restart_delay: Annotated[float, msgspec.Meta(ge=0)] = Host.restart_delay
    max_restarts: Annotated[int, msgspec.Meta(ge=0)] = Host.max_restarts


class PlanFile(_Table):
    """A soundseek run plan (``soundseek up PLAN.toml``): deploy/README.md."""

    scenario: Annotated[
        str | ScenarioFile,
        msgspec.Meta(description="a scenario file, relative to the plan, or a [scenario] table"),
    ]
    router: Endpoints
    hosts: Annotated[dict[str, HostFile], msgspec.Meta(min_length=1)]
    run: str = "local"
    external_router: bool = Plan.external_router
    listen: Endpoints | None = None
    clock: Literal[CLOCKS] = Plan.clock
    speed: Annotated[float, msgspec.Meta(ge=1e-9)] = Plan.speed
    deadline: Annotated[float, msgspec.Meta(ge=1e-9)] = Plan.deadline
    join_timeout: Annotated[float, msgspec.Meta(ge=0)] = Plan.join_timeout
    world_timeout: Annotated[float, msgspec.Meta(ge=1e-9)] = Plan.world_timeout
    faults: str | None = None
    out: str | None = None
    logs: str | None = None
    log: str = Plan.log
    keep_audio: Annotated[
        AgentIds,
        msgspec.Meta(
            description="(audio sensing, log = 'full') the agents whose senses keep their "
            "microphone frames: ids, a list or ranges '0-1,3'"
        ),
    ] = ()


def parse_ids(value, where: str) -> tuple:
    """Agent ids from ``3``, ``[0, 1]`` or ``"0-2,5"``."""
    if isinstance(value, bool):
        raise PlanError(f"{where}: agents must be ids, a list of ids or ranges like '0-3'")
    if isinstance(value, int):
        return (value,)
    if isinstance(value, (list, tuple)):
        out = []
        for v in value:
            out.extend(parse_ids(v, where))
        return tuple(out)
    if isinstance(value, str):
        try:
            return agent_ranges(value)
        except ValueError as exc:
            raise PlanError(f"{where}: {exc}") from None
    raise PlanError(f"{where}: agents must be ids, a list of ids or ranges like '0-3'")


def _endpoints(v) -> tuple:
    return (v,) if isinstance(v, str) else tuple(v)


def load_plan(path) -> Plan:
    """The plan in ``path``, checked whole (a :class:`PlanError` names the first problem)."""
    path = Path(path)
    if not path.is_file():
        raise PlanError(f"plan not found: {path}")
    try:
        doc = decode(path.read_bytes(), PlanFile, source="")
    except InputError as exc:
        raise PlanError(str(exc)) from None
    return from_file(doc, path)


def from_file(doc: PlanFile, path: Path) -> Plan:
    """The :class:`Plan` of a decoded plan file, its cross-field rules checked: a run name
    that makes a key, the scenario and faults files it names, one host per role and agent."""
    try:
        wire.prefix(doc.run)
    except ValueError as exc:
        raise PlanError(f"run: {exc}") from None
    base = path.parent
    scenario = _scenario(doc.scenario, base)
    faults = None
    if doc.faults is not None:
        faults = base / doc.faults
        from soundseek.core.faults import FaultsError, load_faults

        try:
            load_faults(faults, scenario.n_agents, scenario.end_time)
        except FaultsError as exc:
            raise PlanError(f"bad faults file: {exc}") from None
    out = Path(doc.out if doc.out is not None else f"runs/{doc.run}")
    router = _endpoints(doc.router)
    return Plan(
        path=path,
        run=doc.run,
        scenario=scenario,
        router=router,
        listen=router if doc.listen is None else _endpoints(doc.listen),
        clock=doc.clock,
        speed=doc.speed,
        deadline=doc.deadline,
        join_timeout=doc.join_timeout,
        world_timeout=doc.world_timeout,
        faults=faults,
        out=out,
        logs=Path(doc.logs if doc.logs is not None else out / "logs"),
        log=doc.log,
        keep_audio=_keep_audio(doc, scenario),
        hosts=_hosts(doc.hosts, scenario.n_agents, doc.external_router),
        external_router=doc.external_router,
    )


def _keep_audio(doc: PlanFile, scenario: Scenario) -> tuple:
    """``keep_audio``'s agents, checked against the team, the sensing and the log level."""
    ids = tuple(sorted(set(parse_ids(doc.keep_audio, "keep_audio"))))
    if not ids:
        return ()
    for a in ids:
        if not 0 <= a < scenario.n_agents:
            raise PlanError(
                f"keep_audio: agent {a} outside 0..{scenario.n_agents - 1} of the scenario"
            )
    if not scenario.sensing.audio:
        raise PlanError(
            "keep_audio: the scenario has no microphone frames (sensing.mode = 'audio')"
        )
    if doc.log != "full":
        raise PlanError(
            f"keep_audio: frames are in the senses, which only log = 'full' keeps (not {doc.log!r})"
        )
    return ids


def _scenario(value, base: Path) -> Scenario:
    try:
        if isinstance(value, str):
            return load_scenario(base / value)
        return scenario_from_file(value, "scenario")
    except InputError as exc:
        raise PlanError(f"bad scenario: {exc}") from None


def _hosts(doc: dict, n_agents: int, external_router: bool = False) -> dict:
    hosts, owner = {}, {}
    for name, h in doc.items():
        where = f"hosts.{name}"
        agents = parse_ids(h.agents, f"{where}.agents")
        for a in agents:
            if not 0 <= a < n_agents:
                raise PlanError(f"{where}: agent {a} outside 0..{n_agents - 1} of the scenario")
            if a in owner:
                raise PlanError(f"agent {a} is on two hosts: {owner[a]} and {name}")
            owner[a] = name
        hosts[name] = Host(
            name,
            router=h.router,
            world=h.world,
            ground_station=h.ground_station,
            agents=tuple(sorted(agents)),
            restart=h.restart,
            restart_delay=h.restart_delay,
            max_restarts=h.max_restarts,
        )
    routers = [n for n, h in hosts.items() if h.router]
    if external_router and routers:
        raise PlanError(
            f"external_router = true: the router is someone else's, yet {', '.join(routers)} "
            "runs one (drop one of the two)"
        )
    for role in ("world", "ground_station") if external_router else _ROLES:
        on = [n for n, h in hosts.items() if getattr(h, role)]
        if len(on) != 1:
            raise PlanError(
                f"exactly one host must run the {role.replace('_', ' ')} "
                f"({'none does' if not on else 'so do ' + ', '.join(on)})"
            )
    absent = sorted(set(range(n_agents)) - set(owner))
    if absent:
        raise PlanError(f"no host runs agent {', '.join(map(str, absent))}")
    return hosts


# ------------------------------------------------------------------ the command lines
def commands(plan: Plan, host: Host) -> dict:
    """name -> argv (after ``soundseek``) of every process ``host`` runs, the router first."""
    client = ["--connect", plan.router[0], "--run", plan.run]
    for extra in plan.router[1:]:
        client += ["--connect", extra]
    out: dict = {}
    if host.router:
        argv = ["router"]
        for e in plan.listen:
            argv += ["--listen", e]
        out["router"] = argv
    if host.ground_station:
        out["ground_station"] = [
            "ground-station",
            *client,
            "--out",
            str(plan.out),
            "--log",
            plan.log,
            *(["--keep-audio", ",".join(map(str, plan.keep_audio))] if plan.keep_audio else []),
            "--world-timeout",
            str(plan.world_timeout),
        ]
    for a in host.agents:
        out[f"agent{a}"] = [
            "agent",
            *client,
            "--id",
            str(a),
            "--world-timeout",
            str(plan.world_timeout),
        ]
    if host.world:
        scen = plan.logs / "scenario.json"
        argv = ["world", *client, "--scenario-file", str(scen), "--clock", plan.clock]
        argv += ["--speed", str(plan.speed), "--deadline", str(plan.deadline)]
        argv += ["--join-timeout", str(plan.join_timeout)]
        if plan.faults is not None:
            argv += ["--faults", str(plan.faults)]
        out["world"] = argv
    return out


# ------------------------------------------------------------------ running a host
def up(plan: Plan, host_names) -> int:
    """Start, follow and wait for the processes of ``host_names`` (the process group ``run
    --bus zenoh`` uses: :mod:`soundseek.runtime.orchestration.group`); the host's exit status."""
    from soundseek.runtime.orchestration.launcher import too_many_processes

    hosts = [plan.host(n) for n in host_names]
    plan.logs.mkdir(parents=True, exist_ok=True)
    if any(h.world for h in hosts):
        (plan.logs / "scenario.json").write_text(json.dumps(plan.scenario.to_dict(), indent=1))
    argvs = {name: argv for h in hosts for name, argv in commands(plan, h).items()}
    host_of = {name: h for h in hosts for name in commands(plan, h)}
    agents = [n for n in argvs if n.startswith("agent")]
    crowded = too_many_processes(len(agents), len(argvs) - len(agents))
    if crowded is not None:  # (before anything starts)
        _say(crowded)
        return EXIT_USAGE
    group = ProcessGroup(plan.logs, say=_say, fresh=False)
    relay = LogRelay(plan.logs, [n for n in argvs if n != ROUTER])  # (before they write)
    follower = None
    with stop_on_signals() as stopping:
        try:
            failed = (
                _router_here(plan, group, argvs) if ROUTER in argvs else _router_up(plan, stopping)
            )
            if failed is not None:
                return failed
            for name in argvs:
                if name != ROUTER:
                    group.start(name, argvs[name])
            # (sim times, scripted kills; where the station is, the other hosts' late words)
            follower = _follower(plan) if agents or STATION in argvs else None
            sup = _supervisor(plan, group, argvs, host_of, follower, relay)
            sup.follow(stopping)
            sup.shut_down()
            relay.pump()
            sup.settle()
            if ROUTER in group.procs and not stopping:
                _linger_router(plan, stopping, seen=len(argvs) > 1)
            if follower is not None:
                follower.pump()  # (what other hosts told meanwhile: sup.summary reads it)
        finally:
            group.stop_in_order()
            if follower is not None:
                follower.close()
    summary = sup.summary()
    status = sup.status(stopping, summary)
    if status == EXIT_INTERRUPTED:
        _say(f"interrupted: every process of this host stopped; {sup.kept()}")
    elif summary is not None:
        _say_end(plan, summary)
    return status


def _supervisor(plan: Plan, group: ProcessGroup, argvs: dict, host_of: dict, follower, relay):
    """The supervisor of this host's processes: its agents restarted by their host's policy;
    the whole run's stops where the world and every agent are here."""
    agents = {int(n[len("agent") :]): argv for n, argv in argvs.items() if n.startswith("agent")}
    policies = {
        a: RestartPolicy(h.restart, h.restart_delay, h.max_restarts)
        for a, h in ((a, host_of[agent_name(a)]) for a in agents)
    }
    return Supervisor(
        group,
        agents,
        Crashes(RestartPolicy(), time.monotonic(), policies=policies),
        follower,
        _say,
        lockstep=plan.clock != "realtime",
        whole_run=WORLD in argvs and len(agents) == plan.scenario.n_agents,
        out=plan.out,
        relay=relay,
        announce=True,
    )


def _router_here(plan: Plan, group: ProcessGroup, argvs: dict) -> int | None:
    """Start this host's router once its endpoints are free, and wait until it listens; None
    once it does, else the exit status (said why)."""
    from soundseek.runtime.orchestration.launcher import wait_port

    taken = check_free(plan.listen)  # before anything starts
    if taken is not None:
        _say(taken)
        return EXIT_USAGE
    router = group.start(ROUTER, argvs[ROUTER])
    for e in plan.listen:
        if e.startswith("tcp/") and not e.startswith("tcp/0.0.0.0"):
            try:
                wait_port(e, timeout=15.0, proc=router)
            except (RuntimeError, TimeoutError) as exc:
                _say(f"{exc} (log {plan.logs / 'router.log'})")
                return EXIT_USAGE
    return None


def _follower(plan: Plan):
    """A follower of the plan's world: sim times, and the scripted kills and restarts."""
    from soundseek.core.faults import load_faults
    from soundseek.runtime.orchestration.follow import WorldFollower

    s = plan.scenario
    faults = None if plan.faults is None else load_faults(plan.faults, s.n_agents, s.end_time)
    return WorldFollower(plan.router[0], plan.run, s, faults)


def _say_end(plan: Plan, summary: dict) -> None:
    """The end of the run, on the station's host: who is missing, the digest, the summary."""
    for m in summary.get("agents_missing", ()):
        _say(f"agent {m['agent']} missing from the run: {m['detail']}")
    where = plan.out / "summary.json"
    if summary.get("abandoned") or summary.get("digest") is None:  # (no run to digest)
        what = summary.get("abandoned") or summary.get("log_error") or "it did not end"
        print(f"run {plan.run!r} abandoned: {what}; summary: {where}")
        return
    state = "incomplete" if summary.get("incomplete") else "complete"
    print(f"{state} run {plan.run!r}: digest {summary['digest']}; summary: {where}")


def _router_up(plan: Plan, stopping: list) -> int | None:
    """Wait (at most ``world_timeout`` seconds, saying so every 5 s) until the router accepts
    connections, so that the hosts may be started in any order; None once it does (and is a
    Zenoh router), else the exit status."""
    from soundseek.runtime.orchestration.launcher import wait_port

    endpoint = plan.router[0]
    if not endpoint.startswith(("tcp/", "tls/")):
        return None
    t0 = time.monotonic()
    while not stopping:
        try:
            wait_port(endpoint, timeout=5.0)
            return None if _is_zenoh(plan, endpoint) else EXIT_USAGE
        except (TimeoutError, ValueError):
            waited = time.monotonic() - t0
            if waited >= plan.world_timeout:
                _say(f"gave up after {waited:.0f} s waiting for the router at {endpoint}")
                return EXIT_ABANDONED
            _say(
                f"waiting for the router at {endpoint} ({waited:.0f} s of {plan.world_timeout:.0f})"
            )
    return EXIT_INTERRUPTED


def _is_zenoh(plan: Plan, endpoint: str) -> bool:
    """Whether the listener at ``endpoint`` is a Zenoh router (said, when it is someone else's
    by the plan, or is not one)."""
    from soundseek.runtime.transport.router import zenoh_at

    if not endpoint.startswith("tcp/"):
        return True  # (TLS: the processes' own handshake tells)
    who = zenoh_at(endpoint)
    if who is None or not who.startswith("router"):
        what = "a Zenoh peer, not a router" if who else "not Zenoh"
        _say(f"the router's endpoint {endpoint} answers, but {what}: check the plan's router")
        return False
    if plan.external_router:
        _say(f"using the router someone else runs at {endpoint} ({who}; external_router = true)")
    return True


def _say(line: str) -> None:
    print(f"soundseek up: {line}", file=sys.stderr, flush=True)


def _linger_router(plan: Plan, stopping: list, seen: bool, quiet: float = 2.0) -> None:
    """Keep the router up while processes of the run elsewhere are alive: until they have come
    (at most ``world_timeout`` + ``join_timeout`` seconds, unless ``seen``) and gone."""
    from soundseek.runtime.processes.loops import Members
    from soundseek.runtime.transport import zconfig
    from soundseek.runtime.transport.zenoh_bus import ZenohBus

    connect = [e.replace("0.0.0.0", "127.0.0.1") for e in plan.listen]
    try:
        bus = ZenohBus(zconfig.make_config("client", connect[:1], None, None))
    except Exception:
        return
    members = Members(plan.run)
    bus.watch_alive(wire.key_tokens(plan.run))
    t0 = t_quiet = said = time.monotonic()
    first = plan.world_timeout + plan.join_timeout
    try:
        while not stopping:
            d = bus.recv(0.1)
            if d is not None:
                members.event(d)
            alive = sorted(f"{r} {i}" for (r, i), k in members.tokens.items() if k)
            now = time.monotonic()
            if alive:
                seen, t_quiet = True, now
                if now - said > 5.0:
                    said = now
                    _say(f"router: waiting for the run's processes to end ({', '.join(alive)})")
            elif seen and now - t_quiet > quiet:
                return
            elif not seen:
                if now - t0 > first:
                    _say(f"router: no process of run {plan.run!r} came in {first:.0f} s; stopping")
                    return
                if now - said > 5.0:
                    said = now
                    _say(f"router: waiting for the processes of run {plan.run!r} to come")
    finally:
        bus.close()

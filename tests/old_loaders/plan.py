"""The plan's loader (``soundseek/runtime/orchestration/plan.py``), as it was before the file became a msgspec Struct: frozen verbatim from
commit b936fc2 for ``tests/test_declared_files.py``, which compares it with today's loader. Only the
lines marked "glue" are new."""

import json
from pathlib import Path

from old_loaders.scenario import OldScenario as Scenario  # glue: the old scenario loader
from soundseek.core import wire
from soundseek.core.declared import toml_loads
from soundseek.runtime.orchestration.plan import CLOCKS, Host, Plan
from soundseek.runtime.orchestration.supervision import NEVER, RESTART_POLICIES

# ---------------------------------------------------------------- soundseek/runtime/orchestration/plan.py
_TOP = {
    "run",
    "scenario",
    "router",
    "external_router",
    "listen",
    "clock",
    "speed",
    "deadline",
    "join_timeout",
    "world_timeout",
    "faults",
    "out",
    "logs",
    "log",
    "hosts",
}
_HOST = {"router", "world", "ground_station", "agents", "restart", "restart_delay", "max_restarts"}


_ROLES = ("router", "world", "ground_station")


class PlanError(ValueError):
    """A plan that cannot be run (the text says what to fix)."""


def parse_ids(value, where: str) -> tuple:
    """Agent ids from ``3``, ``[0, 1]`` or ``"0-2,5"``."""
    if isinstance(value, bool):
        raise PlanError(f"{where}: agents must be ids, a list of ids or ranges like '0-3'")
    if isinstance(value, int):
        return (value,)
    if isinstance(value, list):
        out = []
        for v in value:
            out.extend(parse_ids(v, where))
        return tuple(out)
    if isinstance(value, str):
        out = []
        for part in value.replace(" ", "").split(","):
            lo, _, hi = part.partition("-")
            if not lo.isdigit() or (hi and not hi.isdigit()):
                raise PlanError(f"{where}: bad agent range {part!r} (e.g. '0-3' or '0,2')")
            a, b = int(lo), int(hi) if hi else int(lo)
            if b < a:
                raise PlanError(f"{where}: empty agent range {part!r}")
            out.extend(range(a, b + 1))
        return tuple(out)
    raise PlanError(f"{where}: agents must be ids, a list of ids or ranges like '0-3'")


def _endpoints(doc, key: str) -> tuple:
    v = doc.get(key)
    v = [v] if isinstance(v, str) else v
    if not isinstance(v, list) or not v or not all(isinstance(e, str) and "/" in e for e in v):
        raise PlanError(f"{key} must be an endpoint or a list of them, e.g. 'tcp/10.0.0.1:7447'")
    return tuple(v)


def _number(doc, key: str, default, lo: float = 0.0) -> float:
    v = doc.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= lo:
        raise PlanError(f"{key} must be a number >= {lo:g}, not {v!r}")
    return float(v)


def load_plan(path) -> Plan:
    """The plan in ``path``, checked whole (a :class:`PlanError` names the first problem)."""
    path = Path(path)
    if not path.is_file():
        raise PlanError(f"plan not found: {path}")
    try:
        doc = toml_loads(path.read_text())
    except Exception as exc:
        raise PlanError(f"cannot parse {path}: {exc}") from None
    unknown = set(doc) - _TOP
    if unknown:
        raise PlanError(f"unknown keys {sorted(unknown)} (known: {', '.join(sorted(_TOP))})")
    run = doc.get("run", "local")
    try:
        wire.prefix(run) if isinstance(run, str) else wire.prefix("")
    except ValueError as exc:
        raise PlanError(f"run: {exc}") from None
    base = path.parent
    scenario = _scenario(doc.get("scenario"), base)
    router = _endpoints(doc, "router")
    listen = _endpoints(doc, "listen") if "listen" in doc else router
    clock = doc.get("clock", "lockstep")
    if clock not in CLOCKS:
        raise PlanError(f"clock must be one of {', '.join(CLOCKS)}, not {clock!r}")
    faults = None
    if doc.get("faults") is not None:
        faults = base / str(doc["faults"])
        from old_loaders.faults import FaultsError, load_faults  # glue: the old loader

        try:
            load_faults(faults, scenario.n_agents, scenario.end_time)
        except FaultsError as exc:
            raise PlanError(f"bad faults file: {exc}") from None
    out = Path(str(doc.get("out", f"runs/{run}")))
    external = doc.get("external_router", False)
    if not isinstance(external, bool):
        raise PlanError("external_router must be true or false")
    hosts = _hosts(doc.get("hosts"), scenario.n_agents, external)
    return Plan(
        path=path,
        run=run,
        scenario=scenario,
        router=router,
        listen=listen,
        clock=clock,
        speed=_number(doc, "speed", 1.0, lo=1e-9),
        deadline=_number(doc, "deadline", 5.0, lo=1e-9),
        join_timeout=_number(doc, "join_timeout", 60.0),
        world_timeout=_number(doc, "world_timeout", 120.0, lo=1e-9),
        faults=faults,
        out=out,
        logs=Path(str(doc.get("logs", out / "logs"))),
        log=str(doc.get("log", "standard")),
        hosts=hosts,
        external_router=external,
    )


def _scenario(value, base: Path) -> Scenario:
    if isinstance(value, str):
        p = base / value
        if not p.is_file():
            raise PlanError(f"scenario file not found: {p}")
        try:
            text = p.read_text()
            value = json.loads(text) if p.suffix == ".json" else toml_loads(text)
        except Exception as exc:
            raise PlanError(f"cannot parse {p}: {exc}") from None
    if not isinstance(value, dict):
        raise PlanError("scenario must be a file name or a [scenario] table")
    try:
        return Scenario.from_dict(value)
    except (ValueError, TypeError) as exc:
        raise PlanError(f"bad scenario: {exc}") from None


def _hosts(doc, n_agents: int, external_router: bool = False) -> dict:
    if not isinstance(doc, dict) or not doc:
        raise PlanError("the plan needs [hosts.NAME] tables (which host runs what)")
    hosts, owner = {}, {}
    for name, h in doc.items():
        where = f"hosts.{name}"
        if not isinstance(h, dict):
            raise PlanError(f"{where} must be a table")
        bad = set(h) - _HOST
        if bad:
            raise PlanError(
                f"{where}: unknown keys {sorted(bad)} (known: {', '.join(sorted(_HOST))})"
            )
        for flag in ("router", "world", "ground_station"):
            if not isinstance(h.get(flag, False), bool):
                raise PlanError(f"{where}.{flag} must be true or false")
        agents = parse_ids(h["agents"], where) if "agents" in h else ()
        for a in agents:
            if not 0 <= a < n_agents:
                raise PlanError(f"{where}: agent {a} outside 0..{n_agents - 1} of the scenario")
            if a in owner:
                raise PlanError(f"agent {a} is on two hosts: {owner[a]} and {name}")
            owner[a] = name
        restart = h.get("restart", NEVER)
        if restart not in RESTART_POLICIES:
            raise PlanError(f"{where}.restart must be one of {', '.join(RESTART_POLICIES)}")
        max_restarts = h.get("max_restarts", 3)
        if isinstance(max_restarts, bool) or not isinstance(max_restarts, int) or max_restarts < 0:
            raise PlanError(f"{where}.max_restarts must be a whole number >= 0")
        hosts[name] = Host(
            name,
            router=h.get("router", False),
            world=h.get("world", False),
            ground_station=h.get("ground_station", False),
            agents=tuple(sorted(agents)),
            restart=restart,
            restart_delay=_number(h, "restart_delay", 1.0),
            max_restarts=max_restarts,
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

"""The faults file's loader (``soundseek/core/faults.py``), as it was before the file became a msgspec Struct: frozen verbatim from
commit b936fc2 for ``tests/test_declared_files.py``, which compares it with today's loader. Only the
lines marked "glue" are new."""

import math
from pathlib import Path

from soundseek.core.declared import toml_loads
from soundseek.core.faults import FaultPlan, Kill, LinkRule, Partition


# ---------------------------------------------------------------- soundseek/core/faults.py
class FaultsError(ValueError):
    pass


_LINK_KEYS = {"keys", "from", "to", "loss", "burst", "delay_ms", "jitter_ms"}
_PART_KEYS = {"groups", "start", "end"}
_KILL_KEYS = {"agent", "at", "restart_after"}


def _number(where, name, v, lo=0.0, hi=math.inf, lo_open=False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise FaultsError(f"{where}: {name} must be a finite number, got {v!r}")
    if v < lo or v > hi or (lo_open and v == lo):
        raise FaultsError(f"{where}: {name} = {v} is outside {'(' if lo_open else '['}{lo}, {hi}]")
    return float(v)


def _agents(where, name, v, n_agents) -> tuple:
    if not isinstance(v, list) or not v:
        raise FaultsError(f"{where}: {name} must be a non-empty list of agent ids")
    for a in v:
        if isinstance(a, bool) or not isinstance(a, int) or not 0 <= a < n_agents:
            raise FaultsError(f"{where}: {name} has {a!r}, not an agent id in 0..{n_agents - 1}")
    return tuple(v)


def parse_faults(doc: dict, n_agents: int, duration: float, text: str = "") -> FaultPlan:
    """Validate a parsed faults document; raises :class:`FaultsError` with the reason."""
    if not isinstance(doc, dict):
        raise FaultsError("a faults document must be a table")
    unknown = set(doc) - {"seed", "link", "partition", "kill"}
    if unknown:
        raise FaultsError(f"unknown keys in the faults file: {sorted(unknown)}")
    seed = doc.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise FaultsError(f"seed must be a non-negative integer, got {seed!r}")
    for section in ("link", "partition", "kill"):
        if section in doc and not isinstance(doc[section], list):
            raise FaultsError(
                f"{section} must be a list of tables ([[{section}]] in TOML), "
                f"not {type(doc[section]).__name__}"
            )
    links = []
    for i, d in enumerate(doc.get("link", [])):
        where = f"[[link]] #{i + 1}"
        if not isinstance(d, dict):
            raise FaultsError(f"{where} must be a table")
        bad = set(d) - _LINK_KEYS
        if bad:
            raise FaultsError(f"{where}: unknown keys {sorted(bad)}")
        keys = d.get("keys", ["**"])
        if (
            not isinstance(keys, list)
            or not keys
            or not all(isinstance(k, str) and k for k in keys)
        ):
            raise FaultsError(f"{where}: keys must be a list of key expressions like 'map/**'")
        links.append(
            LinkRule(
                keys=tuple(keys),
                senders=_agents(where, "from", d["from"], n_agents) if "from" in d else None,
                receivers=_agents(where, "to", d["to"], n_agents) if "to" in d else None,
                loss=_number(where, "loss", d.get("loss", 0.0), 0.0, 1.0),
                burst=_number(where, "burst", d.get("burst", 1.0), 1.0, 1e6),
                delay_ms=_number(where, "delay_ms", d.get("delay_ms", 0.0), 0.0, 1e7),
                jitter_ms=_number(where, "jitter_ms", d.get("jitter_ms", 0.0), 0.0, 1e7),
            )
        )
        if links[-1].jitter_ms > 0.0 and not links[-1].world_links:
            raise FaultsError(
                f"{where}: jitter_ms acts on the world–agent links only (keys "
                "'world/sense/*', 'agent/*/cmd')"
            )
        if links[-1].world_links and links[-1].loss > 0.0:
            raise FaultsError(
                f"{where}: loss on the world–agent links (sense, cmd) is not modelled; "
                "give them delay_ms and jitter_ms"
            )
        if links[-1].loss == 1.0 and links[-1].burst > 1.0:
            raise FaultsError(f"{where}: loss = 1 leaves no room for bursts; drop 'burst'")
    parts = []
    for i, d in enumerate(doc.get("partition", [])):
        where = f"[[partition]] #{i + 1}"
        if not isinstance(d, dict) or set(d) - _PART_KEYS or not _PART_KEYS <= set(d):
            raise FaultsError(f"{where} needs exactly groups, start and end")
        groups = d["groups"]
        if not isinstance(groups, list) or len(groups) < 2:
            raise FaultsError(f"{where}: groups must list at least two groups of agents")
        groups = tuple(_agents(where, "groups", g, n_agents) for g in groups)
        flat = [a for g in groups for a in g]
        if len(flat) != len(set(flat)):
            raise FaultsError(f"{where}: an agent is in two groups")
        start = _number(where, "start", d["start"])
        end = _number(where, "end", d["end"])
        if not start < end:
            raise FaultsError(f"{where}: start ({start}) must come before end ({end})")
        if start >= duration:
            raise FaultsError(f"{where}: starts at {start} s, after the run ends ({duration} s)")
        parts.append(Partition(groups, start, end))
    kills = []
    for i, d in enumerate(doc.get("kill", [])):
        where = f"[[kill]] #{i + 1}"
        if not isinstance(d, dict) or set(d) - _KILL_KEYS or not {"agent", "at"} <= set(d):
            raise FaultsError(f"{where} needs agent and at (and optionally restart_after)")
        agent = _agents(where, "agent", [d["agent"]], n_agents)[0]
        at = _number(where, "at", d["at"], 0.0, lo_open=True)
        if at >= duration:
            raise FaultsError(f"{where}: at {at} s is after the run ends ({duration} s)")
        again = d.get("restart_after")
        if again is not None:
            again = _number(where, "restart_after", again, 0.0, lo_open=True)
        kills.append(Kill(agent, at, again))
    by_agent: dict = {}
    for k in sorted(kills, key=lambda k: k.at):
        prev = by_agent.get(k.agent)
        if prev is not None and (
            prev.restart_after is None or k.at <= prev.at + prev.restart_after
        ):
            raise FaultsError(f"agent {k.agent} is killed at {k.at} s while already dead")
        by_agent[k.agent] = k
    return FaultPlan(seed, tuple(links), tuple(parts), tuple(kills), text)


def load_faults(path, n_agents: int, duration: float) -> FaultPlan:
    p = Path(path)
    if not p.is_file():
        raise FaultsError(f"faults file not found: {path}")
    text = p.read_text()
    try:
        doc = toml_loads(text)
    except Exception as exc:
        raise FaultsError(f"cannot parse {path}: {exc}")
    return parse_faults(doc, n_agents, duration, text)

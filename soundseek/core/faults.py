"""Communication faults for dropout tests: a seeded model applied on the receiving side of links.

A faults file (TOML) lists ``[[link]]`` rules (loss, bursty loss, delay on peer traffic between
agents, narrowed by ``keys``/``from``/``to``; delay and jitter on the world–agent links, sense and
command, when ``keys`` names them), ``[[partition]]`` windows (no peer traffic across groups) and
``[[kill]]`` events. Every decision is a pure function of the fault seed and the
message's identity (link, key, sequence number), so a faulty lockstep run is exactly as
repeatable as a clean one, on any bus.
"""

from __future__ import annotations

import hashlib
import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

from soundseek.core.bus import key_matches
from soundseek.core.params import toml_loads

PEER_KINDS = ("map", "reading")  #: agent-to-agent traffic, the links faults act on


@dataclass(frozen=True)
class LinkRule:
    keys: tuple = ("**",)
    senders: tuple | None = None
    receivers: tuple | None = None
    loss: float = 0.0
    burst: float = 1.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0  #: each message's delay is uniform in delay_ms ± jitter_ms (≥ 0)

    @property
    def world_links(self) -> bool:
        """Whether the rule acts on world–agent links: a key naming them (``world/sense/…``,
        ``agent/…/cmd``); ``**`` and the peer keys mean peer traffic only."""
        return any(k.startswith(("world/", "agent/")) for k in self.keys)


#: the world–agent links a delay can act on, and their keys relative to the run's prefix
WORLD_LINKS = ("sense", "cmd")


def world_link_key(link: str, agent: int) -> str:
    """The relative key of agent ``agent``'s sense (world → agent) or command link."""
    return f"world/sense/{agent}" if link == "sense" else f"agent/{agent}/cmd"


@dataclass(frozen=True)
class Partition:
    groups: tuple
    start: float
    end: float


@dataclass(frozen=True)
class Kill:
    agent: int
    at: float
    restart_after: float | None = None


@dataclass(frozen=True)
class FaultPlan:
    seed: int | None = None
    links: tuple = ()
    partitions: tuple = ()
    kills: tuple = ()
    source: str = ""  #: the file's text (kept for the log)

    @property
    def empty(self) -> bool:
        return not (self.links or self.partitions or self.kills)

    def last_fault_end(self) -> float:
        """Sim time after which no partition or kill acts any more (0 without them).

        Loss and delay rules act for the whole run; they do not end.
        """
        ends = [p.end for p in self.partitions]
        ends += [k.at + (k.restart_after or 0.0) for k in self.kills]
        return max(ends, default=0.0)

    @property
    def timed(self) -> bool:
        """Whether a fault starts and ends at a time (a partition or a kill); loss and delay rules
        act for the whole run."""
        return bool(self.partitions or self.kills)

    def windows(self, end_time: float) -> list:
        """Every fault window of the plan as events in sim-time order: a loss or delay rule
        active from 0 to ``end_time``, each partition's start and end, each kill and restart.
        Each is a dict with ``t``, ``event`` and what the event acts on."""
        out = []
        for i, r in enumerate(self.links):
            what = {"rule": i, "keys": list(r.keys), "loss": r.loss, "burst": r.burst}
            what.update(delay_ms=r.delay_ms, until=end_time)
            if r.jitter_ms:
                what["jitter_ms"] = r.jitter_ms
            if r.senders is not None:
                what["from"] = list(r.senders)
            if r.receivers is not None:
                what["to"] = list(r.receivers)
            out.append({"t": 0.0, "event": "loss active", **what})
        for p in self.partitions:
            groups = [list(g) for g in p.groups]
            out.append({"t": p.start, "event": "partition start", "groups": groups, "end": p.end})
            out.append({"t": p.end, "event": "partition end", "groups": groups})
        for k in self.kills:
            out.append({"t": k.at, "event": "kill", "agent": k.agent})
            if k.restart_after is not None:
                out.append({"t": k.at + k.restart_after, "event": "restart", "agent": k.agent})
        order = {
            "loss active": 0,
            "partition end": 1,
            "restart": 2,
            "kill": 3,
            "partition start": 4,
        }
        return sorted(out, key=lambda e: (e["t"], order[e["event"]]))

    @property
    def world_delays(self) -> bool:
        """Whether a rule delays a world–agent link (sense or command)."""
        return any(r.world_links and (r.delay_ms > 0 or r.jitter_ms > 0) for r in self.links)

    def world_delay(self, link: str, agent: int) -> tuple:
        """(delay_ms, jitter_ms) on agent ``agent``'s ``link`` ("sense" or "cmd"): the largest of
        the rules that name it (``to`` narrows the sense links, ``from`` the command links)."""
        key = world_link_key(link, agent)
        delay = jitter = 0.0
        for r in self.links:
            if not r.world_links or not any(key_matches(k, key) for k in r.keys):
                continue
            who = r.receivers if link == "sense" else r.senders
            if who is not None and agent not in who:
                continue
            delay, jitter = max(delay, r.delay_ms), max(jitter, r.jitter_ms)
        return delay, jitter

    def seed_for(self, run_seed: int) -> int:
        return self.seed if self.seed is not None else (run_seed * 7919 + 17) % 2**32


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


def _uniform(seed: int, *parts) -> float:
    """A uniform number in [0, 1) fixed by ``seed`` and the message identity ``parts``."""
    h = hashlib.blake2b(repr((seed,) + parts).encode(), digest_size=8).digest()
    return (struct.unpack("<Q", h)[0] >> 11) / float(1 << 53)


DELIVER, DROP, DELAY = "deliver", "drop", "delay"


class LinkDelays:
    """The delays, in control periods, of every world–agent link of a run (the world applies
    them): a message of tick k on agent a's link waits ``periods(link, a, k)`` periods, a pure
    function of the fault seed and the message's identity, so both clocks and both buses give
    the same delays. A delay between two period boundaries waits for the later one."""

    def __init__(self, plan: FaultPlan, run_seed: int, n_agents: int, period_ms: float) -> None:
        self.seed = plan.seed_for(run_seed)
        self.period_ms = period_ms
        self.rules = {
            (link, a): plan.world_delay(link, a) for link in WORLD_LINKS for a in range(n_agents)
        }

    def periods(self, link: str, agent: int, tick: int) -> int:
        delay, jitter = self.rules[(link, agent)]
        if jitter > 0.0:
            u = _uniform(self.seed, "world", link, agent, tick)
            delay = max(0.0, delay + jitter * (2.0 * u - 1.0))
        return max(0, math.ceil(delay / self.period_ms - 1e-9))


@dataclass
class FaultModel:
    """The decisions of one receiving agent about the peer messages it gets."""

    plan: FaultPlan
    run_seed: int
    receiver: int
    lost: dict = field(default_factory=dict)  # link class -> messages dropped
    sent: dict = field(default_factory=dict)  # key class -> peer messages judged (this receiver)
    _bad: dict = field(default_factory=dict)  # Gilbert–Elliott state per (rule, sender, key)

    def decide(self, relkey: str, kind: str, sender, seq: int, t: float):
        """(DELIVER | DROP | DELAY, release time) for a message on ``relkey`` from ``sender``."""
        if kind not in PEER_KINDS or not isinstance(sender, int) or sender == self.receiver:
            return DELIVER, t
        cls = relkey.split("/", 1)[0]
        self.sent[cls] = self.sent.get(cls, 0) + 1
        seed = self.plan.seed_for(self.run_seed)
        for p in self.plan.partitions:
            if p.start <= t < p.end:
                gs = [i for i, g in enumerate(p.groups) if sender in g]
                gr = [i for i, g in enumerate(p.groups) if self.receiver in g]
                if gs and gr and gs != gr:
                    self.lost["partition"] = self.lost.get("partition", 0) + 1
                    return DROP, t
        release = t
        for i, rule in enumerate(self.plan.links):
            if rule.senders is not None and sender not in rule.senders:
                continue
            if rule.receivers is not None and self.receiver not in rule.receivers:
                continue
            if not any(key_matches(k, relkey) for k in rule.keys):
                continue
            if rule.loss > 0.0 and self._lose(seed, i, rule, sender, relkey, seq):
                self.lost[cls] = self.lost.get(cls, 0) + 1
                return DROP, t
            release = max(release, t + rule.delay_ms * 1e-3)
        return (DELAY, release) if release > t else (DELIVER, t)

    def _lose(self, seed, i, rule, sender, relkey, seq) -> bool:
        u = _uniform(seed, i, sender, self.receiver, relkey, seq)
        if rule.burst <= 1.0:
            return u < rule.loss
        # Gilbert–Elliott: lose every message in the bad state; mean bad run = burst messages,
        # stationary loss = p_gb / (p_gb + p_bg) = rule.loss
        p_bg = 1.0 / rule.burst
        p_gb = rule.loss * p_bg / (1.0 - rule.loss)
        state = (i, sender, relkey)
        bad = self._bad.get(state, False)
        bad = (u >= p_bg) if bad else (u < p_gb)
        self._bad[state] = bad
        return bad

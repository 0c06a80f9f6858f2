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
from typing import Annotated

import msgspec

from soundseek.core.bus import key_matches
from soundseek.core.declared import FINITE, InputError, convert, decode, fail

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


class FaultsError(InputError):
    pass


# ------------------------------------------------------------------ the faults file, declared
AgentId = Annotated[int, msgspec.Meta(ge=0)]
AgentIds = Annotated[tuple[AgentId, ...], msgspec.Meta(min_length=1)]
Seconds = Annotated[float, msgspec.Meta(ge=0, le=FINITE)]
After = Annotated[float, msgspec.Meta(gt=0, le=FINITE)]
Millis = Annotated[float, msgspec.Meta(ge=0, le=1e7)]


class _Table(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A table of a faults file: unknown keys are refused."""


class LinkFile(_Table, rename={"senders": "from", "receivers": "to"}):
    """[[link]]: loss, bursty loss and delay on peer traffic (``from``/``to`` narrow it), or delay
    and jitter on the world–agent links when ``keys`` names them (docs/faults.md)."""

    keys: Annotated[
        tuple[Annotated[str, msgspec.Meta(min_length=1)], ...],
        msgspec.Meta(min_length=1, description="key expressions like 'map/**'"),
    ] = LinkRule.keys
    senders: AgentIds | None = None
    receivers: AgentIds | None = None
    loss: Annotated[float, msgspec.Meta(ge=0, le=1)] = LinkRule.loss
    burst: Annotated[
        float, msgspec.Meta(ge=1, le=1e6, description="mean burst length (Gilbert–Elliott)")
    ] = LinkRule.burst
    delay_ms: Millis = LinkRule.delay_ms
    jitter_ms: Millis = LinkRule.jitter_ms


class PartitionFile(_Table):
    """[[partition]]: no peer traffic across the groups from ``start`` to ``end`` [s]."""

    groups: Annotated[tuple[AgentIds, ...], msgspec.Meta(min_length=2)]
    start: Seconds
    end: Seconds


class KillFile(_Table):
    """[[kill]]: agent ``agent``'s process killed at ``at`` [s], restarted ``restart_after`` s
    later (never without it)."""

    agent: AgentId
    at: After
    restart_after: After | None = None


class FaultsFile(_Table):
    """A soundseek faults file (``--faults``, a plan's ``faults``): docs/faults.md."""

    seed: Annotated[int, msgspec.Meta(ge=0)] | None = None
    link: tuple[LinkFile, ...] = ()
    partition: tuple[PartitionFile, ...] = ()
    kill: tuple[KillFile, ...] = ()


def parse_faults(doc: dict, n_agents: int, duration: float, text: str = "", source: str = ""):
    """Validate a parsed faults document; raises :class:`FaultsError` with the reason."""
    try:
        faults = convert(doc, FaultsFile, source=source)
    except InputError as exc:
        raise FaultsError(str(exc)) from None
    return from_file(faults, n_agents, duration, text, source)


def load_faults(path, n_agents: int, duration: float) -> FaultPlan:
    p = Path(path)
    if not p.is_file():
        raise FaultsError(f"faults file not found: {path}")
    return faults_from_text(p.read_bytes(), n_agents, duration, source=str(path))


def faults_from_text(text, n_agents: int, duration: float, source: str = "") -> FaultPlan:
    """The fault plan of a faults file's text (str or bytes)."""
    try:
        faults = decode(text, FaultsFile, source=source)
    except InputError as exc:
        raise FaultsError(str(exc)) from None
    text = text.decode() if isinstance(text, bytes) else text
    return from_file(faults, n_agents, duration, text, source)


def from_file(doc: FaultsFile, n_agents: int, duration: float, text="", source="") -> FaultPlan:
    """The :class:`FaultPlan` of a decoded faults file, its cross-field rules checked: agent ids
    below ``n_agents``, windows inside ``duration``, what a rule can act on."""

    def bad(path, message):
        return FaultsError(str(fail(source, path, message)))

    def agents(path, ids):
        for a in ids:
            if a >= n_agents:
                raise bad(path, f"has {a!r}, not an agent id in 0..{n_agents - 1}")
        return ids

    links = []
    for i, d in enumerate(doc.link):
        where = f"link[{i}]"
        rule = LinkRule(
            keys=d.keys,
            senders=None if d.senders is None else agents(f"{where}.from", d.senders),
            receivers=None if d.receivers is None else agents(f"{where}.to", d.receivers),
            loss=d.loss,
            burst=d.burst,
            delay_ms=d.delay_ms,
            jitter_ms=d.jitter_ms,
        )
        if rule.jitter_ms > 0.0 and not rule.world_links:
            raise bad(
                where,
                "jitter_ms acts on the world–agent links only (keys 'world/sense/*', 'agent/*/cmd')",
            )
        if rule.world_links and rule.loss > 0.0:
            raise bad(
                where,
                "loss on the world–agent links (sense, cmd) is not modelled; "
                "give them delay_ms and jitter_ms",
            )
        if rule.loss == 1.0 and rule.burst > 1.0:
            raise bad(where, "loss = 1 leaves no room for bursts; drop 'burst'")
        links.append(rule)
    parts = []
    for i, d in enumerate(doc.partition):
        where = f"partition[{i}]"
        groups = tuple(agents(f"{where}.groups", g) for g in d.groups)
        flat = [a for g in groups for a in g]
        if len(flat) != len(set(flat)):
            raise bad(f"{where}.groups", "an agent is in two groups")
        if not d.start < d.end:
            raise bad(where, f"start ({d.start}) must come before end ({d.end})")
        if d.start >= duration:
            raise bad(f"{where}.start", f"{d.start} s is after the run ends ({duration} s)")
        parts.append(Partition(groups, d.start, d.end))
    kills = []
    for i, d in enumerate(doc.kill):
        agents(f"kill[{i}].agent", (d.agent,))
        if d.at >= duration:
            raise bad(f"kill[{i}].at", f"{d.at} s is after the run ends ({duration} s)")
        kills.append(Kill(d.agent, d.at, d.restart_after))
    by_agent: dict = {}
    for k in sorted(kills, key=lambda k: k.at):
        prev = by_agent.get(k.agent)
        if prev is not None and (
            prev.restart_after is None or k.at <= prev.at + prev.restart_after
        ):
            raise bad("kill", f"agent {k.agent} is killed at {k.at} s while already dead")
        by_agent[k.agent] = k
    return FaultPlan(doc.seed, tuple(links), tuple(parts), tuple(kills), text)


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

"""The thin shell around a node: decode and validate a delivery, hand it to the node, collect output.

Both the in-memory engine and the per-process Zenoh runtime go through :func:`dispatch`, so a
node sees exactly the same messages whatever the transport. Every delivery is checked twice
before it reaches a node: by the wire contract (:func:`soundseek.core.wire.decode_on_key`: what a
message can be checked for on its own) and by the node's :class:`Guard` (what needs the scenario
and the receiver's state). A refused message is counted per key and logged (rate-limited) by
:class:`Rejections`, and changes nothing: the guard's state moves only when it accepts. The
ground station runs the same guard on its own path (``GroundStation.handle_raw``).

What the guard checks, on top of the wire contract
--------------------------------------------------
* **Against the scenario**: agent ids below the team size (senders, ``live``, ``silent``,
  ``map_seq``, ``rel``, area creators and detectors), array lengths (at most one control
  period of readings, one row per body, one per source), positions within a bound around the
  world (twice its extent, plus ten times the distance the reference speed covers in the whole
  run, plus 100 m: agents move at about the reference speed; not the bodies of the world's end,
  so that a run in which a body ran away still ends), intensities at most what the
  sources can give, explored areas with the scenario's r₀, modes 0 or 1, the role each agent
  has, the state vector length of each role, the scenario fingerprint.
* **Time and numbering** (the protocol's invariants): every message carries its control tick
  (a log line, its time) and ``t`` is exactly that tick's time; nothing is later than the run's
  last tick; a sender publishes at most one message per tick on a key (the world's log lines
  excepted), numbered 1, 2, 3… — so ``1 ≤ seq ≤ tick + 1`` (seq 0 is for query replies, which
  are not subscriptions); the multi-source run ends exactly at its duration.
* **Freshness, per (key, sender)**: a message must be of a later tick than the last one accepted
  from that sender on that key (log lines: later (tick, seq)). This refuses replays, duplicates
  and stale messages, and it needs no sequence window: a restarted sender (numbering from 1
  again) is followed because its ticks are new, and an accepted forgery can hold the real
  sender back only up to the forged tick, which the windows below bound.
* **Windows against the receiver's own clock**: the world takes a command only for a period it
  has already sensed (tick ≤ its own). An agent takes the world's senses as one stream: seq and
  tick both advance, the tick at least as much as the seq (one sense per period at most; the
  tick jumps when the world braked and then readmitted the agent, the seq when senses were lost
  on the way), and after the first one only with this scenario's fingerprint and, from one
  period to the next, a position its body can have reached (a sense meant for another agent
  is refused); it takes the
  world's end within ``F_END`` ticks of its latest sense; one from further ahead is held back
  until the agent's senses have come that far (an agent behind a realtime clock hears the end,
  on its own subscription, before the senses still queued for it), and one older than its
  latest sense is refused. A peer's map change or formation
  reading more than ``F_PEER`` ticks ahead of the agent's latest sense is held back: delivered
  if the agent's clock then jumps past it (it had been braked and is readmitted: its peers went
  on without it), refused if the agent reaches that tick step by step (a live peer cannot be
  ahead of it). The ground station follows the world's clock from the sense streams (checked as
  above) and from snapshots that continue their numbering; it takes an agent's message up to
  ``F_GS`` ticks ahead of that clock (further only as the sender's next number), a snapshot up
  to ``F_GS`` ticks ahead (further only as the next one; one snapshot period while it has heard
  no sense), the world's end up to ``F_GS`` ticks ahead, and an agent's final state only for the
  tick the world ended at. Late messages stay welcome where the protocol makes them
  legitimate: a braked agent's old commands (its sign of life) at the world, a slow peer's
  changes at an agent, anything late (but fresh for its key) at the ground station. A message
  the fault model delays is checked on arrival, before it is held (see :func:`dispatch`).
  Before a station has heard from the world it takes the world's first
  messages as they come (so that a station started late can follow a run).

What an outsider on the network can still do (without ``--secure``)
-------------------------------------------------------------------
Nothing here is authentication. A message that looks exactly like the sender's next one — the
right key, sender, sequence number and tick, plausible content — is indistinguishable from the
real one and is taken if it arrives first; the real one is then refused as a duplicate. Anyone
who can subscribe sees what the next one must look like, so an outsider on the network can:

* replace an agent's command for the current period (the world applies it; the agent, whose
  own command is refused, is braked at its deadline and stays braked), a formation reading or
  a map change (a forged explored area is merged), a status (the log and summary show it);
* pose as the world's sense to an agent with a later tick (as after a readmission or lost
  senses): the agent acts on it and refuses the real senses until the run reaches that tick;
* end the run with a forged world end and final states at the right moment (a wrong summary);
* get in first before anything real has arrived: an agent takes its first sense at any tick, a
  ground station that has not heard from the world yet takes the world's first messages;
* answer a rejoining agent's map or formation query with a forged reply, and declare
  liveliness tokens: a token under a real agent's id keeps it "alive" for the world after it
  crashed (it is braked at its deadline instead), one under the station's id lets the world
  start before the real station is up and makes the world and the agents linger after the end
  (up to 30 s);
* read everything, and flood keys (the bus bounds what that costs: soundseek/zenoh_bus.py).

The ``--secure`` mode (mutual TLS and the router's access control, soundseek/secure.py) is what
keeps outsiders off the keys; these checks keep garbage, replays, stale, future, misaddressed
and misnumbered messages — careless or buggy peers, a leftover process of another run, a
replaying tool — out of the nodes, and make sure that what they refuse changes nothing.
"""
from __future__ import annotations

import collections
import logging
import math
import time
from typing import Optional

import numpy as np

from soundseek.core import wire
from soundseek.core.bus import PUT, Delivery
from soundseek.core.jit import kernel
from soundseek.core.faults import DELAY, DROP
from soundseek.core import setup
from soundseek.core.params import MULTI, Scenario, end_tick, log_every

log = logging.getLogger("soundseek")

F_PEER = 2        #: ticks a peer's message may be ahead of an agent's latest sense
F_END = 3         #: ticks the world's end may be ahead of an agent's latest sense
F_GS = 2          #: ticks an agent's message may be ahead of the world's clock at the station
HOLD_PER_KEY = 256    #: peer messages an agent holds back per key (the newest are kept)
HOLD_ENDS = 8         #: world's ends from ahead of its senses an agent holds (the newest kept)
MAX_KEYS = 1024       #: distinct keys counted one by one; the rest are counted together
OTHER_KEYS = "(other keys)"


class Rejections:
    """Counts (per key) and a rate-limited log of messages a node refused.

    The first ``log_limit`` are logged one by one with the reason, then at most one summing line
    every ``every`` seconds (wall time; it only paces the log). Keys beyond ``MAX_KEYS``
    distinct ones are counted under ``"(other keys)"``. ``last_ok`` tells whether the last
    delivery :func:`dispatch` saw was accepted; ``guard`` is the node's :class:`Guard` (made by
    :func:`dispatch` on first use).
    """

    def __init__(self, name: str, log_limit: int = 20, every: float = 10.0) -> None:
        self.name = name
        self.by_key: dict = {}
        self.total = 0
        self.logged = 0
        self.log_limit = log_limit
        self.every = every
        self._since = 0
        self._last_line = 0.0
        self.last_ok = True
        self.guard: Optional["Guard"] = None
        self._guarded = None
        self._guards: dict = {}           # id(node) -> (node, its guard)

    def add(self, key: str, reason: str) -> None:
        if key not in self.by_key and len(self.by_key) >= MAX_KEYS:
            key = OTHER_KEYS
        self.by_key[key] = self.by_key.get(key, 0) + 1
        self.total += 1
        if self.logged < self.log_limit:
            self.logged += 1
            log.warning("%s rejected a message on %s: %s", self.name, key, reason[:300])
            self._last_line = time.monotonic()
            return
        self._since += 1
        now = time.monotonic()
        if now - self._last_line >= self.every:
            top = sorted(self.by_key.items(), key=lambda kv: -kv[1])[:3]
            log.warning("%s rejected %d more messages (%d in all; most on %s), the last on %s: %s",
                        self.name, self._since, self.total,
                        ", ".join(f"{k} ({n})" for k, n in top), key, reason[:200])
            self._since = 0
            self._last_line = now

    def guard_for(self, node, run: str) -> "Guard":
        """The guard of ``node`` (a world or an agent node), made on first use (one per node,
        should several nodes share these counts)."""
        if self.guard is None or self._guarded is not node:
            hit = self._guards.get(id(node))
            if hit is None or hit[0] is not node:
                if hasattr(node, "role") and hasattr(node, "id"):
                    g = Guard(node.s, run, "agent", ident=node.id)
                else:
                    g = Guard(node.s, run, "world", clock=lambda: node.tick)
                hit = self._guards[id(node)] = (node, g)
            self.guard, self._guarded = hit[1], node
        return self.guard


def dispatch(node, run: str, delivery: Delivery, rejections: Rejections, faults=None,
             held: Optional[list] = None, guard: Optional["Guard"] = None) -> list:
    """Feed one delivery to a world/agent node; returns its output [(key, bytes), ...].

    The delivery is decoded and validated by the wire contract and the node's :class:`Guard`
    (``rejections.guard`` unless given); a refused one is counted and goes no further. With a
    fault model (an agent's receiving side), a peer message may be dropped (the node is told, so
    that it does not wait for it) or held back (``held``) until the node's sim time reaches its
    release time; held messages are released before the next ``sense``. Peer messages the guard
    held back (from beyond the agent's clock) are released, or refused, when a sense moves the
    agent's clock: before that sense, through the fault model like any other. A world's end the
    guard held back (from ahead of the agent's senses) comes after the sense that brings the
    agent within ``F_END`` ticks of it.
    """
    if delivery.kind != PUT:
        return []
    if guard is None:
        guard = rejections.guard_for(node, run)
    key = delivery.key
    try:
        msg = wire.decode_on_key(run, key, delivery.payload)
        now = guard.admit(key, msg)
    except wire.WireError as exc:
        rejections.last_ok = False
        rejections.add(key, str(exc))
        return []
    rejections.last_ok = True
    if not now:
        return []           # held back by the guard
    out = []
    if msg.kind == "sense" and guard.held_count:
        out += _take(node, run, guard.release(), rejections, faults, held)
    out += _deliver(node, run, key, msg, faults, held)
    if msg.kind == "sense" and guard.held_ends:
        # the world's end after the sense that brought the agent near it
        out += _take(node, run, guard.release_ends(), rejections, faults, held)
    return out


def _take(node, run: str, verdicts: tuple, rejections: Rejections, faults, held) -> list:
    """Deliver what the guard released, count what it refused: ``verdicts`` is
    ([(key, msg), ...], [(key, reason), ...])."""
    released, refused = verdicts
    for k, reason in refused:
        rejections.add(k, reason)
    out = []
    for k, m in released:
        out += _deliver(node, run, k, m, faults, held)
    return out


def _deliver(node, run: str, key: str, msg, faults, held) -> list:
    kind = msg.kind
    out = []
    if faults is not None:
        if kind == "sense" and held:
            ready = sorted((h for h in held if h[0] <= msg.t),
                           key=lambda h: (h[0], h[1].sender, h[1].seq))
            held[:] = [h for h in held if h[0] > msg.t]
            for _release, m in ready:
                out += node.handle(m.kind, m.sender, m)
        verdict, release = faults.decide(_relative(run, key), kind, msg.sender, msg.seq, msg.t)
        if verdict == DROP:
            return out + node.peer_missed(kind, msg.sender, msg)
        if verdict == DELAY:
            held.append((release, msg))
            return out + node.peer_missed(kind, msg.sender, msg, later=True)
    return out + node.handle(kind, msg.sender, msg)


def _relative(run: str, key: str) -> str:
    p = wire.prefix(run) + "/"
    return key[len(p):] if key.startswith(p) else key


# ------------------------------------------------------------------ the guard
def _fail(reason: str):
    raise wire.WireError(reason)


@kernel
def _cols_within(a, c0, c1, bound) -> bool:
    """|a[i, j]| <= bound for every row i and c0 <= j < c1 (a 2-D float array; NaN fails)."""
    for i in range(a.shape[0]):
        for j in range(c0, c1):
            if not abs(a[i, j]) <= bound:
                return False
    return True


_WORLD_KINDS = frozenset(("sense", "world_state", "world_end", "log"))
_PEER_KINDS = frozenset(("map", "reading"))


class Guard:
    """The stateful and scenario-aware checks every delivery of one receiver goes through.

    ``role`` is ``"world"`` (then ``clock()`` gives the world's current tick), ``"agent"``
    (``ident`` its id) or ``"gs"``. :meth:`admit` takes a message the wire contract accepted on
    ``key``: it returns True (deliver it now) or False (held back: a peer's message from beyond
    the agent's clock, see :meth:`release`), or raises :class:`~soundseek.core.wire.WireError` with
    the reason — and then changes nothing. See the module docstring for the rules.
    """

    def __init__(self, scenario: Scenario, run: str, role: str, ident: Optional[int] = None,
                 clock=None, state_len: Optional[dict] = None) -> None:
        if role not in ("world", "agent", "gs"):
            raise ValueError(f"unknown receiver role {role!r}")
        s = scenario
        self.run = run
        self.role = role
        self.ident = ident
        self.clock = clock
        self.n = s.n_agents
        self.spp = s.physics.steps_per_period
        self.ts = s.physics.ts
        self.dt = self.spp * self.ts
        self.end = end_tick(s)
        self.every = log_every(s)
        self.multi = s.kind == MULTI
        self.fp = s.fingerprint()
        sources = np.asarray(setup.sources(s), dtype=float).reshape(-1, 2)
        starts = np.asarray(setup.initial_positions(s), dtype=float).reshape(-1, 2)
        extent = float(np.max(np.abs(np.vstack([sources, starts])))) if sources.size else \
            float(np.max(np.abs(starts)))
        self.bound = 2.0 * extent + 10.0 * s.control.c * s.end_time + 100.0
        self.n_sources = sources.shape[0]
        self.i_max = max(1, self.n_sources) * s.physics.w0 / (4.0 * math.pi) * (1.0 + 1e-9)
        self.r0 = s.multi.r0
        self.max_areas = s.multi.max_areas
        if self.multi:
            self.roles = ["explorer"] * self.n
        else:
            self.roles = ["leader" if a in s.single.leaders else "follower"
                          for a in range(self.n)]
        if role == "gs" and state_len is None:
            raise ValueError("a ground station's guard needs the agents' state lengths")
        self.state_len = state_len or {}   # role -> numbers in its final state (the station's)
        self.per_tick_log = 2 * self.n + 4
        self.streams: dict = {}          # (key, sender) -> [last seq, last tick]
        self.sense_tau = -1              # agent: tick of its latest accepted sense
        self.gs_clock = -1               # gs: the world's clock as the station knows it
        self.end_tau: Optional[int] = None
        self._held: dict = {}            # key -> deque of held messages (agents)
        self.held_count = 0
        self.held_ends: collections.deque = collections.deque(maxlen=HOLD_ENDS)
        self._jumped = False
        self._sensed = False             # a sense has been accepted
        self._sense_keys: set = set()    # sense keys of agents in the team
        self._last_p = None              # agent: its position and velocity in its latest sense
        self._last_v = None
        self._content = {"sense": self._sense, "cmd": self._cmd, "status": self._status,
                         "reading": self._reading, "map": self._map,
                         "world_state": self._world_state, "world_end": self._world_end,
                         "final": self._final}

    # -------------------------------------------------------------- admission
    def admit(self, key: str, msg: wire.Message) -> bool:
        """True: deliver now; False: held back; raises WireError (nothing changes) otherwise."""
        kind = msg.kind
        s = msg.seq
        sender = msg.sender
        t = msg.t
        tick = getattr(msg, "tick", None)
        if s < 1:
            _fail("seq 0 is for query replies, not for publications")
        if tick is None:                       # log lines carry no tick: the time gives it
            tau = int(round(t / self.dt))
        else:
            tau = tick
        if tau * self.spp * self.ts != t:
            _fail(f"t = {t!r} is not the time of tick {tau}")
        if tau > self.end:
            _fail(f"tick {tau} is after the run's last tick ({self.end})")
        if s > (self.per_tick_log if kind == "log" else 1) * (tau + 1):
            _fail(f"seq {s} is more messages than a sender makes by tick {tau}")
        if type(sender) is int and sender >= self.n:
            _fail(f"agent {sender} is not in this team of {self.n}")
        if kind == "sense":
            if key not in self._sense_keys:
                info = wire.kind_of_key(self.run, key)
                if info is not None and info[1] is not None and info[1] >= self.n:
                    _fail(f"a sense for agent {info[1]}, not in this team of {self.n}")
                if len(self._sense_keys) < 4 * self.n:
                    self._sense_keys.add(key)
            if self.role != "gs":      # (the station only counts senses: the contract checked them)
                self._sense(msg, tau, sender)
        else:
            check = self._content.get(kind)
            if check is not None:
                check(msg, tau, sender)
        rkey = (key, sender)
        rec = self.streams.get(rkey)
        if rec is not None:
            if kind == "log":
                if (tau, s) <= (rec[1], rec[0]):
                    _fail(f"replayed or old: (tick {tau}, seq {s}) after (tick {rec[1]}, "
                          f"seq {rec[0]})")
            elif tau <= rec[1]:
                _fail(f"replayed or old: tick {tau} after tick {rec[1]} (seq {s} after {rec[0]})")
        role = self.role
        advance = False
        if kind == "sense":
            # the world never restarts and senses an agent at most once per tick, so the seq and
            # the tick of its senses to one agent advance together, the tick at least as fast
            if rec is not None and not 0 < s - rec[0] <= tau - rec[1]:
                _fail(f"does not continue the world's stream (seq {rec[0]} -> {s}, tick "
                      f"{rec[1]} -> {tau})")
            if (rec is None and role == "gs" and self.gs_clock >= 0
                    and tau > self.gs_clock + F_GS):
                _fail(f"tick {tau} is ahead of the world's clock ({self.gs_clock})")
            advance = True
            fp = None if msg.fp is wire.UNSET else msg.fp
            if role == "gs" and fp is not None and fp != self.fp:
                _fail("another scenario's fingerprint")
            if role == "agent" and rec is not None:
                if fp != self.fp:
                    _fail("another scenario's fingerprint (after senses with this one's)")
                if tau == rec[1] + 1 and self._last_p is not None:
                    self._continuous(msg)
        elif role == "world":
            if kind == "cmd" and self.clock is not None and tau > self.clock():
                _fail(f"a command for tick {tau}, not sensed yet (the world is at "
                      f"{self.clock()})")
        elif role == "agent":
            c = self.sense_tau
            if kind == "world_end":
                if tau < c:
                    _fail(f"the run's end at tick {tau}, this agent is at tick {c}")
                if tau > c + F_END:
                    self.held_ends.append((key, msg))
                    return False
            elif kind in _PEER_KINDS and tau > max(c, 0) + F_PEER:
                self._hold(key, msg)
                return False
        else:   # the ground station (the world starts at tick 0, after the station is up)
            c = max(self.gs_clock, 0)
            if kind == "world_state":
                # a snapshot comes after the senses of its tick; one that continues the
                # snapshots' numbering may be further ahead (no senses: every agent is braked);
                # a station that never heard a sense allows one snapshot period
                nxt = rec is not None and s == rec[0] + 1
                base, slack = c, F_GS
                if not self._sensed:
                    base, slack = (max(c, rec[1]) if rec is not None else c), self.every + F_GS
                if self.gs_clock >= 0 and tau > base + slack and not nxt:
                    _fail(f"tick {tau} is ahead of the world's clock ({c})")
                advance = nxt or (rec is None and (self.gs_clock < 0 or tau <= c + F_GS))
            elif kind == "world_end":
                if tau > c + F_GS:
                    _fail(f"the run's end at tick {tau}, the world is at tick {c}")
                advance = True
            elif kind == "final":
                if self.end_tau is None or tau != self.end_tau:
                    _fail(f"a final state for tick {tau}, the run ended at "
                          f"{self.end_tau if self.end_tau is not None else '(not yet)'}")
            elif tau > c + F_GS and not (rec is not None and s > rec[0]):
                # (a known stream may run ahead of the clock the station has heard: after an
                # outage the world's senses come later than the agents' next messages)
                _fail(f"tick {tau} is ahead of the world's clock ({c})")
        # accepted: commit
        if kind == "sense":          # (the first sense counts as a jump: from nowhere to there)
            self._jumped = rec is None or tau > rec[1] + 1
        if rec is None:
            self.streams[rkey] = [s, tau]
        else:
            rec[0] = s
            rec[1] = tau
        if kind == "world_end":
            self.end_tau = tau
        if kind == "sense":
            self._sensed = True
        if advance:
            if role == "agent":
                if tau > self.sense_tau:
                    self.sense_tau = tau
                self._last_p = msg.p
                self._last_v = msg.vel
            elif tau > self.gs_clock:
                self.gs_clock = tau
        return True

    def _continuous(self, msg: wire.Sense) -> None:
        """An agent's body moves continuously: over one period (a constant command, Euler steps)
        its position moves by at most its larger speed at either end times the period. A sense
        meant for another agent (the world's message on the wrong key) jumps by metres."""
        p0, v0, p1, v1 = self._last_p, self._last_v, msg.p, msg.vel
        vmax = max(math.hypot(v0[0], v0[1]), math.hypot(v1[0], v1[1]))
        step = math.hypot(p1[0] - p0[0], p1[1] - p0[1])
        if step > 1.5 * vmax * self.dt + 1e-6 * (1.0 + abs(p1[0]) + abs(p1[1])):
            _fail(f"this agent cannot have moved {step:.3g} m in one period (at "
                  f"{vmax:.3g} m/s): a sense for another agent?")

    def _hold(self, key: str, msg: wire.Message) -> None:
        q = self._held.get(key)
        if q is None:
            if len(self._held) >= 4 * self.n + 8:
                _fail("too many keys held back")
            q = self._held[key] = collections.deque(maxlen=HOLD_PER_KEY)
        if len(q) == q.maxlen:
            self.held_count -= 1
        q.append(msg)
        self.held_count += 1

    def release(self) -> tuple:
        """After a sense: ([(key, msg), ...] held messages to deliver now, [(key, reason), ...]
        refused ones). Held messages come into the agent's window when its clock moves; they are
        delivered if it jumped there (it had been braked: its peers went on without it) and
        refused if it stepped there (no live peer can be ahead of it)."""
        out, refused = [], []
        c = self.sense_tau
        for key in list(self._held):
            q = self._held[key]
            keep = collections.deque(maxlen=HOLD_PER_KEY)
            for msg in q:
                tau = msg.tick
                if tau > c + F_PEER:
                    keep.append(msg)
                    continue
                rec = self.streams.get((key, msg.sender))
                if not self._jumped:
                    refused.append((key, f"tick {tau} came while this agent stepped to tick "
                                         f"{c}: ahead of any live peer"))
                elif rec is not None and tau <= rec[1]:
                    refused.append((key, f"replayed or old: tick {tau} after tick {rec[1]}"))
                else:
                    if rec is None:
                        self.streams[(key, msg.sender)] = [msg.seq, tau]
                    else:
                        rec[0], rec[1] = msg.seq, tau
                    out.append((key, msg))
            if keep:
                self._held[key] = keep
            else:
                del self._held[key]
        self.held_count = sum(len(q) for q in self._held.values())
        return out, refused

    def release_ends(self) -> tuple:
        """After a sense: ([(key, msg)] the world's end, admitted now that the agent's senses
        have come within ``F_END`` ticks of it, [(key, reason), ...] refused ones)."""
        out, refused = [], []
        held = sorted(self.held_ends, key=lambda km: km[1].tick)
        self.held_ends.clear()
        for key, msg in held:
            if out or msg.tick > self.sense_tau + F_END:
                self.held_ends.append((key, msg))
                continue
            try:
                if self.admit(key, msg):
                    out.append((key, msg))
            except wire.WireError as exc:
                refused.append((key, str(exc)))
        return out, refused

    def check_reply(self, key: str, msg: wire.Message) -> wire.Message:
        """The scenario checks of a query reply (decoded by :func:`wire.decode_reply`): it is
        not a publication, so it has no stream to continue; returns ``msg`` or raises."""
        tau = max(msg.tick, 0)
        if tau * self.spp * self.ts != msg.t:
            _fail(f"t = {msg.t!r} is not the time of tick {tau}")
        if tau > self.end:
            _fail(f"tick {tau} is after the run's last tick ({self.end})")
        if msg.sender >= self.n:
            _fail(f"agent {msg.sender} is not in this team of {self.n}")
        if msg.kind == "map":
            self._map(msg, tau, msg.sender)
        return msg

    # -------------------------------------------------------------- content (per kind)
    def _ids(self, ids, what: str) -> None:
        if len(set(ids)) != len(ids):
            _fail(f"{what}: an agent id is repeated")
        if ids and max(ids) >= self.n:
            _fail(f"{what}: agent {max(ids)} is not in this team of {self.n}")

    def _within(self, arr, what: str, cols=(0, None), bound=None) -> None:
        """Columns ``cols`` (first, end) of the rows of ``arr`` are within ±bound."""
        bound = self.bound if bound is None else bound
        a = np.asarray(arr, dtype=np.float64)
        if len(a) and not _cols_within(a, cols[0], a.shape[1] if cols[1] is None else cols[1],
                                       float(bound)):
            _fail(f"{what}: a position more than {bound:.0f} m away")

    def _pos(self, p, what: str) -> None:
        if abs(p[0]) > self.bound or abs(p[1]) > self.bound:
            _fail(f"{what}: a position more than {self.bound:.0f} m away")

    def _mode(self, v, what: str = "mode") -> None:
        if v != 0.0 and v != 1.0:
            _fail(f"{what} {v} is neither listening (0) nor movement (1)")

    def _readings(self, rows, track, what: str) -> None:
        m = len(rows)
        if not 1 <= m <= self.spp:
            _fail(f"{what}: {m} readings, a control period has 1..{self.spp}")
        if track is not None:
            if len(track) != m:
                _fail(f"{what}: {m} readings but {len(track)} positions")
            self._within(track, "track")
        if float(np.asarray(rows).max()) > self.i_max:
            _fail(f"{what}: an intensity above what the sources give")

    def _sense(self, msg, tau, sender) -> None:
        live = msg.live
        self._ids(live, "live")
        if self.role == "agent" and self.ident not in live:
            _fail(f"a sense for agent {self.ident}, which it does not list as live")
        ms = msg.map_seq
        if ms is not wire.UNSET:
            if not self.multi and ms:
                _fail("map_seq in a single-source run")
            self._ids([a for a, _v in ms], "map_seq")
            if any(v > tau + 1 for _a, v in ms):
                _fail("map_seq: more map changes than ticks")
        rel = msg.rel
        if self.multi:
            if rel:
                _fail("rel in a multi-source run")
        elif self.role == "agent":
            if rel is wire.UNSET:
                _fail("a single-source sense without rel")
            rel = np.asarray(rel, dtype=np.float64).reshape(-1, 5)
            ids = rel[:, 0]
            if len(rel) > self.n - 1 or not np.all(ids == np.floor(ids)):
                _fail("rel: not one row per other member")
            ids = [int(x) for x in ids]
            self._ids(ids, "rel")
            if self.ident in ids or (ids and min(ids) < 0):
                _fail("rel: a row for this agent itself")
            self._within(rel, "rel", (1, 3), 2.0 * self.bound)
        self._pos(msg.p, "p")
        self._readings(msg.mics, msg.track, "mics")

    def _cmd(self, msg, tau, sender) -> None:
        self._mode(msg.mode)
        if msg.fmode is not None and msg.fmode is not wire.UNSET:
            self._mode(msg.fmode, "fmode")
        if msg.map_seq > tau + 1:
            _fail("map_seq: more map changes than ticks")

    def _status(self, msg, tau, sender) -> None:
        if msg.role != self.roles[sender]:
            _fail(f"agent {sender} is a {self.roles[sender]}, not a {msg.role}")
        self._mode(msg.mode)
        self._pos(msg.p, "p")
        if msg.detections > tau + 1:
            _fail("more detections than ticks")

    def _reading(self, msg, tau, sender) -> None:
        if self.multi:
            _fail("formation readings in a multi-source run")
        self._readings(msg.intens, msg.track, "intens")

    def _areas(self, areas, growths, tau) -> None:
        n = self.n
        if len(areas) > self.max_areas or len(growths) > self.max_areas:
            _fail("more explored areas than a replica holds")
        if len(areas):
            a = np.asarray(areas)
            key = a[:, :2]
            if not (np.all(key == np.floor(key)) and a[:, 0].min() >= 0 and a[:, 0].max() < n
                    and a[:, 1].min() >= 0 and a[:, 1].max() <= tau + 1):
                _fail("areas: not (creator in the team, sequence number) keys")
            if not np.all(a[:, 4] == self.r0):
                _fail("areas: a radius other than r0")
            self._within(a, "areas", (2, 4))
        if len(growths):
            g = np.asarray(growths)
            key = g[:, :4]
            ids = g[:, [0, 2]]
            seqs = g[:, [1, 3]]
            if not (np.all(key == np.floor(key)) and ids.min() >= 0 and ids.max() < n
                    and seqs.min() >= 0 and seqs.max() <= tau + 1):
                _fail("growths: not (agent in the team, sequence number) keys")
            self._within(g, "growths", (4, 6))

    def _map(self, msg, tau, sender) -> None:
        if not self.multi:
            _fail("explored areas in a single-source run")
        areas, growths = msg.areas, msg.growths
        self._areas(areas, growths, tau)
        if not msg.full:
            if len(areas) + len(growths) != 1:
                _fail("a map change holds exactly one area or one growth")
            who = areas[0][0] if len(areas) else growths[0][2]
            if who != sender:
                _fail(f"agent {sender} announcing a change made by agent {int(who)}")
        if msg.map_seq > tau + 1:
            _fail("map_seq: more map changes than ticks")

    def _world_state(self, msg, tau, sender) -> None:
        if msg.fp is not wire.UNSET and msg.fp != self.fp:
            _fail("another scenario's fingerprint")
        n = self.n
        if len(msg.pos) != n or len(msg.vel) != n or len(msg.modes) != n:
            _fail(f"not one row per agent ({n})")
        if len(msg.sources) != self.n_sources:
            _fail(f"not one row per source ({self.n_sources})")
        self._ids(msg.silent, "silent")
        self._within(msg.pos, "pos")
        self._within(msg.sources, "sources")
        for m in msg.modes:
            if m is not None:
                self._mode(m)

    def _world_end(self, msg, tau, sender) -> None:
        if len(msg.bodies) != self.n:
            _fail(f"not one body per agent ({self.n})")
        if len(msg.sources) != self.n_sources:
            _fail(f"not one row per source ({self.n_sources})")
        # (the bodies' final positions are not bounded: in realtime, agents that lag far enough
        # behind the clock can drive a body out of any bound, and the run must still end)
        self._within(msg.sources, "sources")
        reason = msg.reason
        if self.multi and (reason != "duration" or tau != self.end):
            _fail(f"a multi-source run ends at its duration (tick {self.end}), not {reason!r} "
                  f"at tick {tau}")
        if not self.multi and (reason == "duration" or (reason == "time limit"
                                                         and tau != self.end)):
            _fail(f"a single-source run does not end by {reason!r} at tick {tau}")

    def _final(self, msg, tau, sender) -> None:
        role = self.roles[sender]
        if role not in self.state_len:
            _fail("final states go to the ground station")
        if len(msg.state) != self.state_len[role]:
            _fail(f"a {role}'s state has {self.state_len[role]} numbers, not "
                  f"{len(msg.state)}")
        areas = msg.areas or []
        growths = msg.growths or []
        if role != "explorer" and (len(areas) or len(growths)):
            _fail("explored areas from a formation member")
        self._areas(areas, growths, tau)

"""The receiver guards: what a delivery must be, in its stream and against its receiver's clock.

Every delivery is checked twice before it reaches a node: by the wire contract
(:func:`soundseek.core.wire.decode_on_key`: what a message can be checked for on its own) and by
its receiver's guard (what needs the scenario and the receiver's state). A guard is the shared
stream check of :class:`Guard` under one admission rule per receiver (:class:`WorldGuard`,
:class:`AgentGuard`, :class:`StationGuard`, each documenting its windows). A refused message
raises :class:`~soundseek.core.wire.WireError` and changes nothing: a guard's state moves only
when it accepts. The world and the agents are fed through :func:`soundseek.core.node.dispatch`;
the ground station runs its guard on its own path (``GroundStation.handle_raw``).

What every receiver checks (:class:`Guard`)
-------------------------------------------
* **Against the scenario**: the content of each kind (:class:`soundseek.core.content.Content`):
  agent ids below the team size, array lengths, positions, intensities, explored areas, modes,
  roles, state lengths, the scenario fingerprint.
* **Time and numbering** (the protocol's invariants): every message carries its control tick
  (a log line, its time) and ``t`` is exactly that tick's time; nothing is later than the run's
  last tick; a sender publishes at most one message per tick on a key (the world's log lines
  excepted), numbered 1, 2, 3… — so ``1 ≤ seq ≤ tick + 1`` (seq 0 is for query replies, which
  are not subscriptions); the multi-source run ends exactly at its duration.
* **Freshness, per (key, sender)**: a message must be of a later tick than the last one accepted
  from that sender on that key (log lines: later (tick, seq)). This refuses replays, duplicates
  and stale messages, and it needs no sequence window: a restarted sender (numbering from 1
  again) is followed because its ticks are new, and an accepted forgery can hold the real
  sender back only up to the forged tick, which the receivers' windows bound. The world's
  senses to one agent are one stream: seq and tick both advance, the tick at least as much as
  the seq (one sense per period at most; the tick jumps when the world braked and then
  readmitted the agent, the seq when senses were lost on the way).

Late messages stay welcome where the protocol makes them legitimate: a braked agent's old
commands (its sign of life) at the world, a slow peer's changes at an agent, anything late (but
fresh for its key) at the ground station. A message the fault model delays is checked on
arrival, before it is held.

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
* read everything, and flood keys (the bus bounds what that costs:
  soundseek/runtime/transport/zenoh_bus.py).

The ``--secure`` mode (mutual TLS and the router's access control, soundseek/runtime/transport/secure.py)
is what keeps outsiders off the keys; these checks keep garbage, replays, stale, future,
misaddressed and misnumbered messages — careless or buggy peers, a leftover process of another
run, a replaying tool — out of the nodes, and make sure that what they refuse changes nothing.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Callable

import msgspec

from soundseek.core import wire
from soundseek.core.content import Content, fail
from soundseek.core.params import Scenario, end_tick, log_every

F_PEER = 2  #: ticks a peer's message may be ahead of an agent's latest sense
F_END = 3  #: ticks the world's end may be ahead of an agent's latest sense
F_GS = 2  #: ticks an agent's message may be ahead of the world's clock at the station
HOLD_PER_KEY = 256  #: peer messages an agent holds back per key (the newest are kept)
HOLD_ENDS = 8  #: world's ends from ahead of its senses an agent holds (the newest kept)

_PEER_KINDS = frozenset(("map", "reading"))
_NOTHING = ((), ())


class Guard:
    """The stream check every receiver runs; a receiver's rule is a subclass's :meth:`_rule`.

    :meth:`admit` takes a message the wire contract accepted on ``key``: it returns True
    (deliver it now) or False (held back, see :meth:`release`), or raises
    :class:`~soundseek.core.wire.WireError` with the reason — and then changes nothing.
    """

    def __init__(self, scenario: Scenario, run: str, state_len: dict | None = None) -> None:
        s = scenario
        self.run = run
        self.n = s.n_agents
        self.spp = s.physics.steps_per_period
        self.ts = s.physics.ts
        self.dt = self.spp * self.ts
        self.end = end_tick(s)
        self.fp = s.fingerprint()
        self.content = Content(s, state_len)
        self.per_tick_log = 2 * self.n + 4
        self.streams: dict = {}  # (key, sender) -> [last seq, last tick]
        self._sense_keys: set = set()  # sense keys of agents in the team

    def decode(self, key: str, payload) -> wire.Message:
        """The delivery on ``key`` decoded and checked by the wire contract
        (:func:`soundseek.core.wire.decode_on_key`), as this receiver decodes it."""
        return wire.decode_on_key(self.run, key, payload)

    def admit(self, key: str, msg: wire.Message) -> bool:
        """True: deliver now; False: held back; raises WireError (nothing changes) otherwise."""
        tau = self._header(msg)
        if msg.kind == "sense":
            self._sense_key(key)
            self._sense(msg, tau)
        else:
            check = self.content.by_kind.get(msg.kind)
            if check is not None:
                check(msg, tau, msg.sender)
        rec = self._stream(key, msg, tau)
        if not self._rule(key, msg, tau, rec):
            return False
        if rec is None:
            self.streams[(key, msg.sender)] = [msg.seq, tau]
        else:
            rec[0], rec[1] = msg.seq, tau
        return True

    def _rule(self, key: str, msg: wire.Message, tau: int, rec: list | None) -> bool:
        """The receiver's own checks, after the shared ones (``rec``: [seq, tick] of the last
        message accepted on the stream, or None); False holds the message back. Moves the
        receiver's clock, last: nothing may fail after."""
        return True

    def _sense(self, msg: wire.Sense, tau: int) -> None:
        """The content of a sense, as this receiver reads it."""
        self.content.sense(msg, tau)

    def _header(self, msg: wire.Message) -> int:
        """The message's tick, once its numbering, time and sender fit the scenario."""
        s, t = msg.seq, msg.t
        tick = getattr(msg, "tick", None)
        if s < 1:
            fail("seq 0 is for query replies, not for publications")
        tau = int(round(t / self.dt)) if tick is None else tick  # (log lines: from the time)
        if tau * self.spp * self.ts != t:
            fail(f"t = {t!r} is not the time of tick {tau}")
        if tau > self.end:
            fail(f"tick {tau} is after the run's last tick ({self.end})")
        if s > (self.per_tick_log if msg.kind == "log" else 1) * (tau + 1):
            fail(f"seq {s} is more messages than a sender makes by tick {tau}")
        if type(msg.sender) is int and msg.sender >= self.n:
            fail(f"agent {msg.sender} is not in this team of {self.n}")
        return tau

    def _sense_key(self, key: str) -> None:
        if key not in self._sense_keys:
            info = wire.kind_of_key(self.run, key)
            if info is not None and info[1] is not None and info[1] >= self.n:
                fail(f"a sense for agent {info[1]}, not in this team of {self.n}")
            if len(self._sense_keys) < 4 * self.n:
                self._sense_keys.add(key)

    def _stream(self, key: str, msg: wire.Message, tau: int) -> list | None:
        """[seq, tick] of the stream's last accepted message (None: a new stream), once ``msg``
        is fresh on it (a sense also continues the world's numbering)."""
        s = msg.seq
        rec = self.streams.get((key, msg.sender))
        if rec is None:
            return None
        if msg.kind == "log":
            if (tau, s) <= (rec[1], rec[0]):
                fail(f"replayed or old: (tick {tau}, seq {s}) after (tick {rec[1]}, seq {rec[0]})")
        elif tau <= rec[1]:
            fail(f"replayed or old: tick {tau} after tick {rec[1]} (seq {s} after {rec[0]})")
        # the world never restarts and senses an agent at most once per tick, so the seq and
        # the tick of its senses to one agent advance together, the tick at least as fast
        if msg.kind == "sense" and not 0 < s - rec[0] <= tau - rec[1]:
            fail(
                f"does not continue the world's stream (seq {rec[0]} -> {s}, tick "
                f"{rec[1]} -> {tau})"
            )
        return rec

    def release(self) -> tuple:
        """After a sense: ([(key, msg), ...] held messages to deliver now, [(key, reason), ...]
        refused ones); only an agent holds messages back."""
        return _NOTHING

    def release_ends(self) -> tuple:
        """After a sense: (the world's ends to deliver now, refused ones), as :meth:`release`."""
        return _NOTHING

    def check_reply(self, key: str, msg: wire.Message) -> wire.Message:
        """The scenario checks of a query reply (decoded by :func:`wire.decode_reply`): it is
        not a publication, so it has no stream to continue; returns ``msg`` or raises."""
        tau = max(msg.tick, 0)
        if tau * self.spp * self.ts != msg.t:
            fail(f"t = {msg.t!r} is not the time of tick {tau}")
        if tau > self.end:
            fail(f"tick {tau} is after the run's last tick ({self.end})")
        if msg.sender >= self.n:
            fail(f"agent {msg.sender} is not in this team of {self.n}")
        if msg.kind == "map":
            self.content.map(msg, tau, msg.sender)
        return msg


class WorldGuard(Guard):
    """The world's rule: a command only for a period it has already sensed (tick ≤ its own,
    ``clock()``); older ones are welcome (a braked agent's sign of life)."""

    def __init__(self, scenario: Scenario, run: str, clock: Callable[[], int]) -> None:
        super().__init__(scenario, run)
        self.clock = clock

    def _rule(self, key, msg, tau, rec) -> bool:
        if msg.kind == "cmd" and tau > self.clock():
            fail(f"a command for tick {tau}, not sensed yet (the world is at {self.clock()})")
        return True


class AgentGuard(Guard):
    """An agent's rule, against its clock: the tick of its latest sense (:attr:`sense_tau`).

    After its first sense, it takes senses only with this scenario's fingerprint and, from one
    period to the next, with a position its body can have reached (a sense meant for another
    agent is refused). It takes the world's end within ``F_END`` ticks of its latest sense; one
    from further ahead is held back until its senses have come that far (an agent behind a
    realtime clock hears the end, on its own subscription, before the senses still queued for
    it), and one older than its latest sense is refused. A peer's map change or formation
    reading more than ``F_PEER`` ticks ahead of its latest sense is held back: delivered if its
    clock then jumps past it (it had been braked and is readmitted: its peers went on without
    it), refused if it reaches that tick step by step (a live peer cannot be ahead of it).
    """

    def __init__(self, scenario: Scenario, run: str, ident: int) -> None:
        super().__init__(scenario, run)
        self.ident = ident
        self.sense_tau = -1  # the tick of its latest accepted sense
        self._last_p = None  # its position and velocity in that sense
        self._last_v = None
        self._jumped = False  # that sense came after a gap of periods
        self._held: dict = {}  # key -> deque of held peer messages
        self.held_count = 0
        self.held_ends: collections.deque = collections.deque(maxlen=HOLD_ENDS)
        self._own_sense = wire.key_sense(run, ident)
        self._sense_decoder = msgspec.msgpack.Decoder(self.content.sense_type)

    def decode(self, key: str, payload) -> wire.Message:
        """Its own senses are decoded with this run's bounds (checked in C, see
        :func:`soundseek.core.wire.bounded_sense`): :meth:`admit` checks only what relates
        their fields; other deliveries as every receiver decodes them."""
        if key == self._own_sense:
            return wire.decode(payload, "sense", "world", self._sense_decoder)
        return wire.decode_on_key(self.run, key, payload)

    def _sense(self, msg, tau) -> None:
        self.content.sense(msg, tau, self.ident)

    def _rule(self, key, msg, tau, rec) -> bool:
        kind = msg.kind
        c = self.sense_tau
        if kind == "sense":
            if rec is not None:
                if (None if msg.fp is wire.UNSET else msg.fp) != self.fp:
                    fail("another scenario's fingerprint (after senses with this one's)")
                if tau == rec[1] + 1 and self._last_p is not None:
                    self._continuous(msg)
            # (the first sense counts as a jump: from nowhere to there)
            self._jumped = rec is None or tau > rec[1] + 1
            self.sense_tau = max(c, tau)
            self._last_p, self._last_v = msg.p, msg.vel
        elif kind == "world_end":
            if tau < c:
                fail(f"the run's end at tick {tau}, this agent is at tick {c}")
            if tau > c + F_END:
                self.held_ends.append((key, msg))
                return False
        elif kind in _PEER_KINDS and tau > max(c, 0) + F_PEER:
            self._hold(key, msg)
            return False
        return True

    def _continuous(self, msg: wire.Sense) -> None:
        """An agent's body moves continuously: over one period (a constant command, Euler steps)
        its position moves by at most its larger speed at either end times the period. A sense
        meant for another agent (the world's message on the wrong key) jumps by metres."""
        p0, v0, p1, v1 = self._last_p, self._last_v, msg.p, msg.vel
        vmax = max(math.hypot(v0[0], v0[1]), math.hypot(v1[0], v1[1]))
        step = math.hypot(p1[0] - p0[0], p1[1] - p0[1])
        if step > 1.5 * vmax * self.dt + 1e-6 * (1.0 + abs(p1[0]) + abs(p1[1])):
            fail(
                f"this agent cannot have moved {step:.3g} m in one period (at "
                f"{vmax:.3g} m/s): a sense for another agent?"
            )

    def _hold(self, key: str, msg: wire.Message) -> None:
        q = self._held.get(key)
        if q is None:
            if len(self._held) >= 4 * self.n + 8:
                fail("too many keys held back")
            q = self._held[key] = collections.deque(maxlen=HOLD_PER_KEY)
        if len(q) == q.maxlen:
            self.held_count -= 1
        q.append(msg)
        self.held_count += 1

    def release(self) -> tuple:
        """Held peer messages come into the agent's window when its clock moves: delivered if
        it jumped there, refused if it stepped there (no live peer can be ahead of it)."""
        if not self.held_count:
            return _NOTHING
        out, refused = [], []
        c = self.sense_tau
        for key in list(self._held):
            keep = collections.deque(maxlen=HOLD_PER_KEY)
            for msg in self._held[key]:
                tau = msg.tick
                if tau > c + F_PEER:
                    keep.append(msg)
                    continue
                rec = self.streams.get((key, msg.sender))
                if not self._jumped:
                    refused.append(
                        (
                            key,
                            f"tick {tau} came while this agent stepped to tick "
                            f"{c}: ahead of any live peer",
                        )
                    )
                elif rec is not None and tau <= rec[1]:
                    refused.append((key, f"replayed or old: tick {tau} after tick {rec[1]}"))
                else:
                    self.streams[(key, msg.sender)] = [msg.seq, tau]
                    out.append((key, msg))
            if keep:
                self._held[key] = keep
            else:
                del self._held[key]
        self.held_count = sum(len(q) for q in self._held.values())
        return out, refused

    def release_ends(self) -> tuple:
        """The world's end, admitted once the agent's senses have come within ``F_END`` ticks
        of it."""
        if not self.held_ends:
            return _NOTHING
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


class StationGuard(Guard):
    """The ground station's rule, against the world's clock as it knows it (:attr:`world_tick`,
    from the sense streams and from snapshots that continue their numbering).

    It takes a sense's content unread (it only counts and logs it) but not another scenario's;
    an agent's message up to ``F_GS`` ticks ahead of the clock (further only as the sender's next
    number: after an outage the world's senses come later than the agents' next messages), a
    snapshot up to ``F_GS`` ticks ahead (further only as the next one; one snapshot period while
    it has heard no sense), the world's end up to ``F_GS`` ticks ahead, and an agent's final
    state only for the tick the world ended at (:attr:`end_tau`). Before it has heard from the
    world it takes the world's first messages as they come (a station started late can follow).
    """

    def __init__(self, scenario: Scenario, run: str, state_len: dict) -> None:
        super().__init__(scenario, run, state_len)
        self.every = log_every(scenario)
        self.world_tick = -1
        self.end_tau: int | None = None
        self._sensed = False  # a sense has been accepted

    def _sense(self, msg, tau) -> None:
        pass

    def _rule(self, key, msg, tau, rec) -> bool:
        kind = msg.kind
        c = self.world_tick if self.world_tick > 0 else 0
        advance = False
        if kind == "sense":
            if rec is None and self.world_tick >= 0 and tau > self.world_tick + F_GS:
                fail(f"tick {tau} is ahead of the world's clock ({self.world_tick})")
            if msg.fp is not wire.UNSET and msg.fp != self.fp:
                fail("another scenario's fingerprint")
            self._sensed = advance = True
        elif kind == "world_state":
            advance = self._snapshot(msg, tau, rec, c)
        elif kind == "world_end":
            if tau > c + F_GS:
                fail(f"the run's end at tick {tau}, the world is at tick {c}")
            self.end_tau = tau
            advance = True
        elif kind == "final":
            if self.end_tau is None or tau != self.end_tau:
                fail(
                    f"a final state for tick {tau}, the run ended at "
                    f"{self.end_tau if self.end_tau is not None else '(not yet)'}"
                )
        elif tau > c + F_GS and not (rec is not None and msg.seq > rec[0]):
            fail(f"tick {tau} is ahead of the world's clock ({c})")
        if advance and tau > self.world_tick:
            self.world_tick = tau
        return True

    def _snapshot(self, msg, tau, rec, c) -> bool:
        """Checks a world snapshot; whether it moves the clock."""
        nxt = rec is not None and msg.seq == rec[0] + 1
        base, slack = c, F_GS
        if not self._sensed:
            base, slack = (max(c, rec[1]) if rec is not None else c), self.every + F_GS
        if self.world_tick >= 0 and tau > base + slack and not nxt:
            fail(f"tick {tau} is ahead of the world's clock ({c})")
        return nxt or (rec is None and (self.world_tick < 0 or tau <= c + F_GS))

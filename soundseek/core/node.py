"""The node contract: what the running layer calls on the world, an agent or the ground station.

A node is transport-free. It names the keys it receives (:meth:`Node.subscriptions`), takes one
typed message at a time (:meth:`Node.handle`: a :class:`soundseek.core.wire.Message` that the
wire contract and the node's :class:`~soundseek.core.guard.Guard` admitted) and returns what to
publish, as ``(key, payload)`` pairs; it hears of agents joining and leaving
(:meth:`Node.member_changed`) and of messages its fault model dropped or delays
(:meth:`Node.missed`). The in-memory engine and the Zenoh process loops both feed the world and
the agents through :func:`dispatch`, so a node sees exactly the same messages whatever the
transport; the ground station checks, counts and logs its raw input itself
(``GroundStation.handle_raw``) and then hands it to its ``handle``. A refused delivery is counted
per key and logged (rate-limited) by :class:`Rejections`.
"""

from __future__ import annotations

import logging
import time
from typing import Protocol, runtime_checkable

from soundseek.core import wire
from soundseek.core.bus import PUT, Delivery
from soundseek.core.faults import DELAY, DROP
from soundseek.core.guard import Guard

log = logging.getLogger("soundseek")

Output = list[tuple[str, bytes]]  #: what a node publishes: (key, payload) pairs, in order
MAX_KEYS = 1024  #: distinct keys counted one by one; the rest are counted together
OTHER_KEYS = "(other keys)"


@runtime_checkable
class Node(Protocol):
    """A node of a run; the world, each agent role and the ground station implement it.

    ``guard`` checks every delivery before :meth:`handle` sees it; ``done`` turns true once the
    node has nothing more to do in the run (the world ended it, an agent sent its final state,
    the station wrote the summary).
    """

    guard: Guard
    done: bool

    def subscriptions(self) -> list[str]:
        """The key expressions whose samples this node receives, e.g.
        ``["soundseek/local/agent/*/cmd"]`` for the world."""

    def start(self) -> Output:
        """What to publish when the run starts (the world's first senses; [] for the others)."""

    def handle(self, msg: wire.Message) -> Output:
        """Take one admitted message; returns what to publish in reply (an agent's command once
        its period's sense and peer messages are in, the world's next senses once every live
        agent's command is, ...). ``for key, payload in node.handle(msg): bus.publish(key,
        payload)``."""

    def missed(self, msg: wire.Message) -> Output:
        """A message the receiver's fault model dropped (or holds back, to come later through
        :meth:`handle`): do not wait for it. Returns what to publish now that it need not."""

    def member_changed(self, agent: int, alive: bool) -> Output:
        """Agent ``agent``'s liveliness token appeared (``alive``) or went away; returns what to
        publish now (the world may advance without it, a leader may stop waiting for it)."""


class Rejections:
    """Counts (per key) and a rate-limited log of messages a node refused.

    The first ``log_limit`` are logged one by one with the reason, then at most one summing line
    every ``every`` seconds (wall time; it only paces the log). Keys beyond ``MAX_KEYS``
    distinct ones are counted under ``"(other keys)"``. ``last_ok`` tells whether the last
    delivery :func:`dispatch` saw was accepted.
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
            log.warning(
                "%s rejected %d more messages (%d in all; most on %s), the last on %s: %s",
                self.name,
                self._since,
                self.total,
                ", ".join(f"{k} ({n})" for k, n in top),
                key,
                reason[:200],
            )
            self._since = 0
            self._last_line = now


def dispatch(
    node: Node,
    run: str,
    delivery: Delivery,
    rejections: Rejections,
    faults=None,
    held: list | None = None,
) -> Output:
    """Feed one delivery to a world or agent node; returns its output [(key, bytes), ...].

    The delivery is decoded and validated by the wire contract and ``node.guard``; a refused one
    is counted and goes no further. With a fault model (an agent's receiving side), a peer
    message may be dropped (the node is told, so that it does not wait for it) or held back
    (``held``) until the node's sim time reaches its release time; held messages are released
    before the next ``sense``. Peer messages the guard held back (from beyond the agent's clock)
    are released, or refused, when a sense moves the agent's clock: before that sense, through
    the fault model like any other. A world's end the guard held back (from ahead of the agent's
    senses) comes after the sense that brings the agent near it.
    """
    if delivery.kind != PUT:
        return []
    guard = node.guard
    key = delivery.key
    msg = _admitted(guard, delivery, rejections)
    if msg is None:
        return []  # refused, or held back by the guard
    if msg.kind != "sense":
        return _deliver(node, run, key, msg, faults, held)
    out = _take(node, run, guard.release(), rejections, faults, held)
    out += _deliver(node, run, key, msg, faults, held)
    return out + _take(node, run, guard.release_ends(), rejections, faults, held)


def dispatch_newest(
    node: Node,
    run: str,
    deliveries: list,
    rejections: Rejections,
    sense_key: str,
    faults=None,
    held: list | None = None,
) -> Output:
    """Feed samples that were already waiting together, in order, as :func:`dispatch` feeds
    them one by one, except that of the senses on ``sense_key`` that the guard admits only the
    newest reaches the node: an agent that fell behind a realtime clock answers the world's
    latest sense, not a backlog of old ones that the world would no longer apply (their commands
    would come too late to act).

    Every delivery still goes through the guard in its place, so a forged sense the guard
    refuses cannot displace the real one before it. A sense with another delivery on
    ``sense_key`` behind it waits, with what comes after it; once a later sense is admitted
    the waiting one is dropped (what came after it is delivered, in order); if none is, the
    waiting sense and what followed it are delivered as :func:`dispatch` would have. In lockstep
    no second real sense comes before the agent has answered the first, so this changes
    nothing there.
    """
    guard = node.guard
    later = [i for i, d in enumerate(deliveries) if d.kind == PUT and d.key == sense_key]
    last = later[-1] if later else -1
    out: Output = []
    pending = None  # (key, msg): an admitted sense with another delivery on its key behind it
    after: list = []  # what was admitted after it, in order

    def deliver_pending() -> Output:
        got = _deliver(node, run, pending[0], pending[1], faults, held)
        got += _take(node, run, guard.release_ends(), rejections, faults, held)
        for k, m in after:
            got += _deliver(node, run, k, m, faults, held)
        return got

    for i, delivery in enumerate(deliveries):
        if delivery.kind != PUT:
            continue
        key = delivery.key
        msg = _admitted(guard, delivery, rejections)
        if msg is None:
            continue
        if msg.kind != "sense":
            if pending is None:
                out += _deliver(node, run, key, msg, faults, held)
            else:
                after.append((key, msg))
            continue
        if pending is not None:  # the waiting sense is stale: only what came after it goes on
            for k, m in after:
                out += _deliver(node, run, k, m, faults, held)
            pending, after = None, []
        out += _take(node, run, guard.release(), rejections, faults, held)
        if key == sense_key and i < last:
            pending = (key, msg)
            continue
        out += _deliver(node, run, key, msg, faults, held)
        out += _take(node, run, guard.release_ends(), rejections, faults, held)
    if pending is not None:
        out += deliver_pending()
    return out


def _admitted(guard: Guard, delivery: Delivery, rejections: Rejections) -> wire.Message | None:
    """The delivery decoded and admitted by the wire contract and ``guard``; None if refused
    (counted) or held back by the guard."""
    key = delivery.key
    try:
        msg = guard.decode(key, delivery.payload)
        now = guard.admit(key, msg)
    except wire.WireError as exc:
        rejections.last_ok = False
        rejections.add(key, str(exc))
        return None
    rejections.last_ok = True
    return msg if now else None


def _take(node: Node, run: str, verdicts: tuple, rejections: Rejections, faults, held) -> Output:
    """Deliver what the guard released, count what it refused: ``verdicts`` is
    ([(key, msg), ...], [(key, reason), ...])."""
    released, refused = verdicts
    for k, reason in refused:
        rejections.add(k, reason)
    out = []
    for k, m in released:
        out += _deliver(node, run, k, m, faults, held)
    return out


def _deliver(node: Node, run: str, key: str, msg: wire.Message, faults, held) -> Output:
    out = []
    if faults is not None:
        if msg.kind == "sense" and held:
            ready = sorted(
                (h for h in held if h[0] <= msg.t), key=lambda h: (h[0], h[1].sender, h[1].seq)
            )
            held[:] = [h for h in held if h[0] > msg.t]
            for _release, m in ready:
                out += node.handle(m)
        verdict, release = faults.decide(_relative(run, key), msg.kind, msg.sender, msg.seq, msg.t)
        if verdict == DROP:
            return out + node.missed(msg)
        if verdict == DELAY:
            held.append((release, msg))
            return out + node.missed(msg)
    return out + node.handle(msg)


def _relative(run: str, key: str) -> str:
    p = wire.prefix(run) + "/"
    return key[len(p) :] if key.startswith(p) else key

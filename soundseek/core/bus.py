"""The bus every node talks through: publish bytes on a key, receive deliveries from one inbox.

Two implementations share this interface: :class:`MemoryBus` (all nodes in one process, delivered
in a deterministic order) and ``soundseek.runtime.transport.zenoh_bus.ZenohBus`` (one Zenoh session per process).
A node loop is single-threaded: it pulls deliveries from its inbox with :meth:`Bus.recv`.
"""

from __future__ import annotations

import collections
from collections.abc import Callable, Iterable
from typing import NamedTuple

PUT = "put"  #: a sample published on a key
ALIVE = "alive"  #: a liveliness token appeared
GONE = "gone"  #: a liveliness token disappeared


class Delivery(NamedTuple):
    """One item of a node's inbox (a named tuple: made once per message, so kept cheap)."""

    kind: str  #: PUT, ALIVE or GONE
    key: str  #: the key expression of the sample or token
    payload: bytes = b""  #: the sample's bytes (empty for liveliness events)


_MATCH_CACHE: dict = {}


def key_matches(pattern: str, key: str) -> bool:
    """Zenoh key-expression matching for concrete keys: ``*`` is one chunk, ``**`` any number."""
    hit = _MATCH_CACHE.get((pattern, key))
    if hit is None:
        if len(_MATCH_CACHE) > 100000:
            _MATCH_CACHE.clear()
        hit = _MATCH_CACHE[(pattern, key)] = _match(pattern.split("/"), key.split("/"))
    return hit


def _match(pat: list, key: list) -> bool:
    if not pat:
        return not key
    head = pat[0]
    if head == "**":
        return any(_match(pat[1:], key[i:]) for i in range(len(key) + 1))
    if not key:
        return False
    if head == "*" or head == key[0]:
        return _match(pat[1:], key[1:])
    return False


class Bus:
    """Interface of a node's connection to the run.

    Subscriptions, liveliness watches and queryables all feed one inbox (or, for queryables, a
    provider function), so a node never needs more than one blocking call: :meth:`recv`.
    """

    def publish(self, key: str, payload: bytes) -> None:
        raise NotImplementedError

    def subscribe(self, keyexpr: str) -> None:
        """Deliver every sample published on keys matching ``keyexpr`` to this bus's inbox."""
        raise NotImplementedError

    def recv(self, timeout: float | None = None) -> Delivery | None:
        """Next delivery, or None when ``timeout`` seconds pass without one (0 = poll)."""
        raise NotImplementedError

    def recv_many(self, timeout: float | None = None) -> list:
        """The next deliveries in the order :meth:`recv` gives them: at least one, waiting up
        to ``timeout`` seconds for it, plus whatever else the bus holds ready ([] if none came).
        For a loop whose per-message work is small, so that its checks run once a batch."""
        first = self.recv(timeout)
        return [] if first is None else [first]

    def declare_token(self, key: str) -> None:
        """Announce this node alive on ``key`` until the bus is closed (liveliness token)."""
        raise NotImplementedError

    def watch_alive(self, keyexpr: str) -> None:
        """Deliver ALIVE/GONE events for tokens matching ``keyexpr`` (current ones included)."""
        raise NotImplementedError

    def serve(self, keyexpr: str, provider: Callable[[str], bytes | None]) -> None:
        """Answer queries on ``keyexpr`` with ``provider(key)``; it must be fast and thread-safe."""
        raise NotImplementedError

    def query(self, keyexpr: str, timeout: float = 1.0) -> list:
        """Ask every queryable matching ``keyexpr``; returns ``[(key, bytes), ...]``."""
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError


class MemoryHub:
    """The shared medium of a set of :class:`MemoryBus` endpoints living in one process.

    A publication is routed through a per-key table (the endpoints whose subscriptions match the
    key, in creation order) built on first use from an index of the subscriptions (exact keys in
    a dict, wildcard patterns grouped by pattern), so publishing costs one dict look-up plus one
    append per receiver, whatever the number of endpoints. The table is rebuilt when an endpoint
    subscribes, appears or closes. ``on_ready(bus)``, if set, is called when an endpoint's inbox
    goes from empty to non-empty (a scheduler then needs not poll every endpoint).
    """

    def __init__(self) -> None:
        self.endpoints: list = []
        self.tokens: dict = {}  # key -> owning endpoint
        self.on_ready: Callable[[MemoryBus], None] | None = None
        self._exact: dict = {}  # concrete key -> [endpoint, ...]
        self._wild: dict = {}  # wildcard pattern -> [endpoint, ...]
        self._routes: dict = {}  # published key -> (endpoint, ...) in creation order

    def endpoint(self, name: str = "") -> MemoryBus:
        bus = MemoryBus(self, name)
        bus.rank = len(self.endpoints)
        self.endpoints.append(bus)
        return bus

    def pending(self) -> Iterable[MemoryBus]:
        """Endpoints with something in their inbox, in creation order (deterministic)."""
        return [b for b in self.endpoints if b.inbox]

    def _subscribed(self, bus: MemoryBus, keyexpr: str) -> None:
        table = self._wild if ("*" in keyexpr) else self._exact
        table.setdefault(keyexpr, []).append(bus)
        self._routes.clear()

    def _closed(self, bus: MemoryBus) -> None:
        for table in (self._exact, self._wild):
            for pat in bus.subs:
                peers = table.get(pat)
                if peers and bus in peers:
                    peers.remove(bus)
                    if not peers:
                        del table[pat]
        self._routes.clear()

    def route(self, key: str) -> tuple:
        """The open endpoints subscribed to ``key``, each once, in creation order."""
        hit = self._routes.get(key)
        if hit is None:
            found = set(self._exact.get(key, ()))
            for pat, peers in self._wild.items():
                if key_matches(pat, key):
                    found.update(peers)
            hit = tuple(sorted((b for b in found if not b.closed), key=lambda b: b.rank))
            if len(self._routes) > 200000:
                self._routes.clear()
            self._routes[key] = hit
        return hit


class MemoryBus(Bus):
    """In-process bus: delivery is immediate and ordered, so runs are deterministic."""

    def __init__(self, hub: MemoryHub, name: str = "") -> None:
        self.hub = hub
        self.name = name
        self.rank = 0  #: creation order in the hub
        self.inbox: collections.deque = collections.deque()
        self.subs: list = []
        self.watches: list = []
        self.queryables: list = []
        self.own_tokens: list = []
        self.closed = False

    def publish(self, key: str, payload: bytes) -> None:
        hub = self.hub
        ready = hub.on_ready
        d = Delivery(PUT, key, payload)
        for bus in hub.route(key):
            inbox = bus.inbox
            if not inbox and ready is not None:
                inbox.append(d)
                ready(bus)
            else:
                inbox.append(d)

    def _deliver(self, d: Delivery) -> None:
        was_empty = not self.inbox
        self.inbox.append(d)
        if was_empty and self.hub.on_ready is not None:
            self.hub.on_ready(self)

    def subscribe(self, keyexpr: str) -> None:
        if keyexpr in self.subs:
            return
        self.subs.append(keyexpr)
        if not self.closed:
            self.hub._subscribed(self, keyexpr)

    def recv(self, timeout: float | None = None) -> Delivery | None:
        return self.inbox.popleft() if self.inbox else None

    def declare_token(self, key: str) -> None:
        self.hub.tokens[key] = self
        self.own_tokens.append(key)
        self._liveliness(ALIVE, key)

    def watch_alive(self, keyexpr: str) -> None:
        self.watches.append(keyexpr)
        for key in self.hub.tokens:
            if key_matches(keyexpr, key):
                self._deliver(Delivery(ALIVE, key))

    def _liveliness(self, kind: str, key: str) -> None:
        for bus in self.hub.endpoints:
            if bus.closed:
                continue
            if any(key_matches(p, key) for p in bus.watches):
                bus._deliver(Delivery(kind, key))

    def serve(self, keyexpr: str, provider: Callable[[str], bytes | None]) -> None:
        self.queryables.append((keyexpr, provider))

    def query(self, keyexpr: str, timeout: float = 1.0) -> list:
        out = []
        for bus in self.hub.endpoints:
            if bus.closed or bus is self:
                continue
            for pat, provider in bus.queryables:
                # a query reaches a queryable when their key expressions intersect; with concrete
                # queryable keys (the only kind used here) that is a match of the query pattern
                if key_matches(keyexpr, pat) or key_matches(pat, keyexpr):
                    reply = provider(pat)
                    if reply is not None:
                        out.append((pat, reply))
        return out

    def close(self) -> None:
        if self.closed:
            return
        for key in self.own_tokens:
            if self.hub.tokens.get(key) is self:
                del self.hub.tokens[key]
                self._liveliness(GONE, key)
        self.closed = True
        self.hub._closed(self)
        self.inbox.clear()

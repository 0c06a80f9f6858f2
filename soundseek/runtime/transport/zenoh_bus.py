"""The :class:`~soundseek.core.bus.Bus` over Eclipse Zenoh: one Zenoh session per process.

Publishers are declared once per key and cached. Subscriptions and liveliness watches use
callback handlers that do nothing but put a :class:`~soundseek.core.bus.Delivery` into one
thread-safe inbox (``queue.SimpleQueue``); the node's single thread takes them out with
:meth:`ZenohBus.recv`. Liveliness watches are declared with ``history=True``, so tokens alive
before the watch are reported too (ALIVE on a token's PUT, GONE on its DELETE). ``serve``
declares a queryable that calls the provider and replies on the queryable's own key; every
query is finalised so queriers never wait for their timeout. ``query`` asks every *other*
session's matching queryables, as :class:`~soundseek.core.bus.MemoryBus` does.

Semantics kept equal to MemoryBus: one delivery per sample per bus even when several of its
subscriptions match (overlapping subscriptions are deduplicated in ``recv``), publishing reaches
this bus's own subscriptions, ``watch_alive`` sees this bus's own tokens, and after ``close``
``recv`` returns None.

Ordering (as zenoh-python 1.x delivers: benchmarks/HISTORY.md#zenoh-delivery-order-and-the-ordered-mode):
samples from one publisher on one subscription arrive in order. Zenoh runs each callback handler on its own thread, so deliveries of different
subscriptions (and liveliness events versus data) may interleave in any order.

How the node's thread receives is one :class:`Receive` mode. ``Receive.INBOX`` (the default) is
the callback inbox above.

``Receive.POLL`` (``ZenohBus(config, receive=Receive.POLL, poll=0.005)``) is for a node to which
latency does not matter but CPU does (the ground station): its data subscriptions hand samples to
bounded FIFO channels inside Zenoh, and ``recv`` drains them, sleeping ``poll`` seconds when they
are empty. No Python callback runs per sample and no thread is woken per sample, so a burst costs
one wake-up instead of one per message; a full channel (``fifo_capacity`` samples) makes Zenoh
wait rather than drop, so nothing is lost while the node reads on (a link that cannot take a
message for ``block/wait_before_close``, 5 s by default, is closed by its sender). A sample
waiting in a channel keeps the receive buffer its batch came in alive, several times its own
size, so the channels are kept short (:data:`POLL_FIFO`): :meth:`recv_many` empties them at
every call into the bus's own queue of copied deliveries (up to :data:`READY_MAX`, about their
own size each), which holds what a node that falls behind has yet to read, and hands out at most
:data:`HAND_OUT` at a time (benchmarks/HISTORY.md#a-lagging-station-and-its-channel-issue-29).
Liveliness keeps the callback inbox, read before that queue.

``Receive.DIRECT`` is for a node on the lockstep's critical path (the world, an agent): its
*first* data subscription (its critical input: an agent's sensing, the world's commands) is a
FIFO channel that the node's thread blocks on, so a sample wakes the node straight from Zenoh's
receive thread (one thread hop instead of two: no Python callback thread, no second queue). The
other subscriptions and liveliness keep the callback inbox; their callback nudges a blocked node
with an empty session-local sample on the first subscription's key, which never leaves the
process. A ticker thread nudges it every ``tick`` seconds so that ``recv`` timeouts are honoured
to within that period (and not more precisely: a realtime world should not use this mode).

``Receive.ORDERED`` runs the callbacks on Zenoh's receive thread instead, which keeps one peer's
samples in order across subscriptions, at a throughput cost (several times slower in a burst:
benchmarks/HISTORY.md#zenoh-delivery-order-and-the-ordered-mode) and with the risk that Python code holding the GIL for long stalls the link. Liveliness
declarations travel at control priority and can overtake data even then, unless
``transport/unicast/qos/enabled`` is false.

A bus left open would keep the process from exiting (Zenoh's callback threads are non-daemon),
so open buses are closed at interpreter shutdown before threads are joined. Still, prefer
``with ZenohBus(...) as bus:`` or an explicit :meth:`ZenohBus.close`.
"""

from __future__ import annotations

import collections
import enum
import logging
import queue
import threading
import time
import weakref
from collections.abc import Callable

import zenoh
from zenoh.handlers import Callback

from soundseek.core.bus import ALIVE, GONE, PUT, Bus, Delivery, key_matches
from soundseek.runtime.transport.zconfig import make_config

log = logging.getLogger(__name__)

_CLOSED = object()  # sentinel put in the inbox by close() to wake a blocked recv()


def take(inbox: queue.SimpleQueue, timeout: float):
    """The next item of ``inbox`` (one consumer), waiting at most ``timeout`` seconds (> 0);
    raises ``queue.Empty`` when none came.

    ``SimpleQueue.get(timeout=...)`` alone can wait forever: when its first, non-blocking
    try takes the queue's free internal lock and the queue is still empty, it recomputes
    the time left, and if the thread was descheduled past the deadline by a microsecond or
    more in between (a loaded machine), that is negative, which the lock takes as "no
    timeout" (CPython's ``_queuemodule.c``, 3.11 here; ``threading.Lock`` checks for it).
    The realtime world hung so, waiting for a message that never came. ``get_nowait`` first
    leaves that lock held by this consumer, so the timed get's only wait is on it with the
    whole, positive timeout, until a put releases it (with an item) or the time is up."""
    try:
        return inbox.get_nowait()
    except queue.Empty:
        return inbox.get(timeout=timeout)


_OWNER_CACHE_MAX = 4096  # bound on the per-key "first matching subscription" cache
_delivery = tuple.__new__
#: a poll-mode channel's capacity: what waits inside Zenoh, its receive buffers kept alive
POLL_FIFO = 1 << 12
#: deliveries a poll-mode bus holds drained from its channels and not handed out yet: the
#: backlog of a node that falls behind (with its channels, what it can fall behind by before
#: Zenoh makes the senders wait)
READY_MAX = 1 << 16
#: deliveries one :meth:`ZenohBus.recv_many` hands out (the channels are emptied between them)
HAND_OUT = 1 << 9

_CONGESTION = {"block": zenoh.CongestionControl.BLOCK, "drop": zenoh.CongestionControl.DROP}


class Receive(enum.Enum):
    """How a :class:`ZenohBus` hands samples to the node's thread (see the module docstring)."""

    INBOX = "inbox"  # callbacks on Zenoh's threads put into one queue
    ORDERED = "ordered"  # the same callbacks, on Zenoh's receive thread: one peer's order kept
    POLL = "poll"  # FIFO channels inside Zenoh, drained in batches every ``poll`` s
    DIRECT = "direct"  # the first subscription's FIFO channel, read by the node's thread


class ZenohBus(Bus):
    """A node's connection to the run through one Zenoh session.

    ``congestion`` is the publishers' congestion control: ``"block"`` (default: a full
    transmit queue slows the publisher down, nothing is lost) or ``"drop"`` (Zenoh's own
    default for puts). ``receive`` is the :class:`Receive` mode (or its name); ``poll`` is
    the sleep of :attr:`Receive.POLL`, ``tick`` the ticker period of :attr:`Receive.DIRECT`,
    ``fifo_capacity`` the size of their channels (default :data:`POLL_FIFO` when polling).
    """

    def __init__(
        self,
        config: zenoh.Config,
        *,
        receive: Receive = Receive.INBOX,
        congestion: str = "block",
        poll: float = 0.005,
        fifo_capacity: int | None = None,
        tick: float = 0.05,
    ) -> None:
        receive = Receive(receive)
        if congestion not in _CONGESTION:
            raise ValueError(f"congestion must be 'block' or 'drop', not {congestion!r}")
        if receive is Receive.POLL and not 0 < poll <= 1:
            raise ValueError(f"poll must be in (0, 1] seconds, not {poll!r}")
        if receive is Receive.DIRECT and not 0 < tick <= 1:
            raise ValueError(f"tick must be in (0, 1] seconds, not {tick!r}")
        self._receive = receive
        self._tick = tick
        self._first = None  # (index, FIFO subscriber, nudge key) in direct mode
        self._waiting = False  # the node's thread is blocked on the first channel
        self._ticker: threading.Thread | None = None
        self._stop_ticker = threading.Event()
        self._poll = poll
        if fifo_capacity is None:  # (direct mode: one sample a period waits there at most)
            fifo_capacity = POLL_FIFO if receive is Receive.POLL else 1 << 16
        self._fifo_capacity = int(fifo_capacity)
        self._fifos: list = []  # (index, subscriber) of FIFO-channel subscriptions
        self._ready: collections.deque = collections.deque()  # drained, not yet handed out
        self._congestion = _CONGESTION[congestion]
        self._lock = threading.RLock()
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self._publishers: dict = {}
        self._subscribers: list = []
        self._sub_patterns: list = []  # keyexpr per data subscription, in declaration order
        self._watchers: list = []
        self._watch_patterns: list = []  # keyexpr per liveliness watch, in declaration order
        self._owner: dict = {}  # (kind, key) -> index of the first matching pattern
        self._tokens: list = []
        self._queryables: list = []
        self._closed = False
        self.beats = 0  #: calls of :meth:`recv` so far
        self.session = zenoh.open(config)
        _register_for_shutdown(self)

    @classmethod
    def from_flags(
        cls,
        mode: str | None = None,
        connect=None,
        listen=None,
        config_file: str | None = None,
        lowlatency: bool = False,
        **kwargs,
    ) -> ZenohBus:
        """Open a bus from command-line style values (see :func:`soundseek.runtime.transport.zconfig.make_config`);
        extra keyword arguments go to the constructor."""
        return cls(make_config(mode, connect, listen, config_file, lowlatency=lowlatency), **kwargs)

    # ------------------------------------------------------------------ context manager
    def __enter__(self) -> ZenohBus:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def zid(self) -> str:
        """This session's Zenoh id (hex), handy to make token keys unique per process."""
        return str(self.session.zid())

    # ------------------------------------------------------------------ pub/sub
    def publish(self, key: str, payload: bytes) -> None:
        publisher = self._publishers.get(key)
        if publisher is None:
            with self._lock:
                self._check_open()
                publisher = self._publishers.get(key)
                if publisher is None:
                    publisher = self.session.declare_publisher(
                        key, congestion_control=self._congestion
                    )
                    self._publishers[key] = publisher
        publisher.put(payload)

    def subscribe(self, keyexpr: str) -> None:
        with self._lock:
            self._check_open()
            if keyexpr in self._sub_patterns:
                return  # an identical subscription would only produce duplicates
            index = len(self._sub_patterns)
            if self._receive is Receive.DIRECT and self._first is None:
                sub = self.session.declare_subscriber(
                    keyexpr, zenoh.handlers.FifoChannel(self._fifo_capacity)
                )
                self._first = (index, sub, _concrete(keyexpr))
                self._ticker = threading.Thread(
                    target=self._tick_loop, daemon=True, name="soundseek-bus-ticker"
                )
                self._ticker.start()
            elif self._receive is Receive.POLL:
                sub = self.session.declare_subscriber(
                    keyexpr, zenoh.handlers.FifoChannel(self._fifo_capacity)
                )
                self._fifos.append((index, sub))
            else:
                put = self._inbox.put

                def on_sample(sample, _index=index, _put=put):
                    _put((_index, Delivery(PUT, str(sample.key_expr), sample.payload.to_bytes())))
                    if self._waiting:
                        self._nudge()

                sub = self.session.declare_subscriber(keyexpr, self._handler(on_sample))
            self._subscribers.append(sub)
            self._sub_patterns.append(keyexpr)
            self._owner.clear()

    def recv(self, timeout: float | None = None) -> Delivery | None:
        self.beats += 1  # (a loop that comes back: what runtime.watchdog counts)
        if self._closed:
            return None
        if self._receive is Receive.POLL:
            return self._recv_polling(timeout)
        if self._first is not None:
            return self._recv_direct(timeout)
        deadline = None if timeout is None else time.monotonic() + max(timeout, 0.0)
        while True:
            try:
                if deadline is None:
                    item = self._inbox.get()
                else:
                    remaining = deadline - time.monotonic()
                    item = (
                        take(self._inbox, remaining) if remaining > 0 else self._inbox.get_nowait()
                    )
            except queue.Empty:
                return None
            if item is _CLOSED:
                self._inbox.put(_CLOSED)  # keep waking any other waiter
                return None
            index, delivery = item
            if self._is_first_match(index, delivery):
                return delivery

    def recv_many(self, timeout: float | None = None) -> list:
        first = self.recv(timeout)
        if first is None:
            return []
        ready = self._ready
        if self._receive is Receive.POLL and first.kind == PUT:
            self._fill()  # the channels emptied at every call, however far behind the node is
        if not ready or first.kind != PUT:
            return [first]
        # (what further recv calls would return before looking at the liveliness inbox again)
        if len(ready) <= HAND_OUT:
            out = [first, *ready]
            ready.clear()
            return out
        take = ready.popleft
        out = [first]
        out.extend(take() for _ in range(HAND_OUT - 1))
        return out

    def _recv_direct(self, timeout: float | None) -> Delivery | None:
        deadline = None if timeout is None else time.monotonic() + max(timeout, 0.0)
        inbox = self._inbox
        index, first, _key = self._first
        while True:
            try:
                item = inbox.get_nowait()
            except queue.Empty:
                item = None
            if item is _CLOSED:
                inbox.put(_CLOSED)
                return None
            if item is not None:
                i, delivery = item
                if self._is_first_match(i, delivery):
                    return delivery
                continue
            try:
                sample = first.try_recv()
            except Exception:  # "empty and closed": the bus is closing
                return None
            if sample is None:
                if self._closed or (deadline is not None and time.monotonic() >= deadline):
                    return None
                # announce the wait before the last look at the inbox: a callback that puts
                # after that look sees the flag and nudges
                self._waiting = True
                try:
                    if not inbox.empty():
                        continue
                    sample = first.recv()
                except Exception:  # the channel is gone: the bus is closing
                    return None
                finally:
                    self._waiting = False
            payload = sample.payload.to_bytes()
            if not payload:  # a nudge (no wire message is empty)
                continue
            delivery = Delivery(PUT, str(sample.key_expr), payload)
            if self._is_first_match(index, delivery):
                return delivery

    def _nudge(self) -> None:
        first = self._first
        if first is None or self._closed:
            return
        try:
            self.session.put(first[2], b"", allowed_destination=zenoh.Locality.SESSION_LOCAL)
        except Exception as exc:  # closing
            log.debug("nudge failed: %r", exc)

    def _tick_loop(self) -> None:
        while not self._stop_ticker.wait(self._tick):
            if self._waiting:
                self._nudge()

    def _recv_polling(self, timeout: float | None) -> Delivery | None:
        ready = self._ready
        inbox = self._inbox
        deadline = None if timeout is None else time.monotonic() + max(timeout, 0.0)
        while True:
            while not inbox.empty():  # liveliness (and the close sentinel) first: they are rare
                item = inbox.get()
                if item is _CLOSED:
                    inbox.put(_CLOSED)
                    return None
                index, delivery = item
                if self._is_first_match(index, delivery):
                    return delivery
            if not ready:
                self._fill()
            if ready:
                return ready.popleft()
            if self._closed:
                return None
            if deadline is None:
                time.sleep(self._poll)
            else:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return None
                time.sleep(min(self._poll, remaining))

    def _fill(self) -> None:
        """Move what the channels hold into the bus's queue (each sample's key and payload
        copied out), up to :data:`READY_MAX` deliveries waiting there."""
        ready = self._ready
        single = len(self._sub_patterns) < 2
        for index, sub in self._fifos:
            try_recv = sub.try_recv
            for _ in range(READY_MAX - len(ready)):
                try:
                    sample = try_recv()
                except Exception:  # the subscriber is gone (closing)
                    sample = None
                if sample is None:
                    break
                # (Delivery(PUT, key, payload) without the named tuple's Python __new__)
                delivery = _delivery(
                    Delivery, (PUT, str(sample.key_expr), sample.payload.to_bytes())
                )
                if single or self._is_first_match(index, delivery):
                    ready.append(delivery)

    def _is_first_match(self, index: int, delivery: Delivery) -> bool:
        """Deliver a sample only through the earliest subscription (or watch) matching it."""
        patterns = self._sub_patterns if delivery.kind == PUT else self._watch_patterns
        if len(patterns) < 2:
            return True
        cache_key = (delivery.kind == PUT, delivery.key)
        owner = self._owner.get(cache_key)
        if owner is None:
            owner = next((i for i, p in enumerate(patterns) if key_matches(p, delivery.key)), -1)
            if len(self._owner) >= _OWNER_CACHE_MAX:
                self._owner.clear()
            self._owner[cache_key] = owner
        # -1: our matcher does not understand the pattern (e.g. "$*"); deliver rather than lose
        return owner == -1 or owner == index

    # ------------------------------------------------------------------ liveliness
    def declare_token(self, key: str) -> None:
        with self._lock:
            self._check_open()
            self._tokens.append(self.session.liveliness().declare_token(key))

    def watch_alive(self, keyexpr: str) -> None:
        with self._lock:
            self._check_open()
            if keyexpr in self._watch_patterns:
                # the existing watch already reported (and keeps reporting) these tokens
                return
            index = len(self._watch_patterns)
            put = self._inbox.put
            put_kind = zenoh.SampleKind.PUT

            def on_change(sample, _index=index, _put=put):
                _put(
                    (
                        _index,
                        Delivery(ALIVE if sample.kind == put_kind else GONE, str(sample.key_expr)),
                    )
                )
                if self._waiting:
                    self._nudge()

            watcher = self.session.liveliness().declare_subscriber(
                keyexpr, self._handler(on_change), history=True
            )
            self._watchers.append(watcher)
            self._watch_patterns.append(keyexpr)
            self._owner.clear()

    def alive_now(self, keyexpr: str, timeout: float = 5.0) -> list:
        """The keys of the liveliness tokens alive now on ``keyexpr``: a liveliness query, which
        ends when the router has answered (or at ``timeout``), however slow it is to answer."""
        self._check_open()
        out = []
        for reply in self.session.liveliness().get(keyexpr, timeout=timeout):
            if reply.ok is not None:
                out.append(str(reply.ok.key_expr))
        return out

    # ------------------------------------------------------------------ queries
    def serve(self, keyexpr: str, provider: Callable[[str], bytes | None]) -> None:
        with self._lock:
            self._check_open()

            def on_query(query, _key=keyexpr, _provider=provider):
                try:
                    payload = _provider(_key)
                    if payload is not None:
                        query.reply(_key, payload)
                except Exception:  # a failing provider must not kill Zenoh's thread
                    log.exception("provider for %s failed", _key)
                finally:
                    query.drop()  # finalise, or the querier waits for its timeout

            self._queryables.append(
                self.session.declare_queryable(keyexpr, self._handler(on_query))
            )

    def query(self, keyexpr: str, timeout: float = 1.0) -> list:
        self._check_open()
        replies = self.session.get(
            keyexpr,
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE,  # keep every reply, like MemoryBus
            allowed_destination=zenoh.Locality.REMOTE,  # not this bus's own queryables
            timeout=timeout,
        )
        out = []
        for reply in replies:  # ends when every queryable has finalised, or at the timeout
            sample = reply.ok
            if sample is not None:
                out.append((str(sample.key_expr), sample.payload.to_bytes()))
            else:
                log.debug("query %s: error reply %r", keyexpr, bytes(reply.err.payload))
        return out

    # ------------------------------------------------------------------ closing
    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            if self._waiting:  # another thread is blocked in recv: wake it to see "closed"
                self._nudge()
            self._closed = True
            ticker, self._ticker = self._ticker, None
            entities = (
                self._tokens
                + self._queryables
                + self._watchers
                + self._subscribers
                + list(self._publishers.values())
            )
            self._tokens, self._queryables, self._watchers, self._subscribers = [], [], [], []
            self._fifos = []
            self._ready.clear()
            self._publishers = {}
        if ticker is not None:
            # joined before the session goes: a daemon thread inside Zenoh at interpreter
            # exit can abort the process
            self._stop_ticker.set()
            if ticker is not threading.current_thread():
                ticker.join()
        for entity in entities:
            try:
                entity.undeclare()
            except Exception as exc:  # undeclare after a lost session is harmless
                log.debug("undeclare failed: %r", exc)
        try:
            self.session.close()
        except Exception as exc:  # close can time out under a flood
            log.warning("closing the Zenoh session failed: %r", exc)
        # drop what was received: a closed bus delivers nothing (as MemoryBus)
        while True:
            try:
                self._inbox.get_nowait()
            except queue.Empty:
                break
        self._inbox.put(_CLOSED)
        _unregister_for_shutdown(self)

    # ------------------------------------------------------------------ helpers
    def _handler(self, fn):
        return Callback(fn, indirect=False) if self._receive is Receive.ORDERED else fn

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("the bus is closed")


def _concrete(keyexpr: str) -> str:
    """A key that ``keyexpr`` matches (wildcard chunks filled in), for session-local nudges."""
    return "/".join("_nudge" if c in ("*", "**") or "*" in c else c for c in keyexpr.split("/"))


# Close buses still open at interpreter exit, before Python joins non-daemon threads (Zenoh's
# callback threads would otherwise keep the process alive forever, even after an exception).
_open_buses: weakref.WeakSet[ZenohBus] = weakref.WeakSet()
_shutdown_hook_installed = False


def _close_open_buses() -> None:
    for bus in list(_open_buses):
        bus.close()


def _register_for_shutdown(bus: ZenohBus) -> None:
    global _shutdown_hook_installed
    _open_buses.add(bus)
    if not _shutdown_hook_installed:
        # threading._register_atexit (CPython >= 3.9) runs before non-daemon threads are
        # joined; atexit.register would run after, too late to prevent the hang
        register = getattr(threading, "_register_atexit", None)
        if register is not None:
            try:
                register(_close_open_buses)
                _shutdown_hook_installed = True
            except RuntimeError:  # interpreter already shutting down
                pass


def _unregister_for_shutdown(bus: ZenohBus) -> None:
    _open_buses.discard(bus)

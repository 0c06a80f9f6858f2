"""The thin shell around a node: decode and validate a delivery, hand it to the node, collect output.

Both the in-memory engine and the per-process Zenoh runtime go through :func:`dispatch`, so a
node sees exactly the same messages whatever the transport.
"""
from __future__ import annotations

import logging
from typing import Optional

from soundseek import wire
from soundseek.bus import PUT, Delivery
from soundseek.faults import DELAY, DROP

log = logging.getLogger("soundseek")


class Rejections:
    """Counts (per key) and a rate-limited log of messages a node refused."""

    def __init__(self, name: str, log_limit: int = 20) -> None:
        self.name = name
        self.by_key: dict = {}
        self.logged = 0
        self.log_limit = log_limit

    def add(self, key: str, reason: str) -> None:
        self.by_key[key] = self.by_key.get(key, 0) + 1
        if self.logged < self.log_limit:
            self.logged += 1
            log.warning("%s rejected a message on %s: %s", self.name, key, reason)


def dispatch(node, run: str, delivery: Delivery, rejections: Rejections, faults=None,
             held: Optional[list] = None) -> list:
    """Feed one delivery to a world/agent node; returns its output [(key, bytes), ...].

    With a fault model (an agent's receiving side), a peer message may be dropped (the node is
    told, so that it does not wait for it) or held back (``held``) until the node's sim time
    reaches its release time; held messages are released before the next ``sense``.
    """
    if delivery.kind != PUT:
        return []
    try:
        msg = wire.decode_on_key(run, delivery.key, delivery.payload)
    except wire.WireError as exc:
        rejections.add(delivery.key, str(exc))
        return []
    kind = msg["kind"]
    out = []
    if faults is not None:
        if kind == "sense" and held:
            ready = sorted((h for h in held if h[0] <= msg["t"]),
                           key=lambda h: (h[0], h[1]["sender"], h[1]["seq"]))
            held[:] = [h for h in held if h[0] > msg["t"]]
            for _release, m in ready:
                out += node.handle(m["kind"], m["sender"], m)
        verdict, release = faults.decide(_relative(run, delivery.key), kind, msg["sender"],
                                         msg["seq"], msg["t"])
        if verdict == DROP:
            return out + node.peer_missed(kind, msg["sender"], msg)
        if verdict == DELAY:
            held.append((release, msg))
            return out + node.peer_missed(kind, msg["sender"], msg, later=True)
    return out + node.handle(kind, msg["sender"], msg)


def _relative(run: str, key: str) -> str:
    p = wire.prefix(run) + "/"
    return key[len(p):] if key.startswith(p) else key

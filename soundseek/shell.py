"""The thin shell around a node: decode and validate a delivery, hand it to the node, collect output.

Both the in-memory engine and the per-process Zenoh runtime go through :func:`dispatch`, so a
node sees exactly the same messages whatever the transport.
"""
from __future__ import annotations

import logging

from soundseek import wire
from soundseek.bus import PUT, Delivery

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


def dispatch(node, run: str, delivery: Delivery, rejections: Rejections) -> list:
    """Feed one delivery to a world/agent node; returns its output [(key, bytes), ...]."""
    if delivery.kind != PUT:
        return []
    try:
        msg = wire.decode_on_key(run, delivery.key, delivery.payload)
    except wire.WireError as exc:
        rejections.add(delivery.key, str(exc))
        return []
    return node.handle(msg["kind"], msg["sender"], msg)

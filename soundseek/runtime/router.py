"""A Zenoh router in a Python process (no ``zenohd`` binary is needed or available here).

A session opened with ``mode: "router"`` routes pub/sub, queries and liveliness between the
clients and peers connected to it. :func:`run_router` opens one and blocks until SIGINT/SIGTERM
(when run in the main thread) or until ``stop_event`` is set, then closes it. From the command
line::

    soundseek router --listen tcp/0.0.0.0:7447
    soundseek router --config deploy/zenoh/router.json5
"""

from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable

import zenoh

from soundseek.runtime.zconfig import config_endpoints


def run_router(
    config: zenoh.Config,
    stop_event: threading.Event | None = None,
    ready_callback: Callable[[zenoh.Session], None] | None = None,
) -> int:
    """Run a router with ``config`` (its mode is forced to router) until stopped; returns 0.

    ``ready_callback(session)`` is called once the router listens. Signal handlers are only
    installed when called from the main thread (Python allows no other); from another thread,
    pass a ``stop_event``.
    """
    config.insert_json5("mode", '"router"')
    config.insert_json5("scouting/delay", "0")
    stop = stop_event if stop_event is not None else threading.Event()

    previous = {}
    if threading.current_thread() is threading.main_thread():

        def on_signal(signum, frame):
            stop.set()

        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, on_signal)
    try:
        session = zenoh.open(config)
        try:
            endpoints = ", ".join(config_endpoints(config, "listen")) or "(no endpoint)"
            print(f"soundseek router {session.zid()} listening on {endpoints}", flush=True)
            if ready_callback is not None:
                ready_callback(session)
            while not stop.wait(0.2):
                pass
        finally:
            try:
                session.close()
            except Exception as exc:  # close can time out; the process is leaving anyway
                print(f"soundseek router: close failed: {exc!r}", file=sys.stderr)
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0

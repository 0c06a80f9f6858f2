"""A Zenoh router in a Python process (no ``zenohd`` binary is needed or available here).

A session opened with ``mode: "router"`` routes pub/sub, queries and liveliness between the
clients and peers connected to it. :func:`run_router` opens one and blocks until SIGINT/SIGTERM
(when run in the main thread) or until ``stop_event`` is set, then closes it. From the command
line::

    soundseek router --listen tcp/0.0.0.0:7447
    soundseek router --config deploy/zenoh/router.json5
"""

from __future__ import annotations

import os
import signal
import socket
import sys
import threading
from collections.abc import Callable

import zenoh

from soundseek.runtime.transport.zconfig import config_endpoints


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


# ------------------------------------------------------------------ before a router starts
def _host_port(endpoint: str) -> tuple | None:
    """(host, port) of a ``tcp/`` or ``tls/`` endpoint (None for other protocols)."""
    protocol, _, rest = endpoint.partition("/")
    if protocol not in ("tcp", "tls"):
        return None
    host, _, port = rest.split("?", 1)[0].split("#", 1)[0].rpartition(":")
    if not port.isdigit():
        return None
    return host.strip("[]"), int(port)


def _listener_pids(port: int) -> list:
    """The pids (with their command lines) of this user's processes listening on TCP ``port``;
    another user's are not visible."""
    inodes = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            rows = open(table).read().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            f = row.split()
            if len(f) > 9 and f[3] == "0A" and int(f[1].rsplit(":", 1)[1], 16) == port:
                inodes.add(f"socket:[{f[9]}]")
    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")) if inodes else ():
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
            if any(os.readlink(f"/proc/{pid}/fd/{fd}") in inodes for fd in fds):
                raw = open(f"/proc/{pid}/cmdline", "rb").read().decode(errors="replace")
                cmd = " ".join(raw.replace("\0", " ").split())
                found.append(f"pid {pid}: {cmd[:100]}{'…' if len(cmd) > 100 else ''}")
        except OSError:
            continue
    return found


def _port_free(host: str, port: int) -> bool:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # (as a listener sets it)
        try:
            sock.bind((host, port))
        except OSError:
            return False
    return True


def zenoh_at(endpoint: str, timeout_ms: int = 2000) -> str | None:
    """What answers Zenoh on a ``tcp/`` endpoint: ``"router <zid>"``, ``"peer <zid>"`` or None
    (nothing does, or not Zenoh)."""
    from soundseek.runtime.transport.zconfig import make_config

    config = make_config("client", [endpoint], None, None)
    config.insert_json5("connect/timeout_ms", str(timeout_ms))
    try:
        session = zenoh.open(config)
    except zenoh.ZError:
        return None
    try:
        routers = [str(z) for z in session.info.routers_zid()]
        peers = [str(z) for z in session.info.peers_zid()]
    finally:
        try:
            session.close()
        except Exception:
            pass
    if routers:
        return f"router {routers[0]}"
    return f"peer {peers[0]}" if peers else None


def holder(endpoint: str) -> str | None:
    """None if a router can listen on ``endpoint``; else what holds it, in words: a Zenoh
    router (or peer) and its id, or a listener that does not speak Zenoh, with the process when
    it is this user's."""
    hp = _host_port(endpoint)
    if hp is None or _port_free(*hp):
        return None
    host, port = hp
    who = None
    if endpoint.startswith("tcp/"):
        probe = host if host not in ("0.0.0.0", "::", "") else "127.0.0.1"
        who = zenoh_at(f"tcp/{probe if ':' not in probe else f'[{probe}]'}:{port}")
    what = f"a Zenoh {who}" if who else "a listener that does not speak Zenoh"
    if endpoint.startswith("tls/"):
        what = "another listener (TLS: not probed)"
    pids = _listener_pids(port)
    return what + (f" ({'; '.join(pids)})" if pids else "")


def check_free(endpoints) -> str | None:
    """The one line that says why a router cannot listen on one of ``endpoints`` (None: it
    can): the endpoint, what holds it, and what to do."""
    for e in endpoints:
        who = holder(e)
        if who is not None:
            return (
                f"the router's endpoint {e} is taken by {who}: stop it, or give the plan "
                "(or --listen) another port; to use a router someone else runs, say so in "
                "the plan (external_router = true)"
            )
    return None

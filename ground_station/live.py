"""Watch a run live: the log's derived channels served over the Foxglove WebSocket protocol.

:class:`LiveView` is a foxglove-sdk WebSocket server (``foxglove.start_server``, subprotocol
``foxglove.sdk.v1``) with its own SDK context, so it never shares a channel with the MCAP
writer. The :class:`~ground_station.recorder.Recorder` registers it with :meth:`LiveView.attach`
(the live view advertises every derived channel of the log: same topics, same ``json`` message
encoding, same JSON Schemas) and hands it each derived message after writing it to the file
(:meth:`LiveView.put`). Foxglove (**Open connection** → ``ws://HOST:PORT``) shows it with the
layout of ``deploy/foxglove/soundseek-layout.json``.

What a person sees is not what the file keeps:

* ``/scene``, ``/tf`` (with the scene it goes with) and ``/scene/trails`` are decimated to at
  most ``scene_hz`` updates per second of wall time (a lockstep run goes many times faster than
  real time); the latest one held back is sent as soon as its turn comes, by a small thread, and
  at the run's end, so the view never stays behind. Every scene update is complete (it deletes
  what came before), so a dropped one loses nothing.
* The plots and ``/log`` go out as they come (plots at their status rate), ``/summary`` at the end.
* A client that subscribes late gets at once the latest ``/scene``, ``/scene/trails``, ``/tf``,
  ``/summary``, the run's metadata on ``/metadata`` (scenario, seed, version, run, agents, log
  level, every parameter; a live-only channel, as the file keeps it as MCAP metadata) and, if it
  is the only one subscribed to ``/log``, the last ``log_history`` lines. (The SDK cannot address
  one client, so the latest scene and metadata go to every subscriber again: harmless, each is
  complete.)

Costs and safety: with no client subscribed to a channel, :meth:`put` keeps a reference to the
latest message of the latched channels and returns (no encoding, no copy, no call into the SDK).
The SDK sends through a bounded per-client queue that drops its oldest message when full
(``message_backlog_size``), so a slow, stalled or vanished client never blocks the ground
station, and the file never misses a message because of one.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import socket
import threading
import time

import foxglove

log = logging.getLogger("soundseek")

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765
#: wall seconds :meth:`LiveView.close` waits for the SDK's server to stop
STOP_WAIT_S = 2.0

#: channels whose latest message a new subscriber gets at once
LATCHED = ("/scene", "/scene/trails", "/tf", "/summary", "/metadata")
#: channels decimated to ``scene_hz`` (wall time); ``/tf`` goes out with the scene it came with
DECIMATED = ("/scene", "/scene/trails")
FOLLOWS = {"/tf": "/scene"}

METADATA_SCHEMA = {
    "title": "soundseek.Metadata",
    "type": "object",
    "properties": {
        "scenario": {"type": "string"},
        "seed": {"type": "integer"},
        "version": {"type": "string"},
        "run": {"type": "string"},
        "agents": {"type": "integer"},
        "log_level": {"type": "string"},
        "parameters": {"type": "object"},
    },
    "required": ["scenario", "seed", "version", "run", "agents"],
}


class LiveError(Exception):
    """The live view cannot be served where asked (a bad address, a port taken): one line."""


def parse_address(text: str) -> tuple:
    """``[HOST:]PORT`` -> (host, port); the host defaults to loopback. ``[::1]:8765`` for IPv6.

    Raises :class:`LiveError` (one line) for anything else; the port may be 0 (any free one).
    """
    text = text.strip()
    host, sep, port = text.rpartition(":")
    if not sep:
        host = DEFAULT_HOST
    elif host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    elif ":" in host:
        raise LiveError("write an IPv6 host in brackets, e.g. [::1]:8765")
    if not host:
        host = DEFAULT_HOST
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise LiveError("expected [HOST:]PORT with PORT 0..65535, e.g. 8765 or 127.0.0.1:8765")
    return host, int(port)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def exposure_warning(host: str) -> str | None:
    """What serving on a non-loopback address exposes (None on loopback)."""
    if is_loopback(host):
        return None
    return (
        f"warning: the live view on {host} serves every live channel of the run (the "
        "scene, the log, the plots, the parameters) to anyone who can reach this address, "
        "without authentication"
    )


def check_address(host: str, port: int) -> None:
    """Raise :class:`LiveError` (one line) if a server could not listen on ``host:port`` now.

    It binds a TCP socket there (with SO_REUSEADDR, as the SDK's server does) and closes it: for
    a process that starts the server in another process (``run --bus zenoh``) and wants to say
    so before the run starts.
    """
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as exc:
        raise LiveError(_bind_error(host, port, f"lookup: {exc.strerror}")) from None
    family, kind, proto, _name, addr = infos[0]
    with socket.socket(family, kind, proto) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(addr)
            s.listen(1)
        except OSError as exc:
            raise LiveError(_bind_error(host, port, exc.strerror or str(exc))) from None


def _bind_error(host: str, port: int, reason: str) -> str:
    """One line on why nothing can listen on ``host:port``."""
    if "in use" in reason:
        return f"port {port} is taken (address already in use); pick another port"
    if "lookup" in reason or "not known" in reason:
        return f"unknown host {host!r} ({reason.split(':')[-1].strip()})"
    if "assign" in reason:
        return f"{host} is not an address of this machine ({reason})"
    return f"cannot listen on {host}:{port}: {reason}"


class _Topic:
    __slots__ = ("channel", "due", "interval", "latched", "latest", "pending", "sent", "subs")

    def __init__(self, channel, latched: bool, interval: float) -> None:
        self.channel = channel
        self.subs = 0  # subscriptions (all clients)
        self.latched = latched
        self.interval = interval  # wall seconds between sends (0: every message)
        self.due = -1e18  # wall time at which the next send is due (see _turn)
        self.sent = False  # whether the last message put was sent
        self.latest = None  # (log time ns, bytes) of the latest message (latched only)
        self.pending = False  # the latest message was held back by the decimation


def _turn(tp: _Topic, now: float) -> bool:
    """Whether a decimated channel may send now (and if so, book the send).

    A rate limit of one send per ``interval`` on average with a tolerance of half an interval
    (the generic cell rate algorithm): updates that come every ``interval`` give one send each
    even with some jitter (a realtime run at ``--speed 1`` makes its 10 scenes a second), and no
    second holds more than ``1/interval`` + 1 sends.
    """
    if now < tp.due - 0.5 * tp.interval:
        return False
    tp.due = max(tp.due, now) + tp.interval
    return True


class LiveView:
    """A Foxglove WebSocket server for one run (see the module doc).

    :param host, port: where to listen (port 0: any free one; :attr:`port` says which).
    :param scene_hz: at most this many ``/scene`` (and ``/scene/trails``) updates per wall second.
    :param log_history: ``/log`` lines kept for a client that subscribes late.
    :param backlog: messages the SDK queues per client before it drops the oldest.
    :param linger: wall seconds :meth:`close` leaves a subscribed client to receive the end.
    :param clock: the wall clock of the decimation, in seconds (``time.monotonic``; tests pass
        their own).

    Raises :class:`LiveError` when it cannot listen there.
    """

    def __init__(
        self,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        *,
        name: str = "soundseek",
        scene_hz: float = 10.0,
        log_history: int = 200,
        backlog: int = 1024,
        linger: float = 0.5,
        clock=time.monotonic,
    ) -> None:
        self.host = host
        self._clock = clock
        self.scene_period = 1.0 / scene_hz
        self.log_history = log_history
        self.linger = linger
        self._ctx = foxglove.Context()
        self._topics: dict = {}
        self._by_id: dict = {}  # SDK channel id -> _Topic
        self._log_lines: list = []  # (ns, bytes) of the latest /log lines
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.sent = 0  # messages handed to the SDK (all clients)
        self.errors = 0
        self.closed = False
        # a viewer that goes away mid-send is not the run's problem: the SDK would log an error
        # per message still queued for it
        logging.getLogger("foxglove.websocket").setLevel(logging.CRITICAL)
        try:
            self._server = foxglove.start_server(
                name=name,
                host=host,
                port=port,
                context=self._ctx,
                server_listener=_Listener(self),
                message_backlog_size=backlog,
            )
        except RuntimeError as exc:
            reason = str(exc).split("Failed to bind port:", 1)[-1].strip()
            raise LiveError(_bind_error(host, port, reason)) from None
        self.port = self._server.port

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    # ------------------------------------------------------------------ set-up
    def attach(self, log, metadata: dict) -> None:
        """Advertise every JSON channel of the MCAP ``log`` (a McapLog), same topic, encoding
        and schema, plus ``/metadata`` (``metadata``, sent to every new subscriber)."""
        for topic in log.topics():
            info = log.channel_info(topic)
            if info["message_encoding"] == "json":
                self._add(topic, info["schema_name"], info["schema_encoding"], info["schema_data"])
        self._add(
            "/metadata",
            "soundseek.Metadata",
            "jsonschema",
            json.dumps(METADATA_SCHEMA, separators=(",", ":")).encode(),
        )
        data = json.dumps(metadata, separators=(",", ":")).encode()
        self._topics["/metadata"].latest = (0, data)
        self._thread = threading.Thread(target=self._loop, name="gs-live", daemon=True)
        self._thread.start()

    def _add(self, topic, schema_name, schema_encoding, schema_data) -> None:
        if topic in self._topics:
            return
        schema = foxglove.Schema(
            name=schema_name or "", encoding=schema_encoding or "", data=bytes(schema_data or b"")
        )
        ch = foxglove.Channel(topic, message_encoding="json", schema=schema, context=self._ctx)
        tp = _Topic(ch, topic in LATCHED, self.scene_period if topic in DECIMATED else 0.0)
        self._topics[topic] = tp
        self._by_id[ch.id()] = tp

    def topics(self) -> list:
        return list(self._topics)

    # ------------------------------------------------------------------ data
    def put(self, topic: str, log_time_ns: int, data: bytes) -> None:
        """One derived message, as written to the file (called by the Recorder)."""
        tp = self._topics.get(topic)
        if tp is None:
            return
        if tp.latched:
            tp.latest = (log_time_ns, data)
        if topic == "/log":
            lines = self._log_lines
            lines.append((log_time_ns, data))
            if len(lines) > 2 * self.log_history:
                del lines[: -self.log_history]
        if not tp.subs:
            return
        if tp.interval:
            if not _turn(tp, self._clock()):
                tp.pending = tp.latched
                tp.sent = False
                return
            tp.pending = False
        else:
            lead = FOLLOWS.get(topic)
            if lead is not None and not self._topics[lead].sent:
                tp.pending = True
                return
            tp.pending = False
        tp.sent = True
        self._send(tp, log_time_ns, data)
        if topic == "/summary":  # the run's end: nothing held back any more
            self.flush()

    def _send(self, tp: _Topic, log_time_ns: int, data: bytes) -> None:
        try:
            tp.channel.log(data, log_time=log_time_ns)
            self.sent += 1
        except Exception as exc:  # noqa: BLE001 - the live view never takes the station down
            self.errors += 1
            if self.errors <= 3:
                log.warning("live view: sending on %s failed: %r", tp.channel.topic(), exc)

    def flush(self) -> None:
        """Send every latest message held back by the decimation."""
        for tp in list(self._topics.values()):
            if tp.pending and tp.subs and tp.latest is not None:
                tp.pending = False
                self._send(tp, *tp.latest)

    def _loop(self) -> None:
        """Sends what the decimation held back once its turn has come (the view keeps up with
        the run even when updates stop), and the latest messages to new subscribers."""
        while not self._stop.is_set():
            if not any(tp.subs for tp in list(self._topics.values())):
                self._wake.wait(1.0)
                self._wake.clear()
                continue
            self._stop.wait(self.scene_period / 2)
            now = self._clock()
            for topic, tp in list(self._topics.items()):
                if not (tp.pending and tp.subs and tp.latest is not None):
                    continue
                lead = FOLLOWS.get(topic)
                due = _turn(tp, now) if lead is None else not self._topics[lead].pending
                if due:
                    tp.pending = False
                    self._send(tp, *tp.latest)

    # ------------------------------------------------------------------ subscriptions
    def _subscribed(self, channel_id: int) -> None:
        tp = self._by_id.get(channel_id)
        if tp is None:
            return
        with self._lock:
            tp.subs += 1
            first_log = tp is self._topics.get("/log") and tp.subs == 1
        self._wake.set()
        if tp.latched and tp.latest is not None:
            self._send(tp, *tp.latest)
        if first_log:
            for ns, data in list(self._log_lines)[-self.log_history :]:
                self._send(tp, ns, data)

    def _unsubscribed(self, channel_id: int) -> None:
        tp = self._by_id.get(channel_id)
        if tp is not None:
            with self._lock:
                tp.subs = max(0, tp.subs - 1)

    def clients(self) -> int:
        """Subscriptions now, over every channel."""
        return sum(tp.subs for tp in self._topics.values())

    # ------------------------------------------------------------------ end
    def close(self) -> None:
        """Send what is held back, leave subscribed clients ``linger`` s to receive it, stop."""
        if self.closed:
            return
        self.closed = True
        subscribed = self.clients() > 0
        if subscribed:
            self.flush()
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if subscribed and self.linger > 0:
            time.sleep(self.linger)
        # the SDK's stop waits for every client's connection to close, which a client that
        # reads nothing never lets happen: it gets STOP_WAIT_S in a thread of its own (the SDK
        # lets go of the GIL meanwhile), then the station goes on and that thread ends with it
        stopper = threading.Thread(target=self._stop_server, name="gs-live-stop", daemon=True)
        stopper.start()
        stopper.join(STOP_WAIT_S)
        if stopper.is_alive():
            log.warning(
                "live view: a viewer kept the server from stopping for %.0f s: left behind",
                STOP_WAIT_S,
            )

    def _stop_server(self) -> None:
        try:
            self._server.stop()
        except Exception as exc:  # noqa: BLE001 - stopping is best effort at the end
            log.warning("live view: stopping the server failed: %r", exc)

    def __enter__(self) -> LiveView:  # noqa: PYI034
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _Listener:
    """The SDK's ServerListener: counts subscriptions per channel (called from its thread)."""

    def __init__(self, view: LiveView) -> None:
        self.view = view

    def on_subscribe(self, client, channel) -> None:
        self.view._subscribed(channel.id)

    def on_unsubscribe(self, client, channel) -> None:
        self.view._unsubscribed(channel.id)

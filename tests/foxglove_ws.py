"""A real Foxglove WebSocket client for the tests (a module beside them, imported by name).

It speaks the protocol of https://github.com/foxglove/ws-protocol (docs/spec.md) with the
subprotocol ``foxglove.sdk.v1`` that foxglove-sdk's server selects: the server's ``serverInfo``
and ``advertise`` (JSON text frames), the client's ``subscribe``, and binary ``Message Data``
frames (opcode 0x01, uint32 subscription id, uint64 timestamp in ns, little-endian, then the
payload). Every wait has a deadline.

:class:`StalledClient` is one that subscribes and then never reads a byte again (a raw socket,
with a small receive buffer), to show that such a client cannot hold a run back.
"""

from __future__ import annotations

import base64
import json
import os
import socket
import struct
import time

from websockets.sync.client import connect

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01


class FoxgloveClient:
    """Connects (retrying until ``timeout``), reads serverInfo and the first advertise."""

    def __init__(self, url: str, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while True:
            try:
                self.ws = connect(
                    url, subprotocols=[SUBPROTOCOL], open_timeout=5, max_size=None, close_timeout=2
                ).__enter__()
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        assert self.ws.subprotocol == SUBPROTOCOL
        self.server_info = None
        self.channels: dict = {}  # topic -> advertised channel (dict)
        self.statuses: list = []
        self._subs: dict = {}  # subscription id -> topic
        self._next_sub = 1
        self.received: list = []  # (wall time, topic, log time ns, payload bytes)
        while self.server_info is None or not self.channels:
            self._handle(self.ws.recv(timeout=max(0.1, deadline - time.monotonic())))

    def _handle(self, frame):
        if isinstance(frame, str):
            msg = json.loads(frame)
            op = msg.get("op")
            if op == "serverInfo":
                self.server_info = msg
            elif op == "advertise":
                for ch in msg["channels"]:
                    self.channels[ch["topic"]] = ch
            elif op == "status":
                self.statuses.append(msg)
            return None
        if frame and frame[0] == MESSAGE_DATA:
            sub, ts = struct.unpack_from("<IQ", frame, 1)
            item = (time.monotonic(), self._subs.get(sub), ts, bytes(frame[13:]))
            self.received.append(item)
            return item
        return None

    def wait_for_topics(self, topics, timeout: float = 60.0) -> None:
        """Read frames until every topic of ``topics`` is advertised (a server advertises a
        channel when it is made, so a client that connects early sees them one by one)."""
        deadline = time.monotonic() + timeout
        while not set(topics) <= set(self.channels):
            left = deadline - time.monotonic()
            assert left > 0, f"never advertised: {set(topics) - set(self.channels)}"
            try:
                self._handle(self.ws.recv(timeout=min(left, 1.0)))
            except TimeoutError:
                continue

    def subscribe(self, topics, timeout: float = 60.0) -> None:
        """Subscribe to ``topics`` (waiting for them to be advertised)."""
        self.wait_for_topics(topics, timeout)
        subs = []
        for t in topics:
            sid = self._next_sub
            self._next_sub += 1
            self._subs[sid] = t
            subs.append({"id": sid, "channelId": self.channels[t]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def receive_until(self, done, timeout: float) -> list:
        """Read frames until ``done(item)`` is true for a received message (one already received
        counts), or the server closes the connection; returns what was received.
        AssertionError after ``timeout`` s."""
        from websockets.exceptions import ConnectionClosed

        if any(done(item) for item in self.received):
            return self.received
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            assert left > 0, "timed out waiting for the live view"
            try:
                frame = self.ws.recv(timeout=min(left, 1.0))
            except TimeoutError:
                continue
            except ConnectionClosed:
                return self.received
            item = self._handle(frame)
            if item is not None and done(item):
                return self.received

    def by_topic(self, topic: str) -> list:
        return [(ts, data) for _w, t, ts, data in self.received if t == topic]

    def close(self) -> None:
        self.ws.close()


class StalledClient:
    """Handshakes, reads the advertisements up to ``last_topic``'s, subscribes to every channel
    advertised, then never reads."""

    def __init__(
        self, host: str, port: int, timeout: float = 60.0, last_topic: str = "/metadata"
    ) -> None:
        deadline = time.monotonic() + timeout
        while True:
            # the small receive buffer is set before connecting: the window it offers is
            # agreed in the handshake (set after, the kernel goes on taking megabytes)
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
            self.sock.settimeout(5)
            try:
                self.sock.connect((host, port))
                break
            except OSError:
                self.sock.close()
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)
        self.sock.settimeout(max(1.0, deadline - time.monotonic()))  # the server may advertise
        # late (start-up)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                f"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: {SUBPROTOCOL}"
                "\r\n\r\n"
            ).encode()
        )
        self._buf = b""
        head = self._read_until(b"\r\n\r\n")
        assert head.startswith(b"HTTP/1.1 101"), head
        channels = []
        while last_topic not in {c["topic"] for c in channels}:
            opcode, payload = self._frame()
            if opcode == 1:
                msg = json.loads(payload)
                if msg.get("op") == "advertise":
                    channels += msg["channels"]
        self.topics = [c["topic"] for c in channels]
        sub = {
            "op": "subscribe",
            "subscriptions": [{"id": i + 1, "channelId": c["id"]} for i, c in enumerate(channels)],
        }
        self._send_text(json.dumps(sub).encode())
        self._sub_topics = {i + 1: c["topic"] for i, c in enumerate(channels)}

    def drain(self, timeout: float = 60.0) -> dict:
        """Read everything the server got through to this client until it closes the
        connection (the run's end): the count of messages received, by topic."""
        self.sock.settimeout(timeout)
        got: dict = {}
        try:
            while True:
                opcode, payload = self._frame()
                if opcode == 2 and payload and payload[0] == MESSAGE_DATA:
                    (sub,) = struct.unpack_from("<I", payload, 1)
                    topic = self._sub_topics.get(sub)
                    got[topic] = got.get(topic, 0) + 1
                elif opcode == 8:  # close
                    break
        except (AssertionError, ConnectionError):  # the server went away
            pass
        return got

    def _read_until(self, mark: bytes) -> bytes:
        while mark not in self._buf:
            chunk = self.sock.recv(65536)
            assert chunk, "the server closed the connection"
            self._buf += chunk
        head, self._buf = self._buf.split(mark, 1)
        return head

    def _read(self, n: int) -> bytes:
        while len(self._buf) < n:
            chunk = self.sock.recv(65536)
            assert chunk, "the server closed the connection"
            self._buf += chunk
        out, self._buf = self._buf[:n], self._buf[n:]
        return out

    def _frame(self):
        b0, b1 = self._read(2)
        n = b1 & 0x7F
        if n == 126:
            n = struct.unpack(">H", self._read(2))[0]
        elif n == 127:
            n = struct.unpack(">Q", self._read(8))[0]
        return b0 & 0x0F, self._read(n)

    def _send_text(self, data: bytes) -> None:
        mask = os.urandom(4)
        n = len(data)
        head = bytes([0x81]) + (
            bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack(">H", n)
        )
        self.sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def close(self) -> None:
        self.sock.close()

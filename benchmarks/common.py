"""What the benchmark scripts share (this folder is on ``sys.path`` when one of them runs)."""

from __future__ import annotations

import os
from pathlib import Path


def loadavg() -> str:
    """The 1, 5 and 15 minute load averages (printed with measurements: the machine is shared)."""
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


def descendants(root: int) -> dict:
    """pid -> its command line, for every live descendant of ``root``."""
    parent: dict = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as fh:
                    parent[int(d)] = int(fh.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                pass
    out, todo = {}, [root]
    while todo:
        p = todo.pop()
        for child, par in parent.items():
            if par == p and child not in out:
                try:
                    with open(f"/proc/{child}/cmdline", "rb") as fh:
                        out[child] = fh.read().replace(b"\0", b" ").decode(errors="replace")
                except OSError:
                    continue
                todo.append(child)
    return out


def role(cmdline: str) -> str | None:
    words = cmdline.split()
    for i, w in enumerate(words):
        if w == "agent" and i + 1 < len(words):
            for j in range(i + 1, len(words) - 1):
                if words[j] == "--id":
                    return f"agent {words[j + 1]}"
            return "agent"
        if w in ("world", "ground-station"):
            return w
    if "zenohd" in cmdline or " router" in cmdline:
        return "router"
    return None


def cpu_s(pid: int) -> float | None:
    """User + system CPU seconds of ``pid`` so far (every thread), None once it is gone."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def inboxes(scenario, run: str = "local", agent: int = 0) -> tuple:
    """What the world and agent ``agent`` receive in an in-memory run of ``scenario``, in order:
    (the commands, the agent's deliveries), each [(key, payload), ...]."""
    from agent.node import agent_node
    from soundseek.core import wire
    from soundseek.core.bus import key_matches
    from soundseek.runtime.engines.replay import capture_run

    msgs, _summary = capture_run(scenario, run=run)
    subs = agent_node(scenario, run, agent).subscriptions()
    cmds = [(k, p) for k, p in msgs if key_matches(f"{wire.prefix(run)}/agent/*/cmd", k)]
    mine = [(k, p) for k, p in msgs if any(key_matches(pat, k) for pat in subs)]
    return cmds, mine


def replay(node, inbox, run: str = "local", gap_s: float = 0.0) -> list:
    """Feed ``inbox`` to ``node`` through its own receive path (``soundseek.core.node.dispatch``:
    decode, guard, step, encode); the CPU seconds of each delivery (``gap_s`` of sleep after
    each). Raises if the node refused anything (the replay would not be the run)."""
    import time

    from soundseek.core.bus import PUT, Delivery
    from soundseek.core.node import Rejections, dispatch

    rej = Rejections("replay")
    costs = []
    for key, payload in inbox:
        t0 = time.thread_time()
        dispatch(node, run, Delivery(PUT, key, payload), rej)
        costs.append(time.thread_time() - t0)
        if gap_s:
            time.sleep(gap_s)
    if rej.total:
        raise RuntimeError(f"replay: the node refused {rej.total} messages")
    return costs


class LiveWatcher:
    """A real Foxglove WebSocket client of a ``--live`` server, reading in a thread: it connects
    (retrying while the server starts), subscribes to ``topics`` once they are advertised and
    reads every frame until the server closes or :meth:`stop`. The client is the tests' own
    (``tests/foxglove_ws.py``), so the benchmarks speak the protocol the tests check."""

    def __init__(self, port: int, topics=("/scene", "/tf", "/log"), timeout: float = 120.0):
        import threading

        self.url = f"ws://127.0.0.1:{port}"
        self.topics = tuple(topics)
        self.timeout = timeout
        self.frames = 0  # message frames received after subscribing
        self.error: str | None = None
        self.subscribed = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import importlib.util

        from websockets.exceptions import ConnectionClosed

        path = Path(__file__).resolve().parent.parent / "tests" / "foxglove_ws.py"
        spec = importlib.util.spec_from_file_location("foxglove_ws", path)
        fws = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(fws)
        try:
            client = fws.FoxgloveClient(self.url, timeout=self.timeout)
            client.subscribe(self.topics, timeout=self.timeout)
            self.subscribed.set()
            while not self._stop.is_set():
                try:
                    frame = client.ws.recv(timeout=0.5)
                except TimeoutError:
                    continue
                except ConnectionClosed:
                    break
                if isinstance(frame, bytes):
                    self.frames += 1
            client.close()
        except (OSError, AssertionError, ConnectionClosed, TimeoutError) as exc:
            self.error = repr(exc)
            self.subscribed.set()  # whoever waits for it learns of the failure

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(10)


def free_port() -> int:
    """A TCP port free on loopback now (for a ``--live`` server)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]

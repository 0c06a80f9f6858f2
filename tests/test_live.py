"""The live view (ground_station.live) with real Foxglove WebSocket clients on loopback.

The pieces first (a LiveView attached to a real Recorder, messages put by hand): what it
advertises, a late subscriber getting the latest scene and the run's metadata at once, the
decimation of the scene to 10 updates a wall second, nothing sent while nobody subscribes, and a
client that never reads not holding ``put`` back. Then whole runs through the command line: a
client following a memory-bus run while it goes (every scene it gets is the file's scene at that
time), a client that never reads (the summary is the one of a run without ``--live``), a
Zenoh-bus run, and a port that is taken (a one-line error, exit 2, before the run starts).
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
from pathlib import Path

import jsonschema
import pytest
from foxglove_ws import FoxgloveClient, StalledClient
from mcap.reader import make_reader
from support import read_log_strict, run_soundseek

from ground_station import foxglove as fg
from ground_station.live import LiveError, LiveView, check_address, parse_address
from ground_station.recorder import PLOT_SCHEMAS, Recorder, RecorderOptions
from soundseek.core.params import paper_multi

ROOT = Path(__file__).resolve().parent.parent
RUN = "local"
DERIVED = {
    "/scene",
    "/scene/trails",
    "/tf",
    "/log",
    "/plot/agent0",
    "/plot/agent1",
    "/plot/agent2",
    "/plot/agent3",
    "/plot/team",
    "/plot/messages",
    "/summary",
}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def scenario():
    return paper_multi(2, seed=5).replace(multi__duration=20.0, physics__control_period_ms=10)


@pytest.fixture
def view(tmp_path):
    v = LiveView("127.0.0.1", 0, linger=0.0)
    rec = Recorder(
        tmp_path / "run.mcap", scenario(), RUN, RecorderOptions(idle_flush=False), live=v
    )
    yield v, rec
    rec.close()
    v.close()


def scene(t: float) -> bytes:
    """A complete (empty) scene update at sim time ``t``."""
    return json.dumps(
        {"deletions": [{"timestamp": fg.timestamp(t), "type": 1, "id": ""}], "entities": []},
        separators=(",", ":"),
    ).encode()


# ---------------------------------------------------------------- the pieces
def test_address_parsing_and_checks():
    assert parse_address("8765") == ("127.0.0.1", 8765)
    assert parse_address("0.0.0.0:9000") == ("0.0.0.0", 9000)
    assert parse_address("[::1]:9000") == ("::1", 9000)
    assert parse_address("localhost:0") == ("localhost", 0)
    for bad in ("x", "127.0.0.1:", "65536", "host:-1"):
        with pytest.raises(LiveError, match=r"expected \[HOST:\]PORT with PORT 0\.\.65535"):
            parse_address(bad)
    with pytest.raises(LiveError, match="write an IPv6 host in brackets"):
        parse_address("1:2:3")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(LiveError, match=f"port {port} is taken"):
            check_address("127.0.0.1", port)
        with pytest.raises(LiveError, match=f"port {port} is taken"):
            LiveView("127.0.0.1", port)
    with pytest.raises(LiveError, match="not an address of this machine"):
        LiveView("192.0.2.1", 0)  # TEST-NET-1: never one of ours


def test_it_advertises_the_logs_derived_channels_with_their_schemas(view):
    v, rec = view
    c = FoxgloveClient(v.url, timeout=10)
    try:
        assert set(c.channels) == DERIVED | {"/metadata"}
        for topic, ch in c.channels.items():
            assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
            if topic == "/metadata":
                continue
            info = rec.log.channel_info(topic)  # the same schema as in run.mcap
            assert ch["schemaName"] == info["schema_name"]
            assert ch["schema"] == info["schema_data"].decode()
        assert c.channels["/scene"]["schemaName"] == fg.SCENE_UPDATE
        assert c.channels["/tf"]["schemaName"] == fg.FRAME_TRANSFORMS
        assert c.channels["/log"]["schemaName"] == fg.LOG
        assert (
            json.loads(c.channels["/plot/agent0"]["schema"]) == PLOT_SCHEMAS["soundseek.AgentPlot"]
        )
    finally:
        c.close()


def test_a_late_subscriber_gets_the_latest_scene_and_the_metadata_at_once(view):
    v, rec = view
    for i in range(50):  # nobody listens: nothing is sent
        v.put("/scene", i * 10**8, scene(i * 0.1))
        v.put("/tf", i * 10**8, b'{"transforms":[]}')
    assert v.sent == 0
    c = FoxgloveClient(v.url, timeout=10)
    try:
        c.subscribe(["/scene", "/tf", "/metadata", "/log"])
        c.receive_until(lambda _item: len({t for _w, t, _n, _d in c.received}) == 4, timeout=10)
        assert c.by_topic("/scene") == [(49 * 10**8, scene(4.9))]
        assert c.by_topic("/tf") == [(49 * 10**8, b'{"transforms":[]}')]
        ((_ns, meta),) = c.by_topic("/metadata")
        meta = json.loads(meta)
        s = scenario()
        assert meta == {
            "scenario": "multi",
            "seed": 5,
            "version": rec.version,
            "run": RUN,
            "agents": s.n_agents,
            "log_level": "full",
            "parameters": s.to_dict(),
        }
        ((_ns, first_line),) = c.by_topic("/log")  # the first /log subscriber gets the history
        assert json.loads(first_line)["message"].startswith("run 'local': multi scenario")
    finally:
        c.close()


class FakeClock:
    """A wall clock the test moves by hand (LiveView's ``clock``)."""

    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_the_scene_is_decimated_to_ten_a_second_and_the_latest_is_not_lost(tmp_path, wait_until):
    clock = FakeClock()
    v = LiveView("127.0.0.1", 0, linger=0.0, clock=clock)
    rec = Recorder(
        tmp_path / "run.mcap", scenario(), RUN, RecorderOptions(idle_flush=False), live=v
    )
    c = FoxgloveClient(v.url, timeout=60)
    try:
        c.subscribe(["/scene", "/tf", "/plot/agent0"])
        wait_until(lambda: v.clients() >= 3, "the three subscriptions")
        n = 1000
        for i in range(n):  # one second of the view's clock, a scene every millisecond
            clock.now = i * 1e-3
            v.put("/scene", i * 10**6, scene(i * 1e-3))
            v.put("/tf", i * 10**6, b'{"transforms":[]}')
            v.put("/plot/agent0", i * 10**6, b'{"t":0}')
        clock.now = 2.0  # the held-back latest is due: the view's thread sends it
        last = (n - 1) * 10**6
        c.receive_until(lambda item: item[1] == "/scene" and item[2] == last, timeout=60)
        c.receive_until(lambda item: item[1] == "/tf" and item[2] == last, timeout=60)
        scenes = c.by_topic("/scene")
        # one send per 0.1 s with half an interval's tolerance: at 0, 0.05, 0.15, ..., 0.95
        # (11, each within the millisecond a sum of decimal fractions may cost), then the
        # latest, held back, once its turn came
        sent_ms = [ts // 10**6 for ts, _d in scenes]
        want_ms = [0, *range(50, 1000, 100)]
        assert len(sent_ms) == 12 and sent_ms[-1] == n - 1, sent_ms
        assert all(0 <= got - want <= 1 for got, want in zip(sent_ms, want_ms)), sent_ms
        assert scenes[-1] == (last, scene((n - 1) * 1e-3))
        assert [ts for ts, _d in c.by_topic("/tf")] == [ts for ts, _d in scenes]
        c.receive_until(lambda item: item[1] == "/plot/agent0" and item[2] == last, timeout=60)
        assert len(c.by_topic("/plot/agent0")) == n  # plots: every one
    finally:
        c.close()
        rec.close()
        v.close()


def test_a_client_that_never_reads_does_not_hold_put_back(view, wait_until):
    v, _rec = view
    stalled = StalledClient("127.0.0.1", v.port, timeout=60)
    try:
        wait_until(lambda: v.clients() >= len(stalled.topics), "the stalled client's subscriptions")
        big = b'{"x":"' + b"y" * 100_000 + b'"}'

        def offer():  # 300 MB offered to a client reading nothing
            for i in range(3000):
                v.put("/plot/agent0", i, big)

        th = threading.Thread(target=offer, daemon=True)
        th.start()
        th.join(timeout=600)  # a bound only a put that blocks reaches: the SDK drops instead
        assert not th.is_alive(), "put blocked on a client that never reads"
        assert v.sent >= 3000
    finally:
        stalled.close()


# ---------------------------------------------------------------- whole runs
RUN_ARGS = ["--scenario", "multi", "--duration", "40", "--seed", "5"]


def _run(*args, timeout=600) -> subprocess.CompletedProcess:
    return run_soundseek("run", *args, timeout=timeout)


def _start(*args) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "soundseek", "run", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _finish(proc, timeout=600):
    try:
        out, err = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, out, err


def _same_run(a: dict, b: dict) -> None:
    a, b = dict(a), dict(b)
    for k in ("wall_time", "bus"):
        a.pop(k, None)
        b.pop(k, None)
    assert a == b


@pytest.fixture(scope="module")
def plain_run(tmp_path_factory):
    """The reference: the same run without --live (and the default log level)."""
    out = tmp_path_factory.mktemp("plain")
    r = _run(*RUN_ARGS, "--out", str(out))
    assert r.returncode == 0, r.stderr
    return json.loads((out / "summary.json").read_text()), _channel_counts(out / "run.mcap")


def _channel_counts(path) -> dict:
    """Each channel's message count in a finished log (mcap's strict readers)."""
    _summary, by_topic = read_log_strict(path)
    return {topic: len(msgs) for topic, msgs in by_topic.items()}


#: what ``soundseek run --bus zenoh`` adds to the ground station's summary
LAUNCHER_FIELDS = ("agents_lost", "restart_events", "restart_policy", "incomplete")


def _mcap(path):
    with open(path, "rb") as f:
        r = make_reader(f, validate_crcs=True)
        summary = r.get_summary()
        msgs = {}
        for _s, ch, m in r.iter_messages(log_time_order=False):
            msgs.setdefault(ch.topic, []).append((m.log_time, m.data))
    return summary, msgs


@pytest.mark.slow
def test_a_client_follows_a_memory_run_live_and_the_log_is_complete(tmp_path, plain_run):
    plain_summary, _plain_counts = plain_run
    port = free_port()
    proc = _start(*RUN_ARGS, "--live", str(port), "--out", str(tmp_path))
    try:
        c = FoxgloveClient(f"ws://127.0.0.1:{port}", timeout=120)
        c.subscribe(["/scene", "/tf", "/log", "/plot/agent0", "/summary", "/metadata"])
        c.receive_until(lambda item: item[1] == "/summary", timeout=600)
        c.close()
    finally:
        rc, out, err = _finish(proc)
    assert rc == 0, err
    assert f"live view: ws://127.0.0.1:{port}" in out
    summary = json.loads((tmp_path / "summary.json").read_text())
    _same_run(summary, plain_summary)
    # what the client got, decoded, while the run went
    scenes = c.by_topic("/scene")
    assert len(scenes) >= 3 and len({ts for ts, _d in scenes}) >= 3
    walls = [w for w, t, _n, _d in c.received if t == "/scene"]
    assert len(scenes) <= 10 * (walls[-1] - walls[0]) + 4  # decimated for a person's eyes
    validator = jsonschema.Draft202012Validator(fg.schema(fg.SCENE_UPDATE))
    for _ts, data in scenes:
        validator.validate(json.loads(data))
    tf_validator = jsonschema.Draft202012Validator(fg.schema(fg.FRAME_TRANSFORMS))
    for _ts, data in c.by_topic("/tf"):
        tf = json.loads(data)
        tf_validator.validate(tf)
        assert {t["child_frame_id"] for t in tf["transforms"]} == {f"agent{a}" for a in range(4)}
    lines = [json.loads(d)["message"] for _ts, d in c.by_topic("/log")]
    assert lines[0].startswith("run 'local': multi scenario, seed 5")
    assert any(line.startswith("run ended at t = 40.000 s") for line in lines)
    ((_ts, live_summary),) = c.by_topic("/summary")
    assert json.loads(live_summary) == summary
    ((_ts, meta),) = c.by_topic("/metadata")
    assert json.loads(meta)["seed"] == 5 and json.loads(meta)["log_level"] == "standard"
    # the file keeps everything (default level: all but the sense messages); each live scene
    # is the file's scene at that sim time, byte for byte
    _summary, msgs = _mcap(tmp_path / "run.mcap")
    file_scenes = dict(msgs["/scene"])
    assert all(file_scenes[ts] == data for ts, data in scenes)
    assert len(file_scenes) == 401 > len(scenes)
    assert not any(t.startswith("/world/sense/") for t in msgs)
    for key, n in summary["messages"].items():
        if not key.startswith("world/sense/"):
            assert len(msgs["/" + key]) == n["received"]
    assert summary["messages_total"]["missed"] == 0


@pytest.mark.slow
def test_a_client_that_never_reads_changes_nothing(tmp_path, plain_run):
    """A client subscribes to every channel and reads nothing until the run is over: the run
    ends (the station does not wait for the server to stop), the client gets at most what the
    server had for it, and the run is the one without ``--live``: the same summary, the same
    message count on every channel. (Whether the server also had to drop messages for it
    depends on how much the sockets' buffers took: on an idle machine this run's /log and plot
    messages can fit in them.)"""
    plain_summary, plain_counts = plain_run
    port = free_port()
    proc = _start(*RUN_ARGS, "--live", f"127.0.0.1:{port}", "--out", str(tmp_path))
    stalled = None
    try:
        stalled = StalledClient("127.0.0.1", port, timeout=120)
        assert {"/scene", "/tf", "/log", "/summary"} <= set(stalled.topics)
        rc, _out, err = _finish(proc)
        got = stalled.drain(timeout=30)  # only now: what reached this client's socket
    finally:
        if stalled is not None:
            stalled.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert rc == 0, err
    summary = json.loads((tmp_path / "summary.json").read_text())
    _same_run(summary, plain_summary)
    assert summary["messages_total"]["missed"] == 0 and summary["messages_total"]["rejected"] == 0
    counts = _channel_counts(tmp_path / "run.mcap")
    assert counts == plain_counts
    # /log and the plots go to a subscriber as they come (not decimated): the server had every
    # one of them to send to this client; what reached it is at most that
    offered = {t: n for t, n in counts.items() if t == "/log" or t.startswith("/plot/")}
    assert all(got.get(t, 0) <= n for t, n in offered.items()), (got, offered)


@pytest.mark.slow
def test_a_client_follows_a_realtime_zenoh_run_live(tmp_path):
    """One process per node, the world paced by the wall clock at --speed 1 (10 scenes a
    second: the decimation lets each through), the light log level."""
    port = free_port()
    proc = _start(
        "--scenario",
        "multi",
        "--duration",
        "6",
        "--seed",
        "5",
        "--bus",
        "zenoh",
        "--clock",
        "realtime",
        "--speed",
        "1",
        "--log",
        "light",
        "--live",
        str(port),
        "--out",
        str(tmp_path),
    )
    try:
        c = FoxgloveClient(f"ws://127.0.0.1:{port}", timeout=120)
        c.subscribe(["/scene", "/tf", "/log", "/summary"])
        c.receive_until(lambda item: item[1] == "/summary", timeout=600)
        c.close()
    finally:
        rc, out, err = _finish(proc)
    assert rc == 0, err
    assert f"live view: ws://127.0.0.1:{port}" in out
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["bus"] == "zenoh" and summary["messages_total"]["missed"] == 0
    _summary, msgs = _mcap(tmp_path / "run.mcap")
    scenes = c.by_topic("/scene")
    first = scenes[0][0]
    later = [ts for ts, _d in msgs["/scene"] if ts > first]
    # how many of the 10 a second get through depends on the station keeping the wall clock's
    # pace (it runs at nice 19): on a quiet machine nearly every one, on a loaded one fewer;
    # the decimation's own rate is tested exactly above, with a fake clock; here more than a
    # third of the 60 (6 s at 10 a second)
    assert len(later) > 20 and len({ts for ts, _d in scenes}) >= 10
    assert all(dict(msgs["/scene"])[ts] == data for ts, data in scenes)
    assert c.by_topic("/tf")
    # the live /summary is the log's (the ground station's); summary.json is that plus what
    # the launcher of `run --bus zenoh` alone knows (the agents it lost and restarted)
    live = json.loads(c.by_topic("/summary")[0][1])
    assert live == json.loads(msgs["/summary"][-1][1])
    assert summary == {**live, **{k: summary[k] for k in LAUNCHER_FIELDS}}
    assert set(summary) - set(live) == set(LAUNCHER_FIELDS) - {"incomplete"}
    assert "/world/state" in msgs and "/summary" in msgs
    assert not any("/sense/" in t or t.endswith("/cmd") for t in msgs)  # --log light


@pytest.mark.parametrize("command", ["run-memory", "run-zenoh", "ground-station"])
def test_a_taken_port_is_a_one_line_error_before_the_run_starts(tmp_path, command):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        out = tmp_path / "out"
        argv = {
            "run-memory": ["run", "--bus", "memory"],
            "run-zenoh": ["run", "--bus", "zenoh"],
            "ground-station": ["ground-station"],
        }[command]
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "soundseek",
                *argv,
                "--scenario",
                "multi",
                "--duration",
                "5",
                "--live",
                str(port),
                "--out",
                str(out),
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
        )
    assert r.returncode == 2
    name = "run" if command.startswith("run") else "ground-station"
    assert r.stderr.splitlines() == [
        (
            f"soundseek {name}: --live {port}: port {port} is taken (address already in use); "
            "pick another port"
        )
    ]
    assert not (out / "run.mcap").exists() and not (out / "logs").exists()

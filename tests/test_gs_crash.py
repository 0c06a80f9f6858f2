"""The ground-station process killed mid-run: its log survives up to about 0.4 s before.

A real ``python -m soundseek ground-station`` process (Zenoh peer on
``tcp/127.0.0.1:<free port>``, multicast off) is fed a real run's messages by this test at a steady
rate, then

* SIGKILLed (by its pid): the unfinished ``run.mcap`` is read with the tolerant reader; every
  message published until 0.4 s (the documented bound) before the kill is there, intact, in
  order (each key's messages are a prefix of what was sent), and so are the derived channels
  (scene, log);
* SIGTERMed: the process finalises the file (summary section and footer) with a partial
  ``/summary`` whose counts are exactly the raw messages in the file;
* left alone with the whole run: its counts, and the raw channels' message counts in the file,
  equal what was sent on each key, nothing missed.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter, defaultdict
from pathlib import Path

import pytest
from mcap.reader import make_reader
from support import read_log_strict

from ground_station import wire_json
from ground_station.mcap_log import TolerantReadResult, read_messages_tolerant
from soundseek.core import wire
from soundseek.core.bus import ALIVE
from soundseek.core.params import Scenario
from soundseek.runtime.transport.zconfig import free_tcp_endpoint, make_config
from soundseek.runtime.transport.zenoh_bus import ZenohBus

REPO = Path(__file__).resolve().parents[1]
RUN = "crash"
RATE = 5000.0  # messages per second from the feeder
KILL_AFTER = 3.0  # seconds of feeding before the signal
#: the documented bound (docs/design.md, docs/performance.md): a SIGKILLed ground station loses
#: at most about 0.4 s of what it had received (a flush every 0.25 s from a thread that looks
#: every 0.125 s, and the fsync). Measured at 5,000 messages/s: 0.09-0.23 s
LOSS_BOUND_S = 0.4
#: the default run's bound: 1 s, so that a busy machine, where the station receives late,
#: does not fail it; the slow test holds the station to LOSS_BOUND_S
SAFE_S = 1.0


@pytest.fixture(scope="module")
def run_messages(captured):
    s = Scenario().replace(multi__duration=40.0)
    msgs, summary = captured(s, RUN)
    return s, msgs, summary


class GroundStationProcess:
    def __init__(self, tmp: Path, s: Scenario) -> None:
        self.out = tmp / "gs"
        scen = tmp / "scenario.json"
        scen.write_text(json.dumps(s.to_dict()))
        self.endpoint = free_tcp_endpoint()
        self.logfile = open(tmp / "gs.log", "wb")
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "soundseek",
                "ground-station",
                "--scenario-file",
                str(scen),
                "--run",
                RUN,
                "--mode",
                "peer",
                "--listen",
                self.endpoint,
                "--out",
                str(self.out),
                "--log",
                "full",  # every raw message kept: what is lost is the crash's doing alone
            ],
            cwd=str(REPO),
            stdout=self.logfile,
            stderr=subprocess.STDOUT,
        )
        self.bus = ZenohBus(make_config("peer", connect=[self.endpoint]))
        self.bus.watch_alive(wire.prefix(RUN) + "/alive/gs/**")
        deadline = time.monotonic() + 60
        while True:  # its token is declared after its subscriptions: then it hears us
            d = self.bus.recv(0.5)
            if d is not None and d.kind == ALIVE and d.key.endswith(f"/{self.proc.pid}"):
                break
            assert self.proc.poll() is None, self.log_text()
            assert time.monotonic() < deadline, "the ground station did not come up"

    def log_text(self) -> str:
        self.logfile.flush()
        return (self.out.parent / "gs.log").read_text(errors="replace")

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(30)
        self.bus.close()
        self.logfile.close()


class Feeder(threading.Thread):
    """Publishes messages at RATE per second; ``history`` holds (monotonic time, count sent)."""

    def __init__(self, bus, msgs) -> None:
        super().__init__(daemon=True)
        self.bus, self.msgs = bus, msgs
        self.history = [(time.monotonic(), 0)]
        self.stop = threading.Event()

    def run(self) -> None:
        t0 = time.monotonic()
        for n, (key, payload) in enumerate(self.msgs, 1):
            if self.stop.is_set():
                return
            self.bus.publish(key, payload)
            if n % 50 == 0:
                now = time.monotonic()
                self.history.append((now, n))
                ahead = t0 + n / RATE - now
                if ahead > 0:
                    time.sleep(ahead)

    def sent_by(self, when: float) -> int:
        return max((n for t, n in self.history if t <= when), default=0)

    def sent_at(self, n: int) -> float:
        """The wall time by which the first ``n`` messages had been sent (to 50 messages)."""
        return min(t for t, k in self.history if k >= n)


def _feed_then_signal(tmp_path, run_messages, sig, bound_s=SAFE_S):
    s, msgs, _summary = run_messages
    body = [m for m in msgs if wire.kind_of_key(RUN, m[0])[0] not in ("world_end", "final")]
    gs = GroundStationProcess(tmp_path, s)
    try:
        feeder = Feeder(gs.bus, body)
        feeder.start()
        while feeder.history[-1][1] < KILL_AFTER * RATE:
            assert feeder.is_alive() and gs.proc.poll() is None, gs.log_text()
            time.sleep(0.01)
        t_signal = time.monotonic()
        os.kill(gs.proc.pid, sig)
        if sig == signal.SIGTERM:
            rc = gs.proc.wait(30)
        else:
            rc = gs.proc.wait(10)
        feeder.stop.set()
        feeder.join(10)
        safe = feeder.sent_by(t_signal - bound_s)
        sent = feeder.sent_by(t_signal)
        return body, safe, sent, rc, gs.out / "run.mcap", gs.log_text(), feeder, t_signal
    finally:
        gs.close()


def _recovered(path):
    res = TolerantReadResult()
    raw, derived = defaultdict(list), defaultdict(list)
    for schema, ch, m in read_messages_tolerant(path, result=res):
        kind = wire_json.kind_of_schema(schema.name) if schema is not None else None
        if kind is None:
            derived[ch.topic].append(m)
        else:  # a wire channel (JSON): as the bytes that came
            m.data = wire.pack(wire_json.to_struct(kind, m.data))
            raw[ch.topic].append(m)
    return res, raw, derived


def _check_prefixes(body, raw, safe):
    """Each key's recovered messages are the first ones sent on it, intact; everything among the
    first ``safe`` messages sent is there."""
    sent_by_topic = defaultdict(list)
    for key, payload in body:
        sent_by_topic["/" + key[len(wire.prefix(RUN)) + 1 :]].append(payload)
    need = Counter("/" + k[len(wire.prefix(RUN)) + 1 :] for k, _ in body[:safe])
    for topic, got in raw.items():
        assert [m.data for m in got] == sent_by_topic[topic][: len(got)], topic
    for topic, n in need.items():
        assert len(raw.get(topic, [])) >= n, (topic, len(raw.get(topic, [])), n)
    return sum(len(v) for v in raw.values())


def _sigkill(tmp_path, run_messages, bound_s):
    """Feed, SIGKILL, recover: every raw message sent up to ``bound_s`` before the kill is in the
    file (each key's a prefix of what was sent on it, intact), and the seconds of feed lost
    (kill time - when the last recovered one was sent) are at most ``bound_s``."""
    out = _feed_then_signal(tmp_path, run_messages, signal.SIGKILL, bound_s)
    body, safe, sent, rc, path, log, feeder, t_signal = out
    assert rc == -signal.SIGKILL, log
    res, raw, derived = _recovered(path)
    assert not res.complete and res.error is None
    got = _check_prefixes(body, raw, safe)  # raw channels only: the derived ones are apart
    assert safe >= (KILL_AFTER - bound_s) * RATE * 0.9  # the feed kept its rate
    assert safe <= got <= sent
    lost_s = t_signal - feeder.sent_at(got) if got < sent else 0.0
    assert lost_s <= bound_s, (
        f"SIGKILL: {sent} raw messages sent before the kill, {got} recovered: the last "
        f"{lost_s:.2f} s of the feed lost; file {res.file_bytes} bytes, {res.valid_bytes} readable"
    )
    return body, safe, derived


@pytest.mark.slow
@pytest.mark.parametrize("attempt", range(3))
def test_sigkill_loses_at_most_the_documented_bound(tmp_path, run_messages, attempt):
    """The documented 0.4 s, three kills. A wall-clock bound, hence slow (not in the default
    run): on a machine loaded far past its cores the station receives late, and what it had not
    received yet counts as lost here."""
    _sigkill(tmp_path, run_messages, LOSS_BOUND_S)


@pytest.mark.slow
def test_sigkill_loses_at_most_the_unflushed_tail(tmp_path, run_messages):
    body, safe, derived = _sigkill(tmp_path, run_messages, SAFE_S)
    # the derived channels were flushed with the raw ones
    t_safe = wire.decode(body[safe - 1][1]).t
    scenes = derived["/scene"]
    assert scenes and scenes[-1].log_time >= round((t_safe - 0.1) * 1e9)
    assert derived["/tf"] and derived["/log"] and derived["/plot/messages"]
    for m in scenes + derived["/log"]:
        json.loads(m.data)


@pytest.mark.slow
def test_sigterm_finalises_the_log_with_a_partial_summary(tmp_path, run_messages):
    body, safe, _sent, rc, path, log, *_ = _feed_then_signal(tmp_path, run_messages, signal.SIGTERM)
    assert rc == 1, log  # interrupted before the run ended
    res, raw, derived = _recovered(path)
    assert res.complete and res.error is None
    got = _check_prefixes(body, raw, safe)
    # a finished file, read by mcap's strict readers: every record up to the closing magic, the
    # summary section and its statistics (a torn or unfinished file raises here), and the same
    # messages as the tolerant reader's
    summary, by_topic = read_log_strict(path)
    as_written = defaultdict(list)  # the tolerant reader's messages as the file holds them
    for _schema, ch, m in read_messages_tolerant(path, result=TolerantReadResult()):
        as_written[ch.topic].append(m.data)
    assert {t: [m.data for m in ms] for t, ms in by_topic.items()} == dict(as_written)
    assert set(as_written) == set(raw) | set(derived)
    assert summary.statistics.message_count == got + sum(len(v) for v in derived.values())
    (partial,) = [json.loads(m.data) for m in derived["/summary"]]
    assert partial["interrupted"] is True and partial["incomplete"] is True
    assert partial["messages_total"] == {"received": got, "missed": 0, "rejected": 0}
    assert {"/" + k: v["received"] for k, v in partial["messages"].items()} == {
        t: len(v) for t, v in raw.items()
    }
    last = json.loads(derived["/log"][-1].data)["message"]
    assert last.startswith("log closed before the run ended")


def test_a_whole_run_is_counted_exactly(tmp_path, run_messages):
    s, msgs, summary = run_messages
    # the first 12,000 messages, then the world's snapshots (the station follows the world's
    # clock through them: it refuses an end far ahead of anything it heard), its end, the finals
    msgs = list(msgs[:12000]) + [
        m
        for m in msgs[12000:]
        if wire.kind_of_key(RUN, m[0])[0] in ("world_state", "world_end", "final")
    ]
    gs = GroundStationProcess(tmp_path, s)
    try:
        for key, payload in msgs:
            gs.bus.publish(key, payload)
        assert gs.proc.wait(60) == 0, gs.log_text()
    finally:
        gs.close()
    got = json.loads((gs.out / "summary.json").read_text())
    want = Counter(k[len(wire.prefix(RUN)) + 1 :] for k, _ in msgs)
    assert {k: v["received"] for k, v in got["messages"].items()} == dict(want)
    assert got["messages_total"] == {"received": len(msgs), "missed": 0, "rejected": 0}
    with open(gs.out / "run.mcap", "rb") as f:
        stats = make_reader(f).get_summary().statistics
    with open(gs.out / "run.mcap", "rb") as f:
        log_summary = make_reader(f).get_summary()
    channels, schemas = log_summary.channels, log_summary.schemas
    raw = Counter()
    for cid, n in stats.channel_message_counts.items():
        schema = schemas.get(channels[cid].schema_id)
        if wire_json.kind_of_schema(schema.name) is not None:  # the wire channels, not the derived
            raw[channels[cid].topic[1:]] += n
    assert raw == want

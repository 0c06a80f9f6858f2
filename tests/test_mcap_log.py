"""Tests for ground_station.mcap_log: what McapLog writes is what mcap's readers read back.

Covers channel/schema registration, per-topic counts against the file's
statistics, metadata, attachments, log times and sequence numbers, compression choices,
flush durability, tolerant reading of files truncated at every byte, and a
real crash: a subprocess logging continuously is SIGKILLed and the messages it
had flushed are recovered intact and in order.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import struct
import subprocess
import sys
import textwrap
import time
from collections import Counter
from pathlib import Path

import pytest
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.writer import Writer

from ground_station.mcap_log import (
    McapLog,
    TolerantReadResult,
    available_compressions,
    bytes_log,
    default_compression,
    iter_records_tolerant,
    read_messages_tolerant,
    recover,
)

REPO = Path(__file__).resolve().parents[1]


def _read_all(path):
    with open(path, "rb") as f:
        r = make_reader(f, validate_crcs=True)
        summary = r.get_summary()
        msgs = [
            (c.topic, m.log_time, m.publish_time, m.sequence, m.data, s)
            for s, c, m in r.iter_messages(log_time_order=False)
        ]
        md = {m.name: m.metadata for m in r.iter_metadata()}
        att = [
            (a.name, a.media_type, a.data, a.log_time, a.create_time) for a in r.iter_attachments()
        ]
        header = r.get_header()
    return summary, msgs, md, att, header


def _populate(log: McapLog) -> list[tuple[str, int, bytes]]:
    schema = json.dumps({"type": "object", "properties": {"v": {"type": "number"}}}).encode()
    log.channel(
        "/a",
        message_encoding="json",
        schema_name="pkg.V",
        schema_encoding="jsonschema",
        schema_data=schema,
    )
    log.channel(
        "/b",
        message_encoding="json",
        schema_name="pkg.V",
        schema_encoding="jsonschema",
        schema_data=schema,
    )
    log.channel("/raw", message_encoding="msgpack", metadata={"robot": "r1"})
    written = []
    for i in range(250):
        t = 1_000_000 * i
        log.write_json("/a", t, {"v": i})
        written.append(("/a", t, b'{"v":%d}' % i))
        if i % 2 == 0:
            log.write_json("/b", t + 1, {"v": -i})
            written.append(("/b", t + 1, b'{"v":%d}' % -i))
        if i % 5 == 0:
            data = bytes([i % 256]) * 7
            log.write("/raw", t + 2, data)
            written.append(("/raw", t + 2, data))
    return written


def test_roundtrip_channels_schemas_counts_metadata_attachments(tmp_path):
    path = tmp_path / "run.mcap"
    with McapLog(path, chunk_size=4096) as log:
        written = _populate(log)
        log.metadata("run", {"seed": "7", "scenario": "two-sources"})
        log.attachment(
            "config.toml", "application/toml", b"[world]\nn = 3\n", log_time_ns=5, create_time_ns=9
        )
        counts = log.counts()
    assert log.closed
    summary, msgs, md, att, header = _read_all(path)

    assert counts == {"/a": 250, "/b": 125, "/raw": 50}
    # channels and the shared schema (registered once by name); the schemaless channel refers to
    # the empty schema ("no schema available")
    topics = {c.topic: c for c in summary.channels.values()}
    assert set(topics) == {"/a", "/b", "/raw"}
    schemas = {s.name: s for s in summary.schemas.values()}
    assert set(schemas) == {"pkg.V", ""}
    schema, empty = schemas["pkg.V"], schemas[""]
    assert schema.encoding == "jsonschema" and empty.encoding == "" and empty.data == b""
    assert topics["/a"].schema_id == topics["/b"].schema_id == schema.id
    assert topics["/raw"].schema_id == empty.id and topics["/raw"].message_encoding == "msgpack"
    assert topics["/raw"].metadata == {"robot": "r1"}
    # statistics agree with counts()
    st = summary.statistics
    assert st.message_count == sum(counts.values()) == len(written)
    assert {
        summary.channels[cid].topic: n for cid, n in st.channel_message_counts.items()
    } == counts
    assert st.message_start_time == 0 and st.message_end_time == max(lt for _, lt, _ in written)
    assert st.chunk_count > 1  # small chunk_size forced several chunks
    assert all(ci.compression == default_compression() for ci in summary.chunk_indexes)
    # messages: same set, same per-topic order, times preserved, sequences per topic from 1
    assert sorted((t, lt, d) for t, lt, _, _, d, _ in msgs) == sorted(written)
    for topic in counts:
        seq = [(lt, s) for t, lt, _, s, _, _ in msgs if t == topic]
        assert [s for _, s in seq] == list(range(1, counts[topic] + 1))
        assert [lt for lt, _ in seq] == sorted(lt for lt, _ in seq)
    assert all(pt == lt for t, lt, pt, _, _, _ in msgs)  # the publish time is the log time
    assert md == {"run": {"seed": "7", "scenario": "two-sources"}}
    assert att == [("config.toml", "application/toml", b"[world]\nn = 3\n", 5, 9)]
    assert header.library.startswith("foxglove-sdk")
    # time-ordered iteration through the index works too
    with open(path, "rb") as f:
        lts = [m.log_time for _, _, m in make_reader(f).iter_messages()]
    assert lts == sorted(lts) and len(lts) == len(written)


def test_messages_go_through_the_sdks_bytes_call(tmp_path):
    """The log hands each message's bytes to the SDK's ``BaseChannel.log`` (the pinned SDK has
    it), not through ``Channel.log``'s checks of what it was given (issue 25's rate); a channel
    without it falls back to ``Channel.log``, and both write the same message."""
    import foxglove

    class Plain:  # a channel as an SDK without BaseChannel would give it
        def __init__(self):
            self.got = []

        def log(self, data, *, log_time=None):
            self.got.append((data, log_time))

    ctx = foxglove.Context()
    ch = foxglove.Channel("/x", message_encoding="json", context=ctx)
    assert bytes_log(ch) == ch.base.log
    plain = Plain()
    bytes_log(plain)(b"{}", 7)
    assert plain.got == [(b"{}", 7)]
    path = tmp_path / "run.mcap"
    with McapLog(path) as log:
        log.channel("/a", message_encoding="json")
        log.write("/a", 5, b'{"v":1}')
    _summary, msgs, *_ = _read_all(path)
    assert [(topic, t, data) for topic, t, _pub, _seq, data, _s in msgs] == [("/a", 5, b'{"v":1}')]


def test_registration_rules_and_errors(tmp_path):
    log = McapLog(tmp_path / "x.mcap")
    log.channel("/t", message_encoding="json")
    log.channel("/t", message_encoding="json")  # the same again: nothing new
    assert log.topics() == ["/t"]
    with pytest.raises(ValueError):
        log.channel("/t", message_encoding="cbor")
    log.channel(
        "/s",
        message_encoding="json",
        schema_name="S",
        schema_encoding="jsonschema",
        schema_data=b"{}",
    )
    with pytest.raises(ValueError):  # same schema name, different data
        log.channel(
            "/s2",
            message_encoding="json",
            schema_name="S",
            schema_encoding="jsonschema",
            schema_data=b'{"type":"object"}',
        )
    with pytest.raises(ValueError):
        log.channel("/s3", message_encoding="json", schema_data=b"{}")  # data without a name
    with pytest.raises(KeyError):
        log.write("/nope", 0, b"")  # nothing is created implicitly
    with pytest.raises(KeyError):
        log.write_json("/nope", 0, {})
    assert "/nope" not in log.counts()
    with pytest.raises(ValueError):
        log.write("/t", -1, b"{}")
    with pytest.raises(TypeError):
        log.write("/t", 0, "not bytes")
    with pytest.raises(ValueError):
        log.write_json("/t", 0, {"x": float("nan")})
    with pytest.raises(TypeError):
        log.metadata("m", {"k": 1})
    with pytest.raises(ValueError):
        McapLog(tmp_path / "y.mcap", compression="brotli")
    log.write("/t", 0, b"{}")
    log.close()
    log.close()  # idempotent
    with pytest.raises(ValueError):
        log.write("/t", 1, b"{}")
    log.flush()  # harmless after close
    summary, msgs, *_ = _read_all(tmp_path / "x.mcap")
    assert summary.statistics.message_count == 1 and len(msgs) == 1


def test_numpy_values_in_write_json(tmp_path):
    import numpy as np

    with McapLog(tmp_path / "n.mcap") as log:
        log.channel("/n", message_encoding="json")
        log.write_json("/n", 3, {"a": np.float32(0.5), "b": np.arange(3), "c": np.int64(4)})
    _, msgs, *_ = _read_all(tmp_path / "n.mcap")
    assert json.loads(msgs[0][4]) == {"a": 0.5, "b": [0, 1, 2], "c": 4}


@pytest.mark.parametrize("compression", available_compressions())
def test_each_available_compression_reads_back(tmp_path, compression):
    path = tmp_path / f"{compression}.mcap"
    with McapLog(path, compression=compression, chunk_size=2048) as log:
        written = _populate(log)
    summary, msgs, *_ = _read_all(path)
    expect = "" if compression == "none" else compression
    assert {ci.compression for ci in summary.chunk_indexes} == {expect}
    assert len(msgs) == len(written)


def test_default_compression_is_zstd():
    assert default_compression() == "zstd"
    assert available_compressions() == ["zstd", "lz4", "none"]


def test_flush_makes_open_chunk_readable(tmp_path):
    path = tmp_path / "open.mcap"
    log = McapLog(path, flush_interval_s=None, chunk_size=1 << 20)
    log.channel("/a", message_encoding="json")
    for i in range(100):
        log.write_json("/a", i, {"i": i})
    snap = tmp_path / "before_flush.mcap"
    shutil.copyfile(path, snap)
    # without a flush the open chunk is only in memory
    assert list(read_messages_tolerant(snap)) == []
    log.flush()
    assert log.durable_count == 100
    shutil.copyfile(path, snap)
    res = TolerantReadResult()
    got = [json.loads(m.data)["i"] for _, _, m in read_messages_tolerant(snap, result=res)]
    assert got == list(range(100))
    assert not res.complete and res.error is None and res.valid_bytes == res.file_bytes
    # the stock seeking reader cannot open an unfinished file
    with open(snap, "rb") as f, pytest.raises(McapError):
        list(make_reader(f).iter_messages())
    log.write_json("/a", 100, {"i": 100})
    log.close()
    assert log.durable_count == 101
    res = TolerantReadResult()
    assert len(list(read_messages_tolerant(path, result=res))) == 101
    assert res.complete


class FakeClock:
    """A wall clock the test moves by hand (McapLog's ``clock``)."""

    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_automatic_flush_on_write_after_interval(tmp_path):
    path = tmp_path / "auto.mcap"
    clock = FakeClock()
    log = McapLog(path, flush_interval_s=0.5, chunk_size=1 << 20, clock=clock)
    log.channel("/a", message_encoding="json")
    log.write_json("/a", 0, {"i": 0})
    clock.now += 0.25
    log.write_json("/a", 1, {"i": 1})
    assert log.durable_count == 0  # interval not yet elapsed
    clock.now += 0.25
    log.write_json("/a", 2, {"i": 2})  # this write triggers the flush
    assert log.durable_count == 3
    assert len(list(read_messages_tolerant(path))) == 3
    log.write_json("/a", 3, {"i": 3})
    clock.now += 0.25
    assert log.maybe_flush() is False and log.durable_count == 3
    clock.now += 0.25
    assert log.maybe_flush() is True and log.durable_count == 4
    assert log.maybe_flush() is False  # nothing new, the interval restarts
    log.close()


def test_background_flush_leaves_writes_a_fallback_at_twice_the_interval(tmp_path):
    clock = FakeClock()
    log = McapLog(tmp_path / "bg.mcap", flush_interval_s=0.5, background_flush=True, clock=clock)
    log.channel("/a", message_encoding="json")
    log.write_json("/a", 0, {"i": 0})
    clock.now += 0.75
    log.write_json("/a", 1, {"i": 1})
    assert log.durable_count == 0  # the timer's job up to twice the interval
    clock.now += 0.25
    log.write_json("/a", 2, {"i": 2})
    assert log.durable_count == 3
    log.close()


def test_flush_interval_zero_flushes_every_write(tmp_path):
    with McapLog(tmp_path / "z.mcap", flush_interval_s=0) as log:
        log.channel("/a", message_encoding="json")
        for i in range(5):
            log.write_json("/a", i, {"i": i})
            assert log.durable_count == i + 1
    summary, *_ = _read_all(tmp_path / "z.mcap")
    assert summary.statistics.chunk_count == 5


def test_truncation_at_every_byte_yields_a_clean_prefix(tmp_path):
    path = tmp_path / "full.mcap"
    log = McapLog(path, flush_interval_s=None)
    log.channel(
        "/a",
        message_encoding="json",
        schema_name="S",
        schema_encoding="jsonschema",
        schema_data=b"{}",
    )
    n = 0
    for _batch in range(4):
        for _ in range(6):
            log.write_json("/a", n, {"i": n})
            n += 1
        log.flush()
    log.metadata("m", {"k": "v"})
    log.close()
    blob = path.read_bytes()
    cut_path = tmp_path / "cut.mcap"
    seen = set()
    for cut in range(8, len(blob) + 1):
        cut_path.write_bytes(blob[:cut])
        res = TolerantReadResult()
        got = [json.loads(m.data)["i"] for _, _, m in read_messages_tolerant(cut_path, result=res)]
        assert res.error is None
        assert got == list(range(len(got)))  # always an ordered, intact prefix
        assert len(got) % 6 == 0  # whole flushed chunks only
        assert res.valid_bytes <= cut
        seen.add(len(got))
    assert seen == {0, 6, 12, 18, 24}
    assert res.complete  # the untruncated file ends properly


def test_tolerant_reader_reports_corruption(tmp_path):
    path = tmp_path / "c.mcap"
    with McapLog(path, compression="none", flush_interval_s=None) as log:
        log.channel("/a", message_encoding="json")
        for i in range(10):
            log.write_json("/a", i, {"i": i})
    blob = bytearray(path.read_bytes())
    pos = blob.index(b'{"i":3}')
    blob[pos + 5] = ord("9")  # flip a byte inside the (uncompressed) chunk
    path.write_bytes(bytes(blob))
    res = TolerantReadResult()
    recs = list(iter_records_tolerant(path, result=res))
    assert not any(getattr(r, "data", b"") == b'{"i":9}' for r in recs)
    assert res.error is not None and "crc" in res.error.lower()


_CHILD = textwrap.dedent(
    """
    import sys, time
    from ground_station.mcap_log import McapLog
    log = McapLog(sys.argv[1], flush_interval_s=float(sys.argv[2]), chunk_size=1 << 20)
    log.channel("/tick", message_encoding="json")
    log.metadata("run", {"kind": "crash-test"})
    print("ready", flush=True)
    deadline = time.monotonic() + 300.0  # never outlive a broken parent
    i, last = 0, -1
    while time.monotonic() < deadline:
        log.write_json("/tick", 1_000_000 * i, {"i": i, "check": (i * 2654435761) % 4294967296})
        i += 1
        d = log.durable_count
        if d != last:
            print(f"durable {d} written {i}", flush=True)
            last = d
    """
)


@pytest.mark.parametrize("flush_interval_s", [0.02, 0.1])
def test_sigkill_loses_at_most_the_unflushed_tail(tmp_path, flush_interval_s):
    path = tmp_path / "crash.mcap"
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(path), str(flush_interval_s)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=str(REPO),
        env=env,
    )
    durable = 0
    target = 3000
    try:
        assert proc.stdout.readline().strip() == "ready"
        deadline = time.monotonic() + 240.0  # (a hang, not a speed: how fast is not the point)
        while durable < target:
            assert time.monotonic() < deadline, "child did not reach the target in time"
            line = proc.stdout.readline()
            assert line, f"child exited early with {proc.poll()}"
            _, d, _, _w = line.split()
            durable = int(d)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.wait(timeout=10)
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL

    res = TolerantReadResult()
    recs = list(read_messages_tolerant(path, result=res))
    assert not res.complete and res.error is None
    got = [json.loads(m.data) for _, _, m in recs]
    n = len(got)
    assert n >= durable >= target  # everything flushed before the kill survived
    assert [g["i"] for g in got] == list(range(n))  # ordered, no gaps
    assert all(g["check"] == (g["i"] * 2654435761) % 4294967296 for g in got)  # intact
    assert [m.log_time for _, _, m in recs] == [1_000_000 * i for i in range(n)]
    assert [m.sequence for _, _, m in recs] == list(range(1, n + 1))
    assert {c.topic for _, c, _ in recs} == {"/tick"}

    # the stream reader over the raw file stops with an error at the truncation point (mcap's
    # reader raises struct.error, not McapError, when the cut falls inside a record's 8-byte
    # length: where the kill lands is the machine's timing)
    with open(path, "rb") as f, pytest.raises((McapError, struct.error)):
        for _ in NonSeekingReader(f).iter_messages(log_time_order=False):
            pass

    # recover() turns the remains into a normal, indexed file
    fixed = tmp_path / "fixed.mcap"
    recover(path, fixed)
    summary, msgs, md, _, _ = _read_all(fixed)
    assert summary.statistics.message_count == n
    assert [lt for _, lt, *_ in msgs] == [1_000_000 * i for i in range(n)]
    assert md == {"run": {"kind": "crash-test"}}


def _reference(path, events) -> None:
    """``events`` written with mcap's public ``Writer`` the way foxglove-sdk's writer does: a
    channel with its first message, an empty schema for a schemaless channel, sequences per topic
    from 1, the publish time = the log time."""
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=16 * 1024)
        w.start(profile="soundseek")
        schemas, channels, seqs = {}, {}, Counter()
        for ev in events:
            if ev[0] == "msg":
                _, topic, lt, data, (enc, schema) = ev
                if topic not in channels:
                    key = schema or ("", "", b"")
                    if key not in schemas:
                        schemas[key] = w.register_schema(name=key[0], encoding=key[1], data=key[2])
                    channels[topic] = w.register_channel(topic, enc, schemas[key])
                seqs[topic] += 1
                w.add_message(channels[topic], lt, data, lt, seqs[topic])
            elif ev[0] == "metadata":
                w.add_metadata(ev[1], ev[2])
            elif ev[0] == "attachment":
                w.add_attachment(0, 5, ev[1], "application/json", ev[2])
        w.finish()


def _records(path) -> dict:
    """Everything mcap's reader finds in a finished file, ids resolved to names."""
    with open(path, "rb") as f:
        r = make_reader(f, validate_crcs=True)
        summary, header = r.get_summary(), r.get_header()
        msgs = [
            (c.topic, m.sequence, m.log_time, m.publish_time, m.data)
            for _s, c, m in r.iter_messages(log_time_order=False)
        ]
        in_time_order = [m.log_time for _s, _c, m in r.iter_messages()]
        md = [(m.name, m.metadata) for m in r.iter_metadata()]
        att = [
            (a.name, a.media_type, a.data, a.log_time, a.create_time) for a in r.iter_attachments()
        ]
    sch = {sid: (s.name, s.encoding, s.data) for sid, s in summary.schemas.items()}
    chans = {
        c.topic: (c.message_encoding, c.metadata, sch[c.schema_id])
        for c in summary.channels.values()
    }
    st = summary.statistics
    stats = (
        st.message_count,
        st.message_start_time,
        st.message_end_time,
        st.schema_count,
        st.channel_count,
        st.attachment_count,
        st.metadata_count,
        {summary.channels[cid].topic: n for cid, n in st.channel_message_counts.items()},
    )
    return {
        "profile": header.profile,
        "schemas": sorted(sch.values()),
        "channels": chans,
        "messages": msgs,
        "time_order": in_time_order,
        "metadata": md,
        "attachments": att,
        "statistics": stats,
    }


def test_the_file_reads_back_as_mcaps_own_writer_would_write_it(tmp_path):
    """McapLog (foxglove-sdk's writer) and mcap's public ``Writer`` given the same records give
    files that mcap's reader reads to the same schemas, channels, messages (topic, sequence, times,
    data, in file order), metadata, attachments and statistics."""
    rng = random.Random(3)
    kinds = {f"/t{i}": ("msgpack", None) for i in range(4)}
    kinds["/j"] = ("json", ("pkg.V", "jsonschema", b'{"type":"object"}'))
    kinds["/k"] = ("json", ("pkg.V", "jsonschema", b'{"type":"object"}'))
    kinds["/late"] = ("cbor", ("pkg.W", "x", b"w"))
    events = [
        ("msg", t, rng.randrange(10**12), rng.randbytes(rng.randrange(1, 3000)), kinds[t])
        for t in rng.choices(sorted(set(kinds) - {"/late"}), k=3000)
    ]
    events[1500] = ("msg", "/t0", 0, b"x", kinds["/t0"])  # a time 0 in the middle
    events.insert(1000, ("metadata", "run", {"seed": "7"}))
    events.insert(2000, ("attachment", "scenario.json", b"{}"))
    events += [("msg", "/late", 7, b"l", kinds["/late"]), ("metadata", "summary", {"ok": "1"})]
    path = tmp_path / "log.mcap"
    with McapLog(path, chunk_size=16 * 1024, flush_interval_s=None, profile="soundseek") as log:
        log.channel("/never", message_encoding="msgpack")  # no message: not in the file
        for i, ev in enumerate(events):
            if ev[0] == "msg":
                _, topic, lt, data, (enc, schema) = ev
                name, senc, sdata = schema or (None, None, b"")
                log.channel(
                    topic,
                    message_encoding=enc,
                    schema_name=name,
                    schema_encoding=senc,
                    schema_data=sdata,
                )
                (log.append if i % 3 else log.write)(topic, lt, data)
            elif ev[0] == "metadata":
                log.metadata(ev[1], ev[2])
            else:
                log.attachment(ev[1], "application/json", ev[2], log_time_ns=5)
            if i % 997 == 0:
                log.flush()
    _reference(tmp_path / "ref.mcap", events)
    got, want = _records(path), _records(tmp_path / "ref.mcap")
    assert got == want
    assert got["statistics"][0] == 3001 and got["time_order"] == sorted(got["time_order"])

"""Every channel of a run's log opens in Foxglove: JSON with a JSON Schema it reads.

Real in-memory runs (single- and multi-source) at each log level are read back with the `mcap`
library's reader; every channel must be ``json`` with a ``jsonschema`` schema that Foxglove's
schema reader takes (``tests/foxglove_jsonschema.py``, its rules rewritten in Python), and every
message must be valid against its schema (the `jsonschema` library, draft 2020-12). The wire
channels must give back the exact bytes that came (``wire.pack`` of the JSON read back), and the
bytes that are not that (rejected messages, a non-canonical encoding) are kept on their own
channels, readable too.
"""

from __future__ import annotations

import base64
import json
import math
from pathlib import Path

import jsonschema
import msgpack
import pytest
from foxglove_jsonschema import Unsupported, datatypes
from mcap.reader import make_reader

from ground_station import foxglove as fg
from ground_station import log_levels, wire_json
from ground_station.node import GroundStation
from ground_station.recorder import (
    PLOT_SCHEMAS,
    REJECTED,
    REJECTED_KEPT,
    VERBATIM,
    Recorder,
    RecorderOptions,
)
from soundseek.core import wire
from soundseek.core.params import paper_multi, paper_single
from soundseek.runtime.engines import memory

RUN = "local"


def multi_scenario():
    return paper_multi(2, seed=5).replace(
        multi__duration=12.0,
        multi__targets=((27.0, 26.0), (-20.0, 10.0)),
        physics__control_period_ms=100,
    )


def single_scenario():
    return paper_single(0.01, 100.0, seed=3, time_limit=3.0).replace(
        physics__control_period_ms=10, single__target=(1.5, 2.0)
    )


class Tap(Recorder):
    """The recorder, keeping every payload it was given (to compare with what the log holds)."""

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.payloads: dict = {}

    def record(self, key, payload, msg) -> None:
        self.payloads.setdefault(self._topic(key), []).append(bytes(payload))
        super().record(key, payload, msg)


def read(path) -> dict:
    """topic -> (schema, channel, [message data, ...]) through the mcap library's indexed reader."""
    out: dict = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f, validate_crcs=True).iter_messages():
            out.setdefault(channel.topic, (schema, channel, []))[2].append(bytes(message.data))
    return out


@pytest.fixture(scope="module", params=["single", "multi"])
def runs(request, tmp_path_factory):
    s = single_scenario() if request.param == "single" else multi_scenario()
    out = {}
    for level in log_levels.LEVELS:
        path = tmp_path_factory.mktemp(f"{request.param}-{level}") / "run.mcap"
        rec = Tap(path, s, RUN, RecorderOptions(level=level))
        summary = memory.run_memory(s, run=RUN, recorder=rec)
        out[level] = (summary, rec.payloads, read(path))
    return request.param, out


def test_every_schema_is_one_foxglove_reads():
    names = {}
    for kind in wire.SCHEMAS:
        names[wire_json.schema_name(kind)] = wire_json.SCHEMAS[kind]
    for name in (fg.SCENE_UPDATE, fg.FRAME_TRANSFORMS, fg.LOG):
        names[name] = json.loads(fg.schema_bytes(name))
    names.update(PLOT_SCHEMAS)
    names[wire_json.VERBATIM_SCHEMA["title"]] = wire_json.VERBATIM_SCHEMA
    for name, schema in names.items():
        jsonschema.Draft202012Validator.check_schema(schema)
        datatypes(schema, name)  # raises Unsupported as Foxglove would
    # the numbers worth plotting are typed fields (Foxglove offers them in the Plot panel)
    status = dict((f, t) for f, t, _ in datatypes(wire_json.SCHEMAS["status"], "s")["s"])
    assert {k: status[k] for k in ("mode", "P", "K", "mu_s", "mu_theta", "t")} == dict.fromkeys(
        ("mode", "P", "K", "mu_s", "mu_theta", "t"), "float64"
    )
    cmd = {f: (t, arr) for f, t, arr in datatypes(wire_json.SCHEMAS["cmd"], "c")["c"]}
    assert cmd["u"] == ("float64", True) and cmd["mode"] == ("float64", False)
    agent = {f for f, _t, _a in datatypes(PLOT_SCHEMAS["soundseek.AgentPlot"], "a")["a"]}
    assert {"P", "K", "mu_s", "speed"} <= agent


def test_the_reader_port_refuses_what_foxglove_refuses():
    for bad in (
        {"type": ["number", "null"]},  # the /plot/agent P of before
        {"anyOf": [{"type": "integer"}, {"enum": ["world"]}]},  # msgspec's sender
        {"type": "array", "items": {"type": "array", "items": {"type": "number"}}},  # rows
        {"type": "array", "prefixItems": [{"type": "number"}], "items": False},  # a tuple
        {"enum": ["a", "b"]},  # a Literal without a type
    ):
        with pytest.raises(Unsupported):
            datatypes({"type": "object", "properties": {"x": bad}}, "T")


@pytest.mark.slow
def test_every_message_of_every_channel_is_valid_at_every_level(runs):
    kind, out = runs
    for level, (summary, _payloads, log) in out.items():
        topics = set(log)
        assert "/world/state" in topics and "/world/end" in topics, level
        assert any(t.endswith("/status") for t in topics) and any(
            t.endswith("/final") for t in topics
        )
        if level != "light":
            assert any(t.endswith("/cmd") for t in topics)
        if level == "full":
            assert any(t.startswith("/world/sense/") for t in topics)
        validators = {}
        for topic, (schema, channel, datas) in log.items():
            assert channel.message_encoding == "json", topic
            assert schema is not None and schema.encoding == "jsonschema", topic
            doc = json.loads(schema.data)
            datatypes(doc, schema.name)
            v = validators.get(schema.name)
            if v is None:
                v = validators[schema.name] = jsonschema.Draft202012Validator(doc)
            for data in datas:
                error = jsonschema.exceptions.best_match(v.iter_errors(json.loads(data)))
                assert error is None, f"{level} {topic}: {error.message}"
        assert summary["messages_total"]["rejected"] == 0


def test_the_wire_channels_give_back_the_bytes_that_came(runs):
    _kind, out = runs
    for level, (_summary, payloads, log) in out.items():
        for topic, sent in payloads.items():
            if topic not in log:  # left out at this level
                assert level != "full"
                continue
            schema, _ch, datas = log[topic]
            kind = wire_json.kind_of_schema(schema.name)
            assert kind is not None, topic
            back = [wire.pack(wire_json.to_struct(kind, d)) for d in datas]
            assert back == sent, f"{level} {topic}"
        # every message the nodes sent here is canonical: nothing kept verbatim
        assert VERBATIM not in log


def test_an_infinite_step_variance_is_a_gap_not_a_null():
    msg = wire.decode(
        wire.encode(
            "status",
            1,
            3,
            0.5,
            tick=5,
            mode=0.0,
            mu_s=0.0,
            P=math.inf,
            K=0.0,
            mu_theta=0.0,
            switches=0,
            role="explorer",
            detections=0,
            p=(1.0, 2.0),
        )
    )
    data = wire_json.encode(msg)
    doc = json.loads(data)
    assert "P" not in doc and doc["p"] == [1.0, 2.0] and doc["sender"] == 1
    jsonschema.validate(doc, wire_json.SCHEMAS["status"])
    assert wire_json.to_struct("status", data) == msg
    fin = wire.decode(wire.encode("final", 2, 1, 1.0, tick=9, state=[1.0, math.inf, -2.5]))
    doc = json.loads(wire_json.encode(fin))
    assert doc["state"] == [1.0, None, -2.5]
    jsonschema.validate(doc, wire_json.SCHEMAS["final"])
    assert wire_json.to_struct("final", wire_json.encode(fin)) == fin


def _station(path, level):
    s = multi_scenario()
    rec = Recorder(path, s, RUN, RecorderOptions(level=level))
    return GroundStation(s, RUN, recorder=rec), rec


def test_rejected_messages_keep_their_bytes(tmp_path):
    gs, rec = _station(tmp_path / "run.mcap", log_levels.LIGHT)
    key = wire.key_cmd(RUN, 1)
    forged = wire.encode("cmd", 0, 1, 0.0, tick=0, u=(0.0, 0.0), mode=0.0, map_seq=0)
    garbage = [b"\xc1not msgpack", forged] + [bytes([i % 256]) * 3 for i in range(REJECTED_KEPT)]
    for payload in garbage:
        gs.handle_raw(key, payload)
    rec.close()
    log = read(tmp_path / "run.mcap")
    schema, _ch, datas = log[REJECTED]
    v = jsonschema.Draft202012Validator(json.loads(schema.data))
    rows = [json.loads(d) for d in datas]
    for row in rows:
        v.validate(row)
    assert len(rows) == REJECTED_KEPT  # the rest only counted
    assert [base64.b64decode(r["payload"]) for r in rows[:2]] == garbage[:2]
    assert rows[1]["topic"] == "/agent/1/cmd" and "sender 0" in rows[1]["reason"]
    assert rows[0]["size"] == rows[0]["kept"] == len(garbage[0])
    assert "/agent/1/cmd" not in log  # a rejected message is not on its wire channel


def test_a_non_canonical_encoding_is_kept_verbatim_at_full(tmp_path):
    key = wire.key_world_state(RUN)
    doc = {
        "v": 1,
        "kind": "world_state",
        "sender": "world",
        "seq": 1,
        "t": 0,  # int t
        "tick": 0,
        "pos": [[0, 0]] * 4,
        "vel": [[0.0, 0.0]] * 4,
        "modes": [0.0, None, 1.0, 0.0],
        "sources": [[27.0, 26.0], [-20.0, 10.0]],
        "silent": [],
    }
    payload = msgpack.packb(doc)
    for level, kept in ((log_levels.FULL, True), (log_levels.STANDARD, False)):
        path = tmp_path / level / "run.mcap"
        gs, rec = _station(path, level)
        gs.handle_raw(key, payload)
        rec.close()
        log = read(path)
        row = json.loads(log["/world/state"][2][0])
        assert (
            row["t"] == 0.0 and row["pos"] == [[0.0, 0.0]] * 4 and row["modes"][:2] == [0.0, None]
        )
        assert (VERBATIM in log) == kept
        if kept:
            (v,) = [json.loads(d) for d in log[VERBATIM][2]]
            assert base64.b64decode(v["payload"]) == payload and v["topic"] == "/world/state"


def test_the_channel_reference_is_current():
    """docs/channels.md is what ``python -m ground_station.wire_json`` renders."""
    doc = (Path(__file__).resolve().parents[1] / "docs" / "channels.md").read_text()
    assert doc == wire_json.reference()
    for kind in wire_json.SCHEMAS:
        if kind != "fstate":  # a query reply, never logged
            assert f"`{wire_json.schema_name(kind)}`" in doc

"""The run log (ground_station.recorder): what Foxglove will find in run.mcap, read back with mcap.

Real runs through the in-memory engine: a multi-source run in which agent 0 detects a source
(a new explored area at ~63 s, its growth at ~131 s) and a short single-source run. Checked:
raw channels and their counts against what the ground station received, derived channels and
their schemas, every ``foxglove.*`` message against its JSON Schema, the scene's content against
the world's messages, /log lines, plot rows, the summary, metadata and attachment. Then the
pieces: rate-limited logging of rejected and lost messages, the partial summary of an
interrupted log, sequence counting, the contract's verdicts on real and mutated messages against
unpacking and converting them.
"""

from __future__ import annotations

import json
import math
import random
from collections import Counter, defaultdict

import jsonschema
import msgpack
import numpy as np
import pytest
from mcap.reader import make_reader
from support import as_doc, unpacked_verdict  # noqa: E402  (helper module beside this file)

from ground_station import foxglove as fg
from ground_station import wire_json
from ground_station.mcap_log import read_messages_tolerant
from ground_station.node import GroundStation, KeyCounts, MessageCounts
from ground_station.recorder import PLOT_SCHEMAS, Recorder, RecorderOptions
from ground_station.scene import MODE_COLOR, mode_name
from soundseek.core import wire
from soundseek.core.params import paper_multi, paper_single
from soundseek.runtime.engines import memory

V = jsonschema.Draft202012Validator
RUN = "local"


def multi_scenario():
    return paper_multi(2, seed=5).replace(
        multi__duration=150.0,
        multi__targets=((27.0, 26.0), (-20.0, 10.0)),
        physics__control_period_ms=100,  # (fewer messages to read back; the same kinds)
    )


def single_scenario():
    return paper_single(0.01, 100.0, seed=3, time_limit=15.0).replace(
        physics__control_period_ms=10, single__target=(1.5, 2.0)
    )


def read_log(path) -> dict:
    with open(path, "rb") as f:
        r = make_reader(f, validate_crcs=True)
        summary = r.get_summary()
        msgs = defaultdict(list)
        channels, schemas = {}, {}
        for schema, ch, m in r.iter_messages(log_time_order=False):
            msgs[ch.topic].append(m)
        for cid, ch in summary.channels.items():
            channels[ch.topic] = ch
            schemas[ch.topic] = summary.schemas.get(ch.schema_id)
        md = {m.name: m.metadata for m in r.iter_metadata()}
        att = {a.name: a for a in r.iter_attachments()}
    return {
        "summary": summary,
        "msgs": msgs,
        "channels": channels,
        "schemas": schemas,
        "metadata": md,
        "attachments": att,
    }


def json_rows(log, topic):
    return [(m.log_time, json.loads(m.data)) for m in log["msgs"][topic]]


def _run_logged(s, path, run=RUN) -> dict:
    """An in-memory run whose ground station writes ``path`` (its counts shown in the log)."""
    counts = MessageCounts()
    return memory.run_memory(
        s, run=run, recorder=Recorder(path, s, run, counts=counts), counts=counts
    )


@pytest.fixture(scope="module")
def multi(tmp_path_factory):
    s = multi_scenario()
    path = tmp_path_factory.mktemp("multi") / "run.mcap"
    summary = _run_logged(s, path)
    assert summary["detections"], "the scenario was meant to produce detections"
    return s, summary, read_log(path)


@pytest.fixture(scope="module")
def single(tmp_path_factory):
    s = single_scenario()
    path = tmp_path_factory.mktemp("single") / "run.mcap"
    summary = _run_logged(s, path)
    return s, summary, read_log(path)


def logged(data: bytes, kind: str):
    """A wire message as the log keeps it (JSON, ``ground_station.wire_json``), decoded."""
    return wire_json.to_struct(kind, data)


def is_wire(log, topic: str) -> bool:
    """Whether ``topic`` is a wire channel (a ``soundseek.wire.*`` schema)."""
    schema = log["schemas"][topic]
    return schema is not None and wire_json.kind_of_schema(schema.name) is not None


def world_states(log) -> dict:
    """log time -> decoded /world/state message."""
    return {m.log_time: logged(m.data, "world_state") for m in log["msgs"]["/world/state"]}


# ---------------------------------------------------------------- raw channels and counts
@pytest.mark.slow
@pytest.mark.parametrize("which", ["multi", "single"])
def test_raw_channels_hold_exactly_what_the_ground_station_received(which, request):
    s, summary, log = request.getfixturevalue(which)
    counts = log["summary"].statistics.channel_message_counts
    raw_topics = {t for t in log["channels"] if is_wire(log, t)}
    assert raw_topics == {"/" + k for k in summary["messages"]}
    total = 0
    for key, c in summary["messages"].items():
        topic = "/" + key
        ch = log["channels"][topic]
        schema = log["schemas"][topic]  # the wire kind's JSON Schema
        assert (ch.message_encoding, schema.encoding) == ("json", "jsonschema")
        kind = wire_json.kind_of_schema(schema.name)
        assert c["missed"] == 0 and c["rejected"] == 0
        assert len(log["msgs"][topic]) == c["received"] == counts[ch.id]
        seqs = []
        for m in log["msgs"][topic]:
            payload = wire.pack(logged(m.data, kind))
            doc = wire.decode_on_key(RUN, wire.prefix(RUN) + topic, payload)
            assert m.log_time == round(doc.t * 1e9) == m.publish_time
            seqs.append(doc.seq)
        assert seqs == list(range(1, len(seqs) + 1))  # every message, once, in order
        total += c["received"]
    assert total == summary["messages_total"]["received"]
    assert summary["messages_total"] == {"received": total, "missed": 0, "rejected": 0}


def test_derived_channels_and_their_schemas(multi, single):
    for (s, summary, log), extra in (
        (multi, ["/plot/team"]),
        (single, ["/plot/centroid_distance"]),
    ):
        want = {
            "/scene": fg.SCENE_UPDATE,
            "/scene/trails": fg.SCENE_UPDATE,
            "/tf": fg.FRAME_TRANSFORMS,
            "/log": fg.LOG,
            "/plot/messages": "soundseek.Messages",
            "/summary": "soundseek.Summary",
        }
        # a channel is in the file with its first message: a plot for every agent that sent a
        # status (the single-source followers send none)
        sent = [a for a in range(s.n_agents) if f"/agent/{a}/status" in log["channels"]]
        assert len(sent) == (2 if s.kind == "single" else s.n_agents)
        want.update({f"/plot/agent{a}": "soundseek.AgentPlot" for a in sent})
        want.update(
            {
                t: {
                    "/plot/team": "soundseek.Team",
                    "/plot/centroid_distance": "soundseek.Distance",
                }[t]
                for t in extra
            }
        )
        for topic, name in want.items():
            ch, schema = log["channels"][topic], log["schemas"][topic]
            assert ch.message_encoding == "json" and schema.encoding == "jsonschema"
            assert schema.name == name
            data = json.loads(schema.data)
            V.check_schema(data)
            if name.startswith("foxglove."):
                assert schema.data == fg.schema_bytes(name)
            else:
                assert data == PLOT_SCHEMAS[name]
        derived = {t for t in log["channels"] if not is_wire(log, t)}
        assert derived == set(want)


@pytest.mark.slow
@pytest.mark.parametrize("which,every", [("single", 1), ("multi", 7)])
def test_every_json_message_validates_against_its_schema(which, every, request):
    _s, _summary, log = request.getfixturevalue(which)
    checked = Counter()
    for topic, schema in log["schemas"].items():
        if schema.encoding != "jsonschema":  # the raw channels' empty schema
            continue
        validator = V(json.loads(schema.data))
        own = V(fg.SCHEMAS[schema.name]) if schema.name in fg.SCHEMAS else None
        msgs = log["msgs"][topic]
        for i, m in enumerate(msgs):
            if i % every and i != len(msgs) - 1 and topic != "/log":
                continue
            doc = json.loads(m.data)
            validator.validate(doc)
            if own is not None:
                own.validate(doc)
            checked[schema.name] += 1
    assert checked[fg.SCENE_UPDATE] > 10 and checked[fg.FRAME_TRANSFORMS] > 10
    assert checked[fg.LOG] > 3 and checked["soundseek.AgentPlot"] > 10


def test_metadata_and_scenario_attachment(multi):
    s, summary, log = multi
    md = log["metadata"]["soundseek"]
    assert md["scenario"] == "multi" and md["seed"] == "5" and md["run"] == RUN
    assert md["version"] == summary["version"] and md["agents"] == str(s.n_agents)
    assert json.loads(md["parameters"]) == s.to_dict()
    att = log["attachments"]["scenario.json"]
    assert att.media_type == "application/json" and json.loads(att.data) == s.to_dict()
    end = log["metadata"]["summary"]
    assert json.loads(end["digest"]) == summary["digest"]
    assert json.loads(end["messages_total"]) == summary["messages_total"]


def test_summary_is_the_last_message(multi):
    _s, summary, log = multi
    ((lt, doc),) = json_rows(log, "/summary")
    assert lt == round(summary["sim_time"] * 1e9)
    assert doc == json.loads(json.dumps(summary))


# ---------------------------------------------------------------- the scene
def _entities(doc, prefix):
    return [e for e in doc["entities"] if e["id"].startswith(prefix)]


def test_scene_multi_agents_sources_areas_detections(multi):
    s, summary, log = multi
    states = world_states(log)
    scenes = json_rows(log, "/scene")
    times = [lt for lt, _ in scenes]
    assert all(b - a >= 100_000_000 - 1 for a, b in zip(times, times[1:]))  # ≤ 1 per 100 ms
    assert len(scenes) >= 0.95 * summary["sim_time"] / 0.1
    first_area = min(
        m.log_time
        for m in log["msgs"]["/map/areas/0"]
        if logged(m.data, "map").areas and not logged(m.data, "map").full
    )
    n_src = len(summary["targets"])
    for lt, doc in scenes:
        assert doc["deletions"] == [{"timestamp": fg.timestamp(lt / 1e9), "type": 1, "id": ""}]
        ids = [e["id"] for e in doc["entities"]]
        assert len(ids) == len(set(ids))
        assert all(e["frame_id"] == "world" for e in doc["entities"])
        assert len(_entities(doc, "agent/")) == s.n_agents
        assert len(_entities(doc, "source/")) == n_src
        areas = _entities(doc, "area/")
        assert (len(areas) > 0) == (lt >= first_area)
        ws = states.get(lt)
        if ws is not None:  # agents where the world says, coloured by the world's mode
            for a, e in enumerate(sorted(_entities(doc, "agent/"), key=lambda e: e["id"])):
                body = e["spheres"][0]
                assert body["pose"]["position"]["x"] == pytest.approx(ws.pos[a][0], abs=1e-3)
                assert body["pose"]["position"]["y"] == pytest.approx(ws.pos[a][1], abs=1e-3)
                m = ws.modes[a]
                assert body["color"] == MODE_COLOR[mode_name(m) if m is not None else "listening"]
    _lt, last = scenes[-1]
    srcs = sorted(
        (e["spheres"][0]["pose"]["position"]["x"], e["spheres"][0]["pose"]["position"]["y"])
        for e in _entities(last, "source/")
    )
    assert np.allclose(srcs, sorted(map(tuple, summary["targets"])), atol=1e-3)
    areas = _entities(last, "area/")
    assert len(areas) == len(summary["areas"])
    got = sorted(
        (
            float(dict((kv["key"], kv["value"]) for kv in e["metadata"])["radius"]),
            e["cylinders"][0]["pose"]["position"]["x"],
        )
        for e in areas
    )
    want = sorted((r, x) for x, _y, r in summary["areas"])
    assert np.allclose(got, want, atol=1e-3)
    (dets,) = _entities(last, "detections")
    assert len(dets["spheres"]) == len(summary["detections"])
    # every explorer that has reported a status carries its DoA arrow
    assert all(len(e["arrows"]) == 1 for e in _entities(last, "agent/"))


def test_scene_single_formation_edges_and_shapes(single):
    s, summary, log = single
    scenes = json_rows(log, "/scene")
    assert scenes
    for _lt, doc in scenes:
        agents = sorted(_entities(doc, "agent/"), key=lambda e: e["id"])
        assert len(agents) == 4 and len(_entities(doc, "source/")) == 1
        for a, e in enumerate(agents):  # leaders (agents 0 and 2) are cubes
            assert (len(e["cubes"]), len(e["spheres"])) == ((1, 0) if a in (0, 2) else (0, 1))
        (formation,) = _entities(doc, "formation")
        (edges,) = formation["lines"]
        assert edges["type"] == fg.LineType.LINE_LIST and len(edges["points"]) == 12
        assert not _entities(doc, "area/")
    # all four members show the formation's mode
    for _lt, doc in scenes:
        colors = {
            json.dumps(e["cubes"][0]["color"] if e["cubes"] else e["spheres"][0]["color"])
            for e in _entities(doc, "agent/")
        }
        assert len(colors) == 1


def test_trails_are_recent_positions(multi):
    s, _summary, log = multi
    rows = json_rows(log, "/scene/trails")
    times = [lt for lt, _ in rows]
    assert all(b - a >= 1_000_000_000 - 1 for a, b in zip(times, times[1:]))
    _lt, last = rows[-1]
    trails = _entities(last, "trail/")
    assert len(trails) == s.n_agents
    for e in trails:
        (line,) = e["lines"]
        assert line["type"] == fg.LineType.LINE_STRIP and 2 <= len(line["points"]) <= 60


def test_tf_has_world_to_every_agent(multi):
    s, _summary, log = multi
    states = world_states(log)
    rows = json_rows(log, "/tf")
    assert len(rows) == len(log["msgs"]["/scene"])
    for lt, doc in rows:
        assert [t["child_frame_id"] for t in doc["transforms"]] == [
            f"agent{a}" for a in range(s.n_agents)
        ]
        assert {t["parent_frame_id"] for t in doc["transforms"]} == {"world"}
        ws = states[lt]
        for a, tr in enumerate(doc["transforms"]):
            assert tr["translation"]["x"] == pytest.approx(ws.pos[a][0], abs=1e-3)
            q = tr["rotation"]
            assert q["x"] ** 2 + q["y"] ** 2 + q["z"] ** 2 + q["w"] ** 2 == pytest.approx(
                1, abs=1e-5
            )


# ---------------------------------------------------------------- /log and plots
def _lines(log):
    return [(lt, d) for lt, d in json_rows(log, "/log")]


def test_log_lines_multi(multi):
    s, summary, log = multi
    lines = _lines(log)
    texts = [d["message"] for _lt, d in lines]
    assert texts[0].startswith("run 'local': multi scenario, seed 5")
    assert texts[-1].startswith("run ended at t = 150.000 s: located")
    assert any(t.startswith("world ended at t = 150.000 s") for t in texts)
    last_status = {}
    for a in range(s.n_agents):
        m = log["msgs"][f"/agent/{a}/status"][-1]
        last_status[a] = logged(m.data, "status")
        switches = [t for t in texts if t.startswith(f"agent {a}: ") and "→" in t]
        assert len(switches) == last_status[a].switches
    detections = [t for t in texts if " detected a source at " in t]
    assert len(detections) == len(summary["detections"]) == 2
    assert "new explored area 0/0, r = 3.10 m" in detections[0]
    assert "grows to r = 3.72 m" in detections[1]
    assert all(d["level"] == fg.LogLevel.INFO for _lt, d in lines)  # nothing went wrong
    assert [lt for lt, _ in lines] == sorted(lt for lt, _ in lines)


def test_log_lines_single_formation_switches(single):
    _s, summary, log = single
    texts = [d["message"] for _lt, d in _lines(log)]
    switches = [t for t in texts if t.startswith("formation: ")]
    assert len(switches) == summary["switches"] >= 2
    assert texts[-1].startswith("run ended at t = 15.000 s: not converged")


def test_plot_rows(multi, single):
    s, summary, log = multi
    for a in range(s.n_agents):
        rows = json_rows(log, f"/plot/agent{a}")
        status = [logged(m.data, "status") for m in log["msgs"][f"/agent/{a}/status"]]
        assert len(rows) == len(status)
        for (lt, row), st in zip(rows, status):
            assert lt == round(st.t * 1e9) and row["t"] == st.t
            assert row.get("P") == (None if math.isinf(st.P) else st.P)
            assert row["K"] == st.K and row["mu_theta"] == st.mu_theta
            assert row["switches"] == st.switches and row.get("speed", 0.0) >= 0
    team = json_rows(log, "/plot/team")
    assert team[-1][1]["located"] == summary["located"]
    assert team[-1][1]["areas"] == len(summary["areas"])
    msgs = [row for _lt, row in json_rows(log, "/plot/messages")]
    rec = [r["received"] for r in msgs]
    assert rec == sorted(rec) and 0 < rec[-1] <= summary["messages_total"]["received"]
    assert all(r["missed"] == 0 and r["rejected"] == 0 for r in msgs)
    assert sum(msgs[-1]["by_kind"].values()) == msgs[-1]["received"]
    s, summary, log = single
    states = world_states(log)
    rows = json_rows(log, "/plot/centroid_distance")
    assert len(rows) == len(states)
    tx, ty = s.single.target
    for lt, row in rows:
        c = np.mean(states[lt].pos, axis=0)
        assert row["distance"] == pytest.approx(math.hypot(c[0] - tx, c[1] - ty), rel=1e-12)
    assert rows[-1][1]["distance"] == pytest.approx(summary["final_distance"], abs=1e-9)


def test_recorder_does_not_change_the_run(tmp_path):
    s = single_scenario().replace(single__time_limit=5.0)
    a = memory.run_memory(s)
    b = _run_logged(s, tmp_path / "r.mcap", run="local")
    for k in ("wall_time",):
        a.pop(k), b.pop(k)
    assert a == b


# ---------------------------------------------------------------- fed by hand
def _gs(tmp_path, s=None, **kw):
    s = s or single_scenario()
    counts = MessageCounts()
    rec = Recorder(tmp_path / "run.mcap", s, "t", RecorderOptions(**kw), counts=counts)
    return GroundStation(s, "t", recorder=rec, counts=counts), rec


def _state(seq, t, silent=(), n=4):
    return wire.encode(
        "world_state",
        "world",
        seq,
        t,
        tick=int(t * 100),
        pos=[[0.0, 0.0]] * n,
        vel=[[0.0, 0.0]] * n,
        modes=[0.0] * n,
        sources=[[1.0, 2.0]],
        silent=list(silent),
    )


def test_rejections_losses_and_silent_agents_are_logged_rate_limited(tmp_path):
    gs, rec = _gs(tmp_path, log_limit=5)
    key = wire.key_world_state("t")
    gs.handle_raw(key, _state(1, 0.1))
    gs.handle_raw(key, _state(2, 0.2, silent=[1]))
    gs.handle_raw(key, _state(3, 0.3))
    for i in range(100):
        gs.handle_raw(wire.key_cmd("t", 2), b"\xc1garbage %d" % i)
    gs.handle_raw(key, _state(7, 0.4))  # seqs 4, 5, 6 never came
    gs.handle_raw(key, _state(5, 0.5))  # ... 5 came late
    assert gs.counts["world/state"].as_dict() == {"received": 5, "missed": 2, "rejected": 0}
    assert gs.counts["agent/2/cmd"].as_dict() == {"received": 0, "missed": 0, "rejected": 100}
    rec.close()
    log = read_log(tmp_path / "run.mcap")
    texts = [d["message"] for _lt, d in json_rows(log, "/log")]
    assert "agent 1 is silent: the world brakes it (failsafe)" in texts
    assert "agent 1 is live again" in texts
    one_by_one = [
        t for t in texts if t.startswith("rejected a message on /agent/2/cmd: undecodable")
    ]
    assert len(one_by_one) == 5
    summed = [t for t in texts if " more rejected message" in t]
    assert sum(int(t.split()[0]) for t in summed) == 95
    assert "lost 3 messages of world on /world/state (seq 4..6)" in texts
    ((_lt, partial),) = json_rows(log, "/summary")
    assert partial["interrupted"] and partial["incomplete"]
    assert partial["messages"]["agent/2/cmd"]["rejected"] == 100
    assert partial["messages_total"] == {"received": 5, "missed": 2, "rejected": 100}


def test_interrupted_log_is_finalised_with_a_partial_summary(tmp_path, captured):
    s = single_scenario().replace(single__time_limit=3.0)
    msgs, _summary = captured(s, "t")
    gs, rec = _gs(tmp_path, s)
    half = msgs[: len(msgs) // 2]
    for key, payload in half:
        gs.handle_raw(key, payload)
    assert not gs.done
    rec.close()  # what runtime does on SIGINT/SIGTERM
    rec.close()  # idempotent
    gs.handle_raw(*msgs[len(msgs) // 2])  # a straggler: counted, not written, no crash
    assert rec.after_close == 1
    log = read_log(tmp_path / "run.mcap")  # a complete file: summary section, indexes
    raw = sum(len(v) for t, v in log["msgs"].items() if is_wire(log, t))
    assert (
        raw
        == len(half)
        == log["summary"].statistics.message_count
        - sum(len(v) for t, v in log["msgs"].items() if not is_wire(log, t))
    )
    ((_lt, partial),) = json_rows(log, "/summary")
    assert partial["interrupted"] is True
    assert partial["messages_total"]["received"] == len(half)
    assert {k: v["received"] for k, v in partial["messages"].items()} == dict(
        Counter(k[len(wire.prefix("t")) + 1 :] for k, _ in half)
    )
    assert json_rows(log, "/log")[-1][1]["message"].startswith("log closed before the run ended")


def test_malformed_messages_never_reach_or_crash_the_recorder(tmp_path):
    gs, rec = _gs(tmp_path)
    key = wire.key_cmd("t", 1)
    odd = [
        msgpack.packb({"v": 1, "kind": ["cmd"], "sender": 1, "seq": 1, "t": 0.0}),
        msgpack.packb({"v": 1, "kind": {"a": 1}, "sender": 1, "seq": 1, "t": 0.0}),
        b"",
        b"\x00",
        msgpack.packb([1, 2, 3]),
        b"\xde" + b"\xff" * 5,
    ]
    for payload in odd:
        gs.handle_raw(key, payload)
    gs.handle_raw("elsewhere/key", b"")
    assert gs.counts["agent/1/cmd"].rejected == len(odd)
    assert gs.counts["elsewhere/key"].rejected == 1
    rec.close()
    assert "/agent/1/cmd" not in read_log(tmp_path / "run.mcap")["channels"]


def test_status_with_infinite_variance_plots_a_gap(tmp_path):
    gs, rec = _gs(tmp_path)
    gs.handle_raw(
        wire.key_status("t", 0),
        wire.encode(
            "status",
            0,
            1,
            0.0,
            tick=0,
            mode=0.0,
            mu_s=0.0,
            P=math.inf,
            K=0.0,
            mu_theta=0.0,
            switches=0,
            role="leader",
            detections=0,
            p=[1.0, 1.0],
        ),
    )
    rec.close()
    ((_lt, row),) = json_rows(read_log(tmp_path / "run.mcap"), "/plot/agent0")
    assert "P" not in row and "speed" not in row  # Foxglove plots a gap
    V(PLOT_SCHEMAS["soundseek.AgentPlot"]).validate(row)


def test_idle_log_is_flushed_without_new_messages(tmp_path, wait_until):
    from ground_station.mcap_log import TolerantReadResult

    gs, rec = _gs(tmp_path, flush_interval_s=0.05)
    gs.handle_raw(wire.key_world_state("t"), _state(1, 0.1))
    # no message comes after this one: only the idle flusher can make it durable
    wait_until(
        lambda: rec.log.durable_counts().get("/world/state", 0) >= 1, "the idle flusher's flush"
    )
    res = TolerantReadResult()
    topics = [c.topic for _s, c, _m in read_messages_tolerant(tmp_path / "run.mcap", result=res)]
    assert "/world/state" in topics and not res.complete
    rec.close()


# ---------------------------------------------------------------- sequence counting
def test_keycounts():
    c = KeyCounts()
    assert [c.seen("w", s) for s in (1, 2, 3)] == [0, 0, 0] and c.missed == 0
    assert c.seen("w", 6) == 2 and c.missed == 2  # 4, 5 missing
    assert c.seen("w", 4) == 0 and c.missed == 1  # late: fills the gap
    assert c.seen("w", 4) == 0 and c.missed == 1  # duplicate
    assert c.seen(0, 3) == 2 and c.missed == 3  # another sender; 1, 2 before its first
    assert c.seen("w", 1) == 0 and c.last_seq["w"] == 1  # restarted sender
    assert c.seen("w", 2) == 0 and c.missed == 3
    assert c.received == 9
    assert c.as_dict() == {"received": 9, "missed": 3, "rejected": 0}


# ---------------------------------------------------------------- the contract, two ways
def _verdict(key, payload):
    try:
        return True, as_doc(wire.decode_on_key(RUN, key, payload))
    except wire.WireError as exc:
        return False, str(exc)


@pytest.fixture(scope="module")
def real_messages(captured):
    out = []
    for s in (
        single_scenario().replace(single__time_limit=2.0),
        multi_scenario().replace(multi__duration=2.0),
    ):
        msgs, _ = captured(s, RUN)
        out += msgs
    return out


def _check(key, payload):
    """The decoder's verdict (and value) is the one unpacking and converting gives."""
    want = unpacked_verdict(RUN, key, payload)
    got = _verdict(key, payload)
    assert got[0] == want[0], (key, payload, want, got)
    assert not got[0] or got[1] == want[1]
    return got[0]


def test_the_contract_takes_every_real_message(real_messages):
    kinds = Counter()
    for key, payload in real_messages:
        assert _check(key, payload)
        kinds[wire.kind_of_key(RUN, key)[0]] += 1
    assert {"sense", "cmd", "status", "reading", "world_state", "final"} <= set(kinds)


def test_the_contract_on_mutated_messages(real_messages):
    rng = random.Random(7)
    pool = [
        None,
        True,
        False,
        0,
        1,
        -1,
        2**40,
        2**62 + 1,
        0.5,
        -0.0,
        1e6,
        1.0000001e6,
        1e300,
        math.inf,
        -math.inf,
        math.nan,
        "x",
        "a" * 65,
        b"\x00",
        [],
        [1.0],
        [[1.0] * 6],
        [[1.0, 2.0]],
        [[0, 1]],
        {"a": 1},
        [True],
        [[1e301] * 6],
    ]
    fast_kinds = [
        (k, p)
        for k, p in real_messages
        if wire.kind_of_key(RUN, k)[0] in ("sense", "cmd", "status", "reading")
    ]
    accepted = rejected = 0
    for _ in range(3000):
        key, payload = rng.choice(fast_kinds)
        how = rng.randrange(4)
        if how == 0:  # flip a byte
            b = bytearray(payload)
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            payload = bytes(b)
        elif how == 1:  # truncate or extend
            payload = (
                payload[: rng.randrange(len(payload))] if rng.random() < 0.7 else payload + b"\x00"
            )
        else:  # a field replaced, removed or added
            doc = msgpack.unpackb(payload, raw=False)
            name = rng.choice(list(doc) + ["extra"])
            if how == 2:
                doc[name] = rng.choice(pool)
            else:
                doc.pop(name, None)
            payload = msgpack.packb(doc, use_bin_type=True)
        if _check(key, payload):
            accepted += 1
        else:
            rejected += 1
    assert accepted > 100 and rejected > 1000


# ---------------------------------------------------------------- the Foxglove layout
def test_layout_refers_to_channels_and_fields_of_the_log(multi, single):
    from pathlib import Path

    layout = json.loads(
        (
            Path(__file__).resolve().parents[1] / "deploy" / "foxglove" / "soundseek-layout.json"
        ).read_text()
    )
    panels = layout["configById"]

    def leaves(node):
        if isinstance(node, str):
            return [node]
        assert node["direction"] in ("row", "column")
        return leaves(node["first"]) + leaves(node["second"])

    used = leaves(layout["layout"])
    assert sorted(used) == sorted(panels)  # every panel placed once
    logs = [multi[2], single[2]]

    def fields(topic):
        out = set()
        for log in logs:
            schema = log["schemas"].get(topic)
            if schema is not None:
                out |= set(json.loads(schema.data)["properties"])
        if topic.startswith("/plot/doa"):  # an audio run's (its schema: tests/test_audio_log.py)
            from ground_station.doa import SCHEMA

            out |= set(SCHEMA["properties"])
        return out

    three_d = next(c for k, c in panels.items() if k.startswith("3D!"))
    assert three_d["followTf"] == "world"
    for topic in three_d["topics"]:
        assert all(log["schemas"][topic].name == fg.SCENE_UPDATE for log in logs)
    paths = [
        p["value"]
        for k, c in panels.items()
        if k.split("!")[0] in ("Plot", "StateTransitions")
        for p in c["paths"]
    ]
    assert any(p.startswith("/plot/centroid_distance.") for p in paths)
    assert any(p.endswith(".K") and p.startswith("/plot/agent") for p in paths)
    for path in paths:
        topic, field = path.rsplit(".", 1)
        assert field in fields(topic), path
    log_panel = next(c for k, c in panels.items() if k.startswith("RosOut!"))
    assert all(log["schemas"][log_panel["topicToRender"]].name == fg.LOG for log in logs)
    raw = next(c for k, c in panels.items() if k.startswith("RawMessages!"))
    assert raw["topicPath"] in multi[2]["channels"]

"""Teams of N explorers: start positions, N-agent runs on both engines, and the pieces that keep
the in-memory engine's cost per agent-step flat in N (indexed bus routing, the sense messages'
map watermark as changes only, one compiled call per map message)."""

import json
import math
import subprocess
import sys

import msgspec
import numpy as np
import pytest

from agent.node import agent_node
from soundseek.core import initial, wire
from soundseek.core.bus import ALIVE, PUT, MemoryHub
from soundseek.core.params import Scenario
from soundseek.model.exploration import Replica, apply_area, apply_growth
from soundseek.runtime.engines import batch, memory
from world.node import WorldNode


def _scenario(n, duration, near=True, seed=0):
    """n explorers, 5 sources (the first 5 m from agent 0's start when ``near``)."""
    base = Scenario().replace(seed=seed, multi__n_agents=n, multi__duration=duration)
    if not near:
        return base
    targets = [tuple(p) for p in initial.sources(base).tolist()]
    targets[0] = (27.0, 26.0)
    return base.replace(multi__targets=tuple(targets))


@pytest.mark.parametrize("n", [1, 3, 4, 5, 8, 13, 64, 256])
def test_perimeter_starts_are_evenly_spaced_on_the_square(n):
    h = 30.0
    p = initial.perimeter_starts(n, h)
    assert p.shape == (n, 2)
    assert np.allclose(np.max(np.abs(p), axis=1), h)  # on the perimeter
    assert np.allclose(p[0], (h, h))  # from the first corner

    # arc length along the perimeter (clockwise from (h, h)) grows by 8h/n per agent
    def arc(x, y):
        if math.isclose(x, h) and y <= h:
            return h - y
        if math.isclose(y, -h):
            return 2 * h + (h - x)
        if math.isclose(x, -h):
            return 4 * h + (y + h)
        return 6 * h + (x + h)

    arcs = [arc(x, y) for x, y in p]
    assert np.allclose(np.diff(arcs), 8 * h / n)
    assert len({(round(x, 9), round(y, 9)) for x, y in p}) == n


def test_four_agents_start_at_the_corners():
    assert initial.perimeter_starts(4, 30.0).tolist() == [
        [30, 30],
        [30, -30],
        [-30, -30],
        [-30, 30],
    ]


@pytest.mark.slow
def test_eight_agents_share_a_map_and_both_engines_agree():
    s = _scenario(8, 40.0)
    b = batch.run_multi(s)
    m = memory.run_memory(s)
    assert b["detections"], "the source next to agent 0 was meant to be detected"
    assert m["digest"] == b["digest"]
    assert m["detections"] == b["detections"] and m["areas"] == b["areas"]
    assert m["replicas_equal"] is True
    assert m["messages_total"]["missed"] == 0 and m["messages_total"]["rejected"] == 0
    # the new area was broadcast, then every explorer broadcast its whole replica (every 2 s
    # in a team of 8, spread over the period)
    maps = {k: v["received"] for k, v in m["messages"].items() if k.startswith("map/areas/")}
    assert len(maps) == 8 and sum(maps.values()) >= 8 + 8


@pytest.mark.slow
@pytest.mark.parametrize("n", [16, 256])
def test_big_teams_run_on_both_engines(n):
    s = _scenario(n, 0.5, near=False)
    b = batch.run_multi(s)
    m = memory.run_memory(s)
    assert m["sim_time"] == pytest.approx(0.5)
    assert m["digest"] == b["digest"]
    assert m["agents_reporting"] == list(range(n)) and not m["incomplete"]


@pytest.mark.slow
def test_sixty_four_agents_share_a_map_and_both_engines_agree():
    s = _scenario(64, 40.0)
    b = batch.run_multi(s)
    m = memory.run_memory(s)
    assert b["detections"]
    assert m["digest"] == b["digest"] and m["areas"] == b["areas"]
    assert m["replicas_equal"] is True


@pytest.mark.slow
def test_eight_agent_processes_share_a_map_with_the_memory_digest(tmp_path):
    """Over Zenoh the map changes race the sense messages: the watermark keeps the run exact."""
    s = _scenario(8, 40.0)
    path = tmp_path / "s8.json"
    path.write_text(json.dumps(s.to_dict()))
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "soundseek",
            "run",
            "--bus",
            "zenoh",
            "--scenario-file",
            str(path),
            "--out",
            str(tmp_path / "z"),
        ],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert r.returncode == 0, r.stderr
    z = json.loads((tmp_path / "z" / "summary.json").read_text())
    m = memory.run_memory(s)
    assert z["detections"] and z["digest"] == m["digest"]
    assert z["messages_total"]["missed"] == 0 and z["replicas_equal"] is True


# ---------------------------------------------------------------- the in-memory bus
def test_memory_hub_routes_exact_and_wildcard_subscriptions_in_creation_order():
    hub = MemoryHub()
    a, b, c = hub.endpoint("a"), hub.endpoint("b"), hub.endpoint("c")
    c.subscribe("x/*/cmd")
    a.subscribe("x/**")
    a.subscribe("x/1/cmd")  # a second match delivers once
    b.subscribe("x/1/cmd")
    c.publish("x/1/cmd", b"1")
    assert [d.payload for d in a.inbox] == [b"1"]
    assert [d.payload for d in b.inbox] == [b"1"] and [d.payload for d in c.inbox] == [b"1"]
    assert [bus.name for bus in hub.route("x/1/cmd")] == ["a", "b", "c"]
    c.publish("x/2/state", b"2")
    assert len(a.inbox) == 2 and len(b.inbox) == 1 and len(c.inbox) == 1
    # a route already taken follows later subscriptions and closed endpoints
    b.subscribe("x/2/state")
    b.close()
    d = hub.endpoint("d")
    d.subscribe("x/2/*")
    a.publish("x/2/state", b"3")
    assert [bus.name for bus in hub.route("x/2/state")] == ["a", "d"]
    assert [x.payload for x in d.inbox] == [b"3"] and not b.inbox


def test_memory_hub_tells_when_an_inbox_fills():
    hub = MemoryHub()
    seen = []
    hub.on_ready = lambda bus: seen.append(bus.name)
    a, b = hub.endpoint("a"), hub.endpoint("b")
    a.subscribe("k")
    b.watch_alive("alive/**")
    b.publish("k", b"1")
    b.publish("k", b"2")  # already non-empty: no second call
    a.declare_token("alive/a")
    assert seen == ["a", "b"]
    assert [d.kind for d in b.inbox] == [ALIVE]
    assert [d.kind for d in a.inbox] == [PUT, PUT]


# ---------------------------------------------------------------- the map watermark
def _decoded(run, key_payload):
    key, payload = key_payload
    return wire.decode_on_key(run, key, payload)


def test_sense_lists_only_the_map_changes_of_the_last_period():
    s = _scenario(6, 1.0, near=False)
    world = WorldNode(s, "t")
    senses = [_decoded("t", m) for m in world.start() if "/sense/" in m[0]]
    assert all(msg.map_seq == [] for msg in senses)
    # agent 2 reports a map change, the others none
    out = []
    for a in range(6):
        cmd = wire.encode(
            "cmd", a, 1, 0.0, tick=0, u=[0.0, 0.0], mode=0.0, map_seq=1 if a == 2 else 0
        )
        out = world.handle(wire.decode(cmd, "cmd", a))
    senses = [_decoded("t", m) for m in out if "/sense/" in m[0]]
    assert len(senses) == 6 and all(msg.map_seq == [(2, 1)] for msg in senses)
    for a in range(6):  # unchanged in the next period: not listed again
        cmd = wire.encode(
            "cmd", a, 2, 0.01, tick=1, u=[0.0, 0.0], mode=0.0, map_seq=1 if a == 2 else 0
        )
        out = world.handle(wire.decode(cmd, "cmd", a))
    assert all(_decoded("t", m).map_seq == [] for m in out if "/sense/" in m[0])


def test_explorer_waits_for_an_announced_map_change():
    s = _scenario(4, 1.0, near=False)
    world = WorldNode(s, "t")
    sense = next(_decoded("t", m) for m in world.start() if m[0].endswith("/sense/0"))
    node = agent_node(s, "t", 0)
    sense.map_seq = [(1, 1), (0, 7)]  # peer 1 published one change; its own entry ignored
    assert node.handle(sense) == []  # waits for peer 1's change
    change = wire.decode(
        wire.encode(
            "map",
            1,
            1,
            0.0,
            tick=0,
            map_seq=1,
            full=False,
            areas=[[1, 0, 5.0, 5.0, 3.1]],
            growths=[],
        ),
        "map",
        1,
    )
    out = node.handle(change)
    assert any(k == wire.key_cmd("t", 0) for k, _p in out)  # now it ticks
    assert node.waiting == {}
    # a later sense that lists nothing new does not wait
    sense2 = msgspec.structs.replace(sense, tick=1, map_seq=[])
    assert any(k == wire.key_cmd("t", 0) for k, _p in node.handle(sense2))


# ---------------------------------------------------------------- one call per map message
def test_merge_of_a_whole_message_equals_row_by_row_application():
    rng = np.random.default_rng(4)
    areas = [
        [float(rng.integers(3)), float(rng.integers(4)), *rng.uniform(-20, 20, 2), 3.1]
        for _ in range(12)
    ]
    growths = [
        [
            float(rng.integers(3)),
            float(rng.integers(4)),
            float(rng.integers(3)),
            float(rng.integers(5)),
            *rng.uniform(-20, 20, 2),
        ]
        for _ in range(15)
    ]
    one = Replica(64)
    assert one.merge_rows(areas, growths) is True
    ref = Replica(64)
    for a in areas:
        apply_area(ref.areas, ref.growths, ref.counts, *a)
    for g in growths:
        apply_growth(ref.areas, ref.growths, ref.counts, *g)
    assert np.array_equal(one.counts, ref.counts)
    assert np.array_equal(one.area_rows(), ref.area_rows())
    assert np.array_equal(one.growth_rows(), ref.growth_rows())
    assert one.merge_rows(np.asarray(areas), np.asarray(growths)) is False  # idempotent
    assert one.merge_rows([], []) is False
    with pytest.raises(ValueError):
        one.merge_rows([[1.0, 2.0]], [])


def test_anti_entropy_load_per_explorer_does_not_grow_with_the_team():
    from agent.node import AE_TEAM, anti_entropy_schedule

    dt = 0.01
    for n in (1, 2, 4):  # small teams: every second, all at the same ticks
        assert {anti_entropy_schedule(n, a, dt) for a in range(n)} == {(100, 0)}
    for n in (8, 64, 256):
        sched = [anti_entropy_schedule(n, a, dt) for a in range(n)]
        every = sched[0][0]
        assert every == 100 * n // AE_TEAM and all(e == every for e, _o in sched)
        ticks = np.zeros(every, dtype=int)
        for _e, offset in sched:
            ticks[offset] += 1
        # over any second, AE_TEAM explorers broadcast: each receives AE_TEAM (− 1) replicas
        per_second = [int(ticks[k : k + 100].sum()) for k in range(0, every, 100)]
        assert per_second == [AE_TEAM] * (every // 100)

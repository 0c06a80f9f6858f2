"""The ground station's fast paths give what the plain code gives.

* the trails' JSON (points encoded once, when sampled) equals ``fg.encode`` of the trails as dicts,
  and the scene and transforms are valid JSON with the positions and headings of the last snapshot;
* an agent's plot row formatted directly equals ``fg.encode`` of the row (and unusual values take
  ``fg.encode``).
"""

from __future__ import annotations

import json
import math
import random

import pytest

from ground_station import foxglove as fg
from ground_station.mcap_log import read_messages_tolerant
from ground_station.recorder import _agent_plot
from ground_station.scene import RunView
from soundseek.core import wire
from soundseek.core.params import paper_multi

RUN = "fp"


@pytest.fixture(scope="module")
def run_messages(captured):
    s = paper_multi(3, seed=2).replace(multi__duration=12.0, physics__control_period_ms=10)
    msgs, summary = captured(s, RUN)
    return s, msgs, summary


def _world_states(msgs):
    key = wire.key_world_state(RUN)
    return [wire.decode(p, "world_state") for k, p in msgs if k == key]


def test_trails_json_is_the_encoded_trails(run_messages):
    s, msgs, _ = run_messages
    v = RunView(s, trail_seconds=5.0, trail_step=0.3)
    checked = 0
    for m in _world_states(msgs):
        v.world_state(m)
        if v.trail_sampled:
            assert v.trails_json(m.t) == fg.encode(v.trails_update(m.t))
            checked += 1
    assert checked > 20 and max(len(t) for t in v.trails) == v.trails[0].maxlen


def test_scene_and_transforms_follow_the_last_snapshot(run_messages):
    s, msgs, _ = run_messages
    v = RunView(s)
    for m in _world_states(msgs)[:50]:
        v.world_state(m)
        t = m.t
        tf = json.loads(v.transforms_json(t))
        scene = json.loads(v.scene_json(t))
        agents = {e["id"]: e for e in scene["entities"] if e["id"].startswith("agent/")}
        assert len(tf["transforms"]) == len(agents) == s.n_agents
        for a, tr in enumerate(tf["transforms"]):
            x, y = (round(float(c), 3) for c in m.pos[a])
            assert (tr["translation"]["x"], tr["translation"]["y"]) == (x, y)
            h = 0.5 * v.yaw[a]
            assert tr["rotation"]["z"] == round(math.sin(h), 6)
            assert tr["rotation"]["w"] == round(math.cos(h), 6)
            body = (agents[f"agent/{a}"]["spheres"] or agents[f"agent/{a}"]["cubes"])[0]
            assert body["pose"]["position"]["x"] == x and body["pose"]["position"]["y"] == y
            assert body["pose"]["orientation"] == tr["rotation"]


def test_agent_plot_row_equals_fg_encode():
    rng = random.Random(1)
    nums = [0.0, -0.0, 1.0, 0.5, 1e-300, 1e300, 123456.789, -3.25]
    for _ in range(2000):
        args = [rng.choice(nums + [rng.uniform(-1e3, 1e3)]) for _ in range(6)]
        ints = [rng.randrange(0, 10**6) for _ in range(2)]
        P = rng.choice([None, args[2]])
        speed = rng.choice([None, abs(args[5])])
        t, mode, _p, K, mu_s, mu_th = args
        row = {
            "t": t,
            "mode": mode,
            "P": P,
            "K": K,
            "mu_s": mu_s,
            "mu_theta": mu_th,
            "switches": ints[0],
            "detections": ints[1],
            "speed": speed,
        }
        want = fg.encode({k: v for k, v in row.items() if v is not None})  # None: left out
        assert _agent_plot(t, mode, P, K, mu_s, mu_th, ints[0], ints[1], speed) == want
    # unusual types and values: fg.encode decides (ints stay ints, NaN raises as before)
    assert _agent_plot(1, 0, None, 2, 3, 4, 5, 6, None) == fg.encode(
        {"t": 1, "mode": 0, "K": 2, "mu_s": 3, "mu_theta": 4, "switches": 5, "detections": 6}
    )
    with pytest.raises(ValueError):
        _agent_plot(1.0, 0.0, None, math.nan, 0.0, 0.0, 0, 0, None)


def _raw_topics(path):
    out = {}
    for _schema, ch, m in read_messages_tolerant(path):
        out.setdefault(ch.topic, []).append((m.log_time, m.data))
    return out

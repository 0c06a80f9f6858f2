"""The search metrics of a multi-source run (soundseek/model/search.py): each definition on events
whose answer can be worked out by hand, then a real in-memory run whose summary carries them
consistently with its other fields."""

from __future__ import annotations

import pytest

from soundseek.core.params import Scenario
from soundseek.model import search
from soundseek.model.modes import LISTENING, MOVEMENT

TARGETS = [[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]]


def _area(creator, seq, x, y, r0=3.1):
    return [creator, seq, x, y, r0]


def _growth(creator, seq, grower, gseq, x, y):
    return [creator, seq, grower, gseq, x, y]


def test_located_over_time_censors_and_counts_redundant_and_spurious():
    changes = [
        (5.0, 0, 0, [_area(0, 0, 0.5, 0.0)], []),  # locates source 0 at t = 5
        (7.0, 1, 0, [], [_growth(0, 0, 1, 0, 0.0, 1.0)]),  # source 0 again: redundant
        (9.0, 1, 1, [_area(1, 1, 30.0, 30.0)], []),  # near no source: spurious
        (12.0, 2, 0, [_area(2, 0, 10.0, 1.4)], []),  # source 1 at t = 12 (within r_tt)
    ]
    dets = search.detection_events(changes)
    assert [d[0] for d in dets] == [5.0, 7.0, 9.0, 12.0]
    located, redundant, spurious = search.located_over_time(TARGETS, dets, 1.5)
    assert located == [5.0, 12.0, None]  # the third source never: censored, not a number
    assert (redundant, spurious) == (1, 1)


def test_redundant_listening_is_inside_another_agents_area_after_it_was_made():
    # agent 1 creates an area at (0, 0) at t = 10 (r0 = 2, grown once at t = 20 by k_r = 2)
    changes = [
        (10.0, 1, 0, [_area(1, 0, 0.0, 0.0, 2.0)], []),
        (20.0, 1, 1, [], [_growth(1, 0, 1, 1, 0.0, 0.0)]),
    ]
    samples = [
        (0.0, 0, LISTENING, 1.0, 0.0),  # listening inside, before the area exists: 5 s
        (5.0, 0, MOVEMENT, 1.0, 0.0),
        (12.0, 0, LISTENING, 1.0, 0.0),  # inside (r = 2): 3 s redundant
        (15.0, 0, LISTENING, 3.0, 0.0),  # outside r = 2 until the growth: 5 s
        (20.0, 0, LISTENING, 3.0, 0.0),  # inside r = 4 after the growth: 2 s redundant
        (22.0, 0, MOVEMENT, 3.0, 0.0),
        (0.0, 1, LISTENING, 0.0, 0.0),  # agent 1 in its own area: never redundant
        (30.0, 1, MOVEMENT, 0.0, 0.0),
    ]
    total, redundant = search.listening_times(samples, changes, 40.0, kr=2.0, r0=3.1)
    assert total == pytest.approx(5 + 3 + 5 + 2 + 30)
    assert redundant == pytest.approx(3 + 2)


def test_distance_and_replica_drift():
    samples = [(0.0, 0, 1.0, 0.0, 0.0), (1.0, 0, 1.0, 3.0, 4.0), (2.0, 0, 1.0, 3.0, 0.0)]
    assert search.distances(samples, 2) == [pytest.approx(9.0), 0.0]
    hist = [(t, a, "x") for t in range(0, 11) for a in (0, 1)]
    hist = [
        (t, a, "y" if (a == 1 and 2 <= t < 5) or (a == 0 and t >= 8) else h) for t, a, h in hist
    ]
    frac, longest = search.replica_drift(hist, {0, 1}, 10.0)
    # differ over [2, 5) and [8, 10]: 5 s of 10
    assert frac == pytest.approx(0.5) and longest == pytest.approx(3.0)
    assert search.replica_drift(hist, {0, 1, 2}, 10.0) == (None, None)


@pytest.mark.slow
def test_a_real_run_summary_has_the_search_section():
    from soundseek.runtime.engines.memory import run_memory

    s = Scenario(seed=5).replace(
        multi__n_targets=2,
        multi__targets=((27.0, 26.0), (-20.0, 10.0)),
        multi__duration=70.0,
    )
    r = run_memory(s, run="metrics")
    sr = r["search"]
    assert len(sr["located_at"]) == 2
    found = [t for t in sr["located_at"] if t is not None]
    assert len(found) == r["located"] >= 1  # the curve ends where the summary's count does
    assert all(0 < t <= r["sim_time"] for t in found)
    dets = len(r["detections"])
    assert sr["redundant_detections"] + sr["spurious_detections"] + len(found) <= dets
    assert len(sr["distance_m"]) == 4 and all(d > 1.0 for d in sr["distance_m"])
    assert 0 < sr["listening_s"] <= 4 * r["sim_time"]
    assert 0 <= sr["redundant_listening_s"] <= sr["listening_s"]
    assert 0.0 <= sr["replicas_differ_fraction"] < 1.0

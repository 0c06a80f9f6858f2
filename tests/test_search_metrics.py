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


def _walk(n: int, agents: int = 3):
    """Status samples every 0.1 s of ``agents`` explorers on a circle, listening one sample in
    seven, each replica digest changing every 50 s."""
    import math

    out = []
    for i in range(n):
        t = round(0.1 * i, 6)
        for a in range(agents):
            mode = LISTENING if (i + a) % 7 == 0 else MOVEMENT
            x, y = 5 * math.cos(0.01 * i + a), 5 * math.sin(0.01 * i + a)
            out.append((t, a, mode, x, y, f"h{int(t // 50)}-{a % 2}"))
    return out


def test_the_status_trace_keeps_what_its_metrics_need_not_every_sample():
    """Folded as they come, 30,000 samples leave the lag's worth of intervals pending and one
    digest per change: what the ground station holds is bounded by the run's events, not its
    length, and a map change that arrives after the samples it judges (within the lag) counts."""
    samples = _walk(10_000)
    trace = search.StatusTrace(kr=2.0, r0=2.0, since=512.3)
    for i, (t, a, mode, x, y, h) in enumerate(samples):
        if i == 3 * 9_000:  # an area made at t = 880 s, told 20 s later
            trace.change(880.0, [_area(2, 0, 5.0, 0.0, 20.0)], [])
        trace.status(t, a, mode, x, y, h)
    pending = sum(len(rows) for rows in trace.pending.values())
    assert pending <= 3 * (search.FOLD_LAG_S * 1.5 / 0.1 + 1)
    # each agent's first digest, one per 50 s change, and the first at or after `since`
    assert len(trace.digests) == 3 * (1 + 19 + 1)
    end = 1000.0
    trace.finish(end)
    whole = search.traced(
        [r[:5] for r in samples], [(880.0, 2, 0, [_area(2, 0, 5.0, 0.0, 20.0)], [])], end, 2.0, 2.0
    )
    assert trace.time_in(LISTENING) == pytest.approx(whole.time_in(LISTENING), rel=1e-12)
    assert trace.time_in(MOVEMENT) == pytest.approx(whole.time_in(MOVEMENT), rel=1e-12)
    assert trace.distances(3) == pytest.approx(whole.distances(3), rel=1e-12)
    # agents 0 and 1 were inside agent 2's area (r = 20 around (5, 0)) from 880 s on
    _, inside = trace.time_in(MOVEMENT)
    assert inside == pytest.approx(2 * (end - 880.0) * 6 / 7, rel=0.01)


def test_the_compressed_digests_give_the_drift_and_convergence_of_every_sample():
    from ground_station.node import map_converged_at

    samples = _walk(12_000)
    trace = search.StatusTrace(kr=2.0, r0=2.0, since=555.0)
    for t, a, mode, x, y, h in samples:
        trace.status(t, a, mode, x, y, h)
    every = [(t, a, h) for t, a, _m, _x, _y, h in samples]
    for agents in ({0, 1, 2}, {0, 2}):
        assert search.replica_drift(trace.digests, agents, 1200.0) == search.replica_drift(
            every, agents, 1200.0
        )
        assert map_converged_at(trace.digests, agents, 555.0) == map_converged_at(
            every, agents, 555.0
        )
    assert map_converged_at(trace.digests, {0, 2}, 555.0) == 555.0

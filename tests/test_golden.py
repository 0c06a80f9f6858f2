"""Golden tests: the paper's published numbers, reproduced by the batch engine.

Paper: "switching-mode SSL" (shared/paper/switching-mode-ssl.tex), Sec. "Simulations and Results".
 * Table 1 (tab_convergence): σ_d² = 0.01, k_θ = 100 → t_s = 251.662 s (the one published cell).
 * Text after Table 1: "for σ_d² = 0.01, k_θ = 0.1, the centroid of the formation does not move for
   1.5 × 10⁴ s, meaning that for this time the DoA estimator did not reach the desired variance".
 * Multiple targets: 4 agents, 3…8 targets, runs of 1000 s; "a source [is] located if it lies
   inside a circle of radius r_tt = 1.5 m around the point detected by an agent".
Also: runs are pure functions of (scenario, seed) — equal digests for equal inputs.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.special as sp

from soundseek.core.params import paper_multi, paper_single
from soundseek.model.metrics import located_targets
from soundseek.runtime.engines import batch

PAPER_TS = 251.662  # paper Table 1, σ_d² = 0.01, k_θ = 100
#: t_s of that cell for seeds 0..9 (a run is a function of its scenario and seed: exact, to the
#: 1 ms loop); seed 0 is the README's 250.887 s
PINNED_TS = [
    250.887,
    251.742,
    250.890,
    251.010,
    278.125,
    250.761,
    251.499,
    250.788,
    250.863,
    251.009,
]


def test_table1_published_cell():
    # paper Table 1: t_s = 251.662 s for σ_d² = 0.01, k_θ = 100 (wrapped-normal preset, 1 ms loop)
    r = batch.run_single(paper_single(0.01, 100.0, seed=0))
    assert r["converged"]
    assert round(r["t_s"], 3) == PINNED_TS[0]  # seeded: the exact number, not a band
    assert r["final_distance"] <= 0.05
    # converged: the run ends 60 s (dwell) after the centroid entered the 5 cm ball; t_s is the
    # first listening time inside, at most one ball diameter at c later: 0.1 m / 0.2 m/s = 0.5 s
    assert r["t_s"] + 60.0 - 0.5 - 1e-9 <= r["sim_time"] <= r["t_s"] + 60.0 + 1e-9
    # the first listening phase lasts 101 samples (see test_estimation), readings at 0..100 ms
    assert r["switch_times"][0] == pytest.approx(0.1, abs=1e-9)


def test_table1_cell_is_typical_not_lucky():
    """The paper reports one run; is its 251.662 s a typical draw of this model?

    Seeds 0..9 give PINNED_TS (checked exactly). Nine of them converge after the same
    sequence of listening and moving phases and differ by the DoA noise alone: 250.76..251.74,
    sd 0.35 s. One (seed 4) needs one more listening/moving cycle: +27 s. Taking the paper's run
    for one draw of the main mode (sd 0.35 s) and the median of ten seeds as its centre
    (standard error about 1.25 * 0.35 / sqrt(10) = 0.14 s, the median robust to the outlier),
    the difference has sd sqrt(0.35² + 0.14²) = 0.38 s; the band is 3 of those, 1.15 s. (The
    old band, 2 % = 5 s, was 13 sd wide: it could not tell this model from one 4 s off.)
    """
    ts = [batch.run_single(paper_single(0.01, 100.0, seed=s))["t_s"] for s in range(10)]
    assert [round(t, 3) for t in ts] == PINNED_TS
    main = sorted(ts)[:9]
    assert float(np.std(main, ddof=1)) == pytest.approx(0.35, abs=0.02)
    assert abs(float(np.median(ts)) - PAPER_TS) <= 3 * 0.38


@pytest.mark.slow
def test_no_motion_with_k_theta_0_1():
    # Paper text: σ_d² = 0.01, k_θ = 0.1 does not move for 1.5e4 s. Why (wrapped normal, SPEC):
    # K_n = k_θ|Σ e^{iε_j}| has drift k_θ ρ per sample, ρ = E cos ε = exp(−1/(2 k_θ)) = e^{−5}
    # = 6.74e-3; the listening phase needs K ≥ 1/K_thresh = 1e4, i.e. n ≈ 1e4/(0.1·6.74e-3) =
    # 1.48e7 samples = 1.48e4 s at one sample per ms — the paper's "1.5e4 s".
    # At 1.2e4 s (n = 1.2e7): E K = 8.09e3, sd ≈ k_θ √(n Var cos ε) ≈ 0.1 √(1.2e7/2) = 245, so
    # K < 1e4 holds with a 7.8-sigma margin (and a maximal-inequality bound keeps it for all n ≤ 1.2e7).
    rho = math.exp(-0.5 / 0.1)
    n = 1.2e7
    assert 0.1 * rho * n + 6 * 0.1 * math.sqrt(n / 2) < 1e4
    r = batch.run_single(paper_single(0.01, 0.1, seed=0, time_limit=1.2e4))
    assert r["switches"] == 0 and r["switch_times"] == []
    assert not r["converged"] and r["t_s"] is None
    assert r["sim_time"] == pytest.approx(1.2e4)
    # the centroid has not moved: it is still 50 m from (30, 40), as at the start (origin); at
    # rest every command is zero up to rounding (≤ 1e-13 m/s², held by the PD), so < 1 µm
    assert abs(r["final_distance"] - 50.0) < 1e-6


def test_no_motion_discriminates_the_samplers():
    # With true von Mises noise the same cell would move after ~2000 s, not 1.5e4 s: ρ = I1/I0(0.1)
    # = 0.0499 gives n ≈ 1e5/ρ = 2.0e6 samples; sd(n) ≈ √(n Var cos ε)/ρ ≈ √(2e6 · 0.5)/0.0499 =
    # 2.0e4 samples = 20 s, and the sin-part bias E sin²/(2ρ²) ≈ 100 samples = 0.1 s.
    # So the first switch falls in 2002.5 s ± 100 s (5 sd): the paper's observation matches
    # the wrapped normal (SPEC's `paper` preset), not the von Mises of its text.
    rho = float(sp.i1(0.1) / sp.i0(0.1))
    expect = 1.0 / (1e-4 * 0.1 * rho) * 1e-3
    r = batch.run_single(paper_single(0.01, 0.1, seed=0, doa_noise="von-mises", time_limit=2300.0))
    assert r["switches"] >= 1
    assert abs(r["switch_times"][0] - expect) <= 100.0


def test_single_is_deterministic():
    a = batch.run_single(paper_single(0.01, 100.0, seed=3))
    b = batch.run_single(paper_single(0.01, 100.0, seed=3))
    c = batch.run_single(paper_single(0.01, 100.0, seed=4))
    assert a == b
    assert a["digest"] != c["digest"]
    assert len(a["digest"]) == 64 and int(a["digest"], 16) >= 0


def test_multi_is_deterministic():
    s = paper_multi(3, seed=0).replace(multi__duration=100.0)
    a = batch.run_multi(s)
    b = batch.run_multi(s)
    c = batch.run_multi(s.replace(seed=1))
    assert a == b
    assert a["digest"] != c["digest"]
    assert a["targets"] != c["targets"]  # targets are drawn from the seed
    assert a["sim_time"] == pytest.approx(100.0)


def test_multi_source_locates_a_target():
    # paper Sec. "Multiple Targets": 4 agents, 1000 s runs, r_tt = 1.5 m
    s = paper_multi(3, seed=0)
    assert s.multi.duration == 1000.0 and s.multi.n_agents == 4 and s.multi.r_tt == 1.5
    r = batch.run_multi(s)
    assert r["sim_time"] == pytest.approx(1000.0)
    assert len(r["targets"]) == 3
    # targets uniform in the 50 m square centred on the origin
    assert np.all(np.abs(np.array(r["targets"])) <= 25.0)
    assert r["located"] == 3 and len(r["detections"]) == 3  # seed 0: exact
    assert r["located"] == located_targets(r["targets"], r["detections"], 1.5)
    # every detection point is the centre of an area or a growth event inside one
    for x, y in r["detections"]:
        assert any(math.hypot(x - cx, y - cy) <= rad + 1e-9 for cx, cy, rad in r["areas"])


def test_located_targets_counts_within_r_tt():
    targets = [(0.0, 0.0), (10.0, 0.0), (20.0, 0.0), (30.0, 30.0)]
    dets = [
        (1.5, 0.0),  # exactly r_tt from target 0: located (≤)
        (0.2, 0.1),  # a second detection of target 0: still one target
        (10.0, 1.5000001),  # just beyond r_tt from target 1
        (15.0, 0.0),
    ]  # 5 m from targets 1 and 2
    assert located_targets(targets, dets, 1.5) == 1
    assert located_targets(targets, dets, 1.6) == 2
    assert located_targets(targets, dets, 5.0) == 3  # one detection can locate two targets
    assert located_targets(targets, [], 1.5) == 0
    assert located_targets([], dets, 1.5) == 0
    assert located_targets(np.array(targets), np.array(dets), 100.0) == 4

"""The naive plain-Python model of benchmarks/naive.py as an independent cross-check of SPEC.md.

The fast test runs a short stretch of both scenarios and checks the listening-phase length after
a reset (1/P_n = n/σ_d², so P reaches P_thresh after σ_d²/P_thresh samples). The slow test runs
the golden cell to convergence in plain Python (about 310,000 steps) and compares its t_s with
the paper's 251.662 s, the tolerance the project's engine is held to.
"""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import pytest


def _load_naive():
    """benchmarks/naive.py, loaded from its path (the benchmarks are not a package)."""
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "naive.py"
    spec = importlib.util.spec_from_file_location("naive", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


naive = _load_naive()

GOLDEN_T_S = 251.662


def test_naive_runs_and_listening_phase_length():
    r = naive.naive_single(0.01, 100.0, seed=0, max_steps=2000)
    assert r["steps"] == 2000 and not r["converged"]
    # one listening phase, then the long first move (μ_s ≈ 35 m at 0.2 m/s)
    assert r["switches"] == 1 and len(r["phases"]) == 1
    samples, step_samples = r["phases"][0]
    assert step_samples == round(0.01 / naive.P_THRESH) == 100
    # with k_θ = 100 the DoA bound 1/K ≤ 1e-4 needs more than 1e4/k_θ = 100 samples (|m| ≤ n·k_θ)
    assert samples > 100 and samples <= 110
    assert r["listen_ticks"] == samples
    assert all(math.isfinite(v) for v in (r["final_distance"], r["wall"]))

    # with a sharp DoA (k_θ = 1000) the step estimator alone sets the length: exactly 100 samples
    r = naive.naive_single(0.01, 1000.0, seed=1, max_steps=2000)
    assert r["phases"][0] == (100, 100)

    m = naive.naive_multi(5, seed=0, max_steps=2000)
    assert m["steps"] == 2000 and len(m["targets"]) == 5
    assert all(abs(x) <= 25.0 and abs(y) <= 25.0 for x, y in m["targets"])
    # each explorer finished its first listening phase (~101 samples) and is moving
    assert m["switches"] >= 4
    assert 4 * 100 <= m["listen_agent_ticks"] < 4 * 200


@pytest.mark.slow
def test_naive_golden_cell_convergence_time():
    r = naive.naive_single(0.01, 100.0, seed=0, max_steps=int(round(400.0 / naive.TS)))
    assert r["converged"], r
    assert abs(r["t_s"] - GOLDEN_T_S) <= 0.02 * GOLDEN_T_S, r["t_s"]

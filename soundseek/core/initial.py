"""Initial conditions of a scenario: where the agents start, which role each has and where the
sources are.

Everything random is drawn from streams spawned off the run's seed (never the global RNG).
"""

from __future__ import annotations

import math

import numpy as np

from soundseek.core.params import MULTI, Scenario

# spawn keys of the run's random streams
STREAM_TARGETS = 1
STREAM_NOISE = 2
STREAM_ESCAPE = 3
FORMATION_STREAM = 1_000_000  #: the noise stream id of the formation-level estimator


def seed_sequence(seed: int, *key: int) -> np.random.SeedSequence:
    """The seed of one named stream of a run (``key`` e.g. (STREAM_NOISE, agent))."""
    return np.random.SeedSequence(seed, spawn_key=key)


def stream(seed: int, *key: int) -> np.random.Generator:
    """The generator of one named stream of a run."""
    return np.random.Generator(np.random.PCG64(seed_sequence(seed, *key)))


def perimeter_starts(n: int, half_side: float) -> np.ndarray:
    """n points spread evenly along the perimeter of a square, starting at its corners.

    For n = 4 these are the corners (±h, ±h) in the order (h,h), (h,−h), (−h,−h), (−h,h).
    """
    corners = np.array(
        [
            [half_side, half_side],
            [half_side, -half_side],
            [-half_side, -half_side],
            [-half_side, half_side],
        ]
    )
    side = 2.0 * half_side
    out = np.empty((n, 2))
    for i in range(n):
        arc = 4.0 * side * i / n
        k = min(int(arc // side), 3)
        frac = (arc - k * side) / side
        a, b = corners[k], corners[(k + 1) % 4]
        out[i] = a + (b - a) * frac
    return out


def initial_positions(s: Scenario) -> np.ndarray:
    if s.kind == MULTI:
        return perimeter_starts(s.multi.n_agents, s.multi.start_half_side)
    return np.array(s.single.starts, dtype=float)


def sources(s: Scenario) -> np.ndarray:
    """Source positions, shape (M, 2)."""
    if s.kind != MULTI:
        return np.array([s.single.target], dtype=float)
    m = s.multi
    if m.targets is not None:
        return np.array(m.targets, dtype=float).reshape(-1, 2)
    h = m.target_half_side
    return stream(s.seed, STREAM_TARGETS).uniform(-h, h, size=(m.n_targets, 2))


def formation_edges(n: int = 4) -> list:
    """The complete graph on the square: its four sides and both diagonals."""
    return [(i, j) for i in range(n) for j in range(n) if i < j]


def desired_bearings(starts: np.ndarray) -> np.ndarray:
    """b_ij^d = (p_j − p_i)/‖p_j − p_i‖ of the start, for every ordered pair (zero on i = j)."""
    n = starts.shape[0]
    out = np.zeros((n, n, 2))
    for i in range(n):
        for j in range(n):
            if i != j:
                d = starts[j] - starts[i]
                out[i, j] = d / math.hypot(d[0], d[1])
    return out


def role(s: Scenario, agent: int) -> str:
    """An agent's role, as its status messages name it: an explorer in the multi-source
    scenario, a formation leader or follower in the single-source one."""
    if s.kind == MULTI:
        return "explorer"
    return "leader" if agent in s.single.leaders else "follower"

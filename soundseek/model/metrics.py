"""Run metrics: the single-source convergence time t_s, the multi-source located targets and the
run digest (over the bodies and each agent's state vector, defined here once for every engine).

t_s is the earliest time at which the formation is listening with its centroid within ``ball`` of
the target and stays within until the run ends; the run ends after a ``dwell`` inside the ball
(converged) or at the time limit (not converged). A target is located if it lies within r_tt of
any detection.
"""

from __future__ import annotations

import math

import numpy as np

from soundseek.core.jit import kernel
from soundseek.model.exploration import EXPLORER, new_explorer_state
from soundseek.model.formation import FORMATION, new_formation_state, new_leader_state

T_INSIDE_SINCE, T_TS, T_DONE = range(3)


def new_tracker() -> np.ndarray:
    return np.array([-1.0, -1.0, 0.0])


@kernel
def tick_time(tick, steps_per_period, ts):
    """Sim time of control tick ``tick`` (one expression everywhere, so times compare exactly)."""
    return tick * steps_per_period * ts


@kernel
def convergence_update(tr, t, dist, listening, ball, dwell):
    """Fold one tick into the tracker; returns True when the dwell has been reached."""
    if dist <= ball:
        if tr[0] < 0.0:
            tr[0] = t
            tr[1] = -1.0
        if tr[1] < 0.0 and listening:
            tr[1] = t
        if t - tr[0] >= dwell and tr[1] >= 0.0:
            tr[2] = 1.0
            return True
    else:
        tr[0] = -1.0
        tr[1] = -1.0
    return False


def convergence_result(tr: np.ndarray):
    """(t_s or None, converged)."""
    if tr[T_DONE] == 1.0:
        return float(tr[T_TS]), True
    return None, False


def located_targets(targets, detections, r_tt: float) -> int:
    """How many targets lie within r_tt of at least one detection."""
    targets = np.asarray(targets, dtype=float).reshape(-1, 2)
    dets = np.asarray(detections, dtype=float).reshape(-1, 2)
    if dets.shape[0] == 0 or targets.shape[0] == 0:
        return 0
    d = np.hypot(targets[:, None, 0] - dets[None, :, 0], targets[:, None, 1] - dets[None, :, 1])
    return int(np.sum(d.min(axis=1) <= r_tt))


def centroid_distance(pos, target) -> float:
    cx = float(np.mean(pos[:, 0]))
    cy = float(np.mean(pos[:, 1]))
    return math.hypot(cx - target[0], cy - target[1])


@kernel
def centroid_distance_k(pos, tx, ty):
    """Distance from the centroid of the rows of ``pos`` to (tx, ty)."""
    cx = 0.0
    cy = 0.0
    for a in range(pos.shape[0]):
        cx += pos[a, 0]
        cy += pos[a, 1]
    dx = cx / pos.shape[0] - tx
    dy = cy / pos.shape[0] - ty
    return math.sqrt(dx * dx + dy * dy)


def digest(bodies, agent_states, tick: int) -> str:
    """sha256 of the final state of all bodies ([[px, py, vx, vy], ...]) and agent estimators."""
    import hashlib

    import msgpack

    doc = {
        "tick": int(tick),
        "bodies": [[float(x) for x in b] for b in bodies],
        "agents": [[float(x) for x in a] for a in agent_states],
    }
    return hashlib.sha256(msgpack.packb(doc, use_bin_type=True)).hexdigest()


def explorer_vector(e, a, noise_consumed, escape_consumed) -> list:
    """The state vector of explorer a (row a of its state table ``e``) that enters the run digest:
    its :data:`~soundseek.model.exploration.EXPLORER` fields in order, then its stream positions."""
    return list(e[a].tolist()) + [float(noise_consumed), float(escape_consumed)]


def leader_vector(f, lead, a, noise_consumed) -> list:
    """The state vector of formation leader a that enters the run digest: the formation's fields,
    its reference (row a of ``lead``), then its noise position."""
    return list(f[0].tolist()) + list(lead[a].tolist()) + [float(noise_consumed)]


def switches_of(role: str, vector) -> int | None:
    """The mode switches counted in a digest state vector of ``role`` (None for a follower)."""
    if role == "follower":
        return None
    names = (EXPLORER if role == "explorer" else FORMATION).names
    return int(vector[names.index("switches")])


def state_lengths() -> dict:
    """role -> the length of its digest state vector (the ``state`` of its final message)."""
    return {
        "explorer": len(explorer_vector(new_explorer_state((0.0, 0.0), 0), 0, 0, 0)),
        "leader": len(leader_vector(new_formation_state(), new_leader_state([(0.0, 0.0)]), 0, 0)),
        "follower": 0,
    }

"""Scenario 1: one estimator and one mode for the bearing-rigid square, and the leaders' references.

Every leader runs :func:`formation_tick` on the same shared readings, so any leader can coordinate
and the other takes over at once. A tick consumes the readings taken since the last one: if the
formation is moving, it first checks ‖p_c − p_c,meas‖ ≥ μ_s (and, on a switch, takes the reading at
the switch as the first of the new phase); while listening it folds readings in until
P ≤ P_thresh and 1/K ≤ K_thresh, then starts moving along μ_θ from the current centroid. The
formation's state is one :data:`FORMATION` record, each leader's reference a :data:`REFERENCE`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from soundseek.core.jit import kernel
from soundseek.model.control import pd_command
from soundseek.model.estimation import ESTIMATE, listening_done, rbe_update, reset
from soundseek.model.measurement import formation_measurement, noisy
from soundseek.model.modes import LISTENING, MOVEMENT, TO_LISTENING, TO_MOVEMENT

#: the formation's state: its mode, estimate, centroid at the last listening end p_c,meas, the
#: direction of motion (cos μ_θ, sin μ_θ), its switch count and the switch of its last tick
FORMATION = np.dtype(
    [("mode", np.float64)]
    + ESTIMATE.descr
    + [(name, np.float64) for name in ("pcx", "pcy", "dirx", "diry", "switches", "just")],
    align=True,
)
#: a leader's reference [p_d, ṗ_d]
REFERENCE = np.dtype([(name, np.float64) for name in ("pdx", "pdy", "vdx", "vdy")], align=True)


def new_formation_state() -> np.ndarray:
    """The formation's state (a one-element :data:`FORMATION` array), listening."""
    f = np.zeros(1, dtype=FORMATION)
    f[0]["mode"] = LISTENING
    reset(f[0])
    return f


def new_leader_state(starts) -> np.ndarray:
    """The references of leaders starting at ``starts`` (one row each), at rest."""
    lead = np.zeros(len(starts), dtype=REFERENCE)
    for a, p in enumerate(starts):
        lead[a]["pdx"], lead[a]["pdy"] = p[0], p[1]
    return lead


class Report(NamedTuple):
    """What a leader node reads of the formation's state after its tick."""

    mode: float
    mu_s: float
    P: float
    mx: float
    my: float
    switches: float
    switched: bool  #: the tick switched mode


@kernel
def _report(f):
    x = f[0]
    return x["mode"], x["mu_s"], x["P"], x["mx"], x["my"], x["switches"], x["just"] != 0.0


def formation_report(f) -> Report:
    """The :class:`Report` of the formation's state ``f``."""
    return tuple.__new__(Report, _report(f))


@kernel
def centroid(pos):
    """Mean of the rows of ``pos`` (4 × 2)."""
    cx = 0.0
    cy = 0.0
    for a in range(pos.shape[0]):
        cx += pos[a, 0]
        cy += pos[a, 1]
    return cx / pos.shape[0], cy / pos.shape[0]


@kernel
def formation_switch_due(f, pos):
    """The movement→listening condition ‖p_c − p_c,meas‖ ≥ μ_s at positions ``pos`` (4 × 2)."""
    x = f[0]
    if x["mode"] != MOVEMENT:
        return False
    cx, cy = centroid(pos)
    dx = cx - x["pcx"]
    dy = cy - x["pcy"]
    return math.sqrt(dx * dx + dy * dy) >= x["mu_s"]


@kernel
def formation_tick(f, intens, pos, valid, m, z, eps, npos, prm):
    """Advance the formation's mode machine over one tick's readings; returns the new noise index.

    ``f`` is the formation's state (:func:`new_formation_state`); ``intens[j, a]`` and
    ``pos[j, a]`` are agent a's mean intensity and position at reading j < m (the last reading is
    the current state); ``valid[j]`` is False where a member's reading is missing; ``z``/``eps``
    is the noise window read from ``npos``; ``prm`` is the scenario's ``kernel_params``.
    """
    if formation_coast(f, pos, valid, m):
        return npos
    return formation_listen(f, intens, pos, valid, m, z, eps, npos, prm)


@kernel
def formation_coast(f, pos, valid, m):
    """The common tick: moving with no switch due (True then; nothing else to do).

    Without the current reading of every member (one is lost) the formation stops to listen.
    """
    f[0]["just"] = 0.0
    return f[0]["mode"] == MOVEMENT and valid[m - 1] and not formation_switch_due(f, pos[m - 1])


@kernel
def formation_listen(f, intens, pos, valid, m, z, eps, npos, prm):
    """The listening part of a tick (entered on a movement→listening switch or while listening)."""
    x = f[0]
    p = prm[0]
    start = 0
    if x["mode"] == MOVEMENT:  # the switch is due (or a member is lost): listen now
        x["mode"] = LISTENING
        x["just"] = TO_LISTENING
        x["switches"] += 1.0
        reset(x)
        start = m - 1
    for j in range(start, m):
        if not valid[j]:
            continue
        s, th = formation_measurement(intens[j], pos[j], p["alpha"])
        s_n, th_n = noisy(s, th, z[npos], eps[npos], p["sigma"])
        npos += 1
        rbe_update(x, s_n, th_n, p["sigma2"], p["k_theta"])
        if listening_done(x, p["p_thresh"], p["k_thresh"]):
            cx, cy = centroid(pos[m - 1])
            mu_th = math.atan2(x["my"], x["mx"])
            x["mode"] = MOVEMENT
            x["just"] = TO_MOVEMENT
            x["switches"] += 1.0
            x["pcx"] = cx
            x["pcy"] = cy
            x["dirx"] = math.cos(mu_th)
            x["diry"] = math.sin(mu_th)
            break
    return npos


@kernel
def leader_command(lead, a, f, px, py, vx, vy, prm):
    """Leader a's reference update for this tick and its PD command (u_x, u_y).

    ``lead[a]`` is its reference (a :data:`REFERENCE` record). At a switch the reference restarts
    where the leader is; while moving it advances at ṗ_d = c (cos μ_θ, sin μ_θ); while listening
    it stays frozen.
    """
    r = lead[a]
    x = f[0]
    p = prm[0]
    if x["just"] == TO_MOVEMENT:
        r["pdx"] = px
        r["pdy"] = py
        r["vdx"] = p["c"] * x["dirx"]
        r["vdy"] = p["c"] * x["diry"]
    elif x["just"] == TO_LISTENING:
        r["pdx"] = px
        r["pdy"] = py
        r["vdx"] = 0.0
        r["vdy"] = 0.0
    elif x["mode"] == MOVEMENT:
        r["pdx"] += r["vdx"] * p["dt"]
        r["pdy"] += r["vdy"] * p["dt"]
    return pd_command(px, py, vx, vy, r["pdx"], r["pdy"], r["vdx"], r["vdy"], p["kp"], p["kd"])

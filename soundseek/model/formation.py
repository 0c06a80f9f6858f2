"""Scenario 1: one estimator and one mode for the bearing-rigid square, and the leaders' references.

Every leader runs :func:`formation_tick` on the same shared readings, so any leader can coordinate
and the other takes over at once. A tick consumes the readings taken since the last one: if the
formation is moving, it first checks ‖p_c − p_c,meas‖ ≥ μ_s (and, on a switch, takes the reading at
the switch as the first of the new phase); while listening it folds readings in until
P ≤ P_thresh and 1/K ≤ K_thresh, then starts moving along μ_θ from the current centroid.
"""
from __future__ import annotations

import math

import numpy as np

from soundseek.model.control import pd_command
from soundseek.model.estimation import listening_done, rbe_update, reset
from soundseek.model.measurement import formation_measurement, noisy
from soundseek.model.modes import LISTENING, MOVEMENT, TO_LISTENING, TO_MOVEMENT
from soundseek.core.jit import kernel

# fields of the formation state array
F_MODE, F_MU, F_P, F_MX, F_MY, F_PCX, F_PCY, F_DIRX, F_DIRY, F_SWITCHES, F_JUST = range(11)
F_SIZE = 11
# fields of a leader's reference state
L_PDX, L_PDY, L_VDX, L_VDY = range(4)


def new_formation_state() -> np.ndarray:
    f = np.zeros(F_SIZE)
    f[F_MODE] = LISTENING
    reset(f[F_MU:F_MY + 1])
    return f


def new_leader_state(p) -> np.ndarray:
    return np.array([p[0], p[1], 0.0, 0.0])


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
    if f[F_MODE] != MOVEMENT:
        return False
    cx, cy = centroid(pos)
    dx = cx - f[F_PCX]
    dy = cy - f[F_PCY]
    return math.sqrt(dx * dx + dy * dy) >= f[F_MU]


@kernel
def formation_tick(f, intens, pos, valid, m, z, eps, npos, sigma, sigma2, k_theta, alpha,
                   p_thresh, k_thresh):
    """Advance the formation's mode machine over one tick's readings; returns the new noise index.

    ``intens[j, a]`` and ``pos[j, a]`` are agent a's mean intensity and position at reading
    j < m (the last reading is the current state); ``valid[j]`` is False where a member's
    reading is missing. The estimate lives in ``f[F_MU:F_MY+1]``.
    """
    if formation_coast(f, pos, valid, m):
        return npos
    return formation_listen(f, intens, pos, valid, m, z, eps, npos, sigma, sigma2, k_theta, alpha,
                            p_thresh, k_thresh)


@kernel
def formation_coast(f, pos, valid, m):
    """The common tick: moving with no switch due (True then; nothing else to do).

    Without the current reading of every member (one is lost) the formation stops to listen.
    """
    f[F_JUST] = 0.0
    return f[F_MODE] == MOVEMENT and valid[m - 1] and not formation_switch_due(f, pos[m - 1])


@kernel
def formation_listen(f, intens, pos, valid, m, z, eps, npos, sigma, sigma2, k_theta, alpha,
                     p_thresh, k_thresh):
    """The listening part of a tick (entered on a movement→listening switch or while listening)."""
    start = 0
    if f[F_MODE] == MOVEMENT:          # the switch is due (or a member is lost): listen now
        f[F_MODE] = LISTENING
        f[F_JUST] = TO_LISTENING
        f[F_SWITCHES] += 1.0
        reset(f[F_MU:F_MY + 1])
        start = m - 1
    for j in range(start, m):
        if not valid[j]:
            continue
        s, th = formation_measurement(intens[j], pos[j], alpha)
        s_n, th_n = noisy(s, th, z[npos], eps[npos], sigma)
        npos += 1
        rbe_update(f[F_MU:F_MY + 1], s_n, th_n, sigma2, k_theta)
        if listening_done(f[F_MU:F_MY + 1], p_thresh, k_thresh):
            cx, cy = centroid(pos[m - 1])
            mu_th = math.atan2(f[F_MY], f[F_MX])
            f[F_MODE] = MOVEMENT
            f[F_JUST] = TO_MOVEMENT
            f[F_SWITCHES] += 1.0
            f[F_PCX] = cx
            f[F_PCY] = cy
            f[F_DIRX] = math.cos(mu_th)
            f[F_DIRY] = math.sin(mu_th)
            break
    return npos


@kernel
def leader_command(lead, a, f, px, py, vx, vy, c, kp, kd, dt):
    """Leader a's reference update for this tick and its PD command (u_x, u_y).

    ``lead[a]`` is its reference [p_d, ṗ_d]. At a switch the reference restarts where the leader
    is; while moving it advances at ṗ_d = c (cos μ_θ, sin μ_θ); while listening it stays frozen.
    """
    if f[F_JUST] == TO_MOVEMENT:
        lead[a, 0] = px
        lead[a, 1] = py
        lead[a, 2] = c * f[F_DIRX]
        lead[a, 3] = c * f[F_DIRY]
    elif f[F_JUST] == TO_LISTENING:
        lead[a, 0] = px
        lead[a, 1] = py
        lead[a, 2] = 0.0
        lead[a, 3] = 0.0
    elif f[F_MODE] == MOVEMENT:
        lead[a, 0] += lead[a, 2] * dt
        lead[a, 1] += lead[a, 3] * dt
    return pd_command(px, py, vx, vy, lead[a, 0], lead[a, 1], lead[a, 2], lead[a, 3], kp, kd)

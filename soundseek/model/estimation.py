"""Recursive Bayesian estimation of the step length and the DoA during a listening phase.

Step: a Gaussian product, P_{k+1} = σ_d² P_k/(σ_d² + P_k), μ_{s,k+1} = (s̃ P_k + μ_s σ_d²)/(σ_d² + P_k)
(SPEC.md's corrected eq. step_mean). DoA: a von Mises product kept as the vector
m = K (cos μ_θ, sin μ_θ), each measurement adding k_θ (cos θ̃, sin θ̃). A reset sets P = ∞, m = 0.
The estimator state is the array ``[μ_s, P, m_x, m_y]``; the classes wrap the plain functions.
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from soundseek.core.jit import kernel

MU_S, P_VAR, MX, MY = 0, 1, 2, 3


@kernel
def step_update(mu, p, s, sigma2):
    """One step-length update; from a reset (P = ∞) it gives μ_s = s̃, P = σ_d²."""
    if math.isinf(p):
        return s, sigma2
    denom = sigma2 + p
    return (s * p + mu * sigma2) / denom, sigma2 * p / denom


@kernel
def doa_update(mx, my, theta, k_theta):
    """One DoA update of the vector m = K (cos μ_θ, sin μ_θ)."""
    return mx + k_theta * math.cos(theta), my + k_theta * math.sin(theta)


@kernel
def reset(est):
    est[0] = 0.0
    est[1] = np.inf
    est[2] = 0.0
    est[3] = 0.0


@kernel
def rbe_update(est, s, theta, sigma2, k_theta):
    """Fold one measurement (s̃, θ̃) into the state ``est`` (in place)."""
    est[0], est[1] = step_update(est[0], est[1], s, sigma2)
    est[2], est[3] = doa_update(est[2], est[3], theta, k_theta)


@kernel
def concentration(est):
    """K = ‖m‖."""
    return math.sqrt(est[2] * est[2] + est[3] * est[3])


@kernel
def doa_mean(est):
    """μ_θ = atan2(m_y, m_x)."""
    return math.atan2(est[3], est[2])


@kernel
def done_condition(p, mx, my, p_thresh, k_thresh):
    """The listening→movement condition P ≤ P_thresh and 1/K ≤ K_thresh, K = ‖(m_x, m_y)‖."""
    k = math.sqrt(mx * mx + my * my)
    return p <= p_thresh and k > 0.0 and 1.0 / k <= k_thresh


@kernel
def listening_done(est, p_thresh, k_thresh):
    """The listening→movement condition on an estimator state array."""
    return done_condition(est[1], est[2], est[3], p_thresh, k_thresh)


@kernel
def rbe_update_row(tab, row, col, s, theta, sigma2, k_theta):
    """:func:`rbe_update` on the state stored at ``tab[row, col:col+4]``; returns the done flag
    inputs (P, m_x, m_y)."""
    mu, p = step_update(tab[row, col], tab[row, col + 1], s, sigma2)
    mx, my = doa_update(tab[row, col + 2], tab[row, col + 3], theta, k_theta)
    tab[row, col] = mu
    tab[row, col + 1] = p
    tab[row, col + 2] = mx
    tab[row, col + 3] = my
    return p, mx, my


@kernel
def reset_row(tab, row, col):
    """:func:`reset` of the state stored at ``tab[row, col:col+4]``."""
    tab[row, col] = 0.0
    tab[row, col + 1] = np.inf
    tab[row, col + 2] = 0.0
    tab[row, col + 3] = 0.0


class StepEstimator:
    """The step-length RBE as an object; ``update(None)`` is a missing measurement (no change)."""

    def __init__(self, sigma_d2: float) -> None:
        self.sigma_d2 = float(sigma_d2)
        self.reset()

    def reset(self) -> None:
        self.mu, self.P = 0.0, math.inf

    def update(self, s: Optional[float]) -> None:
        if s is None:
            return
        self.mu, self.P = step_update(self.mu, self.P, float(s), self.sigma_d2)


class DoaEstimator:
    """The DoA RBE as an object; ``update(None)`` is a missing measurement (no change)."""

    def __init__(self, k_theta: float) -> None:
        self.k_theta = float(k_theta)
        self.reset()

    def reset(self) -> None:
        self.mx, self.my = 0.0, 0.0

    def update(self, theta: Optional[float]) -> None:
        if theta is None:
            return
        self.mx, self.my = doa_update(self.mx, self.my, float(theta), self.k_theta)

    @property
    def K(self) -> float:
        return math.hypot(self.mx, self.my)

    @property
    def mu(self) -> float:
        return math.atan2(self.my, self.mx)

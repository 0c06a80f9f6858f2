"""Recursive Bayesian estimation of the step length and the DoA during a listening phase.

Step: a Gaussian product, P_{k+1} = σ_d² P_k/(σ_d² + P_k), μ_{s,k+1} = (s̃ P_k + μ_s σ_d²)/(σ_d² + P_k)
(SPEC.md's corrected eq. step_mean). DoA: a von Mises product kept as the vector
m = K (cos μ_θ, sin μ_θ), each measurement adding k_θ (cos θ̃, sin θ̃). A reset sets P = ∞, m = 0.
The estimator state is a record with the fields of :data:`ESTIMATE` (explorers and the formation
carry them in their own state records); the classes wrap the plain functions.
"""

from __future__ import annotations

import math

import numpy as np

from soundseek.core.jit import kernel

#: the estimator state: μ_s, P, m = (m_x, m_y)
ESTIMATE = np.dtype(
    [("mu_s", np.float64), ("P", np.float64), ("mx", np.float64), ("my", np.float64)], align=True
)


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
    """Reset the record ``est``: μ_s = 0, P = ∞, m = 0."""
    est["mu_s"] = 0.0
    est["P"] = np.inf
    est["mx"] = 0.0
    est["my"] = 0.0


@kernel
def rbe_update(est, s, theta, sigma2, k_theta):
    """Fold one measurement (s̃, θ̃) into the record ``est`` (in place)."""
    est["mu_s"], est["P"] = step_update(est["mu_s"], est["P"], s, sigma2)
    est["mx"], est["my"] = doa_update(est["mx"], est["my"], theta, k_theta)


@kernel
def concentration(est):
    """K = ‖m‖."""
    return math.sqrt(est["mx"] * est["mx"] + est["my"] * est["my"])


@kernel
def doa_mean(est):
    """μ_θ = atan2(m_y, m_x)."""
    return math.atan2(est["my"], est["mx"])


@kernel
def done_condition(p, mx, my, p_thresh, k_thresh):
    """The listening→movement condition P ≤ P_thresh and 1/K ≤ K_thresh, K = ‖(m_x, m_y)‖."""
    k = math.sqrt(mx * mx + my * my)
    return p <= p_thresh and k > 0.0 and 1.0 / k <= k_thresh


@kernel
def listening_done(est, p_thresh, k_thresh):
    """The listening→movement condition on the record ``est``."""
    return done_condition(est["P"], est["mx"], est["my"], p_thresh, k_thresh)


class StepEstimator:
    """The step-length RBE as an object; ``update(None)`` is a missing measurement (no change)."""

    def __init__(self, sigma_d2: float) -> None:
        self.sigma_d2 = float(sigma_d2)
        self.reset()

    def reset(self) -> None:
        self.mu, self.P = 0.0, math.inf

    def update(self, s: float | None) -> None:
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

    def update(self, theta: float | None) -> None:
        if theta is None:
            return
        self.mx, self.my = doa_update(self.mx, self.my, float(theta), self.k_theta)

    @property
    def K(self) -> float:
        return math.hypot(self.mx, self.my)

    @property
    def mu(self) -> float:
        return math.atan2(self.my, self.mx)

"""Control laws: the PD tracker of leaders and explorers, and the bearing-formation law of followers.

Leaders/explorers: u = K_d (ṗ_d − ṗ) + K_p (p_d − p) (eq. leaders_control).
Followers: u_i = −Σ_j P_{b_ij^d} (k_d (ṗ_i − ṗ_j) + k_p (p_i − p_j)), P_b = I − b bᵀ
(eq. followers_control). Relative states come as (p_j − p_i, ṗ_j − ṗ_i), as a robot's
onboard relative sensing gives them.
"""

from __future__ import annotations

from soundseek.core.jit import kernel


@kernel
def pd_command(px, py, vx, vy, pdx, pdy, vdx, vdy, kp, kd):
    """(u_x, u_y) of the PD tracker."""
    return kd * (vdx - vx) + kp * (pdx - px), kd * (vdy - vy) + kp * (pdy - py)


@kernel
def bearing_command(rel_p, rel_v, bearings, kp, kd):
    """(u_x, u_y) of a follower from its neighbours' relative states and desired bearings."""
    ux = 0.0
    uy = 0.0
    for j in range(rel_p.shape[0]):
        ex = kd * (-rel_v[j, 0]) + kp * (-rel_p[j, 0])
        ey = kd * (-rel_v[j, 1]) + kp * (-rel_p[j, 1])
        bx = bearings[j, 0]
        by = bearings[j, 1]
        ux -= (1.0 - bx * bx) * ex - bx * by * ey
        uy -= -bx * by * ex + (1.0 - by * by) * ey
    return ux, uy

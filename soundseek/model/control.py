"""Control laws: the PD tracker of leaders and explorers, and the bearing-formation law of followers.

Leaders/explorers: u = K_d (ṗ_d − ṗ) + K_p (p_d − p) (eq. leaders_control).
Followers: u_i = −Σ_j P_{b_ij^d} (k_d (ṗ_i − ṗ_j) + k_p (p_i − p_j)), P_b = I − b bᵀ
(eq. followers_control). Relative states come as (p_j − p_i, ṗ_j − ṗ_i), as a robot's
onboard relative sensing gives them. When the data are n control periods old, the PD tracker acts on
the state predicted for when its command acts (:func:`late_pd_command`).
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


@kernel
def predicted_state(px, py, vx, vy, ring, head, n, dt):
    """The state ``n`` control periods on from (p, ṗ), under the commands of ``ring`` (rows
    (u_x, u_y), the newest at ``head − 1``, wrapping), the oldest of the ``n`` newest first:
    p += ṗ·dt + u·dt²/2, ṗ += u·dt per period. It is where the body will be when a command
    computed from data ``n`` periods old acts (the world holds those ``n`` commands meanwhile)."""
    m = ring.shape[0]
    n = min(n, m)
    for j in range(n):
        k = (head - n + j) % m
        ux = ring[k, 0]
        uy = ring[k, 1]
        px += vx * dt + 0.5 * ux * dt * dt
        py += vy * dt + 0.5 * uy * dt * dt
        vx += ux * dt
        vy += uy * dt
    return px, py, vx, vy


@kernel
def late_pd_command(px, py, vx, vy, pdx, pdy, vdx, vdy, kp, kd, ring, head, n, dt):
    """The PD tracker's command for data ``n`` periods old: it acts on the state predicted for
    the period in which the command will act (:func:`predicted_state`) and on the reference
    there (p_d + ṗ_d·n·dt), so that its derivative term damps the velocity the body will have,
    not the one it had (a Smith predictor on the double integrator). ``n`` = 0: :func:`pd_command`."""
    if n <= 0:
        return pd_command(px, py, vx, vy, pdx, pdy, vdx, vdy, kp, kd)
    qx, qy, wx, wy = predicted_state(px, py, vx, vy, ring, head, n, dt)
    tau = n * dt
    return pd_command(qx, qy, wx, wy, pdx + vdx * tau, pdy + vdy * tau, vdx, vdy, kp, kd)

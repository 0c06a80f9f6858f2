"""Tests for soundseek.model.control and soundseek.model.dynamics: the PD tracker, the bearing law, the bodies.

Covers pd_command and bearing_command on hand-computed states, that the bearing projector removes
the component along the bearing, that the square formation keeps its bearings while the leaders
move at c = 0.2 m/s (simulated with the engine's kernels: leader PD on a moving reference, followers
with batch.follower_command, soundseek.model.dynamics.euler_step), against a bound derived from the linear
error dynamics, and forward Euler for constant u against the closed form.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from soundseek.core import initial
from soundseek.core.params import SingleSource
from soundseek.model.control import bearing_command, pd_command
from soundseek.model.dynamics import brake, euler_step
from soundseek.runtime.engines.batch import follower_command

finite = st.floats(-100, 100)


# --------------------------------------------------------------------------------------------
# control laws on known states
# --------------------------------------------------------------------------------------------


def test_pd_command_by_hand():
    # u = K_d (ṗ_d − ṗ) + K_p (p_d − p)
    # p = (1, 2), ṗ = (0.5, −1), p_d = (3, −1), ṗ_d = (0.2, 0)
    ux, uy = pd_command(1.0, 2.0, 0.5, -1.0, 3.0, -1.0, 0.2, 0.0, 10.0, 10.0)
    assert ux == pytest.approx(10 * (0.2 - 0.5) + 10 * (3 - 1), abs=1e-13)  # 17
    assert uy == pytest.approx(10 * (0.0 + 1.0) + 10 * (-1 - 2), abs=1e-13)  # −20
    assert (ux, uy) == pytest.approx((17.0, -20.0), abs=1e-13)
    # distinct gains catch a swap of K_p and K_d: K_p = 2, K_d = 5
    ux, uy = pd_command(1.0, 2.0, 0.5, -1.0, 3.0, -1.0, 0.2, 0.0, 2.0, 5.0)
    assert (ux, uy) == pytest.approx((5 * -0.3 + 2 * 2, 5 * 1 + 2 * -3), abs=1e-13)  # (2.5, −1)
    # on the reference: no command
    assert pd_command(4.0, 5.0, 0.1, 0.2, 4.0, 5.0, 0.1, 0.2, 10.0, 10.0) == (0.0, 0.0)


def test_bearing_command_by_hand():
    # u = −Σ_j P_b (k_d (ṗ_i − ṗ_j) + k_p (p_i − p_j)), P_b = I − b bᵀ; inputs are p_j − p_i, ṗ_j − ṗ_i
    kp, kd = 2.0, 5.0
    # neighbour 1: b = (1, 0), p_j − p_i = (2, 3), ṗ_j − ṗ_i = (0.5, −1)
    #   e = kd·(−0.5, 1) + kp·(−2, −3) = (−6.5, −1); P_b e = (0, −1); u = (0, 1)
    rel_p = np.array([[2.0, 3.0]])
    rel_v = np.array([[0.5, -1.0]])
    b = np.array([[1.0, 0.0]])
    assert bearing_command(rel_p, rel_v, b, kp, kd) == pytest.approx((0.0, 1.0), abs=1e-14)
    # plus neighbour 2: b = (1, 1)/√2, p_j − p_i = (1, −1), ṗ_j − ṗ_i = 0
    #   e = kp·(−1, 1) = (−2, 2); P_b = ½[[1, −1], [−1, 1]]; P_b e = (−2, 2); u2 = (2, −2)
    rel_p = np.array([[2.0, 3.0], [1.0, -1.0]])
    rel_v = np.array([[0.5, -1.0], [0.0, 0.0]])
    b = np.array([[1.0, 0.0], [1 / math.sqrt(2), 1 / math.sqrt(2)]])
    assert bearing_command(rel_p, rel_v, b, kp, kd) == pytest.approx((2.0, -1.0), abs=1e-14)
    # no neighbours: no command
    assert bearing_command(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2)), kp, kd) == (0, 0)


@settings(max_examples=100, deadline=None, derandomize=True, database=None)
@given(
    ang=st.floats(-math.pi, math.pi),
    a=finite,
    c=finite,
    rp=st.tuples(finite, finite),
    rv=st.tuples(finite, finite),
    kp=st.floats(0.1, 50),
    kd=st.floats(0.1, 50),
)
def test_bearing_projector(ang, a, c, rp, rv, kp, kd):
    b = np.array([[math.cos(ang), math.sin(ang)]])
    scale = kp * (abs(a) + math.hypot(*rp)) + kd * (abs(c) + math.hypot(*rv)) + 1.0
    # relative state along the bearing: the projector removes it entirely
    ux, uy = bearing_command(a * b, c * b, b, kp, kd)
    assert math.hypot(ux, uy) <= 1e-13 * scale
    # any relative state: the command has no component along the bearing, and it equals
    # −P_b e for the error e = k_d(ṗ_i − ṗ_j) + k_p(p_i − p_j)
    rel_p, rel_v = np.array([rp]), np.array([rv])
    ux, uy = bearing_command(rel_p, rel_v, b, kp, kd)
    assert abs(ux * b[0, 0] + uy * b[0, 1]) <= 1e-13 * scale
    e = -kd * rel_v[0] - kp * rel_p[0]
    proj = np.eye(2) - np.outer(b[0], b[0])
    assert np.allclose((ux, uy), -proj @ e, rtol=0, atol=1e-12 * scale)
    # adding a component along b to the relative state changes nothing
    u2 = bearing_command(rel_p + a * b, rel_v + c * b, b, kp, kd)
    assert np.allclose(u2, (ux, uy), rtol=0, atol=1e-12 * scale)


# --------------------------------------------------------------------------------------------
# the formation keeps its bearings while it moves
# --------------------------------------------------------------------------------------------


def simulate_formation(direction, t_end, c=0.2, k=10.0, ts=1e-3):
    """Leaders 1, 3 track p_d(t) = p(0) + c t (cos, sin) with the PD law; followers 2, 4 use the
    bearing law over the complete graph (batch.follower_command); forward Euler at T_s.
    Returns the positions at every step, shape (steps + 1, 4, 2)."""
    pos = np.array(SingleSource().starts, dtype=float)
    start = pos.copy()
    vel = np.zeros_like(pos)
    u = np.zeros_like(pos)
    bd = initial.desired_bearings(start)
    rel_p, rel_v, b = np.empty((3, 2)), np.empty((3, 2)), np.empty((3, 2))
    vdx, vdy = c * math.cos(direction), c * math.sin(direction)
    steps = int(round(t_end / ts))
    out = np.empty((steps + 1, 4, 2))
    out[0] = pos
    for n in range(steps):
        t = n * ts
        for a in range(4):
            if a in (0, 2):
                u[a] = pd_command(
                    pos[a, 0],
                    pos[a, 1],
                    vel[a, 0],
                    vel[a, 1],
                    start[a, 0] + vdx * t,
                    start[a, 1] + vdy * t,
                    vdx,
                    vdy,
                    k,
                    k,
                )
            else:
                u[a] = follower_command(pos, vel, bd, a, k, k, rel_p, rel_v, b)
        euler_step(pos, vel, u, ts)
        out[n + 1] = pos
    return out


def max_bearing_error(traj, bd):
    worst = 0.0
    for i in range(4):
        for j in range(4):
            if i == j:
                continue
            d = traj[:, j] - traj[:, i]
            cur = d / np.linalg.norm(d, axis=1)[:, None]
            cross = cur[:, 0] * bd[i, j, 1] - cur[:, 1] * bd[i, j, 0]
            dot = cur @ bd[i, j]
            worst = max(worst, float(np.max(np.abs(np.arctan2(cross, dot)))))
    return worst


def bearing_error_bound(c=0.2, k=10.0):
    """A bound on the bearing error from the linear error dynamics (continuous time).

    Leaders: e = p_d − p obeys ë + k ė + k e = 0, e(0) = 0, ė(0) = c·dir: both leaders have the same
    error, so they translate by one common x(t) and their bearing is kept exactly. Roots
    s1,2 = (−k ± √(k² − 4k))/2; ė(t) = c (s1 e^{s1 t} − s2 e^{s2 t})/(s1 − s2). ẋ = c − ė rises from 0,
    overshoots c (ė < 0 after the peak of e) and settles, so ∫|ẍ| dt = c + 2|min ė|, the minimum of
    ė being at t2 = 2 ln(s2/s1)/(s1 − s2).
    Followers: δ_f = p_f − p_f(0) − x obeys δ̈ + k M δ̇ + k M δ = −ẍ (both followers), because the
    projectors annihilate the desired relative positions; M is the 4×4 grounded bearing Laplacian.
    Each mode (eigenvalue λ of M) has impulse response h ≥ 0 with sup h ≤ 1/(kλ) when overdamped
    (kλ ≥ 4: h' ≤ e^{−kλ t}), so ‖δ‖ ≤ √2 ∫|ẍ| / (k λ_min). A pair's bearing turns by at most
    asin(√2 ‖δ‖ / (d_min − √2 ‖δ‖)), d_min = 2 the shortest side.
    """
    disc = math.sqrt(k * k - 4 * k)
    s1, s2 = (-k + disc) / 2, (-k - disc) / 2
    t2 = 2 * math.log(s2 / s1) / (s1 - s2)
    min_edot = c * (s1 * math.exp(s1 * t2) - s2 * math.exp(s2 * t2)) / (s1 - s2)
    assert min_edot < 0
    int_acc = c + 2 * abs(min_edot)
    start = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0]])
    bd = initial.desired_bearings(start)
    followers = [1, 3]
    m = np.zeros((4, 4))
    for fi, f in enumerate(followers):
        for j in range(4):
            if j == f:
                continue
            proj = np.eye(2) - np.outer(bd[f, j], bd[f, j])
            m[2 * fi : 2 * fi + 2, 2 * fi : 2 * fi + 2] += proj
            if j in followers:
                fj = followers.index(j)
                m[2 * fi : 2 * fi + 2, 2 * fj : 2 * fj + 2] -= proj
    lam = np.linalg.eigvalsh(m)
    assert lam.min() > 0 and k * lam.min() >= 4  # stable and every mode overdamped
    delta = math.sqrt(2) * int_acc / (k * lam.min())
    return math.asin(math.sqrt(2) * delta / (2.0 - math.sqrt(2) * delta))


@pytest.mark.parametrize("direction", [math.atan2(40, 30), -2.0, math.pi / 2])
def test_formation_keeps_bearings_while_moving(direction):
    t_end = 8.0
    traj = simulate_formation(direction, t_end)
    bd = initial.desired_bearings(traj[0])
    bound = bearing_error_bound()
    # discretisation: forward Euler at T_s changes the response by O(k T_s) ≈ 1 % relative
    err = max_bearing_error(traj, bd)
    assert err <= 1.02 * bound, (err, bound)
    assert bound < 0.05
    # it did move: the centroid travelled c t minus the lag, which decays like e^{s1 t}: the leaders'
    # e(8 s) = c/(s1 − s2)(e^{8 s1} − e^{8 s2}) ≈ 3e-6 m, the followers' lag likewise
    cent = traj.mean(axis=1)
    moved = cent[-1] - cent[0]
    assert np.linalg.norm(moved) == pytest.approx(0.2 * t_end, abs=1e-4)
    assert (
        abs(math.atan2(moved[1], moved[0]) - direction) < 1e-3
        or abs(abs(math.atan2(moved[1], moved[0]) - direction) - 2 * math.pi) < 1e-3
    )
    # the leaders' bearing is exact (identical error dynamics), the shape's size kept too
    lead = traj[:, 2] - traj[:, 0]
    assert np.max(np.abs(lead - lead[0])) < 1e-9
    assert np.allclose(np.linalg.norm(traj[-1, 1] - traj[-1, 3]), 2 * math.sqrt(2), atol=0.05)


def test_formation_bearing_error_decays_after_transient():
    # once the leaders move at constant speed the followers converge: the bearing error over the
    # last second is far below the transient bound: the slowest mode (kλ_min = 10) and the
    # leaders' acceleration both decay like e^{s1 t}, s1 = −1.127, so after 9 s the error is down by
    # ~ t e^{s1 t} ≈ 4e-4
    traj = simulate_formation(0.3, 10.0)
    bd = initial.desired_bearings(traj[0])
    assert max_bearing_error(traj[-1000:], bd) < 1e-3 * bearing_error_bound() + 1e-6


def test_formation_at_rest_stays_put():
    pos = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0]])
    vel = np.zeros_like(pos)
    bd = initial.desired_bearings(pos)
    rel = [np.empty((3, 2)) for _ in range(3)]
    for a in (1, 3):
        # zero up to rounding: |k_p (p_i − p_j)| ≤ 29 and the bearings 1/√2 are inexact
        assert follower_command(pos, vel, bd, a, 10.0, 10.0, *rel) == pytest.approx(
            (0, 0), abs=1e-13
        )
    # a scaled (same bearings) square is also at rest: bearing formations are scale-free
    assert follower_command(3 * pos, vel, bd, 1, 10.0, 10.0, *rel) == pytest.approx(
        (0, 0), abs=3e-13
    )


# --------------------------------------------------------------------------------------------
# double integrator
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("ts", [1e-3, 1e-2])
def test_euler_step_constant_u_closed_form(ts):
    # v_n = v0 + n u T; p_n = p0 + Σ_{k=1..n} v_k T = p0 + v0 t + u T² n(n+1)/2, t = nT,
    # i.e. p_n = p0 + v0 t + u t²/2 + u T t/2: the Euler error is exactly u T t/2 (velocity exact).
    p0 = np.array([[1.0, -2.0], [0.0, 0.0], [5.0, 3.0]])
    v0 = np.array([[0.5, 0.25], [-1.0, 2.0], [0.0, 0.0]])
    u = np.array([[0.2, -0.4], [1.0, 0.0], [-3.0, 7.0]])
    pos, vel = p0.copy(), v0.copy()
    n = 2000
    for _ in range(n):
        euler_step(pos, vel, u, ts)
    t = n * ts
    assert np.allclose(vel, v0 + u * t, rtol=0, atol=1e-12 * (1 + t))
    exact = p0 + v0 * t + u * t * t / 2
    err = pos - exact
    assert np.allclose(err, u * ts * t / 2, rtol=0, atol=1e-10 * (1 + t * t))
    # the bound |p − p_exact| ≤ |u| T t/2 holds and is attained (not a loose tolerance)
    assert np.all(np.abs(err) <= np.abs(u) * ts * t / 2 + 1e-10 * (1 + t * t))


def test_euler_step_order_velocity_first():
    pos = np.array([[0.0, 0.0]])
    vel = np.array([[1.0, 0.0]])
    euler_step(pos, vel, np.array([[0.0, 10.0]]), 0.1)
    # v += u T first: v = (1, 1); then p += v T: p = (0.1, 0.1)
    assert np.allclose(vel, [[1.0, 1.0]]) and np.allclose(pos, [[0.1, 0.1]])


def test_brake():
    vel = np.array([[1.0, -2.0], [3.0, 4.0]])
    out = np.zeros((2, 2))
    brake(vel, 10.0, out, 1)
    assert np.array_equal(out, [[0.0, 0.0], [-30.0, -40.0]])

"""Double-integrator bodies (p̈ = u) in 2-D, advanced by forward Euler at the physics step T_s,
with the actuator's limits (a top speed, a bound on |u|) where the world applies them."""

from __future__ import annotations

import math

from soundseek.core.jit import kernel


@kernel
def euler_step(pos, vel, u, ts):
    """One physics step for every body: v += u·T_s, then p += v·T_s (in place)."""
    for i in range(pos.shape[0]):
        vel[i, 0] += u[i, 0] * ts
        vel[i, 1] += u[i, 1] * ts
        pos[i, 0] += vel[i, 0] * ts
        pos[i, 1] += vel[i, 1] * ts


@kernel
def brake(vel, gain, out, i):
    """The failsafe command for a silent agent i: decelerate to rest, u = −gain·v."""
    out[i, 0] = -gain * vel[i, 0]
    out[i, 1] = -gain * vel[i, 1]


@kernel
def limited_euler_step(pos, vel, u, ts, vmax):
    """:func:`euler_step` for bodies whose speed saturates at ``vmax``: after v += u·T_s a
    speed above ``vmax`` is scaled back to it (the direction kept), then p += v·T_s. Below the
    limit the arithmetic is exactly :func:`euler_step`'s. Returns how many bodies it held back."""
    held = 0
    for i in range(pos.shape[0]):
        vx = vel[i, 0] + u[i, 0] * ts
        vy = vel[i, 1] + u[i, 1] * ts
        speed = math.sqrt(vx * vx + vy * vy)
        if speed > vmax:
            vx *= vmax / speed
            vy *= vmax / speed
            held += 1
        vel[i, 0] = vx
        vel[i, 1] = vy
        pos[i, 0] += vx * ts
        pos[i, 1] += vy * ts
    return held


@kernel
def limit_accel(u, i, amax):
    """Scale body i's command back to ``|u| = amax`` if it asks for more (in place); whether it
    did."""
    n = math.sqrt(u[i, 0] * u[i, 0] + u[i, 1] * u[i, 1])
    if n > amax:
        u[i, 0] *= amax / n
        u[i, 1] *= amax / n
        return True
    return False


@kernel
def limit_accels(u, amax):
    """:func:`limit_accel` for every body; how many it scaled back."""
    held = 0
    for i in range(u.shape[0]):
        held += limit_accel(u, i, amax)
    return held

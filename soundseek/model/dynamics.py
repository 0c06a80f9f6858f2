"""Double-integrator bodies (p̈ = u) in 2-D, advanced by forward Euler at the physics step T_s."""

from __future__ import annotations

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

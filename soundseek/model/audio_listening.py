"""An explorer's tick under audio sensing: the same mode machine, estimator and control as
:func:`soundseek.model.exploration.explorer_tick`, fed one measured (s, θ) per control period
(from the audio front end, :mod:`soundseek.model.frontend`) instead of the ideal readings plus
synthetic noise.

The front end measures every frame (its estimate goes to the log); the estimator takes it only
when the tick needs a measurement (the explorer listens, or its movement→listening switch is
due: :func:`explorer_needs_measurement`).
"""

from __future__ import annotations

from soundseek.core.jit import kernel
from soundseek.model.estimation import listening_done, rbe_update
from soundseek.model.exploration import (
    explorer_avoid,
    explorer_coast,
    explorer_command,
    listening_end,
    start_listening,
)
from soundseek.model.modes import MOVEMENT


@kernel
def explorer_needs_measurement(e, a, pos, maps, prm):
    """The first half of a tick: False (and the reference advanced) while coasting."""
    if e[a]["mode"] == MOVEMENT and prm[0]["avoid"] != 0.0:
        explorer_avoid(e, a, pos[a, 0], pos[a, 1], maps, prm)
    return not explorer_coast(e, a, pos, prm)


@kernel
def explorer_listen_measured(e, a, s, theta, pos, esc, maps, prm):
    """The listening part of explorer a's tick with one measurement (s, θ) taken at ``pos[a]``
    (bundles as in :func:`~soundseek.model.exploration.explorer_tick`); advances ``esc.pos[a]``."""
    x = e[a]
    p = prm[0]
    px, py = pos[a, 0], pos[a, 1]
    if x["mode"] == MOVEMENT:  # the switch is due: listening starts with this reading
        start_listening(x, px, py)
    rbe_update(x, s, theta, p["sigma2"], p["k_theta"])
    if listening_done(x, p["p_thresh"], p["k_thresh"]):
        listening_end(e, a, px, py, esc, maps, prm)


def audio_explorer_tick(front, frame, e, w, esc, maps, prm):
    """One tick of explorer 0 of the one-row bundles (as the agent node holds them: ``w`` its
    :class:`~soundseek.model.exploration.Senses`, of which the position and velocity are read)
    with the front end ``front`` on ``frame`` (6 × frame_len; None: no measurement this period);
    returns (u_x, u_y, measurement, listening): the measurement (s [m], θ [rad]) the front end
    took from ``frame`` (None without a frame) and whether the estimator took it."""
    measured = None if frame is None else front.explorer_measurement(frame)
    listening = explorer_needs_measurement(e, 0, w.pos, maps, prm) and measured is not None
    if listening:
        explorer_listen_measured(e, 0, measured[0], measured[1], w.pos, esc, maps, prm)
    ux, uy = explorer_command(e, 0, w.pos, w.vel, prm)
    return ux, uy, measured, listening

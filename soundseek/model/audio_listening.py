"""An explorer's tick under audio sensing: the same mode machine, estimator and control as
:func:`soundseek.model.exploration.explorer_tick`, fed one measured (s, θ) per control period
(from the audio front end, :mod:`soundseek.model.frontend`) instead of the ideal readings plus
synthetic noise.

The front end runs only when the tick needs a measurement (the explorer listens, or its
movement→listening switch is due), so :func:`explorer_needs_measurement` is asked first.
"""

from __future__ import annotations

from soundseek.core.jit import kernel
from soundseek.model.estimation import listening_done, rbe_update, reset
from soundseek.model.exploration import _listening_end, explorer_coast, explorer_command
from soundseek.model.modes import LISTENING, MOVEMENT, TO_LISTENING


@kernel
def explorer_needs_measurement(e, a, pos, prm):
    """The first half of a tick: False (and the reference advanced) while coasting."""
    return not explorer_coast(e, a, pos, prm)


@kernel
def explorer_listen_measured(e, a, s, theta, pos, escape, epos, areas, growths, counts, prm):
    """The listening part of explorer a's tick with one measurement (s, θ) taken at ``pos[a]``
    (tables as in :func:`~soundseek.model.exploration.explorer_tick`); updates ``epos[a]``."""
    x = e[a]
    p = prm[0]
    px, py = pos[a, 0], pos[a, 1]
    if x["mode"] == MOVEMENT:  # the switch is due: listening starts with this reading
        x["mode"] = LISTENING
        x["just"] = TO_LISTENING
        x["switches"] += 1.0
        reset(x)
        x["pdx"] = px
        x["pdy"] = py
        x["vdx"] = 0.0
        x["vdy"] = 0.0
    rbe_update(x, s, theta, p["sigma2"], p["k_theta"])
    if listening_done(x, p["p_thresh"], p["k_thresh"]):
        epos[a] = _listening_end(x, px, py, escape[a], epos[a], areas[a], growths[a], counts[a], p)


def audio_explorer_tick(front, frame, e, pos, vel, escape, epos, areas, growths, counts, prm):
    """One tick of explorer 0 of the one-row tables (as the agent node holds them) with the
    front end ``front`` on ``frame`` (6 × frame_len; None: no measurement this period);
    returns (u_x, u_y)."""
    if explorer_needs_measurement(e, 0, pos, prm) and frame is not None:
        s, theta = front.explorer_measurement(frame)
        explorer_listen_measured(e, 0, s, theta, pos, escape, epos, areas, growths, counts, prm)
    return explorer_command(e, 0, pos, vel, prm)

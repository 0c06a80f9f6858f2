"""How late an agent's commands act, and the PD command that allows for it.

Each sense says how many control periods old the command the world applied last period was
(``lag``: from the sense it answered to the period it acted in; absent, 0). A command computed
now will act about as late, so a leader or an explorer tracks its reference from the state
predicted for then (:func:`soundseek.model.control.late_pd_command`), under the commands it sent
meanwhile (kept here, newest last). With no lag the command is the PD tracker's, unchanged.
"""

from __future__ import annotations

import numpy as np

from soundseek.core import wire
from soundseek.model.control import late_pd_command

RING = 64  #: commands kept: the most periods of lag the prediction spans


class CommandAge:
    """An agent's recent commands and the age of its data (``dt``: the control period [s];
    ``kp``, ``kd``: its PD gains)."""

    def __init__(self, dt: float, kp: float, kd: float) -> None:
        self.dt, self.kp, self.kd = dt, kp, kd
        self.ring = np.zeros((RING, 2))
        self.head = 0
        self.lag = 0  #: the lag of the latest sense

    def command(self, sense: wire.Sense, table, ux: float, uy: float):
        """The command to send for ``sense``: ``(ux, uy)`` (the PD tracker's of the reference
        in ``table[0]``, a record with pdx, pdy, vdx, vdy) if the data are fresh, else the PD
        command on the state predicted for when it acts; it is kept for the next predictions."""
        lag = self.lag = 0 if sense.lag is wire.UNSET else sense.lag
        if lag:
            p, v, ref = sense.p, sense.vel, table[0]
            ux, uy = late_pd_command(
                p[0],
                p[1],
                v[0],
                v[1],
                ref["pdx"],
                ref["pdy"],
                ref["vdx"],
                ref["vdy"],
                self.kp,
                self.kd,
                self.ring,
                self.head,
                lag,
                self.dt,
            )
        h = self.head
        self.ring[h, 0] = ux
        self.ring[h, 1] = uy
        self.head = (h + 1) % RING
        return ux, uy

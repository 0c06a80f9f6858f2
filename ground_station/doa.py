"""The DoA channels of an audio run: each explorer's front-end estimate beside the true bearing.

Under audio sensing an explorer's command carries the measurement its front end took from the
frame of the same tick's sense (``cmd.doa``, ``cmd.step``: :class:`soundseek.core.wire.Cmd`),
every period, and whether its estimator took it (``cmd.listening``). That frame ends at the sense's
time, where the agent is at the sense's ``p`` (the period's last position), so the true bearing
of the estimate is the one from ``p`` to the nearest source of the scenario (with equal source
powers, the loudest one, which the front end looks for). The station sees both messages of a
tick, in either order; :class:`DoaTrack` pairs them and gives the row of ``/plot/doa<i>``:

========== ==============================================================================
field      meaning
========== ==============================================================================
t, tick    the estimate's sim time [s] and tick (its sense's)
estimate   the front end's DoA estimate [deg, (−180, 180]]
truth      the bearing from the agent's position to the nearest source [deg, (−180, 180]]
error      estimate − truth, wrapped to (−180, 180] [deg]
distance   the agent's distance to that source [m]
source     that source's index in the scenario
step       the step s the front end measured from the same frame [m] (when the command has it)
listening  whether the estimator took the estimate (the explorer listened, or began to)
========== ==============================================================================
"""

from __future__ import annotations

import math

import numpy as np

from soundseek.core import initial, wire

SCHEMA_NAME = "soundseek.Doa"
_NUM = {"type": "number"}
_DEG = {"type": "number", "description": "deg, (-180, 180]"}
SCHEMA = {
    "title": SCHEMA_NAME,
    "description": "an explorer's audio front-end DoA estimate beside the true bearing",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "s"},
        "tick": {"type": "integer", "minimum": 0},
        "estimate": _DEG,
        "truth": _DEG,
        "error": {"type": "number", "description": "estimate - truth, deg, (-180, 180]"},
        "distance": {"type": "number", "minimum": 0, "description": "m, to the nearest source"},
        "source": {"type": "integer", "minimum": 0},
        "step": {"type": "number", "minimum": 0, "description": "m, the measured step"},
        "listening": {
            "type": "boolean",
            "description": "the estimator took it (the explorer listened, or began to)",
        },
    },
    "required": ["t", "tick", "estimate", "truth", "error", "distance", "source"],
    "additionalProperties": False,
}
WINDOW = 256  #: ticks a sense's position (or an early estimate) waits for its other half


def doa_topic(agent: int) -> str:
    """The channel of agent ``agent``'s estimates."""
    return f"/plot/doa{agent}"


def wrap_deg(x: float) -> float:
    """``x`` [deg] wrapped to (−180, 180]."""
    y = math.fmod(x, 360.0)
    if y > 180.0:
        y -= 360.0
    elif y <= -180.0:
        y += 360.0
    return y


def doa_row(t, tick, doa, p, sources, step=None, listening=None) -> dict:
    """The row of an estimate ``doa`` [rad] made at position ``p`` among ``sources`` (n × 2)."""
    d = np.hypot(sources[:, 0] - p[0], sources[:, 1] - p[1])
    j = int(np.argmin(d))
    truth = wrap_deg(math.degrees(math.atan2(sources[j, 1] - p[1], sources[j, 0] - p[0])))
    estimate = wrap_deg(math.degrees(doa))
    row = {
        "t": t,
        "tick": tick,
        "estimate": estimate,
        "truth": truth,
        "error": wrap_deg(estimate - truth),
        "distance": float(d[j]),
        "source": j,
    }
    if step is not None:
        row["step"] = step
    if listening is not None:
        row["listening"] = listening
    return row


class DoaTrack:
    """Pairs each estimate of an audio run with the position of its sense (see the module doc):
    :meth:`sense` and :meth:`cmd` return the rows that became complete, as (agent, row)."""

    def __init__(self, scenario) -> None:
        self.sources = np.asarray(initial.sources(scenario), dtype=float).reshape(-1, 2)
        self.where: dict = {}  # (agent, tick) -> the sense's position
        self.early: dict = {}  # (agent, tick) -> a command that came before its sense
        self.latest = -1  # the latest tick seen

    def sense(self, agent: int, msg: wire.Sense) -> list:
        k = msg.tick
        self._advance(k)
        cmd = self.early.pop((agent, k), None)
        if cmd is not None:
            return [(agent, self._row(cmd, msg.p))]
        self.where[(agent, k)] = msg.p
        return []

    def cmd(self, msg: wire.Cmd) -> list:
        if msg.doa is wire.UNSET:
            self.where.pop((msg.sender, msg.tick), None)
            return []
        key = (msg.sender, msg.tick)
        p = self.where.pop(key, None)
        if p is None:
            if msg.tick > self.latest - WINDOW:
                self.early[key] = msg
            return []
        return [(msg.sender, self._row(msg, p))]

    def _row(self, cmd: wire.Cmd, p) -> dict:
        step = None if cmd.step is wire.UNSET else cmd.step
        listening = None if cmd.listening is wire.UNSET else cmd.listening
        return doa_row(cmd.t, cmd.tick, cmd.doa, p, self.sources, step, listening)

    def _advance(self, k: int) -> None:
        """Forget what waited more than :data:`WINDOW` ticks (a command that never came)."""
        if k <= self.latest:
            return
        self.latest = k
        if len(self.where) + len(self.early) > 8 * WINDOW:
            old = k - WINDOW
            self.where = {x: p for x, p in self.where.items() if x[1] > old}
            self.early = {x: c for x, c in self.early.items() if x[1] > old}

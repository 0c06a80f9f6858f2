"""The faults file's scripted kills and restarts of agent processes: their schedule, and the
world's announcements of the ones it carried out.

The world process carries out each kill and restart at its control tick and announces it
(:class:`Announcer`) as a typed :class:`~soundseek.core.wire.Control` message on
``world/control``; a supervisor (``run --bus zenoh``, ``up``; :mod:`soundseek.runtime.orchestration.follow`)
acts on one only when it is in its own copy of the schedule (:func:`scripted_schedule`).
"""

from __future__ import annotations

from dataclasses import dataclass

from soundseek.core import wire

KILL = "kill"
RESTART = "restart"


@dataclass(frozen=True)
class Scripted:
    """One kill or restart of an agent process the faults file schedules, at a control tick."""

    action: str  # KILL or RESTART
    agent: int
    tick: int
    t: float  # sim time of the tick [s]


def scripted_schedule(faults, scenario) -> dict:
    """tick -> the faults file's kills and restarts at that control tick (the ticks the world
    carries them out at: the period nearest to each time), kills first."""
    ph = scenario.physics
    dt = ph.steps_per_period * ph.ts
    out: dict = {}
    for k in faults.kills if faults is not None else ():
        events = [(KILL, k.at)]
        if k.restart_after is not None:
            events.append((RESTART, k.at + k.restart_after))
        for action, at in events:
            tick = int(round(at / dt))
            out.setdefault(tick, []).append(Scripted(action, k.agent, tick, sim_time(tick, ph)))
    return {
        tick: tuple(sorted(v, key=lambda e: (e.action != KILL, e.agent)))
        for tick, v in sorted(out.items())
    }


def sim_time(tick: int, physics) -> float:
    """Sim time of control tick ``tick`` as a person reads it (and summary.json keeps it): on
    the tick grid, without the float noise of ``tick * period`` (29.4, not 29.400000000000002)."""
    return round(tick * physics.steps_per_period * physics.ts, 9)


class Announcer:
    """The world's side: turns the kills and restarts a world node has carried out
    (``node.actions``) into :class:`~soundseek.core.wire.Control` messages on
    ``world/control``, one per tick, so that the supervisors of the agents' processes act on a
    typed, guarded message and never on the text of a log line."""

    def __init__(self, run: str, scenario, faults) -> None:
        self.key = wire.key_world_control(run)
        self.schedule = scripted_schedule(faults, scenario)
        from soundseek.model.metrics import tick_time  # (numba: the world's process has it)

        self.tick_time = tick_time
        self.spp, self.ts = scenario.physics.steps_per_period, scenario.physics.ts
        self.seq = 0

    def _tick_of(self, action: str, agent: int, now: int) -> int:
        """The scheduled tick (at or before ``now``) of a kill or restart the node took."""
        ticks = [
            k
            for k, events in self.schedule.items()
            if k <= now and any(e.action == action and e.agent == agent for e in events)
        ]
        return max(ticks, default=now)

    def drain(self, node) -> list:
        """[(key, payload)] for the actions the node took since the last call (emptied)."""
        actions = list(node.actions)
        node.actions.clear()
        by_tick: dict = {}
        for action, agent in actions:
            what = by_tick.setdefault(self._tick_of(action, agent, node.tick), ([], []))
            what[action == RESTART].append(agent)
        out = []
        for tick, (kills, restarts) in sorted(by_tick.items()):
            self.seq += 1
            t = self.tick_time(tick, self.spp, self.ts)  # (exactly the guard's time of the tick)
            payload = wire.encode(
                "control", "world", self.seq, t, tick=tick, kill=kills, restart=restarts
            )
            out.append((self.key, payload))
        return out

"""What ``soundseek run --bus zenoh`` does when an agent process ends before the run does.

The world already brakes an agent that leaves (its liveliness token goes) and lets one that
comes back rejoin; this module is the launcher's side of it. An agent process that exits in
error or is killed without the faults file saying so is *lost*: it is reported in one line
(which agent, how it ended, the sim time the world braked it), restarted if the policy says so
(``--restart on-failure``: after ``--restart-delay`` seconds, at most ``--max-restarts`` times;
the new process rejoins like a scripted restart does, fetching the map and the formation state
by query) and recorded for ``summary.json``: ``agents_lost``, ``restart_events`` and
``restart_policy``. The run counts as incomplete when a lost agent never sent its final state.

Everything here is bookkeeping on plain values (no processes, no Zenoh): the launcher feeds it
the world's snapshots (:class:`WorldView`) and its children's exits, and acts on what it returns.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from soundseek.core.summary import Lost, Restart, grid_time

NEVER = "never"
ON_FAILURE = "on-failure"
RESTART_POLICIES = (NEVER, ON_FAILURE)

#: wall seconds a loss waits for the world's snapshot that shows the agent braked (for its sim
#: time) before it is reported anyway
REPORT_WAIT = 0.5


@dataclass(frozen=True)
class RestartPolicy:
    """``--restart``, ``--restart-delay`` and ``--max-restarts`` (for agents only)."""

    restart: str = NEVER
    delay: float = 1.0  # wall seconds between an agent's exit and its restart
    max_restarts: int = 3  # per agent, over the whole run

    def __post_init__(self) -> None:
        if self.restart not in RESTART_POLICIES:
            raise ValueError(
                f"restart policy {self.restart!r}: expected one of {', '.join(RESTART_POLICIES)}"
            )
        if not (0.0 <= self.delay < math.inf) or self.max_restarts < 0:
            raise ValueError("the restart delay and the maximum of restarts must be >= 0")


class WorldView:
    """What the launcher knows of the run from the world's snapshots (every 100 ms of sim time):
    the latest sim time, which agents are braked (silent), and since when each is what it is."""

    def __init__(self) -> None:
        self.t: float | None = None  # sim time of the latest snapshot; None before any
        self.states = 0  # snapshots seen
        self.ended = False  # the world's end has come
        self.silent: set = set()
        self.since: dict = {}  # agent -> sim time of the snapshot where it changed
        #: agents braked whose sim time of leaving is being asked of the world (their losses
        #: wait for the answer, which replaces their ``since``)
        self.asking: frozenset = frozenset()

    @property
    def under_way(self) -> bool:
        return self.t is not None

    def state(self, t: float, silent) -> None:
        silent = set(silent)
        for a in silent ^ self.silent:
            self.since[a] = t
        self.silent = silent
        self.t = t
        self.states += 1

    def end(self, t: float) -> None:
        self.ended = True
        self.t = t


@dataclass
class Loss:
    """One agent process that ended before the run."""

    agent: int
    how: str  # "SIGKILL", "status 1", ...
    noticed: float  # monotonic time the launcher saw the exit
    sim: float | None = None  # sim time the world braked it (None if unknown)


@dataclass
class Crashes:
    """The lost agents of one run: their reports, their restarts and their summary fields."""

    policy: RestartPolicy
    started: float  # monotonic time the run was launched
    pending: dict = field(default_factory=dict)  # agent -> Loss noticed, not yet reported
    due: dict = field(default_factory=dict)  # agent -> monotonic time of its restart
    restarts: dict = field(default_factory=dict)  # agent -> restarts so far
    last: dict = field(default_factory=dict)  # agent -> its latest (reported) Loss
    events: list = field(default_factory=list)  # the restart events, in order
    rejoining: dict = field(default_factory=dict)  # agent -> (its event, snapshots then)
    scripted: dict = field(default_factory=dict)  # agent -> snapshots when the faults file
    #                                                   restarted it (until it is back)
    scripted_dead: set = field(default_factory=set)  # killed by the faults file, not restarted
    policies: dict = field(default_factory=dict)  # agent -> its own policy (up: its host's)

    # ---------------------------------------------------------------- what happens
    def exited(self, agent: int, how: str, now: float) -> None:
        """An agent process ended in error (a non-zero status or a signal)."""
        self.pending[agent] = Loss(agent, how, now)
        self.due.pop(agent, None)
        self.rejoining.pop(agent, None)

    def scripted_kill(self, agent: int) -> None:
        """The faults file kills ``agent`` now: no restart of ours may bring it back."""
        self.scripted_dead.add(agent)
        self.due.pop(agent, None)
        self.rejoining.pop(agent, None)

    def scripted_restart(self, agent: int, view: WorldView) -> None:
        """The faults file restarts ``agent`` now (the launcher starts it)."""
        self.scripted_dead.discard(agent)
        self.due.pop(agent, None)
        self.scripted[agent] = view.states

    def report(self, view: WorldView, now: float) -> list:
        """The losses ready to report (the world shows the agent braked, or the wait is over):
        one line each; each schedules the agent's restart if the policy allows one."""
        lines = []
        for a, loss in sorted(self.pending.items()):
            braked = a in view.silent and a not in view.asking
            if not (braked or view.ended or now - loss.noticed >= REPORT_WAIT):
                continue
            del self.pending[a]
            loss.sim = view.since.get(a, view.t) if a in view.silent else view.t
            self.last[a] = loss
            at = f" at sim time {loss.sim:.2f} s" if loss.sim is not None else ""
            lines.append(f"agent {a} exited with {loss.how}{at}: {self._next(a, loss, view)}")
        return lines

    def _next(self, a: int, loss: Loss, view: WorldView) -> str:
        """What happens to lost agent ``a`` now (its restart scheduled if there is one)."""
        p, n = self.policies.get(a, self.policy), self.restarts.get(a, 0)
        if a in self.scripted_dead:
            return "the faults file kills it now"
        if view.ended:
            return "the run had ended"
        if p.restart == ON_FAILURE and n < p.max_restarts:
            self.due[a] = loss.noticed + p.delay
            return f"restarting it in {p.delay:g} s (restart {n + 1} of {p.max_restarts})"
        if p.restart == ON_FAILURE:
            return (
                f"it was restarted {n} times (--max-restarts {p.max_restarts}); the world "
                "brakes it and the run goes on without it"
            )
        return "the world brakes it and the run goes on without it"

    def restarts_due(self, view: WorldView, now: float) -> list:
        """The agents to start again now (each start is recorded as a restart event)."""
        out = []
        for a, when in sorted(self.due.items()):
            if view.ended:
                del self.due[a]
            elif now >= when:
                del self.due[a]
                self.restarts[a] = self.restarts.get(a, 0) + 1
                event = {
                    "agent": a,
                    "restart": self.restarts[a],
                    "after": self.last[a].how,
                    "wall_time": round(now - self.started, 3),
                    "sim_time": view.t,
                    "rejoined_at_sim_time": None,
                }
                self.events.append(event)
                self.rejoining[a] = (event, view.states)
                out.append(a)
        return out

    def rejoins(self, view: WorldView) -> list:
        """Lines for the restarted agents the world has taken back since the last call."""
        lines = []
        for a, (event, states) in sorted(self.rejoining.items()):
            if view.states > states and a not in view.silent:
                del self.rejoining[a]
                event["rejoined_at_sim_time"] = view.since.get(a, view.t)
                lines.append(
                    f"agent {a} rejoined at sim time "
                    f"{event['rejoined_at_sim_time']:.2f} s (restart {event['restart']})"
                )
        for a, states in list(self.scripted.items()):
            if view.states > states and a not in view.silent:
                del self.scripted[a]
        return lines

    # ---------------------------------------------------------------- what it means
    def stop_reason(self, running: set, view: WorldView, lockstep: bool) -> str | None:
        """Why the run cannot go on without the lost agents (None: it can)."""
        if self.pending:
            return None  # decided once reported
        gone = set(self.last) - running - set(self.due)
        if not gone:
            return None
        if not view.under_way:
            return (
                f"agent {min(gone)} exited before the run began (the world waits for "
                "every agent to start)"
            )
        if view.ended:
            return None
        if not running and not self.due:
            return "every agent process is gone"
        awaited = sorted(set(self.scripted) & gone)
        if lockstep and awaited:
            return (
                f"agent {awaited[0]}, restarted by the faults file, exited before it "
                "rejoined (the lockstep world waits for it)"
            )
        return None

    def _policies(self) -> dict:
        """The restart policy of summary.json when agents have their own (``up``): the one
        policy if they all share it, else agent id -> policy."""
        each = {str(a): asdict(p) for a, p in sorted(self.policies.items())}
        return next(iter(each.values())) if len({str(v) for v in each.values()}) == 1 else each

    def fields(self, summary: dict) -> dict:
        """What the losses add to ``summary.json`` (the run is incomplete when an agent lost
        sent no final state)."""
        reporting = set(summary.get("agents_reporting", ()))
        lost = [
            Lost(
                agent=a,
                how=loss.how,
                at_sim_time=grid_time(loss.sim),
                at_wall_time=round(loss.noticed - self.started, 3),
                restarts=self.restarts.get(a, 0),
                finished=a in reporting,
            )
            for a, loss in sorted(self.last.items())
        ]
        events = [
            Restart(
                **dict(
                    e,
                    sim_time=grid_time(e["sim_time"]),
                    rejoined_at_sim_time=grid_time(e["rejoined_at_sim_time"]),
                )
            )
            for e in self.events
        ]
        return {
            "agents_lost": lost,
            "restart_events": events,
            "restart_policy": asdict(self.policy) if not self.policies else self._policies(),
            "incomplete": bool(summary.get("incomplete")) or any(not x.finished for x in lost),
        }

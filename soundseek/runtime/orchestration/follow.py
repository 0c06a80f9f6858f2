"""What a supervisor reads from the network: the world's snapshots, its end and its kills and
restarts, each through a receiver guard.

A supervisor (``run --bus zenoh``, ``up``) follows the world to report sim times, to see which
agents are braked and to carry out the faults file's kills and restarts of agent processes. The
world announces each kill and restart it carries out as a typed
:class:`~soundseek.core.wire.Control` message on ``world/control``; the supervisor acts on one
only when it passes :class:`FollowerGuard` and only on what its own copy of the faults file
schedules for that tick, each once. It never reads the world's log lines: their text is for
people. Under ``--secure`` only the world may publish on the world's keys; without it the guard's
windows bound what an outsider can do (see :mod:`soundseek.core.guard`): a forged control for a
tick more than one snapshot period ahead of the world's clock is refused.
"""

from __future__ import annotations

import queue
import threading
import time

from soundseek.core import wire
from soundseek.core.content import fail
from soundseek.core.guard import F_GS, Guard
from soundseek.core.params import log_every
from soundseek.runtime.orchestration.supervision import WorldView
from soundseek.runtime.processes import run_description
from soundseek.runtime.processes.scripted import KILL, RESTART, scripted_schedule, sim_time
from soundseek.runtime.transport import zconfig


class FollowerGuard(Guard):
    """A supervisor's rule, against the world's clock (:attr:`clock`, the tick of the latest
    snapshot it took).

    A snapshot moves the clock: up to one snapshot period (+ ``F_GS`` ticks) ahead of it, or
    further as long as its tick advances at most one snapshot period per sequence number (the
    world numbers its snapshots one per period; a lost one leaves a gap in both). The world's
    end and its control messages are taken up to one snapshot period (+ ``F_GS``) ahead of the
    clock: the world announces a kill or a restart at the tick it carries it out, at most one
    period after its latest snapshot.
    """

    def __init__(self, scenario, run: str) -> None:
        super().__init__(scenario, run)
        self.every = log_every(scenario)
        self.slack = self.every + F_GS
        self.clock = -1

    def _rule(self, key, msg, tau, rec) -> bool:
        c = max(self.clock, 0)
        if msg.kind == "world_state":
            numbered = rec is not None and tau - rec[1] <= (msg.seq - rec[0]) * self.every + F_GS
            if self.clock >= 0 and tau > c + self.slack and not numbered:
                fail(f"tick {tau} is ahead of the world's clock ({self.clock})")
            self.clock = max(self.clock, tau)
        elif tau > c + self.slack:
            fail(f"tick {tau} is ahead of the world's clock ({self.clock})")
        return True


def _restarted(event: dict) -> wire.Restarted:
    """A restart event as the wire carries it (an unknown sim time left out)."""
    times = {
        k: float(event[k]) for k in ("sim_time", "rejoined_at_sim_time") if event[k] is not None
    }
    return wire.Restarted(
        restart=event["restart"], after=event["after"][:64], wall_time=event["wall_time"], **times
    )


class WorldFollower:
    """Follows the world of run ``run`` (:attr:`view`: sim time, braked agents, the end) and
    the faults file's kills and restarts as the world carries them out (:meth:`pump`)."""

    def __init__(self, endpoint: str, run: str, scenario, faults=None, tls=None) -> None:
        from soundseek.runtime.transport.zenoh_bus import ZenohBus

        self.run = run
        self.physics = scenario.physics
        self.view = WorldView()
        self.guard = FollowerGuard(scenario, run)
        self.schedule = scripted_schedule(faults, scenario)
        self.done: set = set()  # the Scripted events carried out
        self.refused = 0  # deliveries the wire contract or the guard refused
        self._told: dict = {}  # agent -> (seq, tick) of its latest AgentLost
        self._answers: queue.SimpleQueue = queue.SimpleQueue()  # (agents, lost_at's answer)
        #: agent -> the latest :class:`~soundseek.core.wire.AgentLost` its host's supervisor
        #: told (heard on every host; the station's host completes summary.json with them)
        self.lost_words: dict = {}
        self.bus = ZenohBus(zconfig.make_config("client", [endpoint], None, None, tls=tls))
        for key in (
            wire.key_world_state(run),
            wire.key_world_end(run),
            wire.key_world_control(run),
            wire.key_lost(run, "*"),
        ):
            self.bus.subscribe(key)

    def pump(self):
        """(latest sim time or None, [:class:`~soundseek.runtime.processes.scripted.Scripted`, ...]
        due now) since the last call."""
        t, due = None, []
        self._take_answers()
        d = self.bus.recv(0)
        while d is not None:
            msg = self._admit(d)
            if msg is None:
                pass
            elif msg.kind == "world_state":
                t = sim_time(msg.tick, self.physics)
                braked = set(msg.silent) - self.view.silent
                self.view.state(t, msg.silent)
                if braked:
                    self._left_at(braked)
            elif msg.kind == "world_end":
                t = sim_time(msg.tick, self.physics)
                self.view.end(t)
            elif msg.kind == "control":
                due += self._scripted(msg)
            elif msg.kind == "lost":
                self.lost_words[msg.sender] = msg
            d = self.bus.recv(0)
        return t, due

    def tell_lost(
        self, agent: int, how: str, at_sim, at_wall: float, restarts: int, events=()
    ) -> bool:
        """Tell the station (on another host) that ``agent``'s process was lost, as a typed
        :class:`~soundseek.core.wire.AgentLost` at the world's latest tick, with its restart
        ``events`` so far (dicts as :class:`~soundseek.runtime.orchestration.supervision.Crashes`
        records them); False when that tick is not past the one of this agent's previous word
        (a stream's ticks must advance: say it again later)."""
        if self.view.t is None:
            return False
        ph = self.physics
        tick = int(round(self.view.t / (ph.steps_per_period * ph.ts)))
        seq, last = self._told.get(agent, (0, -1))
        if tick <= last:
            return False
        fields = dict(how=how[:64], at_wall_time=max(0.0, at_wall), restarts=restarts)
        if at_sim is not None:
            fields["at_sim_time"] = float(at_sim)
        if events:
            fields["restart_events"] = [_restarted(e) for e in events][-64:]
        t = tick * ph.steps_per_period * ph.ts  # (exactly the guard's time of the tick)
        self.bus.publish(
            wire.key_lost(self.run, agent), wire.encode("lost", agent, seq + 1, t, **fields)
        )
        self._told[agent] = (seq + 1, tick)
        return True

    def _left_at(self, agents: set) -> None:
        """Ask the world for the sim time it braked each of ``agents`` because it left, as it
        recorded it (the snapshot that showed it braked is up to a snapshot period later): one
        sim time for one event (:func:`~soundseek.runtime.processes.run_description.lost_at`).
        The query runs in a thread, so that the supervisor goes on following its children
        while the world answers (up to a second when it does not); until the answer is taken
        (:meth:`_take_answers`) the agents are in the view's ``asking``, and their losses wait
        for it."""
        agents = frozenset(agents)
        self.view.asking |= agents

        def ask():
            try:
                lost = run_description.lost_at(self.bus, self.run)
            except Exception:  # the bus closed under it, say: no answer
                lost = {}
            self._answers.put((agents, lost))

        threading.Thread(target=ask, name="lost-at", daemon=True).start()

    def _take_answers(self) -> None:
        """Apply the world's answers to :meth:`_left_at` that came since the last call."""
        while True:
            try:
                agents, lost = self._answers.get_nowait()
            except queue.Empty:
                return
            for a in agents & set(lost) & self.view.silent:  # (not back meanwhile)
                self.view.since[a] = lost[a]
            self.view.asking -= agents

    def settle(self, timeout: float = 1.5) -> None:
        """Wait (up to ``timeout`` s) for the answers still asked for, and apply them."""
        deadline = time.monotonic() + timeout
        while self.view.asking and time.monotonic() < deadline:
            self._take_answers()
            time.sleep(0.01)
        self._take_answers()

    def _admit(self, d):
        try:
            msg = wire.decode_on_key(self.run, d.key, d.payload)
            self.guard.admit(d.key, msg)
        except Exception:  # WireError, or anything the decoder trips over: refused, not used
            self.refused += 1
            return None
        return msg

    def _scripted(self, msg: wire.Control) -> list:
        """What of a control message the faults file schedules at its tick (each once)."""
        out = []
        for event in self.schedule.get(msg.tick, ()):
            said = msg.kill if event.action == KILL else msg.restart
            if event.action in (KILL, RESTART) and event.agent in said and event not in self.done:
                self.done.add(event)
                out.append(event)
        return out

    def close(self) -> None:
        self.bus.close()

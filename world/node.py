"""The world node: owns the bodies, the sources, the acoustics and the clock of a run.

Each control period it sends every live agent what its own sensors give (position, velocity,
the six mic readings of every physics step of the period, and, in the formation, its neighbours'
relative states), waits for their commands (lockstep) and advances the physics. A silent agent is
braked (u = −g·v). The bodies' actuators are limited (a top speed, a bound on |u|: the scenario's
``actuator`` section), and a command acts for at most ``actuator.max_command_age_ms`` after the
sense it answered: a robot whose newest command is older is braked, said in the world's log, until
its commands come in time again. Faults may delay the senses and the commands (in control periods,
:class:`~soundseek.core.faults.LinkDelays`). The node is transport-free (the node contract,
:class:`soundseek.core.node.Node`): ``start()`` and ``handle()`` return messages.
"""

from __future__ import annotations

import numpy as np

from soundseek.core import initial, wire
from soundseek.core.faults import LinkDelays
from soundseek.core.guard import WorldGuard
from soundseek.core.jit import kernel
from soundseek.core.params import SINGLE, Scenario, command_age_ticks, end_tick, log_every
from soundseek.model.acoustics import mic_intensities, mic_offsets
from soundseek.model.dynamics import limit_accels, limited_euler_step
from soundseek.model.metrics import (
    centroid_distance_k,
    convergence_result,
    convergence_update,
    new_tracker,
    tick_time,
)
from world.audio import audio_sensing


@kernel
def advance_period(pos, vel, u, ts, vmax, offsets, sources, w0, mics, track):
    """One control period of physics steps (as many as ``mics`` has rows): each step moves
    every body (:func:`limited_euler_step`, speeds at most ``vmax``), then records what its
    mics hear and where it is. Returns how many times a body's speed was held at ``vmax``."""
    held = 0
    for j in range(mics.shape[0]):
        held += limited_euler_step(pos, vel, u, ts, vmax)
        mic_intensities(pos, offsets, sources, w0, mics[j])
        track[j, :, :] = pos
    return held


class WorldNode:
    """The world of a run; ``faults`` (a :class:`~soundseek.core.faults.FaultPlan`) scripts its
    kills and restarts (and may delay its links to the agents), ``realtime`` puts it on the wall
    clock (each agent's newest command held while it is in time)."""

    def __init__(
        self,
        scenario: Scenario,
        run: str,
        *,
        realtime: bool = False,
        faults=None,
    ) -> None:
        self.s = scenario
        self.run = run
        self.guard = WorldGuard(scenario, run, clock=lambda: self.tick)
        self.realtime = realtime
        self.fp = scenario.fingerprint()
        ph = scenario.physics
        self.spp = ph.steps_per_period
        self.pos = initial.initial_positions(scenario)
        self.n = self.pos.shape[0]
        self.vel = np.zeros_like(self.pos)
        self.u = np.zeros_like(self.pos)
        self.offsets = mic_offsets(ph.mic_radius)
        self.sources = initial.sources(scenario)
        self.audio = audio_sensing(scenario, self.sources, self.offsets)  # None: ideal sensing
        self.mics = np.empty((self.spp, self.n, 6))
        self.track = np.empty((self.spp, self.n, 2))
        self.m = 1
        mic_intensities(self.pos, self.offsets, self.sources, ph.w0, self.mics[0])
        self.track[0] = self.pos
        self.tick = 0
        self.last_tick = end_tick(scenario)
        self.every = log_every(scenario)
        self.cmds: dict = {}
        self.live = set(range(self.n))
        self.joining: set = set()
        self.modes: list = [None] * self.n
        self.map_seq = [0] * self.n
        self.map_changed: list = []  # [[agent, map_seq], ...] changed by the last period
        self.tracker = new_tracker()
        self.latest: dict = {}  # realtime: the newest command of each agent
        # scripted kills (faults file): the agent goes silent at its kill tick; at its restart
        # tick the world waits until the agent has come back (so the run stays deterministic)
        dt = self.spp * ph.ts
        self.kill_at: dict = {}
        self.restart_at: dict = {}
        for k in faults.kills if faults is not None else ():
            self.kill_at.setdefault(int(round(k.at / dt)), []).append(k.agent)
            if k.restart_after is not None:
                self.restart_at.setdefault(int(round((k.at + k.restart_after) / dt)), []).append(
                    k.agent
                )
        self.killed: set = set()
        self.awaiting: set = set()
        self.actions: list = []  # ("kill" | "restart", agent) for the process owner
        self.seq: dict = {}
        self.done = False
        self._init_actuation(faults)

    def _init_actuation(self, faults) -> None:
        """The actuator's limits, the commands' age bound and the world–agent link delays."""
        act = self.s.actuator
        self.vmax, self.amax = act.max_speed, act.max_accel
        self.max_age = command_age_ticks(self.s)
        self.lag = [0] * self.n  # the age of the command applied to each body last period
        self.late: dict = {}  # agent -> tick its brake for late commands began
        self.late_logged: dict = {}  # agent -> tick its last "braked" line was written
        self.act_counts = dict.fromkeys(wire.ACTUATION_KEYS[:-1], 0)
        self.top_speed = 0.0
        self.delays = None
        if faults is not None and faults.world_delays:
            period_ms = self.spp * self.s.physics.ts * 1e3
            self.delays = LinkDelays(faults, self.s.seed, self.n, period_ms)
            senses = {self.delays.rules[("sense", a)] for a in range(self.n)}
            if not self.realtime and (len(senses) > 1 or any(j for _d, j in senses)):
                raise ValueError(
                    "in lockstep a sense delay must be the same for every agent, without "
                    "jitter (the agents' clocks stay in step); the command links may differ"
                )
        self.expect: dict = {}  # delays: agent -> the tick of the sense it answers this period
        self.in_flight: list = []  # delays: [release tick, agent, command] on the way
        self.senses_due: dict = {}  # delays: agent -> [(release tick, measured tick, Sense)]
        self.delivered = [-1] * self.n  # delays: the newest measured tick sent to each agent
        self.ending = ""  # delays, lockstep: the run's end, once the senses in flight are in

    # -------------------------------------------------------------- messages
    def _msg(self, kind: str, key: str, **fields) -> tuple:
        """(key, bytes) of a message; sequence numbers count per key."""
        seq = self.seq[key] = self.seq.get(key, 0) + 1
        return key, wire.encode(kind, "world", seq, self.time, **fields)

    @property
    def time(self) -> float:
        return float(tick_time(self.tick, self.spp, self.s.physics.ts))

    def _sense(self) -> list:
        out = []
        live = sorted(self.live)
        t = self.time
        m = self.m
        single = self.s.kind == SINGLE
        # map_seq: the explorers' map_seq values that changed in the last period (the agents
        # accumulate them; sending every agent's value would make each sense O(N))
        map_seq = wire.UNSET if single else self.map_changed
        # every body's rows encoded at once (one pass per period, not one per agent)
        pos, vel = self.pos.tolist(), self.vel.tolist()
        mics = wire.packed_rows(self.mics[:m].swapaxes(0, 1))
        track = wire.packed_rows(self.track[:m].swapaxes(0, 1))
        audio = [wire.UNSET] * self.n
        if self.audio is not None:
            mics, track, audio = self.audio.fields(self.pos, self.tick)
        rel = [wire.UNSET] * self.n
        if single:  # rel[a]: [member j, its position and velocity relative to a's], j ≠ a
            n = self.n
            rows = np.empty((n, n, 5))
            rows[:, :, 0] = np.arange(n)
            rows[:, :, 1:3] = self.pos[None, :, :] - self.pos[:, None, :]
            rows[:, :, 3:5] = self.vel[None, :, :] - self.vel[:, None, :]
            rel = wire.packed_rows(rows[~np.eye(n, dtype=bool)].reshape(n, n - 1, 5))
        lag = self.lag
        delayed = self.delays is not None
        for a in live:
            key = wire.key_sense(self.run, a)
            seq = 0 if delayed else self.seq.get(key, 0) + 1
            msg = wire.Sense(
                v=wire.VERSION,
                sender="world",
                seq=seq,
                t=t,
                tick=self.tick,
                fp=self.fp,
                p=pos[a],
                vel=vel[a],
                mics=mics[a],
                track=track[a],
                live=live,
                rel=rel[a],
                lag=lag[a] or wire.UNSET,
                map_seq=map_seq,
                audio=audio[a],
            )
            if delayed:
                due = self.tick + self.delays.periods("sense", a, self.tick)
                self.senses_due.setdefault(a, []).append((due, self.tick, msg))
            else:
                self.seq[key] = seq
                out.append((key, wire.pack(msg)))
        return self._delayed_senses() if delayed else out

    def _delayed_senses(self) -> list:
        """The delayed senses due at this tick, the newest measured one per agent (one that an
        older, slower one would follow is as good as lost: a receiver keeps the newest); the
        lockstep waits this period for the agents that got one."""
        out = []
        self.expect = {}
        for a in sorted(self.senses_due):
            queue = self.senses_due[a]
            due = [q for q in queue if q[0] <= self.tick and q[1] > self.delivered[a]]
            self.senses_due[a] = [q for q in queue if q[0] > self.tick]
            if not due or a not in self.live:
                continue
            _release, measured, msg = max(due, key=lambda q: q[1])
            key = wire.key_sense(self.run, a)
            msg.seq = self.seq[key] = self.seq.get(key, 0) + 1
            self.delivered[a] = measured
            self.expect[a] = measured
            out.append((key, wire.pack(msg)))
        return out

    # -------------------------------------------------------------- the node contract
    def subscriptions(self) -> list:
        """Every agent's commands."""
        return [wire.prefix(self.run) + "/agent/*/cmd"]

    def start(self) -> list:
        """The first snapshot and the first senses."""
        out = self._state() + self._sense()
        if self.delays is not None and not self.realtime:
            out += self._maybe_advance()  # (no sense is due yet: the world goes on alone)
        return out

    def handle(self, msg: wire.Cmd) -> list:
        """An agent's command; the next period's messages once every live agent's is in
        (realtime: kept for the clock's next period)."""
        if self.done or msg.kind != "cmd":
            return []
        sender = msg.sender
        if self.realtime:
            if sender not in self.live:
                return []
            if self.delays is not None:
                due = self.tick + self.delays.periods("cmd", sender, msg.tick)
                self.in_flight.append([due, sender, msg])
            else:
                self._newest(sender, msg)
            return []
        if msg.tick != (self.tick if self.delays is None else self.expect.get(sender)):
            return []
        if sender not in self.live:
            # a recovered agent: it rejoins from the next period
            return []
        self.cmds[sender] = msg
        return self._maybe_advance()

    def _newest(self, agent: int, cmd: wire.Cmd) -> None:
        """Keep ``cmd`` as the agent's newest command unless a newer one came first."""
        old = self.latest.get(agent)
        if old is None or cmd.tick >= old.tick:
            self.latest[agent] = cmd

    def missed(self, msg: wire.Message) -> list:
        """Nothing: no fault model acts on the world's side."""
        return []

    def member_changed(self, agent: int, alive: bool) -> list:
        """An agent came (:meth:`set_live`) or went (:meth:`set_silent`)."""
        return self.set_live(agent) if alive else self.set_silent(agent)

    def _state(self) -> list:
        self.top_speed = max(self.top_speed, float(np.sqrt((self.vel**2).sum(axis=1)).max()))
        return [
            self._msg(
                "world_state",
                wire.key_world_state(self.run),
                tick=self.tick,
                fp=self.fp,
                pos=self.pos.tolist(),
                vel=self.vel.tolist(),
                modes=list(self.modes),
                sources=self.sources.tolist(),
                silent=sorted(set(range(self.n)) - self.live),
            )
        ]

    def _maybe_advance(self) -> list:
        # (the count first: the full check, O(N), runs once per period, not once per command)
        if self.delays is not None:
            # the periods in which no sense is due to anyone (the first ones of a sense delay)
            # advance at once
            out = []
            while (
                not self.done
                and not self.awaiting
                and all(a in self.cmds for a in self.expect if a in self.live)
            ):
                out += self._advance_delayed() if not self.ending else self._end(self.ending)
            return out
        if (
            not self.awaiting
            and len(self.cmds) >= len(self.live)
            and all(a in self.cmds for a in self.live)
        ):
            return self._advance()
        return []

    def advance_realtime(self) -> list:
        """Realtime clock: advance now, holding each agent's newest command (zero-order hold)
        while it is at most ``max_age`` periods old (see :meth:`_in_time`); older or missing
        commands get the failsafe."""
        if self.delays is not None:
            self._release_commands()
        return self._apply_newest()

    def _advance_delayed(self) -> list:
        """Lockstep with delayed links: this period's answers go on their way (each arrives its
        delay later); the newest command that has arrived acts, as in realtime."""
        for a, cmd in self.cmds.items():
            self.in_flight.append([self.tick + self.delays.periods("cmd", a, cmd.tick), a, cmd])
        self._release_commands()
        return self._apply_newest()

    def _release_commands(self) -> None:
        """The delayed commands that arrive by this tick become their agents' newest."""
        now = [f for f in self.in_flight if f[0] <= self.tick]
        self.in_flight = [f for f in self.in_flight if f[0] > self.tick]
        for _due, a, cmd in sorted(now, key=lambda f: (f[0], f[1], f[2].tick)):
            if a in self.live:
                self._newest(a, cmd)

    def _apply_newest(self) -> list:
        self.cmds = {}
        out = []
        for a in sorted(self.live):
            cmd = self.latest.get(a)
            if cmd is not None:
                out += self._in_time(a, cmd)
                if a not in self.late:
                    self.cmds[a] = cmd
        return out + self._advance()

    def _in_time(self, a: int, cmd: wire.Cmd) -> list:
        """Whether agent a's newest command may still act (its age at most ``max_age``
        periods); the log line when the agent's brake for late commands begins or ends."""
        age = self.tick - cmd.tick
        if age <= self.max_age:
            began = self.late.pop(a, None)
            if began is None or self.late_logged.get(a) != began:
                return []
            return self.log_line(
                2,
                f"agent {a} back: its commands come in time again (braked for "
                f"{(self.tick - began) * self.spp * self.s.physics.ts:.2f} s)",
            )
        self.act_counts["late_periods"] += 1
        if a in self.late:
            return []
        self.late[a] = self.tick
        self.act_counts["late_brakes"] += 1
        last = self.late_logged.get(a)
        if last is not None and self.tick - last < self.every * 10:
            return []  # (at most one line per agent and second of sim time)
        self.late_logged[a] = self.tick
        limit = self.max_age * self.spp * self.s.physics.ts * 1e3
        return self.log_line(
            3,
            f"agent {a} braked: its newest command is {age} periods old "
            f"({limit:.0f} ms at most act)",
        )

    def set_silent(self, agent: int) -> list:
        """Declare an agent silent (lost): it is braked from now on; may unblock the tick."""
        self.joining.discard(agent)
        if agent in self.live:
            self.live.discard(agent)
            self.latest.pop(agent, None)
            if not self.realtime and not self.done and self.live:
                return self._maybe_advance()
        return []

    def set_live(self, agent: int) -> list:
        """An agent (re)joined: it gets sensing, and is waited for, from the next period on.

        If nobody is left to wait for (every agent was lost), the world brakes everyone for one
        period to let the joiner in.
        """
        if not 0 <= agent < self.n or agent in self.live or agent in self.killed:
            return []
        self.joining.add(agent)
        if agent in self.awaiting:  # a scripted restart has come back
            self.awaiting.discard(agent)
            return [] if self.realtime or self.done else self._maybe_advance()
        if not self.live and not self.done and not self.realtime:
            return self._advance() if self.delays is None else self._advance_delayed()
        return []

    # -------------------------------------------------------------- physics
    def _advance(self) -> list:
        s = self.s
        g = s.control.brake_gain
        changed = []
        for a in range(self.n):
            cmd = self.cmds.get(a) if a in self.live else None
            if cmd is None:
                self.u[a, 0] = -g * self.vel[a, 0]
                self.u[a, 1] = -g * self.vel[a, 1]
                self.modes[a] = None
                self.lag[a] = 0
            else:
                self.u[a, 0], self.u[a, 1] = cmd.u
                self.modes[a] = cmd.mode
                self.lag[a] = self.tick - cmd.tick
                if cmd.map_seq != self.map_seq[a]:
                    self.map_seq[a] = cmd.map_seq
                    changed.append([a, cmd.map_seq])
        self.act_counts["accel_limited"] += limit_accels(self.u, self.amax)
        self.map_changed = changed
        out = []
        if s.kind == SINGLE:
            fmode = self._formation_mode()
            tx, ty = float(self.sources[0, 0]), float(self.sources[0, 1])
            d = centroid_distance_k(self.pos, tx, ty)
            if convergence_update(
                self.tracker, self.time, d, fmode == 0.0, s.single.ball, s.single.dwell
            ):
                return out + (self._end if self.delays is None else self._flush)("converged")
        if self.tick % self.every == 0 and self.tick > 0:
            out += self._state()
        self.cmds = {}
        self.act_counts["speed_limited"] += advance_period(
            self.pos,
            self.vel,
            self.u,
            s.physics.ts,
            self.vmax,
            self.offsets,
            self.sources,
            s.physics.w0,
            self.mics,
            self.track,
        )
        self.m = self.spp
        self.tick += 1
        for a in sorted(self.joining):
            self.live.add(a)
        self.joining.clear()
        out += self._kills_and_restarts()
        if self.tick >= self.last_tick:
            reason = "time limit" if s.kind == SINGLE else "duration"
            if self.delays is not None:
                return out + self._flush(reason)
            return out + self._end(reason)
        return out + self._sense()

    def _flush(self, reason: str) -> list:
        """The run ends with senses still on the way: they arrive first (the newest of each
        agent), and in lockstep the world waits for their answers (so that every agent's last
        period is the same on every bus) before it ends the run."""
        for queue in self.senses_due.values():
            queue[:] = [(self.tick, m, msg) for _due, m, msg in queue]
        out = self._delayed_senses()
        if self.realtime or not any(a in self.live for a in self.expect):
            return out + self._end(reason)
        self.ending = reason
        return out

    def _kills_and_restarts(self) -> list:
        """The faults file's kills and restarts due at this tick, as log lines; each one is an
        action for the process owner."""
        out = []
        for a in self.kill_at.get(self.tick, []):
            self.live.discard(a)
            self.latest.pop(a, None)
            self.killed.add(a)
            self.actions.append(("kill", a))
            out.append(
                self._msg("log", wire.key_world_log(self.run), level=3, text=f"kill agent {a}")
            )
        for a in self.restart_at.get(self.tick, []):
            self.killed.discard(a)
            self.awaiting.add(a)
            self.actions.append(("restart", a))
            out.append(
                self._msg("log", wire.key_world_log(self.run), level=3, text=f"restart agent {a}")
            )
        return out

    def log_line(self, level: int, text: str) -> list:
        """A line of the world's log (``/world/log``), at the current sim time."""
        return [self._msg("log", wire.key_world_log(self.run), level=level, text=text)]

    def _formation_mode(self):
        """The formation's mode as its coordinator (the lowest-id live leader) reported it."""
        for a in sorted(self.s.single.leaders):
            cmd = self.cmds.get(a)
            if a in self.live and cmd is not None and cmd.fmode not in (None, wire.UNSET):
                return cmd.fmode
        return None

    def _end(self, reason: str) -> list:
        self.done = True
        metrics: dict = {}
        if self.s.kind == SINGLE:
            t_s, conv = convergence_result(self.tracker)
            tx, ty = float(self.sources[0, 0]), float(self.sources[0, 1])
            metrics = {
                "t_s": t_s,
                "converged": conv,
                "final_distance": float(centroid_distance_k(self.pos, tx, ty)),
            }
        if self.realtime or any(self.act_counts.values()):
            metrics.update(self.act_counts, top_speed=self.top_speed)
        bodies = np.hstack([self.pos, self.vel]).tolist()
        return self._state() + [
            self._msg(
                "world_end",
                wire.key_world_end(self.run),
                tick=self.tick,
                bodies=bodies,
                metrics=metrics,
                reason=reason,
                sources=self.sources.tolist(),
            )
        ]

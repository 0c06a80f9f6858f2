"""The agent node: one robot's estimation, mode switching and control, around the core kernels.

It knows only its own sensing (``sense`` messages), its peers' messages and its parameters. Each
role is a class with the node contract (:class:`soundseek.core.node.Node`), made by
:func:`agent_node` from the scenario and the agent's id. An :class:`Explorer` (scenario 2) keeps
a replica of the explored-area map, broadcasts its changes at once and its whole replica
periodically (anti-entropy). In the formation (scenario 1) every member shares its readings; a
:class:`FormationLeader` runs the formation estimator on them (both leaders do, so either can
coordinate: the lowest-id live leader's mode is the formation's) and tracks its reference with
PD control; a :class:`FormationFollower` keeps the bearings. Transport-free: ``handle()``
returns messages.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import numpy as np

from agent.latency import CommandAge
from soundseek.core import initial, wire
from soundseek.core.guard import AgentGuard
from soundseek.core.jit import bound
from soundseek.core.params import Scenario, kernel_params
from soundseek.model.acoustics import mic_offsets
from soundseek.model.audio_listening import audio_explorer_tick
from soundseek.model.control import bearing_command
from soundseek.model.exploration import (
    Escapes,
    Noise,
    Replica,
    Senses,
    explorer_reporter,
    explorer_tick,
    new_explorer_state,
    replica_maps,
    window_arrays,
)
from soundseek.model.formation import (
    formation_report,
    formation_tick,
    leader_command,
    new_formation_state,
    new_leader_state,
)
from soundseek.model.frontend import SilentNoise, front_end, sense_frame
from soundseek.model.measurement import Window, escape_window, mean_intensity, noise_window
from soundseek.model.metrics import explorer_vector, leader_vector, tick_time

ANTI_ENTROPY_S = 1.0  #: period of whole-replica broadcasts [s of sim time] ...
AE_TEAM = 4  #: ... in teams of up to this many explorers (see anti_entropy_schedule)

#: a rejoining agent's query: fetch(keyexpr, kind) -> the valid replies, as typed messages
Fetch = Callable[[str, str], list]


def anti_entropy_schedule(n_agents: int, ident: int, dt: float) -> tuple:
    """(every, offset) in control periods: explorer ``ident`` broadcasts its whole replica at the
    ticks k > 0 with k % every == offset.

    Up to AE_TEAM explorers, every one broadcasts every ANTI_ENTROPY_S, all at the same ticks.
    In a larger team the period grows as n/AE_TEAM and the broadcasts are spread evenly over it,
    so each explorer still receives about AE_TEAM − 1 whole replicas per ANTI_ENTROPY_S (its cost
    per tick does not grow with the team) while some peer's replica reaches it every
    ANTI_ENTROPY_S/AE_TEAM (a lost change is repaired as soon as in a small team, or sooner).
    """
    base = max(1, int(round(ANTI_ENTROPY_S / dt)))
    if n_agents <= AE_TEAM:
        return base, 0
    every = max(1, int(round(base * n_agents / AE_TEAM)))
    return every, (ident * every) // n_agents


class ScenarioMismatch(RuntimeError):
    """The world runs another scenario than this agent was given."""


def agent_node(scenario: Scenario, run: str, ident: int, *, fault_model=None) -> Agent:
    """The node of agent ``ident`` in its scenario's role; ``fault_model`` is the
    :class:`~soundseek.core.faults.FaultModel` on its receiving side, if faults act on it (its
    losses go into the agent's final message)."""
    if not 0 <= ident < scenario.n_agents:
        raise ValueError(f"agent id {ident} outside 0..{scenario.n_agents - 1}")
    role = {cls.role: cls for cls in (Explorer, FormationLeader, FormationFollower)}
    return role[initial.role(scenario, ident)](scenario, run, ident, fault_model=fault_model)


class Agent:
    """What every role shares: the sense stream, the lockstep wait, the status and final
    messages. A role says what it hears from its peers (:meth:`_peer`, :meth:`_peer_missed`),
    what one period does (:meth:`_step`, called with the period's sense until it takes it) and
    what it answers (:meth:`served`) and asks (:meth:`join`) when a run is under way."""

    role = ""  #: the role's name on the wire (status messages)
    hears_members = False  #: whether :meth:`member_changed` matters (agents' liveliness)

    def __init__(self, scenario: Scenario, run: str, ident: int, *, fault_model=None) -> None:
        self.s = scenario
        self.run = run
        self.id = ident
        self.fault_model = fault_model
        self.guard = AgentGuard(scenario, run, ident)
        self.fp = scenario.fingerprint()
        ph = scenario.physics
        self.spp = ph.steps_per_period
        self.dt = self.spp * ph.ts
        self._tick_time = bound(tick_time, 0, self.spp, ph.ts)
        self.start_p = initial.initial_positions(scenario)[ident]
        self.prm = kernel_params(scenario)
        self.status_every = max(1, int(round(0.1 / self.dt)))
        self.seq: dict = {}
        self.tick = -1
        self.done = False
        self.pending_sense = None
        self.rejoined = False
        c = scenario.control  # how late its commands act (leaders, explorers)
        self.age = CommandAge(self.dt, c.kp, c.kd)

    # -------------------------------------------------------------- the node contract
    def subscriptions(self) -> list:
        """Its own senses, the world's end and its role's peer keys."""
        return [wire.key_sense(self.run, self.id), wire.key_world_end(self.run)]

    def start(self) -> list:
        """Nothing: an agent speaks when the world has sensed it."""
        return []

    def handle(self, msg: wire.Message) -> list:
        """A sense, the world's end or a peer's message; returns the period's messages once
        the agent has what the period needs (its final state at the end)."""
        if self.done:
            return []
        if msg.kind == "world_end":
            return self._final(msg)
        if msg.kind == "sense":
            if msg.fp is not wire.UNSET and msg.fp != self.fp:
                raise ScenarioMismatch(
                    f"agent {self.id}: this host's scenario differs from the world's "
                    f"(fingerprint {self.fp} here, {msg.fp} there): give every process the "
                    "same scenario file and options"
                )
            self.pending_sense = msg
        else:
            self._peer(msg)
        return self._try_tick()

    def missed(self, msg: wire.Message) -> list:
        """A peer message was lost (or held back) on the way: do not wait for it."""
        self._peer_missed(msg)
        return self._try_tick()

    def member_changed(self, agent: int, alive: bool) -> list:
        """Another agent came or went: only a leader waits for its peers."""
        return []

    def served(self) -> list:
        """[(keyexpr, snapshot)]: the queries this agent answers, each with the function that
        makes its reply (bytes)."""
        return []

    def join(self, fetch: Fetch) -> None:
        """Before its first sense, a (re)joining agent fetches what its peers know."""

    # -------------------------------------------------------------- the role's part
    def _peer(self, msg: wire.Message) -> None:
        """A peer's message (map change, formation reading)."""

    def _peer_missed(self, msg: wire.Message) -> None:
        """A peer's message that will not come (or comes later)."""

    def _step(self, sense: wire.Sense) -> list:
        """The period of ``sense``: its messages once it can be computed (then it clears
        ``pending_sense``), [] while it waits for peers."""
        raise NotImplementedError

    def _rejoin(self, sense: wire.Sense) -> None:
        """A restarted agent joins a run in progress at ``sense``: it starts where it stands."""

    def state_vector(self) -> list:
        """The numbers of its final state that go into the run's digest."""
        return []

    def _final_fields(self) -> dict:
        return {}

    # -------------------------------------------------------------- shared
    def _try_tick(self) -> list:
        sense = self.pending_sense
        if sense is None:
            return []
        if self.tick == -1 and sense.tick > 0 and not self.rejoined:
            self.rejoined = True
            self._rejoin(sense)
        return self._step(sense)

    def _msg(self, kind: str, key: str, t: float, **fields) -> tuple:
        """(key, bytes) of a message; sequence numbers count per key."""
        seq = self.seq[key] = self.seq.get(key, 0) + 1
        return key, wire.encode(kind, self.id, seq, t, **fields)

    def _time(self, tick: int) -> float:
        return float(self._tick_time(tick, self.spp, self.s.physics.ts))

    def _status(self, t, report, p, *, detections: int = 0, map_hash=None) -> tuple:
        """The status message at sim time ``t``: ``report`` is the tick's state as the node read
        it (an explorer's or the formation's ``Report``: mode, μ_s, P, μ, switches), ``p`` the
        agent's position; ``map_hash`` its replica's digest (explorers)."""
        extra = {} if map_hash is None else {"map": map_hash}
        return self._msg(
            "status",
            wire.key_status(self.run, self.id),
            t,
            tick=max(self.tick, 0),
            mode=float(report.mode),
            mu_s=float(report.mu_s),
            P=float(report.P),
            K=math.hypot(report.mx, report.my),
            mu_theta=math.atan2(report.my, report.mx),
            switches=int(report.switches),
            role=self.role,
            detections=detections,
            p=[float(p[0]), float(p[1])],
            **extra,
        )

    def _final(self, end: wire.WorldEnd) -> list:
        self.done = True
        fields = dict(tick=end.tick, state=self.state_vector(), **self._final_fields())
        if self.fault_model is not None:
            fields["faults"] = {k: int(v) for k, v in sorted(self.fault_model.lost.items())}
            fields["sent"] = {k: int(v) for k, v in sorted(self.fault_model.sent.items())}
        return [self._msg("final", wire.key_final(self.run, self.id), end.t, **fields)]


class Explorer(Agent):
    """An explorer of the multi-source scenario, with its replica of the explored-area map."""

    role = "explorer"

    def __init__(self, scenario: Scenario, run: str, ident: int, *, fault_model=None) -> None:
        super().__init__(scenario, run, ident, fault_model=fault_model)
        self.offsets = mic_offsets(scenario.physics.mic_radius)
        self.front = front_end(scenario, self.offsets)  # audio sensing's DoA, None if ideal
        self.e = new_explorer_state(self.start_p, ident)
        self.noise = noise_window(scenario, [ident])
        self.escape = escape_window(scenario, [ident])
        self.replica = Replica(scenario.multi.max_areas)
        self.map_seq = 0
        self.peer_seen: dict = {}  # peer -> highest map_seq received
        self.waiting: dict = {}  # peer -> map_seq announced by the world, not yet seen
        self._noted = None  # the last sense whose map_seq entries were noted
        self.peer_msgs: list = []  # map messages not yet applied
        self.ae_every, self.ae_offset = anti_entropy_schedule(scenario.n_agents, ident, self.dt)
        # the kernel's arrays, in bundles made once (a sense is copied into ``senses``)
        self._mics = np.zeros(self.spp * 6)  # (flat views: a copy without numpy's sequence
        self._pv = np.zeros(4)  # discovery)
        self.senses = Senses(
            self._mics.reshape(self.spp, 1, 6),
            np.ones(self.spp, dtype=np.bool_),
            self._pv[:2].reshape(1, 2),
            self._pv[2:].reshape(1, 2),
            self.offsets,
        )
        self.noise_arrays = window_arrays(self.noise, Noise)
        self.escape_arrays = window_arrays(self.escape, Escapes)
        self.maps = replica_maps([self.replica])
        # the per-tick kernels bound to these bundles' types (core/jit.bound): rebind if rebuilt
        tick_args = (self.e, 0, 1, self.senses, self.noise_arrays, self.escape_arrays, self.maps)
        self._tick = bound(explorer_tick, *tick_args, self.prm)
        self._report = explorer_reporter(self.e)
        self._cmd_key = wire.key_cmd(run, ident)

    def subscriptions(self) -> list:
        return super().subscriptions() + [wire.prefix(self.run) + "/map/areas/*"]

    def served(self) -> list:
        return [(wire.key_map_query(self.run, self.id), self.replica_snapshot)]

    def join(self, fetch: Fetch) -> None:
        """Merge the peers' replicas."""
        for msg in fetch(wire.prefix(self.run) + "/map/replica/*", "map"):
            self.replica.merge_rows(msg.areas, msg.growths)

    def replica_snapshot(self) -> bytes:
        """The whole replica as a map message (answers a rejoining peer's query).

        A query reply is not a publication on the agent's map key, so it takes sequence number 0
        and leaves the key's numbering (which receivers use to count missed messages) alone.
        """
        k = max(self.tick, 0)
        r = self.replica
        return wire.encode(
            "map",
            self.id,
            0,
            self._time(k),
            tick=k,
            map_seq=self.map_seq,
            full=True,
            areas=r.area_rows()[:, :5].tolist(),
            growths=r.growth_rows().tolist(),
        )

    def _peer(self, msg) -> None:
        if msg.kind == "map" and msg.sender != self.id:
            self.peer_msgs.append(msg)
            self._seen(msg.sender, msg.map_seq)

    def _peer_missed(self, msg) -> None:
        """A lost map change still counts as seen for the lockstep watermark (anti-entropy
        repairs the replica later; a held-back change is merged when it arrives)."""
        if msg.kind == "map":
            self._seen(msg.sender, msg.map_seq)

    def _seen(self, peer: int, map_seq: int) -> None:
        seen = self.peer_seen[peer] = max(self.peer_seen.get(peer, 0), map_seq)
        want = self.waiting.get(peer)
        if want is not None and seen >= want:
            del self.waiting[peer]

    def _rejoin(self, sense) -> None:
        """It has merged its peers' replicas (see :meth:`join`), so it is caught up with their
        map changes so far, and it numbers its own new map entries after the ones it made in
        its earlier life."""
        self.e = new_explorer_state(sense.p, self.id)
        self.e[0]["map_seq"] = self.replica.next_seq(self.id)
        for peer, seq in sense.map_seq or []:
            self._seen(peer, seq)

    def _step(self, sense) -> list:
        if sense is not self._noted:
            # the world lists the peers whose map_seq changed in the last period; a change
            # not received yet is still on its way: wait for it (lockstep determinism)
            self._noted = sense
            for peer, seq in sense.map_seq or []:
                if peer != self.id and self.peer_seen.get(peer, 0) < seq:
                    self.waiting[peer] = max(self.waiting.get(peer, 0), seq)
        if self.waiting:
            return []
        self.pending_sense = None
        return self._explore(sense)

    def _explore(self, sense: wire.Sense) -> list:
        k = sense.tick
        if self.peer_msgs:
            # peer changes of earlier ticks, in (tick, sender, seq) order whatever the arrival order
            ready = sorted(
                (m for m in self.peer_msgs if m.tick < k),
                key=lambda m: (m.tick, m.sender, m.map_seq),
            )
            self.peer_msgs = [m for m in self.peer_msgs if m.tick >= k]
            for msg in ready:
                self.replica.merge_rows(msg.areas, msg.growths)
        w = self.senses
        m = len(sense.mics)
        self._mics[: 6 * m] = list(itertools.chain.from_iterable(sense.mics))
        self._pv[0], self._pv[1] = sense.p
        self._pv[2], self._pv[3] = sense.vel
        self.noise.refill(m + 1)
        self.escape.refill(1)
        measured, listening = None, False
        if self.front is None:
            ux, uy = self._tick(
                self.e, 0, m, w, self.noise_arrays, self.escape_arrays, self.maps, self.prm
            )
        else:  # audio sensing: (s, θ) measured from the period's frame
            ux, uy, measured, listening = audio_explorer_tick(
                self.front, sense_frame(sense), self.e, w, self.escape_arrays, self.maps, self.prm
            )
        ux, uy = self.age.command(sense, self.e, ux, uy)
        e = self._report(self.e)
        self.tick = k
        t = self._time(k)
        out = self._map_change(k, t, e)
        key = self._cmd_key
        seq = self.seq[key] = self.seq.get(key, 0) + 1
        cmd = wire.Cmd(
            v=wire.VERSION,
            sender=self.id,
            seq=seq,
            t=t,
            tick=k,
            u=(ux, uy),
            mode=float(e.mode),
            map_seq=self.map_seq,
        )
        if measured is not None:  # the front end's measurement goes to the log with the command
            _measured_fields(cmd, *measured, listening)
        out.append((key, wire.pack(cmd)))
        if k % self.status_every == 0 or e.switched:
            out.append(
                self._status(
                    t,
                    e,
                    sense.p,
                    detections=int(e.detections),
                    map_hash=self.replica.digest(),
                )
            )
        return out

    def _map_change(self, k: int, t: float, report) -> list:
        """The period's map message: its change, else (on schedule) the whole replica."""
        r = self.replica
        change = r.change(report)
        if change is not None:
            areas, growths = change
            full = False
        elif k > 0 and k % self.ae_every == self.ae_offset and r.counts[0] > 0:
            areas, growths = r.area_rows()[:, :5].tolist(), r.growth_rows().tolist()
            full = True
        else:
            return []
        self.map_seq += 1
        return [
            self._msg(
                "map",
                wire.key_map(self.run, self.id),
                t,
                tick=k,
                map_seq=self.map_seq,
                full=full,
                areas=areas,
                growths=growths,
            )
        ]

    def state_vector(self) -> list:
        return explorer_vector(self.e, 0, self.noise.consumed(), self.escape.consumed())

    def _final_fields(self) -> dict:
        return {
            "areas": self.replica.area_rows()[:, :5].tolist(),
            "growths": self.replica.growth_rows().tolist(),
        }


def _measured_fields(cmd: wire.Cmd, step: float, doa: float, listening: bool) -> None:
    """The front end's measurement in ``cmd``: ``doa`` [rad, [−π, π]], whether the estimator
    took it, and ``step`` [m] when the contract's bounds take it (a step beyond them, from a
    frame barely above the noise floor, is left out rather than refusing the command)."""
    if not math.isfinite(doa):
        return
    cmd.doa = min(max(doa, -math.pi), math.pi)
    cmd.listening = bool(listening)
    if 0.0 <= step <= wire.MAX_STEP:
        cmd.step = step


class FormationMember(Agent):
    """A member of the single-source formation: it shares its reading of every period."""

    def __init__(self, scenario: Scenario, run: str, ident: int, *, fault_model=None) -> None:
        super().__init__(scenario, run, ident, fault_model=fault_model)
        self.front = front_end(scenario, mic_offsets(scenario.physics.mic_radius))
        self.cap = scenario.physics.w0 / (4.0 * math.pi)  # no reading beyond a source at 1 m

    def _reading(self, sense: wire.Sense) -> tuple:
        """(its mean intensity at each step of the period, the reading message)."""
        if self.front is not None:  # audio sensing: one reading, from the period's frame
            intens = [self.front.mean_intensity(sense_frame(sense), self.cap)]
        else:
            intens = [float(mean_intensity(row)) for row in np.asarray(sense.mics, dtype=float)]
        return intens, self._msg(
            "reading",
            wire.key_reading(self.run, self.id),
            self._time(sense.tick),
            tick=sense.tick,
            intens=intens,
            track=sense.track,
        )


class FormationFollower(FormationMember):
    """A follower keeps the formation's bearings to the other members (bearing control)."""

    role = "follower"

    def __init__(self, scenario: Scenario, run: str, ident: int, *, fault_model=None) -> None:
        super().__init__(scenario, run, ident, fault_model=fault_model)
        self.bd = initial.desired_bearings(initial.initial_positions(scenario))[ident]

    def _step(self, sense) -> list:
        self.pending_sense = None
        _intens, reading = self._reading(sense)
        rel = np.asarray(sense.rel, dtype=float)
        rel = rel[np.argsort(rel[:, 0], kind="stable")]
        rel_p = np.ascontiguousarray(rel[:, 1:3])
        rel_v = np.ascontiguousarray(rel[:, 3:5])
        b = np.ascontiguousarray(self.bd[rel[:, 0].astype(int)])
        c = self.s.control
        ux, uy = bearing_command(rel_p, rel_v, b, c.kp_f, c.kd_f)
        self.tick = sense.tick
        return [
            reading,
            self._msg(
                "cmd",
                wire.key_cmd(self.run, self.id),
                self._time(self.tick),
                tick=self.tick,
                u=[ux, uy],
                mode=0.0,
                map_seq=0,
            ),
        ]


class FormationLeader(FormationMember):
    """A leader runs the formation estimator on every live member's readings and tracks its
    reference (PD control); either leader can coordinate the formation."""

    role = "leader"
    hears_members = True

    def __init__(self, scenario: Scenario, run: str, ident: int, *, fault_model=None) -> None:
        super().__init__(scenario, run, ident, fault_model=fault_model)
        self.members = list(range(4))
        self.readings: dict = {}  # tick -> {agent: (intens, track)}
        self.lost: set = set()  # members whose liveliness token went away
        self.f = new_formation_state()
        self.lead = new_leader_state([self.start_p])
        self.noise = noise_window(scenario, [initial.FORMATION_STREAM])
        if self.front is not None:  # audio sensing: the frames carry the noise
            self.noise = Window([SilentNoise()], z=np.float64, eps=np.float64)

    def subscriptions(self) -> list:
        return super().subscriptions() + [wire.prefix(self.run) + "/formation/reading/*"]

    def member_changed(self, agent: int, alive: bool) -> list:
        """A member's liveliness changed: stop (or resume) waiting for its readings."""
        if agent == self.id:
            return []
        if alive:
            self.lost.discard(agent)
            return []
        self.lost.add(agent)
        return self._try_tick()

    def served(self) -> list:
        return [(wire.key_formation_state(self.run, self.id), self.formation_snapshot)]

    def join(self, fetch: Fetch) -> None:
        """Adopt the other leader's formation state, if the run is under way."""
        for a in self.s.single.leaders:
            if a != self.id:
                for msg in fetch(wire.key_formation_state(self.run, a), "fstate"):
                    if msg.tick >= 0:
                        self.adopt_formation(msg)

    def formation_snapshot(self) -> bytes:
        """The formation's estimate, mode and noise position (answers a rejoining leader)."""
        return wire.encode(
            "fstate",
            self.id,
            0,
            max(self._time(max(self.tick, 0)), 0.0),
            tick=self.tick,
            f=list(self.f[0].tolist()),
            consumed=self.noise.consumed(),
        )

    def adopt_formation(self, msg: wire.FState) -> None:
        """Take over the other leader's formation state (a restarted leader)."""
        self.f[0] = tuple(msg.f)
        self.noise = noise_window(self.s, [initial.FORMATION_STREAM])
        self.noise.skip(msg.consumed)

    def _peer(self, msg) -> None:
        if msg.kind == "reading" and msg.tick >= self.tick:
            self.readings.setdefault(msg.tick, {})[msg.sender] = (msg.intens, msg.track)

    def _peer_missed(self, msg) -> None:
        """A reading missing for its period makes that period's measurement invalid."""
        if msg.kind == "reading" and msg.tick >= self.tick:
            self.readings.setdefault(msg.tick, {})[msg.sender] = None

    def _rejoin(self, sense) -> None:
        """It has adopted the other leader's formation state (see :meth:`join`) and restarts
        its reference where it stands."""
        self.lead = new_leader_state([sense.p])

    def _step(self, sense) -> list:
        """Publish the own reading once, then wait for every live member's."""
        out = []
        k = sense.tick
        got = self.readings.setdefault(k, {})
        if self.id not in got:
            intens, reading = self._reading(sense)
            out.append(reading)
            got[self.id] = (intens, sense.track)
        if all(a in got for a in sense.live if a in self.members and a not in self.lost):
            self.pending_sense = None
            out += self._lead(sense, got)
            self.readings = {t: r for t, r in self.readings.items() if t > k}
        return out

    def _lead(self, sense: wire.Sense, got: dict) -> list:
        k = sense.tick
        m = len(sense.mics)
        intens = np.zeros((m, 4))
        pos = np.zeros((m, 4, 2))
        valid = np.ones(m, dtype=np.bool_)
        for a in self.members:
            r = got.get(a)  # (intens, track); None: lost on the way, or a lost member
            if r is None or len(r[0]) != m or len(r[1]) != m:
                valid[:] = False
                continue
            intens[:, a] = r[0]
            pos[:, a] = r[1]
        noise = self.noise
        noise.refill(m + 1)
        noise.pos[0] = formation_tick(
            self.f, intens, pos, valid, m, noise.z[0], noise.eps[0], noise.pos[0], self.prm
        )
        p, v = sense.p, sense.vel
        ux, uy = leader_command(self.lead, 0, self.f, p[0], p[1], v[0], v[1], self.prm)
        ux, uy = self.age.command(sense, self.lead, ux, uy)
        f = formation_report(self.f)
        self.tick = k
        t = self._time(k)
        out = [
            self._msg(
                "cmd",
                wire.key_cmd(self.run, self.id),
                t,
                tick=k,
                u=[ux, uy],
                mode=float(f.mode),
                map_seq=0,
                fmode=float(f.mode),
            )
        ]
        if k % self.status_every == 0 or f.switched:
            out.append(self._status(t, f, p))
        return out

    def state_vector(self) -> list:
        return leader_vector(self.f, self.lead, 0, self.noise.consumed())

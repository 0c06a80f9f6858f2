"""The agent node: one robot's estimation, mode switching and control, around the core kernels.

It knows only its own sensing (``sense`` messages), its peers' messages and its parameters.
Explorers (scenario 2) keep a replica of the explored-area map, broadcast their changes at once
and their whole replica periodically (anti-entropy). In the formation (scenario 1) every member
shares its readings; both leaders run the formation estimator on them (so either can coordinate:
the lowest-id live leader's mode is the formation's), leaders track their reference with PD
control and followers keep the bearings. Transport-free: ``handle()`` returns messages.
"""
from __future__ import annotations

import math

import numpy as np

from soundseek.model.control import bearing_command
from soundseek.model.exploration import (Replica, explorer_report, explorer_tick,
                                         new_explorer_state)
from soundseek.model.formation import (formation_report, formation_tick, leader_command,
                                       new_formation_state, new_leader_state)
from soundseek.model.measurement import escape_window, mean_intensity, noise_window
from soundseek.core import wire
from soundseek.model.metrics import explorer_vector, leader_vector, tick_time
from soundseek.core.params import SINGLE, Scenario, kernel_params
from soundseek.core import setup
from soundseek.model.acoustics import mic_offsets

ANTI_ENTROPY_S = 1.0      #: period of whole-replica broadcasts [s of sim time] ...
AE_TEAM = 4               #: ... in teams of up to this many explorers (see anti_entropy_schedule)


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


class AgentNode:
    def __init__(self, scenario: Scenario, run: str, ident: int) -> None:
        if not 0 <= ident < scenario.n_agents:
            raise ValueError(f"agent id {ident} outside 0..{scenario.n_agents - 1}")
        self.s = scenario
        self.run = run
        self.id = ident
        self.fp = scenario.fingerprint()
        ph = scenario.physics
        self.spp = ph.steps_per_period
        self.dt = self.spp * ph.ts
        self.offsets = mic_offsets(ph.mic_radius)
        start = setup.initial_positions(scenario)[ident]
        self.seq: dict = {}
        self.tick = -1
        self.done = False
        self.pending_sense = None
        self.rejoined = False
        self.fault_model = None        # set by the shell when faults act on this agent
        self.status_every = max(1, int(round(0.1 / self.dt)))
        self.map_seq = 0
        self.prm = kernel_params(scenario)
        if scenario.kind == SINGLE:
            self.role = "leader" if ident in scenario.single.leaders else "follower"
            starts = setup.initial_positions(scenario)
            self.bd = setup.desired_bearings(starts)[ident]
            self.members = list(range(4))
            self.readings: dict = {}      # tick -> {agent: (intens, track)}
            self.lost: set = set()         # members whose liveliness token went away
            if self.role == "leader":
                self.f = new_formation_state()
                self.lead = new_leader_state([start])
                self.noise = noise_window(scenario, [setup.FORMATION_STREAM])
        else:
            self.role = "explorer"
            self.e = new_explorer_state(start, ident)
            self.noise = noise_window(scenario, [ident])
            self.escape = escape_window(scenario, [ident])
            self.replica = Replica(scenario.multi.max_areas)
            self.peer_seen = {}            # peer -> highest map_seq received
            self.waiting: dict = {}        # peer -> map_seq announced by the world, not yet seen
            self._noted = None             # the last sense whose map_seq entries were noted
            self.peer_msgs: list = []      # map messages not yet applied
            self.ae_every, self.ae_offset = anti_entropy_schedule(scenario.n_agents, ident,
                                                                  self.dt)

    # -------------------------------------------------------------- helpers
    def _msg(self, kind: str, key: str, t: float, **fields) -> tuple:
        """(key, bytes) of a message; sequence numbers count per key."""
        seq = self.seq[key] = self.seq.get(key, 0) + 1
        return key, wire.encode(kind, self.id, seq, t, **fields)

    def _time(self, tick: int) -> float:
        return float(tick_time(tick, self.spp, self.s.physics.ts))

    def subscriptions(self) -> list:
        keys = [wire.key_sense(self.run, self.id), wire.key_world_end(self.run)]
        if self.role == "leader":
            keys.append(wire.prefix(self.run) + "/formation/reading/*")
        if self.role == "explorer":
            keys.append(wire.prefix(self.run) + "/map/areas/*")
        return keys

    def replica_snapshot(self) -> bytes:
        """The whole replica as a map message (answers a rejoining peer's query).

        A query reply is not a publication on the agent's map key, so it takes sequence number 0
        and leaves the key's numbering (which receivers use to count missed messages) alone.
        """
        k = max(self.tick, 0)
        r = self.replica
        return wire.encode("map", self.id, 0, self._time(k), tick=k, map_seq=self.map_seq,
                           full=True, areas=r.area_rows()[:, :5].tolist(),
                           growths=r.growth_rows().tolist())

    # -------------------------------------------------------------- dispatch
    def handle(self, kind: str, sender, msg: dict) -> list:
        if self.done:
            return []
        if kind == "world_end":
            return self._final(msg)
        if kind == "sense":
            if msg.get("fp") not in (None, self.fp):
                raise ScenarioMismatch(
                    f"agent {self.id}: this host's scenario differs from the world's "
                    f"(fingerprint {self.fp} here, {msg['fp']} there): give every process the "
                    "same scenario file and options")
            self.pending_sense = msg
        elif kind == "reading" and self.role == "leader":
            if msg["tick"] >= self.tick:
                self.readings.setdefault(msg["tick"], {})[sender] = msg
        elif kind == "map" and self.role == "explorer" and sender != self.id:
            self.peer_msgs.append(msg)
            self._seen(sender, msg["map_seq"])
        return self._try_tick()

    def _seen(self, peer: int, map_seq: int) -> None:
        seen = self.peer_seen[peer] = max(self.peer_seen.get(peer, 0), map_seq)
        want = self.waiting.get(peer)
        if want is not None and seen >= want:
            del self.waiting[peer]

    def _try_tick(self) -> list:
        sense = self.pending_sense
        if sense is None:
            return []
        if self.tick == -1 and sense["tick"] > 0 and not self.rejoined:
            self.rejoined = True
            self._rejoin(sense)
        if self.role == "explorer":
            if sense is not self._noted:
                # the world lists the peers whose map_seq changed in the last period; a change
                # not received yet is still on its way: wait for it (lockstep determinism)
                self._noted = sense
                for peer, seq in sense.get("map_seq") or []:
                    if peer != self.id and self.peer_seen.get(peer, 0) < seq:
                        self.waiting[peer] = max(self.waiting.get(peer, 0), seq)
            if self.waiting:
                return []
            self.pending_sense = None
            return self._explorer_tick(sense)
        if self.role == "follower":
            self.pending_sense = None
            return self._reading(sense) + self._follower_tick(sense)
        # leader: publish the own reading once, then wait for every live member's
        out = []
        k = sense["tick"]
        got = self.readings.setdefault(k, {})
        if self.id not in got:
            out += self._reading(sense)
            got[self.id] = {"intens": self._own_intens, "track": sense["track"]}
        if all(a in got for a in sense["live"] if a in self.members and a not in self.lost):
            self.pending_sense = None
            out += self._leader_tick(sense, got)
            self.readings = {t: r for t, r in self.readings.items() if t > k}
        return out

    def peer_missed(self, kind: str, sender: int, msg: dict, later: bool = False) -> list:
        """A peer message was lost (or held back) on the way: do not wait for it.

        A map change still counts as seen for the lockstep watermark (anti-entropy repairs the
        replica later; a held-back change is merged when it arrives); a formation reading
        missing for its period makes that period's measurement invalid.
        """
        if kind == "map" and self.role == "explorer":
            self._seen(sender, msg["map_seq"])
        elif kind == "reading" and self.role == "leader" and msg["tick"] >= self.tick:
            self.readings.setdefault(msg["tick"], {})[sender] = None
        return self._try_tick()

    def member_changed(self, agent: int, alive: bool) -> list:
        """A formation member's liveliness changed: stop (or resume) waiting for its readings."""
        if self.role != "leader" or agent == self.id:
            return []
        if alive:
            self.lost.discard(agent)
            return []
        self.lost.add(agent)
        return self._try_tick()

    def _rejoin(self, sense: dict) -> None:
        """A restarted agent joins a run in progress: it starts listening where it stands.

        An explorer has merged its peers' replicas (queried before it joined), so it is caught up
        with their map changes so far, and it numbers its own new map entries after the ones
        it made in its earlier life. A leader has adopted the formation state of the other leader
        (see :meth:`adopt_formation`) and restarts its reference where it stands.
        """
        p = sense["p"]
        if self.role == "explorer":
            self.e = new_explorer_state(p, self.id)
            self.e[0]["map_seq"] = self.replica.next_seq(self.id)
            for peer, seq in sense.get("map_seq") or []:
                self._seen(peer, seq)
        elif self.role == "leader":
            self.lead = new_leader_state([p])

    def formation_snapshot(self) -> bytes:
        """The formation's estimate, mode and noise position (answers a rejoining leader)."""
        return wire.encode("fstate", self.id, 0, max(self._time(max(self.tick, 0)), 0.0),
                           tick=self.tick, f=list(self.f[0].tolist()),
                           consumed=self.noise.consumed())

    def adopt_formation(self, msg: dict) -> None:
        """Take over the other leader's formation state (a restarted leader)."""
        self.f[0] = tuple(msg["f"])
        self.noise = noise_window(self.s, [setup.FORMATION_STREAM])
        self.noise.skip(msg["consumed"])

    # -------------------------------------------------------------- formation
    def _reading(self, sense: dict) -> list:
        mics = np.asarray(sense["mics"], dtype=float)
        self._own_intens = [float(mean_intensity(row)) for row in mics]
        t = self._time(sense["tick"])
        return [self._msg("reading", wire.key_reading(self.run, self.id), t, tick=sense["tick"],
                          intens=self._own_intens, track=sense["track"].tolist())]

    def _follower_tick(self, sense: dict) -> list:
        rel = np.asarray(sense["rel"], dtype=float)
        order = np.argsort(rel[:, 0], kind="stable")
        rel = rel[order]
        rel_p = np.ascontiguousarray(rel[:, 1:3])
        rel_v = np.ascontiguousarray(rel[:, 3:5])
        b = np.ascontiguousarray(self.bd[rel[:, 0].astype(int)])
        c = self.s.control
        ux, uy = bearing_command(rel_p, rel_v, b, c.kp_f, c.kd_f)
        self.tick = sense["tick"]
        return [self._msg("cmd", wire.key_cmd(self.run, self.id), self._time(self.tick),
                          tick=self.tick, u=[ux, uy], mode=0.0, map_seq=0)]

    def _leader_tick(self, sense: dict, got: dict) -> list:
        k = sense["tick"]
        m = len(sense["mics"])
        intens = np.zeros((m, 4))
        pos = np.zeros((m, 4, 2))
        valid = np.ones(m, dtype=np.bool_)
        for a in self.members:
            r = got.get(a)      # None: lost on the way, or a lost member
            if r is None or len(r["intens"]) != m or len(r["track"]) != m:
                valid[:] = False
                continue
            intens[:, a] = r["intens"]
            pos[:, a] = r["track"]
        noise = self.noise
        noise.refill(m + 1)
        noise.pos[0] = formation_tick(self.f, intens, pos, valid, m, noise.z[0], noise.eps[0],
                                      noise.pos[0], self.prm)
        p, v = sense["p"], sense["vel"]
        ux, uy = leader_command(self.lead, 0, self.f, p[0], p[1], v[0], v[1], self.prm)
        f = formation_report(self.f)
        self.tick = k
        t = self._time(k)
        out = [self._msg("cmd", wire.key_cmd(self.run, self.id), t, tick=k, u=[ux, uy],
                         mode=float(f.mode), map_seq=0, fmode=float(f.mode))]
        if k % self.status_every == 0 or f.switched:
            out.append(self._status(t, f.mode, f.mu_s, f.P, f.mx, f.my, f.switches, 0, p))
        return out

    # -------------------------------------------------------------- exploration
    def _explorer_tick(self, sense: dict) -> list:
        k = sense["tick"]
        # peer changes of earlier ticks, in (tick, sender, seq) order whatever the arrival order
        ready = sorted((m for m in self.peer_msgs if m["tick"] < k),
                       key=lambda m: (m["tick"], m["sender"], m["map_seq"]))
        self.peer_msgs = [m for m in self.peer_msgs if m["tick"] >= k]
        for msg in ready:
            self.replica.merge_rows(msg["areas"], msg["growths"])
        mics = np.asarray(sense["mics"], dtype=float)[:, None, :]
        m = mics.shape[0]
        valid = np.ones(m, dtype=np.bool_)
        pos = np.asarray([sense["p"]], dtype=float)
        vel = np.asarray([sense["vel"]], dtype=float)
        noise, escape = self.noise, self.escape
        noise.refill(m + 1)
        escape.refill(1)
        r = self.replica
        ux, uy = explorer_tick(self.e, 0, mics, m, valid, pos, vel, self.offsets, noise.z,
                               noise.eps, noise.pos, escape.values, escape.pos, r.areas[None],
                               r.growths[None], r.counts[None], self.prm)
        e = explorer_report(self.e)
        self.tick = k
        t = self._time(k)
        out = []
        change = r.change(e)
        if change is not None:
            areas, growths = change
            self.map_seq += 1
            out.append(self._msg("map", wire.key_map(self.run, self.id), t, tick=k,
                                 map_seq=self.map_seq, full=False, areas=areas, growths=growths))
        elif k > 0 and k % self.ae_every == self.ae_offset and r.counts[0] > 0:
            self.map_seq += 1
            out.append(self._map_message(k, full=True))
        out.append(self._msg("cmd", wire.key_cmd(self.run, self.id), t, tick=k, u=[ux, uy],
                             mode=float(e.mode), map_seq=self.map_seq))
        if k % self.status_every == 0 or e.switched:
            out.append(self._status(t, e.mode, e.mu_s, e.P, e.mx, e.my, e.switches,
                                    int(e.detections), sense["p"], map_hash=r.digest()))
        return out

    def _map_message(self, k: int, full: bool) -> tuple:
        r = self.replica
        return self._msg("map", wire.key_map(self.run, self.id), self._time(k), tick=k,
                         map_seq=self.map_seq, full=full,
                         areas=r.area_rows()[:, :5].tolist(), growths=r.growth_rows().tolist())

    # -------------------------------------------------------------- status / end
    def _status(self, t, mode, mu_s, P, mx, my, switches, dets, p, map_hash=None) -> tuple:
        extra = {} if map_hash is None else {"map": map_hash}
        return self._msg("status", wire.key_status(self.run, self.id), t, tick=max(self.tick, 0),
                         mode=float(mode), mu_s=float(mu_s), P=float(P), K=math.hypot(mx, my),
                         mu_theta=math.atan2(my, mx), switches=int(switches), role=self.role,
                         detections=dets, p=[float(p[0]), float(p[1])], **extra)

    def state_vector(self) -> list:
        if self.role == "explorer":
            return explorer_vector(self.e, 0, self.noise.consumed(), self.escape.consumed())
        if self.role == "leader":
            return leader_vector(self.f, self.lead, 0, self.noise.consumed())
        return []

    def _final(self, end: dict) -> list:
        self.done = True
        fields = dict(tick=end["tick"], state=self.state_vector())
        if self.fault_model is not None:
            fields["faults"] = {k: int(v) for k, v in sorted(self.fault_model.lost.items())}
        if self.role == "explorer":
            fields["areas"] = self.replica.area_rows()[:, :5].tolist()
            fields["growths"] = self.replica.growth_rows().tolist()
        return [self._msg("final", wire.key_final(self.run, self.id), end["t"], **fields)]

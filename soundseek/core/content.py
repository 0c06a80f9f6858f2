"""What a message's content can be checked for against the scenario, one check per kind.

The wire contract (:mod:`soundseek.core.wire`) bounds what any run could send; :class:`Content`
bounds what *this* run can: agent ids below the team size, at most one control period of
readings, one row per body and per source, positions within :attr:`Content.bound` of the world,
intensities at most what the sources give, explored areas with the scenario's r₀, modes 0 or 1,
each agent's role, the length of each role's final state, a front end's measurement (``cmd``'s
``doa``, ``step``) only from an explorer of an audio run. A failed check raises
:class:`~soundseek.core.wire.WireError` with the reason. The receiver guards
(:mod:`soundseek.core.guard`) run these before their stream checks.
"""

from __future__ import annotations

import math

import msgspec
import numpy as np

from soundseek.core import initial, wire
from soundseek.core.jit import kernel
from soundseek.core.params import MULTI, Scenario, end_tick


def fail(reason: str):
    """Refuse the message being checked."""
    raise wire.WireError(reason)


@kernel
def _cols_within(a, c0, c1, bound) -> bool:
    """|a[i, j]| <= bound for every row i and c0 <= j < c1 (a 2-D float array; NaN fails)."""
    for i in range(a.shape[0]):
        for j in range(c0, c1):
            if not abs(a[i, j]) <= bound:
                return False
    return True


class Content:
    """The scenario's bounds on a message's fields; :attr:`by_kind` maps a kind to its check
    ``check(msg, tick, sender)`` (senses have :meth:`sense`, which also takes the receiver).

    ``state_len`` (role -> numbers in its final state) is the ground station's: without it every
    final state is refused.

    The position bound is twice the world's extent, plus ten times the distance the reference
    speed covers in the whole run, plus 100 m (agents move at about the reference speed); the
    bodies of the world's end are not bounded, so that a run in which a body ran away still ends.
    """

    def __init__(self, scenario: Scenario, state_len: dict | None = None) -> None:
        s = scenario
        self.n = s.n_agents
        self.spp = s.physics.steps_per_period
        self.end = end_tick(s)
        self.multi = s.kind == MULTI
        self.audio = s.sensing.audio
        self.fp = s.fingerprint()
        sources = np.asarray(initial.sources(s), dtype=float).reshape(-1, 2)
        starts = np.asarray(initial.initial_positions(s), dtype=float).reshape(-1, 2)
        extent = (
            float(np.max(np.abs(np.vstack([sources, starts]))))
            if sources.size
            else float(np.max(np.abs(starts)))
        )
        self.bound = 2.0 * extent + 10.0 * s.control.c * s.end_time + 100.0
        self.n_sources = sources.shape[0]
        self.i_max = max(1, self.n_sources) * s.physics.w0 / (4.0 * math.pi) * (1.0 + 1e-9)
        self.r0 = s.multi.r0
        self.max_areas = s.multi.max_areas
        self.roles = [initial.role(s, a) for a in range(self.n)]
        self.state_len = state_len or {}
        #: a sense with this run's bounds (:func:`soundseek.core.wire.bounded_sense`): what an
        #: agent's decoder checks in C, and :meth:`sense` of a sense the contract decoded
        self.sense_type = wire.bounded_sense(self.n, self.spp, self.bound, self.i_max, self.multi)
        self._sense_bounds = msgspec.msgpack.Decoder(self.sense_type)
        position = f"a position more than {self.bound:.0f} m away"
        team = f"an agent id not in this team of {self.n}"
        self._hints = {
            "p": position,
            "track": position,
            "mics": f"not 1..{self.spp} readings, or an intensity above what the sources give",
            "live": team,
            "map_seq": team if self.multi else "map_seq in a single-source run",
            "rel": "rel in a multi-source run",
        }
        self.by_kind = {
            "cmd": self.cmd,
            "status": self.status,
            "reading": self.reading,
            "map": self.map,
            "world_state": self.world_state,
            "world_end": self.world_end,
            "final": self.final,
        }

    # -------------------------------------------------------------- fields
    def ids(self, ids, what: str) -> None:
        if len(set(ids)) != len(ids):
            fail(f"{what}: an agent id is repeated")
        if ids and max(ids) >= self.n:
            fail(f"{what}: agent {max(ids)} is not in this team of {self.n}")

    def within(self, arr, what: str, cols=(0, None), bound=None) -> None:
        """Columns ``cols`` (first, end) of the rows of ``arr`` are within ±bound."""
        bound = self.bound if bound is None else bound
        a = np.asarray(arr, dtype=np.float64)
        if len(a) and not _cols_within(
            a, cols[0], a.shape[1] if cols[1] is None else cols[1], float(bound)
        ):
            fail(f"{what}: a position more than {bound:.0f} m away")

    def pos(self, p, what: str) -> None:
        if abs(p[0]) > self.bound or abs(p[1]) > self.bound:
            fail(f"{what}: a position more than {self.bound:.0f} m away")

    def mode(self, v, what: str = "mode") -> None:
        if v != 0.0 and v != 1.0:
            fail(f"{what} {v} is neither listening (0) nor movement (1)")

    def readings(self, rows, track, what: str) -> None:
        m = len(rows)
        if not 1 <= m <= self.spp:
            fail(f"{what}: {m} readings, a control period has 1..{self.spp}")
        if track is not None:
            if len(track) != m:
                fail(f"{what}: {m} readings but {len(track)} positions")
            self.within(track, "track")
        if float(np.asarray(rows).max()) > self.i_max:
            fail(f"{what}: an intensity above what the sources give")

    def areas(self, areas, growths, tau) -> None:
        n = self.n
        if len(areas) > self.max_areas or len(growths) > self.max_areas:
            fail("more explored areas than a replica holds")
        if len(areas):
            a = np.asarray(areas)
            key = a[:, :2]
            if not (
                np.all(key == np.floor(key))
                and a[:, 0].min() >= 0
                and a[:, 0].max() < n
                and a[:, 1].min() >= 0
                and a[:, 1].max() <= tau + 1
            ):
                fail("areas: not (creator in the team, sequence number) keys")
            if not np.all(a[:, 4] == self.r0):
                fail("areas: a radius other than r0")
            self.within(a, "areas", (2, 4))
        if len(growths):
            g = np.asarray(growths)
            key = g[:, :4]
            ids = g[:, [0, 2]]
            seqs = g[:, [1, 3]]
            if not (
                np.all(key == np.floor(key))
                and ids.min() >= 0
                and ids.max() < n
                and seqs.min() >= 0
                and seqs.max() <= tau + 1
            ):
                fail("growths: not (agent in the team, sequence number) keys")
            self.within(g, "growths", (4, 6))

    # -------------------------------------------------------------- kinds
    def sense(self, msg: wire.Sense, tau: int, agent: int | None = None) -> None:
        """A sense, as ``agent`` receives it (None: a receiver that is no agent): the bounds of
        :attr:`sense_type` (unless it was decoded as one), then what relates its fields."""
        if type(msg) is not self.sense_type:
            self.sense_bounds(msg)
        live = msg.live
        if len(set(live)) != len(live):
            fail("live: an agent id is repeated")
        if agent is not None and agent not in live:
            fail(f"a sense for agent {agent}, which it does not list as live")
        ms = msg.map_seq
        if ms:
            if len({a for a, _v in ms}) != len(ms):
                fail("map_seq: an agent id is repeated")
            for _a, v in ms:
                if v > tau + 1:
                    fail("map_seq: more map changes than ticks")
        if not self.multi and agent is not None:
            self._rel(msg.rel, agent)
        if len(msg.track) != len(msg.mics):
            fail(f"mics: {len(msg.mics)} readings but {len(msg.track)} positions")

    def sense_bounds(self, msg: wire.Sense) -> None:
        """The bounds of :attr:`sense_type` on a sense decoded with the contract's."""
        try:
            self._sense_bounds.decode(wire.pack(msg))
        except msgspec.ValidationError as exc:
            field = str(exc).rpartition("`$.")[2].split("[")[0].rstrip("`")
            fail(f"{self._hints.get(field, 'beyond this run')} ({exc})")

    def _rel(self, rel, agent: int) -> None:
        if rel is wire.UNSET:
            fail("a single-source sense without rel")
        rel = np.asarray(rel, dtype=np.float64).reshape(-1, 5)
        ids = rel[:, 0]
        if len(rel) > self.n - 1 or not np.all(ids == np.floor(ids)):
            fail("rel: not one row per other member")
        ids = [int(x) for x in ids]
        self.ids(ids, "rel")
        if agent in ids or (ids and min(ids) < 0):
            fail("rel: a row for this agent itself")
        self.within(rel, "rel", (1, 3), 2.0 * self.bound)

    def cmd(self, msg: wire.Cmd, tau: int, sender) -> None:
        self.mode(msg.mode)
        if msg.fmode is not None and msg.fmode is not wire.UNSET:
            self.mode(msg.fmode, "fmode")
        if msg.map_seq > tau + 1:
            fail("map_seq: more map changes than ticks")
        if (
            msg.doa is not wire.UNSET
            or msg.step is not wire.UNSET
            or msg.listening is not wire.UNSET
        ):
            self._measured(msg, sender)

    def _measured(self, msg: wire.Cmd, sender) -> None:
        """A front end's measurement comes only from an explorer under audio sensing, its step
        and whether it listened only with its DoA (the bounds are the contract's)."""
        if not self.audio:
            fail("a front end measurement (doa, step) in a run without audio sensing")
        if self.roles[sender] != "explorer":
            fail(f"a front end measurement (doa, step) from a {self.roles[sender]}")
        if msg.doa is wire.UNSET:
            fail("step without doa" if msg.step is not wire.UNSET else "listening without doa")

    def status(self, msg: wire.Status, tau: int, sender) -> None:
        if msg.role != self.roles[sender]:
            fail(f"agent {sender} is a {self.roles[sender]}, not a {msg.role}")
        self.mode(msg.mode)
        self.pos(msg.p, "p")
        if msg.detections > tau + 1:
            fail("more detections than ticks")

    def reading(self, msg: wire.Reading, tau: int, sender) -> None:
        if self.multi:
            fail("formation readings in a multi-source run")
        self.readings(msg.intens, msg.track, "intens")

    def map(self, msg: wire.Map, tau: int, sender) -> None:
        if not self.multi:
            fail("explored areas in a single-source run")
        areas, growths = msg.areas, msg.growths
        self.areas(areas, growths, tau)
        if not msg.full:
            if len(areas) + len(growths) != 1:
                fail("a map change holds exactly one area or one growth")
            who = areas[0][0] if len(areas) else growths[0][2]
            if who != sender:
                fail(f"agent {sender} announcing a change made by agent {int(who)}")
        if msg.map_seq > tau + 1:
            fail("map_seq: more map changes than ticks")

    def world_state(self, msg: wire.WorldState, tau: int, sender) -> None:
        if msg.fp is not wire.UNSET and msg.fp != self.fp:
            fail("another scenario's fingerprint")
        n = self.n
        if len(msg.pos) != n or len(msg.vel) != n or len(msg.modes) != n:
            fail(f"not one row per agent ({n})")
        if len(msg.sources) != self.n_sources:
            fail(f"not one row per source ({self.n_sources})")
        self.ids(msg.silent, "silent")
        self.within(msg.pos, "pos")
        self.within(msg.sources, "sources")
        for m in msg.modes:
            if m is not None:
                self.mode(m)

    def world_end(self, msg: wire.WorldEnd, tau: int, sender) -> None:
        if len(msg.bodies) != self.n:
            fail(f"not one body per agent ({self.n})")
        if len(msg.sources) != self.n_sources:
            fail(f"not one row per source ({self.n_sources})")
        self.within(msg.sources, "sources")
        reason = msg.reason
        if self.multi and (reason != "duration" or tau != self.end):
            fail(
                f"a multi-source run ends at its duration (tick {self.end}), not {reason!r} "
                f"at tick {tau}"
            )
        if not self.multi and (
            reason == "duration" or (reason == "time limit" and tau != self.end)
        ):
            fail(f"a single-source run does not end by {reason!r} at tick {tau}")

    def final(self, msg: wire.Final, tau: int, sender) -> None:
        role = self.roles[sender]
        if role not in self.state_len:
            fail("final states go to the ground station")
        if len(msg.state) != self.state_len[role]:
            fail(f"a {role}'s state has {self.state_len[role]} numbers, not {len(msg.state)}")
        areas = msg.areas or []
        growths = msg.growths or []
        if role != "explorer" and (len(areas) or len(growths)):
            fail("explored areas from a formation member")
        self.areas(areas, growths, tau)

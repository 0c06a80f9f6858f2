"""Scenario 2: an independent explorer's mode machine, virtual velocity and explored areas.

Explored areas form a replicated map whose merge is commutative, associative and idempotent: an
area is keyed by (creator, sequence) and its radius is r_0·k_r^n where n counts the distinct growth
events, each keyed by (detector, sequence); merging is a set union, so a growth is applied once per
detection whatever the order, repetition or loss of messages.

When listening ends: a detection (μ_s ≤ μ_s,thresh) at the agent's position grows the containing
area (the one with the nearest centre) or creates one of radius r_0; then, except at the first
switch, an agent inside an area escapes with v̄ = k_r' r_t (cos θ_rd, sin θ_rd), θ_rd a random
multiple of π/4, otherwise v̄ = k_v v̄ + μ_s (cos μ_θ, sin μ_θ); it moves at speed c along v̄ until
‖p − p_meas‖ ≥ γ‖v̄‖ (SPEC.md, eq. virtual_v). An explorer's state is one :data:`EXPLORER`
record; nodes read it through :func:`explorer_report`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from soundseek.core.jit import bound, kernel
from soundseek.model.control import pd_command
from soundseek.model.estimation import ESTIMATE, listening_done, rbe_update, reset
from soundseek.model.measurement import agent_measurement, noisy
from soundseek.model.modes import LISTENING, MOVEMENT, TO_LISTENING, TO_MOVEMENT

#: an explorer's state: its mode, estimate, p_meas, v̄, PD reference (p_d, ṗ_d), counters, the
#: map change of its last tick (event, its row in the replica), its map sequence number, its
#: last detection and its id (creator id of its map entries)
EXPLORER = np.dtype(
    [("mode", np.float64)]
    + ESTIMATE.descr
    + [
        (name, np.float64)
        for name in (
            "pmx",
            "pmy",
            "vbx",
            "vby",
            "pdx",
            "pdy",
            "vdx",
            "vdy",
            "switches",
            "ends",
            "detections",
            "just",
            "event",
            "event_row",
            "map_seq",
            "detx",
            "dety",
            "id",
        )
    ],
    align=True,
)
EVENT_NONE, EVENT_GROWTH, EVENT_NEW = 0.0, 1.0, 2.0

# columns of the area and growth tables (a table row is a wire row: areas carry 5 of them)
_CREATOR, _SEQ, _CX, _CY, _R0, _NGROW = range(6)
_ACREATOR, _ASEQ, _GROWER, _GSEQ, _X, _Y = range(6)


def new_explorer_state(p, ident: int) -> np.ndarray:
    """The one-row state table of explorer ``ident`` starting, listening, at ``p``."""
    e = np.zeros(1, dtype=EXPLORER)
    x = e[0]
    x["id"] = ident
    x["mode"] = LISTENING
    reset(x)
    x["pdx"], x["pdy"] = p[0], p[1]
    return e


class Report(NamedTuple):
    """What a node reads of an explorer's state after its tick: its status and its map change."""

    mode: float
    mu_s: float
    P: float
    mx: float
    my: float
    switches: float
    detections: float
    switched: bool  #: the tick switched mode
    event: float  #: the map change it made (EVENT_*) ...
    event_row: float  #: ... and its row in the replica


@kernel
def _report(e, a):
    x = e[a]
    return (
        x["mode"],
        x["mu_s"],
        x["P"],
        x["mx"],
        x["my"],
        x["switches"],
        x["detections"],
        x["just"] != 0.0,
        x["event"],
        x["event_row"],
    )


def explorer_report(e, a: int = 0) -> Report:
    """The :class:`Report` of explorer a (row a of its state table ``e``)."""
    return tuple.__new__(Report, _report(e, a))


def explorer_reporter(e):
    """:func:`explorer_report` for state tables of ``e``'s type, called every tick
    (:func:`soundseek.core.jit.bound`)."""
    report = bound(_report, e, 0)
    return lambda e, a=0: tuple.__new__(Report, report(e, a))


def area_growths(rows):
    """n of an area row (or of each row of a table): the distinct growth events naming it."""
    return np.asarray(rows)[..., _NGROW]


class Replica:
    """One agent's copy of the explored-area map (arrays the kernels work on)."""

    def __init__(self, capacity: int = 4096) -> None:
        self.areas = np.zeros((capacity, 6))
        self.growths = np.zeros((capacity, 6))
        self.counts = np.zeros(2, dtype=np.int64)  # [areas, growths]
        self._digest_rows = None  # the rows (as bytes) of the digest last computed
        self._digest = ""

    def copy(self) -> Replica:
        r = Replica(self.areas.shape[0])
        r.areas[:] = self.areas
        r.growths[:] = self.growths
        r.counts[:] = self.counts
        return r

    def area_rows(self) -> np.ndarray:
        return self.areas[: self.counts[0]]

    def growth_rows(self) -> np.ndarray:
        return self.growths[: self.counts[1]]

    def next_seq(self, ident: int) -> float:
        """The map sequence number explorer ``ident`` takes after its entries in this replica."""
        own = [a[_SEQ] for a in self.area_rows() if a[_CREATOR] == ident]
        own += [g[_GSEQ] for g in self.growth_rows() if g[_GROWER] == ident]
        return max(own) + 1.0 if own else 0.0

    def change(self, report: Report):
        """The map change an explorer's tick made (its :class:`Report`) as wire rows
        (areas, growths), or None."""
        event, row = report.event, int(report.event_row)
        if event == EVENT_NONE:
            return None
        if event == EVENT_NEW:
            return [self.areas[row, :5].tolist()], []
        return [], [self.growths[row].tolist()]

    def detections(self) -> list:
        """Every detection point [[x, y], ...] (area centres and growth events), sorted by key."""
        pts = [((a[_CREATOR], a[_SEQ]), [a[_CX], a[_CY]]) for a in self.area_rows().tolist()]
        pts += [((g[_GROWER], g[_GSEQ]), [g[_X], g[_Y]]) for g in self.growth_rows().tolist()]
        return [p for _k, p in sorted(pts)]

    def circles(self, kr: float) -> list:
        """[[x, y, r], ...] sorted by key."""
        rows = sorted(self.area_rows().tolist(), key=lambda a: (a[0], a[1]))
        return [[a[_CX], a[_CY], area_radius(a[_R0], int(a[_NGROW]), kr)] for a in rows]

    def key(self) -> tuple:
        """A canonical value: equal replicas have equal keys."""
        areas = sorted(tuple(a) for a in self.area_rows().tolist())
        growths = sorted(tuple(g) for g in self.growth_rows().tolist())
        return tuple(areas), tuple(growths)

    def digest(self) -> str:
        """16 hex digits of :meth:`key`: equal replicas, equal digests (computed again only
        when the rows changed: an explorer sends it with every status)."""
        rows = self.area_rows().tobytes() + b"|" + self.growth_rows().tobytes()
        if rows != self._digest_rows:
            import hashlib

            self._digest = hashlib.sha256(repr(self.key()).encode()).hexdigest()[:16]
            self._digest_rows = rows
        return self._digest

    def merge_rows(self, areas, growths) -> bool:
        """Merge areas [[creator, seq, cx, cy, r0], ...] and growths [[area creator, area seq,
        detector, detector seq, x, y], ...]; True if anything was new."""
        a = _table(areas, 5)
        g = _table(growths, 6)
        if a.shape[0] == 0 and g.shape[0] == 0:
            return False
        # one compiled call for the whole message (rows applied in order, areas first)
        return bool(merge_tables(self.areas, self.growths, self.counts, a, g))


def _table(rows, width: int) -> np.ndarray:
    """Rows (lists or an array; extra columns ignored) as a contiguous (n, width) float array."""
    arr = np.asarray(rows, dtype=np.float64)
    if arr.size == 0:
        return np.zeros((0, width))
    if arr.ndim != 2 or arr.shape[1] < width:
        raise ValueError(f"expected rows of at least {width} numbers, got shape {arr.shape}")
    return np.ascontiguousarray(arr[:, :width])


@kernel
def area_radius(r0, n, kr):
    """r_0 grown n times by k_r."""
    r = r0
    for _ in range(n):
        r *= kr
    return r


@kernel
def containing_area(areas, counts, px, py, kr):
    """(row, radius) of the area with the nearest centre that contains (px, py), or (−1, 0)."""
    best = -1
    best_d = np.inf
    best_r = 0.0
    for a in range(counts[0]):
        dx = px - areas[a, 2]
        dy = py - areas[a, 3]
        d = math.sqrt(dx * dx + dy * dy)
        r = area_radius(areas[a, 4], int(areas[a, 5]), kr)
        if d <= r and d < best_d:
            best = a
            best_d = d
            best_r = r
    return best, best_r


@kernel
def apply_area(areas, growths, counts, creator, seq, cx, cy, r0):
    """Insert an area unless its key is known; returns 1 if inserted."""
    for a in range(counts[0]):
        if areas[a, 0] == creator and areas[a, 1] == seq:
            return 0
    row = counts[0]
    if row >= areas.shape[0]:
        raise ValueError("explored-area replica is full")
    n = 0
    for g in range(counts[1]):
        if growths[g, 0] == creator and growths[g, 1] == seq:
            n += 1
    areas[row, 0] = creator
    areas[row, 1] = seq
    areas[row, 2] = cx
    areas[row, 3] = cy
    areas[row, 4] = r0
    areas[row, 5] = n
    counts[0] = row + 1
    return 1


@kernel
def apply_growth(areas, growths, counts, acreator, aseq, grower, gseq, x, y):
    """Insert a growth event unless known; grows its area if present; returns 1 if inserted."""
    for g in range(counts[1]):
        if growths[g, 2] == grower and growths[g, 3] == gseq:
            return 0
    row = counts[1]
    if row >= growths.shape[0]:
        raise ValueError("explored-area replica is full")
    growths[row, 0] = acreator
    growths[row, 1] = aseq
    growths[row, 2] = grower
    growths[row, 3] = gseq
    growths[row, 4] = x
    growths[row, 5] = y
    counts[1] = row + 1
    for a in range(counts[0]):
        if areas[a, 0] == acreator and areas[a, 1] == aseq:
            areas[a, 5] += 1.0
    return 1


@kernel
def merge_tables(areas, growths, counts, new_areas, new_growths):
    """Apply rows [creator, seq, cx, cy, r0] then [area creator, area seq, detector, detector
    seq, x, y] in order (as :func:`apply_area` / :func:`apply_growth` one by one); returns the
    number of rows that were new."""
    added = 0
    for i in range(new_areas.shape[0]):
        added += apply_area(
            areas,
            growths,
            counts,
            new_areas[i, 0],
            new_areas[i, 1],
            new_areas[i, 2],
            new_areas[i, 3],
            new_areas[i, 4],
        )
    for i in range(new_growths.shape[0]):
        added += apply_growth(
            areas,
            growths,
            counts,
            new_growths[i, 0],
            new_growths[i, 1],
            new_growths[i, 2],
            new_growths[i, 3],
            new_growths[i, 4],
            new_growths[i, 5],
        )
    return added


@kernel
def share_change(e, a, areas, growths, counts):
    """Apply the map change explorer a made this tick (flagged in its state ``e[a]``) to every
    other explorer's replica (``areas[b]``, ``growths[b]``, ``counts[b]``), as its broadcast
    would."""
    event = e[a]["event"]
    r = int(e[a]["event_row"])
    for b in range(e.shape[0]):
        if b == a:
            continue
        if event == EVENT_NEW:
            g = areas[a, r]
            apply_area(
                areas[b], growths[b], counts[b], g[_CREATOR], g[_SEQ], g[_CX], g[_CY], g[_R0]
            )
        elif event == EVENT_GROWTH:
            g = growths[a, r]
            apply_growth(
                areas[b],
                growths[b],
                counts[b],
                g[_ACREATOR],
                g[_ASEQ],
                g[_GROWER],
                g[_GSEQ],
                g[_X],
                g[_Y],
            )


@kernel
def listening_end(e, a, px, py, esc, maps, prm):
    """Detection, explored-area update and the new virtual velocity of explorer a, at (px, py)
    (``esc`` its :class:`Escapes`, ``maps`` its :class:`Maps`, ``prm`` the parameters); advances
    ``esc.pos[a]`` past the escape directions it drew."""
    x = e[a]
    p = prm[0]
    escape, epos = esc.values[a], esc.pos[a]
    areas, growths, counts = maps.areas[a], maps.growths[a], maps.counts[a]
    mu_s = x["mu_s"]
    mu_th = math.atan2(x["my"], x["mx"])
    x["event"] = EVENT_NONE
    if mu_s <= p["mu_s_thresh"]:
        seq = x["map_seq"]
        x["map_seq"] += 1.0
        x["detections"] += 1.0
        x["detx"] = px
        x["dety"] = py
        row, _r = containing_area(areas, counts, px, py, p["kr"])
        if row >= 0:
            apply_growth(areas, growths, counts, areas[row, 0], areas[row, 1], x["id"], seq, px, py)
            x["event"] = EVENT_GROWTH
            x["event_row"] = counts[1] - 1
        else:
            apply_area(areas, growths, counts, x["id"], seq, px, py, p["r0"])
            x["event"] = EVENT_NEW
            x["event_row"] = counts[0] - 1
    ux = mu_s * math.cos(mu_th)
    uy = mu_s * math.sin(mu_th)
    if x["ends"] == 0.0:
        x["vbx"] = ux
        x["vby"] = uy
    else:
        row, r = containing_area(areas, counts, px, py, p["kr"])
        if row >= 0:
            ang = escape[epos] * (math.pi / 4.0)
            epos += 1
            x["vbx"] = p["kr_prime"] * r * math.cos(ang)
            x["vby"] = p["kr_prime"] * r * math.sin(ang)
        else:
            x["vbx"] = p["kv"] * x["vbx"] + ux
            x["vby"] = p["kv"] * x["vby"] + uy
    x["ends"] += 1.0
    th_d = math.atan2(x["vby"], x["vbx"])
    x["mode"] = MOVEMENT
    x["just"] = TO_MOVEMENT
    x["switches"] += 1.0
    x["pmx"] = px
    x["pmy"] = py
    x["pdx"] = px
    x["pdy"] = py
    x["vdx"] = p["c"] * math.cos(th_d)
    x["vdy"] = p["c"] * math.sin(th_d)
    esc.pos[a] = epos


@kernel
def explorer_switch_due(e, a, px, py, prm):
    """The movement→listening condition ‖p − p_meas‖ ≥ γ‖v̄‖ of explorer a (False if listening)."""
    x = e[a]
    if x["mode"] != MOVEMENT:
        return False
    dx = px - x["pmx"]
    dy = py - x["pmy"]
    vb = math.sqrt(x["vbx"] * x["vbx"] + x["vby"] * x["vby"])
    return math.sqrt(dx * dx + dy * dy) >= prm[0]["gamma"] * vb


class Senses(NamedTuple):
    """What explorers sense in one tick, as the kernels read it (leading agent axis after the
    reading axis); the batch engine's world carries the same fields."""

    mics: np.ndarray  #: (≥ m, n, 6) the six readings at each reading j < m
    valid: np.ndarray  #: (≥ m,) which readings arrived
    pos: np.ndarray  #: (n, 2) the current positions
    vel: np.ndarray  #: (n, 2) the current velocities
    offsets: np.ndarray  #: (6, 2) microphone offsets


class Noise(NamedTuple):
    """A noise window's arrays (see measurement.Window): z, ε, read at pos, filled to fill."""

    z: np.ndarray
    eps: np.ndarray
    pos: np.ndarray
    fill: np.ndarray


class Escapes(NamedTuple):
    """An escape window's arrays: directions, read at pos, filled to fill."""

    values: np.ndarray
    pos: np.ndarray
    fill: np.ndarray


class Maps(NamedTuple):
    """Replicas of the explored-area map (leading agent axis)."""

    areas: np.ndarray
    growths: np.ndarray
    counts: np.ndarray


def window_arrays(window, bundle):
    """The arrays of a measurement window (noise: :class:`Noise`, escapes: :class:`Escapes`);
    a window keeps its arrays, so the bundle is made once."""
    return bundle(*(getattr(window, name) for name in bundle._fields))


def replica_maps(replicas) -> Maps:
    """The :class:`Maps` of replicas of one capacity, stacked (one replica: views of its arrays,
    which it keeps, so the bundle is made once)."""
    if len(replicas) == 1:
        r = replicas[0]
        return Maps(r.areas[None], r.growths[None], r.counts[None])
    return Maps(*(np.stack([getattr(r, f) for r in replicas]) for f in Maps._fields))


@kernel
def explorer_tick(e, a, m, w, noise, esc, maps, prm):
    """One control tick of explorer a: mode machine over the tick's readings, then PD control.

    Every bundle carries a leading agent axis: ``e[a]`` is the state (an :data:`EXPLORER`
    record); ``w`` the tick's :class:`Senses` (or any bundle with its fields: ``w.mics[j, a]``
    the six readings at reading j < m, the last being the current state); ``noise`` the
    :class:`Noise` window, ``esc`` the :class:`Escapes`, ``maps`` the :class:`Maps` replica;
    ``prm`` the scenario's ``kernel_params``. The node and the batch engine both call it.
    Advances ``noise.pos[a]``/``esc.pos[a]``; returns (u_x, u_y). An explored-area change made
    here is flagged in the state's ``event`` (its row in ``event_row``) for broadcasting.
    """
    if e[a]["mode"] == MOVEMENT and prm[0]["avoid"] != 0.0:
        explorer_avoid(e, a, w.pos[a, 0], w.pos[a, 1], maps, prm)
    if not explorer_coast(e, a, w.pos, prm):
        explorer_listen(e, a, m, w, noise, esc, maps, prm)
    return explorer_command(e, a, w.pos, w.vel, prm)


@kernel
def explorer_coast(e, a, pos, prm):
    """The common tick: moving and no switch due, so the reference just advances (True then)."""
    x = e[a]
    x["just"] = 0.0
    x["event"] = EVENT_NONE
    if x["mode"] == MOVEMENT and not explorer_switch_due(e, a, pos[a, 0], pos[a, 1], prm):
        x["pdx"] += x["vdx"] * prm[0]["dt"]
        x["pdy"] += x["vdy"] * prm[0]["dt"]
        return True
    return False


@kernel
def explorer_avoid(e, a, px, py, maps, prm):
    """An extension beyond the paper (``multi.avoid_explored``; the paper reads the shared map
    only when a listening ends). If moving explorer a at (px, py) is inside an area another
    explorer created (the nearest area containing it, :func:`containing_area`, in its replica
    ``maps``) and its movement did not start in that area, it turns out: v̄ becomes k_r' r
    along the ray from the area's centre through it (the paper's escape speed, without the
    random direction), and its movement starts anew from here, so it listens again only once
    outside. Returns whether it turned."""
    x = e[a]
    p = prm[0]
    areas = maps.areas[a]
    row, r = containing_area(areas, maps.counts[a], px, py, p["kr"])
    if row < 0 or areas[row, _CREATOR] == x["id"]:
        return False
    cx, cy = areas[row, _CX], areas[row, _CY]
    sx, sy = x["pmx"] - cx, x["pmy"] - cy
    # started inside it: turned already, or escaping after a listening
    if sx * sx + sy * sy <= r * r:
        return False
    dx, dy = px - cx, py - cy
    d = math.sqrt(dx * dx + dy * dy)
    if d > 0.0:
        ux, uy = dx / d, dy / d
    else:  # at the very centre: straight back where it came from
        ux, uy = -x["vdx"] / p["c"], -x["vdy"] / p["c"]
    x["vbx"] = p["kr_prime"] * r * ux
    x["vby"] = p["kr_prime"] * r * uy
    x["pmx"] = px
    x["pmy"] = py
    x["pdx"] = px
    x["pdy"] = py
    x["vdx"] = p["c"] * ux
    x["vdy"] = p["c"] * uy
    return True


@kernel
def explorer_command(e, a, pos, vel, prm):
    """PD tracking of explorer a's reference."""
    x = e[a]
    return pd_command(
        pos[a, 0],
        pos[a, 1],
        vel[a, 0],
        vel[a, 1],
        x["pdx"],
        x["pdy"],
        x["vdx"],
        x["vdy"],
        prm[0]["kp"],
        prm[0]["kd"],
    )


@kernel
def start_listening(x, px, py):
    """The movement→listening switch of the explorer whose state record is ``x``, at (px, py)."""
    x["mode"] = LISTENING
    x["just"] = TO_LISTENING
    x["switches"] += 1.0
    reset(x)
    x["pdx"] = px
    x["pdy"] = py
    x["vdx"] = 0.0
    x["vdy"] = 0.0


@kernel
def explorer_listen(e, a, m, w, noise, esc, maps, prm):
    """The listening part of a tick (entered on a movement→listening switch or while listening),
    bundles as in :func:`explorer_tick`."""
    x = e[a]
    p = prm[0]
    px, py = w.pos[a, 0], w.pos[a, 1]
    start = 0
    if x["mode"] == MOVEMENT:  # the switch is due: listening starts with this reading
        start_listening(x, px, py)
        start = m - 1
    k = noise.pos[a]
    for j in range(start, m):
        if not w.valid[j]:
            continue
        s, th = agent_measurement(w.mics[j, a], w.offsets, p["beta"])
        s_n, th_n = noisy(s, th, noise.z[a, k], noise.eps[a, k], p["sigma"])
        k += 1
        rbe_update(x, s_n, th_n, p["sigma2"], p["k_theta"])
        if listening_done(x, p["p_thresh"], p["k_thresh"]):
            listening_end(e, a, px, py, esc, maps, prm)
            break
    noise.pos[a] = k

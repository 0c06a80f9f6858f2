"""Scenario 2: an independent explorer's mode machine, virtual velocity and explored areas.

Explored areas form a replicated map whose merge is commutative, associative and idempotent: an
area is keyed by (creator, sequence) and its radius is r_0·k_r^n where n counts the distinct growth
events, each keyed by (detector, sequence); merging is a set union, so a growth is applied once per
detection whatever the order, repetition or loss of messages.

When listening ends: a detection (μ_s ≤ μ_s,thresh) at the agent's position grows the containing
area (the one with the nearest centre) or creates one of radius r_0; then, except at the first
switch, an agent inside an area escapes with v̄ = k_r' r_t (cos θ_rd, sin θ_rd), θ_rd a random
multiple of π/4, otherwise v̄ = k_v v̄ + μ_s (cos μ_θ, sin μ_θ); it moves at speed c along v̄ until
‖p − p_meas‖ ≥ γ‖v̄‖ (SPEC.md, eq. virtual_v).
"""
from __future__ import annotations

import math

import numpy as np

from soundseek.model.control import pd_command
from soundseek.model.estimation import done_condition, rbe_update_row, reset, reset_row
from soundseek.model.measurement import agent_measurement, noisy
from soundseek.model.modes import LISTENING, MOVEMENT, TO_LISTENING, TO_MOVEMENT
from soundseek.core.jit import kernel

# fields of an explorer's state array
(E_MODE, E_MU, E_P, E_MX, E_MY, E_PMX, E_PMY, E_VBX, E_VBY, E_PDX, E_PDY, E_VDX, E_VDY,
 E_SWITCHES, E_ENDS, E_DETS, E_JUST, E_EVENT, E_EVENT_ROW, E_MAPSEQ, E_DETX, E_DETY,
 E_ID) = range(23)
E_SIZE = 23
EVENT_NONE, EVENT_GROWTH, EVENT_NEW = 0.0, 1.0, 2.0

# columns of the area and growth tables
A_CREATOR, A_SEQ, A_CX, A_CY, A_R0, A_NGROW = range(6)
G_ACREATOR, G_ASEQ, G_GROWER, G_GSEQ, G_X, G_Y = range(6)

# explorer parameter vector
(X_SIGMA, X_SIGMA2, X_KTHETA, X_BETA, X_PTH, X_KTH, X_GAMMA, X_KV, X_KR, X_KRP, X_R0, X_THRESH,
 X_C, X_KP, X_KD, X_DT) = range(16)


def explorer_params(s) -> np.ndarray:
    """The parameter vector of :func:`explorer_tick` for a scenario."""
    e, m, c = s.estimation, s.multi, s.control
    dt = s.physics.steps_per_period * s.physics.ts
    return np.array([math.sqrt(e.sigma_d2), e.sigma_d2, e.k_theta, m.beta, e.p_thresh,
                     e.k_thresh, m.gamma, m.kv, m.kr, m.kr_prime, m.r0, m.mu_s_thresh, c.c, c.kp,
                     c.kd, dt])


def new_explorer_state(p, ident: int) -> np.ndarray:
    """The state row of explorer ``ident`` starting, listening, at ``p``."""
    e = np.zeros(E_SIZE)
    e[E_ID] = ident
    e[E_MODE] = LISTENING
    reset(e[E_MU:E_MY + 1])
    e[E_PDX], e[E_PDY] = p[0], p[1]
    return e


class Replica:
    """One agent's copy of the explored-area map (arrays the kernels work on)."""

    def __init__(self, capacity: int = 4096) -> None:
        self.areas = np.zeros((capacity, 6))
        self.growths = np.zeros((capacity, 6))
        self.counts = np.zeros(2, dtype=np.int64)   # [areas, growths]

    def copy(self) -> "Replica":
        r = Replica(self.areas.shape[0])
        r.areas[:] = self.areas
        r.growths[:] = self.growths
        r.counts[:] = self.counts
        return r

    def area_rows(self) -> np.ndarray:
        return self.areas[: self.counts[0]]

    def growth_rows(self) -> np.ndarray:
        return self.growths[: self.counts[1]]

    def detections(self) -> list:
        """Every detection point [[x, y], ...] (area centres and growth events), sorted by key."""
        pts = [((a[A_CREATOR], a[A_SEQ]), [a[A_CX], a[A_CY]]) for a in self.area_rows().tolist()]
        pts += [((g[G_GROWER], g[G_GSEQ]), [g[G_X], g[G_Y]]) for g in self.growth_rows().tolist()]
        return [p for _k, p in sorted(pts)]

    def circles(self, kr: float) -> list:
        """[[x, y, r], ...] sorted by key."""
        rows = sorted(self.area_rows().tolist(), key=lambda a: (a[0], a[1]))
        return [[a[A_CX], a[A_CY], area_radius(a[A_R0], int(a[A_NGROW]), kr)] for a in rows]

    def key(self) -> tuple:
        """A canonical value: equal replicas have equal keys."""
        areas = sorted(tuple(a) for a in self.area_rows().tolist())
        growths = sorted(tuple(g) for g in self.growth_rows().tolist())
        return tuple(areas), tuple(growths)

    def digest(self) -> str:
        """16 hex digits of :meth:`key`: equal replicas, equal digests."""
        import hashlib
        return hashlib.sha256(repr(self.key()).encode()).hexdigest()[:16]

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
        added += apply_area(areas, growths, counts, new_areas[i, 0], new_areas[i, 1],
                            new_areas[i, 2], new_areas[i, 3], new_areas[i, 4])
    for i in range(new_growths.shape[0]):
        added += apply_growth(areas, growths, counts, new_growths[i, 0], new_growths[i, 1],
                              new_growths[i, 2], new_growths[i, 3], new_growths[i, 4],
                              new_growths[i, 5])
    return added


@kernel
def _listening_end(e, a, px, py, escape, epos, areas, growths, counts, prm):
    """Detection, explored-area update and the new virtual velocity of explorer a.

    Returns the new escape index. ``e`` is the (N × E_SIZE) state table; ``areas``, ``growths``,
    ``counts`` are agent a's replica.
    """
    mu_s = e[a, E_MU]
    mu_th = math.atan2(e[a, E_MY], e[a, E_MX])
    e[a, E_EVENT] = EVENT_NONE
    if mu_s <= prm[X_THRESH]:
        seq = e[a, E_MAPSEQ]
        e[a, E_MAPSEQ] += 1.0
        e[a, E_DETS] += 1.0
        e[a, E_DETX] = px
        e[a, E_DETY] = py
        row, _r = containing_area(areas, counts, px, py, prm[X_KR])
        if row >= 0:
            apply_growth(areas, growths, counts, areas[row, 0], areas[row, 1], e[a, E_ID], seq,
                         px, py)
            e[a, E_EVENT] = EVENT_GROWTH
            e[a, E_EVENT_ROW] = counts[1] - 1
        else:
            apply_area(areas, growths, counts, e[a, E_ID], seq, px, py, prm[X_R0])
            e[a, E_EVENT] = EVENT_NEW
            e[a, E_EVENT_ROW] = counts[0] - 1
    ux = mu_s * math.cos(mu_th)
    uy = mu_s * math.sin(mu_th)
    if e[a, E_ENDS] == 0.0:
        e[a, E_VBX] = ux
        e[a, E_VBY] = uy
    else:
        row, r = containing_area(areas, counts, px, py, prm[X_KR])
        if row >= 0:
            ang = escape[epos] * (math.pi / 4.0)
            epos += 1
            e[a, E_VBX] = prm[X_KRP] * r * math.cos(ang)
            e[a, E_VBY] = prm[X_KRP] * r * math.sin(ang)
        else:
            e[a, E_VBX] = prm[X_KV] * e[a, E_VBX] + ux
            e[a, E_VBY] = prm[X_KV] * e[a, E_VBY] + uy
    e[a, E_ENDS] += 1.0
    th_d = math.atan2(e[a, E_VBY], e[a, E_VBX])
    e[a, E_MODE] = MOVEMENT
    e[a, E_JUST] = TO_MOVEMENT
    e[a, E_SWITCHES] += 1.0
    e[a, E_PMX] = px
    e[a, E_PMY] = py
    e[a, E_PDX] = px
    e[a, E_PDY] = py
    e[a, E_VDX] = prm[X_C] * math.cos(th_d)
    e[a, E_VDY] = prm[X_C] * math.sin(th_d)
    return epos


@kernel
def explorer_switch_due(e, a, px, py, gamma):
    """The movement→listening condition ‖p − p_meas‖ ≥ γ‖v̄‖ of explorer a (False if listening)."""
    if e[a, E_MODE] != MOVEMENT:
        return False
    dx = px - e[a, E_PMX]
    dy = py - e[a, E_PMY]
    vb = math.sqrt(e[a, E_VBX] * e[a, E_VBX] + e[a, E_VBY] * e[a, E_VBY])
    return math.sqrt(dx * dx + dy * dy) >= gamma * vb


@kernel
def explorer_tick(e, a, mics, m, valid, pos, vel, offsets, z, eps, npos, escape, epos,
                  areas, growths, counts, prm):
    """One control tick of explorer a: mode machine over the tick's readings, then PD control.

    Tables carry a leading agent axis: ``e[a]`` is the state, ``mics[j, a]`` the six readings at
    reading j < m (the last is the current state), ``pos[a]``/``vel[a]`` the current state,
    ``z[a]``/``eps[a]`` the noise window read from ``npos[a]``, ``escape[a]`` the escape
    directions read from ``epos[a]``, and ``areas[a]``, ``growths[a]``, ``counts[a]`` the
    replica. Updates ``npos[a]``/``epos[a]``; returns (u_x, u_y). An explored-area change made
    here is flagged in ``e[a, E_EVENT]`` (its row in ``e[a, E_EVENT_ROW]``) for broadcasting.
    """
    if not explorer_coast(e, a, pos, prm):
        explorer_listen(e, a, mics, m, valid, pos[a, 0], pos[a, 1], offsets, z, eps, npos,
                         escape, epos, areas, growths, counts, prm)
    return explorer_command(e, a, pos, vel, prm)


@kernel
def explorer_coast(e, a, pos, prm):
    """The common tick: moving and no switch due, so the reference just advances (True then)."""
    e[a, E_JUST] = 0.0
    e[a, E_EVENT] = EVENT_NONE
    if e[a, E_MODE] == MOVEMENT and not explorer_switch_due(e, a, pos[a, 0], pos[a, 1],
                                                            prm[X_GAMMA]):
        e[a, E_PDX] += e[a, E_VDX] * prm[X_DT]
        e[a, E_PDY] += e[a, E_VDY] * prm[X_DT]
        return True
    return False


@kernel
def explorer_command(e, a, pos, vel, prm):
    """PD tracking of explorer a's reference."""
    return pd_command(pos[a, 0], pos[a, 1], vel[a, 0], vel[a, 1], e[a, E_PDX], e[a, E_PDY],
                      e[a, E_VDX], e[a, E_VDY], prm[X_KP], prm[X_KD])


@kernel
def explorer_listen(e, a, mics, m, valid, px, py, offsets, z, eps, npos, escape, epos,
                     areas, growths, counts, prm):
    """The listening part of a tick (entered on a movement→listening switch or while listening)."""
    start = 0
    if e[a, E_MODE] == MOVEMENT:      # the switch is due: listening starts with this reading
        e[a, E_MODE] = LISTENING
        e[a, E_JUST] = TO_LISTENING
        e[a, E_SWITCHES] += 1.0
        reset_row(e, a, E_MU)
        e[a, E_PDX] = px
        e[a, E_PDY] = py
        e[a, E_VDX] = 0.0
        e[a, E_VDY] = 0.0
        start = m - 1
    k = npos[a]
    for j in range(start, m):
        if not valid[j]:
            continue
        s, th = agent_measurement(mics[j, a], offsets, prm[X_BETA])
        s_n, th_n = noisy(s, th, z[a, k], eps[a, k], prm[X_SIGMA])
        k += 1
        p_v, mx, my = rbe_update_row(e, a, E_MU, s_n, th_n, prm[X_SIGMA2], prm[X_KTHETA])
        if done_condition(p_v, mx, my, prm[X_PTH], prm[X_KTH]):
            epos[a] = _listening_end(e, a, px, py, escape[a], epos[a], areas[a], growths[a],
                                     counts[a], prm)
            break
    npos[a] = k

"""What a multi-source run's search did over time: the metrics that respond to dropouts.

The ground station feeds this module what it sees during a run (every explorer's own map changes,
that is its detections, with their sim times; every status sample: time, agent, mode, position,
replica digest) and calls :func:`search_metrics` at the end. Plain computation, no clock, so the
same events give the same numbers whatever the engine.

Definitions (docs/robustness.md, linked from the README, repeats them):

- ``located_at[j-1]``: the sim time at which the team's detections first lay within r_tt of j
  distinct sources (a source counts from its first detection within r_tt); ``None`` when the run
  ended before j sources were located (censored at the run's end, not a number).
- ``redundant_detections``: detections within r_tt of a source that an earlier detection (of any
  agent) had already located; ``spurious_detections``: detections within r_tt of no source.
- ``listening_s``: the team's total time in listening mode; ``redundant_listening_s``: the part
  of it an agent spent inside an explored area that another agent had created before that time
  (the area at its radius at that time).
- ``distance_m``: per agent, the length of its path through its status samples (every 100 ms
  and at each mode switch).
- ``replicas_differ_fraction`` / ``replicas_differ_longest_s``: of the sim time from the first
  instant every reporting agent had sent a replica digest to the run's end, the fraction during
  which the digests were not all equal, and the longest such stretch [s].
"""

from __future__ import annotations

import math

import numpy as np

from soundseek.model.modes import LISTENING


def detection_events(changes) -> list:
    """(t, agent, x, y, area creator, area seq) of each detection, in (t, agent, seq) order, from
    map changes ``(t, agent, map_seq, areas, growths)`` (an explorer's own change messages: a
    new area [creator, seq, cx, cy, r0] or a growth [creator, seq, grower, gseq, x, y])."""
    out = []
    for t, agent, seq, areas, growths in sorted(changes, key=lambda c: (c[0], c[1], c[2])):
        for a in areas:
            out.append((float(t), int(agent), float(a[2]), float(a[3]), a[0], a[1]))
        for g in growths:
            out.append((float(t), int(agent), float(g[4]), float(g[5]), g[0], g[1]))
    return out


def located_over_time(targets, detections, r_tt: float, n: int | None = None) -> tuple:
    """(located_at, redundant, spurious) from detections (t, agent, x, y, ...) in time order:
    see the module's definitions. ``located_at`` has one entry per source (or ``n``)."""
    tg = np.asarray(targets, dtype=float).reshape(-1, 2)
    n = tg.shape[0] if n is None else n
    found: set = set()
    times: list = []
    redundant = spurious = 0
    for det in detections:
        t, x, y = det[0], det[2], det[3]
        near = [i for i in range(tg.shape[0]) if math.hypot(tg[i, 0] - x, tg[i, 1] - y) <= r_tt]
        if not near:
            spurious += 1
            continue
        new = [i for i in near if i not in found]
        if not new:
            redundant += 1
            continue
        for i in new:
            found.add(i)
            times.append(t)
    times = times[:n]
    return times + [None] * (n - len(times)), redundant, spurious


FOLD_LAG_S = 30.0  #: how long a status interval waits for the map changes that judge it [sim s]


class StatusTrace:
    """The status samples of a run, folded as they arrive, so that what is kept does not grow
    with the run's length: per agent the path length and, per mode, the time spent and the part
    of it inside an explored area another agent had created before (the definitions of the
    module's text), and the replica digests only where an agent's digest changed.

    An interval runs from one status sample of an agent to its next (the last one to the run's
    end). It is judged against the explored areas once the trace's clock (its latest sample) is
    :data:`FOLD_LAG_S` past it, so that the map changes of its time have arrived; the ground
    station's guard admits an agent's statuses in tick order, so each agent's samples come in
    time order. ``since`` (a fault plan's end) keeps every agent's first digest at or after it,
    for :func:`map_converged_at`.
    """

    def __init__(self, kr: float, r0: float, since: float | None = None) -> None:
        self.kr, self.r0, self.since = kr, r0, since
        self.areas: dict = {}  # (creator, seq) -> (creator, created at, cx, cy, r0)
        self.growths: dict = {}  # (creator, seq) -> {(grower, gseq): t}
        self.last: dict = {}  # agent -> its latest sample (t, mode, x, y): its open interval
        self.pending: dict = {}  # agent -> [(t, dt, mode, x, y, next x, next y)], not yet judged
        self.times: dict = {}  # agent -> {mode: [time in it, of which inside others' areas]}
        self.path: dict = {}  # agent -> path length through its samples [m]
        self.digests: list = []  # (t, agent, digest): each agent's first, and every change
        self._digest: dict = {}  # agent -> its digest of the latest sample
        self._after_since: set = set()  # agents whose first digest at or after ``since`` is in
        self.clock = -math.inf
        self._next_fold = FOLD_LAG_S

    def change(self, t: float, areas, growths) -> None:
        """An explorer's own map change at sim time ``t``: new areas [creator, seq, cx, cy, r0]
        and growths [creator, seq, grower, gseq, x, y]."""
        for a in areas:
            key = (a[0], a[1])
            if key not in self.areas or t < self.areas[key][1]:
                self.areas[key] = (int(a[0]), float(t), float(a[2]), float(a[3]), float(a[4]))
        for g in growths:
            self.growths.setdefault((g[0], g[1]), {})[(g[2], g[3])] = float(t)

    def status(self, t: float, agent: int, mode: float, x: float, y: float, digest=None) -> None:
        """A status sample (``digest``: the replica's, None when the sample has none)."""
        prev = self.last.get(agent)
        if prev is not None:
            self.pending.setdefault(agent, []).append(
                (prev[0], t - prev[0], prev[1], prev[2], prev[3], x, y)
            )
        self.last[agent] = (t, mode, x, y)
        if digest is not None:
            late = self.since is not None and t >= self.since and agent not in self._after_since
            if late:
                self._after_since.add(agent)
            if late or self._digest.get(agent) != digest:
                self.digests.append((t, agent, digest))
            self._digest[agent] = digest
        if t > self.clock:
            self.clock = t
            if t >= self._next_fold:
                self._fold(t - FOLD_LAG_S)
                self._next_fold = t + FOLD_LAG_S / 2

    def finish(self, end: float) -> None:
        """The run ended at ``end``: every agent's last interval closes, every interval is judged."""
        for agent, (t, mode, x, y) in self.last.items():
            self.pending.setdefault(agent, []).append((t, max(end, t) - t, mode, x, y, x, y))
        self.last = {}
        self._fold(math.inf)

    def _fold(self, until: float) -> None:
        """Judge the intervals that began before ``until``."""
        areas = self._timeline()
        for agent, rows in self.pending.items():
            k = 0
            while k < len(rows) and rows[k][0] < until:
                k += 1
            if k == 0:
                continue
            arr = np.asarray(rows[:k], dtype=float)
            del rows[:k]
            t, dt, mode, x, y = arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3], arr[:, 4]
            self.path[agent] = self.path.get(agent, 0.0) + float(
                np.hypot(arr[:, 5] - x, arr[:, 6] - y).sum()
            )
            inside = np.zeros(t.shape[0], dtype=bool)
            for creator, t0, cx, cy, ar0, gt in areas:
                if creator == agent:
                    continue
                n = np.searchsorted(gt, t, side="right")
                inside |= (t >= t0) & (np.hypot(x - cx, y - cy) <= ar0 * self.kr**n)
            by_mode = self.times.setdefault(agent, {})
            for m in np.unique(mode):
                this = mode == m
                acc = by_mode.setdefault(float(m), [0.0, 0.0])
                acc[0] += float(dt[this].sum())
                acc[1] += float(dt[this & inside].sum())

    def _timeline(self) -> list:
        """[(creator, created at, cx, cy, r0, sorted growth times)] of the areas known now."""
        out = []
        for key, (creator, t0, cx, cy, r0) in self.areas.items():
            gt = sorted(self.growths.get(key, {}).values())
            out.append((creator, t0, cx, cy, r0 if r0 > 0 else self.r0, np.asarray(gt)))
        return out

    def time_in(self, mode: float) -> tuple:
        """(the team's time in ``mode``, the part of it inside others' areas) [s], once
        finished."""
        total = inside = 0.0
        for by_mode in self.times.values():
            acc = by_mode.get(mode)
            if acc is not None:
                total += acc[0]
                inside += acc[1]
        return total, inside

    def distances(self, agents: int) -> list:
        """Per agent 0 … agents − 1: the length [m] of its path through its status positions."""
        return [self.path.get(a, 0.0) for a in range(agents)]


def traced(samples, changes, end: float, kr: float, r0: float) -> StatusTrace:
    """A finished :class:`StatusTrace` of status samples ``(t, agent, mode, x, y)`` and map
    changes ``(t, agent, map_seq, areas, growths)`` given as lists."""
    trace = StatusTrace(kr, r0)
    for t, _agent, _seq, areas, growths in changes:
        trace.change(t, areas, growths)
    for t, agent, mode, x, y in sorted(samples, key=lambda r: r[0]):
        trace.status(t, agent, mode, x, y)
    trace.finish(end)
    return trace


def listening_times(samples, changes, end: float, kr: float, r0: float) -> tuple:
    """(listening_s, redundant_listening_s): see the module's definitions."""
    return traced(samples, changes, end, kr, r0).time_in(LISTENING)


def distances(samples, agents: int) -> list:
    """Per agent 0 … agents − 1: the length [m] of the path through its status positions."""
    return traced(samples, [], 0.0, 1.0, 0.0).distances(agents)


def replica_drift(history, agents: set, end: float) -> tuple:
    """(fraction, longest stretch [s]) of time the agents' replica digests differed, from
    status samples (t, agent, digest); (None, None) when no instant had every agent's digest."""
    by_time: dict = {}
    for t, agent, h in history:
        if agent in agents:
            by_time.setdefault(t, []).append((agent, h))
    latest: dict = {}
    start = None
    differ_since = None
    differ = longest = 0.0
    for t in sorted(by_time):
        for agent, h in by_time[t]:
            latest[agent] = h
        if len(latest) < len(agents):
            continue
        if start is None:
            start = t
        now_differ = len(set(latest.values())) > 1
        if now_differ and differ_since is None:
            differ_since = t
        elif not now_differ and differ_since is not None:
            differ += t - differ_since
            longest = max(longest, t - differ_since)
            differ_since = None
    if start is None:
        return None, None
    end = max(end, start)
    if differ_since is not None:
        differ += end - differ_since
        longest = max(longest, end - differ_since)
    span = end - start
    return (differ / span if span > 0 else 0.0), longest


def search_metrics(
    targets, changes, trace: StatusTrace, agents: set, n_agents: int, end, multi
) -> dict:
    """The summary's ``search`` section (see the module's definitions). ``changes``: map
    changes (t, agent, map_seq, areas, growths); ``trace``: the run's status samples, finished
    at ``end``; ``multi``: the scenario's MultiSource."""
    dets = detection_events(changes)
    located_at, redundant, spurious = located_over_time(targets, dets, multi.r_tt)
    listening, red_listening = trace.time_in(LISTENING)
    frac, longest = replica_drift(trace.digests, agents, end)
    return {
        "located_at": [None if t is None else round(t, 6) for t in located_at],
        "redundant_detections": redundant,
        "spurious_detections": spurious,
        "listening_s": round(listening, 6),
        "redundant_listening_s": round(red_listening, 6),
        "distance_m": [round(d, 6) for d in trace.distances(n_agents)],
        "replicas_differ_fraction": None if frac is None else round(frac, 6),
        "replicas_differ_longest_s": None if longest is None else round(longest, 6),
    }

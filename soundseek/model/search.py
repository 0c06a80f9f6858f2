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


def _areas_timeline(changes, r0_default: float) -> list:
    """[(creator, created at, cx, cy, r0, sorted growth times)] from the map changes."""
    areas: dict = {}
    growths: dict = {}
    for t, _agent, _seq, new, grown in changes:
        for a in new:
            key = (a[0], a[1])
            if key not in areas or t < areas[key][1]:
                areas[key] = (int(a[0]), float(t), float(a[2]), float(a[3]), float(a[4]))
        for g in grown:
            growths.setdefault((g[0], g[1]), {})[(g[2], g[3])] = float(t)
    out = []
    for key, (creator, t0, cx, cy, r0) in areas.items():
        gt = sorted(growths.get(key, {}).values())
        out.append((creator, t0, cx, cy, r0 if r0 > 0 else r0_default, np.asarray(gt)))
    return out


def _intervals(samples, end: float):
    """Per agent: arrays (t, dt, mode, x, y) of its status samples, each lasting until the next
    one (the last until ``end``)."""
    by_agent: dict = {}
    for t, agent, mode, x, y in samples:
        by_agent.setdefault(agent, []).append((t, mode, x, y))
    out = {}
    for agent, rows in by_agent.items():
        rows.sort(key=lambda r: r[0])
        arr = np.asarray(rows, dtype=float)
        t = arr[:, 0]
        dt = np.diff(np.append(t, max(end, t[-1])))
        out[agent] = (t, dt, arr[:, 1], arr[:, 2], arr[:, 3])
    return out


def listening_times(samples, changes, end: float, kr: float, r0: float) -> tuple:
    """(listening_s, redundant_listening_s): see the module's definitions."""
    areas = _areas_timeline(changes, r0)
    total = redundant = 0.0
    for agent, (t, dt, mode, x, y) in _intervals(samples, end).items():
        listen = mode == LISTENING
        total += float(dt[listen].sum())
        inside = np.zeros(t.shape[0], dtype=bool)
        for creator, t0, cx, cy, ar0, gt in areas:
            if creator == agent:
                continue
            n = np.searchsorted(gt, t, side="right")
            radius = ar0 * kr**n
            inside |= (t >= t0) & (np.hypot(x - cx, y - cy) <= radius)
        redundant += float(dt[listen & inside].sum())
    return total, redundant


def distances(samples, agents: int) -> list:
    """Per agent 0 … agents − 1: the length [m] of the path through its status positions."""
    out = [0.0] * agents
    for agent, (_t, _dt, _m, x, y) in _intervals(samples, 0.0).items():
        if 0 <= agent < agents:
            out[agent] = float(np.hypot(np.diff(x), np.diff(y)).sum())
    return out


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
    targets, changes, samples, history, agents: set, n_agents: int, end: float, multi
) -> dict:
    """The summary's ``search`` section (see the module's definitions). ``changes``: map
    changes (t, agent, map_seq, areas, growths); ``samples``: status samples (t, agent, mode, x,
    y); ``history``: (t, agent, replica digest); ``multi``: the scenario's MultiSource."""
    dets = detection_events(changes)
    located_at, redundant, spurious = located_over_time(targets, dets, multi.r_tt)
    listening, red_listening = listening_times(samples, changes, end, multi.kr, multi.r0)
    frac, longest = replica_drift(history, agents, end)
    return {
        "located_at": [None if t is None else round(t, 6) for t in located_at],
        "redundant_detections": redundant,
        "spurious_detections": spurious,
        "listening_s": round(listening, 6),
        "redundant_listening_s": round(red_listening, 6),
        "distance_m": [round(d, 6) for d in distances(samples, n_agents)],
        "replicas_differ_fraction": None if frac is None else round(frac, 6),
        "replicas_differ_longest_s": None if longest is None else round(longest, 6),
    }

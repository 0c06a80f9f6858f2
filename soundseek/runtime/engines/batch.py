"""The batch engine: whole runs in one compiled loop, for the paper's tables and sweeps.

It calls the very kernels the nodes call (acoustics, dynamics, estimators, mode machines,
control, explored-area merge) in the order the nodes call them, so a batch run and a node-based
run of the same scenario and seed end in the same state (the tests compare their digests). It
leaves the compiled loop only to refill the seeded noise and escape windows.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from soundseek.core import initial
from soundseek.core.jit import kernel
from soundseek.core.params import SINGLE, Scenario, end_tick, kernel_params
from soundseek.core.summary import grid_time
from soundseek.model.acoustics import agent_mics, mic_intensities, mic_offsets
from soundseek.model.control import bearing_command
from soundseek.model.dynamics import euler_step
from soundseek.model.exploration import (
    EVENT_NONE,
    Escapes,
    Maps,
    Noise,
    Replica,
    explorer_coast,
    explorer_command,
    explorer_listen,
    explorer_switch_due,
    new_explorer_state,
    share_change,
)
from soundseek.model.formation import (
    formation_coast,
    formation_listen,
    formation_switch_due,
    leader_command,
    new_formation_state,
    new_leader_state,
)
from soundseek.model.measurement import escape_window, mean_intensity, noise_window
from soundseek.model.metrics import (
    centroid_distance_k,
    convergence_result,
    convergence_update,
    digest,
    explorer_vector,
    leader_vector,
    located_targets,
    new_tracker,
    tick_time,
)
from soundseek.model.modes import LISTENING

NEED_BUFFERS, CONVERGED, FINISHED = 1, 2, 0


class World(NamedTuple):
    """The bodies and what their microphones hear, as the compiled loops hold them."""

    pos: np.ndarray  #: (n, 2) positions
    vel: np.ndarray  #: (n, 2) velocities
    u: np.ndarray  #: (n, 2) commands
    offsets: np.ndarray  #: (6, 2) microphone offsets
    sources: np.ndarray  #: (M, 2) source positions
    mics: np.ndarray  #: explorers: (spp, n, 6) readings of the period; formation: (n, 6)
    mcount: np.ndarray  #: (1,) readings taken in the period
    valid: np.ndarray  #: (spp,) which readings arrived (all of them here)


class Team(NamedTuple):
    """The formation: its state, the leaders' references and the members' shared readings."""

    f: np.ndarray  #: the formation's state (one FORMATION record)
    lead: np.ndarray  #: (n,) REFERENCE records (the leaders' rows are used)
    is_leader: np.ndarray  #: (n,) bool
    bearings: np.ndarray  #: (n, n, 2) desired bearings b_ij^d
    intens: np.ndarray  #: (spp, n) mean intensity of each member at each reading
    track: np.ndarray  #: (spp, n, 2) position of each member at each reading


def _world(s: Scenario, mics: np.ndarray) -> World:
    """The bodies at rest at their starts; ``mics`` the readings buffer."""
    pos = initial.initial_positions(s)
    return World(
        pos,
        np.zeros_like(pos),
        np.zeros_like(pos),
        mic_offsets(s.physics.mic_radius),
        initial.sources(s),
        mics,
        np.array([1], dtype=np.int64),
        np.ones(s.physics.steps_per_period, dtype=np.bool_),
    )


@kernel
def follower_command(pos, vel, bd, a, kp, kd, rel_p, rel_v, b):
    """Bearing command of follower a from every other agent's relative state (complete graph).

    ``rel_p``, ``rel_v``, ``b`` are (n−1) × 2 scratch arrays; the world computes the relative
    states the same way for the distributed followers.
    """
    n = pos.shape[0]
    k = 0
    for j in range(n):
        if j == a:
            continue
        rel_p[k, 0] = pos[j, 0] - pos[a, 0]
        rel_p[k, 1] = pos[j, 1] - pos[a, 1]
        rel_v[k, 0] = vel[j, 0] - vel[a, 0]
        rel_v[k, 1] = vel[j, 1] - vel[a, 1]
        b[k, 0] = bd[a, j, 0]
        b[k, 1] = bd[a, j, 1]
        k += 1
    return bearing_command(rel_p, rel_v, b, kp, kd)


@kernel
def _formation_loop(w, team, noise, tr, prm, tick, tick_end, switch_ticks, nsw):
    pos, vel, u, offsets, sources, mics = w.pos, w.vel, w.u, w.offsets, w.sources, w.mics
    f, lead, is_leader, bd, intens, track = (
        team.f,
        team.lead,
        team.is_leader,
        team.bearings,
        team.intens,
        team.track,
    )
    z, eps, npos, fill = noise.z[0], noise.eps[0], noise.pos, noise.fill
    mcount, valid = w.mcount, w.valid
    p = prm[0]
    spp, ts, w0 = p["spp"], p["ts"], p["w0"]
    n = pos.shape[0]
    rel_p = np.empty((n - 1, 2))
    rel_v = np.empty((n - 1, 2))
    b = np.empty((n - 1, 2))
    while tick < tick_end:
        if fill[0] - npos[0] < spp + 1:
            return tick, nsw, NEED_BUFFERS
        m = mcount[0]
        before = f[0]["switches"]
        # formation_tick, unrolled: calling it here made a single-source run half as slow
        # again (a call per tick; benchmarks/bench_tables.py, Table 1)
        if not formation_coast(f, track, valid, m):
            npos[0] = formation_listen(f, intens, track, valid, m, z, eps, npos[0], prm)
        if f[0]["switches"] != before and nsw < switch_ticks.shape[0]:
            switch_ticks[nsw] = tick
            nsw += 1
        for a in range(n):
            if is_leader[a]:
                ux, uy = leader_command(lead, a, f, pos[a, 0], pos[a, 1], vel[a, 0], vel[a, 1], prm)
            else:
                ux, uy = follower_command(pos, vel, bd, a, p["kp_f"], p["kd_f"], rel_p, rel_v, b)
            u[a, 0] = ux
            u[a, 1] = uy
        t = tick_time(tick, spp, ts)
        d = centroid_distance_k(pos, sources[0, 0], sources[0, 1])
        if convergence_update(tr, t, d, f[0]["mode"] == LISTENING, p["ball"], p["dwell"]):
            return tick, nsw, CONVERGED
        # readings are computed only where the mode machine will read them (the nodes' world
        # computes them all; the values used are the same)
        listening = f[0]["mode"] == LISTENING
        for j in range(spp):
            euler_step(pos, vel, u, ts)
            for a in range(n):
                track[j, a, 0] = pos[a, 0]
                track[j, a, 1] = pos[a, 1]
            if listening or (j == spp - 1 and formation_switch_due(f, pos)):
                mic_intensities(pos, offsets, sources, w0, mics)
                for a in range(n):
                    intens[j, a] = mean_intensity(mics[a])
        mcount[0] = spp
        tick += 1
    return tick, nsw, FINISHED


def run_single(s: Scenario, progress=None) -> dict:
    """A single-source run; returns the summary fields (t_s, switches, final_distance, digest)."""
    if s.kind != SINGLE:
        raise ValueError("run_single needs a single-source scenario")
    ph = s.physics
    spp = ph.steps_per_period
    n = len(s.single.starts)
    w = _world(s, np.empty((n, 6)))
    team = Team(
        new_formation_state(),
        new_leader_state(w.pos),
        np.array([a in s.single.leaders for a in range(n)], dtype=np.bool_),
        initial.desired_bearings(w.pos),
        np.empty((spp, n)),
        np.empty((spp, n, 2)),
    )
    mic_intensities(w.pos, w.offsets, w.sources, ph.w0, w.mics)
    for a in range(n):
        team.intens[0, a] = mean_intensity(w.mics[a])
        team.track[0, a] = w.pos[a]
    window = noise_window(s, [initial.FORMATION_STREAM])
    noise = Noise(window.z, window.eps, window.pos, window.fill)
    tr = new_tracker()
    prm = kernel_params(s)
    tick, last = 0, end_tick(s)
    switch_ticks = np.zeros(100000, dtype=np.int64)
    nsw = 0
    while True:
        tick, nsw, status = _formation_loop(w, team, noise, tr, prm, tick, last, switch_ticks, nsw)
        if status != NEED_BUFFERS:
            break
        window.refill(spp + 1)
        if progress is not None:
            progress(tick_time(tick, spp, ph.ts))
    t_s, converged = convergence_result(tr)
    target = w.sources[0]
    agents = [
        leader_vector(team.f, team.lead, a, window.consumed()) if team.is_leader[a] else []
        for a in range(n)
    ]
    period = ph.control_period_ms
    return {
        "t_s": grid_time(t_s, period),  # (on the tick grid, as the summary's)
        "converged": converged,
        "switches": int(team.f[0]["switches"]),
        "final_distance": float(centroid_distance_k(w.pos, target[0], target[1])),
        "sim_time": grid_time(float(tick_time(tick, spp, ph.ts)), period),
        "tick": int(tick),
        "digest": digest(np.hstack([w.pos, w.vel]), agents, tick),
        "switch_times": [float(tick_time(int(k), spp, ph.ts)) for k in switch_ticks[:nsw]],
    }


@kernel
def _multi_loop(w, e, noise, esc, maps, prm, tick, tick_end):
    pos, vel, u, offsets, sources, mics = w.pos, w.vel, w.u, w.offsets, w.sources, w.mics
    mcount = w.mcount
    npos, fill = noise.pos, noise.fill
    epos, efill = esc.pos, esc.fill
    areas, growths, counts = maps.areas, maps.growths, maps.counts
    p = prm[0]
    spp, ts, w0 = p["spp"], p["ts"], p["w0"]
    n = pos.shape[0]
    while tick < tick_end:
        for a in range(n):
            if fill[a] - npos[a] < spp + 1 or efill[a] - epos[a] < 1:
                return tick, NEED_BUFFERS
        m = mcount[0]
        for a in range(n):
            # explorer_tick's body (the paper's rule: run_multi refuses multi.avoid_explored),
            # the calls made every tick on arrays taken out of the bundles above, once: each
            # compiled call that takes the bundles costs numba a reference count per array,
            # which every tick made this loop five times slower (benchmarks/HISTORY.md,
            # "soundseek table2 --jobs 1"); the listening call is seldom and keeps them.
            # tests/test_pinned.py keeps this the nodes' tick (the same digests).
            if not explorer_coast(e, a, pos, prm):
                explorer_listen(e, a, m, w, noise, esc, maps, prm)
            ux, uy = explorer_command(e, a, pos, vel, prm)
            u[a, 0] = ux
            u[a, 1] = uy
        # the map changes of this tick reach the other replicas before the next tick
        for a in range(n):
            if e[a]["event"] != EVENT_NONE:
                share_change(e, a, areas, growths, counts)
        for j in range(spp):
            euler_step(pos, vel, u, ts)
            for a in range(n):
                if e[a]["mode"] == LISTENING or (
                    j == spp - 1 and explorer_switch_due(e, a, pos[a, 0], pos[a, 1], prm)
                ):
                    agent_mics(pos[a, 0], pos[a, 1], offsets, sources, w0, mics[j, a])
        mcount[0] = spp
        tick += 1
    return tick, FINISHED


def run_multi(s: Scenario, progress=None) -> dict:
    """A multi-source run; returns the summary fields (located, detections, areas, digest)."""
    if s.kind == SINGLE:
        raise ValueError("run_multi needs a multi-source scenario")
    if s.multi.avoid_explored:
        raise ValueError(
            "the batch engine runs the paper's rule only: for multi.avoid_explored use the node "
            "engine (soundseek run, or soundseek robustness)"
        )
    ph, ms = s.physics, s.multi
    spp = ph.steps_per_period
    n = ms.n_agents
    w = _world(s, np.empty((spp, n, 6)))
    mic_intensities(w.pos, w.offsets, w.sources, ph.w0, w.mics[0])
    e = np.concatenate([new_explorer_state(p, a) for a, p in enumerate(w.pos)])
    noise_w, escape_w = noise_window(s, range(n)), escape_window(s, range(n))
    noise = Noise(noise_w.z, noise_w.eps, noise_w.pos, noise_w.fill)
    esc = Escapes(escape_w.values, escape_w.pos, escape_w.fill)
    cap = ms.max_areas
    maps = Maps(np.zeros((n, cap, 6)), np.zeros((n, cap, 6)), np.zeros((n, 2), dtype=np.int64))
    prm = kernel_params(s)
    tick, last = 0, end_tick(s)
    while True:
        tick, status = _multi_loop(w, e, noise, esc, maps, prm, tick, last)
        if status != NEED_BUFFERS:
            break
        noise_w.refill(spp + 1)
        escape_w.refill(1)
        if progress is not None:
            progress(tick_time(tick, spp, ph.ts))
    agents = [explorer_vector(e, a, noise_w.consumed(a), escape_w.consumed(a)) for a in range(n)]
    replica = Replica(cap)
    replica.areas[:], replica.growths[:], replica.counts[:] = (
        maps.areas[0],
        maps.growths[0],
        maps.counts[0],
    )
    dets = replica.detections()
    return {
        "located": located_targets(w.sources, dets, ms.r_tt),
        "detections": dets,
        "areas": replica.circles(ms.kr),
        "targets": w.sources.tolist(),
        "switches": int(e["switches"].sum()),
        "sim_time": grid_time(float(tick_time(tick, spp, ph.ts)), ph.control_period_ms),
        "tick": int(tick),
        "digest": digest(np.hstack([w.pos, w.vel]), agents, tick),
    }

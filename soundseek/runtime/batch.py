"""The batch engine: whole runs in one compiled loop, for the paper's tables and sweeps.

It calls the very kernels the nodes call (acoustics, dynamics, estimators, mode machines,
control, explored-area merge) in the order the nodes call them, so a batch run and a node-based
run of the same scenario and seed end in the same state (the tests compare their digests). It
leaves the compiled loop only to refill the seeded noise and escape buffers.
"""
from __future__ import annotations

import math

import numpy as np

from soundseek.model.control import bearing_command
from soundseek.model.exploration import (E_EVENT, E_EVENT_ROW, E_MODE, E_SWITCHES, EVENT_GROWTH, EVENT_NEW,
                               X_GAMMA, Replica, apply_area, apply_growth, explorer_coast,
                               explorer_command, explorer_listen, explorer_params,
                               explorer_switch_due, new_explorer_state)
from soundseek.model.formation import (F_MODE, F_SWITCHES, formation_coast, formation_listen,
                             formation_switch_due,
                             leader_command,
                             new_formation_state, new_leader_state)
from soundseek.model.measurement import EscapeStream, NoiseStream, mean_intensity
from soundseek.model.modes import LISTENING
from soundseek.core.jit import kernel
from soundseek.model.metrics import (centroid_distance_k, convergence_result, convergence_update, digest,
                               located_targets, new_tracker, tick_time)
from soundseek.core.params import SINGLE, Scenario, end_tick
from soundseek.model.acoustics import agent_mics, mic_intensities, mic_offsets
from soundseek.model.dynamics import euler_step
from soundseek.core import setup

NEED_BUFFERS, CONVERGED, FINISHED = 1, 2, 0


def formation_params(s: Scenario) -> np.ndarray:
    e, c = s.estimation, s.control
    dt = s.physics.steps_per_period * s.physics.ts
    return np.array([math.sqrt(e.sigma_d2), e.sigma_d2, e.k_theta, s.single.alpha, e.p_thresh,
                     e.k_thresh, c.c, c.kp, c.kd, c.kp_f, c.kd_f, dt])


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
def _formation_loop(pos, vel, u, offsets, sources, w0, ts, spp, mics, intens, rpos, valid,
                    mcount, f, lead, is_leader, bd, z, eps, npos, tr, tx, ty, ball, dwell, prm,
                    tick, tick_end, switch_ticks, nsw):
    n = pos.shape[0]
    rel_p = np.empty((n - 1, 2))
    rel_v = np.empty((n - 1, 2))
    b = np.empty((n - 1, 2))
    while tick < tick_end:
        if z.shape[0] - npos < spp + 1:
            return tick, npos, nsw, 1
        m = mcount[0]
        before = f[F_SWITCHES]
        if not formation_coast(f, rpos, valid, m):   # formation_tick, unrolled
            npos = formation_listen(f, intens, rpos, valid, m, z, eps, npos, prm[0], prm[1],
                                    prm[2], prm[3], prm[4], prm[5])
        if f[F_SWITCHES] != before and nsw < switch_ticks.shape[0]:
            switch_ticks[nsw] = tick
            nsw += 1
        for a in range(n):
            if is_leader[a]:
                ux, uy = leader_command(lead, a, f, pos[a, 0], pos[a, 1], vel[a, 0], vel[a, 1],
                                        prm[6], prm[7], prm[8], prm[11])
            else:
                ux, uy = follower_command(pos, vel, bd, a, prm[9], prm[10], rel_p, rel_v, b)
            u[a, 0] = ux
            u[a, 1] = uy
        t = tick_time(tick, spp, ts)
        d = centroid_distance_k(pos, tx, ty)
        if convergence_update(tr, t, d, f[F_MODE] == LISTENING, ball, dwell):
            return tick, npos, nsw, 2
        # readings are computed only where the mode machine will read them (the nodes' world
        # computes them all; the values used are the same)
        listening = f[F_MODE] == LISTENING
        for j in range(spp):
            euler_step(pos, vel, u, ts)
            for a in range(n):
                rpos[j, a, 0] = pos[a, 0]
                rpos[j, a, 1] = pos[a, 1]
            if listening or (j == spp - 1 and formation_switch_due(f, pos)):
                mic_intensities(pos, offsets, sources, w0, mics)
                for a in range(n):
                    intens[j, a] = mean_intensity(mics[a])
        mcount[0] = spp
        tick += 1
    return tick, npos, nsw, 0


def _slide(buf_list, stream, need):
    """Window refill shared by both loops: keep the unused tail, append one block."""
    z, eps, pos = buf_list
    if z.shape[0] - pos >= need:
        return z, eps, pos
    bz, be = stream.block()
    return np.concatenate([z[pos:], bz]), np.concatenate([eps[pos:], be]), 0


def run_single(s: Scenario, progress=None) -> dict:
    """A single-source run; returns the summary fields (t_s, switches, final_distance, digest)."""
    if s.kind != SINGLE:
        raise ValueError("run_single needs a single-source scenario")
    ph = s.physics
    spp = ph.steps_per_period
    pos = setup.initial_positions(s)
    vel = np.zeros_like(pos)
    u = np.zeros_like(pos)
    offsets = mic_offsets(ph.mic_radius)
    src = setup.sources(s)
    n = pos.shape[0]
    mics = np.empty((n, 6))
    intens = np.empty((spp, n))
    rpos = np.empty((spp, n, 2))
    valid = np.ones(spp, dtype=np.bool_)
    mic_intensities(pos, offsets, src, ph.w0, mics)
    for a in range(n):
        intens[0, a] = mean_intensity(mics[a])
        rpos[0, a] = pos[a]
    mcount = np.array([1], dtype=np.int64)
    f = new_formation_state()
    lead = np.array([new_leader_state(p) for p in pos])
    is_leader = np.array([a in s.single.leaders for a in range(n)], dtype=np.bool_)
    bd = setup.desired_bearings(pos)
    stream = NoiseStream(np.random.SeedSequence(s.seed, spawn_key=(setup.STREAM_NOISE,
                                                                   setup.FORMATION_STREAM)),
                         s.estimation.doa_noise, s.estimation.k_theta)
    z, eps, npos = np.empty(0), np.empty(0), 0
    consumed_before = 0
    tr = new_tracker()
    prm = formation_params(s)
    tick, last = 0, end_tick(s)
    switch_ticks = np.zeros(100000, dtype=np.int64)
    nsw = 0
    tx, ty = float(src[0, 0]), float(src[0, 1])
    while True:
        tick, npos, nsw, status = _formation_loop(
            pos, vel, u, offsets, src, ph.w0, ph.ts, spp, mics, intens, rpos, valid, mcount, f,
            lead, is_leader, bd, z, eps, npos, tr, tx, ty, s.single.ball, s.single.dwell, prm,
            tick, last, switch_ticks, nsw)
        if status != NEED_BUFFERS:
            break
        consumed_before += npos
        z, eps, npos = _slide((z, eps, npos), stream, spp + 1)
        consumed_before -= npos
        if progress is not None:
            progress(tick_time(tick, spp, ph.ts))
    t_s, converged = convergence_result(tr)
    final_d = float(centroid_distance_k(pos, tx, ty))
    agents = single_agent_states(f, lead, is_leader, consumed_before + npos)
    bodies = np.hstack([pos, vel])
    return {"t_s": t_s, "converged": converged, "switches": int(f[F_SWITCHES]),
            "final_distance": final_d, "sim_time": float(tick_time(tick, spp, ph.ts)),
            "tick": int(tick), "digest": digest(bodies, agents, tick),
            "switch_times": [float(tick_time(int(k), spp, ph.ts)) for k in switch_ticks[:nsw]]}


def single_agent_states(f, lead, is_leader, noise_consumed) -> list:
    """The per-agent state vectors that enter the digest (leaders: formation + reference)."""
    out = []
    for a in range(len(is_leader)):
        if is_leader[a]:
            out.append(list(f) + list(lead[a]) + [float(noise_consumed)])
        else:
            out.append([])
    return out


@kernel
def _multi_loop(pos, vel, u, offsets, sources, w0, ts, spp, mics, mcount, valid, e, z, eps,
                npos, fill, esc, epos, efill, areas, growths, counts, prm, tick, tick_end):
    n = pos.shape[0]
    while tick < tick_end:
        for a in range(n):
            if fill[a] - npos[a] < spp + 1 or efill[a] - epos[a] < 1:
                return tick, 1
        m = mcount[0]
        for a in range(n):
            # explorer_tick, unrolled here so the common tick costs no call with many arrays
            if not explorer_coast(e, a, pos, prm):
                explorer_listen(e, a, mics, m, valid, pos[a, 0], pos[a, 1], offsets, z, eps,
                                npos, esc, epos, areas, growths, counts, prm)
            ux, uy = explorer_command(e, a, pos, vel, prm)
            u[a, 0] = ux
            u[a, 1] = uy
        # the map changes of this tick reach the other replicas before the next tick
        for a in range(n):
            if e[a, E_EVENT] == EVENT_NEW:
                r = int(e[a, E_EVENT_ROW])
                for b in range(n):
                    if b != a:
                        apply_area(areas[b], growths[b], counts[b], areas[a, r, 0],
                                   areas[a, r, 1], areas[a, r, 2], areas[a, r, 3], areas[a, r, 4])
            elif e[a, E_EVENT] == EVENT_GROWTH:
                r = int(e[a, E_EVENT_ROW])
                for b in range(n):
                    if b != a:
                        apply_growth(areas[b], growths[b], counts[b], growths[a, r, 0],
                                     growths[a, r, 1], growths[a, r, 2], growths[a, r, 3],
                                     growths[a, r, 4], growths[a, r, 5])
        for j in range(spp):
            euler_step(pos, vel, u, ts)
            for a in range(n):
                if e[a, E_MODE] == LISTENING or (j == spp - 1 and
                                                 explorer_switch_due(e, a, pos[a, 0], pos[a, 1],
                                                                     prm[X_GAMMA])):
                    agent_mics(pos[a, 0], pos[a, 1], offsets, sources, w0, mics[j, a])
        mcount[0] = spp
        tick += 1
    return tick, 0


def run_multi(s: Scenario, progress=None) -> dict:
    """A multi-source run; returns the summary fields (located, detections, areas, digest)."""
    if s.kind == SINGLE:
        raise ValueError("run_multi needs a multi-source scenario")
    ph, ms = s.physics, s.multi
    spp = ph.steps_per_period
    pos = setup.initial_positions(s)
    vel = np.zeros_like(pos)
    u = np.zeros_like(pos)
    n = pos.shape[0]
    offsets = mic_offsets(ph.mic_radius)
    src = setup.sources(s)
    mics = np.empty((spp, n, 6))
    mic_intensities(pos, offsets, src, ph.w0, mics[0])
    mcount = np.array([1], dtype=np.int64)
    valid = np.ones(spp, dtype=np.bool_)
    e = np.array([new_explorer_state(p, a) for a, p in enumerate(pos)])
    streams = [NoiseStream(np.random.SeedSequence(s.seed, spawn_key=(setup.STREAM_NOISE, a)),
                           s.estimation.doa_noise, s.estimation.k_theta) for a in range(n)]
    escapes = [EscapeStream(np.random.SeedSequence(s.seed, spawn_key=(setup.STREAM_ESCAPE, a)))
               for a in range(n)]
    width = 2 * NoiseStream.BLOCK
    z = np.zeros((n, width))
    eps = np.zeros((n, width))
    npos = np.zeros(n, dtype=np.int64)
    ewidth = 2 * EscapeStream.BLOCK
    esc = np.zeros((n, ewidth), dtype=np.int64)
    epos = np.zeros(n, dtype=np.int64)
    fill = np.zeros(n, dtype=np.int64)            # valid samples in each row's window
    efill = np.zeros(n, dtype=np.int64)
    consumed = np.zeros(n, dtype=np.int64)        # consumed before each window
    econsumed = np.zeros(n, dtype=np.int64)
    cap = ms.max_areas
    areas = np.zeros((n, cap, 6))
    growths = np.zeros((n, cap, 6))
    counts = np.zeros((n, 2), dtype=np.int64)
    prm = explorer_params(s)
    tick, last = 0, end_tick(s)
    while True:
        tick, status = _multi_loop(pos, vel, u, offsets, src, ph.w0, ph.ts, spp, mics, mcount,
                                   valid, e, z, eps, npos, fill, esc, epos, efill, areas, growths,
                                   counts, prm, tick, last)
        if status != NEED_BUFFERS:
            break
        for a in range(n):
            if fill[a] - npos[a] < spp + 1:
                keep = fill[a] - npos[a]
                consumed[a] += npos[a]
                bz, be = streams[a].block()
                z[a, :keep] = z[a, npos[a]:fill[a]]
                eps[a, :keep] = eps[a, npos[a]:fill[a]]
                z[a, keep:keep + bz.shape[0]] = bz
                eps[a, keep:keep + be.shape[0]] = be
                fill[a] = keep + bz.shape[0]
                npos[a] = 0
            if efill[a] - epos[a] < 1:
                keep = efill[a] - epos[a]
                econsumed[a] += epos[a]
                blk = escapes[a].block()
                esc[a, :keep] = esc[a, epos[a]:efill[a]]
                esc[a, keep:keep + blk.shape[0]] = blk
                efill[a] = keep + blk.shape[0]
                epos[a] = 0
        if progress is not None:
            progress(tick_time(tick, spp, ph.ts))
    agents = [explorer_state_vector(e[a], consumed[a] + npos[a], econsumed[a] + epos[a])
              for a in range(n)]
    replica = Replica(cap)
    replica.areas[:], replica.growths[:], replica.counts[:] = areas[0], growths[0], counts[0]
    dets = replica.detections()
    return {"located": located_targets(src, dets, ms.r_tt), "detections": dets,
            "areas": replica.circles(ms.kr), "targets": src.tolist(),
            "switches": int(e[:, E_SWITCHES].sum()), "sim_time": float(tick_time(tick, spp, ph.ts)),
            "tick": int(tick), "digest": digest(np.hstack([pos, vel]), agents, tick)}


def explorer_state_vector(e, noise_consumed, escape_consumed) -> list:
    return list(e) + [float(noise_consumed), float(escape_consumed)]

"""A straightforward per-step model of soundseek in plain Python, written from SPEC.md alone.

It is the baseline of the speed benchmark (``bench_tables.py``) and an independent cross-check of
the project's engine: floats, ``math`` and lists only (no numpy, no numba, nothing imported from
the project), one control tick per 1 ms physics step.

Each tick, in this order:

1. if listening: measure (s̃, θ̃) at the current state and fold it into the estimator (RBE);
2. check the mode switches (listening→movement when P ≤ P_thresh and 1/K ≤ K_thresh;
   movement→listening when the travelled distance reaches the step);
3. compute every agent's control u;
4. forward Euler: v += u·Ts, then p += v·Ts.

Choices where SPEC.md is silent, written down here:

- A movement→listening switch found in step 2 of a tick takes its first measurement in step 1 of
  the next tick (1 ms later, at the next state). The project's engine measures in the same tick;
  the two differ by 1 ms per listening phase.
- A leader's reference is used in its PD law at the tick's time and then advanced with the bodies,
  p_d += ṗ_d·Ts.
- Convergence time: the tracker runs each tick on the state before the Euler step, with the mode
  after the switch check (see :func:`_track`).
- Explorers: an agent is inside an explored area if ‖p − p_t‖ ≤ r_t; with several, the one with
  the nearest centre counts (for growth and escape). Detections of one agent are seen by the
  agents processed after it in the same tick. Every detection point is kept (new areas and
  growths) for the located-target count.
- Random numbers come from one ``random.Random(seed)`` per run: the multi-source targets first,
  then the measurement noise and escape directions in the order they are used.
"""

from __future__ import annotations

import math
import random
import time

TS = 1e-3
W0 = 1e8
MIC_RADIUS = 0.0463
P_THRESH = 1e-4
K_THRESH = 1e-4
C_SPEED = 0.2
KP = KD = 10.0  # leaders / explorers PD
KP_F = KD_F = 10.0  # bearing followers

# single source
ALPHA = 1e6
STARTS = ((1.0, 1.0), (1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0))
TARGET = (30.0, 40.0)
LEADERS = (0, 2)  # agents 1 and 3
BALL = 0.05
DWELL = 60.0

# multi source
BETA = 4.0 * math.sqrt(1e13)
KV = 0.9
KR = 1.2
KR_PRIME = 1.1
R0 = 3.1
MU_S_THRESH = 0.1
GAMMA = 1.0
R_TT = 1.5
MULTI_STARTS = ((30.0, 30.0), (30.0, -30.0), (-30.0, -30.0), (-30.0, 30.0))
TARGET_HALF_SIDE = 25.0
MULTI_DURATION = 1000.0

MIC_OFFSETS = [
    (MIC_RADIUS * math.cos(h * math.pi / 3.0), MIC_RADIUS * math.sin(h * math.pi / 3.0))
    for h in range(6)
]


# --------------------------------------------------------------------------------------------
# the world
# --------------------------------------------------------------------------------------------


def intensity(x, y, sources):
    """Summed intensity at (x, y): W0/(4π) within 1 m of a source, W0/(4π d²) beyond."""
    total = 0.0
    for sx, sy in sources:
        d2 = (x - sx) ** 2 + (y - sy) ** 2
        if d2 <= 1.0:
            total += W0 / (4.0 * math.pi)
        else:
            total += W0 / (4.0 * math.pi * d2)
    return total


def mic_readings(p, sources):
    """The six microphone intensities of an agent at p."""
    return [intensity(p[0] + ox, p[1] + oy, sources) for ox, oy in MIC_OFFSETS]


def wrap(a):
    """a wrapped to (−π, π]."""
    a = math.fmod(a + math.pi, 2.0 * math.pi)
    if a < 0.0:
        a += 2.0 * math.pi
    a -= math.pi
    if a <= -math.pi:
        a += 2.0 * math.pi
    return a


def add_noise(rng, s, theta, sigma_d2, k_theta, sampler):
    s_n = s + rng.gauss(0.0, math.sqrt(sigma_d2))
    if sampler == "von-mises":
        th_n = wrap(rng.vonmisesvariate(theta, k_theta))
    else:
        th_n = wrap(theta + rng.gauss(0.0, 1.0 / math.sqrt(k_theta)))
    return s_n, th_n


# --------------------------------------------------------------------------------------------
# recursive Bayesian estimation
# --------------------------------------------------------------------------------------------


class Estimator:
    """Step length (Gaussian product) and DoA (von Mises product as the vector m)."""

    def __init__(self, sigma_d2, k_theta):
        self.sigma_d2 = sigma_d2
        self.k_theta = k_theta
        self.reset()

    def reset(self):
        self.mu_s = 0.0
        self.P = math.inf
        self.mx = 0.0
        self.my = 0.0
        self.n = 0
        self.n_step = None  # samples after which P first reached P_thresh

    def update(self, s, theta):
        if self.P == math.inf:
            self.mu_s = s
            self.P = self.sigma_d2
        else:
            den = self.sigma_d2 + self.P
            self.mu_s = (s * self.P + self.mu_s * self.sigma_d2) / den
            self.P = self.sigma_d2 * self.P / den
        self.mx += self.k_theta * math.cos(theta)
        self.my += self.k_theta * math.sin(theta)
        self.n += 1
        if self.n_step is None and self.P <= P_THRESH:
            self.n_step = self.n

    @property
    def K(self):
        return math.hypot(self.mx, self.my)

    @property
    def mu_theta(self):
        return math.atan2(self.my, self.mx)

    def done(self):
        k = self.K
        return self.P <= P_THRESH and k > 0.0 and 1.0 / k <= K_THRESH


def pd(p, v, pd_, vd):
    return [KD * (vd[0] - v[0]) + KP * (pd_[0] - p[0]), KD * (vd[1] - v[1]) + KP * (pd_[1] - p[1])]


def euler(pos, vel, u):
    for i in range(len(pos)):
        vel[i][0] += u[i][0] * TS
        vel[i][1] += u[i][1] * TS
        pos[i][0] += vel[i][0] * TS
        pos[i][1] += vel[i][1] * TS


# --------------------------------------------------------------------------------------------
# scenario 1: the bearing-rigid square
# --------------------------------------------------------------------------------------------


def formation_measurement(pos, sources):
    """(s, θ) of the formation at positions pos: mean intensities, ν, and the step formula."""
    I = []
    for p in pos:
        mics = mic_readings(p, sources)
        I.append(sum(mics) / 6.0)
    s = max(ALPHA * abs(1.0 / I[0] - 1.0 / I[2]), ALPHA * abs(1.0 / I[1] - 1.0 / I[3]))
    # b_21 = (p1 − p2)/‖…‖, b_41 = (p1 − p4)/‖…‖, ΔI_21 = I1 − I2, ΔI_41 = I1 − I4
    b21 = (pos[0][0] - pos[1][0], pos[0][1] - pos[1][1])
    n21 = math.hypot(*b21)
    b41 = (pos[0][0] - pos[3][0], pos[0][1] - pos[3][1])
    n41 = math.hypot(*b41)
    nux = (I[0] - I[1]) * b21[0] / n21 + (I[0] - I[3]) * b41[0] / n41
    nuy = (I[0] - I[1]) * b21[1] / n21 + (I[0] - I[3]) * b41[1] / n41
    return s, math.atan2(nuy, nux)


def centroid(pos):
    return (sum(p[0] for p in pos) / len(pos), sum(p[1] for p in pos) / len(pos))


def _track(tr, t, d, listening):
    """Convergence tracker: tr = [inside_since, t_s candidate]; True when the dwell is reached."""
    if d <= BALL:
        if tr[0] is None:
            tr[0] = t
            tr[1] = None
        if tr[1] is None and listening:
            tr[1] = t
        return t - tr[0] >= DWELL and tr[1] is not None
    tr[0] = None
    tr[1] = None
    return False


def naive_single(
    sigma_d2=0.01,
    k_theta=100.0,
    seed=0,
    max_steps=20_000_000,
    sampler="wrapped-normal",
    stop_at_convergence=True,
):
    """Run the single-source formation for at most ``max_steps`` 1 ms steps.

    Returns a dict: ``steps`` done, ``wall`` and ``cpu`` time [s], ``t_s`` (None if not converged),
    ``converged``, ``switches``, ``listen_ticks``, ``phases`` (samples of each completed
    listening phase, as (samples, samples until P ≤ P_thresh)), ``final_distance``.
    """
    t0 = time.perf_counter()
    c0 = time.process_time()
    rng = random.Random(seed)
    sources = [TARGET]
    pos = [list(p) for p in STARTS]
    vel = [[0.0, 0.0] for _ in pos]
    n = len(pos)
    # desired bearings b_ij^d of the start, every ordered pair (complete graph)
    bd = {}
    for i in range(n):
        for j in range(n):
            if i != j:
                dx, dy = STARTS[j][0] - STARTS[i][0], STARTS[j][1] - STARTS[i][1]
                nn = math.hypot(dx, dy)
                bd[i, j] = (dx / nn, dy / nn)
    est = Estimator(sigma_d2, k_theta)
    listening = True
    ref_p = {a: list(pos[a]) for a in LEADERS}
    ref_v = {a: [0.0, 0.0] for a in LEADERS}
    pc_meas = centroid(pos)
    switches = 0
    listen_ticks = 0
    phases = []
    tr = [None, None]
    t_s = None
    converged = False
    step = 0
    while step < max_steps:
        t = step * TS
        # 1. measure and estimate
        if listening:
            s, th = formation_measurement(pos, sources)
            s_n, th_n = add_noise(rng, s, th, sigma_d2, k_theta, sampler)
            est.update(s_n, th_n)
            listen_ticks += 1
        # 2. switches
        if listening:
            if est.done():
                phases.append((est.n, est.n_step))
                listening = False
                switches += 1
                pc_meas = centroid(pos)
                mu = est.mu_theta
                for a in LEADERS:
                    ref_p[a] = list(pos[a])
                    ref_v[a] = [C_SPEED * math.cos(mu), C_SPEED * math.sin(mu)]
        else:
            cx, cy = centroid(pos)
            if math.hypot(cx - pc_meas[0], cy - pc_meas[1]) >= est.mu_s:
                listening = True
                switches += 1
                est.reset()
                for a in LEADERS:
                    ref_p[a] = list(pos[a])
                    ref_v[a] = [0.0, 0.0]
        # convergence
        cx, cy = centroid(pos)
        d = math.hypot(cx - TARGET[0], cy - TARGET[1])
        if _track(tr, t, d, listening) and stop_at_convergence:
            t_s = tr[1]
            converged = True
            break
        # 3. control
        u = []
        for i in range(n):
            if i in LEADERS:
                u.append(pd(pos[i], vel[i], ref_p[i], ref_v[i]))
            else:
                ux = uy = 0.0
                for j in range(n):
                    if j == i:
                        continue
                    bx, by = bd[i, j]
                    ex = KD_F * (vel[i][0] - vel[j][0]) + KP_F * (pos[i][0] - pos[j][0])
                    ey = KD_F * (vel[i][1] - vel[j][1]) + KP_F * (pos[i][1] - pos[j][1])
                    # −P_b e with P_b = I − b bᵀ
                    ux -= (1.0 - bx * bx) * ex - bx * by * ey
                    uy -= -bx * by * ex + (1.0 - by * by) * ey
                u.append([ux, uy])
        # 4. physics (and the leaders' references, integrated alongside)
        euler(pos, vel, u)
        if not listening:
            for a in LEADERS:
                ref_p[a][0] += ref_v[a][0] * TS
                ref_p[a][1] += ref_v[a][1] * TS
        step += 1
    cx, cy = centroid(pos)
    return {
        "steps": step,
        "wall": time.perf_counter() - t0,
        "cpu": time.process_time() - c0,
        "t_s": t_s,
        "converged": converged,
        "switches": switches,
        "listen_ticks": listen_ticks,
        "phases": phases,
        "final_distance": math.hypot(cx - TARGET[0], cy - TARGET[1]),
        "sim_time": step * TS,
    }


# --------------------------------------------------------------------------------------------
# scenario 2: four independent explorers
# --------------------------------------------------------------------------------------------


def agent_measurement(p, sources):
    """(s, θ) of one agent from its six mics: ν = p(I_max) − p(I_min), s = β(1/I_min − 1/I_max)."""
    mics = mic_readings(p, sources)
    imax = max(range(6), key=lambda h: mics[h])  # ties: the lowest index
    imin = min(range(6), key=lambda h: mics[h])
    s = BETA * (1.0 / mics[imin] - 1.0 / mics[imax])
    nux = MIC_OFFSETS[imax][0] - MIC_OFFSETS[imin][0]
    nuy = MIC_OFFSETS[imax][1] - MIC_OFFSETS[imin][1]
    return s, math.atan2(nuy, nux)


def containing_area(areas, p):
    """Index of the explored area [cx, cy, r] containing p (nearest centre), or None."""
    best, best_d = None, math.inf
    for k, (cx, cy, r) in enumerate(areas):
        d = math.hypot(p[0] - cx, p[1] - cy)
        if d <= r and d < best_d:
            best, best_d = k, d
    return best


def naive_multi(
    n_targets=5, seed=0, max_steps=None, sampler="wrapped-normal", sigma_d2=0.01, k_theta=100.0
):
    """Run the four explorers for at most ``max_steps`` steps (default: the 1000 s run).

    Returns a dict: ``steps``, ``wall`` and ``cpu`` time [s], ``located``, ``detections``, ``areas``,
    ``targets``, ``switches``, ``listen_agent_ticks``.
    """
    t0 = time.perf_counter()
    c0 = time.process_time()
    if max_steps is None:
        max_steps = int(round(MULTI_DURATION / TS))
    rng = random.Random(seed)
    h = TARGET_HALF_SIDE
    targets = [(rng.uniform(-h, h), rng.uniform(-h, h)) for _ in range(n_targets)]
    pos = [list(p) for p in MULTI_STARTS]
    vel = [[0.0, 0.0] for _ in pos]
    n = len(pos)
    ests = [Estimator(sigma_d2, k_theta) for _ in range(n)]
    listening = [True] * n
    first = [True] * n  # no listening→movement switch yet
    vbar = [[0.0, 0.0] for _ in range(n)]
    p_meas = [list(p) for p in pos]
    ref_p = [list(p) for p in pos]
    ref_v = [[0.0, 0.0] for _ in range(n)]
    areas = []  # shared explored areas [cx, cy, r]
    detections = []
    switches = 0
    listen_agent_ticks = 0
    step = 0
    while step < max_steps:
        u = []
        for a in range(n):
            est = ests[a]
            if listening[a]:
                # 1. measure and estimate
                s, th = agent_measurement(pos[a], targets)
                s_n, th_n = add_noise(rng, s, th, sigma_d2, k_theta, sampler)
                est.update(s_n, th_n)
                listen_agent_ticks += 1
                # 2. listening → movement
                if est.done():
                    switches += 1
                    mu_s, mu_th = est.mu_s, est.mu_theta
                    if mu_s <= MU_S_THRESH:  # detection
                        detections.append((pos[a][0], pos[a][1]))
                        k = containing_area(areas, pos[a])
                        if k is not None:
                            areas[k][2] *= KR
                        else:
                            areas.append([pos[a][0], pos[a][1], R0])
                    if first[a]:
                        vbar[a] = [mu_s * math.cos(mu_th), mu_s * math.sin(mu_th)]
                        first[a] = False
                    else:
                        k = containing_area(areas, pos[a])
                        if k is not None:
                            th_rd = rng.randrange(8) * math.pi / 4.0
                            r = KR_PRIME * areas[k][2]
                            vbar[a] = [r * math.cos(th_rd), r * math.sin(th_rd)]
                        else:
                            vbar[a] = [
                                KV * vbar[a][0] + mu_s * math.cos(mu_th),
                                KV * vbar[a][1] + mu_s * math.sin(mu_th),
                            ]
                    listening[a] = False
                    p_meas[a] = [pos[a][0], pos[a][1]]
                    th_d = math.atan2(vbar[a][1], vbar[a][0])
                    ref_p[a] = [pos[a][0], pos[a][1]]
                    ref_v[a] = [C_SPEED * math.cos(th_d), C_SPEED * math.sin(th_d)]
            else:
                # 2. movement → listening
                travelled = math.hypot(pos[a][0] - p_meas[a][0], pos[a][1] - p_meas[a][1])
                if travelled >= GAMMA * math.hypot(vbar[a][0], vbar[a][1]):
                    switches += 1
                    listening[a] = True
                    est.reset()
                    ref_p[a] = [pos[a][0], pos[a][1]]
                    ref_v[a] = [0.0, 0.0]
            # 3. control
            u.append(pd(pos[a], vel[a], ref_p[a], ref_v[a]))
        # 4. physics and references
        euler(pos, vel, u)
        for a in range(n):
            if not listening[a]:
                ref_p[a][0] += ref_v[a][0] * TS
                ref_p[a][1] += ref_v[a][1] * TS
        step += 1
    located = sum(
        1
        for tx, ty in targets
        if any(math.hypot(tx - dx, ty - dy) <= R_TT for dx, dy in detections)
    )
    return {
        "steps": step,
        "wall": time.perf_counter() - t0,
        "cpu": time.process_time() - c0,
        "located": located,
        "detections": detections,
        "areas": areas,
        "targets": targets,
        "switches": switches,
        "listen_agent_ticks": listen_agent_ticks,
        "sim_time": step * TS,
    }


if __name__ == "__main__":  # pragma: no cover - manual use
    import sys

    which = sys.argv[1] if len(sys.argv) > 1 else "single"
    if which == "single":
        r = naive_single(
            float(sys.argv[2]) if len(sys.argv) > 2 else 0.01,
            float(sys.argv[3]) if len(sys.argv) > 3 else 100.0,
            int(sys.argv[4]) if len(sys.argv) > 4 else 0,
        )
        r.pop("phases")
    else:
        r = naive_multi(
            int(sys.argv[2]) if len(sys.argv) > 2 else 5,
            int(sys.argv[3]) if len(sys.argv) > 3 else 0,
        )
    print(r)

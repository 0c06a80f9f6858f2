"""Tests for soundseek.model.exploration: the explored-area map and an explorer's mode machine.

Covers the replicated map (apply_area/apply_growth/Replica merges are commutative, associative and
idempotent, checked with hypothesis over random event sets, orders and duplicates; radius
r_0·k_r^n; containing_area picks the nearest containing centre), and explorer_tick driven by a small
world loop built from the engine's kernels: the first listening end sets v̄ = μ_s(cos μ_θ, sin μ_θ);
later ends outside areas set v̄ = k_v v̄ + μ_s(…); inside an area v̄ = k_r'·r·(cos, sin) of a multiple
of π/4 (norm 1.1 r > r) and the agent goes back to listening only after travelling γ‖v̄‖ — which
takes it out of the area when it starts at the centre, but not always (the paper's claim is not
true in general: shown with a counterexample); a detection (μ_s ≤ 0.1) creates an area of radius
r_0 = 3.1 at the agent, and a second detection inside grows it by k_r = 1.2.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from soundseek.core.params import MULTI, MultiSource, Scenario, kernel_params
from soundseek.model.acoustics import agent_mics, mic_intensities, mic_offsets
from soundseek.model.dynamics import euler_step
from soundseek.model.exploration import (
    EVENT_GROWTH,
    EVENT_NEW,
    EVENT_NONE,
    Escapes,
    Maps,
    Noise,
    Replica,
    Senses,
    apply_area,
    apply_growth,
    area_growths,
    area_radius,
    containing_area,
    explorer_tick,
    new_explorer_state,
)
from soundseek.model.measurement import NoiseStream, agent_measurement
from soundseek.model.modes import LISTENING, MOVEMENT, TO_LISTENING, TO_MOVEMENT

W0 = 1e8
BETA = 4.0 * math.sqrt(1e13)


# --------------------------------------------------------------------------------------------
# explored-area map
# --------------------------------------------------------------------------------------------


def test_area_radius():
    for n in range(0, 12):
        assert area_radius(3.1, n, 1.2) == pytest.approx(3.1 * 1.2**n, rel=4 * (n + 1) * 2.2e-16)
    assert area_radius(2.0, 0, 5.0) == 2.0


def test_replica_radius_grows_once_per_detection():
    r = Replica(16)
    apply_area(r.areas, r.growths, r.counts, 0.0, 0.0, 1.0, 2.0, 3.1)
    for n in range(1, 5):
        assert apply_growth(r.areas, r.growths, r.counts, 0.0, 0.0, 1.0, float(n), 1.5, 2.0) == 1
        # the same growth event again (a duplicate message) changes nothing
        assert apply_growth(r.areas, r.growths, r.counts, 0.0, 0.0, 1.0, float(n), 1.5, 2.0) == 0
        assert r.circles(1.2) == [[1.0, 2.0, pytest.approx(3.1 * 1.2**n, rel=1e-14)]]
    assert apply_area(r.areas, r.growths, r.counts, 0.0, 0.0, 9.0, 9.0, 3.1) == 0  # known key
    assert r.counts.tolist() == [1, 4]


def test_replica_capacity():
    r = Replica(2)
    apply_area(r.areas, r.growths, r.counts, 0.0, 0.0, 0.0, 0.0, 3.1)
    apply_area(r.areas, r.growths, r.counts, 0.0, 1.0, 0.0, 0.0, 3.1)
    with pytest.raises(ValueError, match="full"):
        apply_area(r.areas, r.growths, r.counts, 0.0, 2.0, 0.0, 0.0, 3.1)


key_space = st.tuples(st.integers(0, 3), st.integers(0, 4))


@st.composite
def map_events(draw):
    """A consistent set of map events: areas with unique keys (creator, seq); growth events with
    unique keys (detector, seq), each naming an area that may or may not be in the set."""
    akeys = draw(st.lists(key_space, unique=True, max_size=6))
    coord = st.floats(-40, 40, allow_nan=False)
    areas = [
        (float(c), float(q), draw(coord), draw(coord), draw(st.sampled_from([3.1, 2.0])))
        for c, q in akeys
    ]
    gkeys = draw(
        st.lists(st.tuples(st.integers(0, 3), st.integers(0, 9)), unique=True, max_size=10)
    )
    growths = []
    for g, q in gkeys:
        if akeys and draw(st.booleans()):
            target = draw(st.sampled_from(akeys))
        else:
            target = draw(key_space)
        growths.append(
            (float(target[0]), float(target[1]), float(g), float(q), draw(coord), draw(coord))
        )
    return [("a", a) for a in areas] + [("g", g) for g in growths]


def apply_ops(ops, capacity=64):
    r = Replica(capacity)
    for kind, row in ops:
        if kind == "a":
            apply_area(r.areas, r.growths, r.counts, *row)
        else:
            apply_growth(r.areas, r.growths, r.counts, *row)
    return r


def merged(x: Replica, y: Replica) -> Replica:
    out = x.copy()
    out.merge_rows(y.area_rows()[:, :5].tolist(), y.growth_rows().tolist())
    return out


@settings(max_examples=80, deadline=None, derandomize=True, database=None)
@given(ops=map_events(), data=st.data())
def test_map_order_duplicates_do_not_matter(ops, data):
    reference = apply_ops(ops)
    shuffled = data.draw(st.permutations(ops))
    dups = data.draw(st.lists(st.sampled_from(ops), max_size=8)) if ops else []
    positions = data.draw(
        st.lists(st.integers(0, len(shuffled)), min_size=len(dups), max_size=len(dups))
    )
    noisy = list(shuffled)
    for op, at in zip(dups, positions):
        noisy.insert(at, op)
    assert apply_ops(noisy).key() == reference.key()
    assert apply_ops(list(reversed(ops))).key() == reference.key()
    # the content is the set union: one row per area key, one per growth key, and each area's
    # growth count is the number of distinct growth events naming it
    areas = reference.area_rows()
    growths = reference.growth_rows()
    assert areas.shape[0] == sum(1 for k, _ in ops if k == "a")
    assert growths.shape[0] == sum(1 for k, _ in ops if k == "g")
    for a in areas:
        n = sum(1 for g in growths if g[0] == a[0] and g[1] == a[1])
        assert area_growths(a) == n
    for (x, y, r), a in zip(
        reference.circles(1.2), sorted(areas.tolist(), key=lambda row: (row[0], row[1]))
    ):
        assert (x, y) == (a[2], a[3])
        assert r == pytest.approx(a[4] * 1.2 ** area_growths(a), rel=1e-13)


@settings(max_examples=60, deadline=None, derandomize=True, database=None)
@given(ops=map_events(), data=st.data())
def test_replica_merge_is_a_semilattice(ops, data):
    # three replicas that each saw an arbitrary (overlapping) part of the events, in any order
    parts = []
    for _ in range(3):
        sub = data.draw(st.lists(st.sampled_from(ops), max_size=len(ops) + 3)) if ops else []
        parts.append(apply_ops(sub))
    a, b, c = parts
    assert merged(a, b).key() == merged(b, a).key()  # commutative
    assert merged(merged(a, b), c).key() == merged(a, merged(b, c)).key()  # associative
    assert merged(a, a).key() == a.key()  # idempotent
    again = merged(a, b)
    assert not again.merge_rows(b.area_rows()[:, :5].tolist(), b.growth_rows().tolist())
    # merging everything anyone saw equals applying the union directly
    seen = {
        op
        for r in parts
        for op in [("a", tuple(x)) for x in r.area_rows()[:, :5].tolist()]
        + [("g", tuple(x)) for x in r.growth_rows().tolist()]
    }
    assert merged(merged(a, b), c).key() == apply_ops(sorted(seen)).key()


def test_containing_area_picks_nearest_containing_centre():
    r = Replica(8)
    apply_area(r.areas, r.growths, r.counts, 0.0, 0.0, 0.0, 0.0, 5.0)  # A: (0, 0), r 5
    apply_area(r.areas, r.growths, r.counts, 1.0, 0.0, 3.0, 0.0, 1.0)  # B: (3, 0), r 1
    apply_area(r.areas, r.growths, r.counts, 2.0, 0.0, 10.0, 0.0, 2.0)  # C: (10, 0), r 2·1.2²
    for q in range(2):
        apply_growth(r.areas, r.growths, r.counts, 2.0, 0.0, 3.0, float(q), 10.0, 0.0)
    kr = 1.2
    assert containing_area(r.areas, r.counts, 2.5, 0.0, kr) == (1, 1.0)  # in A and B: B
    assert containing_area(r.areas, r.counts, 1.5, 0.0, kr) == (0, 5.0)  # B's centre is as
    assert containing_area(r.areas, r.counts, 0.0, 4.0, kr) == (0, 5.0)  # near, but B ∌ p
    assert containing_area(r.areas, r.counts, 5.0, 0.0, kr) == (0, 5.0)  # on A's boundary
    row, rad = containing_area(r.areas, r.counts, 12.5, 0.0, kr)  # only in grown C
    assert row == 2 and rad == pytest.approx(2.88, rel=1e-14)
    assert containing_area(r.areas, r.counts, 20.0, 20.0, kr) == (-1, 0.0)
    empty = Replica(4)
    assert containing_area(empty.areas, empty.counts, 0.0, 0.0, kr) == (-1, 0.0)


# --------------------------------------------------------------------------------------------
# an explorer's mode machine, in a small world loop (the batch engine's loop, one agent)
# --------------------------------------------------------------------------------------------


class World:
    """Explorers at ``starts`` among ``sources``, advanced like soundseek.runtime.engines.batch._multi_loop.

    Noise: zeros unless ``stream`` is given (then the first agent's z/ε come from it); escape
    directions from ``escapes`` (indices 0..7). Default scenario: 10 ms control period (10 physics
    steps per tick, 10 readings per tick)."""

    def __init__(
        self, starts, sources, scenario=None, stream=None, escapes=(0,), cap=32, width=20000
    ):
        self.s = scenario or Scenario(kind=MULTI, multi=MultiSource(n_agents=len(starts)))
        self.pos = np.array(starts, dtype=float).reshape(-1, 2)
        n = self.n = self.pos.shape[0]
        self.vel = np.zeros_like(self.pos)
        self.u = np.zeros_like(self.pos)
        self.src = np.array(sources, dtype=float).reshape(-1, 2)
        self.off = mic_offsets(self.s.physics.mic_radius)
        self.spp = self.s.physics.steps_per_period
        self.ts = self.s.physics.ts
        self.mics = np.empty((self.spp, n, 6))
        mic_intensities(self.pos, self.off, self.src, W0, self.mics[0])
        self.m = 1
        self.valid = np.ones(self.spp, dtype=np.bool_)
        self.e = np.concatenate([new_explorer_state(p, a) for a, p in enumerate(self.pos)])
        self.z = np.zeros((n, width))
        self.eps = np.zeros((n, width))
        if stream is not None:
            blocks = [stream.block() for _ in range(-(-width // stream.BLOCK))]
            self.z[0] = np.concatenate([z for z, _ in blocks])[:width]
            self.eps[0] = np.concatenate([e for _, e in blocks])[:width]
        self.npos = np.zeros(n, dtype=np.int64)
        self.esc = np.zeros((n, 64), dtype=np.int64)
        self.esc[:, : len(escapes)] = escapes
        self.epos = np.zeros(n, dtype=np.int64)
        self.areas = np.zeros((n, cap, 6))
        self.growths = np.zeros((n, cap, 6))
        self.counts = np.zeros((n, 2), dtype=np.int64)
        self.prm = kernel_params(self.s)
        self.ticks = 0

    def add_area(self, a, creator, seq, cx, cy, r0):
        apply_area(self.areas[a], self.growths[a], self.counts[a], creator, seq, cx, cy, r0)

    def tick(self):
        for a in range(self.n):
            self.u[a] = explorer_tick(
                self.e,
                a,
                self.m,
                Senses(self.mics, self.valid, self.pos, self.vel, self.off),
                Noise(self.z, self.eps, self.npos, self.npos),
                Escapes(self.esc, self.epos, self.epos),
                Maps(self.areas, self.growths, self.counts),
                self.prm,
            )
        for j in range(self.spp):
            euler_step(self.pos, self.vel, self.u, self.ts)
            for a in range(self.n):
                agent_mics(self.pos[a, 0], self.pos[a, 1], self.off, self.src, W0, self.mics[j, a])
        self.m = self.spp
        self.ticks += 1

    def run_until(self, cond, max_ticks=100000):
        for _ in range(max_ticks):
            self.tick()
            if cond():
                return
        raise AssertionError("condition never met")


def true_measurement(px, py, sources):
    off = mic_offsets(0.0463)
    mics = np.empty(6)
    agent_mics(px, py, off, np.array(sources, dtype=float).reshape(-1, 2), W0, mics)
    return agent_measurement(mics, off, BETA)


def test_listening_phase_and_first_end_sets_v_bar():
    # agent 0 at (0, 0), source at (20, 0); an explored area contains the agent, but at the FIRST
    # listening end the areas are ignored: v̄ = μ_s (cos μ_θ, sin μ_θ)
    stream = NoiseStream(np.random.SeedSequence(42), "wrapped-normal", 100.0)
    w = World([(0.0, 0.0)], [(20.0, 0.0)], stream=stream)
    w.add_area(0, 7.0, 0.0, 0.5, 0.5, 3.1)
    assert w.e[0]["mode"] == LISTENING
    w.run_until(lambda: w.e[0]["mode"] == MOVEMENT)
    e = w.e[0]
    # 101 readings: the DoA needs K ≥ 1e4 with k_θ = 100 (see test_estimation), the step 100
    assert w.npos[0] == 101
    assert e["just"] == TO_MOVEMENT and e["ends"] == 1 and e["switches"] == 1
    mu_s, mu_th = e["mu_s"], math.atan2(e["my"], e["mx"])
    assert (e["vbx"], e["vby"]) == pytest.approx(
        (mu_s * math.cos(mu_th), mu_s * math.sin(mu_th)), rel=1e-14, abs=1e-15
    )
    assert w.epos[0] == 0  # no escape drawn
    assert e["event"] == EVENT_NONE and e["detections"] == 0  # μ_s ≫ 0.1: no detection
    # the estimate is the sample mean of s + σ z over the phase (the agent is still while listening)
    s_true, th_true = true_measurement(0.0, 0.0, [(20.0, 0.0)])
    assert mu_s == pytest.approx(s_true + 0.1 * float(np.mean(w.z[0, :101])), rel=1e-12)
    # θ = 0 is exact (mic 1 loudest, mic 4 quietest); μ_θ is the mean direction of 101 draws with
    # sd 0.1 each: |μ_θ| ≲ 5·0.1/√101 = 0.05
    assert abs(th_true) < 1e-15 and abs(mu_th) < 0.05
    assert (e["pmx"], e["pmy"]) == (0.0, 0.0)
    assert (e["vdx"], e["vdy"]) == pytest.approx(
        (0.2 * math.cos(mu_th), 0.2 * math.sin(mu_th)), rel=1e-14, abs=1e-15
    )


def test_later_end_outside_areas_decays_v_bar():
    w = World([(0.0, 0.0)], [(-10.0, 10.0)])
    w.e[0]["ends"] = 3.0
    w.e[0]["vbx"], w.e[0]["vby"] = 0.3, -0.4
    w.add_area(0, 1.0, 0.0, 5.0, 5.0, 3.1)  # not containing the agent (distance 7.07)
    w.run_until(lambda: w.e[0]["mode"] == MOVEMENT)
    e = w.e[0]
    mu_s, mu_th = e["mu_s"], math.atan2(e["my"], e["mx"])
    s_true, th_true = true_measurement(0.0, 0.0, [(-10.0, 10.0)])
    assert mu_s == pytest.approx(s_true, rel=1e-12)  # noise-free
    assert mu_th == pytest.approx(th_true, abs=1e-12)
    assert abs(mu_th - 3 * math.pi / 4) <= math.pi / 6  # toward the source, quantised
    expect = (0.9 * 0.3 + mu_s * math.cos(mu_th), 0.9 * -0.4 + mu_s * math.sin(mu_th))
    assert (e["vbx"], e["vby"]) == pytest.approx(expect, rel=1e-14, abs=1e-15)
    assert w.epos[0] == 0 and e["ends"] == 4


def escape_run(area_centre, escape_index, start=(0.0, 0.0)):
    """An explorer that ends listening inside an explored area (not its first end), then moves."""
    w = World([start], [(25.0, 0.0)], escapes=(escape_index, 1, 2))
    w.e[0]["ends"] = 1.0
    w.e[0]["vbx"], w.e[0]["vby"] = 0.3, 0.1
    w.add_area(0, 9.0, 0.0, area_centre[0], area_centre[1], 3.1)
    w.run_until(lambda: w.e[0]["mode"] == MOVEMENT)
    return w


@pytest.mark.parametrize("escape_index", [0, 3, 5, 7])
def test_escape_inside_area(escape_index):
    w = escape_run((1.0, 0.5), escape_index)
    e = w.e[0]
    assert e["mu_s"] > 0.1 and e["detections"] == 0  # no detection here
    r = 3.1
    ang = escape_index * math.pi / 4
    assert (e["vbx"], e["vby"]) == pytest.approx(
        (1.1 * r * math.cos(ang), 1.1 * r * math.sin(ang)), rel=1e-14, abs=1e-14
    )
    vb = math.hypot(e["vbx"], e["vby"])
    assert vb == pytest.approx(1.1 * r, rel=1e-14) and vb > r  # the norm exceeds the radius
    assert w.epos[0] == 1  # one escape direction drawn
    assert math.atan2(e["vdy"], e["vdx"]) == pytest.approx(
        math.atan2(math.sin(ang), math.cos(ang)), abs=1e-12
    )
    # move: listening resumes only once ‖p − p_meas‖ ≥ γ‖v̄‖ (γ = 1 s), checked once per tick
    pm = np.array([e["pmx"], e["pmy"]])
    gamma = w.s.multi.gamma
    travelled = []
    while True:
        travelled.append(float(np.linalg.norm(w.pos[0] - pm)))  # the state this tick sees
        w.tick()
        if w.e[0]["just"] == TO_LISTENING:
            break
        assert w.e[0]["mode"] == MOVEMENT
        assert travelled[-1] < gamma * vb
    assert travelled[-1] >= gamma * vb
    # the agent moves ≤ (c + overshoot) per second, and the PD's overshoot from rest is 7 % of c
    # (|min ė| = 0.0697 c, see test_control): the switch comes within one 10 ms tick of the distance
    assert travelled[-1] - gamma * vb <= 1.07 * 0.2 * 0.01 + 1e-9
    # straight along θ_rd: the PD reference starts at p and moves along θ_rd, so no lateral error
    d = w.pos[0] - pm
    assert abs(d[0] * math.sin(ang) - d[1] * math.cos(ang)) < 1e-9
    assert w.e[0]["mode"] == LISTENING and w.e[0]["switches"] == 2


def test_escape_from_the_centre_leaves_the_area():
    # from the area's centre, travelling γ‖v̄‖ = 1.1 r in any direction ends outside the area
    w = escape_run((0.0, 0.0), 6)
    w.run_until(lambda: w.e[0]["just"] == TO_LISTENING)
    assert np.linalg.norm(w.pos[0]) > 3.1
    assert containing_area(w.areas[0], w.counts[0], w.pos[0, 0], w.pos[0, 1], 1.2)[0] == -1


def test_escape_does_not_always_leave_the_area():
    # The paper says the escape "ensures that the agent exits the already visited area". It does
    # not when θ_rd points back across the area: from (0, 0) inside the area centred at (−2, 0),
    # an escape along π (index 4) travels 1.1·3.1 = 3.41 m to (−3.41, 0), 1.41 m from the centre.
    w = escape_run((-2.0, 0.0), 4)
    w.run_until(lambda: w.e[0]["just"] == TO_LISTENING)
    dist = float(np.linalg.norm(w.pos[0] - np.array([-2.0, 0.0])))
    # at the switch it has travelled γ‖v̄‖ plus at most one tick at ≤ 1.07 c, and the state seen
    # here is after the switch tick's physics: at most one more tick of travel
    step = 1.07 * 0.2 * 0.01
    assert 3.41 - 2.0 <= dist <= 3.41 - 2.0 + 2 * step + 1e-9
    assert dist < 3.1
    # so the next listening end escapes again (a second escape direction is drawn)
    w.run_until(lambda: w.e[0]["mode"] == MOVEMENT)
    assert w.epos[0] == 2
    assert math.hypot(w.e[0]["vbx"], w.e[0]["vby"]) == pytest.approx(1.1 * 3.1, rel=1e-14)


def test_detection_creates_then_grows_an_area():
    # agent at (0.3, 0.2), source at the origin: every mic is within 1 m, so s = 0 ≤ 0.1
    w = World([(0.3, 0.2)], [(0.0, 0.0)], escapes=(2,))
    w.run_until(lambda: w.e[0]["mode"] == MOVEMENT)
    e = w.e[0]
    assert e["mu_s"] == 0.0 and e["detections"] == 1
    assert e["event"] == EVENT_NEW and e["event_row"] == 0
    assert (e["detx"], e["dety"]) == (0.3, 0.2)
    assert w.counts[0].tolist() == [1, 0]
    assert w.areas[0, 0].tolist() == [0.0, 0.0, 0.3, 0.2, 3.1, 0.0]  # creator 0, seq 0, r_0
    assert (e["vbx"], e["vby"]) == (0.0, 0.0)  # first end: v̄ = μ_s (…) = 0
    # ‖v̄‖ = 0: the next tick switches back to listening at once; the next end detects again
    w.tick()
    assert w.e[0]["just"] == TO_LISTENING and w.e[0]["event"] == EVENT_NONE
    seen = []  # the position each tick sees (the detection uses it)
    while w.e[0]["mode"] != MOVEMENT:
        seen.append(w.pos[0].copy())
        w.tick()
    p_second = seen[-1]
    e = w.e[0]
    assert e["detections"] == 2 and e["event"] == EVENT_GROWTH and e["event_row"] == 0
    assert w.counts[0].tolist() == [1, 1]
    assert area_growths(w.areas[0, 0]) == 1.0
    g = w.growths[0, 0].tolist()
    assert g[:4] == [0.0, 0.0, 0.0, 1.0]  # area (0, 0), detector 0, its seq 1
    assert g[4:] == p_second.tolist() == [e["detx"], e["dety"]] == [e["pmx"], e["pmy"]]
    assert np.linalg.norm(p_second - (0.3, 0.2)) < 0.01  # it barely moved (one 10 ms tick)
    replica = Replica(32)
    replica.areas[:], replica.growths[:], replica.counts[:] = (
        w.areas[0],
        w.growths[0],
        w.counts[0],
    )
    [[cx, cy, rad]] = replica.circles(1.2)
    assert (cx, cy) == (0.3, 0.2) and rad == pytest.approx(3.1 * 1.2, rel=1e-15)
    # the inside-area test comes after the growth: the escape uses the grown radius
    assert math.hypot(e["vbx"], e["vby"]) == pytest.approx(1.1 * 3.1 * 1.2, rel=1e-14)
    assert math.atan2(e["vby"], e["vbx"]) == pytest.approx(2 * math.pi / 4, abs=1e-12)


@pytest.mark.parametrize("z_value,detect", [(0.99, True), (1.01, False)])
def test_detection_threshold(z_value, detect):
    # s = 0 inside the clamp; s̃ = 0 + σ z with σ = 0.1 and constant z: μ_s = 0.1 z
    w = World([(0.3, 0.2)], [(0.0, 0.0)])
    w.z[0, :] = z_value
    w.run_until(lambda: w.e[0]["mode"] == MOVEMENT)
    assert w.e[0]["mu_s"] == pytest.approx(0.1 * z_value, rel=1e-12)
    assert (w.e[0]["detections"] == 1) == detect
    assert (w.counts[0, 0] == 1) == detect


def test_detection_by_another_agent_grows_the_shared_area():
    # agent 1's replica holds agent 0's area (as broadcast); agent 1 detects inside it: a growth
    # event for area (0, 0), which merged back into agent 0's replica grows it there too
    s = Scenario(kind=MULTI, multi=MultiSource(n_agents=2))
    w = World([(40.0, 40.0), (0.5, -0.3)], [(0.0, 0.0)], scenario=s, escapes=(1,))
    w.add_area(0, 0.0, 0.0, 0.2, 0.1, 3.1)
    w.add_area(1, 0.0, 0.0, 0.2, 0.1, 3.1)
    w.run_until(lambda: w.e[1]["mode"] == MOVEMENT)
    assert w.e[1]["event"] == EVENT_GROWTH and w.counts[1].tolist() == [1, 1]
    row = int(w.e[1]["event_row"])
    apply_growth(w.areas[0], w.growths[0], w.counts[0], *w.growths[1, row])
    for a in (0, 1):
        assert area_radius(
            w.areas[a, 0, 4], int(area_growths(w.areas[a, 0])), 1.2
        ) == pytest.approx(3.72, rel=1e-14)


# --------------------------------------------------------------------------------------------
# the map while moving (multi.avoid_explored): an extension beyond the paper, off by default
# --------------------------------------------------------------------------------------------


def crossing(avoid: bool, creator: float):
    """Explorer 0 moving east from (−8, 0) with v̄ = (8, 0) (it would listen next at x ≈ 0),
    straight at an area of ``creator`` centred at the origin (r_0 3.1); the world as it is
    when it starts listening, and the x positions it passed."""
    s = Scenario(kind=MULTI, multi=MultiSource(n_agents=1, avoid_explored=avoid))
    w = World([(-8.0, 0.0)], [(25.0, 25.0)], scenario=s)
    x = w.e[0]
    x["mode"], x["ends"] = MOVEMENT, 1.0
    x["pmx"], x["pmy"], x["pdx"], x["pdy"] = -8.0, 0.0, -8.0, 0.0
    x["vbx"], x["vby"], x["vdx"], x["vdy"] = 8.0, 0.0, 0.2, 0.0
    w.vel[0] = (0.2, 0.0)
    w.add_area(0, creator, 0.0, 0.0, 0.0, 3.1)
    xs = []

    def listening():
        xs.append(w.pos[0, 0])
        return w.e[0]["mode"] == LISTENING

    w.run_until(listening, max_ticks=20000)
    return w, np.array(xs)


def test_the_paper_rule_drives_through_an_explored_area():
    w, xs = crossing(avoid=False, creator=1.0)
    assert math.hypot(*w.pos[0]) < 0.5  # it listens at the area's centre


def test_avoid_explored_turns_out_of_an_area_another_explorer_made():
    w, xs = crossing(avoid=True, creator=1.0)
    x = w.e[0]
    # it turned where it entered (one tick of 0.2 m/s and the PD's lag deep at most) and went
    # back out along the ray from the centre, at the paper's escape speed k_r' r: it listens
    # only outside, k_r' r = 3.41 m from where it turned
    assert xs.max() < -3.1 + 0.3
    assert math.hypot(*w.pos[0]) > 3.1
    assert (x["vbx"], x["vby"]) == pytest.approx((-1.1 * 3.1, 0.0), abs=1e-9)
    assert x["pmx"] == pytest.approx(-3.1, abs=0.3) and x["switches"] == 1


def test_avoid_explored_leaves_the_explorers_own_areas_to_the_paper_rule():
    _w, xs_own = crossing(avoid=True, creator=0.0)
    _w, xs_paper = crossing(avoid=False, creator=0.0)
    assert np.array_equal(xs_own, xs_paper)


def test_avoid_explored_is_off_by_default_and_out_of_the_fingerprint():
    s = Scenario()
    assert s.multi.avoid_explored is False and kernel_params(s)["avoid"][0] == 0.0
    assert "avoid_explored" not in s.to_dict()["multi"]
    on = s.replace(multi__avoid_explored=True)
    assert on.to_dict()["multi"]["avoid_explored"] is True
    assert on.fingerprint() != s.fingerprint() and kernel_params(on)["avoid"][0] == 1.0
    assert Scenario.from_dict(on.to_dict()) == on


def test_the_batch_engine_refuses_avoid_explored():
    """The batch engine's loop spells out explorer_tick's body for the paper's rule (a compiled
    call with the bundles costs numba a reference count per array); the extension runs on the
    node engine only, and the batch engine says so instead of running something else."""
    from soundseek.runtime.engines import batch

    s = Scenario(seed=1).replace(multi__avoid_explored=True, multi__duration=1.0)
    with pytest.raises(ValueError, match="avoid_explored use the node engine"):
        batch.run_multi(s)

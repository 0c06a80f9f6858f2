"""Tests for soundseek.model.measurement and soundseek.model.acoustics: noise samplers, angles, and what the agents compute.

Covers NoiseStream's moments for both DoA samplers (mean resultant length against theory, seeded,
bounds from the CLT), that von Mises and wrapped normal differ at k = 1 and agree at k = 100, that a
stream read through a Window yields one sequence however it is consumed, wrap_angle's range (−π, π],
the formation's (s, θ) on known geometry (θ toward the source within a bound derived from a Taylor
expansion with Lagrange remainder, s by hand), a single agent's (s, θ) from its six mics (θ within
±π/6, s by hand), and the acoustics: the 1 m clamp and the incoherent sum.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.special as sp
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import ks_2samp

from soundseek.model.acoustics import N_MICS, agent_mics, intensity_at, mic_intensities, mic_offsets
from soundseek.model.measurement import (
    EscapeStream,
    NoiseStream,
    Window,
    agent_measurement,
    formation_measurement,
    mean_intensity,
    noisy,
    wrap_angle,
)

W0 = 1e8
NEAR = W0 / (4.0 * math.pi)
SQUARE = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0]])


def noise(seedseq, sampler: str, k_theta: float) -> Window:
    return Window([NoiseStream(seedseq, sampler, k_theta)], z=np.float64, eps=np.float64)


def draw(w: Window, n: int) -> list:
    """The next n samples of each column of the window's row, refilled at most a block at a time."""
    out = [[] for _ in w.columns]
    while n > 0:
        k = min(n, w.block)
        w.refill(k)
        p = w.pos[0]
        for got, col in zip(out, w.columns):
            got.append(col[0, p : p + k].copy())
        w.pos[0] += k
        n -= k
    return [np.concatenate(got) for got in out]


def rho(sampler, k):
    return math.exp(-0.5 / k) if sampler == "wrapped-normal" else float(sp.i1(k) / sp.i0(k))


def rho2(sampler, k):
    return math.exp(-2.0 / k) if sampler == "wrapped-normal" else float(sp.iv(2, k) / sp.i0(k))


# --------------------------------------------------------------------------------------------
# noise samplers
# --------------------------------------------------------------------------------------------

N_SAMPLES = 100_000


@pytest.mark.parametrize("sampler", ["wrapped-normal", "von-mises"])
@pytest.mark.parametrize("k", [1.0, 10.0, 100.0])
def test_sampler_moments(sampler, k):
    # CLT: a sample mean of N iid values with variance v is within 5 √(v/N) of its expectation
    # (a 5-sigma bound; the streams are seeded, so the outcome is fixed).
    z, eps = draw(noise(np.random.SeedSequence(31, spawn_key=(int(k),)), sampler, k), N_SAMPLES)
    n = N_SAMPLES
    # step noise z ~ N(0, 1): Var z = 1, Var z² = 2
    assert abs(z.mean()) <= 5 * math.sqrt(1.0 / n)
    assert abs(np.mean(z * z) - 1.0) <= 5 * math.sqrt(2.0 / n)
    # DoA noise: in (−π, π], E cos ε = ρ(k), E sin ε = 0 (symmetric);
    # Var cos ε = (1 + E cos 2ε)/2 − ρ², Var sin ε = E sin²ε = (1 − E cos 2ε)/2
    if sampler == "von-mises":  # the wrapped normal's ε is wrapped later, by noisy()
        assert np.all(np.abs(eps) <= math.pi)
    r, r2 = rho(sampler, k), rho2(sampler, k)
    var_cos = (1 + r2) / 2 - r * r
    var_sin = (1 - r2) / 2
    assert abs(np.mean(np.cos(eps)) - r) <= 5 * math.sqrt(var_cos / n)
    assert abs(np.mean(np.sin(eps))) <= 5 * math.sqrt(var_sin / n)
    assert abs(np.mean(np.cos(2 * eps)) - r2) <= 5 * math.sqrt((1 - r2 * r2) / n)
    if sampler == "wrapped-normal":
        # before wrapping, ε ~ N(0, 1/k): Var ε² = 2/k²
        assert abs(np.mean(eps * eps) - 1.0 / k) <= 5 * math.sqrt(2.0 / k**2 / n)


def test_von_mises_and_wrapped_normal_differ_at_small_k():
    # k = 1: ρ_vM = I1/I0 = 0.446, ρ_WN = e^{-1/2} = 0.607. The sample means are within
    # 5 √(Var cos/N) ≤ 0.01 of their own ρ, so they are > 0.14 apart.
    n = N_SAMPLES
    _, e_vm = draw(noise(np.random.SeedSequence(5), "von-mises", 1.0), n)
    _, e_wn = draw(noise(np.random.SeedSequence(5), "wrapped-normal", 1.0), n)
    assert rho("wrapped-normal", 1.0) - rho("von-mises", 1.0) > 0.15
    assert np.mean(np.cos(e_wn)) - np.mean(np.cos(e_vm)) > 0.14
    # and as distributions (on the circle: wrap the normal first). KS two-sample: with
    # probability ≥ 1 − α the statistic is within c(α)√(2/N) of the true sup-distance of the
    # CDFs, c(α) = √(−ln(α/2)/2); the true distance at k = 1 is 0.052 ≫ 2 c(1e-6)√(2/N) = 0.024.
    wn = np.array([wrap_angle(x) for x in e_wn])
    crit = math.sqrt(-math.log(0.5e-6) / 2.0) * math.sqrt(2.0 / n)
    assert ks_2samp(e_vm, wn).statistic > crit


def test_von_mises_and_wrapped_normal_agree_at_large_k():
    # k = 100: ρ_vM = 0.994987, ρ_WN = 0.995012 (they differ by 2.5e-5, O(1/k³)); the true
    # sup-distance of the CDFs is 4.4e-4. Sample means differ by at most the theory gap plus
    # 5·√2·√(Var cos/N) and the KS statistic stays below 4.4e-4 + c(1e-6)√(2/N).
    n = N_SAMPLES
    _, e_vm = draw(noise(np.random.SeedSequence(6), "von-mises", 100.0), n)
    _, e_wn = draw(noise(np.random.SeedSequence(6), "wrapped-normal", 100.0), n)
    gap = abs(rho("wrapped-normal", 100.0) - rho("von-mises", 100.0))
    assert gap < 1e-4
    var_cos = (1 + rho2("von-mises", 100.0)) / 2 - rho("von-mises", 100.0) ** 2
    assert abs(np.mean(np.cos(e_wn)) - np.mean(np.cos(e_vm))) <= gap + 5 * math.sqrt(
        2 * var_cos / n
    )
    crit = math.sqrt(-math.log(0.5e-6) / 2.0) * math.sqrt(2.0 / n)
    assert ks_2samp(e_vm, e_wn).statistic < 4.4e-4 + crit


def test_unknown_sampler_rejected():
    with pytest.raises(ValueError, match="sampler"):
        NoiseStream(np.random.SeedSequence(0), "gaussian", 1.0)


@settings(max_examples=25, deadline=None, derandomize=True, database=None)
@given(
    ops=st.lists(
        st.tuples(st.sampled_from(["ensure", "skip"]), st.integers(1, 6000)),
        min_size=1,
        max_size=12,
    ),
    sampler=st.sampled_from(["wrapped-normal", "von-mises"]),
)
def test_stream_sequence_independent_of_consumption(ops, sampler):
    total = sum(n for _op, n in ops)
    ref = noise(np.random.SeedSequence(77), sampler, 3.0)
    z_ref, e_ref = draw(ref, total)
    s = noise(np.random.SeedSequence(77), sampler, 3.0)
    idx = 0
    for op, n in ops:
        assert s.consumed() == idx
        if op == "skip":
            s.skip(n)
        else:
            z, e = draw(s, n)
            assert np.array_equal(z, z_ref[idx : idx + n])
            assert np.array_equal(e, e_ref[idx : idx + n])
        idx += n
    assert s.consumed() == total
    # whatever was skipped, the next samples are the next ones of the reference
    z_next, e_next = draw(s, 5)
    z_more, e_more = draw(ref, 5)
    assert np.array_equal(z_next, z_more) and np.array_equal(e_next, e_more)


def test_stream_blocks_and_seeds():
    a = noise(np.random.SeedSequence(1), "wrapped-normal", 10.0)
    b = noise(np.random.SeedSequence(2), "wrapped-normal", 10.0)
    za, _ = draw(a, 100)
    zb, _ = draw(b, 100)
    assert not np.array_equal(za, zb)
    # z and ε come from independent generators: uncorrelated (|r| ≤ 5/√N)
    z, e = draw(noise(np.random.SeedSequence(3), "wrapped-normal", 1.0), N_SAMPLES)
    assert abs(np.corrcoef(z, e)[0, 1]) <= 5 / math.sqrt(N_SAMPLES)


def test_escape_stream_values():
    [v] = draw(Window([EscapeStream(np.random.SeedSequence(4))], values=np.int64), 5000)
    assert v.dtype == np.int64 and v.min() == 0 and v.max() == 7
    # uniform over 8: each count is Binomial(5000, 1/8): mean 625, sd 23.4; 5 sd bound
    counts = np.bincount(v, minlength=8)
    assert np.all(np.abs(counts - 625) <= 5 * math.sqrt(5000 / 8 * 7 / 8))


# --------------------------------------------------------------------------------------------
# angles and the noise model
# --------------------------------------------------------------------------------------------


@settings(max_examples=300, deadline=None, derandomize=True, database=None)
@given(a=st.floats(-1e4, 1e4))
def test_wrap_angle_range_and_congruence(a):
    r = wrap_angle(a)
    assert -math.pi < r <= math.pi
    k = (a - r) / (2 * math.pi)
    assert abs(k - round(k)) <= 1e-12 * max(1.0, abs(a))


def test_wrap_angle_edges():
    assert wrap_angle(math.pi) == math.pi
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle(0.0) == 0.0
    assert wrap_angle(1.0) == 1.0
    assert wrap_angle(-1.0) == -1.0
    assert wrap_angle(2 * math.pi + 0.5) == pytest.approx(0.5, abs=1e-15)
    assert wrap_angle(-2 * math.pi - 0.5) == pytest.approx(-0.5, abs=1e-15)
    assert abs(wrap_angle(2 * math.pi)) < 1e-15


def test_noisy_applies_noise_and_wraps():
    s, th = noisy(5.0, 3.0, 2.0, 0.5, 0.1)
    assert s == pytest.approx(5.2, rel=1e-15)
    assert th == pytest.approx(3.5 - 2 * math.pi, abs=1e-15)
    s, th = noisy(5.0, -1.0, -1.0, -0.25, 0.3)
    assert s == pytest.approx(4.7, rel=1e-15) and th == pytest.approx(-1.25, abs=1e-15)


# --------------------------------------------------------------------------------------------
# acoustics
# --------------------------------------------------------------------------------------------


def test_intensity_clamp_inside_one_metre():
    src = np.array([[2.0, -3.0]])
    for d in (0.0, 0.3, 0.999, 1.0):
        assert intensity_at(2.0 + d, -3.0, src, W0) == NEAR
    assert intensity_at(2.0 + 0.6, -3.0 - 0.8, src, W0) == pytest.approx(NEAR, rel=1e-15)
    assert intensity_at(4.0, -3.0, src, W0) == pytest.approx(NEAR / 4.0, rel=1e-15)
    assert intensity_at(2.0, 7.0, src, W0) == pytest.approx(NEAR / 100.0, rel=1e-15)
    d = 1.0 + 1e-9
    assert intensity_at(2.0 + d, -3.0, src, W0) == pytest.approx(NEAR / d**2, rel=1e-14)
    assert intensity_at(2.0 + d, -3.0, src, W0) < NEAR  # continuous, decreasing beyond 1 m


def test_intensity_incoherent_sum():
    srcs = np.array([[0.0, 0.0], [10.0, 0.0], [3.0, 4.0]])
    x, y = 3.0, 0.0
    expect = NEAR / 9.0 + NEAR / 49.0 + NEAR / 16.0
    assert intensity_at(x, y, srcs, W0) == pytest.approx(expect, rel=1e-14)
    each = sum(intensity_at(x, y, srcs[j : j + 1], W0) for j in range(3))
    assert intensity_at(x, y, srcs, W0) == pytest.approx(each, rel=1e-14)
    # one source on top of the point: its part clamps at W0/(4π)
    assert intensity_at(3.0, 4.0, srcs, W0) == pytest.approx(
        NEAR + NEAR / 25 + NEAR / (49 + 16), rel=1e-14
    )
    assert intensity_at(x, y, np.zeros((0, 2)), W0) == 0.0


def test_mic_offsets_geometry():
    off = mic_offsets(0.0463)
    assert off.shape == (N_MICS, 2) == (6, 2)
    for h in range(6):  # mic h+1 at angle h·π/3 (paper eq. 2)
        assert off[h, 0] == pytest.approx(0.0463 * math.cos(h * math.pi / 3), abs=1e-15)
        assert off[h, 1] == pytest.approx(0.0463 * math.sin(h * math.pi / 3), abs=1e-15)


def test_mic_intensities_match_point_intensities():
    off = mic_offsets(0.05)
    srcs = np.array([[5.0, 2.0], [-7.0, 1.0]])
    pos = np.array([[0.0, 0.0], [4.5, 2.2], [-3.0, -3.0]])
    out = np.empty((3, 6))
    mic_intensities(pos, off, srcs, W0, out)
    one = np.empty(6)
    for i in range(3):
        agent_mics(pos[i, 0], pos[i, 1], off, srcs, W0, one)
        for h in range(6):
            x, y = pos[i] + off[h]
            d1 = math.hypot(x - 5.0, y - 2.0)
            d2 = math.hypot(x + 7.0, y - 1.0)
            expect = (NEAR if d1 <= 1 else NEAR / d1**2) + (NEAR if d2 <= 1 else NEAR / d2**2)
            assert out[i, h] == pytest.approx(expect, rel=1e-13)
            assert one[h] == out[i, h]
    # agent 1 is within 1 m of source 0 with every mic: source 0 contributes the clamp to all six
    rest = np.array(
        [intensity_at(pos[1, 0] + off[h, 0], pos[1, 1] + off[h, 1], srcs[1:], W0) for h in range(6)]
    )
    assert np.allclose(out[1], NEAR + rest, rtol=1e-14, atol=0)
    assert mean_intensity(out[2]) == pytest.approx(float(np.mean(out[2])), rel=1e-15)


# --------------------------------------------------------------------------------------------
# formation measurement (scenario 1)
# --------------------------------------------------------------------------------------------


def point_intensities(pos, src):
    return np.array([intensity_at(p[0], p[1], src, W0) for p in pos])


def formation_doa_bound(dist):
    """Bound on the angle between θ and the direction centroid→source for the square of side 2.

    With f = C/|p − q|², Taylor about p1 with Lagrange remainder along the sides p1p2, p1p4
    (length h = 2): I1 − Ij = ∇f(p1)·(p1 − pj) − ½ hᵀH(ξ)h. The bearings b21, b41 are orthonormal,
    so ν = 2∇f(p1) + r with |r| ≤ √2·½·h²·max‖H‖ and ‖H‖ ≤ 6C/ρ⁴ (eigenvalues of the Hessian of
    r⁻² are 6/r⁴ and −2/r⁴), ρ ≥ D − √2 the distance from the sides to the source; |∇f(p1)| =
    2C/|p1 − q|³ ≥ 2C/(D + √2)³. Thus sin∠(ν, ∇f(p1)) ≤ 3√2 (D + √2)³/(D − √2)⁴, and ∇f(p1)
    points from p1 (at √2 from the centroid) to q: another asin(√2/D).
    """
    r2 = math.sqrt(2.0)
    rel = 3 * r2 * (dist + r2) ** 3 / (dist - r2) ** 4
    return math.asin(min(1.0, rel)) + math.asin(r2 / dist)


@pytest.mark.parametrize("dist", [30.0, 50.0, 200.0, 1000.0])
@pytest.mark.parametrize(
    "phi", [0.0, 0.4, math.pi / 4, 1.9, math.pi, -2.6, -math.pi / 2, math.atan2(40, 30)]
)
def test_formation_doa_points_to_source(dist, phi):
    src = np.array([[dist * math.cos(phi), dist * math.sin(phi)]])
    s, th = formation_measurement(point_intensities(SQUARE, src), SQUARE, 1e6)
    bound = formation_doa_bound(dist)
    assert bound < 0.25
    assert abs(wrap_angle(th - phi)) <= bound


def test_formation_doa_far_along_x():
    # source far along +x: θ ≈ 0 (bound 4.3e-4 rad at 10 km), and along +y: θ ≈ π/2
    src = np.array([[1e4, 0.0]])
    _, th = formation_measurement(point_intensities(SQUARE, src), SQUARE, 1e6)
    assert abs(th) <= formation_doa_bound(1e4)
    src = np.array([[0.0, 1e4]])
    _, th = formation_measurement(point_intensities(SQUARE, src), SQUARE, 1e6)
    assert abs(th - math.pi / 2) <= formation_doa_bound(1e4)


def test_formation_doa_uses_current_positions():
    # a rotated square (by 90°: agent 1 at (−1, 1), …): the bearings are the current ones, so θ
    # still points at the source
    rot = np.array([[-1.0, 1.0], [1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]])
    src = np.array([[300.0, -400.0]])
    _, th = formation_measurement(point_intensities(rot, src), rot, 1e6)
    assert abs(wrap_angle(th - math.atan2(-400, 300))) <= formation_doa_bound(500.0)


def test_formation_step_by_hand():
    # paper geometry: target (30, 40). d1² = 29² + 39² = 2362, d3² = 31² + 41² = 2642,
    # d2² = 29² + 41² = 2522, d4² = 31² + 39² = 2482. 1/I = 4π d²/W0, so
    # s = α·4π/W0·max(|d1² − d3²|, |d2² − d4²|) = 1e6·4π/1e8·max(280, 40) = 11.2 π
    src = np.array([[30.0, 40.0]])
    s, th = formation_measurement(point_intensities(SQUARE, src), SQUARE, 1e6)
    assert s == pytest.approx(11.2 * math.pi, rel=1e-12)
    # and the other diagonal wins when the target lies along (1, −1)
    src = np.array([[40.0, -30.0]])
    s, _ = formation_measurement(point_intensities(SQUARE, src), SQUARE, 2.0)
    d2 = [(40 - x) ** 2 + (-30 - y) ** 2 for x, y in SQUARE]
    assert s == pytest.approx(
        2.0 * 4 * math.pi / W0 * max(abs(d2[0] - d2[2]), abs(d2[1] - d2[3])), rel=1e-12
    )
    assert abs(d2[1] - d2[3]) > abs(d2[0] - d2[2])
    # symmetric intensities give s = 0
    s, _ = formation_measurement(np.full(4, 3.0), SQUARE, 1e6)
    assert s == 0.0


def test_formation_measurement_on_arbitrary_intensities():
    # ν = ΔI21 b21 + ΔI41 b41, ΔI_ij = I_j − I_i, b_ij = (p_j − p_i)/|…|
    pos = np.array([[2.0, 1.0], [2.0, -3.0], [-1.0, -2.0], [-1.0, 1.0]])
    intens = np.array([5.0, 2.0, 1.0, 4.0])
    s, th = formation_measurement(intens, pos, 10.0)
    nu = (5 - 2) * np.array([0.0, 1.0]) + (5 - 4) * np.array([1.0, 0.0])
    assert th == pytest.approx(math.atan2(nu[1], nu[0]), abs=1e-15)
    assert s == pytest.approx(10.0 * max(abs(1 / 5 - 1 / 1), abs(1 / 2 - 1 / 4)), rel=1e-15)


# --------------------------------------------------------------------------------------------
# single-agent measurement (scenario 2)
# --------------------------------------------------------------------------------------------

BETA = 4.0 * math.sqrt(1e13)
R_MIC = 0.0463


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(phi=st.floats(-math.pi, math.pi), dist=st.floats(1.2, 500.0))
def test_agent_doa_within_sector(phi, dist):
    # d_h² = D² + r² − 2Dr cos(a_h − φ): the loudest mic is the one whose angle a_h is nearest φ
    # (|a_max − φ| ≤ π/6) and the quietest the one nearest φ + π, which is the opposite mic; so
    # ν = p(I_max) − p(I_min) is a multiple of π/3 within π/6 of φ (ν is a difference of two mic
    # offsets: its direction is always a multiple of π/6).
    off = mic_offsets(R_MIC)
    px, py = 3.0, -2.0
    src = np.array([[px + dist * math.cos(phi), py + dist * math.sin(phi)]])
    mics = np.empty(6)
    agent_mics(px, py, off, src, W0, mics)
    s, th = agent_measurement(mics, off, BETA)
    q = th / (math.pi / 6)
    assert abs(q - round(q)) < 1e-9
    assert abs(wrap_angle(th - phi)) <= math.pi / 6 + 1e-6
    # s = β(1/I_min − 1/I_max) = β·4π/W0·(d_min² − d_max²), d² from the mic geometry by hand
    d2 = [
        (px + R_MIC * math.cos(h * math.pi / 3) - src[0, 0]) ** 2
        + (py + R_MIC * math.sin(h * math.pi / 3) - src[0, 1]) ** 2
        for h in range(6)
    ]
    if min(d2) > 1.0:
        assert s == pytest.approx(BETA * 4 * math.pi / W0 * (max(d2) - min(d2)), rel=1e-6)
        assert s > 0


def test_agent_step_by_hand_on_axis():
    # source on the +x axis at distance D: mic 1 (angle 0) is loudest, mic 4 (angle π) quietest;
    # d_min² and d_max²: (D + r)² − (D − r)² = 4Dr, so s = β·4π/W0·4Dr and θ = 0.
    off = mic_offsets(R_MIC)
    mics = np.empty(6)
    for dist in (2.0, 10.0, 37.5):
        agent_mics(0.0, 0.0, off, np.array([[dist, 0.0]]), W0, mics)
        s, th = agent_measurement(mics, off, BETA)
        assert abs(th) < 1e-15  # sin(π) ≠ 0 in floating point: mic 4 is off by 1e-16 r
        assert s == pytest.approx(BETA * 4 * math.pi / W0 * 4 * dist * R_MIC, rel=1e-9)
    # and on the −y axis, θ = −π/2 ± π/6: the loudest mic is 5 or 6 (angles 4π/3, 5π/3)
    agent_mics(0.0, 0.0, off, np.array([[0.0, -20.0]]), W0, mics)
    _, th = agent_measurement(mics, off, BETA)
    assert abs(wrap_angle(th + math.pi / 2)) <= math.pi / 6 + 1e-12


def test_agent_measurement_inside_clamp():
    # every mic within 1 m of the source hears W0/(4π): I_min = I_max, so s = 0 (a detection)
    off = mic_offsets(R_MIC)
    mics = np.empty(6)
    agent_mics(0.3, 0.2, off, np.array([[0.0, 0.0]]), W0, mics)
    assert np.all(mics == NEAR)
    s, th = agent_measurement(mics, off, BETA)
    assert s == 0.0 and th == 0.0


def test_agent_measurement_arbitrary_readings():
    off = mic_offsets(1.0)
    mics = np.array([3.0, 9.0, 4.0, 2.0, 1.0, 5.0])  # max: mic 2 (π/3), min: mic 5 (4π/3)
    s, th = agent_measurement(mics, off, 2.0)
    assert s == pytest.approx(2.0 * (1 / 1.0 - 1 / 9.0), rel=1e-15)
    nu = off[1] - off[4]
    assert th == pytest.approx(math.atan2(nu[1], nu[0]), abs=1e-15)
    assert th == pytest.approx(math.pi / 3, abs=1e-12)


@pytest.mark.parametrize("dist", [0.97, 1.0, 1.01])
def test_agent_doa_within_sector_near_the_clamp(dist):
    off = mic_offsets(R_MIC)
    mics = np.empty(6)
    for phi in np.linspace(-math.pi, math.pi, 361):
        agent_mics(
            0.0, 0.0, off, np.array([[dist * math.cos(phi), dist * math.sin(phi)]]), W0, mics
        )
        s, th = agent_measurement(mics, off, BETA)
        if s > 0:  # not every mic clamped: a DoA is meant
            assert abs(wrap_angle(th - phi)) <= math.pi / 6 + 1e-9, (phi, th)

"""Tests for soundseek.model.estimation: the recursive Bayesian estimators of a listening phase.

Covers the step-length Gaussian product (1/P_n = n/σ_d² after a reset, μ_s = the sample mean, i.e.
SPEC.md's corrected eq. step_mean and not the paper's typo'd one), the DoA von Mises product
(m = k_θ Σ (cos θ̃, sin θ̃), K = |m|, μ_θ = atan2 m), the object API against the plain kernels
and the state-array kernels, the listening→movement thresholds, and how many samples a listening
phase lasts (σ_d²/P_thresh for the step estimator; about 1/(K_thresh k_θ E[cos ε]) for the DoA
estimator, checked on seeded NoiseStreams with bounds derived from the variance of the sum).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.special as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from soundseek.model.estimation import (
    ESTIMATE,
    DoaEstimator,
    StepEstimator,
    concentration,
    doa_mean,
    doa_update,
    done_condition,
    listening_done,
    rbe_update,
    reset,
    step_update,
)
from soundseek.model.measurement import NoiseStream, Window, noisy, wrap_angle

EPS = np.finfo(float).eps


#: a state record that carries the estimate among other fields (as an explorer's does)
ROW = np.dtype([("a", np.float64), ("b", np.float64)] + ESTIMATE.descr + [("c", np.float64)])


def estimate(mu_s, P, mx, my):
    """An estimator state record (a view into a one-element array)."""
    return np.array([(mu_s, P, mx, my)], dtype=ESTIMATE)[0]


def fresh_state():
    est = estimate(0.0, 0.0, 0.0, 0.0)
    reset(est)
    return est


def typo_step_mean(samples, sigma2):
    """The paper's printed eq. (step_mean): μ_{k+1} = (s̃ P_k + μ_k)/(σ_d² + P_k) (σ_d² dropped
    from μ_k), with the same P recursion and the same reset (μ_1 = s̃_1, P_1 = σ_d²)."""
    mu, p = samples[0], sigma2
    for s in samples[1:]:
        mu, p = (s * p + mu) / (sigma2 + p), sigma2 * p / (sigma2 + p)
    return mu


# --------------------------------------------------------------------------------------------
# step-length estimator
# --------------------------------------------------------------------------------------------


def test_reset_state():
    est = estimate(3.0, 0.5, 7.0, -2.0)
    reset(est)
    assert (
        est["mu_s"] == 0.0
        and math.isinf(est["P"])
        and est["P"] > 0
        and est["mx"] == 0.0
        and est["my"] == 0.0
    )
    tab = np.ones(3, dtype=ROW)
    reset(tab[1])
    assert math.isinf(tab[1]["P"]) and tab[1]["mu_s"] == tab[1]["mx"] == tab[1]["my"] == 0.0
    assert all(v == 1.0 for v in tab[0].tolist() + tab[2].tolist())
    assert tab[1]["a"] == tab[1]["b"] == tab[1]["c"] == 1.0


def test_first_update_after_reset():
    # SPEC: from P = ∞ the first measurement gives μ_s = s̃_1, P = σ_d², μ_θ = θ̃_1
    mu, p = step_update(0.0, math.inf, 4.25, 0.3)
    assert mu == 4.25 and p == 0.3
    est = fresh_state()
    rbe_update(est, 4.25, -2.5, 0.3, 7.0)
    assert est["mu_s"] == 4.25 and est["P"] == 0.3
    assert doa_mean(est) == pytest.approx(-2.5, abs=1e-15)
    assert concentration(est) == pytest.approx(7.0, rel=1e-15)


@pytest.mark.parametrize("sigma2", [1e-3, 0.01, 0.37, 1.0, 10.0, 100.0])
def test_inverse_variance_grows_linearly(sigma2):
    # Gaussian product: 1/P_{k+1} = 1/P_k + 1/σ_d², from 1/P_0 = 0, so 1/P_n = n/σ_d² exactly in
    # exact arithmetic; each update rounds twice, so the relative error is at most ~3 n ε.
    mu, p = 0.0, math.inf
    for n in range(1, 2001):
        mu, p = step_update(mu, p, 1.0, sigma2)
        if n in (1, 2, 3, 10, 57, 100, 1000, 2000):
            assert 1.0 / p == pytest.approx(n / sigma2, rel=4 * n * EPS)


@pytest.mark.parametrize("sigma2", [0.01, 0.25, 3.0, 40.0])
def test_step_mean_is_the_sample_mean(sigma2):
    rng = np.random.default_rng(12345)
    samples = rng.normal(7.5, math.sqrt(sigma2), size=250)
    mu, p = 0.0, math.inf
    for n, s in enumerate(samples, start=1):
        mu, p = step_update(mu, p, float(s), sigma2)
        if n in (1, 2, 5, 33, 250):
            # μ_n is a running weighted mean with weights 1/n: rounding error ~ n ε |μ|
            assert mu == pytest.approx(float(np.mean(samples[:n])), rel=8 * n * EPS, abs=1e-12)


@pytest.mark.parametrize("sigma2", [0.01, 0.25, 3.0, 40.0])
def test_typo_step_mean_gives_a_different_number(sigma2):
    # The paper's typo'd eq. drops σ_d² on μ_{s,k}; it coincides with the corrected one only at
    # σ_d² = 1. For the same data the implementation must give the sample mean, not the typo'd value.
    rng = np.random.default_rng(7)
    samples = [float(x) for x in rng.normal(7.5, math.sqrt(sigma2), size=50)]
    est = StepEstimator(sigma2)
    for s in samples:
        est.update(s)
    sample_mean = float(np.mean(samples))
    typo = typo_step_mean(samples, sigma2)
    assert est.mu == pytest.approx(sample_mean, rel=1e-12)
    # the two forms differ by far more than rounding (relative 1e-3 is > 1e9 ulps)
    assert abs(typo - sample_mean) > 1e-3 * abs(sample_mean)
    assert abs(est.mu - typo) > 1e-3 * abs(sample_mean)


def test_typo_coincides_only_at_unit_variance():
    # sanity of the comparison above: at σ_d² = 1 the printed eq. is the correct one
    samples = [3.0, 5.0, 4.0, 8.0]
    est = StepEstimator(1.0)
    for s in samples:
        est.update(s)
    assert typo_step_mean(samples, 1.0) == pytest.approx(est.mu, rel=1e-14)
    assert est.mu == pytest.approx(5.0, rel=1e-14)


# --------------------------------------------------------------------------------------------
# DoA estimator
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("k_theta", [0.1, 1.0, 100.0])
def test_doa_vector_is_scaled_sum_of_unit_vectors(k_theta):
    rng = np.random.default_rng(99)
    thetas = rng.uniform(-math.pi, math.pi, size=300)
    mx, my = 0.0, 0.0
    for th in thetas:
        mx, my = doa_update(mx, my, float(th), k_theta)
    ex = k_theta * float(np.sum(np.cos(thetas)))
    ey = k_theta * float(np.sum(np.sin(thetas)))
    scale = k_theta * len(thetas)
    assert mx == pytest.approx(ex, abs=1e-12 * scale)
    assert my == pytest.approx(ey, abs=1e-12 * scale)
    est = fresh_state()
    for th in thetas:
        rbe_update(est, 1.0, float(th), 0.5, k_theta)
    assert concentration(est) == pytest.approx(math.hypot(ex, ey), abs=1e-12 * scale)
    assert doa_mean(est) == pytest.approx(math.atan2(ey, ex), abs=1e-9)


def test_doa_concentration_and_mean_on_known_angles():
    d = DoaEstimator(2.0)
    for th in (0.0, math.pi / 2):
        d.update(th)
    # m = 2 (1, 0) + 2 (0, 1) = (2, 2): K = 2√2, μ_θ = π/4
    assert d.mx == pytest.approx(2.0, abs=1e-15) and d.my == pytest.approx(2.0, abs=1e-15)
    assert d.K == pytest.approx(2.0 * math.sqrt(2.0), rel=1e-15)
    assert d.mu == pytest.approx(math.pi / 4, rel=1e-15)
    # opposite measurements cancel: K falls back to (about) 0
    d2 = DoaEstimator(5.0)
    d2.update(1.0)
    d2.update(1.0 + math.pi)
    assert d2.K < 1e-14


# --------------------------------------------------------------------------------------------
# object API versus plain kernels versus the state array
# --------------------------------------------------------------------------------------------


@settings(max_examples=30, deadline=None, derandomize=True, database=None)
@given(
    sigma2=st.floats(1e-3, 1e2),
    k_theta=st.floats(1e-2, 1e3),
    data=st.lists(
        st.one_of(st.none(), st.tuples(st.floats(-50, 50), st.floats(-math.pi, math.pi))),
        min_size=1,
        max_size=40,
    ),
)
def test_object_api_agrees_with_kernels(sigma2, k_theta, data):
    step, doa = StepEstimator(sigma2), DoaEstimator(k_theta)
    est = fresh_state()
    tab = np.zeros(2, dtype=ROW)
    reset(tab[1])
    mu, p, mx, my = 0.0, math.inf, 0.0, 0.0
    for item in data:
        if item is None:
            before = (step.mu, step.P, doa.mx, doa.my)
            step.update(None)
            doa.update(None)
            assert (step.mu, step.P, doa.mx, doa.my) == before  # missing measurement: no change
            continue
        s, th = item
        step.update(s)
        doa.update(th)
        mu, p = step_update(mu, p, s, sigma2)
        mx, my = doa_update(mx, my, th, k_theta)
        rbe_update(est, s, th, sigma2, k_theta)
        rbe_update(tab[1], s, th, sigma2, k_theta)
        row = tab[1]
        # identical operations: bit-for-bit equal
        assert (step.mu, step.P) == (mu, p) == (est["mu_s"], est["P"]) == (row["mu_s"], row["P"])
        assert (doa.mx, doa.my) == (mx, my) == (est["mx"], est["my"]) == (row["mx"], row["my"])
        assert listening_done(row, 1e-2, 1e-2) == done_condition(p, mx, my, 1e-2, 1e-2)
        assert doa.K == pytest.approx(concentration(est), rel=1e-15)
        assert doa.mu == doa_mean(est)
    assert all(v == 0.0 for v in tab[0].tolist())
    assert tab[1]["a"] == tab[1]["b"] == tab[1]["c"] == 0.0


def test_object_reset():
    step, doa = StepEstimator(0.5), DoaEstimator(3.0)
    for v in (1.0, 2.0, 3.0):
        step.update(v)
        doa.update(v)
    step.reset()
    doa.reset()
    assert step.mu == 0.0 and math.isinf(step.P) and doa.mx == 0.0 and doa.my == 0.0
    step.update(9.0)
    assert step.mu == 9.0 and step.P == 0.5


# --------------------------------------------------------------------------------------------
# listening→movement thresholds
# --------------------------------------------------------------------------------------------


def test_done_condition_thresholds():
    pt, kt = 1e-4, 1e-4
    k_at = 1.0 / kt  # 1e4; 1/1e4 == 1e-4 exactly in binary64
    assert 1.0 / k_at == kt
    up, down = np.nextafter(pt, 1.0), np.nextafter(pt, 0.0)
    assert done_condition(pt, k_at, 0.0, pt, kt)  # both exactly at threshold
    assert done_condition(down, k_at * 2, 0.0, pt, kt)  # both below
    assert not done_condition(up, k_at, 0.0, pt, kt)  # P just above
    k_small = np.nextafter(k_at, 0.0)  # 1/K just above K_thresh
    assert 1.0 / k_small > kt
    assert not done_condition(pt, k_small, 0.0, pt, kt)
    assert done_condition(pt, np.nextafter(k_at, np.inf), 0.0, pt, kt)
    # K = |(m_x, m_y)|, whatever the direction
    assert done_condition(pt, 0.0, -k_at, pt, kt)
    assert done_condition(pt, 0.6 * k_at * 1.01, 0.8 * k_at * 1.01, pt, kt)
    assert not done_condition(pt, 0.6 * k_at * 0.99, 0.8 * k_at * 0.99, pt, kt)
    # K = 0 (just reset, or cancelled) never finishes, even with P tiny
    assert not done_condition(1e-30, 0.0, 0.0, pt, kt)
    assert not done_condition(math.inf, k_at * 10, 0.0, pt, kt)


def test_listening_done_on_state_record():
    est = estimate(1.0, 1e-4, 1e4, 0.0)
    assert listening_done(est, 1e-4, 1e-4)
    est["P"] = np.nextafter(1e-4, 1.0)
    assert not listening_done(est, 1e-4, 1e-4)
    est["P"] = 1e-5
    est["mx"] = 0.0
    assert not listening_done(est, 1e-4, 1e-4)  # K = 0
    est = fresh_state()
    assert not listening_done(est, 1e-4, 1e-4)  # P = ∞, K = 0 after a reset


# --------------------------------------------------------------------------------------------
# how long a listening phase lasts
# --------------------------------------------------------------------------------------------


def step_phase_length(sigma2, p_thresh):
    mu, p, n = 0.0, math.inf, 0
    while not p <= p_thresh:
        mu, p = step_update(mu, p, 1.0, sigma2)
        n += 1
    return n


@pytest.mark.parametrize(
    "sigma2,p_thresh", [(0.01234, 1e-4), (0.55555, 1e-4), (3.3333, 1e-3), (0.01015, 1e-4)]
)
def test_step_phase_length_non_integer_ratio(sigma2, p_thresh):
    # P_n = σ_d²/n ≤ P_thresh  ⇔  n ≥ σ_d²/P_thresh: the phase lasts ceil(σ_d²/P_thresh) samples.
    # The ratio is far (≥ 0.01) from an integer, so rounding (~n ε relative) cannot move it.
    ratio = sigma2 / p_thresh
    assert abs(ratio - round(ratio)) > 1e-3
    assert step_phase_length(sigma2, p_thresh) == math.ceil(ratio)


@pytest.mark.parametrize("sigma2", [0.01, 0.1, 1.0, 10.0])
def test_step_phase_length_paper_grid(sigma2):
    # With the paper's σ_d² ∈ {0.01, …, 10} and P_thresh = 1e-4 the ratio N = σ_d²/P_thresh is an
    # integer, so P_N = σ_d²/N = P_thresh exactly in exact arithmetic and the rounding of the
    # recursion (≤ ~3 N ε relative) decides the side: the phase lasts N or N + 1 samples — never
    # fewer than N and never more than N + 1.
    n_exact = round(sigma2 / 1e-4)
    assert step_phase_length(sigma2, 1e-4) in (n_exact, n_exact + 1)


def _stream(seed, sampler, k_theta):
    return Window(
        [NoiseStream(np.random.SeedSequence(seed), sampler, k_theta)], z=np.float64, eps=np.float64
    )


def doa_phase_lengths(stream, n_phases, k_theta, k_thresh, theta=0.7, s=2.0, sigma2=1e-6):
    """Lengths of consecutive listening phases (reset between them) fed from one NoiseStream.

    σ_d² = 1e-6 makes the step estimator finish after one sample (P_1 = σ_d² ≤ 1e-4), so the DoA
    estimator alone decides the length. Uses the real noise model (noisy) and the real state kernels.
    """
    sigma = math.sqrt(sigma2)
    lengths = []
    for _ in range(n_phases):
        est = fresh_state()
        n = 0
        while True:
            stream.refill(1)
            k = stream.pos[0]
            s_n, th_n = noisy(s, theta, stream.z[0, k], stream.eps[0, k], sigma)
            stream.pos[0] += 1
            rbe_update(est, s_n, th_n, sigma2, k_theta)
            n += 1
            if listening_done(est, 1e-4, k_thresh):
                break
        lengths.append(n)
        # the estimate at the end points along θ: the mean direction of n samples has sd about
        # √(E sin²ε / n)/ρ ≤ 0.03 rad here, so 0.5 rad is > 15 sd
        assert abs(wrap_angle(doa_mean(est) - theta)) < 0.5
    return np.array(lengths)


def rho(sampler, k):
    """E[cos ε]: exp(−1/(2k)) for the wrapped normal N(0, 1/k), I1(k)/I0(k) for von Mises."""
    return math.exp(-0.5 / k) if sampler == "wrapped-normal" else float(sp.i1(k) / sp.i0(k))


def rho2(sampler, k):
    """E[cos 2ε]: exp(−2/k) for the wrapped normal, I2(k)/I0(k) for von Mises."""
    return math.exp(-2.0 / k) if sampler == "wrapped-normal" else float(sp.iv(2, k) / sp.i0(k))


@pytest.mark.parametrize("sampler", ["wrapped-normal", "von-mises"])
def test_doa_phase_length_matches_theory(sampler):
    # K_n = k_θ |Σ_j e^{iε_j}|, and the phase ends at the first n with K_n ≥ 1/K_thresh, i.e.
    # |Σ e^{iε}| ≥ M := 1/(K_thresh k_θ). Write C_n = Σ cos ε_j, S_n = Σ sin ε_j.
    #  * C_n ≤ |Σ| ≤ C_n + S_n²/(2 C_n), so N lies between the first passages of those two sums.
    #  * C_n is a random walk with drift ρ = E[cos ε] and steps bounded by 1: Wald's identity gives
    #    M/ρ ≤ E[N_C] ≤ (M + 1)/ρ for its first passage N_C over M.
    #  * S_n²/(2C_n) ≈ E[sin² ε]/(2ρ) in C-units, so N is earlier by about b = E[sin²ε]/(2ρ²) samples.
    #  Hence E[N] ∈ [M/ρ − 2b, (M + 1)/ρ]. Linearising the first passage, sd(N) ≈ √(N Var cos ε)/ρ,
    #  Var cos ε = (1 + E cos 2ε)/2 − ρ². The mean of R independent phases is within 5 sd/√R.
    k_theta, k_thresh, n_phases = 1.0, 1e-3, 40
    stream = _stream(2024, sampler, k_theta)
    lengths = doa_phase_lengths(stream, n_phases, k_theta, k_thresh)
    r, r2 = rho(sampler, k_theta), rho2(sampler, k_theta)
    m = 1.0 / (k_thresh * k_theta)
    n_theory = m / r
    var_cos = (1.0 + r2) / 2.0 - r * r
    sin2 = (1.0 - r2) / 2.0
    b = sin2 / (2.0 * r * r)
    sd = math.sqrt(n_theory * var_cos) / r
    half = 5.0 * sd / math.sqrt(n_phases)
    mean = float(lengths.mean())
    assert n_theory - 2 * b - half <= mean <= (m + 1.0) / r + half, (mean, n_theory, half)
    # the samplers are told apart by this: the other sampler's prediction is outside the band
    # (widened by another 5-sigma half-width), so this test would fail with the wrong sampler
    other = "von-mises" if sampler == "wrapped-normal" else "wrapped-normal"
    n_other = m / rho(other, k_theta)
    assert not (n_theory - 2 * b - 2 * half <= n_other <= (m + 1.0) / r + 2 * half)
    # every phase consumed exactly its length of the stream
    assert stream.consumed() == int(lengths.sum())


@pytest.mark.parametrize("sampler", ["wrapped-normal", "von-mises"])
def test_doa_phase_length_paper_setting_is_101(sampler):
    # k_θ = 100, K_thresh = 1e-4: the phase ends at the first n with Σ cos ε_j (+ sin part) ≥ 100.
    #  * n ≤ 100 is impossible: |Σ e^{iε}| ≤ n ≤ 100, with equality only if every ε_j = 0.
    #  * n = 101 succeeds when Σ_{101}(1 − cos ε_j) ≤ 1 (since |Σ| ≥ C_n); that sum has mean
    #    101 (1 − ρ) ≈ 0.505 and sd √(101 Var cos ε) ≈ 0.071, so failing needs a 7-sigma event.
    # So 1/(K_thresh k_θ E[cos ε]) = 100/0.995 ≈ 100.5 rounds up to exactly 101 for every phase.
    stream = _stream(11, sampler, 100.0)
    lengths = doa_phase_lengths(stream, 60, 100.0, 1e-4, sigma2=0.01)
    r = rho(sampler, 100.0)
    assert 100 < 1.0 / (1e-4 * 100.0 * r) < 101
    assert np.all(lengths == 101)

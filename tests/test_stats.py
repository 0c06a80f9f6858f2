"""The robustness sweep's statistics against the mathematics they claim: the sign test against
the binomial formula, the paired t interval's coverage and the smallest detectable effect's
power on seeded simulated data (with binomial bounds on the counts), the TOST bound against
the two one-sided t tests, and how a comparison is written (no ± for zero variance)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as sps

from soundseek.app import stats


def _binom_bounds(n: int, p: float, level: float = 0.999) -> tuple:
    """The central ``level`` range of Binomial(n, p): a seeded count outside it is a bug (or a
    one-in-a-thousand draw, fixed by the seed)."""
    return sps.binom.ppf((1 - level) / 2, n, p), sps.binom.ppf((1 + level) / 2, n, p)


@pytest.mark.parametrize("up, down", [(1, 0), (0, 1), (3, 0), (5, 1), (2, 7), (10, 10), (0, 15)])
def test_the_sign_test_is_the_binomial_formula(up, down):
    n, k = up + down, min(up, down)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2**n
    assert stats.sign_test(up, down) == pytest.approx(min(1.0, 2 * tail), rel=1e-12)


def test_no_differing_seed_is_p_1_and_written_as_identical():
    assert stats.sign_test(0, 0) == 1.0
    p = stats.paired([0.0] * 20, discrete=True)
    assert p.identical and p.n == 20 and p.p == 1.0
    m = stats.Metric("located", "located", 2, discrete=True)
    assert stats.comparison_cells(p, m, 3.5) == ["identical in 20 of 20", "", "", "", "", ""]
    assert stats.mean_cell([139.4] * 20, stats.Metric("d", "d", 1)) == "139.4 (all 20)"


def test_one_seed_of_twenty_is_a_sign_test_not_a_t_interval():
    p = stats.paired([0.0] * 19 + [1.0], discrete=True)
    assert (p.up, p.down, p.test) == (1, 0, "sign") and p.p == 1.0
    cells = stats.comparison_cells(p, stats.Metric("located", "located", 2, discrete=True), 3.5)
    assert cells[0] == "1 of 20 (1↑ 0↓)" and cells[1] == "+0.050" and cells[3] == "1 (sign)"
    # no difference found: an equivalence bound and a detectable effect are given
    assert cells[4].startswith("±") and cells[5] not in ("", "—")
    # a consistent one-sided effect: 9 of 9 up, p = 2/2^9
    p = stats.paired([0.0] * 11 + [1.0] * 9, discrete=True)
    assert p.p == pytest.approx(2 / 2**9) and math.isnan(p.equivalence)


def test_the_paired_interval_covers_the_true_mean_95_percent_of_the_time():
    rng = np.random.default_rng(20261224)
    trials, n, mu = 2000, 20, 0.3
    covered = 0
    for _ in range(trials):
        base = rng.normal(3.0, 1.0, n)
        other = base + rng.normal(mu, 1.7, n)  # correlated pairs: only the paired SD matters
        p = stats.paired(other - base)
        covered += p.lo <= mu <= p.hi
        # the paired t test's p-value is scipy's ttest_rel of the two samples
        if _ < 20:
            assert p.p == pytest.approx(sps.ttest_rel(other, base).pvalue, rel=1e-9)
    lo, hi = _binom_bounds(trials, 0.95)
    assert lo <= covered <= hi, covered


def test_the_equivalence_bound_is_where_both_one_sided_tests_reach_alpha():
    rng = np.random.default_rng(7)
    d = rng.normal(0.05, 0.4, 20)
    p = stats.paired(d)
    assert p.p >= 0.05
    e = p.equivalence
    lower = sps.ttest_1samp(d, -e, alternative="greater").pvalue
    upper = sps.ttest_1samp(d, e, alternative="less").pvalue
    assert max(lower, upper) == pytest.approx(0.05, rel=1e-6)
    assert min(lower, upper) < 0.05  # the other side rejects with room to spare


def test_the_smallest_detectable_effect_has_80_percent_power():
    n, sd = 20, 1.0
    delta = stats.detectable_effect(sd, n)
    # the normal approximation (z_{0.975} + z_{0.8})·sd/√n is a little smaller than the exact t
    approx = (sps.norm.ppf(0.975) + sps.norm.ppf(0.8)) * sd / math.sqrt(n)
    assert approx < delta < 1.1 * approx
    assert stats.detectable_effect(3.0, n) == pytest.approx(3 * delta, rel=1e-9)
    rng = np.random.default_rng(31)
    trials = 4000
    found = sum(stats.paired(rng.normal(delta, sd, n)).p < 0.05 for _ in range(trials))
    lo, hi = _binom_bounds(trials, 0.8)
    assert lo <= found <= hi, found
    assert math.isnan(stats.detectable_effect(0.0, n)) and math.isnan(stats.detectable_effect(1, 1))


def test_mean_ci_is_the_t_interval():
    m, h, n = stats.mean_ci([3, 4, 5, 4])
    assert (m, n) == (4.0, 4)
    assert h == pytest.approx(3.182446 * 0.816497 / 2, rel=1e-5)  # t(0.975, 3) · sd / √n


def test_a_constant_nonzero_difference_is_a_sign_test():
    """Every seed 0.1 s apart (the status sampling's step): no spread for a t test; the sign
    test's p is 2 / 2^20 and the interval is not shown."""
    p = stats.paired([-0.1] * 20)
    assert (p.test, p.down, p.sd) == ("sign", 20, 0.0) and p.p == pytest.approx(2 / 2**20)
    cells = stats.comparison_cells(p, stats.Metric("x", "x", 1), 0.1)
    assert cells[0] == "20 of 20 (0↑ 20↓)" and cells[2] == "(no spread)" and cells[4] == ""


def _row(**kw) -> dict:
    row = {"config": "c", "run": "0", "agents": "4", "sources": "5", "duration_s": "700.0",
           "located": "2", "detections": "5", "replicas_differ_fraction": "0.01",
           "map_equal_after_s": "0.35", "period_s": "0.100", "broadcast_s": "1.000",
           "t_located_1": "100.0", "t_located_2": "350.5", "t_located_3": "",
           "t_located_4": "", "t_located_5": ""}  # fmt: skip
    row.update(kw)
    return row


def test_the_derived_metrics_follow_their_definitions():
    m = {x.key: x for x in stats.METRICS}
    r = _row()
    assert m["per_agent_hour"].value(r) == pytest.approx(2 / (4 * 700 / 3600))
    # restricted times: a censored time counts as the run's duration
    assert [m[k].value(r) for k in ("t1", "t2", "t3", "tall")] == [100.0, 350.5, 700.0, 700.0]
    assert m["tall"].value(_row(sources="2")) == 350.5
    assert m["per_source"].value(r) == 2.5 and m["per_source"].value(_row(located="0")) is None
    # drift net of one 0.1 s status sample per detection; a team of 1 has no floor
    assert m["net_drift"].value(r) == pytest.approx(0.01 - 5 * 0.1 / 700)
    assert m["net_drift"].value(_row(agents="1")) == 0.01
    assert m["repair_periods"].value(r) == pytest.approx(3.5)
    assert m["repair_broadcasts"].value(r) == pytest.approx(0.35)
    assert m["repair_periods"].value(_row(map_equal_after_s="")) is None
    # a column an older CSV does not have is a missing value, not an error
    assert stats.values([_row()], m["redundant_moving_s"], "c") == {0: None}

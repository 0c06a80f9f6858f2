"""Statistics and figures of the robustness sweep: per-configuration means, and paired comparisons
(same seeds) that fit the data.

A comparison of configuration A against its base B takes the per-seed differences d = A − B:

- how many seeds differ at all (up / down); when none does, the statement is "identical in n of
  n seeds" and no interval is shown;
- the mean difference with its 95 % paired t interval (df n − 1);
- a p-value: the exact two-sided sign test (binomial, ties dropped) for discrete metrics
  (counts of sources and detections, where most differences are 0 and a t interval over 19
  zeros and one ±1 is the wrong tool), the paired t test for continuous ones;
- where that p-value is ≥ 0.05 ("no difference"): the equivalence bound E, the smallest margin
  for which the two one-sided tests (TOST, α = 0.05 each) conclude |Δ| < E (the larger end of
  the 90 % t interval in absolute value), and the smallest detectable effect: the true mean
  difference a two-sided paired t test at α = 0.05 finds with 80 % power, given the observed
  paired SD (from the noncentral t distribution).

Rows are the sweep's CSV rows (strings) with the CSV's header; a missing value (censored time,
no fault, a column an older CSV does not have) is None. Derived metrics (sources per
agent-hour, restricted mean time to k sources, detections per source, replica drift net of its
sampling floor, repair time in control and broadcast periods) are computed from the row.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

STATUS_PERIOD_S = 0.1  #: the explorers' status sampling period, the floor of replica drift
ALPHA = 0.05
POWER = 0.8


# ------------------------------------------------------------------ tests and intervals
def mean_ci(values, level: float = 0.95) -> tuple:
    """(mean, half-width of its t interval, n) of the finite values; half-width None if n < 2."""
    from scipy import stats

    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], dtype=float)
    n = x.size
    if n == 0:
        return None, None, 0
    m = float(x.mean())
    if n < 2:
        return m, None, n
    sd = float(x.std(ddof=1))
    return m, float(stats.t.ppf(0.5 + level / 2, n - 1) * sd / math.sqrt(n)), n


def sign_test(up: int, down: int) -> float:
    """Exact two-sided sign test of ``up`` positive against ``down`` negative differences
    (zeros dropped): P(a split at least as uneven | each sign 1/2). 1.0 when no seed differs."""
    from scipy import stats

    if up + down == 0:
        return 1.0
    return float(stats.binomtest(up, up + down, 0.5).pvalue)


def detectable_effect(sd: float, n: int, alpha: float = ALPHA, power: float = POWER) -> float:
    """The smallest true mean difference a two-sided paired t test (level ``alpha``, n pairs)
    detects with probability ``power`` when the differences have standard deviation ``sd``
    (exact, from the noncentral t distribution; nan when n < 2 or sd = 0)."""
    if n < 2 or sd <= 0:
        return math.nan
    return _standardised_effect(n, alpha, power) * sd


@functools.lru_cache(maxsize=256)
def _standardised_effect(n: int, alpha: float, power: float) -> float:
    from scipy import optimize, stats

    df = n - 1
    tc = stats.t.ppf(1 - alpha / 2, df)

    def short(d: float) -> float:  # power at a standardised effect d, minus the target
        nc = d * math.sqrt(n)
        return stats.nct.sf(tc, df, nc) + stats.nct.cdf(-tc, df, nc) - power

    hi = (tc + stats.norm.ppf(power)) / math.sqrt(n)
    while not short(hi) > 0:  # the normal approximation undershoots: widen the bracket
        hi *= 1.5
        if hi > 1e4 or math.isnan(short(hi)):
            return math.nan
    return float(optimize.brentq(short, 0.0, hi, xtol=1e-12))


@dataclass(frozen=True)
class Paired:
    """A paired comparison's numbers (see the module's docstring)."""

    n: int
    up: int
    down: int
    mean: float
    sd: float
    lo: float  #: 95 % t interval
    hi: float
    p: float  #: sign test (discrete) or paired t test
    test: str  #: "sign" or "t"
    equivalence: float  #: TOST bound (nan when a difference was found or sd = 0)
    detectable: float  #: smallest detectable effect at 80 % power (nan likewise)

    @property
    def differ(self) -> int:
        return self.up + self.down

    @property
    def identical(self) -> bool:
        return self.differ == 0


@functools.lru_cache(maxsize=1024)
def _t_quantile(q: float, df: int) -> float:
    from scipy import stats

    return float(stats.t.ppf(q, df))


def paired(diffs, discrete: bool = False, eps: float = 1e-9) -> Paired | None:
    """The paired comparison of the differences ``diffs`` (None when fewer than 2)."""
    from scipy import stats

    d = np.asarray([x for x in diffs if x is not None and math.isfinite(x)], dtype=float)
    n = d.size
    if n < 2:
        return None
    d = np.where(np.abs(d) <= eps, 0.0, d)
    up, down = int((d > 0).sum()), int((d < 0).sum())
    m, sd = float(d.mean()), float(d.std(ddof=1))
    if sd <= eps * max(1.0, abs(m)):  # every seed differs by the same amount (or none does)
        sd = 0.0
    se = sd / math.sqrt(n)
    h = _t_quantile(0.975, n - 1) * se
    if discrete or sd == 0:  # the t test needs a spread; the sign test does not
        discrete = True
        p = sign_test(up, down)
    else:
        p = float(2 * stats.t.sf(abs(m) / se, n - 1))  # the paired t test
    eq = det = math.nan
    if p >= ALPHA and sd > 0:
        h90 = _t_quantile(1 - ALPHA, n - 1) * se
        eq = max(abs(m - h90), abs(m + h90))
        det = detectable_effect(sd, n)
    return Paired(n, up, down, m, sd, m - h, m + h, p, "sign" if discrete else "t", eq, det)


# ------------------------------------------------------------------ metrics
def _num(text):
    if text is None or text == "":
        return None
    return float(text)


def _get(row: dict, name: str):
    return _num(row.get(name))


def _restricted(k):
    """Time to the k-th source located, censored at the run's end (so its mean over seeds is
    the restricted mean time to k sources); 'all' = the run's number of sources."""

    def f(row: dict):
        j = int(_get(row, "sources")) if k == "all" else k
        if k != "all" and j > _get(row, "sources"):
            return None
        t = _get(row, f"t_located_{j}")
        return _get(row, "duration_s") if t is None else t

    return f


def _per_agent_hour(row: dict):
    return _get(row, "located") / (_get(row, "agents") * _get(row, "duration_s") / 3600.0)


def _per_source(row: dict):
    located = _get(row, "located")
    return None if not located else _get(row, "detections") / located


def _net_drift(row: dict):
    """Replica drift minus its floor: each detection's change is broadcast at once but shows in
    one status sample (0.1 s) before every replica has it."""
    f = _get(row, "replicas_differ_fraction")
    if f is None or _get(row, "agents") < 2:  # a team of 1 has no replicas to differ
        return f
    return f - _get(row, "detections") * STATUS_PERIOD_S / _get(row, "duration_s")


def _in_periods(column: str):
    def f(row: dict):
        v, p = _get(row, "map_equal_after_s"), _get(row, column)
        return None if v is None or not p else v / p

    return f


@dataclass(frozen=True)
class Metric:
    key: str  #: CSV column, or a derived metric's name
    title: str
    digits: int
    discrete: bool = False
    scale: float = 1.0
    derive: object = None  #: row dict -> value (None: the CSV column ``key``)
    base_free: bool = False  #: only compared against bases that have it (fault metrics)

    def value(self, row: dict):
        return self.derive(row) if self.derive is not None else _get(row, self.key)


METRICS = (
    Metric("located", "located at the end", 2, discrete=True),
    Metric("located_mean", "mean located over the run", 3),
    Metric("per_agent_hour", "sources per agent-hour", 2, derive=_per_agent_hour),
    Metric("t1", "time to 1 source (restricted) [s]", 0, derive=_restricted(1)),
    Metric("t2", "time to 2 sources (restricted) [s]", 0, derive=_restricted(2)),
    Metric("t3", "time to 3 sources (restricted) [s]", 0, derive=_restricted(3)),
    Metric("tall", "time to all sources (restricted) [s]", 0, derive=_restricted("all")),
    Metric("detections", "detections", 2, discrete=True),
    Metric("per_source", "detections per located source", 2, derive=_per_source),
    Metric("redundant_detections", "redundant detections", 2, discrete=True),
    Metric("redundant_listening_s", "listening inside others' areas [s]", 2),
    Metric("redundant_moving_s", "moving inside others' areas [s]", 1),
    Metric("distance_mean_m", "distance per agent [m]", 1),
    Metric("replicas_differ_fraction", "replicas differ [% of time]", 2, scale=100.0),
    Metric("net_drift", "replicas differ beyond the floor [% of time]", 2,
           scale=100.0, derive=_net_drift),
    Metric("replicas_differ_longest_s", "longest difference [s]", 1),
    Metric("map_equal_after_s", "equal again after the fault [s]", 2, base_free=True),
    Metric("repair_periods", "… in control periods", 1, derive=_in_periods("period_s"),
           base_free=True),
    Metric("repair_broadcasts", "… in broadcast periods", 2,
           derive=_in_periods("broadcast_s"), base_free=True),
)  # fmt: skip
MEANS = tuple(m.key for m in METRICS)


def records(rows, head, extra: dict | None = None) -> list:
    """The rows as dicts (column -> text), with ``extra`` columns filled where absent (an older
    CSV without ``period_s``, say)."""
    out = []
    for row in rows:
        r = dict(zip(head, row))
        for k, v in (extra or {}).items():
            r.setdefault(k, v)
        out.append(r)
    return out


def values(recs, metric: Metric, config: str) -> dict:
    """run -> the metric's value in configuration ``config`` (None when missing)."""
    out = {}
    for r in recs:
        if r["config"] == config:
            try:
                out[int(r["run"])] = metric.value(r)
            except (TypeError, ValueError, ZeroDivisionError):
                out[int(r["run"])] = None
    return out


def configurations(rows, head) -> list:
    """The configurations present, in the rows' order."""
    c = head.index("config")
    out: list = []
    for row in rows:
        if row[c] not in out:
            out.append(row[c])
    return out


def compare(recs, metric: Metric, config: str, base: str) -> Paired | None:
    """config − base, paired by run (seed), over the runs both have a value for."""
    a, b = values(recs, metric, config), values(recs, metric, base)
    d = [a[r] - b[r] for r in sorted(set(a) & set(b)) if a[r] is not None and b[r] is not None]
    return paired(d, discrete=metric.discrete)


def column(rows, head, name: str, config: str) -> dict:
    """run -> the value of CSV column ``name`` in configuration ``config`` (None when empty)."""
    return values(records(rows, head), Metric(name, name, 0), config)


def paired_diff(rows, head, name: str, config: str, base: str = "clean") -> tuple:
    """(mean, 95 % t half-width, n) of config − base over the runs (seeds) both have."""
    a, b = column(rows, head, name, config), column(rows, head, name, base)
    d = [a[r] - b[r] for r in sorted(set(a) & set(b)) if a[r] is not None and b[r] is not None]
    return mean_ci(d)


# ------------------------------------------------------------------ tables
def _fmt(x: float, digits: int) -> str:
    s = f"{x:.{digits}f}"
    if float(s) == 0:
        s = f"{0:.{digits}f}"  # no "−0.00"
    return s.replace("-", "−")


def _signed(x: float, digits: int) -> str:
    s = _fmt(x, digits)
    return s if s.startswith("−") or float(s.replace("−", "-")) == 0 else "+" + s


_SUPERSCRIPT = str.maketrans("0123456789-", "⁰¹²³⁴⁵⁶⁷⁸⁹⁻")


def _p(p: float) -> str:
    if p >= 0.995:
        return "1"
    if p >= 0.001:
        return f"{p:.3f}".rstrip("0")
    mant, exp = f"{p:.0e}".split("e")
    return f"{mant}·10{str(int(exp)).translate(_SUPERSCRIPT)}"


def _digits(p: Paired, metric: Metric) -> int:
    """Decimals for a comparison: one more than the metric's, and enough for two significant
    digits of the interval's half-width (a difference of 1 mm must not print as 0.00)."""
    d = metric.digits + 1
    h = (p.hi - p.mean) * metric.scale
    if h > 0:
        d = max(d, 1 - math.floor(math.log10(h)))
    return min(d, 6)


def mean_cell(vals, metric: Metric) -> str:
    """mean ± 95 % t half-width; the value alone, marked "(all n)", when every run has it."""
    x = [v for v in vals if v is not None and math.isfinite(v)]
    if not x:
        return ""
    s = metric.scale
    if max(x) == min(x):
        return f"{_fmt(x[0] * s, metric.digits)} (all {len(x)})"
    m, h, _n = mean_ci(x)
    if h is None:
        return _fmt(m * s, metric.digits)
    return f"{_fmt(m * s, metric.digits)} ± {_fmt(h * s, metric.digits)}"


def means_table(recs, configs: list, metrics=METRICS) -> str:
    """Markdown: per configuration, the runs and each metric's mean ± 95 % t half-width."""
    metrics = [m for m in metrics if any(values(recs, m, c) for c in configs)]
    metrics = [m for m in metrics if any(v is not None for c in configs
                                         for v in values(recs, m, c).values())]  # fmt: skip
    cols = ["configuration", "runs"] + [m.title for m in metrics]
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for c in configs:
        runs = len(values(recs, METRICS[0], c))
        cells = [c, str(runs)] + [mean_cell(values(recs, m, c).values(), m) for m in metrics]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def comparison_cells(p: Paired | None, metric: Metric, base_mean: float | None) -> list:
    """[seeds that differ, Δ mean, 95 % CI, p (test), TOST bound, detectable at 80 %]."""
    if p is None:
        return ["", "", "", "", "", ""]
    if p.identical:
        return [f"identical in {p.n} of {p.n}", "", "", "", "", ""]
    s, d = metric.scale, _digits(p, metric)
    diff = f"{p.differ} of {p.n} ({p.up}↑ {p.down}↓)"
    ci = f"[{_fmt(p.lo * s, d)}, {_fmt(p.hi * s, d)}]" if p.sd > 0 else "(no spread)"
    eq = det = ""
    if math.isfinite(p.equivalence):
        eq = f"±{_fmt(p.equivalence * s, d)}"
        if base_mean:
            eq += f" ({100 * p.equivalence / abs(base_mean):.1f} %)"
        det = _fmt(p.detectable * s, d) if math.isfinite(p.detectable) else "—"
    return [diff, _signed(p.mean * s, d), ci, f"{_p(p.p)} ({p.test})", eq, det]


def comparisons_table(recs, pairs: list, metrics=METRICS) -> str:
    """Markdown, one section per metric: every (configuration, base) pair's comparison."""
    out = []
    head = ["configuration", "vs", "seeds differ", "Δ mean", "95 % CI (paired t)",
            "p (test)", "equivalence bound (TOST, 95 %)", "detectable at 80 % power"]  # fmt: skip
    for m in metrics:
        lines = []
        for config, base in pairs:
            if m.base_free and not any(v is not None for v in values(recs, m, base).values()):
                continue
            p = compare(recs, m, config, base)
            if p is None:
                continue
            bm, _h, _n = mean_ci(values(recs, m, base).values())
            lines.append("| " + " | ".join([config, base] + comparison_cells(p, m, bm)) + " |")
        if lines:
            out.append(f"### {m.title}\n")
            out.append("| " + " | ".join(head) + " |\n|" + "---|" * len(head))
            out.append("\n".join(lines) + "\n")
    return "\n".join(out)


def repair_table(recs, configs: list) -> str:
    """Markdown: for each configuration with a fault end, how long until every replica was
    equal again, in seconds, control periods and broadcast periods (the distinct values too)."""
    ms = [m for m in METRICS if m.key in ("map_equal_after_s", "repair_periods",
                                          "repair_broadcasts")]  # fmt: skip
    lines = []
    for c in configs:
        v = [x for x in values(recs, ms[0], c).values() if x is not None]
        if not v:
            continue
        cells = [c, str(len(v))] + [mean_cell(values(recs, m, c).values(), m) for m in ms]
        cells.append(", ".join(_fmt(x, 1) for x in sorted(set(v))))
        lines.append("| " + " | ".join(cells) + " |")
    if not lines:
        return ""
    head = ["configuration", "runs", "[s]", "[control periods]", "[broadcast periods]",
            "distinct values [s]"]  # fmt: skip
    return "\n".join(["| " + " | ".join(head) + " |", "|" + "---|" * len(head)] + lines)


def format_tables(rows, head, pairs: list, extra: dict | None = None) -> str:
    """The whole Markdown report of a sweep: means, repair times, paired comparisons."""
    recs = records(rows, head, extra)
    configs = configurations(rows, head)
    pairs = [(a, b) for a, b in pairs if a in configs and b in configs]
    parts = ["## Means over the seeds (± 95 % t half-width; '(all n)': the same in every run)\n",
             means_table(recs, configs)]  # fmt: skip
    rep = repair_table(recs, configs)
    if rep:
        parts += ["\n## Repair after the fault\n", rep]
    parts += [
        "\n## Paired comparisons (configuration − base, same seeds)\n",
        "p: exact sign test (sign) for counts, paired t test (t) otherwise; the equivalence "
        "bound E (TOST at α = 0.05: |Δ| < E) and the smallest effect a paired t test detects "
        "with 80 % power are given where p ≥ 0.05; % of the base's mean in brackets.\n",
        comparisons_table(recs, pairs),
    ]
    return "\n".join(parts).rstrip() + "\n"


def format_table(rows, head, pairs=None, extra=None) -> str:
    """The means table alone (the terminal's summary of a sweep)."""
    return means_table(records(rows, head, extra), configurations(rows, head))


# ------------------------------------------------------------------ figures
def located_counts(recs, config: str, grid) -> dict:
    """run -> the number of sources located by each time of ``grid`` (censored never counts)."""
    out = {}
    for r in recs:
        if r["config"] != config:
            continue
        k = [c for c in r if c.startswith("t_located_") and r[c] not in ("", None)]
        times = np.asarray([float(r[c]) for c in k])
        out[int(r["run"])] = (times[None, :] <= np.asarray(grid)[:, None]).sum(axis=1)
    return out


def band(y: np.ndarray) -> tuple:
    """(mean, lower, upper): the pointwise 95 % t interval of the rows of ``y`` at each column."""
    from scipy import stats

    m = y.mean(axis=0)
    if y.shape[0] < 2:
        return m, m, m
    h = stats.t.ppf(0.975, y.shape[0] - 1) * y.std(axis=0, ddof=1) / math.sqrt(y.shape[0])
    return m, m - h, m + h


def located_curve(rows, head, config: str, grid) -> tuple:
    """(mean, lower, upper) of the number of sources located by each time of ``grid``, over
    the runs of ``config`` (pointwise 95 % t band)."""
    c = located_counts(records(rows, head), config, grid)
    return band(np.asarray(list(c.values()), dtype=float))


def delta_curve(recs, config: str, base: str, grid) -> tuple | None:
    """(mean, lower, upper) of the paired difference config − base of sources located by each
    time (pointwise 95 % t band over the seeds both have); None without common seeds."""
    a, b = located_counts(recs, config, grid), located_counts(recs, base, grid)
    runs = sorted(set(a) & set(b))
    if not runs:
        return None
    return band(np.asarray([a[r] - b[r] for r in runs], dtype=float))


_SHADES = {
    "loss": ("#9ecae1", "#6baed6", "#3182bd", "#08519c"),
    "bursty": ("#fdae6b", "#fd8d3c", "#e6550d", "#a63603"),
    "partition": ("#bcbddc", "#9e9ac8", "#6a51a3"),
    "team": ("#a1d99b", "#41ab5d", "#006d2c"),
}
_LEVELS = {"loss": (0.1, 0.3, 0.5, 0.8), "bursty": (0.1, 0.3, 0.5, 0.8),
           "partition": (30, 60, 120), "team": (1, 2, 8)}  # fmt: skip


def colour(name: str) -> str:
    """The colour of a configuration, the same in every panel and figure: by its communication
    (clean black, independent loss blues, bursty oranges, partitions purples, no comm red;
    darker = more loss or longer), team sizes greens; a setting's ``X: loss 0.8`` has the
    colour of ``loss 0.8``; the map while moving (``avoid …``, an extension) teal."""
    if name.startswith("avoid "):
        return "#17becf"
    comm = name.split(":")[-1].strip()
    if comm == "clean":
        return "#222222"
    if comm == "no comm":
        return "#d62728"
    kind, _sp, level = comm.partition(" ")
    try:
        i = _LEVELS[kind].index(float(level.split()[0]))
    except (KeyError, ValueError, IndexError):
        return "#7f7f7f"
    return _SHADES[kind][i]


def palette(names: list) -> dict:
    """configuration -> :func:`colour`, for every name."""
    return {n: colour(n) for n in names}


def _caption(fig, text: str) -> None:
    import textwrap

    fig.text(0.01, 0.005, textwrap.fill(text, 180), fontsize=8, va="bottom", ha="left")


def figures(rows, head, out_dir, panels=None, colours=None, extra=None) -> list:
    """robustness.png (sources located over time), robustness_delta.png (paired Δ over time
    against each panel's base) and robustness_costs.png (paired Δ of the waste and the replica
    drift against the loss rate, log axis); the paths. ``panels``: [(title, [configs], base)];
    ``colours``: configuration -> colour (fixed across panels and figures)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    recs = records(rows, head, extra)
    present = configurations(rows, head)
    if not present:
        return []
    colours = colours or palette(present)
    panels = [
        (t, [c for c in names if c in present], base)
        for t, names, base in (panels or [("all", present, present[0])])
    ]
    panels = [p for p in panels if p[1]]
    duration = max(float(r["duration_s"]) for r in recs)
    grid = np.linspace(0.0, duration, 141)
    n = len(values(recs, METRICS[0], present[0]))
    cols = 2 if len(panels) > 1 else 1
    nrows = math.ceil(len(panels) / cols)
    paths = []
    for kind in ("level", "delta"):
        fig, axes = plt.subplots(
            nrows, cols, figsize=(5.5 * cols, 3.6 * nrows + 0.6), sharex=True, squeeze=False
        )
        for ax, (title, names, base) in zip(axes.flat, panels):
            for name in names:
                if kind == "level":
                    c = located_counts(recs, name, grid)
                    curve = band(np.asarray(list(c.values()), dtype=float))
                elif name == base:
                    continue
                else:
                    curve = delta_curve(recs, name, base, grid)
                if curve is None:
                    continue
                m, lo, hi = curve
                is_base = name == base
                label = name
                if kind == "delta" and not (hi - lo).any() and not m.any():
                    label += " (identical in every seed)"
                ax.plot(grid, m, color=colours.get(name, "k"), label=label,
                        lw=3.2 if is_base else 1.4, alpha=0.45 if is_base else 1.0,
                        zorder=1 if is_base else 3)  # fmt: skip
                if kind == "delta" or is_base:  # one band per panel on the levels
                    ax.fill_between(grid, lo, hi, color=colours.get(name, "k"), alpha=0.12, lw=0)
            if kind == "delta":
                ax.axhline(0.0, color="#222222", lw=0.8)
                ax.set_title(f"{title}: Δ vs {base}", fontsize=10)
            else:
                ax.set_title(title, fontsize=10)
            ax.grid(alpha=0.3)
            ax.tick_params(labelbottom=True)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=7, loc="upper left")
        for ax in axes.flat[len(panels) :]:
            ax.set_visible(False)
        for ax in axes[-1]:
            ax.set_xlabel("sim time [s]")
        for ax in axes[:, 0]:
            ax.set_ylabel("sources located" if kind == "level" else "Δ sources located (paired)")
        what = ("Mean sources located by each time" if kind == "level"
                else "Paired difference (configuration − base, same seed) of sources located "
                "by each time")  # fmt: skip
        bands = (
            "the base's pointwise 95 % t interval (one band per panel; the paired "
            "differences are in robustness_delta.png)"
            if kind == "level"
            else "pointwise 95 % paired t intervals of the difference at each time"
        )
        seeds = f"{n} seed{'s' if n != 1 else ''}"
        _caption(fig, f"{what}, {seeds} per configuration. Band: {bands}; pointwise, not a "
                 "simultaneous band over the whole run. The base of each panel is drawn wide "
                 "and pale, under the others; colours are fixed per configuration.")  # fmt: skip
        fig.tight_layout(rect=(0, 0.05, 1, 1))
        p = out / ("robustness.png" if kind == "level" else "robustness_delta.png")
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    paths.append(_costs_figure(plt, recs, present, colours, out, n))
    return paths


def _loss_series(present: list, prefix: str) -> list:
    out = []
    for c in present:
        if c.startswith(prefix + " "):
            try:
                out.append((float(c.split()[1]), c))
            except ValueError:
                continue
    return sorted(out)


def _costs_figure(plt, recs, present, colours, out, n) -> Path:
    metrics = {m.key: m for m in METRICS}
    panels = (
        ("located_mean", "Δ mean sources located over the run", True, False),
        ("redundant_listening_s", "Δ listening inside others' areas [s]", True, False),
        ("replicas_differ_fraction", "replicas differ [% of time] (log)", False, True),
    )
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.4))
    for ax, (key, ylabel, is_paired, log) in zip(axes, panels):
        m = metrics[key]
        for label, prefix, off in (("independent", "loss", -0.008), ("bursty", "bursty", 0.008)):
            xs, ys, lo, hi = [], [], [], []
            for x, c in [(0.0, "clean")] + _loss_series(present, prefix) + [(1.0, "no comm")]:
                if c not in present or (c == "no comm" and prefix == "bursty"):
                    continue
                if is_paired:
                    p = compare(recs, m, c, "clean")
                    if p is None:
                        continue
                    y, a, b = p.mean, p.lo, p.hi
                else:
                    y, h, _k = mean_ci(values(recs, m, c).values())
                    if y is None:
                        continue
                    a, b = y - (h or 0.0), y + (h or 0.0)
                xs.append(x + off)
                ys.append(y * m.scale)
                lo.append((y - a) * m.scale)
                hi.append((b - y) * m.scale)
            colour = colours.get(f"{prefix} 0.8", None)
            ax.errorbar(xs, ys, yerr=[lo, hi], marker="o", capsize=3, label=label, color=colour)
        if log and any(y > 0 for line in ax.lines for y in line.get_ydata()):
            ax.set_yscale("log")
        else:
            ax.axhline(0.0, color="#222222", lw=0.8)
        ax.set_xlabel("map-link loss rate (1 = no comm)")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    seeds = f"{n} seed{'s' if n != 1 else ''}"
    _caption(fig, f"Left and middle: paired difference to clean (same seed), mean with its 95 % "
             f"paired t interval over {seeds}. Right: mean with its 95 % t interval, log "
             "axis (clean's value is the status sampling's floor, one 0.1 s sample per "
             "detection). Bursty: Gilbert–Elliott loss, mean burst 4 messages.")  # fmt: skip
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    p = out / "robustness_costs.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p

"""Statistics and figures of the robustness sweep: means with 95 % t intervals, paired
differences to the clean configuration (same seeds), and the located-over-time curves.

Rows are the sweep's CSV rows (strings) with its header; a missing value (censored time, no
fault) is the empty string.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

#: the table's columns: (CSV column, heading, digits)
TABLE = (
    ("located", "located at the end", 2),
    ("located_mean", "mean located over the run", 2),
    ("redundant_detections", "redundant detections", 1),
    ("redundant_listening_s", "redundant listening [s]", 1),
    ("distance_mean_m", "distance per agent [m]", 0),
    ("replicas_differ_fraction", "replicas differ [% of time]", 2),
    ("replicas_differ_longest_s", "longest difference [s]", 1),
    ("map_equal_after_s", "equal again after the fault [s]", 2),
)
PAIRED = ("located", "located_mean")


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


def _num(text: str):
    return None if text == "" else float(text)


def column(rows, head, name: str, config: str) -> dict:
    """run -> the value of column ``name`` in configuration ``config`` (None when empty)."""
    c, i, r = head.index("config"), head.index(name), head.index("run")
    return {int(row[r]): _num(row[i]) for row in rows if row[c] == config}


def configurations(rows, head) -> list:
    """The configurations present, in the rows' order."""
    c = head.index("config")
    out: list = []
    for row in rows:
        if row[c] not in out:
            out.append(row[c])
    return out


def paired_diff(rows, head, name: str, config: str, base: str = "clean") -> tuple:
    """(mean, CI half-width, n) of config − base over the runs (seeds) both have."""
    a, b = column(rows, head, name, config), column(rows, head, name, base)
    d = [a[r] - b[r] for r in sorted(set(a) & set(b)) if a[r] is not None and b[r] is not None]
    return mean_ci(d)


def _cell(m, h, digits: int, scale: float = 1.0) -> str:
    if m is None:
        return ""
    if h is None:
        return f"{m * scale:.{digits}f}"
    return f"{m * scale:.{digits}f} ± {h * scale:.{digits}f}"


def format_table(rows, head) -> str:
    """The Markdown table: per configuration, runs, means ± 95 % CI, and the paired
    differences of the located counts to ``clean``."""
    cols = ["configuration", "runs"]
    for name, title, _d in TABLE:
        cols.append(title)
        if name in PAIRED:
            cols.append(f"Δ {title} vs clean")
    lines = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for config in configurations(rows, head):
        n = len(column(rows, head, "located", config))
        cells = [config, str(n)]
        for name, _title, digits in TABLE:
            vals = column(rows, head, name, config).values()
            scale = 100.0 if name == "replicas_differ_fraction" else 1.0
            m, h, _n = mean_ci(vals)
            cells.append(_cell(m, h, digits, scale))
            if name in PAIRED:
                if config == "clean":
                    cells.append("")
                else:
                    m, h, _n = paired_diff(rows, head, name, config)
                    cells.append("" if m is None else _cell(m, h, digits).replace("-", "−"))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def located_curve(rows, head, config: str, grid) -> tuple:
    """(mean, lower, upper) of the number of sources located by each time of ``grid``, over
    the runs of ``config`` (a censored time never counts)."""
    from scipy import stats

    cols = [i for i, h in enumerate(head) if h.startswith("t_located_")]
    c = head.index("config")
    counts = []
    for row in rows:
        if row[c] != config:
            continue
        times = np.asarray([float(row[i]) for i in cols if row[i] != ""])
        counts.append((times[None, :] <= np.asarray(grid)[:, None]).sum(axis=1))
    y = np.asarray(counts, dtype=float)
    m = y.mean(axis=0)
    if y.shape[0] < 2:
        return m, m, m
    h = stats.t.ppf(0.975, y.shape[0] - 1) * y.std(axis=0, ddof=1) / math.sqrt(y.shape[0])
    return m, m - h, m + h


def figures(rows, head, out_dir) -> list:
    """robustness.png (located-over-time curves with 95 % bands, four panels) and
    robustness_costs.png (paired differences and redundant work vs loss); the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    present = configurations(rows, head)
    if not present:
        return []
    d = head.index("duration_s")
    duration = max(float(r[d]) for r in rows)
    grid = np.linspace(0.0, duration, 141)
    panels = (
        ("independent loss", ["clean"] + [c for c in present if c.startswith("loss ")]),
        ("bursty loss (mean burst 4)", ["clean"] + [c for c in present if c.startswith("bursty ")]),
        (
            "partitions and no communication",
            ["clean"] + [c for c in present if c.startswith("partition") or c == "no comm"],
        ),
        ("team size (clean)", [c for c in present if c.startswith("team ")] + ["clean"]),
    )
    fig, axes = plt.subplots(2, 2, figsize=(11, 8), sharex=True, sharey=True)
    for ax, (title, names) in zip(axes.flat, panels):
        for name in [n for n in names if n in present]:
            m, lo, hi = located_curve(rows, head, name, grid)
            label = "clean (4 agents)" if name == "clean" else name
            (line,) = ax.plot(grid, m, label=label, lw=2 if name == "clean" else 1.3)
            ax.fill_between(grid, lo, hi, color=line.get_color(), alpha=0.15, lw=0)
        ax.set_title(title)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper left")
    for ax in axes[1]:
        ax.set_xlabel("sim time [s]")
    for ax in axes[:, 0]:
        ax.set_ylabel("sources located (mean, 95 % CI)")
    n = len(column(rows, head, "located", present[0]))
    fig.suptitle(f"Sources located over time ({n} paired seeds per configuration)")
    fig.tight_layout()
    p1 = out / "robustness.png"
    fig.savefig(p1, dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    metrics = (
        ("located_mean", "Δ mean sources located over the run\nvs clean (paired, 95 % CI)", True),
        ("redundant_detections", "redundant detections per run\n(mean, 95 % CI)", False),
        ("replicas_differ_fraction", "time the replicas differ [%]\n(mean, 95 % CI)", False),
    )
    for ax, (name, ylabel, paired) in zip(axes, metrics):
        scale = 100.0 if name == "replicas_differ_fraction" else 1.0
        for label, prefix, off in (("independent", "loss", -0.006), ("bursty", "bursty", 0.006)):
            xs, ys, es = [], [], []
            for loss in (0.0, 0.1, 0.3, 0.5, 0.8):
                name_c = "clean" if loss == 0 else f"{prefix} {loss:g}"
                if name_c not in present:
                    continue
                if paired:
                    m, h, _n = paired_diff(rows, head, name, name_c)
                else:
                    m, h, _n = mean_ci(column(rows, head, name, name_c).values())
                if m is None:
                    continue
                xs.append(loss + off)
                ys.append(m * scale)
                es.append((h or 0.0) * scale)
            ax.errorbar(xs, ys, yerr=es, marker="o", capsize=3, label=label)
        if "no comm" in present:
            if paired:
                m, h, _n = paired_diff(rows, head, name, "no comm")
            else:
                m, h, _n = mean_ci(column(rows, head, name, "no comm").values())
            if m is not None:
                ax.errorbar(
                    [1.0],
                    [m * scale],
                    yerr=[(h or 0) * scale],
                    fmt="s",
                    color="k",
                    capsize=3,
                    label="no comm (loss 1)",
                )
        ax.set_xlabel("map-link loss rate")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    p2 = out / "robustness_costs.png"
    fig.savefig(p2, dpi=110)
    plt.close(fig)
    return [p1, p2]

"""The audio-versus-ideal study of issue 27: the paper's Table 1 cell for the formation and
Table 2's rows for the explorers, re-run with audio sensing at three SNRs and in one reverberant
room, beside the ideal model at the paper's 1 ms loop and at the audio's 64 ms.

    python results/audio/study.py run [--groups 1,2,...] [--max-cpu S]   # resumable
    python results/audio/study.py report                                 # tables, figure, summary

``run`` appends one JSON line per finished run to ``study-runs.jsonl`` and skips the (cell, seed)
pairs already there, so a stopped session loses nothing and a rerun only adds what is missing.
Runs go in the order of :data:`PLAN` (its groups by priority, round robin over the seeds within
a group, so a stop leaves every cell of a group with about as many seeds). ``report`` builds
``study_tables.md``, ``study.png`` and ``study-summary.json`` from the lines alone.

Ideal cells run on the batch engine, audio cells on the node engine in memory (they agree
where both run: tests/test_pinned.py). A run is a function of its cell and seed; its digest is
the engine's.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RUNS = HERE / "study-runs.jsonl"
TABLES = HERE / "study_tables.md"
FIGURE = HERE / "study.png"
SUMMARY = HERE / "study-summary.json"

#: the formation's time limit [s] for every formation cell (the audio runs' cost is its bound;
#: the paper's published t_s is 251.662 s) and the ideal 64 ms cell's long check
SINGLE_LIMIT = 600.0
LONG_LIMIT = 2e4
LIMIT_T1 = 1500.0  #: the other Table 1 cells' limit (their listening phases are longer)
#: the shoebox rooms: each holds its scenario's starts, sources and microphones
ROOM_SINGLE = (-6.0, -6.0, 36.0, 46.0)  #: 42 x 52 m round the formation's path
ROOM_MULTI = (-31.0, -31.0, 31.0, 31.0)  #: 62 x 62 m round the explorers' square
RT60_SINGLE = 1.0
RT60_MULTI = 2.0  #: Sabine: a 62 m room needs ≥ 1.8 s
#: the calibrated k_θ per SNR (results/audio/calibration: pooled over 1.5–48 m; 20 dB from
#: calibration/snr20) for the explorers' DoA estimator; the formation keeps the paper's 100
K_THETA = {20.0: 293.0, 40.0: 13913.0, 60.0: 37361.0}
MULTI_SHORT = 300.0  #: the short explorers' cells' run length [s]


def _cell(
    kind, sensing, period, snr=None, room=False, m=None, limit=None, duration=None, table1=None
):
    c = {"kind": kind, "sensing": sensing, "period_ms": period, "snr_db": snr, "room": room}
    if kind == "single":
        sd2, k = table1 or (0.01, 100.0)  # Table 1's (σ_d², k_θ): estimator settings with audio
        c.update(sigma_d2=sd2, k_theta=k, time_limit=limit or SINGLE_LIMIT)
    else:
        k = 100.0 if sensing == "ideal" else K_THETA[snr]
        c.update(sigma_d2=0.01, k_theta=k, n_targets=m, duration=duration or 1000.0)
    return c


def _name(c) -> str:
    kind = "F" if c["kind"] == "single" else f"E M={c['n_targets']}"
    if c["kind"] == "single" and (c["sigma_d2"], c["k_theta"]) != (0.01, 100.0):
        kind += f" σ_d²={c['sigma_d2']:g} k_θ={c['k_theta']:g}"
    what = "ideal" if c["sensing"] == "ideal" else f"audio {c['snr_db']:g} dB"
    room = " room" if c["room"] else ""
    extra = ""
    if c["kind"] == "single" and c["time_limit"] != SINGLE_LIMIT:
        extra = f" limit {c['time_limit']:g} s"
    if c["kind"] == "multi" and c["duration"] != 1000.0:
        extra = f" {c['duration']:g} s"
    return f"{kind} {what}{room} {c['period_ms']} ms{extra}"


def _plan() -> list:
    """(group, cell, seeds): the order runs go in (cheap ideal cells first)."""
    s = "single"
    plan = [(1, _cell(s, "ideal", 1), range(20)), (1, _cell(s, "ideal", 64), range(20))]
    plan += [(1, _cell(s, "ideal", 64, limit=LONG_LIMIT), range(20))]
    for m in range(3, 9):
        plan += [(1, _cell("multi", "ideal", 1, m=m), range(10))]
        plan += [(1, _cell("multi", "ideal", 64, m=m), range(10))]
    plan += [(1, _cell("multi", "ideal", p, m=5, duration=MULTI_SHORT), range(10)) for p in (1, 64)]
    plan += [(2, _cell(s, "audio", 64, 40.0), range(10))]
    plan += [(3, _cell("multi", "audio", 64, 40.0, m=5), range(6))]
    room = _cell(s, "audio", 64, 40.0, room=True)  # ~150 CPU-s a run: two seeds, two later
    plan += [(4, room, range(2))]
    plan += [(5, _cell(s, "audio", 64, snr), range(10)) for snr in (20.0, 60.0)]
    plan += [(6, _cell("multi", "audio", 64, snr, m=5), range(3)) for snr in (20.0, 60.0)]
    plan += [(7, _cell("multi", "audio", 64, 40.0, m=m), range(6)) for m in (3, 8)]
    plan += [(8, room, range(2, 4))]
    plan += [(10, _cell("multi", "audio", 64, 40.0, m=m), range(6)) for m in (4, 6, 7)]
    for t1 in ((0.1, 100.0), (0.01, 10.0)):  # two more Table 1 cells, a longer limit
        for sensing, period in (("ideal", 1), ("ideal", 64), ("audio", 64)):
            snr = 40.0 if sensing == "audio" else None
            cell = _cell(s, sensing, period, snr, limit=LIMIT_T1, table1=t1)
            plan += [(1 if sensing == "ideal" else 9, cell, range(10 if sensing == "ideal" else 5))]
    # a room's frames by fast convolution (commit 8eb30a6, about 5 times faster): the
    # explorers in their room, the formation's room to 10 seeds, every audio row to 10 seeds
    plan += [(11, _cell("multi", "audio", 64, 40.0, room=True, m=5), range(10))]
    plan += [(12, room, range(4, 10))]
    plan += [(13, _cell("multi", "audio", 64, 40.0, m=m), range(6, 10)) for m in range(3, 9)]
    plan += [(13, _cell("multi", "audio", 64, snr, m=5), range(3, 10)) for snr in (20.0, 60.0)]
    # three more Table 1 cells, the limit long enough for audio's listening phases (σ_d² = 1:
    # 10⁴ frames a phase; k_θ = 1: 10⁴ frames for 1/K ≤ K_thresh): 11 min of audio each
    for t1, n_audio in (((0.1, 10.0), 5), ((0.01, 1.0), 3), ((1.0, 100.0), 3)):
        for sensing, period in (("ideal", 1), ("ideal", 64), ("audio", 64)):
            snr = 40.0 if sensing == "audio" else None
            cell = _cell(s, sensing, period, snr, limit=LONG_LIMIT, table1=t1)
            plan += [(1 if sensing == "ideal" else 14, cell, range(10 if snr is None else n_audio))]
    return [(g, dict(c, name=_name(c)), list(seeds)) for g, c, seeds in plan]


PLAN = _plan()
CELLS = {c["name"]: c for _, c, _ in PLAN}
SEEDS = {n: sorted({s for _, c, ss in PLAN if c["name"] == n for s in ss}) for n in CELLS}


def scenario(c: dict, seed: int):
    from soundseek.core.params import Scenario, paper_single

    if c["kind"] == "single":
        s = paper_single(seed=seed, time_limit=c["time_limit"])
    else:
        s = Scenario(seed=seed).replace(
            multi__n_targets=c["n_targets"], multi__duration=c["duration"]
        )
    s = s.replace(
        physics__control_period_ms=c["period_ms"],
        estimation__sigma_d2=c["sigma_d2"],
        estimation__k_theta=c["k_theta"],
    )
    if c["sensing"] == "audio":
        s = s.replace(sensing__mode="audio", sensing__snr_db=c["snr_db"])
        if c["room"]:
            single = c["kind"] == "single"
            s = s.replace(
                sensing__room=ROOM_SINGLE if single else ROOM_MULTI,
                sensing__rt60=RT60_SINGLE if single else RT60_MULTI,
            )
    return s


def _commit() -> str:
    """The commit the runs ran at (with "+dirty" if soundseek/ or world/ differ from it)."""
    import subprocess

    def git(*a):
        return subprocess.run(["git", *a], cwd=HERE, capture_output=True, text=True).stdout

    head = git("rev-parse", "--short", "HEAD").strip()
    return head + (
        "+dirty" if git("status", "--porcelain", "../../soundseek", "../../world") else ""
    )


COMMIT = None


def run_one(c: dict, seed: int) -> dict:
    global COMMIT
    COMMIT = COMMIT or _commit()
    from soundseek.runtime.engines import batch, memory

    s = scenario(c, seed)
    w0, c0 = time.perf_counter(), time.process_time()
    if c["sensing"] == "ideal":
        out = batch.run_single(s) if c["kind"] == "single" else batch.run_multi(s)
    else:
        out = memory.run_memory(s)
    row = {"cell": c["name"], "seed": seed}
    row.update({k: v for k, v in c.items() if k != "name"})
    for k in ("t_s", "converged", "final_distance", "switches", "located"):
        row[k] = out.get(k)
    dets = out.get("detections")
    row["detections"] = None if dets is None else len(dets)
    if c["kind"] == "multi":
        row["detected_at"] = [[round(float(x), 4) for x in d[:2]] for d in dets or []]
        row["targets"] = [[round(float(x), 4) for x in t[:2]] for t in out.get("targets") or []]
    row.update(
        sim_s=out.get("sim_time"),
        digest=out["digest"],
        wall_s=round(time.perf_counter() - w0, 2),
        cpu_s=round(time.process_time() - c0, 2),
        date=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        commit=COMMIT,
        load=round(os.getloadavg()[0], 2),
    )
    return row


def read_runs(path: Path = RUNS) -> list:
    """The runs' rows; a torn last line (a killed writer) is ignored."""
    if not path.exists():
        return []
    rows = []
    for line in path.read_text().splitlines():
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def run(args) -> None:
    groups = {int(g) for g in args.groups.split(",")} if args.groups else None
    done = {(r["cell"], r["seed"]) for r in read_runs()}
    todo = []
    for g in sorted({g for g, _, _ in PLAN}):
        if groups and g not in groups:
            continue
        cells = [(c, seeds) for gg, c, seeds in PLAN if gg == g]
        for k in range(max(len(seeds) for _, seeds in cells)):
            todo += [(c, seeds[k]) for c, seeds in cells if k < len(seeds)]
    todo = [(c, s) for c, s in todo if (c["name"], s) not in done]
    print(f"{len(todo)} runs to go", flush=True)
    spent = 0.0
    for c, seed in todo:
        if args.max_cpu and spent >= args.max_cpu:
            break
        row = run_one(c, seed)
        spent += row["cpu_s"]
        with RUNS.open("a") as f:  # one line, flushed: a kill loses at most this run
            f.write(json.dumps(row) + "\n")
        print(f"{row['cell']} seed {seed}: cpu {row['cpu_s']} s", flush=True)


# ------------------------------------------------------------------ report
def _ci(values):
    """(mean, half-width of the 95 % t interval, n)."""
    from soundseek.app.stats import mean_ci

    return mean_ci(values)


def _rate_ci(k: int, n: int) -> tuple:
    from scipy import stats

    ci = stats.binomtest(k, n).proportion_ci(0.95, method="exact")
    return ci.low, ci.high


def _f(x, digits=1) -> str:
    return "" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def _by_cell(rows) -> dict:
    out: dict = {}
    for r in sorted(rows, key=lambda r: (r["cell"], r["seed"])):
        out.setdefault(r["cell"], {})[r["seed"]] = r
    return out


def _ordered(cells: dict, kind: str) -> list:
    names = [c["name"] for _, c, _ in PLAN if c["kind"] == kind and c["name"] in cells]
    return list(dict.fromkeys(names))  # (a cell may be planned in two groups)


def _mean(runs: list, of) -> float:
    """The mean over ``runs`` of field ``of`` (or of ``of(run)``)."""
    return _ci([of(r) if callable(of) else r[of] for r in runs])[0]


def _labels(c: dict, rt60: float) -> tuple:
    """(room, SNR) of cell ``c`` as its table row says them (empty when it has none)."""
    return (f"rt60 {rt60:g} s" if c["room"] else "", f"{c['snr_db']:g} dB" if c["snr_db"] else "")


def single_table(cells: dict) -> tuple:
    head = (
        "| cell | σ_d² | k_θ | sensing | period | SNR at 1 m | room | limit | runs | converged "
        "| rate 95 % CI | t_s mean [s] | t_s 95 % CI | switches mean | final distance mean [m] "
        "| CPU s per run |\n|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    )
    lines, summary = [head], {}
    for name in _ordered(cells, "single"):
        runs = list(cells[name].values())
        c = CELLS[name]
        n, k = len(runs), sum(bool(r["converged"]) for r in runs)
        lo, hi = _rate_ci(k, n)
        m, h, _ = _ci([r["t_s"] for r in runs if r["converged"]])
        sw, fd, cpu = (_mean(runs, f) for f in ("switches", "final_distance", "cpu_s"))
        ci = "" if h is None else f"[{m - h:.1f}, {m + h:.1f}]"
        room, snr = _labels(c, RT60_SINGLE)
        lines.append(
            f"| {name} | {c['sigma_d2']:g} | {c['k_theta']:g} | {c['sensing']} "
            f"| {c['period_ms']} ms | {snr} | {room} | {c['time_limit']:g} s | {n} | {k} "
            f"| [{lo:.2f}, {hi:.2f}] | {_f(m)} | {ci} | {_f(sw, 0)} | {fd:.3g} | {_f(cpu, 1)} |"
        )
        summary[name] = {
            "runs": n,
            "converged": k,
            "rate_ci": [lo, hi],
            "t_s_mean": m,
            "t_s_ci_half": h,
            "switches_mean": sw,
            "final_distance_mean": fd,
            "cpu_s_mean": cpu,
            "time_limit_s": c["time_limit"],
        }
    return "\n".join(lines), summary


def _paired(a: dict, b: dict) -> dict | None:
    """audio − ideal located on the seeds both ran: mean, 95 % t interval, sign test, Wilcoxon."""
    from scipy import stats as st

    from soundseek.app.stats import paired

    seeds = sorted(set(a) & set(b))
    d = [a[s]["located"] - b[s]["located"] for s in seeds]
    p = paired(d, discrete=True)
    if p is None:
        return None
    nz = [x for x in d if x != 0]
    w = st.wilcoxon(nz).pvalue if nz and len(set(nz)) > 0 else 1.0
    return {
        "n": p.n,
        "up": p.up,
        "down": p.down,
        "mean": p.mean,
        "ci": [p.lo, p.hi],
        "sign_p": p.p,
        "wilcoxon_p": float(w),
    }


def multi_table(cells: dict) -> tuple:
    head = (
        "| cell | M | sensing | period | SNR at 1 m | k_θ | room | duration | runs | located mean "
        "| 95 % CI | of M | detections mean | of them false | CPU s per run |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    )
    lines, summary = [head], {}
    for name in _ordered(cells, "multi"):
        runs = list(cells[name].values())
        c = CELLS[name]
        m, h, n = _ci([r["located"] for r in runs])
        cpu, dets, false = (_mean(runs, f) for f in ("cpu_s", "detections", _false))
        ci = "" if h is None else f"[{m - h:.2f}, {m + h:.2f}]"
        room, snr = _labels(c, RT60_MULTI)
        lines.append(
            f"| {name} | {c['n_targets']} | {c['sensing']} | {c['period_ms']} ms | {snr} "
            f"| {c['k_theta']:g} | {room} | {c['duration']:g} s | {n} | {m:.2f} | {ci} "
            f"| {m / c['n_targets']:.2f} | {dets:.2f} | {false:.2f} | {_f(cpu, 1)} |"
        )
        summary[name] = {
            "runs": n,
            "located_mean": m,
            "located_ci_half": h,
            "detections_mean": dets,
            "false_detections_mean": false,
            "cpu_s_mean": cpu,
        }
    return "\n".join(lines), summary


def _false(r: dict) -> int:
    """Detections farther than r_tt = 1.5 m from every source."""
    tg = np.asarray(r["targets"], dtype=float).reshape(-1, 2)
    n = 0
    for d in r["detected_at"]:
        n += not (np.hypot(*(tg - np.asarray(d)).T) <= 1.5).any()
    return n


def _baselines(c: dict) -> list:
    """The ideal cells an audio explorers' cell is compared with (same M and duration)."""
    out = []
    for p in (64, 1):
        b = dict(c, sensing="ideal", period_ms=p, snr_db=None, room=False, k_theta=100.0)
        out.append(_name(b))
    if c["room"]:  # the room against the same SNR anechoic
        out.insert(0, _name(dict(c, room=False)))
    return out


def pairs_table(cells: dict) -> tuple:
    head = (
        "| audio cell | against | seeds | differ (↑ ↓) | mean difference | 95 % CI "
        "| sign test p | Wilcoxon p |\n|---|---|---|---|---|---|---|---|"
    )
    lines, summary = [head], {}
    audio = [n for n in _ordered(cells, "multi") if CELLS[n]["sensing"] == "audio"]
    for name in audio:
        for base in _baselines(CELLS[name]):
            if base not in cells:
                continue
            p = _paired(cells[name], cells[base])
            if p is None:
                continue
            lines.append(
                f"| {name} | {base} | {p['n']} | {p['up'] + p['down']} ({p['up']}↑ "
                f"{p['down']}↓) | {p['mean']:+.2f} | [{p['ci'][0]:+.2f}, {p['ci'][1]:+.2f}] "
                f"| {p['sign_p']:.3g} | {p['wilcoxon_p']:.3g} |"
            )
            summary[f"{name} vs {base}"] = p
    # pooled over the rows: audio 40 dB anechoic 1000 s against ideal 64 ms, pairs (M, seed)
    a, b = {}, {}
    for name in audio:
        c = CELLS[name]
        if c["snr_db"] == 40.0 and not c["room"] and c["duration"] == 1000.0:
            base = _baselines(c)[0]
            for s, r in cells[name].items():
                if s in cells.get(base, {}):
                    a[(c["n_targets"], s)], b[(c["n_targets"], s)] = r, cells[base][s]
    p = _paired(a, b)
    if p is not None:
        lines.append(
            f"| E audio 40 dB 64 ms, every M | E ideal 64 ms, same M | {p['n']} "
            f"| {p['up'] + p['down']} ({p['up']}↑ {p['down']}↓) | {p['mean']:+.2f} "
            f"| [{p['ci'][0]:+.2f}, {p['ci'][1]:+.2f}] | {p['sign_p']:.3g} "
            f"| {p['wilcoxon_p']:.3g} |"
        )
        summary["pooled audio 40 dB vs ideal 64 ms"] = p
    return "\n".join(lines), summary


def tables(rows) -> tuple:
    """(markdown, summary dict) of the runs' rows."""
    cells = _by_cell(rows)
    t1, s1 = single_table(cells)
    t2, s2 = multi_table(cells)
    t3, s3 = pairs_table(cells)
    cpu = sum(r["cpu_s"] for r in rows)
    audio_cpu = sum(r["cpu_s"] for r in rows if r["sensing"] == "audio")
    text = (
        "## Formation (Table 1's cells: the published σ_d² = 0.01, k_θ = 100, and five more)"
        f"\n\n{t1}\n\n"
        "## Explorers (Table 2's rows: sources located of M)\n\n"
        f"{t2}\n\n"
        "## Explorers: audio against ideal on the same seeds (sources located, audio − ideal)\n\n"
        f"{t3}\n\n"
        f"{len(rows)} runs, {cpu:.0f} CPU s in all ({audio_cpu:.0f} CPU s in the audio runs).\n"
    )
    summary = {
        "runs": len(rows),
        "cpu_s": cpu,
        "audio_cpu_s": audio_cpu,
        "single": s1,
        "multi": s2,
        "paired": s3,
    }
    return text, summary


def figure(rows, path: Path = FIGURE) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = _by_cell(rows)
    fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(14, 4.2), width_ratios=[1.2, 1.3, 1])
    names = [n for n in _ordered(cells, "single") if CELLS[n]["time_limit"] == SINGLE_LIMIT]
    for i, name in enumerate(names):
        runs = list(cells[name].values())
        ts = [r["t_s"] for r in runs if r["converged"]]
        a1.scatter([i] * len(ts), ts, s=12, color="tab:blue", alpha=0.6)
        if len(ts) >= 2:
            m, h, _ = _ci(ts)
            a1.errorbar(i + 0.15, m, yerr=h, fmt="o", color="k", capsize=3)
        a1.annotate(f"{len(ts)}/{len(runs)}", (i, SINGLE_LIMIT * 0.97), ha="center", fontsize=8)
    a1.set_xticks(range(len(names)), [n[2:] for n in names], rotation=30, ha="right", fontsize=7)
    a1.set(ylabel="t_s [s] (converged runs; n/N converged)", ylim=(0, SINGLE_LIMIT))
    a1.set_title("formation: σ_d² = 0.01, k_θ = 100", fontsize=9)
    styles = {
        ("ideal", 1): ("ideal 1 ms", "tab:gray", "s"),
        ("ideal", 64): ("ideal 64 ms", "k", "o"),
        ("audio", 64): ("audio 40 dB 64 ms", "tab:red", "D"),
    }
    for (sensing, period), (label, colour, marker) in styles.items():
        pts = []
        for name in _ordered(cells, "multi"):
            c = CELLS[name]
            if (c["sensing"], c["period_ms"]) != (sensing, period) or c["room"]:
                continue
            if c["duration"] != 1000.0 or (sensing == "audio" and c["snr_db"] != 40.0):
                continue
            m, h, _ = _ci([r["located"] for r in cells[name].values()])
            pts.append((c["n_targets"], m, h or 0.0))
        if pts:
            x, y, e = zip(*sorted(pts))
            dx = {"ideal 1 ms": -0.1, "ideal 64 ms": 0.0}.get(label, 0.1)
            a2.errorbar(np.add(x, dx), y, yerr=e, fmt=marker + "-", color=colour, label=label,
                        capsize=3, ms=4)  # fmt: skip
    a2.plot([3, 8], [3, 8], ":", color="0.7", label="all M")
    a2.set(xlabel="sources M", ylabel="located in 1000 s (mean, 95 % CI)")
    a2.set_title("explorers (Table 2)", fontsize=9)
    a2.legend(fontsize=7)
    m5 = [
        n
        for n in _ordered(cells, "multi")
        if CELLS[n]["n_targets"] == 5
        and (CELLS[n]["sensing"] == "audio" or CELLS[n]["period_ms"] == 64)
    ]
    short = {CELLS[n]["duration"] for n in m5 if CELLS[n]["sensing"] == "audio"}
    m5 = [n for n in m5 if CELLS[n]["duration"] in short]  # a baseline only beside its audio
    for i, name in enumerate(m5):
        v = [r["located"] for r in cells[name].values()]
        jitter = np.linspace(-0.15, 0.15, len(v)) if len(v) > 1 else np.zeros(1)
        a3.scatter(i + jitter, v, s=12, color="tab:green", alpha=0.7)
        m, h, _ = _ci(v)
        a3.errorbar(i + 0.25, m, yerr=h or 0.0, fmt="o", color="k", capsize=3, ms=4)
    a3.set_xticks(range(len(m5)), [n[6:] for n in m5], rotation=30, ha="right", fontsize=7)
    a3.set(ylabel="located of 5 (runs, mean, 95 % CI)", ylim=(-0.3, 5.3))
    a3.set_title("explorers, M = 5, by SNR and room", fontsize=9)
    n = len(rows)
    fig.suptitle(f"audio sensing against the ideal model: {n} runs (study-runs.jsonl)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def report(args) -> None:
    rows = read_runs()
    text, summary = tables(rows)
    TABLES.write_text(text)
    SUMMARY.write_text(json.dumps(summary, indent=1) + "\n")
    figure(rows)
    print(text)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run what is missing, appending to study-runs.jsonl")
    r.add_argument("--groups", help="only these groups of PLAN, e.g. 1,2")
    r.add_argument("--max-cpu", type=float, help="stop after this many CPU seconds")
    sub.add_parser("report", help="tables, figure and summary from study-runs.jsonl")
    args = ap.parse_args(argv)
    (run if args.cmd == "run" else report)(args)


if __name__ == "__main__":
    sys.exit(main())

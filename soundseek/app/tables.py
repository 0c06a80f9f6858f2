"""The paper's two result tables, reproduced with the batch engine, in parallel over cores.

Table 1: convergence time t_s of the single-source formation over σ_d² × k_θ.
Table 2: mean number of located targets by four explorers over 10 runs of 1000 s, 3…8 targets.
"""

from __future__ import annotations

import csv
from pathlib import Path

from soundseek.app.progress import Progress
from soundseek.core.params import paper_multi, paper_single
from soundseek.runtime.engines import batch

SIGMAS = (0.01, 0.1, 1.0, 10.0, 100.0)
KAPPAS = (100.0, 10.0, 1.0)
TABLE1_HEADER = ["sigma_d2", "k_theta", "seed", "t_s", "switches", "converged"]
TABLE2_HEADER = ["targets", "run", "seed", "located", "detections"]


def parse_cells(text: str) -> list:
    """'0.01:100,1:10' -> [(0.01, 100.0), (1.0, 10.0)] with clear errors."""
    cells = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        try:
            s2, k = part.split(":")
            cell = (float(s2), float(k))
        except ValueError:
            raise ValueError(f"bad cell {part!r}: expected SIGMA_D2:K_THETA, e.g. 0.01:100")
        if not all(v > 0 and v != float("inf") for v in cell):
            raise ValueError(f"bad cell {part!r}: both values must be positive and finite")
        cells.append(cell)
    if not cells:
        raise ValueError("no cells given")
    return cells


def parse_targets(text: str) -> list:
    """'5' -> [5]; '3-8' -> [3, ..., 8]."""
    try:
        if "-" in text:
            lo, hi = (int(v) for v in text.split("-", 1))
        else:
            lo = hi = int(text)
    except ValueError:
        raise ValueError(f"bad --targets {text!r}: expected N or A-B, e.g. 3-8")
    if lo < 1 or hi < lo or hi > 1000:
        raise ValueError(f"bad --targets {text!r}: need 1 <= A <= B <= 1000")
    return list(range(lo, hi + 1))


def _table1_job(args):
    s2, k, seed, sampler, time_limit = args
    r = batch.run_single(paper_single(s2, k, seed=seed, doa_noise=sampler, time_limit=time_limit))
    return s2, k, seed, r["t_s"], r["switches"], r["converged"], r["sim_time"]


def _table2_job(args):
    n, run, seed = args
    r = batch.run_multi(paper_multi(n, seed=seed))
    return n, run, seed, r["located"], len(r["detections"]), r["sim_time"]


def _pool_map(fn, jobs, n_jobs, label, cluster=None):
    """fn over jobs on local processes or a Dask cluster (:mod:`soundseek.runtime.engines.pool`); the
    results in the jobs' order."""
    from soundseek.runtime.engines.pool import open_pool
    from soundseek.runtime.processes.kernel_cache import drop_stale_kernels

    drop_stale_kernels()  # (numba does not see a callee's edit in a cached caller)
    pool = open_pool(cluster, n_jobs)
    prog = Progress(len(jobs), f"{label} [{pool.workers()} workers]")
    got = {}
    sim = 0.0
    try:
        for i, res in pool.run(fn, jobs):
            got[i] = res
            sim += res[-1]
            prog.label = f"{label} [{pool.workers()} workers]"
            prog.update(len(got), sim)
    finally:
        prog.close()
        pool.close()
    return [got[i] for i in range(len(jobs))]


def table1(
    out_dir,
    seeds: int = 1,
    cells=None,
    sampler: str = "wrapped-normal",
    jobs=None,
    time_limit: float = 2e4,
    first_seed: int = 0,
    cluster: str | None = None,
) -> list:
    cells = cells or [(s2, k) for s2 in SIGMAS for k in KAPPAS]
    work = [(s2, k, first_seed + i, sampler, time_limit) for s2, k in cells for i in range(seeds)]
    rows = _pool_map(_table1_job, work, jobs, "table1", cluster)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "table1.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(TABLE1_HEADER)
        for s2, k, seed, t_s, sw, conv, _sim in rows:
            w.writerow([s2, k, seed, "" if t_s is None else f"{t_s:.3f}", sw, int(conv)])
    return rows


def format_table1(rows) -> str:
    """The paper's layout: σ_d² down, k_θ across, mean t_s over seeds ('n.c.' if any failed)."""
    kappas = sorted({r[1] for r in rows}, reverse=True)
    sigmas = sorted({r[0] for r in rows})
    lines = ["t_s [s]   " + "".join(f"{'k=' + format(k, 'g'):>14}" for k in kappas)]
    for s2 in sigmas:
        cells = []
        for k in kappas:
            sel = [r for r in rows if r[0] == s2 and r[1] == k]
            if not sel:
                cells.append(f"{'':>14}")
            elif all(r[5] for r in sel):
                cells.append(f"{sum(r[3] for r in sel) / len(sel):>14.3f}")
            else:
                cells.append(f"{'n.c.':>14}")
        lines.append(f"s2={s2:<7g}" + "".join(cells))
    return "\n".join(lines)


def table2(out_dir, runs: int = 10, targets=None, seed: int = 0, jobs=None, cluster=None) -> list:
    targets = targets or list(range(3, 9))
    work = [(n, run, seed + run) for n in targets for run in range(runs)]
    rows = _pool_map(_table2_job, work, jobs, "table2", cluster)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "table2.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(TABLE2_HEADER)
        for n, run, s, loc, dets, _sim in rows:
            w.writerow([n, run, s, loc, dets])
    return rows


def format_table2(rows) -> str:
    lines = ["targets  mean located  (runs)"]
    for n in sorted({r[0] for r in rows}):
        sel = [r[3] for r in rows if r[0] == n]
        lines.append(f"{n:>7}  {sum(sel) / len(sel):>12.2f}  ({len(sel)})")
    return "\n".join(lines)

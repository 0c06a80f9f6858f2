"""Speed of the paper's two tables: the project's batch engine against a naive per-step loop.

    python benchmarks/bench_tables.py [--quick] [--jobs N] [--json out.json]

In one run it

1. compiles the numba kernels from scratch in a subprocess with an empty cache (the one-off
   compile time), then warms this process's cache with one tiny run of each scenario;
2. measures the plain-Python loop of ``benchmarks/naive.py`` (median CPU time per step of
   ``--reps`` runs of ``--steps`` steps each; CPU rather than wall time, so that other processes
   holding the core do not inflate it; the wall medians are printed too): the formation in a listening window and in a moving window (which
   give its cost per listening tick and per moving tick), and the four explorers for each
   number of targets;
3. runs the project's full Table 1 (15 cells, time limit 2e4 s) and Table 2 (6 × 10 runs) with
   ``soundseek.app.tables`` in a temporary directory, timing wall and CPU seconds (self + children,
   from ``resource.getrusage``), and reads the simulated steps from the rows (sim time / 1 ms);
4. projects the naive loop's time for the same work: Table 1 per cell as listening steps × cost
   per listening tick + moving steps × cost per moving tick (the listening steps of each cell come
   from its switch times, re-run untimed with ``batch.run_single``), Table 2 per row as steps ×
   the explorers' cost for that number of targets;
5. prints the naive cost, projections, the project's times, the ratios naive/project (wall and
   CPU) and whether the 10× goal is met, and a markdown table of the same.

``--quick`` runs 2 cells and 6 runs (smoke test). The naive loop is single-threaded, so its
projected time is CPU seconds and equally its wall time on one idle core; the wall ratio compares
it with the project's wall time on all cores (so it depends on the core count and on the load of
the machine), the CPU ratio is the like-for-like per-core speed-up. The goal is met when both
ratios are at least 10.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import naive  # noqa: E402

TS = 1e-3
GOAL = 10.0
QUICK_CELLS = [(0.01, 100.0), (1.0, 10.0)]
QUICK_TARGETS = [3, 8]
QUICK_RUNS = 3

_WARM_CODE = r"""
import time
t0 = time.perf_counter()
from soundseek.runtime.engines import batch
from soundseek.core.params import paper_multi, paper_single
t1 = time.perf_counter()
batch.run_single(paper_single(0.01, 100.0, time_limit=1.0))
batch.run_multi(paper_multi(3).replace(multi__duration=1.0))
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def cpu_seconds() -> float:
    """User + system CPU of this process and of its waited-for children."""
    total = 0.0
    for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN):
        r = resource.getrusage(who)
        total += r.ru_utime + r.ru_stime
    return total


def cold_compile() -> dict:
    """Compile every kernel of a tiny run of each scenario with an empty numba cache."""
    with tempfile.TemporaryDirectory(prefix="numba-cold-") as d:
        env = dict(os.environ, NUMBA_CACHE_DIR=d)
        t = time.perf_counter()
        out = subprocess.run(
            [sys.executable, "-c", _WARM_CODE], env=env, capture_output=True, text=True, check=True
        )
        total = time.perf_counter() - t
    imp, comp = (float(v) for v in out.stdout.split())
    return {"process": total, "import": imp, "compile_and_run": comp}


def warm_cache() -> float:
    """One tiny run of each scenario in this process (compiles or loads the cached kernels; the
    table workers are forked from this process and inherit them)."""
    t = time.perf_counter()
    from soundseek.core.params import paper_multi, paper_single
    from soundseek.runtime.engines import batch

    batch.run_single(paper_single(0.01, 100.0, time_limit=1.0))
    batch.run_multi(paper_multi(3).replace(multi__duration=1.0))
    return time.perf_counter() - t


# ---------------------------------------------------------------------------------------------
# the naive loop
# ---------------------------------------------------------------------------------------------


def _median_run(fn, reps: int, steps: int) -> dict:
    """Median cost per step over ``reps`` runs, in CPU time of this process (the naive loop is
    single-threaded; CPU time does not count the time other processes hold the core)."""
    runs = [fn(seed, steps) for seed in range(reps)]
    per = [r["cpu"] / r["steps"] for r in runs]
    wall = [r["wall"] / r["steps"] for r in runs]
    return {
        "us_per_step": statistics.median(per) * 1e6,
        "us_per_step_all": [p * 1e6 for p in per],
        "wall_us_per_step": statistics.median(wall) * 1e6,
        "runs": runs,
    }


def naive_costs(reps: int, steps: int, targets) -> dict:
    # formation, listening window: σ_d² = 100 listens 1e6 samples per phase, so every tick of the
    # window listens; moving window: the golden cell listens 101 ticks and then moves ~35 m
    listen = _median_run(lambda seed, n: naive.naive_single(100.0, 1.0, seed, n), reps, steps)
    move = _median_run(lambda seed, n: naive.naive_single(0.01, 100.0, seed, n), reps, steps)
    c_l = listen["us_per_step"]
    lt = statistics.mean(r["listen_ticks"] for r in move["runs"])
    assert all(r["listen_ticks"] == r["steps"] for r in listen["runs"])
    c_m = (move["us_per_step"] * steps - lt * c_l) / (steps - lt)
    out = {
        "formation_listen_us": c_l,
        "formation_move_us": c_m,
        "formation_move_window_us": move["us_per_step"],
        "formation_move_window_listen_ticks": lt,
        "formation_listen_all": listen["us_per_step_all"],
        "formation_move_all": move["us_per_step_all"],
        "formation_wall_us": [listen["wall_us_per_step"], move["wall_us_per_step"]],
        "explorers_us": {},
        "explorers_wall_us": {},
        "explorers_all": {},
        "explorers_listen_fraction": {},
    }
    for n in targets:
        m = _median_run(lambda seed, k, n=n: naive.naive_multi(n, seed, k), reps, steps)
        out["explorers_us"][n] = m["us_per_step"]
        out["explorers_all"][n] = m["us_per_step_all"]
        out["explorers_wall_us"][n] = m["wall_us_per_step"]
        out["explorers_listen_fraction"][n] = statistics.mean(
            r["listen_agent_ticks"] / (4 * r["steps"]) for r in m["runs"]
        )
    return out


def naive_golden() -> dict:
    """The naive loop's full golden-cell run (a cross-check of t_s and of the projection)."""
    r = naive.naive_single(0.01, 100.0, 0)
    r.pop("phases")
    return r


def naive_full_explorers(n: int = 5) -> dict:
    """One full 1000 s naive explorers run (checks that the windows' cost holds over a run)."""
    r = naive.naive_multi(n, 0)
    return {
        "n_targets": n,
        "steps": r["steps"],
        "wall": r["wall"],
        "cpu": r["cpu"],
        "us_per_step": r["cpu"] / r["steps"] * 1e6,
        "located": r["located"],
        "listen_fraction": r["listen_agent_ticks"] / (4 * r["steps"]),
    }


# ---------------------------------------------------------------------------------------------
# the project's tables
# ---------------------------------------------------------------------------------------------


def run_project(quick: bool, jobs) -> dict:
    from soundseek.app import tables

    cells = QUICK_CELLS if quick else None
    targets = QUICK_TARGETS if quick else None
    runs = QUICK_RUNS if quick else 10
    out = {}
    with tempfile.TemporaryDirectory(prefix="bench-tables-") as d:
        c0, w0 = cpu_seconds(), time.perf_counter()
        rows1 = tables.table1(Path(d) / "t1", cells=cells, jobs=jobs, time_limit=2e4)
        w1, c1 = time.perf_counter(), cpu_seconds()
        rows2 = tables.table2(Path(d) / "t2", runs=runs, targets=targets, jobs=jobs)
        w2, c2 = time.perf_counter(), cpu_seconds()
    out["table1"] = {
        "rows": [list(r) for r in rows1],
        "wall": w1 - w0,
        "cpu": c1 - c0,
        "steps": sum(int(round(r[-1] / TS)) for r in rows1),
        "text": tables.format_table1(rows1),
    }
    out["table2"] = {
        "rows": [list(r) for r in rows2],
        "wall": w2 - w1,
        "cpu": c2 - c1,
        "steps": sum(int(round(r[-1] / TS)) for r in rows2),
        "text": tables.format_table2(rows2),
    }
    return out


def listening_steps(row) -> int:
    """Listening steps of a Table 1 cell, from its switch times (untimed re-run; deterministic)."""
    from soundseek.core.params import paper_single
    from soundseek.runtime.engines import batch

    s2, k, seed = row[0], row[1], row[2]
    r = batch.run_single(paper_single(s2, k, seed=seed, time_limit=2e4))
    if abs(r["sim_time"] - row[-1]) > 1e-9:
        raise RuntimeError(f"re-run of cell {s2}:{k} differs from the table's row")
    edges = [0.0] + list(r["switch_times"]) + [r["sim_time"]]
    # listening at the start; switch 1 → movement, switch 2 → listening, ...
    listen = sum(edges[i + 1] - edges[i] for i in range(0, len(edges) - 1, 2))
    return int(round(listen / TS))


# ---------------------------------------------------------------------------------------------


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 cells and 6 runs (smoke test)")
    ap.add_argument("--jobs", type=int, default=None, help="worker processes (default: all cores)")
    ap.add_argument("--reps", type=int, default=5, help="naive repetitions per measurement (>= 5)")
    ap.add_argument(
        "--steps",
        type=int,
        default=None,
        help="naive steps per repetition (default 20000; 5000 with --quick)",
    )
    ap.add_argument(
        "--no-cold-compile",
        action="store_true",
        help="skip the from-scratch numba compile in a subprocess",
    )
    ap.add_argument("--json", type=Path, default=None, help="also write the results here")
    ap.add_argument(
        "--repeats",
        type=int,
        default=1,
        help="runs of the project's tables (their wall and CPU times: medians)",
    )
    args = ap.parse_args(argv)
    if args.reps < 5:
        ap.error("--reps must be at least 5")
    steps = args.steps or (5000 if args.quick else 20000)
    t_start = time.perf_counter()
    ncores = os.cpu_count() or 1
    jobs_used = args.jobs or ncores
    print(
        f"# bench_tables ({'quick' if args.quick else 'full'}), {platform.python_implementation()} "
        f"{platform.python_version()}, {ncores} cores, jobs={jobs_used}, load average "
        f"{os.getloadavg()[0]:.2f} (other processes share the cores)",
        flush=True,
    )

    res = {
        "quick": args.quick,
        "cores": ncores,
        "jobs": jobs_used,
        "naive_steps": steps,
        "naive_reps": args.reps,
    }
    if not args.no_cold_compile:
        res["cold_compile"] = cold_compile()
        cc = res["cold_compile"]
        print(
            f"numba compile from an empty cache: {cc['compile_and_run']:.2f} s "
            f"(+ {cc['import']:.2f} s import; {cc['process']:.2f} s for the process)",
            flush=True,
        )
    res["warm_s"] = warm_cache()
    print(f"cache warm-up in this process: {res['warm_s']:.2f} s", flush=True)

    targets = QUICK_TARGETS if args.quick else list(range(3, 9))
    t = time.perf_counter()
    nc = naive_costs(args.reps, steps, targets)
    res["naive"] = nc
    print(
        f"naive loop ({args.reps} × {steps} steps, median CPU time per step; "
        f"{time.perf_counter() - t:.1f} s):",
        flush=True,
    )
    print(
        f"  formation listening tick  {nc['formation_listen_us']:8.2f} µs/step "
        f"(wall: {nc['formation_wall_us'][0]:.2f})",
        flush=True,
    )
    print(
        f"  formation moving tick     {nc['formation_move_us']:8.2f} µs/step "
        f"(window from the start: {nc['formation_move_window_us']:.2f} µs/step, "
        f"{nc['formation_move_window_listen_ticks']:.0f} listening ticks; wall: "
        f"{nc['formation_wall_us'][1]:.2f})"
    )
    for n in targets:
        print(
            f"  explorers, {n} targets      {nc['explorers_us'][n]:8.2f} µs/step "
            f"(wall: {nc['explorers_wall_us'][n]:.2f}; listening "
            f"{100 * nc['explorers_listen_fraction'][n]:.1f} % of agent-ticks)"
        )

    t = time.perf_counter()
    gold = naive_golden()
    res["naive_golden"] = gold
    print(
        f"naive golden cell (σ_d²=0.01, k_θ=100, seed 0): t_s = {gold['t_s']} s, "
        f"{gold['switches']} switches, {gold['steps']} steps in {gold['cpu']:.2f} CPU-s "
        f"({gold['cpu'] / gold['steps'] * 1e6:.2f} µs/step; wall {gold['wall']:.2f} s)",
        flush=True,
    )
    pred = (
        gold["listen_ticks"] * nc["formation_listen_us"]
        + (gold["steps"] - gold["listen_ticks"]) * nc["formation_move_us"]
    ) * 1e-6
    print(f"  projection check: the listening/moving costs predict {pred:.2f} CPU-s for it")
    if not args.quick:
        full = naive_full_explorers(5)
        res["naive_full_explorers"] = full
        print(
            f"naive full explorers run (5 targets, 1000 s): {full['cpu']:.2f} CPU-s, "
            f"{full['us_per_step']:.2f} µs/step, located {full['located']}, listening "
            f"{100 * full['listen_fraction']:.2f} % of agent-ticks",
            flush=True,
        )

    runs = []
    for i in range(max(1, args.repeats)):
        print(
            f"running the project's tables (run {i + 1}/{max(1, args.repeats)}) ... "
            f"[load {os.getloadavg()[0]:.2f}]",
            flush=True,
        )
        runs.append(run_project(args.quick, args.jobs))
        for name in ("table1", "table2"):
            print(
                f"  {name}: {runs[-1][name]['wall']:.1f} s wall, {runs[-1][name]['cpu']:.1f} CPU-s",
                flush=True,
            )
    proj = runs[0]
    for name in ("table1", "table2"):  # the rows are the same every run: a pure function
        for field in ("wall", "cpu"):
            vals = [r[name][field] for r in runs]
            proj[name][field + "_all"] = vals
            proj[name][field] = statistics.median(vals)
    proj["repeats"] = len(runs)
    res["project"] = proj
    t1, t2 = proj["table1"], proj["table2"]
    print(t1["text"])
    print(t2["text"], flush=True)

    # naive projections
    t = time.perf_counter()
    n1_cpu = 0.0
    listen_total = 0
    for row in t1["rows"]:
        st = int(round(row[-1] / TS))
        ls = listening_steps(row)
        listen_total += ls
        n1_cpu += (ls * nc["formation_listen_us"] + (st - ls) * nc["formation_move_us"]) * 1e-6
    t1["listen_steps"] = listen_total
    n2_cpu = sum(int(round(r[-1] / TS)) * nc["explorers_us"][r[0]] * 1e-6 for r in t2["rows"])
    print(f"(listening steps of Table 1 from the switch times: {time.perf_counter() - t:.1f} s)")
    golden_row = next((r for r in t1["rows"] if r[0] == 0.01 and r[1] == 100.0), None)

    summary = []
    for name, tab, ncpu, what in (
        ("Table 1", t1, n1_cpu, f"{len(t1['rows'])} cells"),
        ("Table 2", t2, n2_cpu, f"{len(t2['rows'])} runs"),
    ):
        r_wall = ncpu / tab["wall"]
        r_cpu = ncpu / tab["cpu"]
        summary.append(
            {
                "table": name,
                "what": what,
                "steps": tab["steps"],
                "naive_us_per_step": ncpu / tab["steps"] * 1e6,
                "naive_cpu": ncpu,
                "project_wall": tab["wall"],
                "project_cpu": tab["cpu"],
                "project_us_per_step_cpu": tab["cpu"] / tab["steps"] * 1e6,
                "ratio_wall": r_wall,
                "ratio_cpu": r_cpu,
                "goal_met": r_wall >= GOAL and r_cpu >= GOAL,
            }
        )
    res["summary"] = summary
    tot_naive = n1_cpu + n2_cpu
    tot_wall = t1["wall"] + t2["wall"]
    tot_cpu = t1["cpu"] + t2["cpu"]
    res["total"] = {
        "naive_cpu": tot_naive,
        "project_wall": tot_wall,
        "project_cpu": tot_cpu,
        "ratio_wall": tot_naive / tot_wall,
        "ratio_cpu": tot_naive / tot_cpu,
    }

    print()
    for s in summary:
        print(f"{s['table']} ({s['what']}, {s['steps']:,} steps of 1 ms):")
        print(
            f"  naive (projected, 1 core): {s['naive_cpu']:10.1f} CPU-s  "
            f"({s['naive_us_per_step']:.2f} µs/step)"
        )
        print(
            f"  project:                   {s['project_wall']:10.1f} s wall, "
            f"{s['project_cpu']:.1f} CPU-s ({s['project_us_per_step_cpu']:.3f} CPU-µs/step)"
        )
        print(
            f"  naive/project:             {s['ratio_wall']:10.1f}× wall, {s['ratio_cpu']:.1f}× CPU"
            f"  -> ≥{GOAL:g}× goal {'MET' if s['goal_met'] else 'NOT met'}"
        )
    tt = res["total"]
    print(
        f"Both tables: naive {tt['naive_cpu']:.1f} CPU-s vs project {tt['project_wall']:.1f} s "
        f"wall / {tt['project_cpu']:.1f} CPU-s: {tt['ratio_wall']:.1f}× wall, "
        f"{tt['ratio_cpu']:.1f}× CPU"
    )
    if golden_row is not None:
        dev = 100 * (gold["t_s"] - golden_row[3]) / golden_row[3] if gold["t_s"] else float("nan")
        print(
            f"Cross-check, golden cell t_s: naive {gold['t_s']} s, project {golden_row[3]:.3f} s "
            f"({dev:+.2f} %), paper 251.662 s"
        )

    # markdown
    mode = "quick" if args.quick else "full"
    md = [
        "",
        f"| {mode} run, {ncores} cores, jobs={jobs_used}, median of {proj['repeats']} | "
        "steps (1 ms) | naive µs/step | "
        "naive projected [CPU-s] | project wall [s] | project CPU [s] | naive/project wall "
        "| naive/project CPU | ≥10× |",
        "|---|---:|---:|---:|---:|---:|---:|---:|:-:|",
    ]
    for s in summary:
        md.append(
            f"| {s['table']} ({s['what']}) | {s['steps']:,} | {s['naive_us_per_step']:.2f} | "
            f"{s['naive_cpu']:.1f} | {s['project_wall']:.1f} | {s['project_cpu']:.1f} | "
            f"{s['ratio_wall']:.1f}× | {s['ratio_cpu']:.1f}× | "
            f"{'yes' if s['goal_met'] else 'no'} |"
        )
    md.append(
        f"| both | {t1['steps'] + t2['steps']:,} | "
        f"{tot_naive / (t1['steps'] + t2['steps']) * 1e6:.2f} | {tot_naive:.1f} | "
        f"{tot_wall:.1f} | {tot_cpu:.1f} | {tt['ratio_wall']:.1f}× | {tt['ratio_cpu']:.1f}× | "
        f"{'yes' if tt['ratio_wall'] >= GOAL and tt['ratio_cpu'] >= GOAL else 'no'} |"
    )
    md.append("")
    md.append("| naive loop (plain Python, 1 ms step) | µs/step |")
    md.append("|---|---:|")
    md.append(f"| formation, listening tick | {nc['formation_listen_us']:.2f} |")
    md.append(f"| formation, moving tick | {nc['formation_move_us']:.2f} |")
    for n in targets:
        md.append(f"| explorers, {n} targets | {nc['explorers_us'][n]:.2f} |")
    comp = res.get("cold_compile")
    md.append("")
    md.append(
        (
            f"numba compile from an empty cache: {comp['compile_and_run']:.1f} s; "
            if comp
            else "numba compile: not measured; "
        )
        + f"cache warm-up {res['warm_s']:.2f} s (both excluded from the table times)."
    )
    print("\n".join(md))
    res["bench_wall"] = time.perf_counter() - t_start
    print(
        f"\nbenchmark wall time: {res['bench_wall']:.1f} s; load average now "
        f"{os.getloadavg()[0]:.2f}"
    )
    if args.json:
        args.json.write_text(json.dumps(res, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The quick start's run, before and after, side by side: `soundseek run --scenario multi`.

For each tree (``--before REV``, exported with ``git archive``, and this checkout or
``--after REV``) it runs
``python -m soundseek run --scenario multi --bus BUS --duration D`` as a child process with that
tree first on ``PYTHONPATH``, alternating the trees run by run (A B A B ...), and reports per run
the wall time, the CPU time (user + sys, of every process of the run) per control period (and,
over Zenoh, each process's: the world, an agent, the ground station, the router, the launcher),
the peak resident memory, the load average at its start and end, and the run's digest (both trees
must give the same one). Then, optional parts:

* ``--profile SECONDS``: one cProfile run per tree (``--bus memory``, that many sim seconds):
  the share of each stage of the profiled time (decode, receiver guards, the agents' tick, the
  world, the ground station's own path, the engine and the rest);
* ``--long SECONDS``: one long ``--bus memory`` run per tree, its resident memory sampled from
  ``/proc/<pid>/status`` every second: the memory at each tenth of the run and the growth per
  sim second over its second half (a run whose memory is flat in its length grows by ~0).

Each tree is warmed up first (a 5 s run: numba's cache for that tree's files; the exported
tree is kept in the temporary directory, ``soundseek-tree-<commit>``, for the next run). Medians are over
``--repeats``; ratios are after / before of the medians.

    python benchmarks/bench_quickstart.py                          # memory bus, 3 x 1000 s
    python benchmarks/bench_quickstart.py --repeats 5 --profile 100 --long 2700
    python benchmarks/bench_quickstart.py --bus zenoh --repeats 1
"""

from __future__ import annotations

import argparse
import json
import os
import pstats
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))
from common import cpu_s, descendants, loadavg, role  # noqa: E402

#: the tree before issue 29's work (the default ``--before``)
BEFORE = "37dd5fe"
PERIOD_S = 0.01  #: the default control period


def export(rev: str) -> Path:
    """The tree of ``rev`` (git archive) for a child process's PYTHONPATH, in a folder of the
    temporary directory kept between runs (numba's cache of that tree stays with it)."""
    sha = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", rev], check=True, capture_output=True, text=True
    ).stdout.strip()
    dest = Path(tempfile.gettempdir()) / f"soundseek-tree-{sha[:12]}"
    if (dest / "soundseek").is_dir():
        return dest
    dest.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", rev], check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest


def rss_kb(pid: int) -> int:
    """Resident memory of ``pid`` and of its descendants [kB]."""
    total = 0
    for p in [pid, *descendants(pid)]:
        try:
            for line in Path(f"/proc/{p}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1])
        except (OSError, ValueError):
            continue
    return total


def run_once(tree: Path, bus: str, duration: float, out: Path, sample_s: float = 0.0) -> dict:
    """One ``soundseek run`` of ``tree``: wall, CPU (user + sys of the run's processes), peak
    RSS, loads, digest, and RSS samples [(wall s, kB)] every ``sample_s`` (0: none)."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, "-m", "soundseek", "run", "--scenario", "multi", "--bus", bus]
    cmd += ["--duration", f"{duration:g}", "--out", str(out)]
    load0 = loadavg()
    t0 = time.perf_counter()
    proc = subprocess.Popen(
        cmd, cwd=str(tree), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE
    )
    samples: list = []
    stop = threading.Event()

    def sample() -> None:
        while not stop.wait(sample_s):
            samples.append((time.perf_counter() - t0, rss_kb(proc.pid)))

    sampler = threading.Thread(target=sample, daemon=True) if sample_s else None
    if sampler:
        sampler.start()
    per_process: dict = {}  # pid -> (role, CPU s at its last look)
    watcher = threading.Thread(target=_watch_cpu, args=(proc, per_process, stop), daemon=True)
    watcher.start()
    _pid, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    stop.set()
    watcher.join()
    err = proc.stderr.read().decode(errors="replace")
    proc.stderr.close()
    if status != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({status}):\n{err[-2000:]}")
    summary = json.loads((out / "summary.json").read_text())
    return {
        "wall": wall,
        "cpu": usage.ru_utime + usage.ru_stime,
        "maxrss_mb": usage.ru_maxrss / 1024.0,
        "load": (load0, loadavg()),
        "digest": summary.get("digest"),
        "samples": samples,
        "by_process": _by_role(per_process),
    }


#: how often the CPU time of every process of a run is read (its last look before it exits
#: is what counts for it: what a process spends in its last quarter second is not in its row)
CPU_EVERY_S = 0.25


def _watch_cpu(proc, per_process: dict, stop: threading.Event) -> None:
    """Until ``stop``: the CPU seconds of every process ``proc`` started, by pid."""
    while not stop.wait(CPU_EVERY_S):
        for pid, cmd in descendants(proc.pid).items():
            used = cpu_s(pid)
            if used is not None:
                # (a process that has just exited has no command line left: it keeps its role)
                known = per_process.get(pid, ("launcher", 0.0))[0]
                per_process[pid] = (role(cmd) or known, used)
        used = cpu_s(proc.pid)
        if used is not None:
            per_process[proc.pid] = ("launcher", used)


def _by_role(per_process: dict) -> dict:
    """Role -> CPU s of its processes (the agents as one role, ``agents``, and their count)."""
    out: dict = {}
    for name, used in per_process.values():
        group = "agents" if name.startswith("agent") else name
        out[group] = out.get(group, 0.0) + used
        if group == "agents":
            out["n_agents"] = out.get("n_agents", 0) + 1
    return out


# ---------------------------------------------------------------- stages of a profile
#: stage -> (file suffix, function name) of the calls whose cumulative time it is
STAGES = {
    "decode (wire)": [("soundseek/core/wire.py", "decode")],
    "receiver guards": [
        ("soundseek/core/guard.py", "admit"),
        ("soundseek/core/guard.py", "release"),
        ("soundseek/core/guard.py", "release_ends"),
    ],
    "agents' tick": [("agent/node.py", "handle")],
    "world": [("world/node.py", "handle")],
    "ground station (its own part)": [("ground_station/node.py", "handle_raw")],
}


def _cum(stats: pstats.Stats, suffix: str, name: str, caller=None) -> float:
    total = 0.0
    for (file, _line, fn), (_cc, _nc, _tt, ct, callers) in stats.stats.items():
        if fn == name and file.endswith(suffix):
            if caller is None:
                total += ct
            else:
                total += sum(
                    v[3]
                    for (cf, _cl, cfn), v in callers.items()
                    if cf.endswith(caller[0]) and cfn == caller[1]
                )
    return total


def stage_shares(prof: Path) -> dict:
    """stage -> share of the profiled time (the ground station's decode and guard are counted
    under decode and guards, not under its own part)."""
    stats = pstats.Stats(str(prof))
    total = stats.total_tt
    out = {st: sum(_cum(stats, f, n) for f, n in calls) for st, calls in STAGES.items()}
    gs = ("ground_station/node.py", "handle_raw")
    out["ground station (its own part)"] -= sum(
        _cum(stats, "soundseek/core/wire.py", fn, gs) for fn in ("decode_on_key",)
    ) + _cum(stats, "soundseek/core/guard.py", "admit", gs)
    run = _cum(stats, "soundseek/runtime/engines/memory.py", "run_memory")
    out["engine (scheduling, in-memory bus)"] = run - sum(out.values())
    out["start-up and the rest (imports, kernels, summary)"] = total - run
    return {k: v / total for k, v in out.items()} | {"_total_s": total}


def profile_once(tree: Path, duration: float, out: Path) -> dict:
    prof = out / "run.prof"
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, "-m", "cProfile", "-o", str(prof), "-m", "soundseek", "run"]
    cmd += ["--scenario", "multi", "--bus", "memory", "--duration", f"{duration:g}"]
    cmd += ["--out", str(out)]
    load0 = loadavg()
    subprocess.run(cmd, cwd=str(tree), env=env, check=True, capture_output=True)
    return stage_shares(prof) | {"_load": (load0, loadavg())}


# ---------------------------------------------------------------- report
def med(runs: list, key: str) -> float:
    return statistics.median(r[key] for r in runs)


def report_runs(runs: dict, duration: float, bus: str) -> list:
    ticks = duration / PERIOD_S
    lines = [
        f"## `soundseek run --scenario multi --bus {bus} --duration {duration:g}`",
        "",
        "| run | tree | wall s | CPU s (user+sys) | CPU µs per tick | peak RSS MB | load "
        "start → end | digest |",
        "|---|---|---|---|---|---|---|---|",
    ]
    order = sorted(
        ((i, name, r) for name, rs in runs.items() for i, r in enumerate(rs)),
        key=lambda x: (x[0], x[1] != "before"),
    )
    for i, name, r in order:
        lines.append(
            f"| {i + 1} | {name} | {r['wall']:.1f} | {r['cpu']:.1f} | "
            f"{1e6 * r['cpu'] / ticks:.0f} | {r['maxrss_mb']:.0f} | {r['load'][0]} → "
            f"{r['load'][1]} | {r['digest']} |"
        )
    b, a = runs["before"], runs["after"]
    lines += ["", "| median | before | after | after / before |", "|---|---|---|---|"]
    for key, what in (("wall", "wall s"), ("cpu", "CPU s")):
        mb, ma = med(b, key), med(a, key)
        lines.append(f"| {what} | {mb:.1f} | {ma:.1f} | {ma / mb:.2f} |")
    mb, ma = med(b, "cpu") / ticks * 1e6, med(a, "cpu") / ticks * 1e6
    lines.append(f"| CPU µs per tick (all processes) | {mb:.0f} | {ma:.0f} | {ma / mb:.2f} |")
    lines += report_processes(b, a, ticks)
    same = {r["digest"] for r in b + a}
    lines += ["", f"Digests: {'all equal' if len(same) == 1 else 'DIFFERENT: ' + str(same)}."]
    return lines


#: the processes of a run, in the report's order
ROLES = ("world", "agents", "ground-station", "router", "launcher")


def report_processes(before: list, after: list, ticks: float) -> list:
    """CPU µs per tick of each process (an agent's: the mean of the agents'), medians."""
    seen = [r for r in ROLES if any(r in run["by_process"] for run in before + after)]
    if len(seen) < 2:  # one process (the memory bus): the table above says it all
        return []
    lines = [
        "",
        "| CPU µs per tick, by process (median) | before | after | after / before |",
        "|---|---|---|---|",
    ]

    def per_tick(runs: list, name: str) -> float:
        vals = []
        for run in runs:
            used = run["by_process"].get(name, 0.0)
            if name == "agents":
                used /= max(run["by_process"].get("n_agents", 1), 1)
            vals.append(1e6 * used / ticks)
        return statistics.median(vals)

    for name in seen:
        mb, ma = per_tick(before, name), per_tick(after, name)
        label = "an agent (mean of the agents)" if name == "agents" else name
        ratio = f"{ma / mb:.2f}" if mb else "-"
        lines.append(f"| {label} | {mb:.0f} | {ma:.0f} | {ratio} |")
    return lines


def report_profiles(profs: dict, seconds: float) -> list:
    lines = [
        "",
        f"## Where the time goes (cProfile, `--bus memory`, {seconds:g} sim s; shares of the "
        "profiled time)",
        "",
        "| stage | before | after |",
        "|---|---|---|",
    ]
    for stage in [k for k in profs["after"] if not k.startswith("_")]:
        lines.append(
            f"| {stage} | {100 * profs['before'][stage]:.0f} % | "
            f"{100 * profs['after'][stage]:.0f} % |"
        )
    lines.append(
        f"| profiled total | {profs['before']['_total_s']:.1f} s | "
        f"{profs['after']['_total_s']:.1f} s |"
    )
    lines.append(
        f"| load start → end | {' → '.join(profs['before']['_load'])} | "
        f"{' → '.join(profs['after']['_load'])} |"
    )
    return lines


def report_long(longs: dict, seconds: float) -> list:
    lines = [
        "",
        f"## Resident memory over a long run (`--bus memory`, {seconds:g} sim s; MB at each "
        "tenth of the run's wall time)",
        "",
        "| tree | " + " | ".join(f"{10 * k} %" for k in range(1, 11)) + " | growth kB per sim s "
        "(second half) | load start → end |",
        "|---|" + "---|" * 10 + "---|---|",
    ]
    for name, r in longs.items():
        s = [x for x in r["samples"] if x[1] > 0]  # (0: sampled after the exit)
        if not s:
            continue
        wall = r["wall"]
        at = []
        for k in range(1, 11):
            want = wall * k / 10
            at.append(min(s, key=lambda x: abs(x[0] - want))[1])
        half = [x for x in s if x[0] >= wall / 2]
        slope = 0.0
        if len(half) >= 2:
            xs = [x[0] / wall * seconds for x in half]
            ys = [x[1] for x in half]
            mx, my = statistics.mean(xs), statistics.mean(ys)
            den = sum((x - mx) ** 2 for x in xs)
            slope = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / den if den else 0.0
        lines.append(
            f"| {name} | "
            + " | ".join(f"{v / 1024:.0f}" for v in at)
            + f" | {slope:.2f} | {r['load'][0]} → {r['load'][1]} |"
        )
    return lines


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--before", default=BEFORE, help=f"git revision of 'before' (default {BEFORE})")
    ap.add_argument(
        "--after", default="", help="git revision of 'after' (default: this checkout as it is)"
    )
    ap.add_argument("--bus", choices=("memory", "zenoh"), default="memory")
    ap.add_argument("--duration", type=float, default=1000.0, help="sim seconds (default 1000)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--profile", type=float, default=0.0, help="sim s of a cProfile run per tree")
    ap.add_argument("--long", type=float, default=0.0, help="sim s of an RSS-sampled run per tree")
    ap.add_argument("--out", type=Path, help="also write the report (markdown) here")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-quickstart-") as tmp:
        tmp = Path(tmp)
        trees = {"before": export(args.before), "after": export(args.after) if args.after else ROOT}
        head = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "--short", args.after or "HEAD"],
            capture_output=True,
            text=True,
        ).stdout.strip()
        dirty = (
            []
            if args.after
            else subprocess.run(
                ["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                capture_output=True,
                text=True,
            ).stdout.split()
        )
        lines = [
            f"# The quick start's run, before ({args.before}) and after ({head}"
            f"{', modified: ' + ' '.join(dirty[1::2]) if dirty else ''})",
            "",
            f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}, {os.cpu_count()} cores, "
            f"load at the start {loadavg()}. Command: `python benchmarks/bench_quickstart.py "
            f"{' '.join(sys.argv[1:])}`.",
            "",
        ]
        for name, tree in trees.items():
            print(f"warm-up {name} ...", flush=True)
            run_once(tree, args.bus, 5.0, _fresh(tmp, f"warm-{name}"))
        runs: dict = {"before": [], "after": []}
        for i in range(args.repeats):
            for name, tree in trees.items():
                r = run_once(tree, args.bus, args.duration, _fresh(tmp, f"{name}-{i}"))
                runs[name].append(r)
                print(
                    f"run {i + 1} {name}: wall {r['wall']:.1f} s, CPU {r['cpu']:.1f} s, "
                    f"load {r['load'][0]} -> {r['load'][1]}",
                    flush=True,
                )
        lines += report_runs(runs, args.duration, args.bus)
        if args.profile:
            profs = {
                name: profile_once(tree, args.profile, _fresh(tmp, f"prof-{name}"))
                for name, tree in trees.items()
            }
            lines += report_profiles(profs, args.profile)
        if args.long:
            longs = {
                name: run_once(tree, "memory", args.long, _fresh(tmp, f"long-{name}"), 1.0)
                for name, tree in trees.items()
            }
            lines += report_long(longs, args.long)
        lines += ["", f"Load at the end: {loadavg()}."]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        args.out.write_text(text)
    return 0


def _fresh(tmp: Path, name: str) -> Path:
    d = tmp / name
    d.mkdir()
    return d


if __name__ == "__main__":
    sys.exit(main())

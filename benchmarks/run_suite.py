"""The whole benchmark suite in one command: runs each part, prints one table, writes results.md.

    python benchmarks/run_suite.py [--quick] [--parts tables,lockstep,scale,gs]
                                   [--repeats R] [--out benchmarks/results.md] [--json FILE]

Parts (each is one of the scripts beside this one, run as a child process with ``--json``; its
output is streamed here, prefixed with the part's name):

1. ``tables``   — ``bench_tables.py``: Table 1 and Table 2 with the batch engine against the
   plain per-step Python loop (goal ≥ 10×, wall and CPU);
2. ``lockstep`` — ``bench_lockstep.py --parts floor,lockstep,model``: the distributed lockstep
   period against Zenoh's fan-out round-trip floor, multi-source with 4, 16 and 32 agents and
   single-source (4 agents), control periods 10 and 1 ms (ratio, sim/wall), and the work model
   at N = 4, 10 ms (the floor plus the ground station's transport and the nodes' in-process
   work: what the lockstep would take if separate processes cost the nodes nothing more);
3. memory per process (VmRSS / VmHWM of every agent, the world, the ground station and the
   router) — sampled from ``/proc`` during part 2's and part 4's process runs;
4. ``scale``    — ``bench_scale.py``: cost per agent-step against N (in memory N = 4 … 256,
   goal: flat within 2×; as processes N = 4 … 32, goal: ≥ 2× faster than real time at N = 32,
   10 ms) and against the number of targets;
5. ``gs``       — ``bench_ground_station.py``: the ground station's logging rate with zero loss.

``results.md`` holds only numbers printed by this run (the final report is printed before it is
written), the exact command, the machine (CPU model, cores, RAM, Python / numpy / numba / zenoh
versions, load average at the start and the end) and the commit measured. ``--quick`` runs every
part as a smoke test (a few minutes; the report says so) and by default writes
``benchmarks/results-quick.md`` instead, so a quick run never overwrites the full results.
The full suite takes about an hour on a 2-core machine (``--repeats 1``: about 15 min).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))

from common import loadavg  # noqa: E402

PARTS = ("tables", "lockstep", "scale", "gs")
LOCKSTEP_CONFIGS = "4:10,4:1,16:10,16:1,32:10,32:1,single:4:10,single:4:1"
LOCKSTEP_QUICK = "4:10,single:4:10"


def _version(dist: str) -> str:
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def machine() -> dict:
    cpu = "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    ram_kb = 0
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                ram_kb = int(line.split()[1])
    except (OSError, ValueError):
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    import bench_lockstep

    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "usable_cores": usable,
        "ram_gb": round(ram_kb / 1024**2, 1),
        "os": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "numpy": _version("numpy"),
        "numba": _version("numba"),
        "zenoh": _version("eclipse-zenoh"),
        "msgpack": _version("msgpack"),
        "tree": bench_lockstep.tree_state(REPO),
    }


def run_part(name: str, argv: list, log: Path) -> int:
    """Run one benchmark script, streaming its output prefixed with the part's name."""
    t0 = time.monotonic()
    print(f"[{name}] $ {' '.join(shlex.quote(x) for x in argv)}  [load {loadavg()}]", flush=True)
    env = dict(
        os.environ,
        PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""),
        PYTHONUNBUFFERED="1",
    )
    with open(log, "w") as fh:
        p = subprocess.Popen(
            argv,
            cwd=str(REPO),
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            bufsize=1,
        )
        for line in p.stdout:
            fh.write(line)
            print(f"[{name} {time.monotonic() - t0:6.0f} s] {line.rstrip()}", flush=True)
        rc = p.wait()
    print(
        f"[{name}] finished in {time.monotonic() - t0:.0f} s with exit status {rc}  "
        f"[load {loadavg()}]",
        flush=True,
    )
    return rc


# ====================================================================== report
def _fmt(v, spec=".2f", none="-"):
    return none if v is None or v != v else format(v, spec)


def headline(res: dict) -> list:
    rows = []
    t = res.get("tables")
    if t:
        for s in t["summary"]:
            rows.append(
                (
                    "1",
                    f"{s['table']} ({s['what']}): batch engine vs plain per-step Python loop",
                    f"{s['ratio_wall']:.1f}× wall, {s['ratio_cpu']:.1f}× "
                    f"CPU ({s['project_wall']:.1f} s vs {s['naive_cpu']:.0f} CPU-s "
                    "projected)",
                    "≥ 10×",
                    "met" if s["goal_met"] else "NOT met",
                )
            )
    ls = res.get("lockstep")
    if ls:
        for r in ls["aggregate"]:
            goal, status = "-", ""
            if r["scenario"] == "multi" and r["n"] == 4:
                goal = "≤ 1.5× floor"
                status = "met" if r["ratio"] <= 1.5 else "NOT met"
            if r["scenario"] == "multi" and r["n"] == 32 and r["period_ms"] == 10:
                goal = "sim/wall ≥ 2"
                status = "met" if r["sim_over_wall"] >= 2 else "NOT met"
            rows.append(
                (
                    "2",
                    f"lockstep, {r['scenario']}, {r['n']} agent processes, "
                    f"{r['period_ms']} ms: period vs Zenoh fan-out floor",
                    f"{r['median_us']:.0f} µs vs {_fmt(r['floor_router_us'], '.0f')} µs = "
                    f"{_fmt(r['ratio'])}×; sim/wall {r['sim_over_wall']:.2f}",
                    goal,
                    status,
                )
            )
        import bench_lockstep

        mrows = bench_lockstep.model_rows(ls)
        if mrows:
            m = ls["model"]
            med = statistics.median(x["ratio"] for x in mrows)
            rows.append(
                (
                    "2",
                    f"work model, multi, {mrows[0]['n']} agents, "
                    f"{mrows[0]['period_ms']} ms: floor + passive ground station + the "
                    f"nodes' in-process work (world {m['world']:.0f} µs, agent "
                    f"{m['agent']:.0f} µs per tick)",
                    f"{statistics.median(x['model_us'] for x in mrows):.0f} µs vs "
                    f"{statistics.median(x['floor_us'] for x in mrows):.0f} µs = {med:.2f}×",
                    "-",
                    "",
                )
            )
        for r in ls["aggregate"]:
            if r["period_ms"] != 10:
                continue
            rows.append(
                (
                    "3",
                    f"memory, {r['scenario']}, {r['n']} agent processes: VmRSS per "
                    "process (agent median / world / ground station / router)",
                    _rss(r["memory"]),
                    "-",
                    "",
                )
            )
    sc = res.get("scale")
    if sc:
        mem = sc.get("memory") or []
        if mem:
            first, last = mem[0], mem[-1]
            ratio = last["cpu_us"] / first["cpu_us"]
            full = (first["n"], last["n"]) == (4, 256)
            rows.append(
                (
                    "4",
                    f"in-memory engine, CPU per agent-step, N = {last['n']} vs N = {first['n']}",
                    f"{last['cpu_us']:.1f} vs {first['cpu_us']:.1f} µs = {ratio:.2f}×",
                    "≤ 2× (N = 4 → 256)",
                    ("met" if ratio <= 2 else "NOT met") if full else "(partial range)",
                )
            )
            rows.append(
                (
                    "4",
                    "batch engine digest = in-memory digest, every N",
                    "yes" if all(r.get("batch_digest_equal") for r in mem) else "NO",
                    "equal",
                    "",
                )
            )
        for r in sc.get("processes") or []:
            goal, status = "-", ""
            if r["n"] == 32 and r["period_ms"] == 10:
                goal = "≥ 2"
                status = "met" if r["sim_over_wall"] >= 2 else "NOT met"
            rows.append(
                (
                    "4",
                    f"processes, multi-source scale scenario, {r['n']} agents, "
                    f"{r['period_ms']} ms: sim/wall",
                    f"{r['sim_over_wall']:.2f} ({_fmt(r['cpu_per_agent_step_us'], '.0f')} "
                    "CPU µs per agent-step)",
                    goal,
                    status,
                )
            )
            m = r.get("memory", {})
            if m.get("agent"):
                rows.append(
                    (
                        "3",
                        f"memory, scale scenario, {r['n']} agent processes: VmRSS "
                        "(agent median / world / ground station / router)",
                        _rss(m),
                        "-",
                        "",
                    )
                )
    gs = res.get("gs")
    if gs:
        rows.append(
            (
                "5",
                f"ground station logging rate, {gs['messages']} messages of a "
                f"{gs['agents']}-agent run, zero loss",
                f"{gs['median_rate']:.0f} msgs/s, zero loss: {'yes' if gs['zero_loss'] else 'NO'}",
                f"≥ {gs['min_rate']:.0f}/s, zero loss",
                "met" if gs["met"] else "NOT met",
            )
        )
    md = ["| part | measurement | result (medians) | goal | |", "|---|---|---|---|---|"]
    md += [f"| {a} | {b} | {c} | {d} | {e} |" for a, b, c, d, e in rows]
    return md


def _rss(memory: dict) -> str:
    """'A MB / W MB / G MB / R MB': VmRSS of the agent (median), world, station and router."""
    return " / ".join(
        f"{_fmt(memory.get(k, {}).get('rss_kb', float('nan')) / 1024, '.0f')} MB"
        for k in ("agent", "world", "ground_station", "router")
    )


def table(title: str, columns: str, align: str, rows: list, intro: str = "") -> list:
    """A report section: ``### title``, ``intro`` (a paragraph, if any), then a markdown table of
    ``columns`` ("a | b | c") with one alignment letter per column in ``align`` (l left, r right,
    c centre) and ``rows`` (lists of already formatted cells)."""
    marks = {"l": "---", "r": "---:", "c": ":-:"}
    md = [
        "",
        f"### {title}",
        "",
        *([intro, ""] if intro else []),
        f"| {columns} |",
        "|" + "|".join(marks[a] for a in align) + "|",
    ]
    md += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return md


def detail(res: dict) -> list:
    md = []
    t = res.get("tables")
    if t:
        md += table(
            "1. Tables against the plain per-step loop",
            "table | steps (1 ms) | plain loop µs/step | plain loop, projected [CPU-s] | "
            "batch engine wall [s] | batch engine CPU [s] | ratio wall | ratio CPU",
            "lrrrrrrr",
            [
                [
                    f"{s['table']} ({s['what']})",
                    f"{s['steps']:,}",
                    f"{s['naive_us_per_step']:.2f}",
                    f"{s['naive_cpu']:.1f}",
                    f"{s['project_wall']:.1f}",
                    f"{s['project_cpu']:.1f}",
                    f"{s['ratio_wall']:.1f}×",
                    f"{s['ratio_cpu']:.1f}×",
                ]
                for s in t["summary"]
            ],
        )
        md += [
            "",
            f"({t['project'].get('repeats', 1)} run(s) of the tables, medians; "
            f"{t['cores']} cores, jobs = {t['jobs']}.)",
        ]
    ls = res.get("lockstep")
    if ls:
        md += table(
            "2. Lockstep against the Zenoh fan-out floor",
            "scenario | N | period | runs | floor router µs | floor peer µs | lockstep µs | "
            "ratio | sim/wall | CPU µs per tick (all processes) | cores used",
            "lrrrrrrrrrr",
            [
                [
                    r["scenario"],
                    r["n"],
                    f"{r['period_ms']} ms",
                    r["repeats"],
                    _fmt(r["floor_router_us"], ".0f"),
                    _fmt(r["floor_peer_us"], ".0f"),
                    f"{r['median_us']:.0f}",
                    _fmt(r["ratio"]),
                    f"{r['sim_over_wall']:.2f}",
                    _fmt(r["cpu_per_tick_us"]["total"], ".0f"),
                    _fmt(r["cores"]),
                ]
                for r in ls["aggregate"]
            ],
        )

        def mb(r, role, f):
            return _fmt(r["memory"][role][f] / 1024, ".0f")

        roles = [
            ("agent", "rss_kb"),
            ("agent", "hwm_kb"),
            ("world", "rss_kb"),
            ("world", "hwm_kb"),
            ("ground_station", "rss_kb"),
            ("ground_station", "hwm_kb"),
            ("router", "rss_kb"),
        ]
        md += table(
            "3. Memory per process (MB; VmRSS = largest sampled, about once a second; "
            "VmHWM = peak; agents: median over the agent processes)",
            "scenario | N | period | agent RSS | agent HWM | world RSS | world HWM | "
            "ground station RSS | ground station HWM | router RSS",
            "lrrrrrrrrr",
            [
                [
                    r["scenario"],
                    r["n"],
                    f"{r['period_ms']} ms",
                    *(mb(r, role, f) for role, f in roles),
                ]
                for r in ls["aggregate"]
            ],
        )
    sc = res.get("scale")
    if sc:
        import bench_scale

        md += ["", "### 4. Cost against the work (N agents, M targets)", ""]
        md += bench_scale.report_lines(sc)
    gs = res.get("gs")
    if gs:
        md += table(
            "5. Ground-station logging rate",
            "run | msgs/s | backlog after the last publish [s] | GS CPU µs/msg | missed | "
            "rejected | counts match",
            "rrrrrrc",
            [
                [
                    i + 1,
                    f"{r['rate']:.0f}",
                    f"{r['lag']:.2f}",
                    f"{r['cpu_us']:.1f}",
                    r["missed"],
                    r["rejected"],
                    "yes" if r["counts_ok"] else "NO",
                ]
                for i, r in enumerate(gs["runs"])
            ],
            intro=f"{gs['messages']} messages (mean {gs['mean_bytes']:.0f} bytes) of an "
            f"in-memory {gs['agents']}-agent run re-published over Zenoh to a "
            "`soundseek ground-station` process that validates, counts and records "
            "them:",
        )
        md += ["", f"median {gs['median_rate']:.0f} msgs/s"]
    return md


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--parts", default=",".join(PARTS), help=f"comma-separated subset of {','.join(PARTS)}"
    )
    ap.add_argument("--quick", action="store_true", help="smoke test of every part")
    ap.add_argument(
        "--repeats",
        type=int,
        default=None,
        help="runs per measurement (medians; default 3, quick 1)",
    )
    ap.add_argument(
        "--out",
        type=Path,
        default=None,
        help="report file (default benchmarks/results.md; quick: results-quick.md)",
    )
    ap.add_argument("--json", type=Path, default=None, help="also write every result here")
    a = ap.parse_args(argv)
    parts = [p for p in a.parts.split(",") if p]
    bad = set(parts) - set(PARTS)
    if bad:
        ap.error(f"unknown parts {sorted(bad)}; choose from {','.join(PARTS)}")
    q = a.quick
    repeats = a.repeats or (1 if q else 3)
    out = a.out or (HERE / ("results-quick.md" if q else "results.md"))
    command = "python " + " ".join(
        shlex.quote(x)
        for x in ["benchmarks/run_suite.py", *(sys.argv[1:] if argv is None else argv)]
    )
    work = Path(tempfile.mkdtemp(prefix="bench_suite_"))
    info = machine()
    info["load_start"] = loadavg()
    t_start = time.monotonic()
    started = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    print(
        f"benchmark suite ({'quick' if q else 'full'}), parts {','.join(parts)}, {repeats} "
        f"run(s) per measurement; {info['cpu']}, {info['cores']} cores, {info['ram_gb']} GB, "
        f"load {info['load_start']}; work {work}",
        flush=True,
    )
    py = sys.executable
    res: dict = {}
    status: dict = {}
    for i, name in enumerate(parts):
        print(
            f"=== part {i + 1}/{len(parts)}: {name} (elapsed {time.monotonic() - t_start:.0f} s)",
            flush=True,
        )
        js = work / f"{name}.json"
        if name == "tables":
            argv_p = [
                py,
                str(HERE / "bench_tables.py"),
                "--json",
                str(js),
                "--repeats",
                str(repeats),
            ] + (["--quick"] if q else [])
        elif name == "lockstep":
            argv_p = [
                py,
                str(HERE / "bench_lockstep.py"),
                "--parts",
                "floor,lockstep,model",
                "--configs",
                LOCKSTEP_QUICK if q else LOCKSTEP_CONFIGS,
                "--repeats",
                str(repeats),
                "--json",
                str(js),
            ] + (["--quick"] if q else [])
        elif name == "scale":
            argv_p = [
                py,
                str(HERE / "bench_scale.py"),
                "--repeats",
                str(repeats),
                "--json",
                str(js),
            ] + (["--quick"] if q else [])
        else:
            argv_p = [
                py,
                str(HERE / "bench_ground_station.py"),
                "--json",
                str(js),
                "--repeats",
                str(repeats),
            ]
            if q:
                argv_p += ["--messages", "50000"]
        rc = run_part(name, argv_p, work / f"{name}.log")
        status[name] = rc
        if js.exists():
            res[name] = json.loads(js.read_text())
        else:
            print(
                f"[{name}] wrote no results (exit status {rc}); see {work / (name + '.log')}",
                flush=True,
            )
    info["load_end"] = loadavg()
    wall = time.monotonic() - t_start
    md = [
        f"# Benchmark results{' (QUICK smoke-test run: not the real numbers)' if q else ''}",
        "",
        f"Command: `{command}` (from the repository root), started {started}, took "
        f"{wall / 60:.1f} min; every number below was printed by that run.",
        "",
        "## Machine",
        "",
        f"- CPU: {info['cpu']}; {info['cores']} cores ({info['usable_cores']} usable by this "
        f"process); RAM {info['ram_gb']} GB; {info['os']}",
        f"- Python {info['python']}, numpy {info['numpy']}, numba {info['numba']}, "
        f"eclipse-zenoh {info['zenoh']}, msgpack {info['msgpack']}",
        f"- load average (1, 5, 15 min) at the start: {info['load_start']}; at the end: "
        f"{info['load_end']} (the machine may be shared: compare ratios and CPU times, which "
        "move less than wall times)",
        f"- tree: {info['tree']}",
        f"- parts: {', '.join(f'{p} (exit {status[p]})' for p in parts)}; {repeats} run(s) per "
        "measurement, medians reported",
        "",
        "## Summary",
        "",
    ]
    md += headline(res)
    md += ["", "## Details"] + detail(res)
    text = "\n".join(md) + "\n"
    print()
    print(text, flush=True)
    out.write_text(text)
    print(f"wrote {out}")
    if a.json:
        a.json.write_text(
            json.dumps({"machine": info, "command": command, "results": res}, indent=1, default=str)
        )
    return 0 if all(rc == 0 for rc in status.values()) else 1


if __name__ == "__main__":
    sys.exit(main())

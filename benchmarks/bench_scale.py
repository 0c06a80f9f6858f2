"""How the cost grows with the work: the multi-source scenario with N agents and M targets.

    python benchmarks/bench_scale.py [--quick] [--parts memory,targets,processes]
                                     [--agents 4,8,16,32,64,128,256] [--proc-agents 4,8,16,32]
                                     [--targets 5] [--duration 40] [--repeats 3] [--period 10]
                                     [--breakdown] [--json out.json]

The scenario (:func:`scale_scenario`) is the paper's multi-source scenario with N explorers spread
evenly on the perimeter of the 60 m start square and M sources drawn from the seed, except that
the first source is moved to (27, 26), 5 m from agent 0's start, so that a detection happens after
about 20 s and the explorers share a map (a new area broadcast to every peer, then every agent's
whole replica every second: N − 1 replicas a second reach each agent) for the rest of the run.

Parts (``--parts``):

- **memory**: the in-memory node engine (``soundseek.runtime.engines.memory.run_memory``: world, N agent nodes and
  the ground station on the in-process bus, exactly the node code of the distributed run) for
  every N of ``--agents``, each run in a fresh child process (``--repeats`` times; the median is
  reported). Cost per agent-step = time / (N × control periods), wall and CPU (the child's
  ``time.process_time``, which moves less with the machine's load). The child also runs the batch
  engine (``soundseek.runtime.engines.batch.run_multi``) on the same scenario and checks that both end with the
  same digest, and reports its peak RSS. Goal: the CPU cost per agent-step at N = 256 within 2×
  of N = 4. With ``--breakdown`` one more run per N times the roles (world, agents, ground
  station, bus routing, the engine's loop) with ``thread_time`` (CPU) around each call.
- **targets**: the same at N = 16 for M = 5, 20, 80 sources (the world's acoustics is O(M) per
  agent and reading; compiled, it is a small part of an agent-step).
- **processes**: ``soundseek run --bus zenoh``'s processes (router, world, N agents, ground
  station; ``bench_lockstep.run_lockstep``) for every N of ``--proc-agents`` at a 10 ms period:
  sim/wall ratio (goal: ≥ 2 at N = 32), wall and CPU per agent-step, and every process's memory
  (VmRSS and VmHWM from ``/proc/<pid>/status``).

All times are medians of ``--repeats`` runs. ``--quick`` is a smoke test (N = 4, 16, 64 in memory,
20 s of sim time, one repeat; N = 4 and 8 as processes, 1000 ticks). The machine may be shared:
the load average is printed with every measurement.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))
if str(HERE) not in sys.path:
    sys.path.insert(1, str(HERE))

from common import loadavg  # noqa: E402

GOAL_FLAT = 2.0  #: cost per agent-step at N = 256 within this factor of N = 4
GOAL_REALTIME = 2.0  #: sim/wall at N = 32 processes, 10 ms period
NEAR_SOURCE = (27.0, 26.0)
DEFAULT_AGENTS = "4,8,16,32,64,128,256"
DEFAULT_PROC_AGENTS = "4,8,16,32"


def scale_scenario(n: int, m: int = 5, duration: float = 40.0, period_ms: int = 10, seed: int = 0):
    """The multi-source scenario with n explorers and m sources, the first 5 m from agent 0."""
    from soundseek.core import initial
    from soundseek.core.params import Scenario

    base = Scenario().replace(seed=seed, multi__n_agents=n, multi__n_targets=m, multi__targets=None)
    targets = [tuple(p) for p in initial.sources(base).tolist()]
    if targets:
        targets[0] = NEAR_SOURCE
    return base.replace(
        multi__targets=tuple(targets),
        multi__duration=float(duration),
        physics__control_period_ms=period_ms,
    )


# ====================================================================== memory: child process
def _memory_child(a) -> int:
    import gc
    import resource

    from soundseek.runtime.engines import batch, memory

    s = scale_scenario(a.n, a.targets, a.duration, a.period, a.seed)
    memory.warm_up(s)  # load the compiled kernels (not timed) ...
    from soundseek.model.exploration import Replica  # ... and those first called on a map message

    Replica(8).merge_rows([[0, 0, 0.0, 0.0, 3.1]], [[0, 0, 1, 0, 0.0, 0.0]])
    batch.run_multi(s.replace(multi__duration=3 * a.period / 1000.0))
    timers = _install_breakdown() if a.breakdown else None
    gc.collect()
    w0, c0 = time.perf_counter(), time.process_time()
    summary = memory.run_memory(s)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    ticks = int(summary["tick"])
    steps = a.n * ticks
    out = {
        "n": a.n,
        "targets": a.targets,
        "duration": a.duration,
        "period_ms": a.period,
        "ticks": ticks,
        "agent_steps": steps,
        "wall_s": wall,
        "cpu_s": cpu,
        "wall_us": wall / steps * 1e6,
        "cpu_us": cpu / steps * 1e6,
        "detections": len(summary["detections"]),
        "areas": len(summary["areas"]),
        "located": summary["located"],
        "digest": summary["digest"],
        "messages": summary["messages_total"],
        "map_messages": sum(
            v["received"] for k, v in summary["messages"].items() if k.startswith("map/")
        ),
        "replicas_equal": summary.get("replicas_equal"),
        "rss_peak_kb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
        "tree": str(Path(memory.__file__).resolve().parents[1]),
    }
    if timers is not None:
        out["breakdown_us"] = {k: v / steps * 1e6 for k, v in timers.items()}
        out["breakdown_us"]["rest (engine loop)"] = (cpu - sum(timers.values())) / steps * 1e6
        out["breakdown_us"]["total CPU"] = cpu / steps * 1e6
    if not a.no_batch:
        b0 = time.process_time()
        b = batch.run_multi(s)
        out["batch_cpu_us"] = (time.process_time() - b0) / steps * 1e6
        out["batch_digest_equal"] = b["digest"] == summary["digest"]
    Path(a.result).write_text(json.dumps(out))
    return 0


def _install_breakdown() -> dict:
    """Time the roles of the in-memory engine: CPU time (``time.thread_time``) around each call
    (adds about a microsecond per call; CPU time, so that other processes on the machine do not
    inflate it)."""
    from ground_station.node import GroundStation
    from soundseek.core import bus
    from soundseek.runtime.engines import memory
    from world.node import WorldNode

    timers = {
        "world (decode cmd, physics, encode sense)": 0.0,
        "agents (decode, explorer tick, encode)": 0.0,
        "ground station (validate, count)": 0.0,
        "bus (routing, delivery)": 0.0,
    }
    pc = time.thread_time
    dispatch = memory.dispatch

    def timed_dispatch(node, *args, **kw):
        t = pc()
        try:
            return dispatch(node, *args, **kw)
        finally:
            key = (
                "world (decode cmd, physics, encode sense)"
                if isinstance(node, WorldNode)
                else "agents (decode, explorer tick, encode)"
            )
            timers[key] += pc() - t

    memory.dispatch = timed_dispatch

    def timed(fn, name):
        def wrapper(*args):
            t = pc()
            try:
                return fn(*args)
            finally:
                timers[name] += pc() - t

        return wrapper

    GroundStation.handle_raw = timed(GroundStation.handle_raw, "ground station (validate, count)")
    bus.MemoryBus.publish = timed(bus.MemoryBus.publish, "bus (routing, delivery)")
    return timers


def run_memory_point(
    n: int,
    m: int,
    duration: float,
    period: int,
    seed: int,
    work: Path,
    breakdown: bool = False,
    batch: bool = True,
    repo: Path = REPO,
) -> dict:
    res = work / f"mem-n{n}-m{m}-{time.monotonic_ns()}.json"
    argv = [
        sys.executable,
        str(Path(__file__).resolve()),
        "_memory",
        "--n",
        str(n),
        "--targets",
        str(m),
        "--duration",
        str(duration),
        "--period",
        str(period),
        "--seed",
        str(seed),
        "--result",
        str(res),
        "--repo",
        str(repo),
    ]
    if breakdown:
        argv.append("--breakdown")
    if not batch:
        argv.append("--no-batch")
    env = dict(os.environ, PYTHONPATH=str(repo) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run(argv, cwd=str(repo), env=env, capture_output=True, text=True)
    if p.returncode != 0:
        raise RuntimeError(f"memory run N={n} M={m} failed:\n{p.stderr[-3000:]}")
    return json.loads(res.read_text())


def _median_of(runs: list) -> dict:
    """The first run's fields, with the timing fields replaced by the medians over runs."""
    out = dict(runs[0])
    for k in ("wall_s", "cpu_s", "wall_us", "cpu_us", "batch_cpu_us"):
        vals = [r[k] for r in runs if k in r]
        if vals:
            out[k] = statistics.median(vals)
    out["repeats"] = len(runs)
    out["cpu_us_all"] = [round(r["cpu_us"], 1) for r in runs]
    out["rss_peak_kb"] = max(r["rss_peak_kb"] for r in runs)
    out["digests_agree"] = len({r["digest"] for r in runs}) == 1
    if any("batch_digest_equal" in r for r in runs):
        out["batch_digest_equal"] = all(r.get("batch_digest_equal", True) for r in runs)
    return out


# ====================================================================== processes
def run_process_point(
    n: int, period: int, duration: float, m: int, work: Path, seed: int = 0
) -> dict:
    import bench_lockstep

    s = scale_scenario(n, m, duration, period, seed)
    ticks = int(round(duration * 1000 / period))
    r = bench_lockstep.run_lockstep(
        n,
        period,
        ticks,
        work,
        REPO,
        scenario=s,
        label=f"scale-n{n}-p{period}-{time.monotonic_ns()}",
    )
    cpu = r.get("cpu_per_tick_us", {})
    r["cpu_per_agent_step_us"] = cpu.get("total", 0) / n if cpu else None
    r["wall_per_agent_step_us"] = r["wall_per_tick_us"] / n
    return r


# ====================================================================== report
def memory_table(rows: list, title: str) -> list:
    base = rows[0]
    md = [
        title,
        "",
        "| N agents | M targets | control periods | agent-steps | wall µs/agent-step | "
        "CPU µs/agent-step | CPU vs N = %d | batch engine CPU µs/agent-step | batch digest = "
        "memory digest | detections | areas | map messages | peak RSS MB | runs (CPU µs) |"
        % base["n"],
        "|---:|---:|---:|---:|---:|---:|---:|---:|:-:|---:|---:|---:|---:|---|",
    ]
    for r in rows:
        md.append(
            f"| {r['n']} | {r['targets']} | {r['ticks']} | {r['agent_steps']:,} | "
            f"{r['wall_us']:.1f} | {r['cpu_us']:.1f} | {r['cpu_us'] / base['cpu_us']:.2f}× | "
            f"{r.get('batch_cpu_us', float('nan')):.2f} | "
            f"{'yes' if r.get('batch_digest_equal') else 'NO' if 'batch_digest_equal' in r else '-'} | "
            f"{r['detections']} | {r['areas']} | {r['map_messages']} | "
            f"{r['rss_peak_kb'] / 1024:.0f} | {', '.join(map(str, r['cpu_us_all']))} |"
        )
    return md


def report_lines(res: dict) -> list:
    """The markdown tables of a result dict (also used by ``run_suite.py``)."""
    md = []
    mem = res.get("memory") or []
    if mem:
        md += memory_table(
            mem,
            f"In-memory engine, multi-source scenario, M = {mem[0]['targets']} "
            f"targets, {mem[0]['duration']:g} s of sim time, "
            f"{mem[0]['period_ms']} ms period (median of "
            f"{mem[0]['repeats']} runs):",
        )
        first, last = mem[0], mem[-1]
        ratio = last["cpu_us"] / first["cpu_us"]
        res["flat_ratio"] = ratio
        goal = "met" if ratio <= GOAL_FLAT else "NOT met"
        md += [
            "",
            f"CPU per agent-step at N = {last['n']} / N = {first['n']}: {ratio:.2f}× "
            f"(goal ≤ {GOAL_FLAT:g}× from N = 4 to N = 256: {goal}"
            f"{'' if (first['n'], last['n']) == (4, 256) else ', not the full range'})",
        ]
    if res.get("breakdown"):
        names = list(res["breakdown"][0]["breakdown_us"])
        md += [
            "",
            "Where an agent-step goes (CPU µs per agent-step, one instrumented run per N):",
            "",
            "| N | " + " | ".join(names) + " |",
            "|---:|" + "---:|" * len(names),
        ]
        for r in res["breakdown"]:
            md.append(
                f"| {r['n']} | " + " | ".join(f"{r['breakdown_us'][k]:.1f}" for k in names) + " |"
            )
    tg = res.get("targets") or []
    if tg:
        md += [""] + memory_table(
            tg,
            f"In-memory engine at N = {tg[0]['n']} against the number "
            "of targets M (the acoustics is O(M) per reading):",
        )
    pr = res.get("processes") or []
    if pr:
        md += [
            "",
            f"Processes (`soundseek run --bus zenoh`: router, world, N agents, ground "
            f"station; {pr[0]['period_ms']} ms period, same scenario; median of "
            f"{pr[0].get('repeats', 1)} runs):",
            "",
            "| N agents | ticks | wall µs/tick | sim/wall | wall µs/agent-step | "
            "CPU µs/agent-step (all processes) | cores used | agent RSS MB (median) | "
            "world RSS MB | ground station RSS MB | router RSS MB | goal |",
            "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|:-:|",
        ]
        for r in pr:
            mm = r.get("memory", {})
            goal = "-"
            if r["n"] == 32 and r["period_ms"] == 10:
                goal = "met" if r["sim_over_wall"] >= GOAL_REALTIME else "NOT met"

            def mb(role, field="rss_kb"):
                v = mm.get(role, {}).get(field)
                return f"{v / 1024:.0f}" if v else "-"

            md.append(
                f"| {r['n']} | {r['ticks']} | {r['wall_per_tick_us']:.0f} | "
                f"{r['sim_over_wall']:.2f} | {r['wall_per_agent_step_us']:.0f} | "
                f"{(r['cpu_per_agent_step_us'] or float('nan')):.0f} | "
                f"{r['cpu'].get('total', 0):.2f} | {mb('agent')} | {mb('world')} | "
                f"{mb('ground_station')} | {mb('router')} | {goal} |"
            )
        md += ["", f"goal: sim/wall ≥ {GOAL_REALTIME:g} with 32 agent processes at 10 ms"]
    return md


def _median_process(runs: list) -> dict:
    out = dict(runs[0])
    for k in (
        "wall_per_tick_us",
        "sim_over_wall",
        "wall_per_agent_step_us",
        "cpu_per_agent_step_us",
        "median_us",
        "mean_us",
    ):
        vals = [r[k] for r in runs if r.get(k) is not None]
        if vals:
            out[k] = statistics.median(vals)
    out["repeats"] = len(runs)
    out["sim_over_wall_all"] = [round(r["sim_over_wall"], 2) for r in runs]
    return out


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "_memory":
        ap = argparse.ArgumentParser()
        for name, typ in (
            ("--n", int),
            ("--targets", int),
            ("--duration", float),
            ("--period", int),
            ("--seed", int),
            ("--result", str),
        ):
            ap.add_argument(name, type=typ, required=True)
        ap.add_argument("--breakdown", action="store_true")
        ap.add_argument("--no-batch", action="store_true")
        ap.add_argument("--repo", default=str(REPO))
        ca = ap.parse_args(argv[1:])
        sys.path.insert(0, str(Path(ca.repo).resolve()))  # the soundseek tree to measure
        return _memory_child(ca)
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--parts",
        default="memory,targets,processes",
        help="comma-separated subset of memory,targets,processes",
    )
    ap.add_argument("--agents", default=None, help=f"N for the in-memory runs ({DEFAULT_AGENTS})")
    ap.add_argument(
        "--proc-agents", default=None, help=f"N for the process runs ({DEFAULT_PROC_AGENTS})"
    )
    ap.add_argument("--targets", type=int, default=5, help="M (default 5)")
    ap.add_argument("--target-sweep", default="5,20,80", help="M for the targets part (N = 16)")
    ap.add_argument(
        "--duration",
        type=float,
        default=None,
        help="sim seconds per in-memory run (default 40; quick 20)",
    )
    ap.add_argument(
        "--proc-duration",
        type=float,
        default=None,
        help="sim seconds per process run (default 30; quick 10)",
    )
    ap.add_argument("--period", type=int, default=10, help="control period [ms] (default 10)")
    ap.add_argument("--repeats", type=int, default=None, help="runs per point (default 3; quick 1)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--repo",
        default=str(REPO),
        help="soundseek tree for the in-memory runs (e.g. an unchanged copy under /tmp,"
        " to measure a change)",
    )
    ap.add_argument("--breakdown", action="store_true", help="one instrumented run per N")
    ap.add_argument("--quick", action="store_true", help="smoke test")
    ap.add_argument("--json", help="write all results here")
    a = ap.parse_args(argv)
    q = a.quick
    agents = [int(x) for x in (a.agents or ("4,16,64" if q else DEFAULT_AGENTS)).split(",")]
    proc_agents = [
        int(x) for x in (a.proc_agents or ("4,8" if q else DEFAULT_PROC_AGENTS)).split(",")
    ]
    duration = a.duration or (20.0 if q else 40.0)
    proc_duration = a.proc_duration or (10.0 if q else 30.0)
    repeats = a.repeats or (1 if q else 3)
    sweep = [int(x) for x in a.target_sweep.split(",")]
    parts = set(a.parts.split(","))
    unknown = parts - {"memory", "targets", "processes"}
    if unknown:
        ap.error(f"unknown parts {sorted(unknown)}")
    work = Path(tempfile.mkdtemp(prefix="bench_scale_"))
    res: dict = {
        "load_start": loadavg(),
        "quick": q,
        "repeats": repeats,
        "memory": [],
        "targets": [],
        "processes": [],
        "breakdown": [],
    }
    print(
        f"bench_scale ({'quick' if q else 'full'}): {os.cpu_count()} cores, load "
        f"{loadavg()}, {repeats} run(s) per point, work {work}",
        flush=True,
    )
    t_all = time.monotonic()
    try:
        if "memory" in parts:
            for n in agents:
                runs = []
                for i in range(repeats):
                    r = run_memory_point(
                        n, a.targets, duration, a.period, a.seed, work, repo=Path(a.repo)
                    )
                    runs.append(r)
                    print(
                        f"memory N={n:3d} M={a.targets} run {i + 1}/{repeats}: "
                        f"{r['cpu_us']:6.1f} CPU µs/agent-step ({r['wall_us']:.1f} wall), "
                        f"{r['detections']} detections, {r['map_messages']} map messages, "
                        f"batch digest {'equal' if r.get('batch_digest_equal') else 'DIFFERS'}"
                        f", peak RSS {r['rss_peak_kb'] / 1024:.0f} MB  [load {loadavg()}]",
                        flush=True,
                    )
                res["memory"].append(_median_of(runs))
                if a.breakdown:
                    r = run_memory_point(
                        n,
                        a.targets,
                        duration,
                        a.period,
                        a.seed,
                        work,
                        breakdown=True,
                        batch=False,
                        repo=Path(a.repo),
                    )
                    res["breakdown"].append(r)
                    print(
                        f"memory N={n:3d} breakdown: "
                        + ", ".join(f"{k} {v:.1f}" for k, v in r["breakdown_us"].items()),
                        flush=True,
                    )
        if "targets" in parts:
            n = 16
            for m in sweep:
                runs = [
                    run_memory_point(n, m, duration, a.period, a.seed, work, repo=Path(a.repo))
                    for _ in range(repeats)
                ]
                res["targets"].append(_median_of(runs))
                print(
                    f"memory N={n} M={m:3d}: {res['targets'][-1]['cpu_us']:.1f} CPU µs/"
                    f"agent-step  [load {loadavg()}]",
                    flush=True,
                )
        if "processes" in parts:
            for n in proc_agents:
                runs = []
                for i in range(repeats):
                    r = run_process_point(n, a.period, proc_duration, a.targets, work, a.seed)
                    runs.append(r)
                    print(
                        f"processes N={n:2d} period={a.period} ms run {i + 1}/{repeats}: "
                        f"sim/wall {r['sim_over_wall']:.2f}, {r['wall_per_tick_us']:.0f} µs "
                        f"per tick, CPU {r['cpu_per_agent_step_us'] or 0:.0f} µs/agent-step, "
                        f"agent RSS {r.get('memory', {}).get('agent', {}).get('rss_kb', 0) / 1024:.0f}"
                        f" MB  [load {loadavg()}]",
                        flush=True,
                    )
                res["processes"].append(_median_process(runs))
    finally:
        res["load_end"] = loadavg()
        res["wall_s"] = round(time.monotonic() - t_all, 1)
        if a.json:
            Path(a.json).write_text(json.dumps(res, indent=1, default=str))
    print()
    print(f"load average {res['load_start']} -> {res['load_end']}; bench {res['wall_s']} s")
    print("\n".join(report_lines(res)), flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps(res, indent=1, default=str))
    import shutil

    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

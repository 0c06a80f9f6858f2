"""Start-up of ``soundseek run --bus zenoh``: wall seconds from the command to the world's first tick.

    python benchmarks/bench_startup.py [--agents 4] [--repeats 3] [--modes cold,warm]
                                       [--repo DIR] [--json out.json]

For every mode it runs ``python -m soundseek run --bus zenoh --scenario multi --agents N
--duration 0.05`` as a child process (its own run name, ``--listen`` on a free loopback port)
and, as an outside Zenoh client of that endpoint, waits for the first ``/world/state`` message:
the time from starting the command to that message is the start-up a user waits for. The
time to the command's exit and its exit status are reported too.

- ``cold``: ``NUMBA_CACHE_DIR`` points at a new empty directory, so every compiled kernel is
  compiled again (a fresh install);
- ``warm``: ``NUMBA_CACHE_DIR`` points at a directory that one untimed run filled first (the
  second and later runs of an install).

Medians over ``--repeats`` warm and ``--cold-repeats`` cold runs, cold and warm alternating so
that both see the same load. ``--repo DIR`` runs the command from another soundseek tree (its
directory goes first on ``PYTHONPATH``); given twice or more, the trees alternate run by run, to
measure a tree before and after a change in the same session. The machine may be
shared: the load average is printed at the start and at the end.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

from common import loadavg  # noqa: E402


def first_tick(repo: Path, agents: int, cache: Path, work: Path, timeout: float = 600.0) -> dict:
    """One timed ``soundseek run --bus zenoh``: seconds to the first tick, to the exit."""
    from soundseek.core import wire
    from soundseek.runtime.orchestration.launcher import wait_port
    from soundseek.runtime.transport import zconfig
    from soundseek.runtime.transport.zenoh_bus import ZenohBus

    endpoint = zconfig.free_tcp_endpoint()
    run = f"bench{os.getpid()}"
    out = work / f"out-{time.monotonic_ns()}"
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(repo), env.get("PYTHONPATH")) if p)
    argv = [sys.executable, "-m", "soundseek", "run", "--bus", "zenoh", "--scenario", "multi"]
    argv += ["--agents", str(agents), "--duration", "0.05", "--run", run, "--out", str(out)]
    argv += ["--listen", endpoint]
    t0 = time.monotonic()
    proc = subprocess.Popen(
        argv, cwd=work, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
    )
    try:
        wait_port(endpoint, timeout=timeout, proc=proc)
        router_up = time.monotonic() - t0
        bus = ZenohBus(zconfig.make_config("client", [endpoint]))
        try:
            bus.subscribe(wire.key_world_state(run))
            tick = None
            while tick is None and time.monotonic() - t0 < timeout:
                d = bus.recv(0.05)
                if d is not None and d.key == wire.key_world_state(run):
                    tick = time.monotonic() - t0
                elif proc.poll() is not None:
                    break
        finally:
            bus.close()
        output, _ = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    shutil.rmtree(out, ignore_errors=True)
    return {
        "router_up_s": router_up,
        "first_tick_s": tick,
        "exit_s": time.monotonic() - t0,
        "status": proc.returncode,
        "output": output.decode(errors="replace")[-2000:] if proc.returncode else "",
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--agents", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=3, help="warm runs per tree (default 3)")
    ap.add_argument("--cold-repeats", type=int, default=None, help="cold runs (default: --repeats)")
    ap.add_argument("--modes", default="cold,warm")
    ap.add_argument(
        "--repo",
        action="append",
        help="a soundseek tree to run (repeatable: the trees alternate; default this one)",
    )
    ap.add_argument("--json", help="write every measurement to this file")
    args = ap.parse_args(argv)
    modes = [m for m in args.modes.split(",") if m]
    if not modes or set(modes) - {"cold", "warm"}:
        print("bench_startup: --modes takes cold, warm or both", file=sys.stderr)
        return 2
    repos = [Path(r).resolve() for r in (args.repo or [str(HERE.parent)])]
    cold_repeats = args.repeats if args.cold_repeats is None else args.cold_repeats
    print(f"# start-up of `soundseek run --bus zenoh`, N = {args.agents}")
    print(f"trees: {', '.join(map(str, repos))}")
    print(f"load average at start: {loadavg()}", flush=True)
    results: dict = {(str(r), m): [] for r in repos for m in modes}
    with tempfile.TemporaryDirectory(prefix="bench-startup-") as tmp:
        work = Path(tmp)
        if "warm" in modes:
            for i, repo in enumerate(repos):
                print(f"filling the warm cache of {repo} (one untimed run) ...", flush=True)
                r = first_tick(repo, args.agents, work / f"warm-cache-{i}", work)
                if r["status"] != 0:
                    print(f"the untimed run failed (status {r['status']}):\n{r['output']}")
                    return 1
        for k in range(max(args.repeats, cold_repeats)):
            for mode in modes:
                if k >= (cold_repeats if mode == "cold" else args.repeats):
                    continue
                for i, repo in enumerate(repos):
                    cache = work / (f"warm-cache-{i}" if mode == "warm" else f"cold-{i}-{k}")
                    r = first_tick(repo, args.agents, cache, work)
                    results[(str(repo), mode)].append(r)
                    tick = "none" if r["first_tick_s"] is None else f"{r['first_tick_s']:.2f} s"
                    print(
                        f"{repo} {mode} run {k + 1}: first tick {tick}, exit "
                        f"{r['exit_s']:.2f} s (status {r['status']}), load {loadavg()}",
                        flush=True,
                    )
                    if r["status"] != 0:
                        print(r["output"])
                    if mode == "cold":
                        shutil.rmtree(cache, ignore_errors=True)
    print()
    print("| tree | mode | runs | first tick, median | min | max | command to exit, median |")
    print("|---|---|---|---|---|---|---|")
    for (repo, mode), rs in results.items():
        ticks = [r["first_tick_s"] for r in rs if r["first_tick_s"] is not None]
        if not ticks:
            print(f"| {repo} | {mode} | {len(rs)} | no tick | | | |")
            continue
        ex = statistics.median(r["exit_s"] for r in rs)
        print(
            f"| {repo} | {mode} | {len(rs)} | {statistics.median(ticks):.2f} s | "
            f"{min(ticks):.2f} s | {max(ticks):.2f} s | {ex:.2f} s |"
        )
    print(f"\nload average at end: {loadavg()}")
    if args.json:
        doc = {f"{repo} {mode}": rs for (repo, mode), rs in results.items()}
        Path(args.json).write_text(json.dumps({"agents": args.agents, "results": doc}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

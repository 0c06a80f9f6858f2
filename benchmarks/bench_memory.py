"""Resident memory over a long run: does any process grow with the run's length?

``--bus memory``: the default multi-source scenario runs in this process, as ``soundseek run
--bus memory`` runs it (the in-memory engine and the ground station's real recorder writing
``run.mcap`` at ``--log``, default standard as the command's); this process's VmRSS is read every ``--every`` sim
seconds, from the engine's progress callback, so the series is exact in sim time.

``--bus zenoh``: ``soundseek run --bus zenoh`` runs as a command; the VmRSS of every process it
starts (the world, each agent, the ground station, the router) is read once a wall second and
set against the run's sim time, which advances at a steady rate between the first second the
world sends and its end (the run's wall time minus its start-up, from the summary).

Both print a table of RSS against sim time and each process's growth in bytes per sim second
(the least-squares slope after the first ``--skip`` sim seconds, when caches and the log's
first chunks are allocated).

    python benchmarks/bench_memory.py                          # memory, 2700 s
    python benchmarks/bench_memory.py --bus zenoh --duration 1200
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_lockstep import tree_state  # noqa: E402
from common import descendants, loadavg, role  # noqa: E402

from ground_station import log_levels  # noqa: E402


def rss_kb(pid: int) -> int | None:
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


def slope(series: list, skip: float) -> float:
    """Least-squares bytes per sim second of [(sim s, kB)] after ``skip`` sim seconds."""
    pts = [(t, kb) for t, kb in series if t >= skip]
    if len(pts) < 3:
        return float("nan")
    t, kb = np.asarray(pts, dtype=float).T
    return float(np.polyfit(t, kb * 1024.0, 1)[0])


def memory_bus(duration: float, every: float, level: str) -> dict:
    from ground_station.node import MessageCounts
    from ground_station.recorder import Recorder, RecorderOptions
    from soundseek.core.params import Scenario
    from soundseek.runtime.engines.memory import run_memory

    s = Scenario().replace(multi__duration=duration)
    series: list = []
    nxt = [0.0]

    def progress(t: float) -> None:
        if t >= nxt[0]:
            series.append((t, rss_kb(os.getpid())))
            nxt[0] = t + every

    with tempfile.TemporaryDirectory() as d:
        counts = MessageCounts()
        opts = RecorderOptions(level=level)
        rec = Recorder(Path(d) / "run.mcap", s, "local", opts, counts=counts)
        t0 = time.monotonic()
        summary = run_memory(s, out_dir=d, recorder=rec, counts=counts, progress=progress)
        wall = time.monotonic() - t0
        series.append((summary["sim_time"], rss_kb(os.getpid())))
    return {"wall_s": wall, "series": {"memory run": series}, "digest": summary["digest"]}


def zenoh_bus(duration: float, level: str) -> dict:
    with tempfile.TemporaryDirectory() as d:
        argv = [sys.executable, "-m", "soundseek", "run", "--scenario", "multi", "--bus", "zenoh"]
        argv += ["--duration", str(duration), "--out", d, "--log", level]
        t0 = time.monotonic()
        p = subprocess.Popen(argv, cwd=str(REPO), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        wall_series: dict = {}
        while p.poll() is None:
            now = time.monotonic() - t0
            for pid, cmd in descendants(p.pid).items():
                name = role(cmd)
                kb = rss_kb(pid) if name else None
                if kb:
                    wall_series.setdefault(name, []).append((now, kb))
            time.sleep(1.0)
        wall = time.monotonic() - t0
        err = p.stderr.read().decode(errors="replace")
        if p.returncode != 0:
            raise SystemExit(f"soundseek run failed ({p.returncode}): {err[-400:]}")
        summary = json.loads((Path(d) / "summary.json").read_text())
    # sim time from wall time: steady between the world's start and its end
    ends = [s[-1][0] for s in wall_series.values()]
    starts = [s[0][0] for s in wall_series.values()]
    start, end = max(starts) + 1.0, min(ends)
    series = {
        name: [(duration * (w - start) / (end - start), kb) for w, kb in pts if start <= w <= end]
        for name, pts in wall_series.items()
    }
    return {"wall_s": wall, "series": series, "digest": summary["digest"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--bus", choices=("memory", "zenoh"), default="memory")
    ap.add_argument("--duration", type=float, default=2700.0, help="sim s (default 2700)")
    ap.add_argument("--every", type=float, default=100.0, help="sim s between samples (memory)")
    ap.add_argument("--skip", type=float, default=200.0, help="sim s left out of the slope")
    ap.add_argument(
        "--log",
        choices=log_levels.LEVELS,
        default=log_levels.DEFAULT,
        help="the recorder's log level (default standard, the command's)",
    )
    args = ap.parse_args()
    print(f"tree {tree_state(REPO)}; load {loadavg()}")
    if args.bus == "memory":
        got = memory_bus(args.duration, args.every, args.log)
    else:
        got = zenoh_bus(args.duration, args.log)
    print(
        f"--bus {args.bus} --log {args.log}, {args.duration:g} sim s: {got['wall_s']:.1f} s wall, "
        f"digest {got['digest'][:16]}"
    )
    print("\n| process | RSS at start [MB] | RSS at the end [MB] | growth [bytes per sim s] |")
    print("|---|---|---|---|")
    for name, series in sorted(got["series"].items()):
        if not series:
            continue
        first = next((kb for t, kb in series if t >= args.skip), series[0][1])
        print(
            f"| {name} | {first / 1024:.1f} | {series[-1][1] / 1024:.1f} | "
            f"{slope(series, args.skip):.0f} |"
        )
    if args.bus == "memory":
        print("\n| sim s | RSS [MB] |\n|---|---|")
        for t, kb in got["series"]["memory run"][:: max(1, len(got["series"]["memory run"]) // 12)]:
            print(f"| {t:.0f} | {kb / 1024:.1f} |")
    print(f"\nload {loadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

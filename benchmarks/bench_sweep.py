"""The robustness sweep on this machine's cores against the same sweep on a local Dask cluster of
two one-thread workers (a scheduler and two worker processes on loopback, started and stopped
here by pid). Prints wall times and the cluster's overhead; the CSVs must be equal.

    python benchmarks/bench_sweep.py [--seeds 4] [--configs clean,loss\\ 0.5] [--duration 100]
                                     [--repeats 3]

The cluster is started once; then local and Dask sweeps alternate ``--repeats`` times (the
order swapped each time), so that both see the same load, and the medians are compared.
"""

from __future__ import annotations

import argparse
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from soundseek.app import robustness  # noqa: E402


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--configs", default="clean,loss 0.5,bursty 0.5")
    ap.add_argument("--duration", type=float, default=100.0)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("DASK_SCHEDULER_ADDRESS", None)
    work = Path(tempfile.mkdtemp(prefix="bench_sweep_"))
    kw = dict(seeds=a.seeds, names=a.configs, duration=a.duration, figures=False)
    n = a.seeds * len(a.configs.split(","))

    port = _port()
    addr = f"tcp://127.0.0.1:{port}"
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
             "--port", str(port), "--no-dashboard"],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
    ]  # fmt: skip
    procs += [
        subprocess.Popen(
            [sys.executable, "-m", "distributed.cli.dask_worker", addr, "--nthreads", "1",
             "--no-nanny", "--host", "127.0.0.1", "--no-dashboard"],
            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=work,
        )
        for _ in range(2)
    ]  # fmt: skip
    try:
        from distributed import Client

        t = time.monotonic()
        with Client(addr, timeout=60) as c:
            c.wait_for_workers(2, timeout=120)
        t_up = time.monotonic() - t
        times: dict = {"local": [], "dask": []}
        csvs: dict = {}
        for k in range(a.repeats):
            for how in ("local", "dask") if k % 2 == 0 else ("dask", "local"):
                out = work / f"{how}-{k}"
                t = time.monotonic()
                if how == "local":
                    csvs[how, k] = robustness.robustness(out, jobs=2, **kw)
                else:
                    csvs[how, k] = robustness.robustness(out, cluster=addr, **kw)
                times[how].append(time.monotonic() - t)
                print(f"{how} {k + 1}: {times[how][-1]:.1f} s, load {os.getloadavg()[0]:.1f}",
                      flush=True)  # fmt: skip
        # the engine's own cost per task: trivial tasks through the same pool
        from soundseek.runtime.engines.pool import open_pool

        pool = open_pool(addr)
        t = time.monotonic()
        assert len(list(pool.run(abs, list(range(-200, 0))))) == 200
        per_task = (time.monotonic() - t) / 200
        pool.close()
    finally:
        for p in reversed(procs):
            os.kill(p.pid, signal.SIGTERM)
            p.wait(30)
    load = os.getloadavg()[0]
    t_local, t_dask = statistics.median(times["local"]), statistics.median(times["dask"])
    print(f"{n} runs of {a.duration:g} s ({a.configs}) x {a.repeats}, load average {load:.1f}")
    print(f"local, 2 processes:        {t_local:7.1f} s (median; {_list(times['local'])})")
    print(f"Dask, 2 workers:           {t_dask:7.1f} s (median; {_list(times['dask'])}; "
          f"cluster start {t_up:.1f} s, not included)")  # fmt: skip
    print(f"cluster overhead:          {t_dask - t_local:+7.1f} s ({(t_dask / t_local - 1):+.1%})")
    print(f"Dask cost per task:        {per_task * 1e3:7.1f} ms (200 trivial tasks), "
          f"{n * per_task:.2f} s for {n} tasks")  # fmt: skip
    print("CSVs equal:", len({str(v) for v in csvs.values()}) == 1)


def _list(xs) -> str:
    return ", ".join(f"{x:.1f}" for x in xs)


if __name__ == "__main__":
    main()

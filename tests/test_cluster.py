"""Sweeps on a real Dask cluster: a scheduler and two worker processes on loopback, started and
stopped by the test by pid. The sweep's CSV is the local run's, row for row; a worker killed
mid-sweep costs a retried task, never a lost or doubled row; table2 runs there too."""

from __future__ import annotations

import csv
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import distributed
import pytest

from soundseek.app import robustness, tables

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = "clean,loss 0.5,partition 30 s"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.pop("DASK_SCHEDULER_ADDRESS", None)
    return env


def _stop(proc) -> None:
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGTERM)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()


@pytest.fixture
def cluster(tmp_path):
    """(address, [worker processes]) of a scheduler and two one-thread workers (no nanny, so
    each worker is the process we hold)."""
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    log = open(tmp_path / "cluster.log", "w")
    procs = []
    try:
        procs.append(
            subprocess.Popen(
                [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                 "--port", str(port), "--no-dashboard"],
                env=_env(), stdout=log, stderr=subprocess.STDOUT,
            )
        )  # fmt: skip
        workers = [
            subprocess.Popen(
                [sys.executable, "-m", "distributed.cli.dask_worker", addr, "--nthreads", "1",
                 "--no-nanny", "--host", "127.0.0.1", "--no-dashboard"],
                env=_env(), stdout=log, stderr=subprocess.STDOUT, cwd=tmp_path,
            )
            for _ in range(2)
        ]  # fmt: skip
        procs += workers
        with distributed.Client(addr, timeout=60) as c:
            c.wait_for_workers(2, timeout=120)
        yield addr, workers
    finally:
        for p in reversed(procs):
            _stop(p)
        log.close()


def _rows(path) -> list:
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


def _local(tmp_path, duration: float) -> list:
    robustness.robustness(
        tmp_path / "local", seeds=2, names=CONFIGS, jobs=1, duration=duration, figures=False
    )
    return _rows(tmp_path / "local" / "robustness.csv")


@pytest.mark.slow
def test_the_cluster_sweep_is_the_local_sweep_row_for_row(cluster, tmp_path):
    addr, _workers = cluster
    robustness.robustness(
        tmp_path / "dask", seeds=2, names=CONFIGS, cluster=addr, duration=20.0, figures=False
    )
    got = _rows(tmp_path / "dask" / "robustness.csv")
    assert len(got) == 1 + 3 * 2
    assert got == _local(tmp_path, 20.0)


@pytest.mark.slow
def test_a_worker_lost_mid_sweep_costs_a_retry_not_a_row(cluster, tmp_path):
    addr, workers = cluster
    victim = workers[0]
    killed = threading.Event()

    def kill_when_busy():
        # kill the first worker while it is running a task (the scheduler then gives that task
        # to the other worker)
        with distributed.Client(addr, timeout=30) as c:
            pids = c.run(os.getpid)  # worker address -> its pid
            mine = next(w for w, pid in pids.items() if pid == victim.pid)
            deadline = time.monotonic() + 300
            while time.monotonic() < deadline:
                if c.processing().get(mine):
                    time.sleep(0.5)
                    os.kill(victim.pid, signal.SIGKILL)
                    victim.wait()
                    killed.set()
                    return
                time.sleep(0.1)

    t = threading.Thread(target=kill_when_busy, daemon=True)
    t.start()
    robustness.robustness(
        tmp_path / "dask", seeds=2, names=CONFIGS, cluster=addr, duration=30.0, figures=False
    )
    t.join(10)
    assert killed.is_set(), "the worker was never seen running a task"
    got = _rows(tmp_path / "dask" / "robustness.csv")
    keys = [(r[1], r[6]) for r in got[1:]]
    assert len(keys) == len(set(keys)) == 3 * 2  # every run once
    assert got == _local(tmp_path, 30.0)


@pytest.mark.slow
def test_table2_runs_on_the_cluster_as_locally(cluster, tmp_path):
    addr, _workers = cluster
    on_cluster = tables.table2(tmp_path / "a", runs=2, targets=[3], cluster=addr)
    local = tables.table2(tmp_path / "b", runs=2, targets=[3], jobs=1)
    assert on_cluster == local
    assert _rows(tmp_path / "a" / "table2.csv") == _rows(tmp_path / "b" / "table2.csv")

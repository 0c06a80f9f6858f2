"""Where a sweep's runs execute: this machine's cores (default) or a Dask distributed cluster.

A sweep hands :func:`open_pool` its jobs (each one whole run, a picklable module-level function
and its argument tuple) and iterates over ``(index, result)`` pairs as the runs finish, in any
order (``(index of the job, result)``). On a cluster every job is one Dask task; a task whose worker dies is run again by the
scheduler on another worker (Dask's own rescheduling, plus ``retries`` for a task that raised),
and the pool yields each job's result once.

The cluster is named by ``--cluster ADDRESS`` (``tcp://host:8786``) or, when that is not given,
by Dask's usual environment variable ``DASK_SCHEDULER_ADDRESS``. Dask is an optional extra
(``pip install soundseek[cluster]``); local runs never import it.
"""

from __future__ import annotations

import os
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

ENV = "DASK_SCHEDULER_ADDRESS"


class PoolError(Exception):
    """The cluster cannot be used (not installed, unreachable): one line for the user."""


def cluster_address(option: str | None) -> str | None:
    """The cluster to use: the option, else ``$DASK_SCHEDULER_ADDRESS``, else None (local)."""
    if option:
        return option
    return os.environ.get(ENV) or None


def open_pool(cluster: str | None = None, jobs: int | None = None, connect_timeout: float = 10):
    """A :class:`LocalPool` (``cluster`` None) or a :class:`DaskPool` connected to ``cluster``."""
    if cluster:
        return DaskPool(cluster, connect_timeout)
    return LocalPool(jobs)


class LocalPool:
    """This machine's cores: a process pool of ``jobs`` processes (default: every core)."""

    def __init__(self, jobs: int | None = None) -> None:
        self.jobs = max(1, jobs or os.cpu_count() or 1)

    def workers(self) -> int:
        return self.jobs

    def describe(self) -> str:
        return f"{self.jobs} local process{'es' if self.jobs != 1 else ''}"

    def run(self, fn, jobs):
        """Yield (i, fn(jobs[i])) as they finish (in this process when one worker suffices)."""
        jobs = list(jobs)
        if not jobs:
            return
        n = min(self.jobs, len(jobs))
        if n == 1:
            for i, job in enumerate(jobs):
                yield i, fn(job)
            return
        with ProcessPoolExecutor(n) as ex:
            pending = {ex.submit(fn, job): i for i, job in enumerate(jobs)}
            try:
                while pending:
                    done, _ = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in done:
                        yield pending.pop(fut), fut.result()
            finally:
                for fut in pending:
                    fut.cancel()

    def close(self) -> None:
        pass


class DaskPool:
    """A Dask distributed cluster: one task per job, results as they complete."""

    def __init__(self, address: str, connect_timeout: float = 10) -> None:
        try:
            from distributed import Client
        except ImportError:
            raise PoolError(
                "--cluster needs Dask distributed: pip install 'soundseek[cluster]'"
            ) from None
        self.address = address
        _probe(address, connect_timeout)  # a failed Client complains on stderr when collected
        try:
            self.client = Client(address, timeout=connect_timeout, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise PoolError(
                f"cannot reach the Dask scheduler at {address}: {_one_line(exc)}"
            ) from None

    def workers(self) -> int:
        try:
            info = self.client.scheduler_info()
        except Exception:  # the scheduler went away: report no workers, the run loop will fail
            return 0
        return sum(int(w.get("nthreads", 1)) for w in info.get("workers", {}).values())

    def describe(self) -> str:
        return f"Dask cluster {self.address} ({self.workers()} worker threads)"

    def run(self, fn, jobs):
        from distributed import as_completed

        jobs = list(jobs)
        if not jobs:
            return
        # pure=False: every job is its own task (no result cache across sweeps); retries: a task
        # that raised (a worker that broke mid-run) is tried again before the sweep gives up
        futures = [self.client.submit(fn, job, pure=False, retries=2) for job in jobs]
        by_key = {f.key: i for i, f in enumerate(futures)}
        seen: set = set()
        try:
            for fut in as_completed(futures, loop=self.client.loop):
                if fut.key in seen:
                    continue
                seen.add(fut.key)
                yield by_key[fut.key], fut.result()
        finally:
            self.client.cancel([f for f in futures if f.key not in seen])

    def close(self) -> None:
        self.client.close()


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _probe(address: str, timeout: float) -> None:
    """Raise PoolError unless a TCP connection to the scheduler's address opens."""
    import socket

    from distributed.comm.addressing import parse_address, parse_host_port

    try:
        scheme, loc = parse_address(address)
        if scheme not in ("tcp", "tls"):
            raise ValueError(f"expected tcp://HOST:PORT, got {address!r}")
        host, port = parse_host_port(loc)
        if port is None:
            raise ValueError(f"missing port number in {address!r}")
    except (ValueError, TypeError) as exc:
        raise PoolError(f"bad cluster address {address!r}: {_one_line(exc)}") from None
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as exc:
        raise PoolError(f"cannot reach the Dask scheduler at {address}: {_one_line(exc)}") from None

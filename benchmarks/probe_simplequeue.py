"""Does ``queue.SimpleQueue.get(timeout=...)`` wait forever on a loaded core? (issue 24's hang)

One consumer takes a message from a ``SimpleQueue``, then waits on the now empty queue with a
short timeout (a node's loop: a delivery, then a wait for the next), again and again, on a core
it shares with ``--hogs`` busy processes (all pinned to that core, all at normal priority, so
the consumer, busy ``--work-us`` between waits, is descheduled often and anywhere). A watcher thread puts an item whenever the
consumer has been inside one wait for over a second: each such rescue is a wait that would
never have ended, because no other item ever comes. ``--wait raw`` is ``SimpleQueue.get``
itself, ``--wait take`` is :func:`soundseek.runtime.transport.zenoh_bus.take` (``get_nowait``
first), the bus's wait since the fix.

    python benchmarks/probe_simplequeue.py --wait raw --seconds 30
    python benchmarks/probe_simplequeue.py --wait take --seconds 30

Prints one line: waits, rescues (waits that hung), the longest wait that ended by itself.
Exit status 0 when no wait hung, 1 otherwise.
"""

from __future__ import annotations

import argparse
import os
import queue
import subprocess
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from soundseek.runtime.transport.zenoh_bus import take  # noqa: E402

HUNG_AFTER = 1.0  #: a wait of this long on an empty queue, whose timeout is far shorter, hung [s]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--wait", choices=("raw", "take"), default="raw")
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--timeout", type=float, default=2e-5, help="each wait's timeout [s]")
    ap.add_argument("--hogs", type=int, default=3, help="busy processes on the same core")
    ap.add_argument("--cpu", type=int, default=0)
    ap.add_argument(
        "--work-us", type=float, default=200.0, help="busy work between waits (a node's tick) [µs]"
    )
    a = ap.parse_args(argv)
    os.sched_setaffinity(0, {a.cpu})
    hogs = [
        subprocess.Popen(
            [
                sys.executable,
                "-c",
                f"import os; os.sched_setaffinity(0, {{{a.cpu}}})\nwhile 1: pass",
            ]
        )
        for _ in range(a.hogs)
    ]
    q: queue.SimpleQueue = queue.SimpleQueue()
    wait = q.get if a.wait == "raw" else (lambda timeout: take(q, timeout))
    entered = [None]
    rescues = [0]
    done = threading.Event()

    def watch() -> None:
        while not done.wait(0.1):
            t = entered[0]
            if t is not None and time.monotonic() - t > HUNG_AFTER:
                rescues[0] += 1
                entered[0] = None
                q.put("rescue")

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    waits, longest = 0, 0.0
    t_end = time.monotonic() + a.seconds
    try:
        while time.monotonic() < t_end:
            q.put("message")  # a delivery, taken: the queue's internal lock is free again
            q.get()
            busy_until = time.perf_counter() + a.work_us * 1e-6
            while time.perf_counter() < busy_until:  # the node's work: descheduled anywhere
                pass
            t0 = entered[0] = time.monotonic()
            try:
                wait(timeout=a.timeout)
                rescued = True
            except queue.Empty:
                rescued = False
            dt = time.monotonic() - t0
            entered[0] = None
            waits += 1
            if not rescued:
                longest = max(longest, dt)
    finally:
        done.set()
        for h in hogs:
            h.kill()
            h.wait()
    print(
        f"{a.wait}: {waits} waits of {a.timeout * 1e6:g} µs on cpu {a.cpu} with {a.hogs} hogs in "
        f"{a.seconds:g} s: {rescues[0]} hung (rescued after {HUNG_AFTER:g} s); the longest that "
        f"ended by itself {longest * 1e3:.1f} ms"
    )
    return 1 if rescues[0] else 0


if __name__ == "__main__":
    sys.exit(main())

"""What an idle core costs the next tick: an agent's tick of work, run back to back or with gaps.

In the lockstep each process works a fraction of a millisecond per tick and then waits; on this
machine (a 2-core VM) a core that went idle in the wait runs the next tick's code several times
slower. This probe shows it without Zenoh: it replays agent 0's messages of a short in-memory run
through the agent's own receive path (``soundseek.core.node.dispatch``: decode, guard, node step,
encode) in one process pinned to one core, and reports the median CPU time per tick

* back to back;
* with ``--gap`` ms of sleep after every message (the core idles, as in the lockstep);
* the same gaps with a spinner at Linux ``SCHED_IDLE`` priority pinned to the same core: it runs
  only when nothing else wants the core, so the core never idles but the probe is not slowed.

Usage: ``python benchmarks/probe_idle.py [--gap 2] [--repeats 3] [--cpu 0]``. It starts and
stops only its own spinner process, by pid.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import inboxes, replay  # noqa: E402

_SPIN = "import os; os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))\nwhile True: pass\n"


def messages():
    """Agent 0's deliveries of an 8 s multi-source run (10 ms period), in arrival order."""
    from soundseek.core.params import Scenario

    s = Scenario(seed=2).replace(multi__duration=8.0)
    return s, inboxes(s)[1]


def per_tick(s, mine, gap_s: float) -> float:
    """Median CPU µs of one delivery through the agent's receive path."""
    from agent.node import agent_node

    return statistics.median(replay(agent_node(s, "local", 0), mine, gap_s=gap_s)) * 1e6


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gap", type=float, default=2.0, help="ms of sleep after each tick")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cpu", type=int, default=0, help="the core to pin to")
    a = ap.parse_args()
    if not hasattr(os, "sched_setaffinity") or not hasattr(os, "SCHED_IDLE"):
        print("probe_idle: needs Linux (sched_setaffinity, SCHED_IDLE)", file=sys.stderr)
        return 2
    os.sched_setaffinity(0, {a.cpu})
    s, mine = messages()
    per_tick(s, mine, 0.0)  # compile and warm up
    rows = {
        "back to back": [],
        f"{a.gap:g} ms gaps": [],
        f"{a.gap:g} ms gaps, SCHED_IDLE spinner on the core": [],
    }
    names = list(rows)
    for _ in range(a.repeats):
        rows[names[0]].append(per_tick(s, mine, 0.0))
        rows[names[1]].append(per_tick(s, mine, a.gap / 1e3))
        spinner = subprocess.Popen(["taskset", "-c", str(a.cpu), sys.executable, "-c", _SPIN])
        try:
            time.sleep(0.2)
            rows[names[2]].append(per_tick(s, mine, a.gap / 1e3))
        finally:
            spinner.kill()
            spinner.wait()
    print(
        f"probe_idle: agent 0's receive path, {len(mine)} deliveries per pass, core {a.cpu}, "
        f"load {' '.join(f'{x:.2f}' for x in os.getloadavg())}"
    )
    print("| ticks | median CPU µs per delivery (each pass) | median |")
    print("|---|---|---:|")
    for name, vals in rows.items():
        print(f"| {name} | {', '.join(f'{v:.0f}' for v in vals)} | {statistics.median(vals):.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

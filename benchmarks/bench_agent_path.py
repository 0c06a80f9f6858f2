"""An agent's receive path, before and after: CPU per tick, in-process, two trees alternating.

Captures agent 0's deliveries of a default multi-source run (``--duration`` sim s) and replays
them through its own receive path (``soundseek.core.node.dispatch``: decode, guard, tick,
encode), and its senses through decode and guard alone, in a child process per tree (``--before
REV``, exported by ``git archive``, and this checkout or ``--after REV``), the trees alternating
``--repeats`` times; prints the CPU µs per tick of each (the minimum of 3 replays in a child) and
their medians.

    python benchmarks/bench_agent_path.py --repeats 3
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from bench_quickstart import BEFORE, ROOT, export  # noqa: E402
from common import loadavg  # noqa: E402

CHILD = """
import json, sys, time
sys.path.insert(0, sys.argv[1] + "/benchmarks")
from common import inboxes, replay
from agent.node import agent_node
from soundseek.core import wire
from soundseek.core.guard import AgentGuard
from soundseek.core.params import Scenario
s = Scenario().replace(multi__duration=float(sys.argv[2]))
_cmds, mine = inboxes(s)
senses = [(k, p) for k, p in mine if "/world/sense/" in k]
path, guard = [], []
for _ in range(3):
    path.append(sum(replay(agent_node(s, "local", 0), mine)))
    g = AgentGuard(s, "local", 0)
    dec = getattr(g, "decode", None) or (lambda k, p: wire.decode_on_key("local", k, p))
    t0 = time.thread_time()
    for k, p in senses:
        g.admit(k, dec(k, p))
    guard.append(time.thread_time() - t0)
print(json.dumps({"path": 1e6 * min(path) / len(senses), "guard": 1e6 * min(guard) / len(senses)}))
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--before", default=BEFORE)
    ap.add_argument("--after", default="")
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    trees = {"before": export(args.before), "after": export(args.after) if args.after else ROOT}
    got: dict = {"before": [], "after": []}
    print("| repeat | tree | agent path µs per tick | decode + guard µs per sense | load |")
    print("|---|---|---|---|---|")
    for i in range(args.repeats):
        for name, tree in trees.items():
            env = dict(os.environ, PYTHONPATH=str(tree))
            out = subprocess.run(
                [sys.executable, "-c", CHILD, str(tree), str(args.duration)],
                env=env,
                cwd=str(tree),
                check=True,
                capture_output=True,
                text=True,
            ).stdout
            r = json.loads(out.strip().splitlines()[-1])
            got[name].append(r)
            print(f"| {i + 1} | {name} | {r['path']:.1f} | {r['guard']:.1f} | {loadavg()} |")
    print("\n| median | before | after | after / before |\n|---|---|---|---|")
    for key, what in (("path", "agent path µs per tick"), ("guard", "decode + guard µs/sense")):
        b = statistics.median(r[key] for r in got["before"])
        a = statistics.median(r[key] for r in got["after"])
        print(f"| {what} | {b:.1f} | {a:.1f} | {a / b:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The ground station's CPU time per message in one process (no Zenoh): validate, count, record.

The messages are ``bench_ground_station.py``'s (the same cached capture of an 8-agent in-memory
multi run, every valid message in arrival order); each is handed to
``GroundStation.handle_raw`` with the normal :class:`Recorder` writing ``run.mcap`` at ``--log``.
Reported: CPU seconds of this process (all threads: the log's compressor, the flusher) per
message, the wall rate, and the log's size. It isolates the station's own work from the transport,
so two source trees can be compared back to back on a busy machine (CPU time moves less than wall
time there):

    python benchmarks/bench_gs_cpu.py --tree /path/to/old/checkout --tree .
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

REPO = Path(__file__).resolve().parents[1]

_ONE = """
import json, os, pickle, sys, tempfile, time
from pathlib import Path
sys.path.insert(0, sys.argv[1])
from ground_station.node import GroundStation, MessageCounts
from ground_station.recorder import Recorder, RecorderOptions
from soundseek.core.params import Scenario
s = Scenario.from_dict(json.loads(Path(sys.argv[2]).read_text()))
with open(sys.argv[3], "rb") as fh:
    msgs, _counts = pickle.load(fh)
out = Path(tempfile.mkdtemp())
counts = MessageCounts()
rec = Recorder(out / "run.mcap", s, "bench", RecorderOptions(level=sys.argv[4]), counts=counts)
gs = GroundStation(s, "bench", recorder=rec, counts=counts)
c0, w0 = time.process_time(), time.monotonic()
for key, payload in msgs:
    gs.handle_raw(key, payload)
rec.close()
c1, w1 = time.process_time(), time.monotonic()
tot = counts.totals()
print(json.dumps({"messages": len(msgs), "cpu_us": (c1 - c0) / len(msgs) * 1e6,
                  "rate": len(msgs) / (w1 - w0), "received": tot["received"],
                  "missed": tot["missed"], "rejected": tot["rejected"],
                  "log_bytes": (out / "run.mcap").stat().st_size}))
"""


def main() -> int:
    sys.path.insert(0, str(REPO / "benchmarks"))
    from bench_ground_station import load_messages, scenario_for

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tree", action="append", required=True, help="source tree (repeatable)")
    ap.add_argument("--level", default="standard")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--agents", type=int, default=8)
    ap.add_argument("--messages", type=int, default=300_000)
    args = ap.parse_args()
    s = scenario_for(args.agents, args.messages)
    load_messages(s)  # makes the cache if need be
    import hashlib

    tag = hashlib.sha256(s.to_json().encode()).hexdigest()[:16]
    cache = Path(tempfile.gettempdir()) / f"soundseek-gs-bench-{tag}.pkl"
    scen = Path(tempfile.mkdtemp()) / "scenario.json"
    scen.write_text(s.to_json())
    print(f"load average {os.getloadavg()[0]:.2f}; level {args.level}", flush=True)
    for r in range(args.repeats):
        for tree in args.tree:  # alternating, so that both see the same load
            t = str(Path(tree).resolve())
            out = subprocess.run(
                [sys.executable, "-c", _ONE, t, str(scen), str(cache), args.level],
                capture_output=True,
                text=True,
                cwd=t,
                check=True,
            )
            res = json.loads(out.stdout.strip().splitlines()[-1])
            print(f"run {r + 1} {tree}: {json.dumps(res)}", flush=True)
    print(f"load average {os.getloadavg()[0]:.2f}; {time.strftime('%Y-%m-%d %H:%M:%S UTC')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

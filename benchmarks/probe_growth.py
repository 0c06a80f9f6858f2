"""What grows with a run's length: the containers held by every node of an in-memory run.

Runs the default multi-source scenario in this process (``--bus memory``'s engine) for two
durations and measures, by attribute, the deep size (``sys.getsizeof`` over the contents) of every
list, dict, set and deque held by the world, each agent and its guard, the ground station, its
guard and its status trace, and its recorder (with the recorder's scene state and log); prints the
ones that grew, in bytes per sim second. A container that grows linearly here grows for the whole
of a long run (a day is 86,400 sim s). ``bench_memory.py`` measures the processes' resident memory.

    python benchmarks/probe_growth.py                 # 20 s against 60 s
    python benchmarks/probe_growth.py --short 50 --long 200
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import loadavg  # noqa: E402


def deep(o, seen=None) -> int:
    """Bytes of ``o`` and of what it holds (containers, msgspec Structs), each object once."""
    seen = set() if seen is None else seen
    if id(o) in seen:
        return 0
    seen.add(id(o))
    n = sys.getsizeof(o)
    if isinstance(o, dict):
        n += sum(deep(k, seen) + deep(v, seen) for k, v in o.items())
    elif isinstance(o, (list, tuple, set, frozenset)) or type(o).__name__ == "deque":
        n += sum(deep(x, seen) for x in o)
    elif hasattr(o, "__struct_fields__"):
        n += sum(deep(getattr(o, f), seen) for f in o.__struct_fields__)
    return n


def _containers(prefix: str, obj) -> dict:
    return {
        f"{prefix}.{k}": deep(v)
        for k, v in vars(obj).items()
        if isinstance(v, (list, dict, set)) or type(v).__name__ == "deque"
    }


def sizes(duration: float) -> dict:
    """attribute -> deep size [bytes] at the end of a ``duration`` s run."""
    from ground_station.node import GroundStation, MessageCounts
    from ground_station.recorder import Recorder, RecorderOptions
    from soundseek.core.params import Scenario
    from soundseek.runtime.engines import memory
    from world.node import WorldNode

    s = Scenario().replace(multi__duration=duration)
    with tempfile.TemporaryDirectory() as d:
        world = WorldNode(s, "local")
        counts = MessageCounts()
        rec = Recorder(Path(d) / "run.mcap", s, "local", RecorderOptions(), counts=counts)
        gs = GroundStation(s, "local", out_dir=d, recorder=rec, counts=counts, bus_name="memory")
        run = memory._MemoryRun(s, "local", world, gs, None)
        run.run(None)
        out = _containers("world", world) | _containers("world.guard", world.guard)
        out |= _containers("gs", gs) | _containers("gs.guard", gs.guard)
        out |= _containers("gs.trace", gs.trace) | _containers("recorder", rec)
        out |= _containers("recorder.view", rec.view) | _containers("recorder.log", rec.log)
        for a, slot in run.slots.items():
            out |= _containers(f"agent{a}", slot[1]) | _containers(f"agent{a}.guard", slot[1].guard)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--short", type=float, default=20.0, help="sim s of the first run")
    ap.add_argument("--long", type=float, default=60.0, help="sim s of the second run")
    args = ap.parse_args()
    print(f"load {loadavg()}")
    a, b = sizes(args.short), sizes(args.long)
    span = args.long - args.short
    print(f"\n| container | kB at {args.short:g} s | kB at {args.long:g} s | bytes per sim s |")
    print("|---|---|---|---|")
    for k in sorted(b, key=lambda k: a.get(k, 0) - b[k]):
        grew = (b[k] - a.get(k, 0)) / span
        if grew > 0:
            print(f"| {k} | {a.get(k, 0) / 1024:.1f} | {b[k] / 1024:.1f} | {grew:.0f} |")
    print(f"\nload {loadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The issue-28 reproduction: ``soundseek run --scenario multi --bus zenoh --clock realtime
--speed 1 --duration 45`` beside two CPU hogs (``yes > /dev/null``, started here and killed by
pid after each run), a few times; for each run its exit status, whether the summary is complete,
the agents missing and every body's top speed from the log's ``/world/state`` (every 100 ms;
a log cut short is read as far as it goes).

    python benchmarks/bench_realtime_hogs.py --runs 5 --out /tmp/hogs [-- extra run options]
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import msgspec
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader


def top_speeds(mcap_path: Path) -> tuple:
    """({agent: top speed}, sim time of the last snapshot) from a run's log."""
    top: dict = {}
    last = 0.0
    channels: dict = {}
    try:
        with open(mcap_path, "rb") as fh:
            for r in StreamReader(fh).records:
                if isinstance(r, Channel):
                    channels[r.id] = r.topic
                elif isinstance(r, Message) and channels.get(r.channel_id) == "/world/state":
                    st = msgspec.json.decode(r.data)  # (the log's wire channels are JSON)
                    last = st["t"]
                    for a, (vx, vy) in enumerate(st["vel"]):
                        top[a] = max(top.get(a, 0.0), math.hypot(vx, vy))
    except Exception:  # a log cut short (no summary section, a torn record): what was read
        pass
    return top, last


def one_run(out: Path, extra: list) -> dict:
    hogs = [subprocess.Popen(["yes"], stdout=subprocess.DEVNULL) for _ in range(2)]
    t0 = time.monotonic()
    try:
        r = subprocess.run(
            [sys.executable, "-m", "soundseek", "run", "--scenario", "multi", "--bus", "zenoh",
             "--clock", "realtime", "--speed", "1", "--duration", "45", "--out", str(out),
             *extra],
            capture_output=True, text=True, check=False,
        )  # fmt: skip
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    top, last = top_speeds(out / "run.mcap")
    summary_file = out / "summary.json"
    summary = json.loads(summary_file.read_text()) if summary_file.is_file() else None
    return {
        "status": r.returncode,
        "wall_s": round(time.monotonic() - t0),
        "summary": summary is not None,
        "complete": summary is not None and not summary.get("incomplete"),
        "missing": [m["agent"] for m in (summary or {}).get("agents_missing", [])],
        "top_speed": {a: round(v, 3) for a, v in sorted(top.items())},
        "last_snapshot_s": last,
        "actuation": (summary or {}).get("actuation"),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=3)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("extra", nargs="*", help="more options for soundseek run (after --)")
    a = p.parse_args()
    for i in range(1, a.runs + 1):
        print(json.dumps({"run": i, **one_run(a.out / f"run{i}", a.extra)}), flush=True)


if __name__ == "__main__":
    main()

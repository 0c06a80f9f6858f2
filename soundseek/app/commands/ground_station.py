"""``soundseek ground-station``: the ground-station process (the log, the summary)."""

from __future__ import annotations

import contextlib
from pathlib import Path

from soundseek.app.commands.options import (
    add_log_args,
    add_node_args,
    add_world_timeout,
    directory,
    keep_audio,
    node_process,
    out_dir,
    start_live,
)


def add_parser(sub) -> None:
    p = sub.add_parser("ground-station", help="the ground-station process (log, summary)")
    add_node_args(p)
    p.add_argument(
        "--out", required=True, type=directory, help="directory for run.mcap and summary.json"
    )
    add_log_args(p)
    add_world_timeout(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from ground_station.node import GroundStation, MessageCounts
    from ground_station.recorder import Recorder, RecorderOptions
    from soundseek.runtime.processes.loops import run_ground_station

    proc = node_process(args, "ground-station")
    keep_audio(args, proc.scenario, "ground-station")  # (again once a fetched scenario came)
    made = not Path(args.out).exists()  # (a run that never came leaves no empty --out)
    out = out_dir(args.out, "ground-station")
    if args.live is not None:  # the live server's threads take the station's CPU priority
        from soundseek.runtime.processes.priority import set_priority

        set_priority(args.priority)
    live = start_live(args, "ground-station")

    def build(proc):
        counts = MessageCounts()
        rec = Recorder(
            out / "run.mcap",
            proc.scenario,
            proc.run,
            RecorderOptions(
                level=args.log, keep_audio=keep_audio(args, proc.scenario, "ground-station")
            ),
            counts=counts,
            live=live,
        )
        return GroundStation(
            proc.scenario,
            proc.run,
            out_dir=out,
            recorder=rec,
            counts=counts,
            faults=proc.faults,
            bus_name="zenoh",
        )

    try:
        return run_ground_station(proc, build)
    finally:
        if live is not None:
            live.close()
        if made:
            with contextlib.suppress(OSError):  # (only an empty one: rmdir refuses others)
                out.rmdir()

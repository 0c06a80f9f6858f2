"""``soundseek world``: the world process (bodies, sources, acoustics, the clock)."""

from __future__ import annotations

from soundseek.app.commands.options import (
    add_clock_args,
    add_node_args,
    node_process,
)


def add_parser(sub) -> None:
    p = sub.add_parser("world", help="the world process (bodies, sources, acoustics, clock)")
    add_node_args(p)
    p.add_argument(
        "--join-timeout",
        type=float,
        default=30.0,
        help="wall seconds to wait at start for every expected agent (and the ground "
        "station) before giving up, naming the missing ones (default 30)",
    )
    p.add_argument("--no-wait-gs", action="store_true", help="start without a ground station")
    add_clock_args(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from soundseek.runtime.processes.loops import WorldOptions, run_world
    from world.node import WorldNode

    proc = node_process(args, "world")
    realtime = args.clock == "realtime"
    opts = WorldOptions(
        realtime=realtime,
        speed=args.speed,
        deadline=args.deadline,
        join_timeout=args.join_timeout,
        wait_for_gs=not args.no_wait_gs,
    )
    return run_world(
        proc,
        lambda proc: WorldNode(proc.scenario, proc.run, realtime=realtime, faults=proc.faults),
        opts,
    )

"""``soundseek status``: what runs a router carries, and how each is doing."""

from __future__ import annotations

from soundseek.app.commands.options import (
    bad_input,
    positive,
)
from soundseek.runtime.transport import zconfig


def add_parser(sub) -> None:
    p = sub.add_parser(
        "status", help="the runs on a router: processes alive, the world's time, each agent"
    )
    p.add_argument(
        "--connect",
        action="append",
        required=True,
        metavar="ENDPOINT",
        help="the router, e.g. tcp/10.0.0.1:7447 (repeatable)",
    )
    p.add_argument("--run", help="this run only (default: every run the router carries)")
    p.add_argument("--config", metavar="FILE.json5", help="Zenoh configuration file")
    p.add_argument(
        "--listen-time",
        type=positive,
        default=1.0,
        metavar="SECONDS",
        help="how long to hear the agents' status messages (default 1)",
    )
    p.add_argument(
        "--watch",
        type=positive,
        metavar="SECONDS",
        help="print it again every SECONDS until Ctrl-C (default: once)",
    )
    zconfig.add_tls_args(p)  # a secured router (--certs DIR: the `tool` identity by default)
    p.set_defaults(func=run)


def run(args) -> int:
    import time

    import zenoh

    from soundseek.runtime.processes.status import report, survey
    from soundseek.runtime.transport.zenoh_bus import ZenohBus

    if args.run is not None:
        try:
            from soundseek.core.wire import prefix

            prefix(args.run)
        except ValueError as exc:
            raise bad_input(f"soundseek status: --run: {exc}")
    where = ", ".join(args.connect)
    try:
        tls = zconfig.tls_from_args(args, "tool")
        config = zconfig.make_config("client", args.connect, None, args.config, tls=tls)
    except ValueError as exc:
        raise bad_input(f"soundseek status: {exc}")
    try:
        while True:
            try:
                bus = ZenohBus(config)
            except zenoh.ZError as exc:
                why = str(exc).split(" at /")[0].strip()  # (not the Rust source location)
                raise bad_input(f"soundseek status: cannot reach the router at {where}: {why}")
            try:
                runs = survey(bus, args.run, listen=args.listen_time)
            finally:
                bus.close()
            print("\n".join(report(runs, where)), flush=True)
            if args.watch is None:
                return 0 if any(any(st.tokens.values()) for st in runs.values()) else 1
            time.sleep(args.watch)
            print()
    except KeyboardInterrupt:
        return 0

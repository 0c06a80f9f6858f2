"""``soundseek certs``: the certificates and access control of a secured deployment."""

from __future__ import annotations

from pathlib import Path

from soundseek.app.commands.options import (
    directory,
)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "certs",
        help="a development CA and one certificate per process "
        "(mutual TLS, see deploy/secure/README.md)",
    )
    p.add_argument(
        "--out",
        default="deploy/secure/certs",
        type=directory,
        help="directory for the CA, certificates and keys (default "
        "deploy/secure/certs, git-ignored); kept ones are reused",
    )
    p.add_argument(
        "--agents",
        type=int,
        default=4,
        metavar="N",
        help="identities agent-0 .. agent-(N-1) (default 4)",
    )
    p.add_argument(
        "--ip",
        action="append",
        metavar="IP",
        help="another address of the router for its certificate (repeatable; "
        "127.0.0.1 is always in)",
    )
    p.add_argument(
        "--dns",
        action="append",
        metavar="NAME",
        help="another DNS name of the router for its certificate (repeatable; "
        "localhost is always in)",
    )
    p.add_argument("--days", type=int, default=365, help="validity (default 365)")
    p.add_argument(
        "--force",
        action="store_true",
        help="make a new CA and new certificates even if valid ones exist",
    )
    p.add_argument(
        "--run",
        default="local",
        help="run name of the Zenoh configs written to OUT/zenoh/ (default local)",
    )
    p.add_argument(
        "--router-host",
        default="127.0.0.1",
        help="router address in the client configs of OUT/zenoh/ (default 127.0.0.1)",
    )
    p.add_argument("--port", type=int, default=7447, help="router port in OUT/zenoh/ configs")
    p.set_defaults(func=run)


def run(args) -> int:
    from soundseek.runtime.transport import secure

    out = Path(args.out)
    try:
        report = secure.make_certs(
            out,
            args.agents,
            ips=args.ip or (),
            dns=args.dns or (),
            days=args.days,
            force=args.force,
        )
        configs = secure.write_configs(
            out / "zenoh",
            out.resolve(),
            args.run,
            args.agents,
            router_host=args.router_host,
            port=args.port,
        )
    except (secure.SecureError, ValueError) as exc:
        raise SystemExit(f"soundseek certs: {exc}")
    created = [n for n, what in report.items() if what == "created"]
    kept = [n for n, what in report.items() if what == "kept"]
    if created:
        print(f"created in {out}: {', '.join(created)}")
    if kept:
        print(f"kept (still valid): {', '.join(kept)}")
    print(
        f"zenoh configs for run {args.run!r}: {configs[0].parent}/"
        "{router,world,ground-station,agent-I,tool}.json5"
    )
    print(
        f"copy {out / 'ca.pem'} and a host's own <identity>.pem/.key to each host; "
        f"{out / 'ca.key'} stays here"
    )
    return 0

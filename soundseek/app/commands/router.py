"""``soundseek router``: a Zenoh router for deployments across machines."""

from __future__ import annotations

from soundseek.runtime.transport import zconfig


def add_parser(sub) -> None:
    p = sub.add_parser("router", help="a Zenoh router for deployments across machines")
    zconfig.add_zenoh_args(p)
    p.add_argument(
        "--run",
        dest="acl_run",
        action="append",
        metavar="NAME",
        help="(with --certs) run name the access control is written for "
        "(repeatable; default local)",
    )
    p.add_argument(
        "--agents",
        dest="acl_agents",
        type=int,
        default=4,
        metavar="N",
        help="(with --certs) agents 0..N-1 get an identity in the access control (default 4)",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    import zenoh

    from soundseek.runtime.transport.router import run_router

    acl = None
    try:
        tls = zconfig.tls_from_args(args, "router")
        if tls is not None:
            from soundseek.runtime.transport.secure import access_control

            acl = access_control(args.acl_run or ["local"], args.acl_agents)
        elif args.acl_run or args.acl_agents != 4:
            raise ValueError("--run and --agents set the access control, which needs --certs")
        config = zconfig.config_from_args(args, identity="router", acl=acl, mode="router")
    except ValueError as exc:
        raise SystemExit(f"soundseek router: {exc}")
    try:
        return run_router(config)
    except zenoh.ZError as exc:  # e.g. the port is already in use
        raise SystemExit(f"soundseek router: cannot start: {exc}")

"""``soundseek up PLAN.toml``: a run plan's processes (one host's, or all here)."""

from __future__ import annotations

from soundseek.app.commands.options import (
    bad_input,
)


def add_parser(sub) -> None:
    p = sub.add_parser("up", help="start a run plan's processes (one host's, or all here)")
    p.add_argument("plan", metavar="PLAN.toml", help="the run plan (see deploy/plans/)")
    p.add_argument("--host", help="start this host's processes only (default: all, here)")
    p.set_defaults(func=run)


def run(args) -> int:
    from soundseek.runtime.orchestration.plan import PlanError, load_plan, up

    try:
        plan = load_plan(args.plan)
        hosts = [plan.host(args.host).name] if args.host else sorted(plan.hosts)
    except PlanError as exc:
        raise bad_input(f"soundseek up: {args.plan}: {exc}")
    return up(plan, hosts)

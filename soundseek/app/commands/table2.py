"""``soundseek table2``: the paper's Table 2 (located targets)."""

from __future__ import annotations

from pathlib import Path

from soundseek.app.commands.options import (
    add_pool_options,
    directory,
    seed,
    with_pool,
)


def add_parser(sub) -> None:
    p = sub.add_parser("table2", help="the paper's Table 2 (located targets)")
    p.add_argument("--out", required=True, type=directory, help="directory for table2.csv")
    p.add_argument("--runs", type=int, default=10, help="seeds per number of targets (default 10)")
    p.add_argument("--targets", default="3-8", help="N or A-B (default 3-8)")
    p.add_argument("--seed", type=seed, default=0, help="seed of the first run")
    add_pool_options(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from soundseek.app import tables

    try:
        targets = tables.parse_targets(args.targets)
    except ValueError as exc:
        raise SystemExit(f"soundseek table2: {exc}")
    if args.runs < 1:
        raise SystemExit("soundseek table2: --runs must be at least 1")
    rows = with_pool(
        "table2",
        tables.table2,
        args.out,
        runs=args.runs,
        targets=targets,
        seed=args.seed,
        jobs=args.jobs,
        cluster=args.cluster,
    )
    print(tables.format_table2(rows))
    print(f"wrote {Path(args.out) / 'table2.csv'}")
    return 0

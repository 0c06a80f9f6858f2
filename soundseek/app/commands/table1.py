"""``soundseek table1``: the paper's Table 1 (convergence time)."""

from __future__ import annotations

from pathlib import Path

from soundseek.app.commands.options import (
    add_pool_options,
    directory,
    positive,
    with_pool,
)
from soundseek.core import params


def add_parser(sub) -> None:
    p = sub.add_parser("table1", help="the paper's Table 1 (convergence time)")
    p.add_argument("--out", required=True, type=directory, help="directory for table1.csv")
    p.add_argument("--seeds", type=int, default=1, help="seeds per cell (default 1)")
    p.add_argument("--cells", help="S2:K,... (default: all 15 cells of the paper)")
    p.add_argument("--doa-noise", choices=params.SAMPLERS, default="wrapped-normal")
    add_pool_options(p)
    p.add_argument("--time-limit", type=positive, default=2e4, help="sim seconds per run")
    p.set_defaults(func=run)


def run(args) -> int:
    from soundseek.app import tables

    try:
        cells = tables.parse_cells(args.cells) if args.cells else None
    except ValueError as exc:
        raise SystemExit(f"soundseek table1: {exc}")
    if args.seeds < 1:
        raise SystemExit("soundseek table1: --seeds must be at least 1")
    rows = with_pool(
        "table1",
        tables.table1,
        args.out,
        seeds=args.seeds,
        cells=cells,
        sampler=args.doa_noise,
        jobs=args.jobs,
        time_limit=args.time_limit,
        cluster=args.cluster,
    )
    print(tables.format_table1(rows))
    print(f"wrote {Path(args.out) / 'table1.csv'}")
    return 0

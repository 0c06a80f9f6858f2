"""``soundseek robustness``: what peer-link loss and partitions cost the search."""

from __future__ import annotations

import sys
from pathlib import Path

from soundseek.app.commands.options import (
    add_pool_options,
    bad_input,
    directory,
    positive,
    seed,
)


def add_parser(sub) -> None:
    p = sub.add_parser("robustness", help="what peer-link loss and partitions cost the search")
    p.add_argument(
        "--out", required=True, type=directory, help="directory for robustness.csv and figures"
    )
    p.add_argument(
        "--seeds", "--runs", dest="seeds", type=int, default=20, help="seeds per configuration"
    )
    p.add_argument("--preset", default="dropout", help="dropout (default), paper, paper100 or long")
    p.add_argument(
        "--configs",
        help="comma-separated configuration or group names (dropout, sharing; default: all)",
    )
    p.add_argument("--seed", type=seed, default=0, help="seed of the first run")
    p.add_argument("--duration", type=positive, help="sim seconds per run (default: preset's)")
    p.add_argument(
        "--report", action="store_true", help="no runs: tables and figures of the CSV in --out"
    )
    add_pool_options(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from soundseek.app import robustness, stats
    from soundseek.runtime.engines.pool import PoolError, cluster_address

    try:
        if args.report:
            rows = robustness.report(args.out, args.preset)
        else:
            rows = robustness.robustness(
                args.out,
                seeds=args.seeds,
                preset=args.preset,
                names=args.configs,
                jobs=args.jobs,
                seed=args.seed,
                cluster=cluster_address(args.cluster),
                duration=args.duration,
            )
    except (robustness.SweepError, PoolError) as exc:
        raise bad_input(f"soundseek robustness: {exc}")
    except Exception as exc:  # the cluster gave up on a run (e.g. every worker lost)
        print(
            f"soundseek robustness: the sweep stopped: {type(exc).__name__}: {exc}; "
            "finished runs are in the CSV, run the command again to finish",
            file=sys.stderr,
        )
        return 1
    print(stats.format_table(rows, robustness.header_of(rows)))
    print(f"wrote {Path(args.out) / 'robustness_tables.md'} (every table) and the figures")
    return 0

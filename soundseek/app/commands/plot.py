"""``soundseek plot``: the paper's figures drawn from a run's log."""

from __future__ import annotations

import sys

from soundseek.app.commands.options import (
    bad_input,
    directory,
)


def add_parser(sub) -> None:
    p = sub.add_parser("plot", help="draw the paper's figures from a run's log")
    p.add_argument("log", help="RUN.mcap or a run directory")
    p.add_argument("--out", required=True, type=directory, help="directory for the figures (PNG)")
    p.set_defaults(func=run)


def run(args) -> int:
    from mcap.exceptions import McapError

    from soundseek.app.loginfo import log_path, not_mcap, truncation_warning
    from soundseek.app.plot import load_run, plot_run

    src = log_path(args.log, "plot")
    try:
        why = not_mcap(src)
        if why is not None:
            raise bad_input(f"soundseek plot: {src} is not a readable MCAP log ({why})")
        run = load_run(src)
        if not run["complete"]:
            line = truncation_warning(src, run["messages"], run["last_time"], run["error"])
            print(line, file=sys.stderr)
        paths = plot_run(src, args.out, run=run)
    except ValueError as exc:
        raise SystemExit(f"soundseek plot: {exc}")
    except McapError as exc:
        raise bad_input(f"soundseek plot: {src} is not a readable MCAP log ({exc})")
    for p in paths:
        print(p)
    return 0

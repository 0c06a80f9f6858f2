"""The ``soundseek`` command line: runs, the paper's tables, plots, and the distributed processes.

A dispatcher: each subcommand is a module of :mod:`soundseek.app.commands` (``inspect`` is
:mod:`soundseek.app.loginfo`) with its parser (``add_parser``) and what it runs; what a command
needs beyond its options (the model, Zenoh sessions, numba) it imports when it runs, so that
``soundseek --version`` and ``--help`` stay fast.
"""

from __future__ import annotations

import argparse
import os
import sys

from soundseek import __version__
from soundseek.app import loginfo
from soundseek.app.commands import (
    agent,
    calibrate,
    certs,
    ground_station,
    plot,
    robustness,
    router,
    run,
    status,
    table1,
    table2,
    up,
    world,
)

#: the subcommands, in the order ``soundseek --help`` lists them
COMMANDS = (
    run,
    world,
    agent,
    ground_station,
    up,
    status,
    router,
    certs,
    table1,
    table2,
    robustness,
    plot,
    calibrate,
    loginfo,
)


def make_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="soundseek", description=__doc__.split("\n\n")[0])
    ap.add_argument("--version", action="version", version=f"soundseek {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)
    for command in COMMANDS:
        command.add_parser(sub)
    return ap


def main(argv=None) -> int:
    args = make_parser().parse_args(argv)
    try:
        return args.func(args)
    except BrokenPipeError:  # the reader left (`soundseek status | head`): no traceback
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # (Python flushes stdout again at exit)
        return 1


if __name__ == "__main__":
    sys.exit(main())

"""A process's CPU priority: the choices the command line offers and how a process takes one.

A file of its own, beside the process loops, because the command line offers the choices at
parse time: importing the loops (the nodes, numba) there would slow ``soundseek --version``."""

from __future__ import annotations

import logging
import os

log = logging.getLogger("soundseek")

#: CPU priorities a world, agent or ground-station process can take
PRIORITIES = ("normal", "low", "idle")


def set_priority(priority: str) -> str:
    """Lower this process's CPU priority (threads started later inherit it).

    ``normal`` leaves it; ``low`` is nice 19; ``idle`` is Linux's ``SCHED_IDLE`` (the process
    runs only when no normal process wants the CPU), or nice 19 where that policy is missing.
    Lowering one's own priority needs no privilege. Returns what the process runs at now.
    """
    if priority not in PRIORITIES:
        raise ValueError(f"unknown priority {priority!r}")
    if priority == "normal":
        return f"normal (nice {os.nice(0)})"
    if priority == "idle" and hasattr(os, "SCHED_IDLE"):
        try:
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
            return "idle (SCHED_IDLE)"
        except OSError as exc:
            log.warning("SCHED_IDLE refused (%s); using nice 19", exc)
    os.nice(19 - os.nice(0))
    return "low (nice 19)"

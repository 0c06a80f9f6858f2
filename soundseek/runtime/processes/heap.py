"""The start-up heap of a process that runs one node (or one whole run) until it exits.

What start-up makes (modules, numba's compiled kernels and their type caches, the scenario,
the nodes) lives as long as the process. Left to the cyclic collector, every full collection
walks all of it mid-run, which in a ground station's process was a large part of its CPU
(benchmarks/HISTORY.md#the-collector-and-the-start-up-heap-gcfreeze-issue-29). Frozen, the
collector only walks what the run itself allocates.
"""

from __future__ import annotations

import gc


def freeze_start_up() -> None:
    """Collect what start-up left behind, then move everything alive now out of the
    collector's generations (``gc.freeze``). Call it once, when start-up is over: objects made
    before it are never collected afterwards."""
    gc.collect()
    gc.freeze()

"""How much of a run ``run.mcap`` keeps: the log levels of ``--log full|standard|light``.

The ground station receives, validates and counts every message whatever the level (so
``summary.json``, its digest and its counts are the same at every level); the level only says
which raw wire messages the log keeps. The derived channels Foxglove shows (``/scene``,
``/scene/trails``, ``/tf``, ``/log``, ``/plot/*``, ``/summary``) and the metadata are kept at
every level, and so are the low-rate raw channels (``/world/state``, ``/world/end``,
``/world/log``, ``/agent/<i>/status``, ``/agent/<i>/final``, ``/map/areas/<i>``) that
``soundseek plot`` and the derived channels are built from.

=========== ==================================================================================
level       raw messages left out
=========== ==================================================================================
``full``    none: every valid message, as it came
``standard`` ``sense`` (``/world/sense/<i>``): the world's per-period sense messages, most of the
            bytes, which a re-run of the same scenario and seed regenerates exactly
``light``   ``sense``, ``cmd`` (``/agent/<i>/cmd``) and ``reading`` (``/formation/reading/<i>``):
            every per-period message
=========== ==================================================================================
"""

from __future__ import annotations

from soundseek.core import wire

FULL, STANDARD, LIGHT = "full", "standard", "light"

#: level -> the wire kinds whose raw messages the log leaves out
LEFT_OUT = {
    FULL: frozenset(),
    STANDARD: frozenset({"sense"}),
    LIGHT: frozenset({"sense", "cmd", "reading"}),
}

LEVELS = tuple(LEFT_OUT)

#: the command line's default (README: "Log levels" says why)
DEFAULT = STANDARD

_KEYS = {"sense": wire.key_sense, "cmd": wire.key_cmd, "reading": wire.key_reading}


def check(level: str) -> str:
    if level not in LEFT_OUT:
        raise ValueError(f"unknown log level {level!r}; expected one of {', '.join(LEVELS)}")
    return level


def unlogged_keys(run: str, n_agents: int, level: str) -> frozenset:
    """The keys whose raw messages a log at ``level`` leaves out (every agent of the run)."""
    return frozenset(
        _KEYS[kind](run, a) for kind in sorted(LEFT_OUT[check(level)]) for a in range(n_agents)
    )

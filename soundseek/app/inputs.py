"""Checks of ``soundseek run``'s options against each other: an option that cannot apply to the
chosen bus is refused with the reason, never silently ignored.

(The scenario options are checked where the scenario is built, :func:`soundseek.app.cli.
build_scenario`: ``--targets`` and ``--agents`` are refused for the single-source formation, the
measurement noise ``--sigma-d2``/``--k-theta`` applies to both scenarios.)
"""

from __future__ import annotations

#: the options of ``run`` that only a distributed run (``--bus zenoh``) uses: (attribute, flag,
#: the value that means "not given")
ZENOH_ONLY = (
    ("listen", "--listen", None),
    ("clock", "--clock", "lockstep"),
    ("speed", "--speed", 1.0),
    ("deadline", "--deadline", 5.0),
    ("gs_priority", "--gs-priority", None),
    ("agent_priority", "--agent-priority", None),
    ("secure", "--secure", False),
    ("certs", "--certs", None),
    ("restart", "--restart", "never"),
    ("restart_delay", "--restart-delay", 1.0),
    ("max_restarts", "--max-restarts", 3),
)


def not_for_memory_bus(args) -> str | None:
    """Why ``args`` cannot run on ``--bus memory`` (None if they can): the zenoh-only options
    given, named."""
    if getattr(args, "bus", "memory") != "memory":
        return None
    given = [flag for attr, flag, unset in ZENOH_ONLY if getattr(args, attr, unset) != unset]
    if not given:
        return None
    which = ", ".join(given)
    return (
        f"{which} {'applies' if len(given) == 1 else 'apply'} to --bus zenoh only (with "
        "--bus memory every node runs in this process, on no clock but the sim's)"
    )

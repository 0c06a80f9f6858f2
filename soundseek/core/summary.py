"""The run's summary (``summary.json`` and the log's ``/summary``), declared once.

:class:`Summary` is a run's summary: what ran, where the world ended, the results of the
scenario, the counts of messages, and what ``soundseek run`` adds after the ground station wrote
it. :class:`Partial` is the summary of a run that did not end (interrupted, or its log failed).
Each section is a :class:`msgspec.Struct` below, each field with its meaning; a field whose
default is ``UNSET`` is absent from the file unless the run has it (``agents_missing`` only when
an agent is missing, ``actuation`` only when the world's limits bound, …). The fields are written
in the order declared here.

:func:`as_dict` gives a summary as the plain dict every caller reads and ``json.dump`` writes (the
file's bytes are those of that dict, as before this declaration); :func:`complete` adds fields to
a summary read back from its file; :func:`grid_time` puts a sim time on the tick grid (29.4, not
the 29.400000000000002 of ``tick * period``). ``python -m soundseek.core.summary docs/log.md``
rewrites the summary section of ``docs/log.md`` from this declaration (:func:`reference`; a test
checks it is current).
"""

import sys
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
import msgspec.inspect as mi
from msgspec import UNSET, Meta, UnsetType


def _f(tp, description: str, when: str = "always"):
    """A field's type with its meaning and when a summary has it (``when``, for the docs)."""
    return Annotated[tp, Meta(description=description, extra={"when": when})]


def grid_time(t, period_ms: int = 1):
    """Sim time ``t`` [s] on the grid of ``period_ms`` (a control period, whole milliseconds):
    the nearest multiple, as the decimal a person reads; None stays None."""
    if t is None:
        return None
    return round(t * 1000.0 / period_ms) * period_ms / 1000.0


def _builtin(obj):
    if hasattr(obj, "item"):  # a numpy scalar
        return obj.item()
    raise TypeError(f"a summary holds numbers, strings, lists and maps, not {type(obj).__name__}")


# ---------------------------------------------------------------- sections
class KeyCounts(msgspec.Struct):
    """The messages of one key (or all of them, summed): see [Counts](#counts)."""

    received: _f(int, "messages taken (valid, duplicates included)")
    missed: _f(int, "sequence numbers never received (from per-sender gaps)")
    rejected: _f(int, "messages refused by validation")


class Missing(msgspec.Struct):
    """An agent missing from the run's end (each is also a line on `/log`)."""

    agent: _f(int, "the agent's id")
    reason: _f(
        Literal["refused", "left", "lost", "never joined"],
        "`refused`: its scenario differed from the world's; `left`: its liveliness went, "
        "without a scripted kill, and it did not come back; `lost`: braked and no final state; "
        "`never joined`: the world gave up waiting for it",
    )
    detail: _f(str, "a sentence saying what happened")


class Search(msgspec.Struct):
    """multi: how the search went, defined in
    [robustness.md](robustness.md#the-metrics-in-every-multi-source-summaryjson-search-section-and-in-the-csv)."""

    located_at: _f(
        list[float | None], "sim time [s] of the 1st, 2nd, … located source; null = not by the end"
    )
    redundant_detections: _f(int, "detections of a source already located")
    spurious_detections: _f(int, "detections near no source")
    listening_s: _f(float, "sim seconds spent listening, summed over the agents")
    redundant_listening_s: _f(float, "of those, listening at a source already located")
    distance_m: _f(list[float], "the distance each agent travelled [m], by agent id")
    replicas_differ_fraction: _f(
        float | None, "the fraction of the run in which the agents' maps differed"
    )
    replicas_differ_longest_s: _f(float | None, "the longest such stretch [s]")


class Actuation(msgspec.Struct):
    """What the world's actuator limits did (see [parameters.md](parameters.md)); the five come together."""

    late_brakes: _f(
        int | UnsetType, "how many times a robot was braked for late commands", "with the others"
    ) = UNSET
    late_periods: _f(
        int | UnsetType,
        "the periods those brakes lasted, summed over the robots",
        "with the others",
    ) = UNSET
    accel_limited: _f(
        int | UnsetType,
        "periods a command was scaled back to the acceleration limit",
        "with the others",
    ) = UNSET
    speed_limited: _f(
        int | UnsetType, "physics steps a speed was held at the limit", "with the others"
    ) = UNSET
    top_speed: _f(
        float | UnsetType, "the fastest body [m/s], sampled every 100 ms", "with the others"
    ) = UNSET


class Faults(msgspec.Struct, kw_only=True):
    """What the faults file did (see [faults.md](faults.md#what-summaryjson-reports))."""

    lost: _f(dict[str, int], "messages the fault model dropped, per link class")
    sent: _f(dict[str, int], "messages sent, per link class")
    last_fault_end: _f(
        float | None, "sim time [s] the last partition or kill ended; null without one"
    )
    replicas_equal: _f(
        bool | None | UnsetType, "whether every agent ended with the same map", "multi"
    ) = UNSET
    map_converged_at: _f(
        float | None | UnsetType,
        "the first sim time [s] after `last_fault_end` at which every replica was the same "
        "(null without a partition or kill, or if never)",
        "multi",
    ) = UNSET
    events: _f(
        list[dict[str, Any]],
        "the fault windows in sim-time order, each with `t`, `event` (`loss active`, "
        "`partition start`, `partition end`, `kill`, `restart`) and what it acts on",
    )


class Lost(msgspec.Struct):
    """An agent whose process died (not by the faults file)."""

    agent: _f(int, "the agent's id")
    how: _f(str, "its last exit: `SIGKILL`, `status 1`, …")
    at_sim_time: _f(
        float | None, "when the world braked it [s], to its 100 ms snapshots; null if unknown"
    )
    at_wall_time: _f(
        float, "wall seconds since its host's supervisor started (`soundseek run` or `up`)"
    )
    restarts: _f(int, "how often it was started again")
    finished: _f(bool, "whether its final state came")


class Restart(msgspec.Struct):
    """One restart of `--restart on-failure`."""

    agent: _f(int, "the agent's id")
    restart: _f(int, "1, 2, … for this agent")
    after: _f(str, "the exit it followed")
    wall_time: _f(float, "wall seconds since `soundseek run` started")
    sim_time: _f(float | None, "the world's sim time [s] then")
    rejoined_at_sim_time: _f(float | None, "when the world took it back; null if never")


# ---------------------------------------------------------------- the fields, once each
Kind = _f(Literal["single", "multi"], "the scenario")
Seed = _f(int, "the seed")
Version = _f(str, "soundseek's version")
Bus = _f(Literal["memory", "zenoh"], "the bus the run used")
Run = _f(str, "the run name (the key prefix)")
SimTime = _f(float | None, "sim seconds where the world ended (null if it never began)")
Incomplete = _f(
    bool,
    "`true` when the ground station gave up waiting for some agent's final state, or "
    "(`--bus zenoh`) when an agent process was lost and sent none",
)
Messages = _f(dict[str, KeyCounts], "per key (relative to the run's prefix): its counts")
MessagesTotal = _f(KeyCounts, "the counts summed over the keys")
LogError = _f(
    str | UnsetType,
    "the log could not be written any more (a full disk): the line that said why",
    "when the log failed",
)
AgentsLost = _f(
    list[Lost] | UnsetType,
    "one entry per agent whose process died (not by the faults file)",
    "`--bus zenoh`",
)
RestartEvents = _f(
    list[Restart] | UnsetType, "each restart of `--restart on-failure`", "`--bus zenoh`"
)
RestartPolicy = _f(
    dict[str, Any] | UnsetType,
    "`restart`, `delay`, `max_restarts` as given (with `up`: agent id → its policy, "
    "when the agents' differ)",
    "`--bus zenoh`",
)


def _opt(tp, description: str, when: str):
    return _f(tp | UnsetType, description, when)


class Summary(msgspec.Struct, kw_only=True):
    """A run's summary, as the ground station wrote it and `soundseek run` completed it."""

    scenario: Kind
    seed: Seed
    version: Version
    bus: Bus
    run: Run
    sim_time: SimTime
    tick: _opt(int, "control periods run", "the run began") = UNSET
    reason: _f(
        Literal["converged", "time limit", "duration", "abandoned"],
        "why the world ended: `converged`, `time limit` (single); `duration` (multi); "
        "`abandoned` (it never began)",
    )
    abandoned: _opt(
        str,
        "why the world gave up before the run began (`the world gave up after 30 s waiting "
        "for agent 3`); then `sim_time` and `digest` are null and `agents_missing` names the "
        "agents that never joined",
        "the run never began",
    ) = UNSET
    control_period_ms: _opt(int, "the control period [ms]", "the run began") = UNSET
    digest: _f(
        str | None,
        "sha256 of the final bodies and every agent's final state: equal runs, equal digests",
    )
    agents_reporting: _f(list[int], "the agents whose final state reached the ground station")
    incomplete: Incomplete
    agents_missing: _opt(
        list[Missing],
        "the agents missing from the run's end (then `incomplete` is `true`); an agent the "
        "faults file kills is not missing",
        "an agent is missing",
    ) = UNSET
    t_s: _opt(
        float | None,
        "the first time [s] the formation listens with its centroid within the ball around the "
        "source and stays there; null if never",
        "single",
    ) = UNSET
    converged: _opt(bool | None, "whether the formation converged", "single") = UNSET
    final_distance: _opt(
        float | None, "the centroid's final distance to the source [m]", "single"
    ) = UNSET
    switches: _opt(int | None, "the formation's mode switches", "single") = UNSET
    located: _opt(int, "how many sources were located", "multi") = UNSET
    detections: _opt(list[list[float]], "the merged detections, [x, y] each", "multi") = UNSET
    areas: _opt(list[list[float]], "the merged explored areas, [x, y, r] each", "multi") = UNSET
    targets: _opt(list[list[float]], "the sources, [x, y] each", "multi") = UNSET
    replicas_equal: _opt(
        bool,
        "whether every agent in `agents_reporting` ended with the same map (after a loss, "
        "the survivors')",
        "multi",
    ) = UNSET
    search: _opt(Search, "how the search went", "multi") = UNSET
    actuation: _opt(
        Actuation, "what the world's actuator limits did", "the limits bound, or realtime"
    ) = UNSET
    faults: _opt(Faults, "what the faults file did", "`--faults`") = UNSET
    messages: Messages
    messages_total: MessagesTotal
    wall_time: _f(float, "the ground station's wall seconds from its start to the summary")
    log_error: LogError = UNSET
    agents_lost: AgentsLost = UNSET
    restart_events: RestartEvents = UNSET
    restart_policy: RestartPolicy = UNSET


class Partial(msgspec.Struct, kw_only=True):
    """The summary of a run that did not end (Ctrl-C, SIGTERM, a log that failed): what is known
    at the last sim time the ground station saw, `incomplete` and `interrupted`."""

    scenario: Kind
    seed: Seed
    run: Run
    version: Version
    sim_time: _f(float, "the last sim time [s] the ground station saw")
    incomplete: Incomplete
    interrupted: _f(Literal[True], "the run did not end")
    messages: Messages
    messages_total: _opt(KeyCounts, "the counts summed over the keys", "the counts are known") = (
        UNSET
    )
    log_error: LogError = UNSET
    agents_lost: AgentsLost = UNSET
    restart_events: RestartEvents = UNSET
    restart_policy: RestartPolicy = UNSET


def as_dict(summary: Summary | Partial) -> dict:
    """The summary as a plain dict in the declared order, absent fields left out."""
    return msgspec.to_builtins(summary, enc_hook=_builtin)


def _told(value):
    """An optional time of a supervisor's word on the grid (absent: None)."""
    return grid_time(None if value is UNSET else value)


def lost_of_word(agent: int, word, finished: bool) -> Lost:
    """``agents_lost``'s entry for ``agent`` from its host's latest word
    (:class:`soundseek.core.wire.AgentLost`; ``up`` across hosts)."""
    return Lost(
        agent=agent,
        how=word.how,
        at_sim_time=_told(word.at_sim_time),
        at_wall_time=word.at_wall_time,
        restarts=word.restarts,
        finished=finished,
    )


def restarts_of_word(agent: int, word) -> list:
    """``restart_events``' entries for ``agent`` from its host's latest word."""
    return [
        Restart(
            agent=agent,
            restart=e.restart,
            after=e.after,
            wall_time=e.wall_time,
            sim_time=_told(e.sim_time),
            rejoined_at_sim_time=_told(e.rejoined_at_sim_time),
        )
        for e in (word.restart_events or ())
    ]


def in_time(event) -> tuple:
    """The order of ``restart_events`` across hosts: by sim time (an unknown one last), then
    agent and restart (an entry as a dict, read back from the file, or a :class:`Restart`)."""
    get = event.get if isinstance(event, dict) else lambda k: getattr(event, k)
    t = get("sim_time")
    return (t is None, t or 0.0, get("agent"), get("restart"))


def complete(doc: dict, **fields) -> dict:
    """A summary read back from its file (``doc``) with ``fields`` set (added or replaced)."""
    cls = Partial if doc.get("interrupted") else Summary
    return as_dict(cls(**{**doc, **fields}))


# ---------------------------------------------------------------- documentation
BEGIN = "<!-- summary fields: generated by `python -m soundseek.core.summary docs/log.md` -->"
END = "<!-- end of the generated summary fields -->"
_SECTIONS = (KeyCounts, Missing, Search, Actuation, Faults, Lost, Restart)


def _type(t) -> str:
    """A field's type, in words."""
    if isinstance(t, mi.Metadata):
        return _type(t.type)
    if isinstance(t, mi.UnionType):
        return " or ".join(_type(x) for x in t.types)
    if isinstance(t, mi.ListType):
        return f"list of {_type(t.item_type)}"
    if isinstance(t, mi.DictType):
        return f"map {_type(t.key_type)} → {_type(t.value_type)}"
    if isinstance(t, mi.StructType):
        name = t.cls.__name__
        return f"[{name}](#{name.lower()})"
    if isinstance(t, mi.LiteralType):
        return " or ".join(f"`{v}`" if isinstance(v, str) else str(v).lower() for v in t.values)
    names = {
        mi.IntType: "int",
        mi.FloatType: "float",
        mi.StrType: "str",
        mi.BoolType: "bool",
        mi.NoneType: "null",
        mi.AnyType: "any",
    }
    return names[type(t)]


def _table(cls) -> list:
    out = ["| field | type | present | meaning |", "|---|---|---|---|"]
    for f in mi.type_info(cls).fields:
        meta = f.type if isinstance(f.type, mi.Metadata) else None
        desc = (meta.extra_json_schema or {}).get("description", "") if meta else ""
        when = (meta.extra or {}).get("when", "always") if meta else "always"
        out.append(f"| `{f.name}` | {_type(f.type)} | {when} | {desc} |")
    return out


def reference() -> str:
    """The summary's fields in Markdown (a section of ``docs/log.md``), from the declaration."""
    out = [
        BEGIN,
        "",
        " ".join(Summary.__doc__.split()) + " Its fields, in the order written:",
        "",
        *_table(Summary),
        "",
        "### Partial",
        "",
        " ".join(Partial.__doc__.split()),
        "",
        *_table(Partial),
    ]
    for cls in _SECTIONS:
        out += ["", f"### {cls.__name__}", "", " ".join(cls.__doc__.split()), "", *_table(cls)]
    return "\n".join(out + ["", END]) + "\n"


def rewrite(path: Path) -> None:
    """Replace the generated section of the Markdown file ``path`` with :func:`reference`."""
    text = path.read_text()
    head, rest = text.split(BEGIN, 1)
    _old, tail = rest.split(END + "\n", 1)
    path.write_text(head + reference() + tail)


def section(text: str) -> str:
    """The generated section of a Markdown text (as :func:`reference` writes it)."""
    return BEGIN + text.split(BEGIN, 1)[1].split(END + "\n", 1)[0] + END + "\n"


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python -m soundseek.core.summary docs/log.md")
    rewrite(Path(sys.argv[1]))

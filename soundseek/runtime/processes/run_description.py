"""One source of truth for a distributed run: what the world serves about it, and how the others
fetch it and learn that it is over.

The world answers queries on ``soundseek/<run>/world/run`` (:func:`key_run_info`) with a JSON
document: the scenario (as :meth:`Scenario.to_dict` gives it) and its fingerprint, the faults
file's text, the clock, and the run's state as the world sees it (``joining``, ``running``,
``ended``, ``gave up``, with its tick, sim time, live agents and the agents that refused or are
missing). An agent or a ground station started with no scenario of its own fetches it
(:func:`fetch`), waiting a bounded time and saying every few seconds whom it waits for;
``soundseek status`` reads the same document.

Two liveliness tokens carry what a waiting process must hear at once (a token needs no
subscription to a data key, and it goes when its process goes):

* ``<prefix>/alive/abort/world/<pid>``: the world gave up (it waited too long for agents or the
  ground station); every other process of the run exits with :data:`EXIT_ABANDONED`.
* ``<prefix>/alive/refused/<id>/<pid>``: agent ``id`` refused the run, its scenario being
  another than the world's; the world and the ground station report it, and the run is
  incomplete.

The exit statuses shared by the run's processes are in :mod:`soundseek.runtime.processes.exits`.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import dataclass, field

from soundseek import __version__
from soundseek.core import wire
from soundseek.core.faults import FaultPlan, faults_from_text
from soundseek.core.params import Scenario
from soundseek.runtime.processes.exits import EXIT_ABANDONED

#: the environment variable that sets :data:`SAY_EVERY` (seconds, a positive number)
SAY_EVERY_ENV = "SOUNDSEEK_SAY_EVERY"


def seconds_from_env(env: str, default: float, what: str) -> float:
    """``$ENV`` when it is set to a positive number of seconds, else ``default``; a value that
    is not one is said once on stderr (``what`` the default does: "reminding every"), and the
    default kept."""
    text = os.environ.get(env, "")
    if not text:
        return default
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        print(
            f"soundseek: {env}={text!r} is not a positive number of seconds: {what} {default:g} s",
            file=sys.stderr,
        )
        return default
    return value


#: wall seconds between two "waiting for ..." lines of a process that waits for others
SAY_EVERY = seconds_from_env(SAY_EVERY_ENV, 5.0, "reminding every")

JOINING, RUNNING, ENDED, GAVE_UP = "joining", "running", "ended", "gave up"


class RunInfoError(ValueError):
    """A run description that cannot be used (the text says why)."""


def key_run_info(run: str) -> str:
    return f"{wire.prefix(run)}/world/run"


def key_abort(run: str) -> str:
    return wire.key_token(run, "abort", "world", os.getpid())


def key_refused(run: str, ident) -> str:
    return wire.key_token(run, "refused", ident, os.getpid())


@dataclass
class WorldInfo:
    """What the world serves about its run; the world's loop updates :attr:`state` and the
    rest, and :meth:`payload` is called from Zenoh's thread for each query."""

    scenario: Scenario
    faults: FaultPlan | None = None
    clock: str = "lockstep"
    speed: float = 1.0
    node: object = None  # the WorldNode, for its tick, time, live agents and modes
    state: str = JOINING
    reason: str | None = None
    missing: list = field(default_factory=list)  # agents the world gave up waiting for
    refused: dict = field(default_factory=dict)  # agent -> why
    lost: dict = field(default_factory=dict)  # agent -> sim time it left (not back)

    def as_dict(self) -> dict:
        node = self.node
        doc = {
            "v": 1,
            "version": __version__,
            "pid": os.getpid(),
            "scenario": self.scenario.to_dict(),
            "fingerprint": self.scenario.fingerprint(),
            "faults": self.faults.source if self.faults is not None else None,
            "clock": self.clock,
            "speed": self.speed,
            "state": self.state,
            "reason": self.reason,
            "missing": list(self.missing),
            "refused": {str(a): why for a, why in sorted(self.refused.items())},
            "lost": {str(a): t for a, t in sorted(self.lost.items())},
        }
        if node is not None:
            doc.update(
                tick=int(node.tick),
                sim_time=float(node.time),
                end_time=float(self.scenario.end_time),
                live=sorted(node.live),
                modes=list(node.modes),
            )
        return doc

    def payload(self, _key: str = "") -> bytes:
        return json.dumps(self.as_dict()).encode()


@dataclass(frozen=True)
class Fetched:
    """A run description as a fetching process uses it."""

    scenario: Scenario
    faults: FaultPlan | None
    doc: dict


def parse(payload: bytes) -> Fetched:
    """The scenario and faults of a reply; a reply that does not hold a valid, self-consistent
    scenario is a :class:`RunInfoError`."""
    try:
        doc = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        raise RunInfoError(f"not a run description: {exc}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("scenario"), dict):
        raise RunInfoError("not a run description: no scenario")
    try:
        s = Scenario.from_dict(doc["scenario"])
    except (ValueError, TypeError) as exc:
        raise RunInfoError(f"the world's scenario is not valid here: {exc}") from None
    if s.fingerprint() != doc.get("fingerprint"):
        raise RunInfoError(
            f"the world's scenario has fingerprint {doc.get('fingerprint')} there and "
            f"{s.fingerprint()} here: is this the same soundseek release "
            f"({doc.get('version')} there, {__version__} here)?"
        )
    plan = None
    text = doc.get("faults")
    if text:
        try:
            plan = faults_from_text(text, s.n_agents, s.end_time)
        except ValueError as exc:
            raise RunInfoError(f"the world's faults file is not valid here: {exc}") from None
    return Fetched(s, plan, doc)


def query(bus, run: str, timeout: float = 1.0) -> Fetched | None:
    """One query for the run description; None if nobody answered (or nothing valid did)."""
    for _key, payload in bus.query(key_run_info(run), timeout=timeout):
        try:
            return parse(payload)
        except RunInfoError:
            continue
    return None


def lost_at(bus, run: str, timeout: float = 1.0) -> dict:
    """Agent -> the sim time the world braked it because it left (and it is not back), as the
    world recorded it; empty if the world does not answer. The one sim time of that event for
    everyone who reports it (the supervisor, the station's ``agents_missing``, status)."""
    got = query(bus, run, timeout=timeout)
    lost = (got.doc.get("lost") or {}) if got is not None else {}
    out = {}
    for a, t in lost.items():
        if str(a).isdigit() and isinstance(t, (int, float)) and not isinstance(t, bool):
            out[int(a)] = round(float(t), 9)
    return out


def fetch(bus, run: str, who: str, *, timeout: float, where: str = "", stop=None) -> Fetched:
    """The run description from the world, waiting up to ``timeout`` wall seconds and saying
    every :data:`SAY_EVERY` seconds that ``who`` waits for it; SystemExit(EXIT_ABANDONED) with
    one line when it does not come. A description that cannot be used is an exit too."""
    t0 = time.monotonic()
    said = t0
    at = f" at {where}" if where else ""
    while True:
        last_error = None
        for _key, payload in bus.query(key_run_info(run), timeout=1.0):
            try:
                return parse(payload)
            except RunInfoError as exc:
                last_error = exc
        if last_error is not None:
            say(who, f"cannot use the run description of run {run!r}: {last_error}")
            raise SystemExit(2)
        now = time.monotonic()
        if stop is not None and stop.flag:
            raise SystemExit(1)
        if now - t0 >= timeout:
            say(
                who,
                f"gave up after {timeout:.0f} s waiting for the world of run {run!r}{at} to "
                "serve the scenario (is the world started, with the same --run, on the same "
                "router? or give this process the scenario with --scenario-file)",
            )
            raise SystemExit(EXIT_ABANDONED)
        if now - said >= SAY_EVERY:
            said = now
            say(
                who,
                f"waiting for the world of run {run!r}{at} to serve the scenario "
                f"({now - t0:.0f} s of {timeout:.0f})",
            )
        time.sleep(0.2)


def say(who: str, line: str) -> None:
    print(f"soundseek {who}: {line}", file=sys.stderr, flush=True)


def abandon_reason(bus, run: str) -> str:
    """Why the world gave up, from its description (while it still serves it)."""
    got = query(bus, run, timeout=1.0)
    if got is None or not got.doc.get("reason"):
        return "gave up"
    return str(got.doc["reason"])

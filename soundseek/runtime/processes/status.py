"""``soundseek status --connect ENDPOINT [--run NAME]``: what runs a router carries, and how
each is doing; a soundseek ``ros2 node list``.

It only listens: the processes alive in each run come from their liveliness tokens
(``soundseek/<run>/alive/<role>/<id>/<pid>``), the world's tick, sim time and state from the run
description it serves (:mod:`soundseek.runtime.processes.run_description`; a query, not a publication), and each
agent's mode and the age of its last status message from the agents' status messages, heard for
``listen`` seconds. The world is asked after that window, so the snapshot is one moment: its sim
time is no older than any status shown, and a world that answers is listed alive. Nothing is
published.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

from soundseek.core import wire
from soundseek.core.bus import ALIVE, GONE, PUT, Delivery
from soundseek.runtime.processes import run_description

ROLE_NAMES = {"world": "world", "gs": "ground station"}


@dataclass
class RunStatus:
    run: str
    tokens: dict = field(default_factory=dict)  # (role, id) -> set of pids
    info: dict | None = None  # the world's run description
    statuses: dict = field(default_factory=dict)  # agent -> (wall time heard, Status)

    def alive(self, role: str, ident: int | str = "0") -> bool:
        return bool(self.tokens.get((role, ident)))

    def agents(self) -> set:
        return {i for (r, i), p in self.tokens.items() if r == "agent" and p}


#: how long survey keeps asking when the router has not answered yet (a just-opened session on a
#: loaded machine: its first questions may find nobody, though the run is there)
PATIENCE = 3.0


def survey(bus, run: str | None = None, listen: float = 1.0) -> dict:
    """run name -> :class:`RunStatus`, from what ``bus`` hears in ``listen`` seconds."""
    runs: dict = {}
    pattern = wire.key_tokens(run)
    patience = time.monotonic() + max(listen, PATIENCE)
    # who is there now: the router's answer, not a wait for the history to come (asked before
    # the watch: Zenoh 1.10 answers a liveliness query made right after a liveliness
    # subscriber's declaration with nothing); asked again while nobody answers, until patience
    keys = bus.alive_now(pattern, timeout=1.0)
    while not keys and time.monotonic() < patience:
        time.sleep(0.2)
        keys = bus.alive_now(pattern, timeout=1.0)
    for key in keys:
        _take(bus, runs, Delivery(ALIVE, key), run)
    bus.watch_alive(pattern)  # comings and goings while it listens
    names = list(runs) if run is None else [run]
    for name in names:
        runs.setdefault(name, RunStatus(name))
        bus.subscribe(wire.key_status(name, "*"))
    t_end = time.monotonic() + listen
    while time.monotonic() < t_end:
        _take(bus, runs, bus.recv(0.05), run)
    # the world is asked last, so its tick and sim time are no older than any status heard
    patience = max(patience, time.monotonic() + PATIENCE)
    for name in names:
        got = run_description.query(bus, name, timeout=1.0)
        while got is None and runs[name].alive("world") and time.monotonic() < patience:
            got = run_description.query(bus, name, timeout=1.0)  # a world that is there answers
        runs[name].info = got.doc if got is not None else None
    return runs


def _take(bus, runs: dict, d, only: str | None) -> None:
    if d is None:
        return
    if d.kind in (ALIVE, GONE):
        token = wire.parse_token(d.key, only)
        if token is None:
            return
        st = runs.setdefault(token.run, RunStatus(token.run))
        pids = st.tokens.setdefault((token.role, token.ident), set())
        (pids.add if d.kind == ALIVE else pids.discard)(token.pid)
    elif d.kind == PUT:
        parts = d.key.split("/")
        if len(parts) < 2 or parts[1] not in runs:
            return
        try:
            msg = wire.decode_on_key(parts[1], d.key, d.payload)
        except wire.WireError:
            return
        if msg.kind == "status":
            runs[parts[1]].statuses[msg.sender] = (time.monotonic(), msg)


def report(runs: dict, endpoint: str, now: float | None = None) -> list:
    """The lines ``soundseek status`` prints."""
    now = time.monotonic() if now is None else now
    if not runs:
        return [f"no soundseek run on {endpoint} (no process of any run is alive there)"]
    lines = []
    for name in sorted(runs):
        st = runs[name]
        info = st.info or {}
        # a world that answered is there, whether or not its liveliness token reached us yet
        here = {"world": st.alive("world") or st.info is not None, "gs": st.alive("gs")}
        procs = [ROLE_NAMES[r] for r in ("world", "gs") if here[r]]
        agents = sorted(st.agents())
        procs.append(f"{len(agents)} agent{'s' if len(agents) != 1 else ''}")
        lines.append(f"run {name}: alive: {', '.join(procs)}")
        if st.info is None:
            lines.append("  world: no answer (not started, or gone)")
        else:
            where = ""
            if "tick" in info:
                where = (
                    f", tick {info['tick']}, sim time {info['sim_time']:.2f} s of "
                    f"{info['end_time']:.2f} s"
                )
            reason = f" ({info['reason']})" if info.get("reason") else ""
            lines.append(f"  world: {info['state']}{reason}{where}, clock {info['clock']}")
        if st.alive("abort", "world"):
            lines.append("  the world gave up: every process of the run is leaving")
        n = int(info.get("scenario", {}).get("multi", {}).get("n_agents", 0) or 0)
        if info.get("scenario", {}).get("kind") == "single":
            n = 4
        ids = sorted(set(range(n)) | set(agents) | set(st.statuses))
        refused = info.get("refused", {})
        lost = info.get("lost", {})
        for a in ids:
            alive = a in agents
            parts = [f"agent {a}: {'alive' if alive else 'not alive'}"]
            if st.alive("refused", a) or str(a) in refused:
                parts.append("refused the run (another scenario)")
            if str(a) in lost:
                parts.append(f"left at sim time {lost[str(a)]:.2f} s")
            heard = st.statuses.get(a)
            if heard is not None:
                wall, msg = heard
                mode = "listening" if msg.mode == 0.0 else "moving"
                parts.append(f"{mode}, last status {now - wall:.1f} s ago (sim time {msg.t:.2f} s)")
            else:
                parts.append("no status heard")
            lines.append("  " + ", ".join(parts))
    return lines

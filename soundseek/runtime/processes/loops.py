"""One node per OS process over Zenoh: the loops of the world, an agent and the ground station.

:func:`run_world`, :func:`run_agent` and :func:`run_ground_station` are a process's whole life:
warm up, take the CPU priority, open the Zenoh session, build the node and run its loop. Each loop
is single-threaded: it pulls deliveries from its bus inbox, hands them to its node
(:func:`soundseek.core.node.dispatch`) and publishes what the node returns. Membership comes from
liveliness tokens ``<prefix>/alive/<role>/<id>/<pid>``; a token is declared after the node's
subscriptions, so "alive" also means "ready to receive".
"""

from __future__ import annotations

import dataclasses
import logging
import os
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import zenoh

from agent.node import ScenarioMismatch
from ground_station.mcap_log import LogWriteError
from soundseek.core import wire
from soundseek.core.bus import ALIVE, GONE, PUT
from soundseek.core.faults import FaultPlan
from soundseek.core.node import Rejections, dispatch, dispatch_newest
from soundseek.core.params import Scenario
from soundseek.runtime.engines.memory import join_run, serve_agent, warm_up
from soundseek.runtime.processes import run_description
from soundseek.runtime.processes.exits import EXIT_ABANDONED, EXIT_INCOMPLETE, stop_on_log_failure
from soundseek.runtime.processes.heap import freeze_start_up
from soundseek.runtime.processes.priority import set_priority
from soundseek.runtime.processes.run_description import SAY_EVERY, WorldInfo
from soundseek.runtime.processes.scripted import Announcer
from soundseek.runtime.processes.watchdog import Watchdog
from soundseek.runtime.transport.zenoh_bus import Receive, ZenohBus

log = logging.getLogger("soundseek")


class Stop:
    """Set by SIGINT/SIGTERM: loops finish their current step and close cleanly."""

    def __init__(self) -> None:
        self.flag = False
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._set)

    def _set(self, *_a) -> None:
        self.flag = True


def token_key(run: str, role: str, ident) -> str:
    return wire.key_token(run, role, ident, os.getpid())


def parse_token(run: str, key: str) -> tuple | None:
    """(role, id) of a liveliness key of this run."""
    token = wire.parse_token(key, run)
    return None if token is None else (token.role, token.ident)


class Change(NamedTuple):
    """A membership change: ``role`` (``"agent"``, ``"world"``, ``"gs"``, ``"refused"``,
    ``"abort"``) ``ident`` (an agent's number; the token's name otherwise) came (``alive``) or
    went."""

    role: str
    ident: int | str
    alive: bool


class Members:
    """Who is alive, from liveliness events (several tokens per id count once)."""

    def __init__(self, run: str) -> None:
        self.run = run
        self.tokens: dict = {}

    def event(self, delivery) -> Change | None:
        """Apply an ALIVE/GONE delivery; returns the change, if membership changed."""
        info = parse_token(self.run, delivery.key)
        if info is None:
            return None
        before = self.alive(*info)
        keys = self.tokens.setdefault(info, set())
        if delivery.kind == ALIVE:
            keys.add(delivery.key)
        else:
            keys.discard(delivery.key)
        after = self.alive(*info)
        return Change(info[0], info[1], after) if after != before else None

    def alive(self, role, ident) -> bool:
        return bool(self.tokens.get((role, ident)))

    def agents(self) -> set:
        return {i for (r, i), keys in self.tokens.items() if r == "agent" and keys}


def _publish(bus, out) -> None:
    for key, payload in out:
        bus.publish(key, payload)


def linger_until_gs_gone(bus, members: Members, stop: Stop, timeout: float = 30.0) -> None:
    """Keep the session (and its last messages) up until the ground station has finished."""
    deadline = time.monotonic() + timeout
    while members.alive("gs", "0") and time.monotonic() < deadline and not stop.flag:
        d = bus.recv(0.05)
        if d is not None and d.kind in (ALIVE, GONE):
            members.event(d)


# ------------------------------------------------------------------ world
def world_loop(
    bus,
    node,
    run: str,
    *,
    join_timeout: float = 30.0,
    deadline: float = 5.0,
    stop: Stop | None = None,
    wait_for_gs: bool = True,
    info: WorldInfo | None = None,
) -> int:
    """Wait for the agents (and the ground station), then run the lockstep clock to the end."""
    stop = stop or Stop()
    info = info or WorldInfo(node.s, node=node)
    members = _world_join(bus, node, run, stop, join_timeout, wait_for_gs, info)
    if members is None:  # it gave up waiting for its members (or was stopped)
        return 1 if stop.flag else EXIT_ABANDONED
    info.state = run_description.RUNNING
    rej = Rejections("world")
    announcer = Announcer(run, node.s, info.faults)
    _publish(bus, node.start())
    tick_started = time.monotonic()
    last_tick = node.tick
    while not node.done and not stop.flag:
        d = bus.recv(0.05)
        if d is not None:
            if d.kind == PUT:
                _publish(bus, dispatch(node, run, d, rej))
                kinfo = wire.kind_of_key(run, d.key) if rej.last_ok else None  # (valid ones)
                if (
                    kinfo
                    and kinfo[0] == "cmd"
                    and kinfo[1] not in node.live
                    and kinfo[1] not in node.joining
                    and kinfo[1] not in node.killed
                    and kinfo[1] not in node.awaiting
                    and members.alive("agent", kinfo[1])
                ):
                    # braked for missing a deadline, but alive and answering again: let it back
                    log.warning("agent %d answers again at t=%.3f s: rejoins", kinfo[1], node.time)
                    _publish(bus, node.set_live(kinfo[1]))
            else:
                _membership(bus, node, members, d, info)
        if node.tick != last_tick:
            last_tick = node.tick
            tick_started = time.monotonic()
        elif time.monotonic() - tick_started > deadline and not node.done:
            late = sorted(a for a in node.live if a not in node.cmds)
            for a in late:
                log.warning("agent %d missed the deadline of tick %d: braking it", a, node.tick)
                _publish(bus, node.set_silent(a))
            _admit_joiners(bus, node)
            tick_started = time.monotonic()
        if node.actions:
            _publish(bus, announcer.drain(node))
    if node.actions:
        _publish(bus, announcer.drain(node))
    return _world_end(bus, node, members, stop, info)


def _world_end(bus, node, members, stop, info: WorldInfo) -> int:
    """The run is over (or stopped): the agents missing from its end, said and logged; the
    world's exit status (:data:`EXIT_INCOMPLETE` when an agent is missing)."""
    if not node.done:
        return 1
    info.state = run_description.ENDED
    missing = world_missing(node, info)
    for a, why in sorted(missing.items()):
        run_description.say("world", f"agent {a} is missing from the end of the run: {why}")
    linger_until_gs_gone(bus, members, stop)
    return EXIT_INCOMPLETE if missing else 0


def world_missing(node, info: WorldInfo) -> dict:
    """Agent -> why it is not in the run at its end (a scripted kill is not missing)."""
    out = {}
    for a in range(node.n):
        if a in node.live or a in node.killed:
            continue
        if a in info.refused:
            out[a] = f"refused the run ({info.refused[a]})"
        elif a in info.lost:
            out[a] = f"left at sim time {info.lost[a]:.2f} s and did not come back"
        else:
            out[a] = "braked (it missed the deadline) and did not answer again"
    return out


def wait_for_members(bus, node, run, members, stop, join_timeout, wait_for_gs) -> bool:
    expected = set(range(node.n))
    t0 = said = time.monotonic()
    while not stop.flag:
        if expected <= members.agents() and (members.alive("gs", "0") or not wait_for_gs):
            return True
        missing = sorted(expected - members.agents())
        what = [f"agent {a}" for a in missing]
        if wait_for_gs and not members.alive("gs", "0"):
            what.append("the ground station")
        now = time.monotonic()
        if now - t0 > join_timeout:
            print(
                f"soundseek world: gave up after {join_timeout:.0f} s waiting for "
                f"{', '.join(what)}",
                file=sys.stderr,
            )
            members.missing = missing
            members.gave_up = f"gave up after {join_timeout:.0f} s waiting for {', '.join(what)}"
            return False
        if now - said >= SAY_EVERY:
            said = now
            run_description.say(
                "world",
                f"waiting for {', '.join(what)} ({now - t0:.0f} s of {join_timeout:.0f})",
            )
        d = bus.recv(0.1)
        if d is not None and d.kind in (ALIVE, GONE):
            members.event(d)
    return False


def _world_join(bus, node, run, stop, join_timeout, wait_for_gs, info) -> Members | None:
    """The world's declarations, then the wait for its members; None if they did not come
    (then every process of the run is told, by the abort token, and given a moment to hear it)."""
    members = Members(run)
    bus.subscribe(wire.prefix(run) + "/agent/*/cmd")
    bus.watch_alive(wire.key_tokens(run))
    bus.declare_token(token_key(run, "world", "0"))
    if not wait_for_members(bus, node, run, members, stop, join_timeout, wait_for_gs):
        if not stop.flag:
            info.state = run_description.GAVE_UP
            info.reason = getattr(members, "gave_up", "the world gave up")
            info.missing = getattr(members, "missing", [])
            bus.declare_token(run_description.key_abort(run))
            _linger_until_alone(bus, members, stop)
        return None
    return members


def _linger_until_alone(bus, members: Members, stop: Stop, timeout: float = 5.0) -> None:
    """After giving up: serve the reason until the others have gone (at most ``timeout``)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not stop.flag:
        if not members.alive("gs", "0") and not members.agents():
            return
        d = bus.recv(0.05)
        if d is not None and d.kind in (ALIVE, GONE):
            members.event(d)


def _membership(bus, node, members, d, info: WorldInfo | None = None) -> None:
    change = members.event(d)
    if change and change.role == "refused" and change.alive and info is not None:
        agent = change.ident
        if not 0 <= agent < node.n:
            return
        why = "its scenario differs from the world's"
        info.refused[agent] = why
        run_description.say("world", f"agent {agent} refused the run: {why}")
        _publish(bus, node.log_line(4, f"agent {agent} refused the run: {why}"))
    if change and change.role == "agent":
        _, agent, alive = change
        if alive:
            _publish(bus, node.set_live(agent))
            log.warning("agent %d joined at t=%.3f s", agent, node.time)
            if info is not None:
                info.lost.pop(agent, None)
        else:
            log.warning("agent %d left at t=%.3f s: braking it", agent, node.time)
            scripted = agent in node.killed or not 0 <= agent < node.n  # (or not of the team)
            if info is not None and not scripted and not node.done:
                info.lost[agent] = node.time
                text = f"agent {agent} left at t={node.time:.3f} s: braking it"
                _publish(bus, node.log_line(3, text))
            _publish(bus, node.set_silent(agent))
            _admit_joiners(bus, node)


def _admit_joiners(bus, node) -> None:
    """No live agent is left to wait for, but some are waiting to join (lockstep): let them in.

    Joiners are admitted at the next period, which never comes with nobody live. It happens
    after a router restart, when every agent left and came back: the first to come back is
    admitted at once (``set_live`` brakes everybody for one period), the others wait for its
    command; were it lost (or late) before answering, the world would wait forever. As then,
    the world brakes everybody for one period and admits the joiners. Clean runs never get
    here (every agent stays live).
    """
    if not node.live and node.joining and not node.done and not node.realtime and not node.awaiting:
        _publish(bus, node.set_live(min(node.joining)))


def world_loop_realtime(
    bus,
    node,
    run: str,
    *,
    speed: float = 1.0,
    join_timeout: float = 30.0,
    stop: Stop | None = None,
    wait_for_gs: bool = True,
    info: WorldInfo | None = None,
) -> int:
    """The world on the wall clock, ``speed`` times faster than real time; late commands are
    held, stale ones replaced by the failsafe (see WorldNode.advance_realtime)."""
    if not speed > 0:
        raise ValueError("--speed must be positive")
    stop = stop or Stop()
    info = info or WorldInfo(node.s, node=node, clock="realtime", speed=speed)
    members = _world_join(bus, node, run, stop, join_timeout, wait_for_gs, info)
    if members is None:  # it gave up waiting for its members (or was stopped)
        return 1 if stop.flag else EXIT_ABANDONED
    info.state = run_description.RUNNING
    rej = Rejections("world")
    period = node.spp * node.s.physics.ts / speed
    announcer = Announcer(run, node.s, info.faults)
    _publish(bus, node.start())
    t0 = time.monotonic()
    start_tick = node.tick
    while not node.done and not stop.flag:
        if node.actions:
            _publish(bus, announcer.drain(node))
        due = t0 + (node.tick + 1 - start_tick) * period
        now = time.monotonic()
        if now >= due:
            _publish(bus, node.advance_realtime())
            continue
        d = bus.recv(min(0.05, due - now))
        if d is None:
            continue
        if d.kind == PUT:
            _publish(bus, dispatch(node, run, d, rej))
        else:
            _membership(bus, node, members, d, info)
    if node.actions:
        _publish(bus, announcer.drain(node))
    return _world_end(bus, node, members, stop, info)


# ------------------------------------------------------------------ agent
class WorldWatch:
    """What an agent or a ground station knows of the world's presence: it says every few
    seconds that it waits for it, and tells when the wait is over (the world gave up, or was
    away ``timeout`` wall seconds)."""

    def __init__(self, who: str, run: str, timeout: float) -> None:
        self.who, self.run, self.timeout = who, run, timeout
        self.absent_since: float | None = time.monotonic()
        self.said = time.monotonic()
        self.started = False  # the run is under way (a first sense or snapshot came)

    def event(self, change) -> None:
        if change and change.role == "world":
            self.absent_since = None if change.alive else time.monotonic()

    def check(self, members: Members, waiting_for: Callable[[], str] | None = None) -> str | None:
        """None while waiting makes sense; else the line to exit with."""
        now = time.monotonic()
        if members.alive("abort", "world"):
            return "abort"
        if self.absent_since is not None and now - self.absent_since > self.timeout:
            was = "left" if self.started else "did not come"
            return (
                f"the world of run {self.run!r} {was}: gave up after {self.timeout:.0f} s "
                "waiting for it"
            )
        if now - self.said >= SAY_EVERY and (self.absent_since is not None or not self.started):
            self.said = now
            if self.absent_since is not None:
                line = f"waiting for the world of run {self.run!r} ({now - self.absent_since:.0f} s"
                run_description.say(self.who, f"{line} of {self.timeout:.0f})")
            else:
                extra = waiting_for() if waiting_for is not None else ""
                run_description.say(self.who, f"waiting for the world to start the run{extra}")
        return None


def _world_gone(bus, run: str, who: str, why: str) -> int:
    """Say why this process stops (the world gave up or is gone): EXIT_ABANDONED."""
    if why == "abort":
        why = f"the world {run_description.abandon_reason(bus, run)}"
    run_description.say(who, f"{why}; exiting with status {EXIT_ABANDONED}")
    return EXIT_ABANDONED


def agent_loop(
    bus, node, run: str, *, stop: Stop | None = None, world_timeout: float = 120.0
) -> int:
    stop = stop or Stop()
    model = node.fault_model
    held: list = []
    members = Members(run)
    for key in node.subscriptions():
        bus.subscribe(key)
    join_run(bus, node, run, log)
    serve_agent(bus, node)
    bus.watch_alive(wire.key_tokens(run, "gs"))
    bus.watch_alive(wire.key_tokens(run, "world"))
    bus.watch_alive(wire.key_tokens(run, "abort"))
    if node.hears_members:
        bus.watch_alive(wire.key_tokens(run, "agent"))
    bus.declare_token(token_key(run, "agent", node.id))
    rej = Rejections(f"agent {node.id}")
    watch = WorldWatch(f"agent {node.id}", run, world_timeout)
    sense_key = wire.key_sense(run, node.id)
    later = None  # a membership event met while taking what was waiting (handled next)
    while not node.done and not stop.flag:
        d = bus.recv(0.2) if later is None else later
        later = None
        if d is not None:
            if d.kind == PUT:
                batch, later = waiting(bus, d)
                if len(batch) == 1:
                    _publish(bus, dispatch(node, run, d, rej, model, held))
                else:
                    _publish(bus, dispatch_newest(node, run, batch, rej, sense_key, model, held))
                watch.started = watch.started or node.tick >= 0
            else:
                change = members.event(d)
                watch.event(change)
                if change and change.role == "agent":
                    _publish(bus, node.member_changed(change.ident, change.alive))
        if d is not None and d.kind == PUT:
            continue  # (the world is there: its messages come)
        why = watch.check(members, lambda: " (it waits for every agent and the ground station)")
        if why is not None and not node.done:
            return _world_gone(bus, run, f"agent {node.id}", why)
    if node.done:
        linger_until_gs_gone(bus, members, stop)
    return 0 if node.done else 1


def waiting(bus, first, limit: int = 4096) -> tuple:
    """``first`` (a sample) and the samples already waiting behind it, in order, up to the first
    delivery that is not a sample (returned apart, to be handled next) or ``limit`` in all."""
    batch = [first]
    while len(batch) < limit:
        d = bus.recv(0)
        if d is None:
            break
        if d.kind != PUT:
            return batch, d
        batch.append(d)
    return batch, None


# ------------------------------------------------------------------ ground station
def ground_station_loop(
    bus,
    gs,
    run: str,
    *,
    stop: Stop | None = None,
    end_timeout: float = 10.0,
    world_timeout: float = 120.0,
    check_fp: str | None = None,
) -> int:
    """The station's loop; ``check_fp``: the fingerprint of a scenario this station was given,
    checked against the world's description as soon as the world is there."""
    stop = stop or Stop()
    members = Members(run)
    for key in gs.subscriptions():
        bus.subscribe(key)
    bus.watch_alive(wire.key_tokens(run))
    bus.declare_token(token_key(run, "gs", "0"))
    ended_at = None
    watch = WorldWatch("ground-station", run, world_timeout)
    n = gs.s.n_agents
    gs.world_left = lambda: run_description.lost_at(bus, run)

    def waiting_for() -> str:
        missing = sorted(set(range(n)) - members.agents())
        return f"; agents not here yet: {', '.join(map(str, missing))}" if missing else ""

    handle_raw = gs.handle_raw
    while not gs.done and not stop.flag:
        # (a batch: the checks below run once per batch, not once per message)
        for d in bus.recv_many(0.1):
            if d.kind == PUT:
                handle_raw(d.key, d.payload)
                if gs.done:
                    break
            else:
                change = members.event(d)
                watch.event(change)
                check_fp, rc = _station_member(bus, gs, run, change, check_fp)
                if rc is not None:
                    return rc
        watch.started = watch.started or gs.started_run
        if gs.end is not None and not gs.done:
            ended_at = ended_at or time.monotonic()
            if time.monotonic() - ended_at > end_timeout:
                log.warning(
                    "ground station: finals missing from agents %s; finishing",
                    sorted(gs.expected_finals() - set(gs.finals)),
                )
                gs.finish(incomplete=True)
        if gs.end is None:
            why = watch.check(members, waiting_for)
            if why is not None:
                if why == "abort":
                    got = run_description.query(bus, run, timeout=1.0)
                    reason = (got.doc.get("reason") if got else None) or "the world gave up"
                    missing = (got.doc.get("missing") if got else None) or []
                    gs.abandon(f"the world {reason}", missing)
                    why = f"the world {reason}"
                return _world_gone(bus, run, "ground-station", why)
    if not gs.done and gs.recorder is not None:
        gs.recorder.close()  # interrupted: finalise the log with what came
    if not gs.done:
        return 1
    return EXIT_INCOMPLETE if gs.summary.get("incomplete") else 0


def _station_member(bus, gs, run: str, change, check_fp):
    """What a membership change means to the station: (the fingerprint still to check against
    the world's, the status to exit with now or None)."""
    if not change:
        return check_fp, None
    if change.role == "agent":
        gs.member_changed(change.ident, change.alive)
    elif change.role == "refused" and change.alive and 0 <= change.ident < gs.s.n_agents:
        gs.refused(change.ident, "its scenario differs from the world's")
        run_description.say(
            "ground-station",
            f"agent {change.ident} refused the run: its scenario differs from the world's; the "
            "run will be incomplete",
        )
    elif change.role == "world" and change.alive and check_fp is not None:
        got = run_description.query(bus, run, timeout=1.0)
        if got is not None and got.scenario.fingerprint() != check_fp:
            run_description.say(
                "ground-station",
                f"this host's scenario differs from the world's (fingerprint {check_fp} here, "
                f"{got.scenario.fingerprint()} there): give every process the same scenario, or "
                "none (it is fetched from the world)",
            )
            if gs.recorder is not None:
                gs.recorder.close()
            return None, EXIT_INCOMPLETE
        return None, None
    return check_fp, None


# ------------------------------------------------------------------ whole processes
@dataclass(frozen=True)
class NodeProcess:
    """What every node process is given: its name, its run and how it joins it over Zenoh.

    ``scenario`` None: the process fetches the scenario (and the faults) from the world
    (:func:`soundseek.runtime.processes.run_description.fetch`), waiting up to ``world_timeout`` seconds.
    """

    name: str  # world, agent, ground-station: the prefix of its messages
    run: str
    scenario: Scenario | None
    config: zenoh.Config
    faults: FaultPlan | None = None
    connect: tuple = ()  # the --connect endpoints, named when the session cannot open
    priority: str = "normal"
    world_timeout: float = 120.0  # (agent, ground station) wall seconds without a world


@dataclass(frozen=True)
class WorldOptions:
    """The world process's clock: lockstep (``deadline``) or realtime (``speed``)."""

    realtime: bool = False
    speed: float = 1.0
    deadline: float = 5.0
    join_timeout: float = 30.0
    wait_for_gs: bool = True


def run_world(proc: NodeProcess, build: Callable, opts: WorldOptions = WorldOptions()) -> int:
    """The world process: ``build(proc)`` makes its node once the session is open. It serves
    the run's description (:class:`~soundseek.runtime.processes.run_description.WorldInfo`) from then on."""
    stop = Stop()
    # the lockstep's critical path reads its commands directly; a realtime world keeps the
    # callback inbox, for precise recv timeouts
    with _open_bus(proc, Receive.INBOX if opts.realtime else Receive.DIRECT) as bus:
        info = WorldInfo(
            proc.scenario,
            proc.faults,
            clock="realtime" if opts.realtime else "lockstep",
            speed=opts.speed,
        )
        # served before the warm-up, so that the agents fetch it and compile meanwhile
        bus.serve(run_description.key_run_info(proc.run), info.payload)
        _warm_up(proc.scenario, proc.name)
        node = info.node = build(proc)
        with Watchdog("world", lambda: bus.beats):
            if opts.realtime:
                return world_loop_realtime(
                    bus,
                    node,
                    proc.run,
                    speed=opts.speed,
                    join_timeout=opts.join_timeout,
                    stop=stop,
                    wait_for_gs=opts.wait_for_gs,
                    info=info,
                )
            return world_loop(
                bus,
                node,
                proc.run,
                join_timeout=opts.join_timeout,
                deadline=opts.deadline,
                stop=stop,
                wait_for_gs=opts.wait_for_gs,
                info=info,
            )


def _fetched(proc: NodeProcess, bus, who: str) -> NodeProcess:
    """``proc`` with the world's scenario and faults, if it was given none of its own."""
    if proc.scenario is not None:
        return proc
    got = run_description.fetch(
        bus, proc.run, who, timeout=proc.world_timeout, where=", ".join(proc.connect)
    )
    faults = proc.faults if proc.faults is not None else got.faults
    return dataclasses.replace(proc, scenario=got.scenario, faults=faults)


def run_agent(proc: NodeProcess, build: Callable, ident: int | None = None) -> int:
    """An agent process (exit 3 when the world runs another scenario: it says so, and tells
    the world and the ground station with a ``refused`` token before it goes)."""
    stop = Stop()
    given = proc.scenario is not None
    if given:
        _warm_up(proc.scenario, proc.name)
    with _open_bus(proc, Receive.DIRECT) as bus:
        proc = _fetched(proc, bus, f"agent {ident}" if ident is not None else "agent")
        if not given:  # compiled once the scenario is known, still before the token
            _warm_up(proc.scenario, proc.name)
        node = build(proc)
        try:
            with Watchdog(f"agent {node.id}", lambda: bus.beats):
                return agent_loop(bus, node, proc.run, stop=stop, world_timeout=proc.world_timeout)
        except ScenarioMismatch as exc:
            print(f"soundseek {exc}", file=sys.stderr, flush=True)
            bus.declare_token(run_description.key_refused(proc.run, node.id))
            time.sleep(1.0)  # long enough for the world and the station to see the token
            return EXIT_INCOMPLETE


def run_ground_station(proc: NodeProcess, build: Callable) -> int:
    """The ground-station process; it drains its subscriptions in batches (CPU over latency).
    Given a scenario, it checks it against the world's as soon as the world is there."""
    stop = Stop()
    given = proc.scenario
    with _open_bus(proc, Receive.POLL) as bus:
        if given is not None:
            got = run_description.query(bus, proc.run, timeout=1.0)
            if got is not None and got.scenario.fingerprint() != given.fingerprint():
                run_description.say(
                    "ground-station",
                    f"this host's scenario differs from the world's (fingerprint "
                    f"{given.fingerprint()} here, {got.scenario.fingerprint()} there): give "
                    "every process the same scenario, or none (it is fetched from the world)",
                )
                return EXIT_INCOMPLETE
            check = None if got is not None else given.fingerprint()
        else:
            check = None
        proc = _fetched(proc, bus, "ground-station")
        gs = build(proc)
        freeze_start_up()
        try:
            with Watchdog("ground-station", lambda: bus.beats):
                rc = ground_station_loop(
                    bus, gs, proc.run, stop=stop, world_timeout=proc.world_timeout, check_fp=check
                )
        except LogWriteError as exc:  # a full disk: stop, say so, keep what fits
            return stop_on_log_failure(exc, gs.recorder, gs.out_dir, proc.name)
        if gs.summary is not None:
            print(f"summary: {gs.out_dir / 'summary.json'}")
        return rc


def _warm_up(scenario: Scenario, name: str) -> None:
    from soundseek.runtime.processes.kernel_cache import ensure_compiled

    ensure_compiled(
        scenario, lambda line: print(f"soundseek {name}: {line}", file=sys.stderr, flush=True)
    )
    warm_up(scenario)
    freeze_start_up()


def _open_bus(proc: NodeProcess, receive: Receive) -> ZenohBus:
    # the priority before the session opens, so that Zenoh's threads inherit it
    print(
        f"soundseek {proc.name}: priority {set_priority(proc.priority)}",
        file=sys.stderr,
        flush=True,
    )
    try:
        bus = ZenohBus(proc.config, receive=receive)
    except zenoh.ZError as exc:
        where = ", ".join(proc.connect) or "the configured endpoints"
        raise SystemExit(
            f"soundseek {proc.name}: cannot open a Zenoh session ({exc}); is the "
            f"router at {where} up? Start it first, or set connect/timeout_ms: -1 "
            "in the config to keep retrying"
        ) from None
    if proc.connect:
        _say_if_unreachable(bus, proc)
    return bus


#: wall seconds a process waits to reach its router (or a peer) before it says it cannot
REACH_WITHIN = 5.0


def _say_if_unreachable(bus, proc: NodeProcess) -> None:
    """Wait up to :data:`REACH_WITHIN` s for a router or a peer on the session; if none came,
    say so (naming the endpoints and what to check) and go on waiting as before: a peer (the
    default mode) opens without its router and would otherwise wait for the world in silence."""
    deadline = time.monotonic() + REACH_WITHIN
    info = bus.session.info
    while not (any(True for _ in info.routers_zid()) or any(True for _ in info.peers_zid())):
        if time.monotonic() > deadline:
            run_description.say(
                proc.name,
                f"cannot reach {', '.join(proc.connect)}: nothing answered as Zenoh within "
                f"{REACH_WITHIN:.0f} s; check that the router runs there (soundseek status "
                f"--connect {proc.connect[0]}), the address and the port, and the firewall; "
                "still trying",
            )
            return
        time.sleep(0.05)

"""One node per OS process over Zenoh: the loops of the world, an agent and the ground station.

:func:`run_world`, :func:`run_agent` and :func:`run_ground_station` are a process's whole life:
warm up, take the CPU priority, open the Zenoh session, build the node and run its loop. Each loop
is single-threaded: it pulls deliveries from its bus inbox, hands them to its node
(:func:`soundseek.core.node.dispatch`) and publishes what the node returns. Membership comes from
liveliness tokens ``<prefix>/alive/<role>/<id>/<pid>``; a token is declared after the node's
subscriptions, so "alive" also means "ready to receive".
"""

from __future__ import annotations

import gc
import logging
import os
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import zenoh

from agent.node import ScenarioMismatch
from ground_station.mcap_log import LogWriteError
from soundseek.core import wire
from soundseek.core.bus import ALIVE, GONE, PUT
from soundseek.core.faults import FaultPlan
from soundseek.core.node import Rejections, dispatch
from soundseek.core.params import Scenario
from soundseek.runtime.engine import join_run, serve_agent, warm_up
from soundseek.runtime.logfail import stop_on_log_failure
from soundseek.runtime.priority import set_priority
from soundseek.runtime.waiting import Waiting
from soundseek.runtime.zenoh_bus import Receive, ZenohBus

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
    return wire.key_alive(run, role, f"{ident}/{os.getpid()}")


def parse_token(run: str, key: str) -> tuple | None:
    """(role, id) of a liveliness key of this run."""
    p = wire.prefix(run) + "/alive/"
    if not key.startswith(p):
        return None
    parts = key[len(p) :].split("/")
    if len(parts) != 3:
        return None
    role, ident = parts[0], parts[1]
    if role == "agent":
        if not ident.isdigit():
            return None
        return role, int(ident)
    return role, ident


class Members:
    """Who is alive, from liveliness events (several tokens per id count once)."""

    def __init__(self, run: str) -> None:
        self.run = run
        self.tokens: dict = {}

    def event(self, delivery) -> tuple | None:
        """Apply an ALIVE/GONE delivery; returns (role, id, now_alive) when membership changed."""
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
        return (info[0], info[1], after) if after != before else None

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
) -> int:
    """Wait for the agents (and the ground station), then run the lockstep clock to the end."""
    stop = stop or Stop()
    members = _world_join(bus, node, run, stop, join_timeout, wait_for_gs)
    if members is None:
        return 2
    rej = Rejections("world")
    _publish(bus, node.start())
    tick_started = time.monotonic()
    last_tick = node.tick
    while not node.done and not stop.flag:
        d = bus.recv(0.05)
        if d is not None:
            if d.kind == PUT:
                _publish(bus, dispatch(node, run, d, rej))
                info = wire.kind_of_key(run, d.key) if rej.last_ok else None  # (valid ones only)
                if (
                    info
                    and info[0] == "cmd"
                    and info[1] not in node.live
                    and info[1] not in node.joining
                    and info[1] not in node.killed
                    and info[1] not in node.awaiting
                    and members.alive("agent", info[1])
                ):
                    # braked for missing a deadline, but alive and answering again: let it back
                    log.warning("agent %d answers again at t=%.3f s: rejoins", info[1], node.time)
                    _publish(bus, node.set_live(info[1]))
            else:
                _membership(bus, node, members, d)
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
    if node.done:
        linger_until_gs_gone(bus, members, stop)
    return 0 if node.done else 1


def wait_for_members(bus, node, run, members, stop, join_timeout, wait_for_gs) -> bool:
    expected = set(range(node.n))
    t0 = time.monotonic()
    waiting = Waiting("world")
    while not stop.flag:
        if expected <= members.agents() and (members.alive("gs", "0") or not wait_for_gs):
            return True
        if waiting.last + waiting.every <= time.monotonic():
            whom = [f"agent {a}" for a in sorted(expected - members.agents())]
            if wait_for_gs and not members.alive("gs", "0"):
                whom.append("the ground station")
            waiting.say(f"{', '.join(whom)} (gives up after {join_timeout:.0f} s)")
        if time.monotonic() - t0 > join_timeout:
            missing = sorted(expected - members.agents())
            what = [f"agent {a}" for a in missing]
            if wait_for_gs and not members.alive("gs", "0"):
                what.append("the ground station")
            print(
                f"soundseek world: gave up after {join_timeout:.0f} s waiting for "
                f"{', '.join(what)}",
                file=sys.stderr,
            )
            return False
        d = bus.recv(0.1)
        if d is not None and d.kind in (ALIVE, GONE):
            members.event(d)
    return False


def _world_join(bus, node, run, stop, join_timeout, wait_for_gs) -> Members | None:
    """The world's declarations, then the wait for its members; None if they did not come."""
    members = Members(run)
    bus.subscribe(wire.prefix(run) + "/agent/*/cmd")
    bus.watch_alive(wire.prefix(run) + "/alive/**")
    bus.declare_token(token_key(run, "world", "0"))
    if not wait_for_members(bus, node, run, members, stop, join_timeout, wait_for_gs):
        return None
    return members


def _membership(bus, node, members, d) -> None:
    change = members.event(d)
    if change and change[0] == "agent":
        _, agent, alive = change
        if alive:
            _publish(bus, node.set_live(agent))
            log.warning("agent %d joined at t=%.3f s", agent, node.time)
        else:
            log.warning("agent %d left at t=%.3f s: braking it", agent, node.time)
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
) -> int:
    """The world on the wall clock, ``speed`` times faster than real time; late commands are
    held, stale ones replaced by the failsafe (see WorldNode.advance_realtime)."""
    if not speed > 0:
        raise ValueError("--speed must be positive")
    stop = stop or Stop()
    members = _world_join(bus, node, run, stop, join_timeout, wait_for_gs)
    if members is None:
        return 2
    rej = Rejections("world")
    period = node.spp * node.s.physics.ts / speed
    _publish(bus, node.start())
    t0 = time.monotonic()
    start_tick = node.tick
    while not node.done and not stop.flag:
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
            _membership(bus, node, members, d)
    if node.done:
        linger_until_gs_gone(bus, members, stop)
    return 0 if node.done else 1


# ------------------------------------------------------------------ agent
def agent_loop(bus, node, run: str, *, stop: Stop | None = None) -> int:
    stop = stop or Stop()
    model = node.fault_model
    held: list = []
    members = Members(run)
    for key in node.subscriptions():
        bus.subscribe(key)
    join_run(bus, node, run, log)
    serve_agent(bus, node)
    bus.watch_alive(wire.prefix(run) + "/alive/gs/**")
    if node.hears_members:
        bus.watch_alive(wire.prefix(run) + "/alive/agent/**")
    bus.declare_token(token_key(run, "agent", node.id))
    rej = Rejections(f"agent {node.id}")
    waiting = Waiting(f"agent {node.id}")
    while not node.done and not stop.flag:
        d = bus.recv(0.2)
        if d is None:
            waiting.say(f"the world of run {run!r} to start")
            continue
        if d.kind == PUT:
            waiting.done()
            _publish(bus, dispatch(node, run, d, rej, model, held))
        else:
            change = members.event(d)
            if change and change[0] == "agent":
                _publish(bus, node.member_changed(change[1], change[2]))
    if node.done:
        linger_until_gs_gone(bus, members, stop)
    return 0 if node.done else 1


# ------------------------------------------------------------------ ground station
def ground_station_loop(
    bus, gs, run: str, *, stop: Stop | None = None, end_timeout: float = 10.0
) -> int:
    stop = stop or Stop()
    members = Members(run)
    for key in gs.subscriptions():
        bus.subscribe(key)
    bus.watch_alive(wire.prefix(run) + "/alive/**")
    bus.declare_token(token_key(run, "gs", "0"))
    ended_at = None
    while not gs.done and not stop.flag:
        d = bus.recv(0.1)
        if d is not None:
            if d.kind == PUT:
                gs.handle_raw(d.key, d.payload)
            else:
                change = members.event(d)
                if change and change[0] == "agent":
                    gs.member_changed(change[1], change[2])
        if gs.end is not None and not gs.done:
            ended_at = ended_at or time.monotonic()
            if time.monotonic() - ended_at > end_timeout:
                log.warning(
                    "ground station: finals missing from agents %s; finishing",
                    sorted(gs.expected_finals() - set(gs.finals)),
                )
                gs.finish(incomplete=True)
    if not gs.done and gs.recorder is not None:
        gs.recorder.close()  # interrupted: finalise the log with what came
    return 0 if gs.done else 1


# ------------------------------------------------------------------ whole processes
@dataclass(frozen=True)
class NodeProcess:
    """What every node process is given: its name, its run and how it joins it over Zenoh."""

    name: str  # world, agent, ground-station: the prefix of its messages
    run: str
    scenario: Scenario
    config: zenoh.Config
    faults: FaultPlan | None = None
    connect: tuple = ()  # the --connect endpoints, named when the session cannot open
    priority: str = "normal"


@dataclass(frozen=True)
class WorldOptions:
    """The world process's clock: lockstep (``deadline``) or realtime (``speed``)."""

    realtime: bool = False
    speed: float = 1.0
    deadline: float = 5.0
    join_timeout: float = 30.0
    wait_for_gs: bool = True


def run_world(proc: NodeProcess, build: Callable, opts: WorldOptions = WorldOptions()) -> int:
    """The world process: ``build()`` makes its node once the session is open."""
    stop = Stop()
    _warm_up(proc.scenario, proc.name)
    # the lockstep's critical path reads its commands directly; a realtime world keeps the
    # callback inbox, for precise recv timeouts
    with _open_bus(proc, Receive.INBOX if opts.realtime else Receive.DIRECT) as bus:
        node = build()
        if opts.realtime:
            return world_loop_realtime(
                bus,
                node,
                proc.run,
                speed=opts.speed,
                join_timeout=opts.join_timeout,
                stop=stop,
                wait_for_gs=opts.wait_for_gs,
            )
        return world_loop(
            bus,
            node,
            proc.run,
            join_timeout=opts.join_timeout,
            deadline=opts.deadline,
            stop=stop,
            wait_for_gs=opts.wait_for_gs,
        )


def run_agent(proc: NodeProcess, build: Callable) -> int:
    """An agent process (exit 3 when the world runs another scenario)."""
    stop = Stop()
    _warm_up(proc.scenario, proc.name)
    with _open_bus(proc, Receive.DIRECT) as bus:
        node = build()
        try:
            return agent_loop(bus, node, proc.run, stop=stop)
        except ScenarioMismatch as exc:
            print(f"soundseek {exc}", file=sys.stderr)
            return 3


def run_ground_station(proc: NodeProcess, build: Callable) -> int:
    """The ground-station process; it drains its subscriptions in batches (CPU over latency)."""
    stop = Stop()
    with _open_bus(proc, Receive.POLL) as bus:
        gs = build()
        try:
            rc = ground_station_loop(bus, gs, proc.run, stop=stop)
        except LogWriteError as exc:  # a full disk: stop, say so, keep what fits
            return stop_on_log_failure(exc, gs.recorder, gs.out_dir, proc.name)
        if gs.summary is not None:
            print(f"summary: {gs.out_dir / 'summary.json'}")
        return rc


def _warm_up(scenario: Scenario, name: str) -> None:
    from soundseek.runtime.compiled import ensure_compiled

    ensure_compiled(
        scenario, lambda line: print(f"soundseek {name}: {line}", file=sys.stderr, flush=True)
    )
    warm_up(scenario)
    # what start-up made (modules, compiled kernels, the scenario) lives as long as the
    # process: out of the collector's way, a full collection no longer walks it mid-run
    gc.collect()
    gc.freeze()


def _open_bus(proc: NodeProcess, receive: Receive) -> ZenohBus:
    # the priority before the session opens, so that Zenoh's threads inherit it
    print(
        f"soundseek {proc.name}: priority {set_priority(proc.priority)}",
        file=sys.stderr,
        flush=True,
    )
    try:
        return ZenohBus(proc.config, receive=receive)
    except zenoh.ZError as exc:
        where = ", ".join(proc.connect) or "the configured endpoints"
        raise SystemExit(
            f"soundseek {proc.name}: cannot open a Zenoh session ({exc}); is the "
            f"router at {where} up? Start it first, or set connect/timeout_ms: -1 "
            "in the config to keep retrying"
        ) from None

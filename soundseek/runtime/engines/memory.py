"""The in-memory engine: world, agents and ground station as nodes on one in-process bus.

Delivery is deterministic (fixed endpoint order, FIFO inboxes), so a run is a pure function of
its scenario and seed, and it goes through exactly the node code the distributed processes run.
"""

from __future__ import annotations

import heapq

from agent.node import agent_node
from ground_station.node import GroundStation
from soundseek.core import wire
from soundseek.core.bus import MemoryHub
from soundseek.core.faults import FaultModel, FaultPlan
from soundseek.core.node import Rejections, dispatch
from world.node import WorldNode


def agent_faults(plan: FaultPlan | None, seed: int, agent: int) -> FaultModel | None:
    """The fault model on agent ``agent``'s receiving side; None when the plan has no faults."""
    return None if plan is None or plan.empty else FaultModel(plan, seed, agent)


def run_memory(
    scenario,
    run: str = "local",
    out_dir=None,
    recorder=None,
    counts=None,
    progress=None,
    faults=None,
) -> dict:
    """Run a scenario end to end in this process; returns the summary (and writes it to out_dir).

    ``recorder`` and ``counts`` are the ground station's (see
    :class:`~ground_station.node.GroundStation`). ``faults`` (a
    :class:`soundseek.core.faults.FaultPlan`) acts on every agent's receiving side; scripted
    kills remove an agent node and start a fresh one, as the distributed runtime kills and
    restarts the process. ``progress(sim time)`` is called every 1000 periods.
    """
    world = WorldNode(scenario, run, faults=faults)
    gs = GroundStation(
        scenario,
        run,
        out_dir=out_dir,
        recorder=recorder,
        counts=counts,
        faults=faults,
        bus_name="memory",
    )
    return _MemoryRun(scenario, run, world, gs, faults).run(progress)


class _MemoryRun:
    """The nodes of one in-memory run on their endpoints of one hub, and the passes over them."""

    def __init__(self, scenario, run: str, world: WorldNode, gs: GroundStation, faults) -> None:
        self.s, self.run_name, self.world, self.gs, self.faults = scenario, run, world, gs, faults
        self.hub = MemoryHub()
        self.sched = _Scheduler()
        self.hub.on_ready = self.sched.ready
        self.gs_bus = self._endpoint("gs", gs)
        self.world_bus = self._endpoint("world", world)
        self.sched.add(self.world_bus, [self.world_bus, world, Rejections("world"), None, None])
        self.slots: dict = {}
        for a in range(scenario.n_agents):
            self.start_agent(a, rejoin=False)

    def _endpoint(self, name: str, node):
        bus = self.hub.endpoint(name)
        for key in node.subscriptions():
            bus.subscribe(key)
        return bus

    def start_agent(self, a: int, rejoin: bool) -> None:
        model = agent_faults(self.faults, self.s.seed, a)
        node = agent_node(self.s, self.run_name, a, fault_model=model)
        bus = self._endpoint(f"agent{a}", node)
        slot = self.slots[a] = [bus, node, Rejections(f"agent {a}"), model, []]
        self.sched.add(bus, slot)
        if rejoin:
            join_run(bus, node, self.run_name)
        serve_agent(bus, node)

    def run(self, progress) -> dict:
        world, gs = self.world, self.gs
        _publish(self.world_bus, world.start())
        last_report = -1
        while not gs.done:
            busy = False
            while self.gs_bus.inbox:
                d = self.gs_bus.recv(0)
                gs.handle_raw(d.key, d.payload)
                busy = True
            busy = self._pass() or busy
            busy = self._scripted() or busy
            if progress is not None and world.tick // 1000 != last_report:
                last_report = world.tick // 1000
                progress(world.time)
            if not busy:
                raise RuntimeError("in-memory run stalled: no node has anything to do")
        return gs.summary

    def _pass(self) -> bool:
        """One pass: every node with something in its inbox takes one delivery, in creation
        order; a node that receives something during the pass from a node before it in that
        order is visited in the same pass, otherwise in the next one. Whether any did."""
        busy = False
        for slot in self.sched.next_pass():
            bus, node, rej, model, held = slot
            d = bus.recv(0)
            if d is None:
                continue
            busy = True
            _publish(bus, dispatch(node, self.run_name, d, rej, model, held))
            self.sched.done(bus)
        return busy

    def _scripted(self) -> bool:
        """The world's scripted kills and restarts of agents; whether there were any."""
        busy = False
        while self.world.actions:
            action, a = self.world.actions.pop(0)
            busy = True
            if action == "kill":
                bus = self.slots.pop(a)[0]
                bus.close()
                self.sched.remove(bus)
                self.gs.member_changed(a, False)
            else:
                self.start_agent(a, rejoin=True)
                _publish(self.world_bus, self.world.member_changed(a, True))
        return busy


def _publish(bus, out) -> None:
    for key, payload in out:
        bus.publish(key, payload)


class _Scheduler:
    """The round-robin order of the in-memory engine without polling idle nodes.

    A pass visits, in creation order, every node whose inbox is not empty when the pass reaches
    it (one delivery each). Nodes are queued by rank in two heaps: the current pass's (ranks
    above the one being visited) and the next pass's; the hub calls :meth:`ready` when an inbox
    becomes non-empty, and :meth:`done` re-queues a node that still has deliveries.
    """

    def __init__(self) -> None:
        self.slots: dict = {}  # rank -> slot
        self.queued: set = set()
        self.now: list = []
        self.later: list = []
        self.cur = -1

    def add(self, bus, slot) -> None:
        self.slots[bus.rank] = slot
        if bus.inbox:
            self.ready(bus)

    def remove(self, bus) -> None:
        self.slots.pop(bus.rank, None)

    def ready(self, bus) -> None:
        r = bus.rank
        if r in self.slots and r not in self.queued:
            self.queued.add(r)
            heapq.heappush(self.now if r > self.cur else self.later, r)

    def done(self, bus) -> None:
        if bus.inbox:
            self.ready(bus)

    def next_pass(self):
        """The slots of one pass, lazily (nodes queued during the pass are included)."""
        self.now, self.later = self.now + self.later, []
        heapq.heapify(self.now)
        self.cur = -1
        while self.now:
            r = heapq.heappop(self.now)
            self.queued.discard(r)
            self.cur = r
            slot = self.slots.get(r)
            if slot is not None:
                yield slot
        self.cur = float("inf")


def serve_agent(bus, node) -> None:
    """The queries an agent answers (its map replica, the formation state: ``node.served()``)."""
    for keyexpr, snapshot in node.served():
        bus.serve(keyexpr, lambda _k, snapshot=snapshot: snapshot())


def join_run(bus, node, run: str, log=None) -> None:
    """A (re)joining agent fetches what its peers know (map replicas, the formation state)."""
    node.join(lambda keyexpr, kind: _fetch(bus, keyexpr, kind, node, run, log))


def _fetch(bus, keyexpr: str, kind: str, node, run: str, log) -> list:
    """Valid replies of kind ``kind`` to a query; bad ones are logged and skipped."""
    out = []
    for key, payload in bus.query(keyexpr, timeout=1.0):
        try:
            out.append(node.guard.check_reply(key, wire.decode_reply(run, key, payload, kind)))
        except wire.WireError as exc:
            if log is not None:
                log.warning("agent %d: bad %s reply: %s", node.id, kind, exc)
    return out


def warm_up(scenario) -> None:
    """Load (or compile) every kernel a node will call, by running a few periods in memory.

    A process calls this before it announces itself alive, so that its first real period is
    not slowed down by compilation.
    """
    dt = scenario.physics.steps_per_period * scenario.physics.ts
    short = scenario.replace(single__time_limit=3 * dt, multi__duration=3 * dt)
    run_memory(short, run="warmup")

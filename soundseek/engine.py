"""The in-memory engine: world, agents and ground station as nodes on one in-process bus.

Delivery is deterministic (fixed endpoint order, FIFO inboxes), so a run is a pure function of
its scenario and seed, and it goes through exactly the node code the distributed processes run.
"""
from __future__ import annotations

from agent.node import AgentNode
from ground_station.node import GroundStation
from soundseek import wire
from soundseek.bus import MemoryHub
from soundseek.shell import Rejections, dispatch
from world.node import WorldNode


def world_subscriptions(run: str) -> list:
    return [wire.prefix(run) + "/agent/*/cmd"]


def run_memory(scenario, run: str = "local", out_dir=None, recorder=None, progress=None) -> dict:
    """Run a scenario end to end in this process; returns the summary (and writes it to out_dir)."""
    hub = MemoryHub()
    world = WorldNode(scenario, run)
    agents = [AgentNode(scenario, run, i) for i in range(scenario.n_agents)]
    gs = GroundStation(scenario, run, out_dir=out_dir, recorder=recorder, bus_name="memory")
    gs_bus = hub.endpoint("gs")
    for key in gs.subscriptions():
        gs_bus.subscribe(key)
    world_bus = hub.endpoint("world")
    for key in world_subscriptions(run):
        world_bus.subscribe(key)
    nodes = [(world_bus, world, Rejections("world"))]
    for a in agents:
        bus = hub.endpoint(f"agent{a.id}")
        for key in a.subscriptions():
            bus.subscribe(key)
        nodes.append((bus, a, Rejections(f"agent {a.id}")))
    for key, payload in world.start():
        world_bus.publish(key, payload)
    last_report = -1
    while not gs.done:
        busy = False
        while gs_bus.inbox:
            d = gs_bus.recv(0)
            gs.handle_raw(d.key, d.payload)
            busy = True
        for bus, node, rej in nodes:
            d = bus.recv(0)
            if d is None:
                continue
            busy = True
            for key, payload in dispatch(node, run, d, rej):
                bus.publish(key, payload)
        if progress is not None and world.tick // 1000 != last_report:
            last_report = world.tick // 1000
            progress(world.time)
        if not busy:
            raise RuntimeError("in-memory run stalled: no node has anything to do")
    return gs.summary


def warm_up(scenario) -> None:
    """Load (or compile) every kernel a node will call, by running a few periods in memory.

    A process calls this before it announces itself alive, so that its first real period is
    not slowed down by compilation.
    """
    dt = scenario.physics.steps_per_period * scenario.physics.ts
    short = scenario.replace(single__time_limit=3 * dt, multi__duration=3 * dt)
    run_memory(short, run="warmup")

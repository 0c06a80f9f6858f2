"""The node contract: the world, every agent role and the ground station implement
:class:`soundseek.core.node.Node`, and the factory gives each agent its scenario's role."""

import inspect

import pytest

from agent.node import Explorer, FormationFollower, FormationLeader, ScenarioMismatch, agent_node
from ground_station.node import GroundStation
from soundseek.core import wire
from soundseek.core.faults import FaultPlan
from soundseek.core.node import Node
from soundseek.core.params import SINGLE, Scenario
from world.node import WorldNode

RUN = "t"
MULTI = Scenario(seed=1).replace(multi__duration=1.0)
FORMATION = Scenario(kind=SINGLE).replace(single__time_limit=1.0)
_METHODS = [name for name, v in vars(Node).items() if callable(v) and not name.startswith("_")]


def _meets_the_protocol(node) -> None:
    assert isinstance(node, Node)
    assert set(_METHODS) == {"subscriptions", "start", "handle", "missed", "member_changed"}
    for name in _METHODS:
        want = list(inspect.signature(getattr(Node, name)).parameters)[1:]
        assert list(inspect.signature(getattr(node, name)).parameters) == want, name
        assert inspect.getdoc(getattr(node, name)), name
    assert node.done is False
    keys = node.subscriptions()
    assert keys and all(k.startswith(wire.prefix(RUN) + "/") for k in keys)


def test_the_world_meets_the_protocol():
    world = WorldNode(MULTI, RUN)
    _meets_the_protocol(world)
    assert world.subscriptions() == [wire.prefix(RUN) + "/agent/*/cmd"]
    first = world.start()
    assert {wire.kind_of_key(RUN, k)[0] for k, _p in first} == {"world_state", "sense"}
    assert world.missed(wire.decode(first[0][1])) == []


@pytest.mark.parametrize(
    "scenario, ident, cls",
    [
        (MULTI, 0, Explorer),
        (MULTI, 3, Explorer),
        (FORMATION, 0, FormationLeader),
        (FORMATION, 1, FormationFollower),
        (FORMATION, 2, FormationLeader),
        (FORMATION, 3, FormationFollower),
    ],
)
def test_each_agent_role_meets_the_protocol(scenario, ident, cls):
    node = agent_node(scenario, RUN, ident)
    assert type(node) is cls and node.role in wire.ROLES
    _meets_the_protocol(node)
    assert node.start() == [] and node.fault_model is None
    assert node.hears_members == (cls is FormationLeader)
    peers = {Explorer: "/map/areas/*", FormationLeader: "/formation/reading/*"}.get(cls)
    assert node.subscriptions() == [wire.key_sense(RUN, ident), wire.key_world_end(RUN)] + (
        [wire.prefix(RUN) + peers] if peers else []
    )
    assert [k for k, _snapshot in node.served()] == {
        Explorer: [wire.key_map_query(RUN, ident)],
        FormationLeader: [wire.key_formation_state(RUN, ident)],
    }.get(cls, [])


def test_an_agent_id_outside_the_team_is_refused():
    with pytest.raises(ValueError, match="outside 0..3"):
        agent_node(MULTI, RUN, 4)


def test_an_agent_takes_its_fault_model_and_senses_of_its_scenario_only():
    world = WorldNode(FORMATION, RUN)
    sense = next(wire.decode(p) for k, p in world.start() if k == wire.key_sense(RUN, 1))
    model = object()
    assert agent_node(FORMATION, RUN, 1, fault_model=model).fault_model is model
    other = agent_node(FORMATION.replace(seed=FORMATION.seed + 1), RUN, 1)
    with pytest.raises(ScenarioMismatch):
        other.handle(sense)
    out = agent_node(FORMATION, RUN, 1).handle(sense)  # a follower: reading and command
    assert [wire.kind_of_key(RUN, k)[0] for k, _p in out] == ["reading", "cmd"]


def test_the_ground_station_meets_the_protocol():
    plan = FaultPlan()
    gs = GroundStation(MULTI, RUN, faults=plan)
    _meets_the_protocol(gs)
    assert (
        gs.faults is plan and gs.start() == [] and gs.subscriptions() == [wire.prefix(RUN) + "/**"]
    )
    assert gs.member_changed(2, False) == [] and 2 not in gs.expected_finals()


def _realtime_senses(periods: int, ident: int = 0) -> list:
    """The world's senses to agent ``ident`` over ``periods`` realtime periods, as payloads."""
    world = WorldNode(MULTI, RUN, realtime=True)
    key = wire.key_sense(RUN, ident)
    out = [p for k, p in world.start() if k == key]
    while len(out) < periods:
        out += [p for k, p in world.advance_realtime() if k == key]
    return out


def _cmd_ticks(out) -> list:
    return [wire.decode(p).tick for k, p in out if wire.kind_of_key(RUN, k)[0] == "cmd"]


def test_an_agent_behind_the_clock_answers_only_its_newest_admitted_sense():
    from soundseek.core.bus import PUT, Delivery
    from soundseek.core.node import Rejections, dispatch_newest

    key = wire.key_sense(RUN, 0)
    senses = [Delivery(PUT, key, p) for p in _realtime_senses(4)]
    # a backlog of four senses: one command, for the newest
    agent, rej = agent_node(MULTI, RUN, 0), Rejections("agent 0")
    assert _cmd_ticks(dispatch_newest(agent, RUN, senses, rej, key)) == [3]
    assert rej.total == 0 and agent.guard.sense_tau == 3
    # a forgery behind the real sense (garbage, then a replay of an older one): the guard
    # refuses both, and the real sense, which waited for them, is answered
    agent, rej = agent_node(MULTI, RUN, 0), Rejections("agent 0")
    batch = [senses[0], senses[1], Delivery(PUT, key, b"\x93garbage"), senses[0]]
    assert _cmd_ticks(dispatch_newest(agent, RUN, batch, rej, key)) == [1]
    assert rej.total == 2
    # one sense at a time (lockstep): every one answered, as by dispatch
    agent, rej = agent_node(MULTI, RUN, 0), Rejections("agent 0")
    got = [t for d in senses for t in _cmd_ticks(dispatch_newest(agent, RUN, [d], rej, key))]
    assert got == [0, 1, 2, 3]


def test_a_supervisors_word_of_a_lost_agent_reaches_the_stations_summary(captured):
    """``up`` across hosts: the agent's host's supervisor tells the station of a lost agent
    (:class:`wire.AgentLost`). A word ahead of the station's view of the world's clock is held
    and judged at the end; it becomes ``agents_lost``; a word on another agent's key is refused;
    the digest is the run's."""
    s = Scenario(seed=1).replace(multi__duration=3.0)
    msgs, expected = captured(s, "lw")
    ph = s.physics
    gs = GroundStation(s, "lw")
    half = len(msgs) // 2
    states = [wire.decode(p, "world_state") for k, p in msgs[:half] if "world/state" in k]
    tick = states[-1].tick + 40  # ahead of the station's clock: held until the end
    t = tick * ph.steps_per_period * ph.ts
    word = wire.encode(
        "lost", 1, 1, t, how="SIGKILL", at_sim_time=t - 0.03, at_wall_time=4.5, restarts=1
    )
    for k, p in msgs[:half]:
        gs.handle_raw(k, p)
    gs.handle_raw(wire.key_lost("lw", 1), word)
    gs.handle_raw(wire.key_lost("lw", 2), word)  # agent 1's word on agent 2's key
    for k, p in msgs[half:]:
        gs.handle_raw(k, p)
    out = gs.summary
    assert out["digest"] == expected["digest"]
    assert out["agents_lost"] == [
        {
            "agent": 1,
            "how": "SIGKILL",
            "at_sim_time": round(t - 0.03, 2),
            "at_wall_time": 4.5,
            "restarts": 1,
            "finished": True,  # (its final state came: it was restarted)
        }
    ]
    assert out["incomplete"] is False
    assert [r for r in gs.rejections if "/lost" in r[0]] == [
        (wire.key_lost("lw", 2), "sender 1 on a key of 2")
    ]

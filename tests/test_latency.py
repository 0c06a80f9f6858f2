"""Latency as a fault: ``delay_ms`` and ``jitter_ms`` on the world–agent links (the senses and
the commands), applied by the world in control periods, so that in lockstep a command delayed by
D periods acts D periods later, the same on both buses."""

import json

import pytest
from support import run_soundseek as _cli  # (helper module beside this file)

from soundseek.core import wire
from soundseek.core.faults import FaultsError, LinkDelays, parse_faults
from soundseek.core.params import Scenario
from soundseek.runtime.engines import memory
from world.node import WorldNode

CMD_30 = {"link": [{"keys": ["agent/*/cmd"], "delay_ms": 30.0}]}


def _plan(doc, duration=20.0):
    return parse_faults(doc, 4, duration)


def test_delays_in_periods_are_rounded_up_and_jitter_is_seeded():
    plan = _plan({"link": [{"keys": ["agent/*/cmd"], "delay_ms": 25.0, "jitter_ms": 10.0}]})
    d = LinkDelays(plan, 3, 4, 10.0)
    got = [d.periods("cmd", 1, k) for k in range(2000)]
    assert set(got) == {2, 3, 4}  # 15..35 ms at 10 ms periods, each to the next boundary
    assert got == [LinkDelays(plan, 3, 4, 10.0).periods("cmd", 1, k) for k in range(2000)]
    assert got != [LinkDelays(plan, 4, 4, 10.0).periods("cmd", 1, k) for k in range(2000)]
    assert [d.periods("sense", 1, k) for k in range(10)] == [0] * 10  # (only the commands)
    assert LinkDelays(_plan(CMD_30), 0, 4, 10.0).periods("cmd", 0, 7) == 3


def test_world_link_rules_narrow_by_agent_and_peer_rules_leave_them_alone():
    plan = _plan(
        {
            "link": [
                {"keys": ["world/sense/*"], "to": [2], "delay_ms": 40.0},
                {"keys": ["agent/*/cmd"], "from": [1], "delay_ms": 20.0},
                {"keys": ["**"], "loss": 0.5, "delay_ms": 90.0},  # peer traffic only
            ]
        }
    )
    assert plan.world_delay("sense", 2) == (40.0, 0.0)
    assert plan.world_delay("sense", 1) == (0.0, 0.0)
    assert plan.world_delay("cmd", 1) == (20.0, 0.0)
    assert plan.world_delay("cmd", 2) == (0.0, 0.0)
    assert not _plan({"link": [{"keys": ["**"], "delay_ms": 90.0}]}).world_delays


@pytest.mark.parametrize(
    "link, reason",
    [
        ({"keys": ["agent/*/cmd"], "loss": 0.1}, "loss on the world–agent links"),
        (
            {"keys": ["world/sense/*"], "jitter_ms": -1.0},
            r"link\[0\].jitter_ms must be a number in \[0, 1e\+07\], got -1.0",
        ),
        (
            {"keys": ["world/sense/*"], "delay_ms": "5"},
            r"link\[0\].delay_ms must be a number in \[0, 1e\+07\], got '5'",
        ),
        ({"keys": ["map/**"], "jitter_ms": 5.0}, "jitter_ms acts on the world–agent links only"),
    ],
)
def test_bad_world_link_rules_are_clear_errors(link, reason):
    with pytest.raises(FaultsError, match=reason):
        _plan({"link": [link]})


def test_lockstep_refuses_sense_delays_that_differ_between_agents():
    doc = {"link": [{"keys": ["world/sense/*"], "to": [0], "delay_ms": 30.0}]}
    with pytest.raises(ValueError, match="in lockstep a sense delay must be the same"):
        WorldNode(Scenario(), "t", faults=_plan(doc))
    WorldNode(Scenario(), "t", faults=_plan(doc), realtime=True)  # (realtime: real delays)


def _answer(world, out, u_of_tick):
    """Every agent's command for each sense in ``out``; the world's output to them."""
    senses = [wire.decode(p) for k, p in out if "/world/sense/" in k]
    nxt = []
    for k, p in out:
        if "/world/sense/" in k:
            m = wire.decode(p)
            a = int(k.rsplit("/", 1)[1])
            cmd = wire.Cmd(
                v=1, sender=a, seq=m.tick + 1, t=m.t, tick=m.tick, u=u_of_tick(m.tick),
                mode=1.0, map_seq=0,
            )  # fmt: skip
            nxt += world.handle(cmd)
    return senses, nxt


def test_in_lockstep_a_command_delayed_d_periods_acts_d_periods_later():
    s = Scenario().replace(multi__duration=1.0)
    w = WorldNode(s, "t", faults=_plan(CMD_30))
    out = w.start()

    def u_of(tick):
        return (0.01 * (tick + 1), 0.0)

    applied = []
    while not w.done:
        _senses, out = _answer(w, out, u_of)
        applied.append(float(w.u[0, 0]))
    assert applied[:3] == [0.0, 0.0, 0.0]  # nothing has arrived yet (at rest: the brake is 0)
    assert applied[3:] == [u_of(k - 3)[0] for k in range(3, len(applied))]


def test_in_lockstep_a_delayed_sense_carries_its_measured_tick():
    s = Scenario().replace(multi__duration=1.0)
    w = WorldNode(s, "t", faults=_plan({"link": [{"keys": ["world/sense/*"], "delay_ms": 20.0}]}))
    out = w.start()
    assert w.tick == 2  # nothing to wait for until the first sense arrives
    senses, out = _answer(w, out, lambda k: (0.0, 0.0))
    assert [m.tick for m in senses] == [0, 0, 0, 0]
    assert all(m.lag is wire.UNSET for m in senses)
    senses, out = _answer(w, out, lambda k: (0.0, 0.0))
    assert [m.tick for m in senses] == [1, 1, 1, 1] and w.tick == 4
    lags = []
    for _ in range(4):
        senses, out = _answer(w, out, lambda k: (0.0, 0.0))
        lags.append(senses[0].lag)
    # the sense measured at tick m says how old the command that acted in period m − 1 was:
    # none had come by period 1, the command of tick 0 acted in period 2
    assert lags == [wire.UNSET, 2, 2, 2]


def test_lockstep_delays_are_deterministic_and_change_the_run():
    s = Scenario().replace(multi__duration=10.0)
    doc = {
        "link": [
            {"keys": ["world/sense/*"], "delay_ms": 20.0},
            {"keys": ["agent/*/cmd"], "delay_ms": 30.0, "jitter_ms": 20.0},
        ]
    }
    a = memory.run_memory(s, faults=_plan(doc))
    b = memory.run_memory(s, faults=_plan(doc))
    clean = memory.run_memory(s)
    assert a["digest"] == b["digest"] != clean["digest"]
    assert a["agents_reporting"] == [0, 1, 2, 3] and not a["incomplete"]
    assert min(a["search"]["distance_m"]) > 1.0  # (they moved)


def test_a_delay_beyond_the_age_bound_brakes_every_robot():
    s = Scenario().replace(multi__duration=5.0)
    doc = {"link": [{"keys": ["world/sense/*", "agent/*/cmd"], "delay_ms": 60.0}]}
    out = memory.run_memory(s, faults=_plan(doc))
    act = out["actuation"]
    assert act["late_brakes"] == 4 and act["top_speed"] == 0.0  # never moved
    s = s.replace(actuator__max_command_age_ms=150.0)
    act = memory.run_memory(s, faults=_plan(doc)).get("actuation")
    assert act is None  # 120 ms round trip, within 150 ms


@pytest.mark.slow
def test_a_delayed_lockstep_run_has_the_same_digest_on_both_buses(tmp_path):
    faults = tmp_path / "delay.toml"
    faults.write_text(
        'seed = 2\n[[link]]\nkeys = ["world/sense/*"]\ndelay_ms = 20\n'
        '[[link]]\nkeys = ["agent/*/cmd"]\ndelay_ms = 30\njitter_ms = 20\n'
    )
    summaries = []
    for bus in ("memory", "zenoh"):
        out = tmp_path / bus
        r = _cli(
            "run", "--scenario", "multi", "--duration", "15", "--targets", "2", "--seed", "2",
            "--bus", bus, "--faults", faults, "--out", out,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
        summary = json.loads((out / "summary.json").read_text())
        assert summary["agents_reporting"] == [0, 1, 2, 3]
        summaries.append(summary)
    memory, zenoh = summaries
    assert memory["digest"] == zenoh["digest"]
    assert min(memory["search"]["distance_m"]) > 1.0  # (they moved)
    events = memory["faults"]["events"]
    assert [e.get("jitter_ms") for e in events] == [None, 20.0]

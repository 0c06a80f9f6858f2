"""The world's actuators: a top speed and a bound on |u| per robot (the scenario's ``actuator``
section), and the age bound on commands (a command acts at most ``max_command_age_ms`` after the
sense it answered, then the robot is braked, and says so, until its commands come in time)."""

import math

import numpy as np
import pytest

from soundseek.core import wire
from soundseek.core.params import Scenario, command_age_ticks
from soundseek.model.control import late_pd_command, pd_command
from soundseek.model.dynamics import euler_step, limit_accel, limited_euler_step
from soundseek.runtime.engines import memory
from world.node import WorldNode


def test_limited_step_is_exactly_euler_below_the_limit():
    rng = np.random.default_rng(4)
    pos = rng.normal(size=(50, 2))
    vel = rng.normal(scale=0.1, size=(50, 2))
    u = rng.normal(size=(50, 2))
    p1, v1, p2, v2 = pos.copy(), vel.copy(), pos.copy(), vel.copy()
    for _ in range(100):
        euler_step(p1, v1, u, 1e-3)
        assert limited_euler_step(p2, v2, u, 1e-3, 10.0) == 0
    assert np.array_equal(p1, p2) and np.array_equal(v1, v2)  # bit for bit


def test_limited_step_holds_the_speed_and_keeps_the_direction():
    pos, vel = np.zeros((1, 2)), np.zeros((1, 2))
    u = np.array([[3.0, 4.0]])
    held = sum(limited_euler_step(pos, vel, u, 1e-3, 0.5) for _ in range(1000))
    assert held > 800  # the body reaches 0.5 m/s after 100 steps
    assert math.hypot(*vel[0]) == pytest.approx(0.5, rel=1e-12)
    assert vel[0, 1] / vel[0, 0] == pytest.approx(4.0 / 3.0)


def test_limit_accel_scales_only_what_is_above_the_bound():
    u = np.array([[3.0, 4.0], [0.3, 0.4]])
    assert limit_accel(u, 0, 2.5) and not limit_accel(u, 1, 2.5)
    assert np.allclose(u, [[1.5, 2.0], [0.3, 0.4]])


@pytest.mark.parametrize("name", ["max_speed", "max_accel", "max_command_age_ms"])
@pytest.mark.parametrize("value", [-1.0, 0.0, math.nan, math.inf, "1"])
def test_a_bad_limit_is_a_clear_error(name, value):
    with pytest.raises(ValueError, match=f"actuator.{name} must be a positive finite number"):
        Scenario().replace(**{f"actuator__{name}": value})


def test_the_limits_are_scenario_fields():
    s = Scenario.from_dict({"actuator": {"max_speed": 0.5, "max_command_age_ms": 30}})
    assert s.actuator.max_speed == 0.5 and s.actuator.max_accel == 3.0
    assert command_age_ticks(s) == 3  # 30 ms at the 10 ms control period
    assert command_age_ticks(s.replace(physics__control_period_ms=1)) == 30
    with pytest.raises(ValueError, match=r"^actuator: unknown key 'top_speed' \(known: max_"):
        Scenario.from_dict({"actuator": {"top_speed": 1.0}})


def test_at_the_paper_defaults_no_limit_binds():
    out = memory.run_memory(Scenario().replace(multi__duration=30.0))
    assert "actuation" not in out  # (nothing bound, nothing was late: the summary as always)


def test_a_low_top_speed_binds_in_the_world():
    s = Scenario().replace(multi__duration=15.0, actuator__max_speed=0.1)
    out = memory.run_memory(s)
    act = out["actuation"]
    assert act["speed_limited"] > 0 and act["late_brakes"] == 0
    assert act["top_speed"] <= 0.1 * (1 + 1e-12)  # (c = 0.2 m/s asks for more)


# ---------------------------------------------------------------- the age of a command
def _cmd(agent, tick, u=(3.0, 0.0)):
    return wire.Cmd(v=1, sender=agent, seq=tick + 1, t=0.0, tick=tick, u=u, mode=1.0, map_seq=0)


def _logs(out):
    return [
        wire.decode(p).text for k, p in out if k.endswith("/world/log")
    ]  # (the world's log lines)


def test_a_late_command_brakes_the_robot_and_an_in_time_one_brings_it_back():
    s = Scenario().replace(multi__duration=5.0)
    w = WorldNode(s, "t", realtime=True)
    w.start()
    n = command_age_ticks(s)  # 10 periods
    for a in range(4):
        w.handle(_cmd(a, 0))
    for k in range(n + 1):  # held (zero-order hold) while at most n periods old
        assert not _logs(w.advance_realtime())
        assert tuple(w.u[0]) == (3.0, 0.0), k
    speed = w.vel[0, 0]
    lines = _logs(w.advance_realtime())  # n + 1 periods old: braked
    assert (
        lines[0]
        == f"agent 0 braked: its newest command is {n + 1} periods old (100 ms at most act)"
    )
    assert len(lines) == 4
    # the failsafe u = −10 v, within the actuator's 3 m/s²
    assert w.u[0, 0] == pytest.approx(-min(10.0 * speed, 3.0)) and w.vel[0, 0] < speed
    for _ in range(40):
        w.advance_realtime()
    assert abs(w.vel[0, 0]) < 0.05 * speed  # braked to (nearly) rest
    w.handle(_cmd(0, w.tick, (0.5, 0.0)))
    lines = _logs(w.advance_realtime())
    assert lines[0].startswith("agent 0 back: its commands come in time again (braked for 0.41 s)")
    assert tuple(w.u[0]) == (0.5, 0.0) and tuple(w.u[1]) != (0.5, 0.0)
    assert w.act_counts["late_brakes"] == 4


def test_the_brake_is_said_once_a_second_at_most():
    s = Scenario().replace(multi__duration=5.0)
    w = WorldNode(s, "t", realtime=True)
    w.start()
    lines = []
    for k in range(150):  # agent 0 answers only every 15th period: braked and back, again
        if k % 15 == 0:
            w.handle(_cmd(0, w.tick, (0.0, 0.0)))
        lines += [x for x in _logs(w.advance_realtime()) if x.startswith("agent 0")]
    assert w.act_counts["late_brakes"] >= 9
    assert 2 <= sum("braked" in x for x in lines) <= 2 * 2  # 1.5 s: at most one a second


# ---------------------------------------------------------------- late data in the PD loop
def _pd_loop(n: int, late: bool, periods: int = 2000, dt: float = 0.01):
    """A double integrator tracking a reference at 0.2 m/s, its command acting n periods after
    the data it was computed from; (top speed, final tracking error)."""
    p, v = np.zeros(2), np.zeros(2)
    ring, head = np.zeros((64, 2)), 0
    on_the_way = [np.zeros(2)] * n
    top = 0.0
    for k in range(periods):
        pd = (0.2 * k * dt, 0.0)
        args = (p[0], p[1], v[0], v[1], pd[0], pd[1], 0.2, 0.0, 10.0, 10.0)
        u = np.array(late_pd_command(*args, ring, head, n, dt) if late else pd_command(*args))
        ring[head], head = u, (head + 1) % 64
        on_the_way.append(u)
        acting = on_the_way.pop(0)
        for _ in range(10):
            v = v + acting * 1e-3
            p = p + v * 1e-3
        top = max(top, math.hypot(*v))
    return top, math.hypot(p[0] - pd[0], p[1] - pd[1])


@pytest.mark.parametrize("n", [15, 20, 40])
def test_the_pd_command_on_late_data_does_not_amplify_it(n):
    # the plain PD loop (K_p = K_d = 10) loses its stability beyond a 0.146 s delay
    assert _pd_loop(n, late=False)[0] > 10.0
    top, err = _pd_loop(n, late=True)
    assert top < 0.3 and err < 0.01


def test_the_pd_command_on_fresh_data_is_the_plain_one():
    assert _pd_loop(0, late=True) == _pd_loop(0, late=False)

"""A realtime run beside CPU hogs: the agents' commands come late (the issue-28 failure: a body
that ran away at thousands of m/s and an agent lost). With the actuator's limits and the age
bound on commands, no robot runs away, none is lost, and the run completes."""

import json
import math
import subprocess

import msgspec
import pytest
from mcap.reader import make_reader
from support import run_soundseek as _cli  # (helper module beside this file)


def _bodies(mcap_path):
    """(top speed, largest |x| or |y|) over the run's world snapshots (every 100 ms)."""
    top = far = 0.0
    with open(mcap_path, "rb") as fh:
        for _s, ch, m in make_reader(fh).iter_messages(topics=["/world/state"]):
            assert ch.message_encoding == "json"  # (the wire channels are JSON, docs/channels.md)
            st = msgspec.json.decode(m.data)
            top = max([top] + [math.hypot(vx, vy) for vx, vy in st["vel"]])
            far = max([far] + [max(abs(x), abs(y)) for x, y in st["pos"]])
    return top, far


@pytest.mark.slow
def test_a_realtime_run_beside_two_cpu_hogs_loses_no_robot(tmp_path):
    out = tmp_path / "run"
    hogs = [subprocess.Popen(["yes"], stdout=subprocess.DEVNULL) for _ in range(2)]
    try:
        # the command, with the defaults a user gets (the agents and the station at
        # normal priority at --speed 1: at nice 19 beside the hogs they starved)
        r = _cli(
            "run", "--scenario", "multi", "--bus", "zenoh", "--clock", "realtime",
            "--speed", "1", "--duration", "45", "--out", out,
            timeout=1500,
        )  # fmt: skip
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert not summary["incomplete"] and summary["agents_reporting"] == [0, 1, 2, 3]
    top, far = _bodies(out / "run.mcap")
    assert top <= 1.0 + 1e-9  # actuator.max_speed
    assert summary["actuation"]["top_speed"] == pytest.approx(top)
    # the robots were controlled, not merely kept safe: at most half of the agent-periods braked
    # for late commands (at nice 19 beside the hogs it was 97 to 98 %:
    # benchmarks/realtime-hogs-2026-12-24.md)
    periods = 45.0 / (summary["control_period_ms"] / 1e3) * 4
    assert summary["actuation"]["late_periods"] <= 0.5 * periods
    assert far < 30.0 + 45.0  # started at the corners (±30, ±30); 45 s at most 1 m/s

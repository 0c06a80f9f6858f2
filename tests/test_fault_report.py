"""Faults a person can read (issue 14.7): per link class ``lost`` out of ``sent``; ``last_fault_end``
and ``map_converged_at`` null where no timed fault happened; every fault window (loss active,
partition start and end, kill, restart) as an event in the summary and in ``/log``; and the
result lines of ``soundseek run`` name them."""

import json

import pytest
from support import run_soundseek as _cli  # (helper module beside this file)

from ground_station.mcap_log import read_messages_tolerant
from soundseek.core.faults import DROP, FaultModel, parse_faults
from soundseek.core.params import Scenario
from soundseek.runtime.engines import memory

NEAR = dict(multi__n_targets=2, multi__targets=((27.0, 26.0), (-20.0, 10.0)))
FAULTS = """seed = 1
[[link]]
keys = ["map/**"]
loss = 0.3
[[partition]]
groups = [[0, 1], [2, 3]]
start = 70.0
end = 90.0
[[kill]]
agent = 3
at = 95.0
restart_after = 5.0
"""
SCENARIO = """kind = "multi"
[multi]
n_targets = 2
targets = [[27.0, 26.0], [-20.0, 10.0]]
duration = 120.0
[physics]
control_period_ms = 100
"""


def test_the_fault_model_counts_what_it_judged_and_what_it_dropped():
    plan = parse_faults(
        {"seed": 1, "link": [{"keys": ["map/**"], "loss": 0.3}]}, n_agents=4, duration=100.0
    )
    m = FaultModel(plan, 0, receiver=0)
    drops = sum(m.decide("map/areas/1", "map", 1, seq, 1.0)[0] == DROP for seq in range(2000))
    m.decide("world/sense/0", "sense", "world", 1, 1.0)  # not peer traffic: not judged
    m.decide("map/areas/0", "map", 0, 1, 1.0)  # its own message: not judged
    assert m.sent == {"map": 2000}
    assert m.lost == {"map": drops}
    assert abs(drops / 2000 - 0.3) < 4 * (0.3 * 0.7 / 2000) ** 0.5


def test_windows_are_every_fault_in_time_order():
    plan = parse_faults(
        {
            "link": [{"keys": ["map/**"], "loss": 0.3, "from": [1]}],
            "partition": [{"groups": [[0, 1], [2, 3]], "start": 40.0, "end": 60.0}],
            "kill": [{"agent": 3, "at": 60.0, "restart_after": 5.0}, {"agent": 2, "at": 80.0}],
        },
        n_agents=4,
        duration=100.0,
    )
    got = [(e["t"], e["event"], e.get("agent")) for e in plan.windows(100.0)]
    assert got == [
        (0.0, "loss active", None),
        (40.0, "partition start", None),
        (60.0, "partition end", None),
        (60.0, "kill", 3),
        (65.0, "restart", 3),
        (80.0, "kill", 2),
    ]
    assert plan.windows(100.0)[0]["from"] == [1] and plan.windows(100.0)[0]["until"] == 100.0
    assert plan.timed and not parse_faults({"link": [{"loss": 0.1}]}, 4, 100.0).timed


def test_a_loss_only_run_has_no_fault_end_and_no_convergence_time():
    s = Scenario().replace(multi__duration=5.0)
    plan = parse_faults({"link": [{"keys": ["map/**"], "loss": 0.3}]}, 4, s.end_time)
    f = memory.run_memory(s, faults=plan)["faults"]
    assert f["last_fault_end"] is None
    assert f["map_converged_at"] is None
    assert [e["event"] for e in f["events"]] == ["loss active"]
    assert set(f["lost"]) <= set(f["sent"]) | {"partition"}


@pytest.fixture(scope="module")
def faulty(tmp_path_factory):
    d = tmp_path_factory.mktemp("faulty")
    (d / "faults.toml").write_text(FAULTS)
    (d / "near.toml").write_text(SCENARIO)
    out = d / "out"
    r = _cli(
        "run", "--scenario-file", d / "near.toml", "--faults", d / "faults.toml", "--out", out,
        timeout=900,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    return r.stdout, json.loads((out / "summary.json").read_text()), out / "run.mcap"


def test_summary_has_lost_of_sent_and_every_window(faulty):
    _stdout, summary, _log = faulty
    f = summary["faults"]
    assert f["sent"]["map"] > 0
    assert 0 < f["lost"]["map"] < f["sent"]["map"]
    assert f["lost"]["partition"] > 0
    assert f["last_fault_end"] == 100.0
    assert f["map_converged_at"] is not None and f["map_converged_at"] >= 100.0
    assert [(e["t"], e["event"]) for e in f["events"]] == [
        (0.0, "loss active"),
        (70.0, "partition start"),
        (90.0, "partition end"),
        (95.0, "kill"),
        (100.0, "restart"),
    ]


def test_every_window_is_a_line_of_the_log_at_its_time(faulty):
    _stdout, _summary, log = faulty
    lines = []
    for _s, channel, m in read_messages_tolerant(log):
        if channel.topic == "/log":
            d = json.loads(m.data)
            text = d["message"]
            if text.startswith("fault: ") or text.split()[:1] in (["kill"], ["restart"]):
                lines.append((m.log_time / 1e9, d["name"], text))
    assert [(t, who) for t, who, _ in lines] == [
        (0.0, "faults"),
        (70.0, "faults"),
        (90.0, "faults"),
        (95.0, "world"),
        (100.0, "world"),
    ]
    assert lines[0][2].startswith("fault: loss 30% on peer links map/**")
    assert lines[1][2] == "fault: partition 0,1 | 2,3 starts at t = 70.000 s (until 90.000 s)"
    assert lines[2][2] == "fault: partition 0,1 | 2,3 ends at t = 90.000 s"
    assert lines[3][2] == "kill agent 3" and lines[4][2] == "restart agent 3"


def test_the_result_lines_name_the_faults(faulty):
    stdout, summary, _log = faulty
    f = summary["faults"]
    n, of = f["lost"]["map"], f["sent"]["map"]
    assert f"faults: lost map {n} of {of} ({n / of:.1%}), {f['lost']['partition']} across" in stdout
    assert "  partition 0,1 | 2,3 starts at t = 70.000 s (until 90.000 s)" in stdout
    assert "  agent 3 killed at t = 95.000 s" in stdout
    assert "  agent 3 restarted at t = 100.000 s" in stdout
    assert (
        f"  last fault ended at t = 100.000 s; every map equal again at t = "
        f"{f['map_converged_at']:.3f} s" in stdout
    )

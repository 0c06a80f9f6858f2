"""Communication faults: the file's contract, the seeded loss model, and recovery."""

import json
import math
import os
import subprocess
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import pytest
from support import run_soundseek as _cli  # (helper module beside this file)

from soundseek.core.faults import (
    DELAY,
    DELIVER,
    DROP,
    FaultModel,
    FaultsError,
    load_faults,
    parse_faults,
)
from soundseek.core.params import Scenario
from soundseek.runtime.engines import memory

# a source next to agent 0's start (30, 30): detections, and so map traffic, happen early
NEAR = dict(multi__n_targets=2, multi__targets=((27.0, 26.0), (-20.0, 10.0)))


#: 10 control periods a sim second instead of 100 (the dropout preset's): the fault windows are in
#: sim time, so the same story in a fifth of the CPU
COARSE = dict(physics__control_period_ms=100)


def _plan(doc, n=4, duration=1000.0):
    return parse_faults(doc, n, duration)


@pytest.mark.parametrize(
    "doc,reason",
    [
        ({"nope": 1}, r"^unknown key 'nope' \(known: kill, link, partition, seed\)$"),
        ({"link": [{"loss": 1.5}]}, r"^link\[0\].loss must be a number in \[0, 1\], got 1.5$"),
        ({"link": [{"loss": 0.2, "burst": 0.5}]}, "burst"),
        ({"link": [{"loss": 0.2, "color": "red"}]}, r"^link\[0\]: unknown key 'color'"),
        ({"link": [{"from": [7], "loss": 0.1}]}, "not an agent id"),
        ({"link": [{"keys": [], "loss": 0.1}]}, "keys"),
        ({"partition": [{"groups": [[0, 1], [2, 3]], "start": 60.0, "end": 30.0}]}, "before end"),
        ({"partition": [{"groups": [[0, 1], [1, 3]], "start": 1.0, "end": 3.0}]}, "two groups"),
        (
            {"partition": [{"groups": [[0, 1]], "start": 1.0, "end": 3.0}]},
            r"partition\[0\].groups must be a list \(at least 2\) of lists",
        ),
        ({"partition": [{"groups": [[0], [1]], "start": 2000.0, "end": 3000.0}]}, "after the run"),
        ({"kill": [{"agent": 2}]}, r"^kill\[0\]: missing key 'at'$"),
        ({"kill": [{"agent": 2, "at": 10.0, "restart_after": -1.0}]}, "restart_after"),
        ({"kill": [{"agent": 2, "at": 10.0}, {"agent": 2, "at": 20.0}]}, "already dead"),
        ({"seed": -3}, "seed"),
    ],
)
def test_bad_faults_files_are_clear_errors(doc, reason):
    with pytest.raises(FaultsError, match=reason):
        _plan(doc)


def test_cli_rejects_a_bad_faults_file_before_starting(tmp_path):
    bad = tmp_path / "f.toml"
    bad.write_text("[[link]]\nloss = 2.0\n")
    r = _cli("run", "--duration", "5", "--out", tmp_path / "o", "--faults", bad, timeout=120)
    assert r.returncode != 0 and "bad faults file" in r.stderr and "loss" in r.stderr
    assert not (tmp_path / "o" / "summary.json").exists()


def _losses(plan, n=20000, key="map/areas/1", receiver=0):
    model = FaultModel(plan, run_seed=0, receiver=receiver)
    return [model.decide(key, "map", 1, seq, 0.0)[0] == DROP for seq in range(n)]


def test_independent_loss_rate():
    lost = _losses(_plan({"link": [{"loss": 0.3}]}))
    # binomial: sd = sqrt(0.3*0.7/20000) = 0.0032; 5 sd = 0.016
    assert abs(sum(lost) / len(lost) - 0.3) < 0.016


def _mean_run(lost) -> float:
    """Mean length of the runs of consecutive losses."""
    runs, cur = [], 0
    for x in lost:
        if x:
            cur += 1
        elif cur:
            runs.append(cur)
            cur = 0
    return sum(runs) / len(runs)


def test_bursty_loss_rate_and_burst_length():
    lost = _losses(_plan({"link": [{"loss": 0.3, "burst": 4.0}]}), n=40000)
    rate = sum(lost) / len(lost)
    mean_burst = _mean_run(lost)
    # a two-state chain: bad runs are geometric with mean 4 (sd ~3.5, ~3000 runs: se 0.065);
    # the loss fraction of a correlated chain has a larger spread than the binomial's: allow
    # 0.03 (about 5 of its standard errors for a mean burst of 4)
    assert abs(mean_burst - 4.0) < 0.35
    assert abs(rate - 0.3) < 0.03
    independent = _losses(_plan({"link": [{"loss": 0.3}]}), n=40000)
    assert _mean_run(independent) < 1.6  # geometric with mean 1/(1-0.3) = 1.43


def _losses_elsewhere(doc: dict, n: int, hash_seed: int) -> list:
    """:func:`_losses` of ``doc``'s plan computed by a fresh interpreter with its own string
    hashing (``PYTHONHASHSEED``): nothing of this process, no hash order, goes into it."""
    code = (
        "import json, sys\n"
        "from soundseek.core.faults import DROP, FaultModel, parse_faults\n"
        "m = FaultModel(parse_faults(json.loads(sys.argv[1]), 4, 1000.0), 0, receiver=0)\n"
        "n = int(sys.argv[2])\n"
        "print(json.dumps([m.decide('map/areas/1', 'map', 1, q, 0.0)[0] == DROP for q in range(n)]))\n"
    )
    env = dict(os.environ, PYTHONHASHSEED=str(hash_seed))
    r = subprocess.run(
        [sys.executable, "-c", code, json.dumps(doc), str(n)],
        capture_output=True, text=True, env=env, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_decisions_are_a_function_of_seed_and_message():
    doc = {"seed": 5, "link": [{"loss": 0.5, "burst": 3.0}]}
    here = _losses(_plan(doc), 2000)
    assert here == _losses_elsewhere(doc, 2000, 1) == _losses_elsewhere(doc, 2000, 2)
    other = _plan({"seed": 6, "link": [{"loss": 0.5, "burst": 3.0}]})
    assert here != _losses(other, 2000)


def test_rules_narrow_by_key_sender_receiver_and_time():
    plan = _plan(
        {
            "link": [
                {"keys": ["map/**"], "from": [1], "to": [0], "loss": 1.0},
                {"keys": ["formation/**"], "delay_ms": 50},
            ],
            "partition": [{"groups": [[0, 1], [2, 3]], "start": 10.0, "end": 20.0}],
        }
    )
    m0 = FaultModel(plan, 0, receiver=0)
    assert m0.decide("map/areas/1", "map", 1, 1, 0.0)[0] == DROP
    assert m0.decide("map/areas/2", "map", 2, 1, 0.0)[0] == DELIVER  # other sender
    assert FaultModel(plan, 0, receiver=3).decide("map/areas/1", "map", 1, 1, 0.0)[0] == DELIVER
    verdict, release = m0.decide("formation/reading/2", "reading", 2, 1, 1.0)
    assert verdict == DELAY and release == pytest.approx(1.05)
    assert m0.decide("map/areas/2", "map", 2, 2, 15.0)[0] == DROP  # across groups
    assert m0.decide("map/areas/2", "map", 2, 3, 20.0)[0] == DELIVER  # window over
    assert m0.decide("world/sense/0", "sense", "world", 1, 15.0)[0] == DELIVER  # not peer traffic
    assert m0.lost == {"map": 1, "partition": 1}


def test_partition_heals_and_replicas_converge_within_5_s():
    s = Scenario(seed=2).replace(multi__duration=200.0, **NEAR, **COARSE)
    plan = _plan(
        {"partition": [{"groups": [[0, 1], [2, 3]], "start": 60.0, "end": 120.0}]}, duration=200.0
    )
    summary = memory.run_memory(s, faults=plan)
    assert summary["detections"], "the scenario is meant to detect during the partition"
    assert summary["faults"]["lost"].get("partition", 0) > 0
    assert summary["faults"]["replicas_equal"] is True
    t = summary["faults"]["map_converged_at"]
    assert t is not None and 120.0 <= t <= 125.0


@pytest.mark.slow
def test_killed_and_restarted_agent_ends_with_the_same_map():
    s = Scenario(seed=2).replace(multi__duration=170.0, **NEAR, **COARSE)
    plan = _plan({"kill": [{"agent": 0, "at": 150.0, "restart_after": 10.0}]}, duration=170.0)
    summary = memory.run_memory(s, faults=plan)
    assert summary["agents_reporting"] == [0, 1, 2, 3]
    assert summary["detections"]
    assert summary["replicas_equal"] is True
    clean = memory.run_memory(s)
    assert clean["digest"] != summary["digest"]  # the kill changed the run


def test_lost_over_offered_is_the_set_rate():
    """In a run, the map messages the model dropped over those it was offered is the file's
    loss, 0.3. Offered: each map message an agent published (the ground station, not subject
    to faults, received every one: its counts), once per other agent, 3 receivers. Decisions
    are independent draws, so the lost count is binomial(offered, 0.3): its fraction has
    sd sqrt(0.3 * 0.7 / offered), about 0.014 for the ~1000 offered here, and the test allows
    4 sd (two seeds of the plan gave 0.6 and 1.2 sd)."""
    s = Scenario(seed=2).replace(multi__duration=150.0, **NEAR, **COARSE)
    plan = _plan({"seed": 3, "link": [{"keys": ["map/**"], "loss": 0.3}]}, duration=150.0)
    r = memory.run_memory(s, faults=plan)
    published = sum(v["received"] for k, v in r["messages"].items() if k.startswith("map/"))
    offered = published * (s.n_agents - 1)
    assert offered > 900
    lost = r["faults"]["lost"]
    assert set(lost) == {"map"}  # only the map keys were faulty
    sd = math.sqrt(0.3 * 0.7 / offered)
    assert abs(lost["map"] / offered - 0.3) <= 4 * sd, (lost, offered)


@pytest.mark.slow
def test_same_faults_same_digest_and_loss_is_counted(tmp_path):
    """The same scenario and faults file give the same digest in this process and in the
    user's command (another process, its own string hashing)."""
    s = Scenario(seed=2).replace(multi__duration=150.0, **NEAR, **COARSE)
    plan = _plan({"seed": 3, "link": [{"keys": ["map/**"], "loss": 0.5}]}, duration=150.0)
    a = memory.run_memory(s, faults=plan)
    (tmp_path / "s.json").write_text(json.dumps(s.to_dict()))
    (tmp_path / "f.toml").write_text('seed = 3\n[[link]]\nkeys = ["map/**"]\nloss = 0.5\n')
    args = ["run", "--scenario-file", tmp_path / "s.json", "--faults", tmp_path / "f.toml"]
    env = dict(os.environ, PYTHONHASHSEED="7")
    r = _cli(*args, "--bus", "memory", "--out", tmp_path / "out", env=env)
    assert r.returncode == 0, r.stderr
    b = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert a["digest"] == b["digest"]
    assert a["faults"] == b["faults"]
    assert a["faults"]["lost"].get("map", 0) > 0
    assert a["faults"]["replicas_equal"] is True  # anti-entropy repaired the losses


def _located(args):
    seed, loss = args
    s = Scenario(seed=seed).replace(multi__n_targets=5)
    plan = _plan({"link": [{"keys": ["map/**"], "loss": loss}]}) if loss else None
    r = memory.run_memory(s, faults=plan)
    return r["located"], r["replicas_equal"]


@pytest.mark.slow
@pytest.mark.study  # 20 runs of 1000 s: about 40 CPU-minutes
def test_thirty_percent_loss_keeps_80_percent_of_the_located_targets():
    seeds = range(10)
    with ProcessPoolExecutor(2) as ex:
        clean = list(ex.map(_located, [(sd, 0.0) for sd in seeds]))
        lossy = list(ex.map(_located, [(sd, 0.3) for sd in seeds]))
    mean_clean = sum(x[0] for x in clean) / len(clean)
    mean_lossy = sum(x[0] for x in lossy) / len(lossy)
    assert all(x[1] for x in lossy)
    assert mean_lossy >= 0.8 * mean_clean, (mean_lossy, mean_clean)
    print(json.dumps({"clean": mean_clean, "lossy": mean_lossy}))
    assert math.isfinite(mean_clean)


ROOT = Path(__file__).resolve().parent.parent


def test_every_shipped_faults_file_is_tested():
    assert sorted(p.stem for p in (ROOT / "deploy" / "faults").glob("*.toml")) == sorted(SHIPPED)


#: each shipped faults file, the sim seconds a brief run of it takes (past its last fault) and
#: the loss classes it must show
SHIPPED = {"loss30": (20.0, {"map"}), "bursty-partition-kill": (212.0, {"map", "partition"})}
#: a source 1.3 m from each starting corner: four detections by 3 s, so map traffic from then on
CORNERS = (
    "[multi]\nn_targets = 4\ntargets = [[29.0, 29.2], [-29.2, -29.0], [29.0, -29.1], [-29.1, 29.0]]\n"
    "[physics]\ncontrol_period_ms = 100\n"  # (the faults act in sim time: fewer ticks)
)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_fault_files_run(tmp_path, soundseek, name):
    """The user's command with each shipped file, on the memory bus, briefly: it loads, every
    fault in it acts (losses of each class counted, the kill and restart seen), and the
    replicas end equal."""
    duration, classes = SHIPPED[name]
    path = ROOT / "deploy" / "faults" / f"{name}.toml"
    plan = load_faults(path, 4, 1000.0)
    assert plan.links
    scenario = tmp_path / "corners.toml"
    scenario.write_text(CORNERS)
    args = ["run", "--scenario-file", scenario, "--duration", duration, "--seed", "2"]
    r = soundseek(*args, "--bus", "memory", "--faults", path, "--out", tmp_path / "out")
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    faults = summary["faults"]
    assert set(faults["lost"]) == classes and all(n > 0 for n in faults["lost"].values())
    assert faults["replicas_equal"] is True
    assert summary["agents_reporting"] == [0, 1, 2, 3]
    if plan.kills:
        (kill,) = plan.kills
        assert faults["last_fault_end"] == kill.at + kill.restart_after


@pytest.mark.slow
def test_faulty_run_has_the_same_digest_on_both_buses(tmp_path):
    faults = tmp_path / "f.toml"
    faults.write_text(
        'seed = 1\n[[link]]\nkeys = ["map/**"]\nloss = 0.3\n'
        "[[partition]]\ngroups = [[0, 1], [2, 3]]\nstart = 20.0\nend = 50.0\n"
        "[[kill]]\nagent = 2\nat = 30.0\nrestart_after = 10.0\n"
    )
    scenario = tmp_path / "corners.toml"
    scenario.write_text(CORNERS)  # detections by 3 s: map traffic through every fault window
    summaries = []
    for bus in ("memory", "zenoh"):
        out = tmp_path / bus
        r = _cli(
            "run", "--scenario-file", scenario, "--duration", "70", "--seed", "2",
            "--bus", bus, "--faults", faults, "--out", out,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
        summary = json.loads((out / "summary.json").read_text())
        assert summary["agents_reporting"] == [0, 1, 2, 3]
        summaries.append(summary)
    memory, zenoh = summaries
    assert memory["digest"] == zenoh["digest"]
    # what the faults did is the same on both buses: losses per class, when the map converged
    assert memory["faults"] == zenoh["faults"]
    # (so that the equality means something: map messages were judged, and lost to the link's
    # loss and to the partition, and the fault windows are in it)
    lost, sent = memory["faults"]["lost"], memory["faults"]["sent"]
    assert lost.get("map", 0) > 0 and lost.get("partition", 0) > 0, lost
    assert sent.get("map", 0) > lost["map"], sent
    events = [e["event"] for e in memory["faults"]["events"]]
    assert events == ["loss active", "partition start", "kill", "restart", "partition end"]
    assert memory["faults"]["map_converged_at"] >= 50.0
    world_log = (tmp_path / "zenoh" / "logs" / "world.log").read_text()
    assert "agent 2 left" in world_log  # the process really was killed ...
    assert "agent 2 joined" in world_log  # ... and restarted

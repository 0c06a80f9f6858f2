"""The node-based in-memory engine against the batch engine, and the command-line contract."""

import csv
import json

import pytest
from support import run_soundseek as _cli

from soundseek.core.params import Scenario, paper_multi, paper_single
from soundseek.runtime.engines import batch, memory


# (at 1 ms the same scenario is pinned for both engines, to one digest: test_pinned's
# memory-single-near-1ms and batch-single-near-1ms)
@pytest.mark.parametrize("period", [pytest.param(1, marks=pytest.mark.slow), 10])
def test_memory_engine_equals_batch_single(period):
    # a target close to the start, so that several listening/moving phases fit in a short run
    s = paper_single(0.01, 100.0, seed=3, time_limit=15.0).replace(
        physics__control_period_ms=period, single__target=(1.5, 2.0)
    )
    b = batch.run_single(s)
    m = memory.run_memory(s)
    assert b["switches"] >= 2  # listening, moving, listening again: a real comparison
    assert m["switches"] == b["switches"]
    assert m["digest"] == b["digest"]
    assert m["sim_time"] == b["sim_time"]


# (the 1 ms loop of the multi-source run is slow here; its memory run is pinned in test_pinned)
@pytest.mark.slow
@pytest.mark.parametrize("period", [pytest.param(1, marks=pytest.mark.slow), 10])
def test_memory_engine_equals_batch_multi(period):
    # explicit targets next to agent 0's start so that detections and areas happen early
    s = paper_multi(2, seed=5).replace(
        multi__duration=200.0 if period == 10 else 25.0,
        multi__targets=((27.0, 26.0), (-20.0, 10.0)),
        physics__control_period_ms=period,
    )
    b = batch.run_multi(s)
    m = memory.run_memory(s)
    assert b["switches"] >= 8
    assert m["digest"] == b["digest"]
    assert m["detections"] == b["detections"]
    assert m["areas"] == b["areas"]
    assert m["located"] == b["located"]
    if period == 10:
        assert b["detections"], "the scenario was meant to produce detections"


def test_run_is_a_function_of_scenario_and_seed():
    s = Scenario().replace(multi__duration=5.0)
    a = memory.run_memory(s)
    b = memory.run_memory(s)
    c = memory.run_memory(s.replace(seed=1))
    assert a["digest"] == b["digest"]
    assert a["digest"] != c["digest"]
    assert a["messages_total"]["missed"] == 0 and a["messages_total"]["rejected"] == 0


@pytest.mark.slow
def test_cli_run_multi_summary_and_plot(tmp_path):
    out = tmp_path / "m"
    r = _cli(
        "run",
        "--scenario",
        "multi",
        "--targets",
        "3",
        "--seed",
        "2",
        "--duration",
        "20",
        "--out",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    for key in ("scenario", "seed", "sim_time", "digest", "located", "detections", "areas"):
        assert key in summary
    assert summary["scenario"] == "multi" and summary["seed"] == 2
    assert summary["sim_time"] == pytest.approx(20.0)
    assert len(summary["digest"]) == 64
    assert (out / "run.mcap").stat().st_size > 0
    r = _cli("plot", str(out / "run.mcap"), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert (out / "fig1_trajectories.png").stat().st_size > 1000
    assert (out / "fig3_targets.png").stat().st_size > 1000


@pytest.mark.slow
def test_cli_run_single_summary_and_plot(tmp_path):
    out = tmp_path / "s"
    r = _cli("run", "--scenario", "single", "--duration", "10", "--out", str(out))
    assert r.returncode == 0, r.stderr
    summary = json.loads((out / "summary.json").read_text())
    for key in ("scenario", "seed", "sim_time", "digest", "t_s", "switches", "final_distance"):
        assert key in summary
    assert summary["t_s"] is None  # 10 s is far too short to reach the target
    assert summary["final_distance"] > 40.0
    r = _cli("plot", str(out), "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert (out / "fig2_centroid_distance.png").stat().st_size > 1000


@pytest.mark.slow
def test_cli_bad_input_is_a_clear_error(tmp_path):
    r = _cli("run", "--scenario", "multi", "--control-period", "0", "--out", str(tmp_path))
    assert r.returncode != 0 and "control_period" in r.stderr
    r = _cli("table1", "--out", str(tmp_path), "--cells", "abc")
    assert r.returncode != 0 and "SIGMA_D2:K_THETA" in r.stderr
    r = _cli("table2", "--out", str(tmp_path), "--targets", "8-3")
    assert r.returncode != 0 and "A <= B" in r.stderr


@pytest.mark.slow
def test_cli_tables_csv_contract(tmp_path):
    r = _cli("table1", "--out", str(tmp_path), "--cells", "0.01:100", "--jobs", "1")
    assert r.returncode == 0, r.stderr
    rows = list(csv.reader(open(tmp_path / "table1.csv")))
    assert rows[0] == ["sigma_d2", "k_theta", "seed", "t_s", "switches", "converged"]
    assert len(rows) == 2 and rows[1][5] == "1"
    assert abs(float(rows[1][3]) - 251.662) / 251.662 < 0.02  # paper Table 1, first cell
    r = _cli("table2", "--out", str(tmp_path), "--runs", "2", "--targets", "3", "--jobs", "2")
    assert r.returncode == 0, r.stderr
    rows = list(csv.reader(open(tmp_path / "table2.csv")))
    assert rows[0] == ["targets", "run", "seed", "located", "detections"]
    assert len(rows) == 3
    assert all(0 <= int(r[3]) <= 3 for r in rows[1:])

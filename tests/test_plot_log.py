"""Reading a run's log back (issue 17.1, 14.6): ``plot.load_run`` against the world's own states
on complete, truncated and 1-target multi-source logs, the scenario kind read from the log's
``soundseek`` metadata (not guessed from the team's shape), and ``soundseek inspect`` / ``plot``
on complete, truncated and foreign files."""

import json
import re

import numpy as np
import pytest
from support import run_soundseek as _cli  # (helper module beside this file)

from ground_station.node import MessageCounts
from ground_station.recorder import Recorder, RecorderOptions
from soundseek.app import loginfo
from soundseek.app.plot import load_run, plot_run
from soundseek.core import params, wire
from soundseek.runtime.engines.memory import run_memory
from soundseek.runtime.engines.replay import capture_run

RUN = "plotlog"


def _world_states(scenario):
    """The world's states of the run, in order, as the world published them."""
    msgs, _summary = capture_run(scenario, run=RUN)
    key = wire.key_world_state(RUN)
    return [wire.decode(p, "world_state") for k, p in msgs if k == key]


def _logged(tmp_path_factory, name, scenario):
    out = tmp_path_factory.mktemp(name)
    counts = MessageCounts()
    rec = Recorder(
        out / "run.mcap", scenario, RUN, RecorderOptions(chunk_size=1 << 15), counts=counts
    )
    summary = run_memory(scenario, run=RUN, out_dir=out, recorder=rec, counts=counts)
    return out / "run.mcap", summary, _world_states(scenario)


@pytest.fixture(scope="module")
def multi1(tmp_path_factory):
    """A multi-source run with one source and four explorers: the shape of the formation run."""
    s = params.paper_multi(n_targets=1, seed=3).replace(
        multi__duration=20.0, physics__control_period_ms=100
    )
    return _logged(tmp_path_factory, "multi1", s)


@pytest.fixture(scope="module")
def single(tmp_path_factory):
    s = params.paper_single().replace(single__time_limit=8.0, physics__control_period_ms=40)
    return _logged(tmp_path_factory, "single", s)


def _truncated(path, tmp_path, fraction=0.5):
    cut = tmp_path / "cut.mcap"
    data = path.read_bytes()
    cut.write_bytes(data[: int(len(data) * fraction)])
    return cut


def _assert_states(run, states):
    """``run``'s snapshots are the world's first len(run['t']) states, exactly."""
    n = len(run["t"])
    assert 0 < n <= len(states)
    assert run["t"].tolist() == [s.t for s in states[:n]]
    assert np.array_equal(run["pos"], np.array([s.pos for s in states[:n]]))
    modes = np.array([[np.nan if x is None else x for x in s.modes] for s in states[:n]], float)
    assert np.array_equal(run["modes"], modes, equal_nan=True)
    assert np.array_equal(run["sources"], np.array(states[n - 1].sources))


def test_complete_multi_log_is_the_worlds_states_and_kind(multi1):
    path, summary, states = multi1
    run = load_run(path)
    assert run["complete"] and run["valid_bytes"] == run["file_bytes"]
    assert len(run["t"]) == len(states)
    _assert_states(run, states)
    assert run["kind"] == "multi" and run["metadata"]["scenario"] == "multi"
    assert run["summary"]["digest"] == summary["digest"]
    assert run["sources"].shape == (1, 2) and run["pos"].shape[1] == 4


def test_complete_single_log_is_the_worlds_states_and_kind(single):
    path, summary, states = single
    run = load_run(path)
    assert run["complete"]
    assert len(run["t"]) == len(states)
    _assert_states(run, states)
    assert run["kind"] == "single"
    assert run["summary"]["digest"] == summary["digest"]


def test_truncated_one_target_multi_log_is_read_and_drawn_as_multi(multi1, tmp_path):
    """The bug: a cut 1-target multi log (no /summary) was drawn as a single-source run."""
    path, _summary, states = multi1
    cut = _truncated(path, tmp_path)
    run = load_run(cut)
    assert not run["complete"]
    assert run["summary"] is None
    assert 0 < run["valid_bytes"] < run["file_bytes"] == cut.stat().st_size
    assert len(run["t"]) < len(states)
    _assert_states(run, states)
    assert run["kind"] == "multi"
    names = sorted(p.name for p in plot_run(cut, tmp_path / "fig", run=run))
    assert names == ["fig1_trajectories.png", "fig3_targets.png"]


def test_truncated_single_log_is_drawn_as_single(single, tmp_path):
    path, _summary, states = single
    run = load_run(_truncated(path, tmp_path))
    assert not run["complete"] and run["kind"] == "single"
    _assert_states(run, states)
    names = sorted(p.name for p in plot_run(tmp_path / "cut.mcap", tmp_path / "fig", run=run))
    assert names == ["fig1_trajectories.png", "fig2_centroid_distance.png"]


def test_plot_warns_on_a_truncated_log_and_says_how_to_recover(multi1, tmp_path):
    cut = _truncated(multi1[0], tmp_path)
    r = _cli("plot", str(cut), "--out", str(tmp_path / "fig"))
    assert r.returncode == 0, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"warning: {cut} is truncated after ")
    assert re.search(r"truncated after \d+ messages at sim time \d+\.\d{3} s", lines[0])
    assert f"`soundseek inspect {cut} --recover " in lines[0] and "mcap recover" not in lines[0]
    assert (tmp_path / "fig" / "fig3_targets.png").stat().st_size > 1000


def test_plot_of_a_complete_log_says_nothing_on_stderr(single, tmp_path):
    r = _cli("plot", str(single[0]), "--out", str(tmp_path / "fig"))
    assert r.returncode == 0 and r.stderr == ""


def test_inspect_counts_every_channel_of_a_complete_log(multi1):
    path, summary, states = multi1
    info = loginfo.inspect_log(path)
    assert info["complete"] and info["error"] is None
    assert info["channels"]["/world/state"]["messages"] == len(states)
    assert info["channels"]["/summary"]["messages"] == 1
    assert info["messages"] == sum(c["messages"] for c in info["channels"].values())
    assert info["sim_time"][0] == 0.0 and info["sim_time"][1] == pytest.approx(summary["sim_time"])
    assert info["metadata"]["soundseek"]["run"] == RUN
    assert info["summary"]["digest"] == summary["digest"]
    r = _cli("inspect", str(path.parent))
    assert r.returncode == 0 and r.stderr == ""
    assert "state:    complete" in r.stdout
    assert f"digest: {json.dumps(summary['digest'])}" in r.stdout
    assert re.search(
        rf"^  /world/state +{len(states)} msgs  \(json, soundseek\.wire\.WorldState\)$",
        r.stdout,
        re.M,
    )
    assert info["channels"]["/world/state"]["schema"] == "soundseek.wire.WorldState"


@pytest.mark.slow
def test_inspect_of_a_truncated_log_warns_and_recovers_its_prefix(multi1, tmp_path):
    cut = _truncated(multi1[0], tmp_path)
    before = loginfo.inspect_log(cut)
    assert not before["complete"] and before["summary"] is None
    r = _cli("inspect", str(cut))
    assert r.returncode == loginfo.TRUNCATED_STATUS == 3
    assert "state:    TRUNCATED" in r.stdout and "summary:  none" in r.stdout
    end = before["sim_time"][1]
    assert r.stderr.strip() == (
        f"soundseek inspect: {cut} is truncated after {before['messages']} messages at sim time "
        f"{end:.3f} s; `soundseek inspect {cut} --recover {tmp_path / 'cut-recovered.mcap'}` "
        "writes a complete copy"
    )
    r = _cli("inspect", str(cut), "--truncated-ok")
    assert r.returncode == 0 and r.stderr.startswith(f"warning: {cut} is truncated after ")
    fixed = tmp_path / "fixed.mcap"
    r = _cli("inspect", str(cut), "--recover", str(fixed), "--json")
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout[: r.stdout.rindex("}") + 1])["complete"] is False
    after = loginfo.inspect_log(fixed)
    assert after["complete"]
    assert after["channels"] == before["channels"]
    assert load_run(fixed)["t"].tolist() == load_run(cut)["t"].tolist()


@pytest.mark.parametrize("command", ["inspect", "plot"])
def test_a_file_that_is_not_mcap_is_one_line_with_status_2(tmp_path, command):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file at all")
    extra = ["--out", str(tmp_path / "fig")] if command == "plot" else []
    r = _cli(command, str(bad), *extra)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and f"soundseek {command}: {bad} is not a readable MCAP log" in lines[0]
    assert "(not an MCAP file: starts with b'not an mcap file')" in lines[0]
    bad.write_bytes(b"")
    r = _cli(command, str(bad), *extra)
    assert r.returncode == 2 and "not an MCAP file: it is empty" in r.stderr


def test_a_missing_log_is_one_line_with_status_2(tmp_path):
    r = _cli("inspect", str(tmp_path / "nothing"))
    assert r.returncode == 2
    assert r.stderr.strip() == f"soundseek inspect: no such log: {tmp_path / 'nothing'}"

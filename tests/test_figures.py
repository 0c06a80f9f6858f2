"""``soundseek plot``'s figures stand alone: agents 0 … N−1, the run's identity on each figure,
every drawn element in a legend, truncated logs and silent agents marked.

Real in-memory runs written to a real log (a multi-source run whose agent 1 the faults file kills
for good, and a single-source run), read back with :func:`load_run`; the figures are inspected as
matplotlib objects (legend texts, figure texts, where the markers are).
"""

from __future__ import annotations

import matplotlib
import numpy as np
import pytest

from ground_station.recorder import Recorder
from soundseek import __version__
from soundseek.app.plot import load_run, make_figures, plot_run
from soundseek.core.faults import parse_faults
from soundseek.core.params import paper_multi, paper_single
from soundseek.runtime.engines import memory

matplotlib.use("Agg")

RUN = "figs"
KILL_AT = 4.0


def _log(tmp_path_factory, s, name, faults=None):
    path = tmp_path_factory.mktemp(name) / "run.mcap"
    summary = memory.run_memory(s, run=RUN, recorder=Recorder(path, s, RUN), faults=faults)
    return path, summary


@pytest.fixture(scope="module")
def multi(tmp_path_factory):
    s = paper_multi(2, seed=5).replace(
        multi__duration=10.0,
        multi__targets=((27.0, 26.0), (-20.0, 10.0)),
        physics__control_period_ms=100,
    )
    plan = parse_faults({"kill": [{"agent": 1, "at": KILL_AT}]}, s.n_agents, s.end_time)
    return _log(tmp_path_factory, s, "multi", plan)


@pytest.fixture(scope="module")
def single(tmp_path_factory):
    s = paper_single(0.01, 100.0, seed=3, time_limit=3.0).replace(
        physics__control_period_ms=10, single__target=(1.5, 2.0)
    )
    return _log(tmp_path_factory, s, "single")


def _texts(fig) -> list:
    return [t.get_text() for t in fig.texts]


def _legend(fig) -> list:
    return [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().texts]


def test_agents_are_numbered_from_0_with_their_roles(single):
    path, _summary = single
    fig1 = dict(make_figures(load_run(path)))["fig1_trajectories.png"]
    labels = _legend(fig1)
    assert [x for x in labels if x.startswith("agent")] == [
        "agent 0 (leader)",
        "agent 1 (follower)",
        "agent 2 (leader)",
        "agent 3 (follower)",
    ]
    assert "start" in labels and "source" in labels and "end (t = 3 s)" in labels
    assert any(x.startswith("formation at t = 0, ") for x in labels)  # the squares


def test_every_figure_says_which_run_it_is(single, multi):
    for path, summary in (single, multi):
        run = load_run(path)
        for name, fig in make_figures(run):
            (line,) = [x for x in _texts(fig) if x.startswith("run ")]
            assert line == (
                f"run '{RUN}' · {summary['scenario']}-source scenario · seed {summary['seed']} · "
                f"{summary['sim_time']:.1f} s of sim time · 4 agents · soundseek {__version__}"
            ), name
            assert not any("TRUNCATED" in x for x in _texts(fig))


def test_the_centroid_figure_labels_the_ball_and_t_s(single):
    path, summary = single
    run = load_run(path)
    run["summary"] = dict(run["summary"], t_s=1.25)  # as if it had converged at 1.25 s
    fig2 = dict(make_figures(run))["fig2_centroid_distance.png"]
    labels = _legend(fig2)
    assert "convergence ball, 0.05 m" in labels and "t_s = 1.2 s" in labels
    assert "formation listening" in labels and "centroid distance" in labels
    assert not any("not converged" in t.get_text() for ax in fig2.axes for t in ax.texts)
    run["summary"]["t_s"] = None
    fig2 = dict(make_figures(run))["fig2_centroid_distance.png"]
    assert not any(x.startswith("t_s") for x in _legend(fig2))
    assert any("not converged" in t.get_text() for ax in fig2.axes for t in ax.texts)


def test_a_killed_agent_is_marked_where_it_stopped(multi):
    path, _summary = multi
    run = load_run(path)
    k = next(i for i, s in enumerate(run["silent"]) if 1 in s)
    assert run["t"][k] == pytest.approx(KILL_AT, abs=0.11)
    figs = dict(make_figures(run))
    ax = figs["fig1_trajectories.png"].axes[0]
    notes = [t.get_text() for t in ax.texts]
    assert notes == [f"agent 1 lost: braked from t = {run['t'][k]:.1f} s"]
    crosses = [ln for ln in ax.lines if ln.get_marker() == "x" and len(ln.get_xdata())]
    assert len(crosses) == 1
    assert np.allclose([crosses[0].get_xdata()[0], crosses[0].get_ydata()[0]], run["pos"][k, 1])
    assert "agent went silent" in _legend(figs["fig1_trajectories.png"])
    assert "where an agent went silent" in _legend(figs["fig3_targets.png"])
    assert [x for x in _legend(figs["fig1_trajectories.png"]) if x.startswith("agent ")][:2] == [
        "agent 0",
        "agent 1",
    ]


def test_a_truncated_log_is_marked_on_every_figure(multi, tmp_path):
    path, _summary = multi
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    run = load_run(cut)
    assert not run["complete"]
    figs = make_figures(run)
    assert "last position in the log" in _legend(dict(figs)["fig1_trajectories.png"])
    for name, fig in figs:
        (warning,) = [x for x in _texts(fig) if "TRUNCATED" in x]
        assert warning.startswith(f"TRUNCATED LOG: drawn from its first {run['valid_bytes']} of ")
        assert f"up to t = {run['last_time']:.1f} s" in warning, name
    assert [p.name for p in plot_run(cut, tmp_path / "fig", run=run)] == [
        "fig1_trajectories.png",
        "fig3_targets.png",
    ]

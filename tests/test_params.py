"""Tests for soundseek.core.params: defaults are the paper's values, serialisation, validation.

Paper values (shared/paper/switching-mode-ssl.tex, Sec. "Simulations and Results"): T_s = 1 ms,
W_0 = 1e8 W, K_p = K_d = k_p = k_d = 10, c = 0.2 m/s, P_thresh = K_thresh = 1e-4, α = 1e6,
p_T = (30, 40), starts (±1, ±1); β = 4√1e13, r_{t,0} = 3.1 m, +20 % growth (k_r = 1.2),
k_v = 0.9, k_r' = 1.1, γ = 1 s, r_tt = 1.5 m, 1000 s runs, 4 agents; SPEC.md: mic radius 0.0463 m,
μ_s,thresh = 0.1 m, targets in the 50 m square, agents at (±30, ±30).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import pytest

from soundseek.core.params import (
    MULTI,
    SINGLE,
    Control,
    Estimation,
    MultiSource,
    Physics,
    Scenario,
    SingleSource,
    paper_multi,
    paper_single,
    toml_loads,
)
from soundseek.runtime.engines.memory import run_memory


def test_defaults_are_the_papers_values():
    s = Scenario()
    p, e, c, g, m = s.physics, s.estimation, s.control, s.single, s.multi
    assert p.ts == 1e-3 and p.w0 == 1e8 and p.mic_radius == 0.0463
    assert e.sigma_d2 == 0.01 and e.k_theta == 100.0
    assert e.p_thresh == 1e-4 and e.k_thresh == 1e-4
    assert c.c == 0.2 and c.kp == c.kd == c.kp_f == c.kd_f == 10.0
    assert g.alpha == 1e6 and g.target == (30.0, 40.0)
    assert g.starts == ((1.0, 1.0), (1.0, -1.0), (-1.0, -1.0), (-1.0, 1.0))
    assert g.leaders == (0, 2)  # agents 1 and 3
    assert g.ball == 0.05 and g.dwell == 60.0
    assert m.beta == 4.0 * math.sqrt(1e13)
    assert m.kv == 0.9 and m.kr == 1.2 and m.kr_prime == 1.1 and m.r0 == 3.1
    assert m.gamma == 1.0 and m.r_tt == 1.5 and m.mu_s_thresh == 0.1
    assert m.duration == 1000.0 and m.n_agents == 4
    assert m.start_half_side == 30.0 and m.target_half_side == 25.0


def test_paper_presets():
    s = paper_single(0.1, 10.0, seed=7, doa_noise="von-mises", time_limit=500.0)
    assert s.kind == SINGLE and s.seed == 7 and s.n_agents == 4
    assert s.physics.control_period_ms == 1 and s.physics.steps_per_period == 1  # 1 ms loop
    assert s.estimation.sigma_d2 == 0.1 and s.estimation.k_theta == 10.0
    assert s.estimation.doa_noise == "von-mises" and s.end_time == 500.0
    assert paper_single().estimation.doa_noise == "wrapped-normal"
    m = paper_multi(6, seed=2)
    assert m.kind == MULTI and m.multi.n_targets == 6 and m.seed == 2 and m.end_time == 1000.0
    assert m.physics.steps_per_period == 1 and m.estimation == Estimation()


def test_steps_per_period():
    assert Physics().steps_per_period == 10  # default 10 ms period
    assert Physics(control_period_ms=1).steps_per_period == 1
    assert Physics(ts=2e-3, control_period_ms=10).steps_per_period == 5


@pytest.mark.parametrize(
    "scenario",
    [
        Scenario(),
        paper_single(1.0, 1.0, seed=3),
        paper_multi(4, seed=9),
        Scenario(multi=MultiSource(n_targets=2, targets=((1.0, 2.0), (-3.0, 4.5)))),
    ],
)
def test_dict_round_trip(scenario):
    d = scenario.to_dict()
    assert Scenario.from_dict(d) == scenario
    # plain data all the way down (JSON/TOML-able), and through JSON too
    text = scenario.to_json()
    assert json.loads(text) == d
    assert Scenario.from_dict(json.loads(text)) == scenario
    # a partial dict fills the rest with defaults
    assert Scenario.from_dict({"kind": scenario.kind, "seed": scenario.seed}) == Scenario(
        kind=scenario.kind, seed=scenario.seed
    )


def test_replace():
    s = paper_multi(3, seed=0)
    t = s.replace(multi__duration=100.0, seed=5, estimation__k_theta=10.0)
    assert t.multi.duration == 100.0 and t.seed == 5 and t.estimation.k_theta == 10.0
    assert t.multi.n_targets == 3 and s.multi.duration == 1000.0  # s unchanged
    with pytest.raises(ValueError):
        s.replace(estimation__sigma_d2=-1.0)  # validated again


def test_unknown_keys_rejected():
    with pytest.raises(ValueError, match=r"^unknown key 'bogus' \(known: actuator, control"):
        Scenario.from_dict({"kind": "multi", "bogus": 1})
    with pytest.raises(ValueError, match=r"^estimation: unknown key 'sigma' \(known: doa_noise"):
        Scenario.from_dict({"estimation": {"sigma": 0.1}})
    with pytest.raises(ValueError, match=r"^physics must be a table, got 5$"):
        Scenario.from_dict({"physics": 5})


@pytest.mark.parametrize(
    "section,changes,match",
    [
        ("estimation", {"sigma_d2": -0.1}, "estimation.sigma_d2 must be a positive finite number"),
        ("estimation", {"sigma_d2": 0.0}, "estimation.sigma_d2"),
        ("estimation", {"k_theta": float("nan")}, "estimation.k_theta"),
        ("estimation", {"k_theta": float("inf")}, "estimation.k_theta"),
        ("estimation", {"p_thresh": "1e-4"}, "estimation.p_thresh"),
        ("estimation", {"doa_noise": "gauss"}, "doa_noise must be one of"),
        ("physics", {"ts": 0.0}, "physics.ts"),
        ("physics", {"w0": -1.0}, "physics.w0"),
        ("physics", {"control_period_ms": 0}, "control_period_ms must be a positive integer"),
        ("physics", {"control_period_ms": 2.5}, "control_period_ms must be a positive integer"),
        ("control", {"c": -0.2}, "control.c"),
        ("control", {"kd_f": 0.0}, "control.kd_f"),
        ("multi", {"kv": 1.0}, r"multi.kv must be a number in \(0, 1\), got 1.0"),
        ("multi", {"kv": 0.0}, r"multi.kv must be a number in \(0, 1\), got 0.0"),
        ("multi", {"r0": 0.0}, "multi.r0"),
        ("multi", {"n_agents": 0}, "multi.n_agents"),
        ("multi", {"n_targets": -1}, "multi.n_targets"),
        ("multi", {"n_targets": 2, "targets": ((0.0, 0.0),)}, "exactly multi.n_targets"),
        ("single", {"time_limit": -5.0}, "single.time_limit"),
        ("single", {"starts": ((0.0, 0.0),)}, "single.starts"),
    ],
)
def test_bad_values_rejected(section, changes, match):
    d = Scenario().to_dict()
    d[section].update({k: list(v) if isinstance(v, tuple) else v for k, v in changes.items()})
    with pytest.raises(ValueError, match=match):
        Scenario.from_dict(d)


def test_bad_top_level_values():
    with pytest.raises(ValueError, match="kind must be"):
        Scenario(kind="double")
    with pytest.raises(ValueError, match="seed must be a non-negative integer"):
        Scenario(seed=-1)
    with pytest.raises(ValueError, match="seed"):
        Scenario(seed=1.5)


@pytest.mark.parametrize(
    "ts,period,ok",
    [
        (1e-3, 1, True),
        (1e-3, 10, True),
        (2e-3, 10, True),
        (5e-4, 3, True),
        (3e-3, 10, False),  # 10/3 physics steps
        (4e-3, 2, False),  # half a step
        (2e-2, 10, False),  # a period shorter than one step
        (1.5e-3, 4, False),  # 2.67 steps
    ],
)
def test_control_period_whole_number_of_steps(ts, period, ok):
    if ok:
        p = Scenario(physics=Physics(ts=ts, control_period_ms=period)).physics
        assert p.steps_per_period * p.ts == pytest.approx(period * 1e-3, abs=1e-15)
        assert p.steps_per_period >= 1
    else:
        with pytest.raises(ValueError, match="whole number of physics steps"):
            Scenario(physics=Physics(ts=ts, control_period_ms=period))


def test_sections_are_frozen():
    s = Scenario()
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.seed = 3
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.control.c = 1.0
    assert hash(Control()) == hash(Control()) and SingleSource() == SingleSource()


@pytest.mark.parametrize(
    "section,changes",
    [
        ("estimation", {"sigma_d2": True}),
        ("physics", {"control_period_ms": True}),
        ("single", {"leaders": [0, 7]}),
        ("multi", {"max_areas": 0}),
    ],
)
def test_unusable_values_rejected(section, changes):
    d = Scenario().to_dict()
    d[section].update(changes)
    with pytest.raises(ValueError):
        Scenario.from_dict(d)


def test_cli_refuses_options_that_do_not_fit_the_scenario(capsys):
    import pytest

    from soundseek.app import cli

    for argv in (
        ["run", "--scenario", "single", "--agents", "6", "--out", "unused"],
        ["run", "--scenario", "single", "--targets", "3", "--out", "unused"],
    ):
        with pytest.raises(SystemExit) as exc:
            cli.main(argv)
        assert exc.value.code == 2  # bad input, as a bad plan or faults file
        (line,) = capsys.readouterr().err.strip().splitlines()
        assert line.startswith("soundseek: bad scenario: the single-source scenario")


# ---------------------------------------------------------------- the shipped scenario files
SCENARIOS = Path(__file__).resolve().parent.parent / "deploy" / "scenarios"


def test_the_shipped_scenario_files_are_the_papers_setups():
    files = {p.name: p for p in SCENARIOS.iterdir()}
    assert sorted(files) == ["multi.toml", "single.toml"]
    multi = Scenario.from_dict(toml_loads(files["multi.toml"].read_text()))
    single = Scenario.from_dict(toml_loads(files["single.toml"].read_text()))
    assert multi == paper_multi()
    assert single == paper_single()


@pytest.mark.slow
@pytest.mark.parametrize(
    "name,short", [("multi.toml", ["--duration", "3"]), ("single.toml", ["--duration", "2"])]
)
def test_the_shipped_scenario_files_run(tmp_path, soundseek, name, short):
    """The hand-started commands' files, through ``soundseek run --scenario-file``, briefly:
    the run is the file's scenario (its digest is that of the same scenario built in code)."""
    r = soundseek("run", "--scenario-file", SCENARIOS / name, *short, "--out", tmp_path)
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    s = Scenario.from_dict(toml_loads((SCENARIOS / name).read_text()))
    if s.kind == "multi":
        s = s.replace(multi__duration=3.0)
    else:
        s = s.replace(single__time_limit=2.0)
    assert summary["digest"] == run_memory(s)["digest"]
    assert summary["sim_time"] == pytest.approx(3.0 if s.kind == "multi" else 2.0)

"""results/audio's study (issue 27): its committed tables are what ``study.py report`` makes of
its committed run lines, every table line of the results README is one of theirs, every line is
a run of a planned cell (with its digest, seed, sim time and CPU time, each (cell, seed) once),
and every planned cell is a valid scenario. No run here: the study's runs are in the file."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
AUDIO = ROOT / "results" / "audio"


@pytest.fixture(scope="module")
def study():
    spec = importlib.util.spec_from_file_location("audio_study", AUDIO / "study.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_committed_tables_recompute_from_the_committed_runs(study):
    rows = study.read_runs()
    assert rows, "results/audio/study-runs.jsonl holds no run"
    text, summary = study.tables(rows)
    assert text == study.TABLES.read_text()
    assert summary == json.loads(study.SUMMARY.read_text())
    readme = (AUDIO / "README.md").read_text().splitlines()
    study_lines = [ln for ln in readme if ln.startswith(("| F ", "| E "))]
    assert study_lines and set(study_lines) <= set(text.splitlines())


def test_every_run_line_is_one_run_of_a_planned_cell(study):
    rows = study.read_runs()
    keys = [(r["cell"], r["seed"]) for r in rows]
    assert len(keys) == len(set(keys))
    for r in rows:
        cell = study.CELLS[r["cell"]]
        assert {k: r[k] for k in cell if k != "name"} == {
            k: v for k, v in cell.items() if k != "name"
        }
        assert len(r["digest"]) == 64 and r["sim_s"] > 0 and r["cpu_s"] >= 0
        assert r["seed"] in study.SEEDS[r["cell"]]
        if r["sensing"] == "audio":  # run at a commit, after the synthesis fix 978a7e4
            assert r["commit"] and not r["commit"].endswith("+dirty")


def test_a_torn_last_line_is_skipped(study, tmp_path):
    path = tmp_path / "runs.jsonl"
    path.write_text('{"cell": "a", "seed": 0}\n{"cell": "a", "se')
    assert study.read_runs(path) == [{"cell": "a", "seed": 0}]


def test_every_planned_cell_is_a_valid_scenario(study):
    from soundseek.model import audio

    for _, cell, seeds in study.PLAN:
        s = study.scenario(cell, seeds[0])
        if s.sensing.audio:
            audio.check_inputs(s)
        assert s.physics.control_period_ms == cell["period_ms"]

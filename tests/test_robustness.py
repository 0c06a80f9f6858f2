"""The robustness sweep: its configurations, real (short) runs streamed to the CSV, a killed
sweep that resumes without redoing or doubling a run, the statistics and figures, and the CLI's
answers to bad input. (The sweep on a Dask cluster: tests/test_cluster.py.)"""

from __future__ import annotations

import csv
import io
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from support import run_soundseek as _cli  # (helper module beside this file)

from soundseek.app import robustness, stats
from soundseek.core.faults import parse_faults

ROOT = Path(__file__).resolve().parents[1]
SHORT = 20.0  # sim seconds per run in these tests (the preset's 700 s in the real sweep)


def _rows(path) -> list:
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.pop("DASK_SCHEDULER_ADDRESS", None)
    return env


def test_every_configuration_is_a_valid_fault_plan_with_its_team():
    names = [c[0] for c in robustness.configs()]
    assert names[0] == "clean" and len(names) == len(set(names)) == 36
    assert {"no comm", "team 1", "team 2", "team 8", "partition 120 s", "bursty 0.8"} <= set(names)
    assert {"common 8: no comm", "clustered 4: loss 0.8", "team 8: no comm"} <= set(names)
    assert [c[0] for c in robustness.select("dropout")] == names[:16]
    assert len(robustness.select("sharing,clean")) == 16  # with team 8, the base of team 8: …
    assert [c[0] for c in robustness.select("common 8: no comm,bursty 0.5")] == [
        "clean", "bursty 0.5", "common 8: clean", "common 8: no comm",
    ]  # fmt: skip
    for name, agents, loss, burst, part, setting, _group in robustness.configs():
        plan = parse_faults(robustness._doc(loss, burst, part, agents, 700.0), agents, 700.0)
        assert plan.empty == (loss == 0 and part == 0)
        assert plan.empty == (name in ("clean", "team 1", "team 2", "team 8") or "clean" in name)
        s = robustness.scenario("dropout", 3, 7, agents, setting=setting)
        assert (s.n_agents, s.seed, s.end_time, s.multi.n_targets) == (agents, 7, 700.0, 5)
        assert robustness.base_of(name) in names
    pairs = robustness.comparisons(names)
    assert {("bursty 0.8", "loss 0.8"), ("bursty 0.8", "clean"), ("common 8: no comm",
            "common 8: clean"), ("common 8: clean", "team 8"), ("clustered 4: clean", "clean"),
            ("team 8: loss 0.8", "team 8")} <= set(pairs)  # fmt: skip
    assert all(a != b for a, b in pairs) and len(pairs) == len(set(pairs))
    assert robustness.comparisons(["clean", "bursty 0.5"]) == [("bursty 0.5", "clean")]
    # the map while moving: against the paper's rule, with and without communication
    assert {("avoid 4: clean", "clean"), ("avoid 4: clean", "no comm"),
            ("avoid 8: clean", "team 8"), ("avoid 8: clean", "team 8: no comm"),
            ("avoid common 8: clean", "common 8: no comm")} <= set(pairs)  # fmt: skip
    assert [c[0] for c in robustness.select("avoid clustered 4: clean")] == [
        "clustered 4: clean", "clustered 4: no comm", "avoid clustered 4: clean",
    ]  # fmt: skip
    assert [c[0] for c in robustness.select("avoid")][-6:] == names[-6:]
    for _title, members, base in robustness.panels(names):
        assert base in members and len(members) > 1
    assert robustness.panels(["team 8", "clean"]) == [
        ("team size (clean, corners)", ["clean", "team 8"], "clean")
    ]
    # a map-while-moving panel only where its configuration ran (not the paper's rule again)
    titles = [t for t, _m, _b in robustness.panels(["clean", "no comm", "avoid 4: clean"])]
    assert [t for t in titles if "map while moving" in t] == [
        "the map while moving, corners, team 4"
    ]
    assert not any("map while moving" in t for t, _m, _b in robustness.panels(["clean", "no comm"]))
    # partitions at the preset's start (450 s in 700 s runs) plus the phase, a quarter in when
    # cut short
    for duration, start in ((700.0, 450.0), (20.0, 5.0)):
        doc = robustness._doc(0.0, 1.0, 120.0, 4, duration, robustness.PRESETS["dropout"][4], 0.3)
        (p,) = parse_faults(doc, 4, duration).partitions
        assert (p.start, p.end) == pytest.approx((start + 0.3, start + 120.3))
    # the paper's preset: 1000 s, 3 + run mod 6 sources
    assert [robustness.scenario("paper", r, r).multi.n_targets for r in range(7)] == [
        3, 4, 5, 6, 7, 8, 3,
    ]  # fmt: skip


def test_fault_phases_cover_the_broadcast_period_on_the_control_grid():
    """A partition ends at a random phase to the whole-replica broadcasts (1 s in a team of 4,
    2 s in a team of 8; control period 100 ms), not on a whole second."""
    for agents, broadcast in ((4, 1.0), (8, 2.0)):
        assert robustness.broadcast_period(agents, 100) == pytest.approx(broadcast)
        phases = [robustness.fault_phase(seed, agents, 100) for seed in range(400)]
        steps = {round(p / 0.1) for p in phases}
        assert all(abs(p / 0.1 - round(p / 0.1)) < 1e-9 for p in phases)
        assert steps == set(range(round(broadcast / 0.1)))  # every phase occurs in 400 seeds
    assert robustness.fault_phase(5, 4, 100) == robustness.fault_phase(5, 4, 100)


def test_the_settings_where_sharing_can_matter():
    import numpy as np

    from soundseek.core.initial import initial_positions, sources

    common = robustness.scenario("dropout", 0, 3, 8, setting="common")
    assert np.abs(initial_positions(common)).max() <= robustness.COMMON_HALF_SIDE
    corners = robustness.scenario("dropout", 0, 3, 8)
    assert np.abs(initial_positions(corners)).max() == pytest.approx(30.0)
    spread = []
    for seed in range(30):
        s = robustness.scenario("dropout", 0, seed, 4, setting="clustered")
        pts = sources(s)
        assert pts.shape == (5, 2) and np.abs(pts).max() <= 25.0
        assert s.multi.targets == robustness.clustered_sources(seed, 5)  # a function of the seed
        spread.append(pts.std(axis=0, ddof=1).mean())
    # one cluster of SD 5 m, against uniform sources' SD of 50/√12 = 14.4 m
    assert 3.5 < np.mean(spread) < 6.0


def test_the_map_while_moving_is_the_paper_rule_without_communication():
    """``avoid …`` runs turn only out of areas others made, so with every map message lost
    they are the paper's runs exactly (the same digest), and with sharing they differ; the
    paper's rule itself is untouched by the option being there (the pinned digests)."""
    from soundseek.runtime.engines.memory import run_memory

    def digest(setting, loss):
        s = robustness.scenario("dropout", 0, 2, 4, 200.0, setting)
        plan = parse_faults(robustness._doc(loss, 1.0, 0.0, 4, 200.0), 4, 200.0)
        return run_memory(s, run="avoid", faults=plan)["digest"]

    assert digest("common+avoid", 1.0) == digest("common", 1.0)
    assert digest("common+avoid", 0.0) != digest("common", 0.0)
    s = robustness.scenario("dropout", 0, 2, 4, 200.0, "common+avoid")
    assert s.multi.avoid_explored and s.multi.start_half_side == robustness.COMMON_HALF_SIDE


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


@pytest.mark.slow
def test_a_sweep_streams_real_runs_and_resumes_after_a_kill(tmp_path):
    names = "clean,no comm,team 2"
    fresh = tmp_path / "fresh"
    err = _Tty()
    rows = robustness.robustness(
        fresh, seeds=2, names=names, jobs=1, seed=4, duration=SHORT, stream=err
    )
    got = _rows(fresh / "robustness.csv")
    head = robustness.header("dropout")
    assert got[0] == head and got[1:] == rows
    assert [(r[1], r[6], r[7]) for r in got[1:]] == [
        (n, str(i), str(4 + i)) for n in names.split(",") for i in range(2)
    ]
    by = {(r[1], r[6]): dict(zip(head, r)) for r in got[1:]}
    assert (
        by[("team 2", "0")]["agents"] == "2"
        and len(by[("team 2", "0")]["distance_m"].split(";")) == 2
    )
    assert by[("no comm", "0")]["loss"] == "1.0" and by[("clean", "0")]["lost"] == "0"
    assert float(by[("clean", "0")]["distance_mean_m"]) > 1.0
    for r in by.values():
        # every agent is listening or moving from its first status sample (t = 0) to the end
        total = float(r["moving_s"]) + float(r["listening_s"])
        assert total == pytest.approx(int(r["agents"]) * SHORT, abs=1e-6)
        assert 0 <= float(r["redundant_moving_s"]) <= float(r["moving_s"])
        assert (r["setting"], r["period_s"], r["fault_phase_s"]) == ("corners", "0.100", "")
    out = err.getvalue()
    # real progress (sim seconds of the finished runs), the warning that 20 s means nothing
    assert "6/6 runs, sim 120 s" in out and "sim 0 s" not in out.split("\r")[-1]
    assert "warning: runs of 20 s are too short" in out
    assert "warning: no run located a source" in out
    assert (fresh / "robustness.png").stat().st_size > 10_000
    assert (fresh / "robustness_delta.png").stat().st_size > 10_000
    assert (fresh / "robustness_costs.png").stat().st_size > 10_000
    tables = (fresh / "robustness_tables.md").read_text()
    assert "| no comm | clean | identical in 2 of 2 |" in tables
    assert robustness.report(fresh) == rows  # --report: the tables and figures of the CSV
    assert (fresh / "robustness_tables.md").read_text() == tables

    # a sweep killed mid-write: two rows, one repeated, then a torn line
    broken = tmp_path / "broken"
    broken.mkdir()
    text = (fresh / "robustness.csv").read_text().splitlines(keepends=True)
    (broken / "robustness.csv").write_text(text[0] + text[3] + text[1] + text[3] + text[5][:30])
    err = io.StringIO()
    again = robustness.robustness(
        broken, seeds=2, names=names, jobs=1, seed=4, duration=SHORT, stream=err
    )
    assert "2 done before" in err.getvalue() and "4/4 runs" in err.getvalue()
    assert _rows(broken / "robustness.csv") == got and again == rows


@pytest.mark.slow
def test_a_killed_sweep_process_resumes_without_a_lost_or_doubled_row(tmp_path):
    """SIGKILL the real command (its process group, by its pid) once rows are on disk, then run
    it again: the CSV is the uninterrupted sweep's."""
    cmd = [sys.executable, "-m", "soundseek", "robustness", "--seeds", "3",
           "--configs", "clean,loss 0.8", "--duration", str(SHORT), "--jobs", "2"]  # fmt: skip
    out = tmp_path / "killed"
    p = subprocess.Popen(
        cmd + ["--out", str(out)],
        env=_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    path = out / "robustness.csv"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and p.poll() is None:
        if path.exists() and len(path.read_text().splitlines()) >= 3:
            break
        time.sleep(0.2)
    if p.poll() is None:
        os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    partial = len(_rows(path)) - 1
    assert partial >= 2
    r = subprocess.run(cmd + ["--out", str(out)], env=_env(), capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    if partial < 6:
        assert f"{partial} done before" in r.stderr
    whole = robustness.robustness(
        tmp_path / "whole", seeds=3, names="clean,loss 0.8", jobs=1, duration=SHORT,
        figures=False,
    )  # fmt: skip
    assert _rows(path)[1:] == whole


def test_statistics_are_paired():
    head = robustness.header("dropout")

    def row(config, run, located):
        r = dict.fromkeys(head, "")
        r.update(config=config, run=str(run), seed=str(run), located=str(located))
        return [r[h] for h in head]

    rows = [row("clean", i, v) for i, v in enumerate([3, 4, 5, 4])]
    rows += [row("loss 0.5", i, v) for i, v in enumerate([2, 4, 4, 2])]
    d, hd, nd = stats.paired_diff(rows, head, "located", "loss 0.5")
    # differences −1, 0, −1, −2: mean −1, sd 0.8165
    assert (d, nd) == (-1.0, 4) and hd == pytest.approx(3.182446 * 0.816497 / 2, rel=1e-5)
    assert "| loss 0.5 | 4 | 3.00 ± 1.84 |" in stats.format_table(rows, head)
    # a count: 3 of 4 seeds differ, all down: the sign test's p = 2 / 2³
    text = stats.format_tables(rows, head, [("loss 0.5", "clean")])
    cells = "| loss 0.5 | clean | 3 of 4 (0↑ 3↓) | −1.000 | [−2.299, 0.299] | 0.25 (sign) |"
    assert cells in text


#: the committed sweeps: directory under results/robustness -> (preset, runs)
COMMITTED = {"": ("dropout", 36 * 20), "paper100": ("paper100", 16 * 20), "long": ("long", 16 * 20)}


def test_the_committed_tables_recompute_from_the_committed_csv():
    """Each committed sweep's robustness_tables.md is what --report makes of its CSV (every
    configuration at every seed), and every table line of the results README is one of their
    lines."""
    root = ROOT / "results" / "robustness"
    lines: set = set()
    for sub, (preset, runs) in COMMITTED.items():
        out = root / sub
        head, rows = robustness.read_report(out / "robustness.csv")
        assert len(rows) == runs and {r[0] for r in rows} == {preset}
        names = stats.configurations(rows, head)
        text = stats.format_tables(rows, head, robustness.comparisons(names))
        assert text == (out / "robustness_tables.md").read_text()
        lines |= set(text.splitlines())
    readme = [ln for ln in (root / "README.md").read_text().splitlines() if ln.startswith("| ")]
    assert readme and all(ln in lines for ln in readme)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.parametrize(
    "args, says",
    [
        (["--configs", "clean,loss 0.42"], "unknown configuration 'loss 0.42'"),
        (["--seeds", "0"], "--seeds must be at least 1"),
        (["--preset", "huge"], "unknown preset 'huge'"),
        (["--cluster", "tcp://127.0.0.1:PORT"], "cannot reach the Dask scheduler"),
        (["--cluster", "127.0.0.1"], "bad cluster address"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, says):
    args = [a.replace("PORT", str(_free_port())) for a in args]
    r = _cli("robustness", "--out", tmp_path / "o", *args, env=_env(), timeout=120)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "o" / "robustness.csv").exists()


def test_table2_reports_an_unreachable_cluster_in_one_line(tmp_path):
    r = _cli(
        "table2", "--out", tmp_path, "--runs", "1", "--cluster", f"tcp://127.0.0.1:{_free_port()}",
        env=_env(), timeout=120,
    )  # fmt: skip
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "cannot reach the Dask scheduler" in r.stderr


def test_report_and_resume_refuse_a_foreign_csv_in_one_line(tmp_path):
    old = ROOT / "results" / "robustness" / "robustness.csv"
    cases = [
        (tmp_path / "none", ["--report"], "no sweep in"),
        (tmp_path / "foreign", ["--report"], "is not a robustness sweep's CSV"),
        # the first study's CSV lacks this version's columns: a sweep does not append to it
        (tmp_path / "old", ["--configs", "clean", "--seeds", "1"], "holds another sweep"),
    ]
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "robustness.csv").write_text("a,b\n1,2\n")
    (tmp_path / "old").mkdir()
    # a CSV as the first study wrote it: the committed one without the columns it lacked
    rows = [
        r
        for r in csv.DictReader(io.StringIO(old.read_text()))
        if r["config"] in ("clean", "no comm")
    ]
    first = [c for c in rows[0] if c not in robustness.NEW_COLUMNS]
    text = io.StringIO()
    w = csv.DictWriter(text, first, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    (tmp_path / "old" / "robustness.csv").write_text(text.getvalue())
    for out, args, says in cases:
        r = _cli("robustness", "--out", out, *args, env=_env(), timeout=120)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 2 and len(lines) == 1 and says in lines[0], r.stderr
    assert (tmp_path / "old" / "robustness.csv").read_text() == text.getvalue()
    # ... and such a CSV still reports (the columns it lacks empty, or from its preset)
    r = _cli("robustness", "--out", tmp_path / "old", "--report", env=_env(), timeout=300)
    assert r.returncode == 0, r.stderr
    tables = (tmp_path / "old" / "robustness_tables.md").read_text()
    assert "| no comm | clean | 6 of 20 (4↑ 2↓) | +0.100 |" in tables

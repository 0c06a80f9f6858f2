"""The robustness sweep's bookkeeping: every configuration and seed, rows on disk as they finish,
the file in configuration order at the end, the table and the plot. (The runs themselves are the
in-memory engine with a fault plan, which tests/test_faults.py checks.)"""

from __future__ import annotations

import csv

from soundseek.app import robustness
from soundseek.core.faults import parse_faults


def _fake_job(args):
    name, loss, burst, part, run, seed, targets = args
    located = targets - (1 if loss >= 0.5 and run % 2 else 0)
    conv = "" if part == 0 else f"{robustness.PARTITION_START + part + 0.05 * (run + 1):.2f}"
    return [name, loss, burst, part, run, seed, located, located + 3, 1, conv, int(loss * 100)]


def test_sweep_writes_every_row_in_configuration_order(tmp_path, monkeypatch):
    monkeypatch.setattr(robustness, "_job", _fake_job)  # forked pool workers inherit it
    rows = robustness.robustness(tmp_path, runs=3, targets=5, jobs=2, seed=10)
    with open(tmp_path / "robustness.csv", newline="") as fh:
        got = list(csv.reader(fh))
    assert got[0] == robustness.HEADER
    names = [c[0] for c in robustness.configs()]
    assert [(r[0], int(r[4])) for r in got[1:]] == [(n, r) for n in names for r in range(3)]
    assert [int(r[5]) for r in got[1:4]] == [10, 11, 12]  # seeds follow --seed
    assert len(rows) == 3 * len(names)
    assert (tmp_path / "robustness.png").stat().st_size > 1000
    table = robustness.format_table(rows)
    assert "| loss 0.5 | 3 | 4.67 ± 0.58 | 3/3 |  |" in table
    assert "| partition 60 s | 3 | 5.00 ± 0.00 | 3/3 | 0.10 |" in table


def test_every_configuration_is_a_valid_fault_plan():
    for name, loss, burst, part in robustness.configs():
        plan = parse_faults(robustness._doc(loss, burst, part), 4, 1000.0)
        assert plan.empty == (name == "clean")

"""Every run of a fixed matrix gives the summary pinned in ``tests/data/pinned_summaries.json``
(written by ``tests/data/pin_summaries.py`` before a refactor): both scenarios, the node engine
and the batch engine, with and without faults. The memory = Zenoh identity is tested elsewhere
(``test_distributed.py``, ``test_faults.py``)."""

import importlib.util
import json
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent / "data"
_spec = importlib.util.spec_from_file_location("pin_summaries", HERE / "pin_summaries.py")
pins = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(pins)
PINNED = json.loads((HERE / "pinned_summaries.json").read_text())
#: slow: the long runs, and the node engine at the paper's 1 ms loop (the default run keeps the
#: node engine at 10 ms and the batch engine at 1 ms; CI's slow tier runs these)
LONG = {
    "memory-single-near-1ms",
    "memory-multi-near-200s-seed5",
    "memory-multi-bursty-partition-kill-230s",
    "memory-multi-loss30-120s",
    "memory-multi-near-1ms-25s",
}


def test_every_case_is_pinned():
    assert set(PINNED) == set(pins.cases())


@pytest.mark.parametrize(
    "name", [pytest.param(n, marks=pytest.mark.slow) if n in LONG else n for n in pins.cases()]
)
def test_summary_is_the_pinned_one(name):
    assert pins.run_case(name) == PINNED[name]

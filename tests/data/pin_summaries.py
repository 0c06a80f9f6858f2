"""Pin the summaries of a fixed matrix of runs (both scenarios, the node engine and the batch
engine, with and without faults), so a change meant to keep behaviour can be checked against
them: ``python tests/data/pin_summaries.py`` writes ``pinned_summaries.json`` beside it;
``tests/test_pinned.py`` recomputes every case and compares. Re-pin only on purpose, with the
reason in the commit message.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
NEAR = dict(multi__n_targets=2, multi__targets=((27.0, 26.0), (-20.0, 10.0)))
VOLATILE = ("wall_time", "version")


def cases():
    """name -> (engine, scenario builder arguments, faults file or None, duration)."""
    return {
        "memory-multi-default-60s": ("memory", "multi", {"multi__duration": 60.0}, None),
        "memory-multi-near-200s-seed5": (
            "memory",
            "multi",
            dict(NEAR, multi__duration=200.0, seed=5),
            None,
        ),
        "memory-multi-near-1ms-25s": (
            "memory",
            "multi",
            dict(NEAR, multi__duration=25.0, physics__control_period_ms=1),
            None,
        ),
        "memory-multi-loss30-120s": (
            "memory",
            "multi",
            dict(NEAR, multi__duration=120.0),
            "deploy/faults/loss30.toml",
        ),
        "memory-multi-bursty-partition-kill-230s": (
            "memory",
            "multi",
            dict(NEAR, multi__duration=230.0),
            "deploy/faults/bursty-partition-kill.toml",
        ),
        "memory-single-near-10ms": ("memory", "single", {"physics__control_period_ms": 10}, None),
        "memory-single-near-1ms": ("memory", "single", {"physics__control_period_ms": 1}, None),
        "batch-multi-near-200s-seed5": (
            "batch",
            "multi",
            dict(NEAR, multi__duration=200.0, seed=5),
            None,
        ),
        "batch-multi-default-60s": ("batch", "multi", {"multi__duration": 60.0}, None),
        "batch-single-near-10ms": ("batch", "single", {"physics__control_period_ms": 10}, None),
        "batch-single-near-1ms": ("batch", "single", {"physics__control_period_ms": 1}, None),
    }


def scenario(kind: str, changes: dict):
    from soundseek.core.params import Scenario, paper_single

    if kind == "single":
        base = paper_single(0.01, 100.0, seed=3, time_limit=15.0).replace(single__target=(1.5, 2.0))
    else:
        base = Scenario()
    return base.replace(**changes)


def run_case(name: str) -> dict:
    from soundseek.core.faults import load_faults
    from soundseek.runtime.engines import batch, memory

    eng, kind, changes, faults_file = cases()[name]
    s = scenario(kind, changes)
    if eng == "batch":
        out = batch.run_single(s) if kind == "single" else batch.run_multi(s)
    else:
        plan = None
        if faults_file:
            plan = load_faults(ROOT / faults_file, s.n_agents, s.end_time)
        out = memory.run_memory(s, faults=plan)
    return json.loads(json.dumps({k: v for k, v in out.items() if k not in VOLATILE}))


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    pinned = {name: run_case(name) for name in cases()}
    (HERE / "pinned_summaries.json").write_text(json.dumps(pinned, indent=1, sort_keys=True) + "\n")
    for name, out in pinned.items():
        print(name, out.get("digest"))

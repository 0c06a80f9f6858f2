"""summary.json follows its declaration (``soundseek/core/summary.py``): the fields in the
declared order, each of its declared type; sim times on the tick grid; and docs/log.md's summary
section is what ``python -m soundseek.core.summary docs/log.md`` renders from it."""

import json
from pathlib import Path

import msgspec
import pytest

from soundseek.core import summary as sm
from soundseek.core.faults import parse_faults
from soundseek.core.params import Scenario, paper_single
from soundseek.runtime.engines import memory

ROOT = Path(__file__).resolve().parents[1]
#: 113 control periods of 10 ms: 113 * 10 * 0.001 is 1.1300000000000001, the tick's time 1.13
NOISY = 1.13


def _in_declared_order(doc: dict, cls) -> None:
    fields = list(cls.__struct_fields__)
    assert set(doc) <= set(fields), set(doc) - set(fields)
    assert list(doc) == [f for f in fields if f in doc]


def test_the_log_docs_summary_section_is_current():
    doc = (ROOT / "docs" / "log.md").read_text()
    assert sm.section(doc) == sm.reference()


def test_every_field_has_a_meaning():
    for cls in (sm.Summary, sm.Partial, *sm._SECTIONS):
        for f in msgspec.inspect.type_info(cls).fields:
            meta = f.type
            assert isinstance(meta, msgspec.inspect.Metadata), (cls.__name__, f.name)
            assert meta.extra_json_schema.get("description"), (cls.__name__, f.name)


@pytest.fixture(scope="module")
def multi(tmp_path_factory):
    out = tmp_path_factory.mktemp("multi")
    s = Scenario().replace(multi__duration=NOISY)
    # a partition from 0.1 + 0.2 s (0.30000000000000004) to 0.6 s
    part = {"groups": [[0, 1], [2, 3]], "start": 0.1 + 0.2, "end": 0.6}
    plan = parse_faults({"link": [{"loss": 0.2}], "partition": [part]}, s.n_agents, s.end_time)
    summary = memory.run_memory(s, out_dir=out, faults=plan)
    return summary, out


def test_a_multi_summary_is_its_declaration(multi):
    summary, out = multi
    _in_declared_order(summary, sm.Summary)
    msgspec.convert(summary, sm.Summary)  # each field of its declared type
    assert "agents_missing" not in summary and "actuation" not in summary
    assert list(summary["faults"]) == list(sm.Faults.__struct_fields__)
    assert list(summary["search"]) == list(sm.Search.__struct_fields__)
    assert (out / "summary.json").read_text() == json.dumps(summary, indent=1)


def test_sim_times_are_on_the_tick_grid(multi, tmp_path):
    summary, _out = multi
    assert summary["sim_time"] == NOISY and summary["tick"] == 113
    assert [e["t"] for e in summary["faults"]["events"]] == [0.0, 0.3, 0.6]
    s = paper_single(0.01, 100.0, seed=3, time_limit=NOISY)
    single = memory.run_memory(s, out_dir=tmp_path)
    _in_declared_order(single, sm.Summary)
    msgspec.convert(single, sm.Summary)
    assert single["sim_time"] == NOISY
    assert sm.grid_time(1470 * 10 * 0.001, 10) == 14.7 and sm.grid_time(None) is None


def test_complete_adds_fields_in_their_place():
    partial = {
        "scenario": "multi",
        "seed": 0,
        "run": "r",
        "version": "0",
        "sim_time": 2.0,
        "incomplete": True,
        "interrupted": True,
        "messages": {},
    }
    doc = sm.complete(partial, log_error="disk full", agents_lost=[], incomplete=True)
    assert list(doc) == [*partial, "log_error", "agents_lost"]
    lost = sm.Lost(
        agent=1, how="SIGKILL", at_sim_time=None, at_wall_time=1.5, restarts=0, finished=False
    )
    full = sm.as_dict(
        sm.Summary(
            scenario="single",
            seed=1,
            version="0",
            bus="zenoh",
            run="r",
            sim_time=None,
            reason="abandoned",
            abandoned="why",
            digest=None,
            agents_reporting=[],
            incomplete=True,
            messages={},
            messages_total={"received": 0, "missed": 0, "rejected": 0},
            wall_time=0.5,
        )
    )
    done = sm.complete(full, agents_lost=[lost], restart_events=[], incomplete=False)
    assert list(done) == [*full, "agents_lost", "restart_events"]
    assert done["incomplete"] is False and done["agents_lost"][0]["how"] == "SIGKILL"


def test_the_launchers_fields_are_declared_and_on_the_grid():
    from soundseek.runtime.orchestration.supervision import Crashes, Loss, RestartPolicy

    crashes = Crashes(RestartPolicy("on-failure"), started=100.0)
    crashes.last[2] = Loss(2, "SIGKILL", noticed=103.25, sim=113 * 10 * 0.001)
    crashes.restarts[2] = 1
    crashes.events.append(
        {
            "agent": 2,
            "restart": 1,
            "after": "SIGKILL",
            "wall_time": 4.5,
            "sim_time": 1.1300000000000001,
            "rejoined_at_sim_time": None,
        }
    )
    done = sm.complete(
        {"scenario": "multi", "seed": 0, "run": "r", "version": "0", "sim_time": 1.2}
        | {"incomplete": False, "interrupted": True, "messages": {}},
        **crashes.fields({"agents_reporting": [0, 1, 3], "incomplete": False}),
    )
    assert done["agents_lost"] == [
        {
            "agent": 2,
            "how": "SIGKILL",
            "at_sim_time": NOISY,
            "at_wall_time": 3.25,
            "restarts": 1,
            "finished": False,
        }
    ]
    assert done["restart_events"][0]["sim_time"] == NOISY and done["incomplete"] is True
    assert done["restart_policy"] == {"restart": "on-failure", "delay": 1.0, "max_restarts": 3}
    msgspec.convert(done, sm.Partial)

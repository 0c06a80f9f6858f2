"""The scenario, faults and plan files as declared msgspec Structs (issue 25, item 1).

The committed JSON Schemas are the declarations' own, every shipped file validates against its
schema, and today's loaders agree with the old hand-written ones (``tests/old_loaders``, frozen
verbatim) on every shipped file and on a few thousand seeded mutations of them: the same
accept/reject, the same values when accepted, except for the differences listed in
:data:`DIFFERENCES` (inputs the old loaders let through although no run could use them).
"""

import json
import math
import random
import re
import shutil
import subprocess
from pathlib import Path

import jsonschema
import pytest
from old_loaders import faults as old_faults
from old_loaders import plan as old_plan
from old_loaders import scenario as old_scenario

from soundseek.app import schemas
from soundseek.core import faults, params
from soundseek.core.declared import toml_loads
from soundseek.runtime.orchestration import plan

ROOT = Path(__file__).resolve().parent.parent
N_AGENTS, DURATION = 4, 250.0  # the faults files are checked against these


def _shipped() -> dict:
    """kind -> the repository's files of that kind (scenario, faults, plan)."""
    names = subprocess.run(
        ["git", "ls-files", "*.toml", "*.json"], cwd=ROOT, capture_output=True, text=True
    ).stdout.split()
    kinds: dict = {"scenario": [], "faults": [], "plan": []}
    for name in names:
        parts = Path(name).parts
        for kind, folder in (("scenario", "scenarios"), ("faults", "faults"), ("plan", "plans")):
            if folder in parts:
                kinds[kind].append(ROOT / name)
    return kinds


SHIPPED = _shipped()


def test_every_kind_has_shipped_files():
    assert all(SHIPPED.values()), SHIPPED


# ---------------------------------------------------------------- the schemas
def test_the_committed_schemas_are_the_declarations():
    assert schemas.main(["--check"]) == 0, "python -m soundseek.app.schemas"
    for kind in schemas.KINDS:
        committed = json.loads((ROOT / "docs" / "schemas" / f"{kind}.schema.json").read_text())
        assert committed == json.loads(json.dumps(schemas.schema(kind)))


@pytest.mark.parametrize("kind", sorted(SHIPPED))
def test_every_shipped_file_validates_against_its_schema(kind):
    validator = jsonschema.Draft202012Validator(schemas.schema(kind))
    for path in SHIPPED[kind]:
        text = path.read_text()
        doc = json.loads(text) if path.suffix == ".json" else toml_loads(text)
        errors = [e.message for e in validator.iter_errors(doc)]
        assert not errors, (path, errors)


def test_the_schemas_refuse_what_the_loaders_refuse():
    validator = jsonschema.Draft202012Validator(schemas.schema("faults"))
    assert not validator.is_valid({"link": [{"loss": 1.5}]})
    assert not validator.is_valid({"link": [{"los": 0.5}]})
    validator = jsonschema.Draft202012Validator(schemas.schema("scenario"))
    assert not validator.is_valid({"multi": {"n_targets": 0}})
    assert validator.is_valid({"multi": {"n_targets": 3}})


# ---------------------------------------------------------------- old and new loaders
def _toml(value) -> str:
    """A small TOML writer (inline tables), enough for the mutated documents."""

    def key(k):
        return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)

    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float):
            return (
                ("nan" if math.isnan(v) else "inf" if v > 0 else "-inf")
                if not math.isfinite(v)
                else repr(v)
            )
        if isinstance(v, (int, str)):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return "{" + ", ".join(f"{key(k)} = {val(x)}" for k, x in v.items()) + "}"

    return "".join(f"{key(k)} = {val(v)}\n" for k, v in value.items())


def _leaves(doc, path=()):
    """Every (path, value) of a document, tables and lists included."""
    yield path, doc
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from _leaves(v, path + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from _leaves(v, path + (i,))


def _set(doc, path, value):
    for p in path[:-1]:
        doc = doc[p]
    if value is _DELETE:
        del doc[path[-1]]
    else:
        doc[path[-1]] = value


_DELETE = object()
_SWAPS = [-1, 0, 1, 2, 3, -0.5, 0.5, 1.0, 1e300, 2**40, math.inf, -math.inf, math.nan]
_SWAPS += ["x", "", "0-3", True, False, [], [0], [0, 2], [[0, 1], [2, 3]], {}, {"a": 1}]


def _mutations(doc, rng, n):
    """``n`` seeded mutations of ``doc``: (description, document)."""
    leaves = [(p, v) for p, v in _leaves(doc) if p]
    tables = [p for p, v in _leaves(doc) if isinstance(v, dict)]
    out = []
    while len(out) < n:
        new = json.loads(json.dumps(doc))
        op = rng.random()
        if op < 0.15:
            path, _ = rng.choice(leaves)
            if isinstance(path[-1], int):
                continue
            _set(new, path, _DELETE)
            what = ("delete", path, None)
        elif op < 0.25:
            path = rng.choice(tables) + (rng.choice(["bogus", "los", "Seed"]),)
            _set(new, path, 1)
            what = ("add", path, 1)
        else:
            path, old = rng.choice(leaves)
            if isinstance(old, (int, float)) and not isinstance(old, bool) and rng.random() < 0.4:
                value = old * rng.choice([-1, 0, 1e6, 1e-6, 2, 0.5])
                value = int(value) if isinstance(old, int) and rng.random() < 0.5 else value
            elif isinstance(old, (int, float)) and not isinstance(old, bool) and rng.random() < 0.2:
                value = str(old)
            else:
                value = rng.choice(_SWAPS)
            _set(new, path, value)
            what = ("set", path, value)
        out.append((what, new))
    return out


def _outcome(load):
    try:
        return True, load()
    except (ValueError, SystemExit) as exc:  # SystemExit: the old CLI loader's refusal
        return False, str(exc)


def _scenario_pair(path):
    def old():
        return old_scenario.OldScenario.from_dict(old_scenario._load_scenario_file(str(path)))

    return _outcome(old), _outcome(lambda: params.load_scenario(path))


def _faults_pair(path):
    return (
        _outcome(lambda: old_faults.load_faults(path, N_AGENTS, DURATION)),
        _outcome(lambda: faults.load_faults(path, N_AGENTS, DURATION)),
    )


def _plan_pair(path):
    return _outcome(lambda: old_plan.load_plan(path)), _outcome(lambda: plan.load_plan(path))


PAIRS = {"scenario": _scenario_pair, "faults": _faults_pair, "plan": _plan_pair}


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _in(path, *names) -> bool:
    return any(path[: len(n)] == n for n in names)


#: what the old loaders accepted and today's refuse, each with the reason (the test fails on any
#: other difference): (name, test of (kind, (op, key path, value)) -> bool)
DIFFERENCES = [
    (
        "a position (single.target, single.starts[i], multi.targets[i]) that is not [x, y] in "
        "finite numbers: the old loader counted its entries only, and the run then failed",
        lambda kind, w: _in(
            w[1][1:] if kind == "plan" else w[1],
            ("single", "target"),
            ("single", "starts"),
            ("multi", "targets"),
        ),
    ),
    (
        "single.leaders with a float (2.0) or of another length: sorted() == [0, 2] let 2.0 through",
        lambda kind, w: "leaders" in w[1],
    ),
    (
        "a plan's faults, out, logs or log that is not a string: the old loader wrote any value "
        "with str() (faults = 5 named the file '5', log = true the level 'True')",
        lambda kind, w: kind == "plan" and w[1][:1] in (("faults",), ("out",), ("logs",), ("log",)),
    ),
    (
        "a plan's agents with lists inside the list ([[0, 1], 2]): the old parse_ids flattened them",
        lambda kind, w: kind == "plan" and "agents" in w[1] and isinstance(w[2], list),
    ),
]


def _explained(kind, what):
    return [name for name, test in DIFFERENCES if test(kind, what)]


def _seeds(tmp_path) -> dict:
    """kind -> [(the shipped file, its document)], and a layout for the plans' relative files."""
    for folder in ("scenarios", "faults", "plans"):
        (tmp_path / folder).mkdir()
        for p in (ROOT / "deploy" / folder).glob("*.toml"):
            shutil.copy(p, tmp_path / folder / p.name)
    out = {}
    for kind, paths in SHIPPED.items():
        out[kind] = [(p, toml_loads(p.read_text())) for p in paths if p.suffix == ".toml"]
    rich = dict(out["plan"][0][1], faults="../faults/bursty-partition-kill.toml")
    out["plan"].append((ROOT / "deploy" / "plans" / "with-faults.toml", rich))
    return out


def test_each_listed_difference_is_real(tmp_path):
    """One input per entry of DIFFERENCES that the old loaders accepted and today's refuse."""
    single = {"kind": "single", "single": {"target": ["a", "b"]}}
    assert old_scenario.OldScenario.from_dict(single).single.target == ("a", "b")
    with pytest.raises(ValueError, match=r"^single.target\[0\] must be a finite number"):
        params.Scenario.from_dict(single)
    leaders = {"single": {"leaders": [0, 2.0]}}
    assert old_scenario.OldScenario.from_dict(leaders).single.leaders == (0, 2.0)
    with pytest.raises(ValueError, match=r"^single.leaders\[1\] must be an integer"):
        params.Scenario.from_dict(leaders)
    shutil.copytree(ROOT / "deploy" / "scenarios", tmp_path / "scenarios")
    (tmp_path / "plans").mkdir()
    local = (ROOT / "deploy" / "plans" / "local.toml").read_text()
    for extra, message in (
        ("log = true\n", "log must be a string, got True"),
        ("", "hosts.here.agents[0] must be an integer or a string, got [0, 1]"),
    ):
        text = extra + local.replace(
            'agents = "0-3"', "agents = [[0, 1], 2, 3]" if not extra else 'agents = "0-3"'
        )
        path = tmp_path / "plans" / "p.toml"
        path.write_text(text)
        old_plan.load_plan(path)
        with pytest.raises(plan.PlanError, match=re.escape(message)):
            plan.load_plan(path)


def test_the_old_and_new_loaders_agree_on_the_shipped_files():
    for kind, paths in SHIPPED.items():
        for path in paths:
            (old_ok, old), (new_ok, new) = PAIRS[kind](path)
            assert old_ok and new_ok, (path, old, new)
            assert old == new, path


@pytest.mark.slow
def test_the_old_and_new_loaders_agree_on_mutated_files(tmp_path):
    rng = random.Random(25)
    counts = {"files": 0, "accepted": 0, "refused": 0, "differences": {}}
    unexplained = []
    for kind, seeds in _seeds(tmp_path).items():
        for source, doc in seeds:
            for i, (what, mutated) in enumerate(_mutations(doc, rng, 1200 // len(seeds))):
                folder = {"scenario": "scenarios", "faults": "faults", "plan": "plans"}[kind]
                path = tmp_path / folder / f"m{i}-{source.name}"
                path.write_text(_toml(mutated))
                (old_ok, old), (new_ok, new) = PAIRS[kind](path)
                counts["files"] += 1
                counts["accepted" if new_ok else "refused"] += 1
                if old_ok == new_ok:
                    if old_ok:
                        assert old == new, (kind, what)
                    else:
                        assert "\n" not in new and new, (kind, what, new)
                    continue
                names = _explained(kind, what) if old_ok else []
                if not names:
                    unexplained.append((kind, what, old, new))
                for name in names:
                    counts["differences"][name] = counts["differences"].get(name, 0) + 1
    print(json.dumps(counts, indent=1))
    assert not unexplained, unexplained[:10]
    assert counts["files"] >= 3000 and counts["accepted"] >= 300 and counts["refused"] >= 1000

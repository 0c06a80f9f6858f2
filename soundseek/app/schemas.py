"""``python -m soundseek.app.schemas [--check]``: the JSON Schema of each input file, written
from its declaration into ``docs/schemas/{scenario,faults,plan}.schema.json``.

Editors validate TOML against them (e.g. VS Code's Even Better TOML with a ``#:schema`` line);
``--check`` says whether the committed files are current (exit 1 when not).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import msgspec

from soundseek.core.faults import FaultsFile
from soundseek.core.params import ScenarioFile
from soundseek.runtime.orchestration.plan import PlanFile

#: each file kind and the Struct that declares it
KINDS = {"scenario": ScenarioFile, "faults": FaultsFile, "plan": PlanFile}
DEFAULT_DIR = Path(__file__).resolve().parents[2] / "docs" / "schemas"


_BOUNDS = ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum")


def _numbers_as_floats(node):
    """A number's bounds written as floats: ``Annotated[float, Meta(ge=0)]`` and ``Meta(ge=0.0)``
    are equal, so Python's typing cache hands out whichever was made first in the process, and
    the schema would depend on what was imported before."""
    if isinstance(node, dict):
        out = {k: _numbers_as_floats(v) for k, v in node.items()}
        if out.get("type") == "number":
            for k in _BOUNDS:
                if k in out:
                    out[k] = float(out[k])
        return out
    if isinstance(node, list):
        return [_numbers_as_floats(v) for v in node]
    return node


def schema(kind: str) -> dict:
    """The JSON Schema (draft 2020-12) of the file kind ``kind``."""
    return {"$schema": "https://json-schema.org/draft/2020-12/schema"} | _numbers_as_floats(
        msgspec.json.schema(KINDS[kind])
    )


def text(kind: str) -> str:
    return json.dumps(schema(kind), indent=1, sort_keys=True) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m soundseek.app.schemas", description=__doc__)
    p.add_argument("--out", type=Path, default=DEFAULT_DIR, help="directory (docs/schemas)")
    p.add_argument("--check", action="store_true", help="compare, do not write")
    args = p.parse_args(argv)
    stale = []
    for kind in KINDS:
        path = args.out / f"{kind}.schema.json"
        if args.check:
            if not path.is_file() or path.read_text() != text(kind):
                stale.append(str(path))
        else:
            args.out.mkdir(parents=True, exist_ok=True)
            path.write_text(text(kind))
    if stale:
        print(f"stale: {', '.join(stale)} (python -m soundseek.app.schemas)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

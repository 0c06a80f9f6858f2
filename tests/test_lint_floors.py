"""CI's lint at the lowest versions the ``test`` extra allows.

``pip install '.[test]'`` keeps a tool that is already installed when its version meets the
floor, so a machine with an old import-linter or ruff runs CI's lint with that version. The
floors used to be import-linter 2.1 and ruff 0.6: import-linter before 2.6 has no
``acyclic_siblings`` contract (lint-imports stopped with status 1 and the bare word
"acyclic_siblings"); ruff 0.6 rejects the config's UP045 and 0.9 to 0.12 report UP038. This test
reads the floors from pyproject.toml, installs exactly those versions into a fresh virtual
environment and runs the three lint commands of ``.ci/run`` on this checkout.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parent.parent


def floors() -> dict:
    """{distribution: lowest allowed version} for the lint tools of the ``test`` extra."""
    extra = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    found = {}
    for req in extra["test"]:
        m = re.fullmatch(r"(import-linter|ruff)>=([0-9.]+)(,<[0-9.]+)?", req)
        if m:
            found[m.group(1)] = m.group(2)
    return found


def test_both_lint_tools_have_a_floor():
    assert set(floors()) == {"import-linter", "ruff"}


@pytest.mark.slow
def test_ci_lint_passes_at_the_declared_floors(tmp_path):
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    pins = [f"{name}=={version}" for name, version in floors().items()]
    pip = subprocess.run(
        [venv / "bin" / "python", "-m", "pip", "install", "-q", *pins],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert pip.returncode == 0, f"pip install {' '.join(pins)}: {pip.stderr[-2000:]}"

    def tool(*cmd):
        r = subprocess.run(
            [venv / "bin" / cmd[0], *cmd[1:]],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert r.returncode == 0, f"{' '.join(cmd)} at {pins}: {r.stdout[-2000:]}{r.stderr[-2000:]}"
        return r.stdout

    declared = len(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
    )
    assert f"Contracts: {declared} kept, 0 broken." in tool("lint-imports", "--no-cache")
    tool("ruff", "check", "--no-cache", ".")
    tool("ruff", "format", "--no-cache", "--check", ".")

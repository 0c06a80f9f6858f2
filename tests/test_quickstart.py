"""The README's first quick-start line, exactly as written, in a fresh virtual environment.

The test copies this checkout's tracked files to a scratch directory (so the build leaves
nothing in the checkout), makes a virtual environment there and runs the README's line through
the shell with that environment first on PATH, with ``--duration 20`` appended (the README's
``--duration SECONDS``: the default 1000 s take minutes). It checks what the README says the
line does: the console script of the installed package (not this checkout's source) runs the
multi scenario over Zenoh and prints the sources located, the digest and the paths of
``summary.json`` and ``run.mcap``; the digest is the in-memory run's.

The environment sees the machine's site packages (``--system-site-packages``), so the
dependencies already installed are not downloaded again; the package itself is installed into
the environment and imported from there (checked).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from soundseek.core.params import Scenario
from soundseek.runtime.engines.memory import run_memory

ROOT = Path(__file__).resolve().parent.parent
SHORT = "--duration 20"


def readme_quick_start() -> list:
    """The lines of the first code block under the README's "Quick start" heading."""
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quick start", 1)[1]
    block = re.search(r"```\n(.*?)```", section, re.S).group(1)
    return [line for line in block.splitlines() if line.strip()]


def test_the_first_line_is_the_documented_one():
    # the slow test below runs this line; if the README changes it, this says so at once
    first = readme_quick_start()[0]
    assert first.startswith("pip install . && soundseek run ")
    assert "--out runs/quickstart" in first
    assert "--duration" not in first  # the test appends its own


def _copy_checkout(dest: Path) -> None:
    files = subprocess.run(
        ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True
    ).stdout.split(b"\0")
    for name in filter(None, files):
        src = ROOT / os.fsdecode(name)
        if src.is_file():
            target = dest / os.fsdecode(name)
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, target)


@pytest.mark.slow
def test_the_readme_quick_start_line_as_written(tmp_path):
    tree = tmp_path / "checkout"
    _copy_checkout(tree)
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["VIRTUAL_ENV"] = str(venv)
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    line = f"{readme_quick_start()[0]} {SHORT}"
    r = subprocess.run(
        ["bash", "-c", line],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
        timeout=1800,
        check=False,
    )
    assert r.returncode == 0, (line, r.stdout[-3000:], r.stderr[-3000:])

    # the console script and the package are the environment's, not this checkout's
    where = subprocess.run(
        [
            "bash",
            "-c",
            "command -v soundseek; python -c 'import soundseek; print(soundseek.__file__)'",
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    assert where[0] == str(venv / "bin" / "soundseek")
    assert Path(where[1]).is_relative_to(venv), where

    out = tree / "runs" / "quickstart"
    summary = json.loads((out / "summary.json").read_text())
    assert (out / "run.mcap").stat().st_size > 0
    assert summary["scenario"] == "multi" and summary["sim_time"] == pytest.approx(20.0)
    assert summary["messages_total"]["missed"] == 0
    # what the README says it prints
    assert f"digest {summary['digest']}" in r.stdout
    assert str(Path("runs/quickstart/summary.json")) in r.stdout
    assert "run.mcap" in r.stdout and "located" in r.stdout
    # the same run in one process: the same digest
    assert summary["digest"] == run_memory(Scenario().replace(multi__duration=20.0))["digest"]

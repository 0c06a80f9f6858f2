"""Start-up (issue 14.5, 14.6): the kernels are compiled once for every process of a run, and the
run says so while it compiles; the node processes a run starts import the installed soundseek,
never a ``soundseek`` directory in the working directory."""

import json
import os
import shutil
import subprocess
import sys

import pytest
from support import run_soundseek as _cli  # (helper module beside this file)

from soundseek.core import params
from soundseek.runtime import compiled


def test_a_cold_stamp_compiles_once_and_says_so(tmp_path, monkeypatch):
    """(The numba cache of this test process stays where it is; only the stamp moves.)"""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    s = params.paper_multi()
    assert not compiled.is_warm("multi")
    said = []
    took = compiled.ensure_compiled(s, said.append)
    assert took is not None and took >= 0
    assert said[0].startswith("compiling the multi-source kernels (first use of this install;")
    assert said[-1].startswith("compiled in ")
    assert compiled.is_warm("multi") and not compiled.is_warm("single")
    said.clear()
    assert compiled.ensure_compiled(s, said.append) is None and said == []


def test_a_stamp_of_other_sources_is_cold(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    stamp = tmp_path / "soundseek-kernels-single.json"
    stamp.write_text(json.dumps({"fingerprint": compiled.fingerprint("multi")}))
    assert not compiled.is_warm("single")
    stamp.write_text(json.dumps({"fingerprint": compiled.fingerprint("single")}))
    assert compiled.is_warm("single")
    stamp.write_text("not json")
    assert not compiled.is_warm("single")


def _decoy(cwd):
    """A ``soundseek`` package in ``cwd`` that fails loudly whatever imports it."""
    pkg = cwd / "soundseek"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("raise SystemExit('the decoy soundseek of the cwd ran')\n")
    (pkg / "__main__.py").write_text("raise SystemExit('the decoy soundseek of the cwd ran')\n")


def test_a_child_command_ignores_a_soundseek_in_the_working_directory(tmp_path):
    _decoy(tmp_path)
    plain = _cli("--version", cwd=tmp_path, timeout=60)
    assert "decoy" in plain.stderr  # what `python -m` does from there
    r = subprocess.run(
        [*compiled.child_command(), "--version"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("soundseek ")


@pytest.mark.skipif(shutil.which("soundseek") is None, reason="the console script is not installed")
def test_run_from_a_checkout_directory_runs_the_installed_package(tmp_path):
    """``soundseek run --bus zenoh`` launched where a ``soundseek`` directory is: every node
    process still runs (the decoy would exit at import)."""
    _decoy(tmp_path)
    out = tmp_path / "out"
    r = subprocess.run(
        [shutil.which("soundseek"), "run", "--bus", "zenoh", "--agents", "2", "--duration", "0.5"]
        + ["--out", str(out)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        env=dict(os.environ),
    )
    assert r.returncode == 0, r.stderr + "".join(
        p.read_text() for p in (out / "logs").glob("*.log")
    )
    for log in (out / "logs").glob("*.log"):
        assert "decoy" not in log.read_text()
    assert (out / "summary.json").is_file()


def test_a_node_process_runs_its_kernels_without_importing_scipy_or_cffi():
    """numba's optional probes of scipy.linalg (BLAS) and cffi are skipped (soundseek.core.jit):
    a whole in-memory warm-up runs without either in the process, and both still import after."""
    code = (
        "import sys\n"
        "from soundseek.core import params\n"
        "from soundseek.runtime.engine import warm_up\n"
        "warm_up(params.paper_multi())\n"
        "print(sorted(m for m in ('scipy.linalg', 'cffi') if m in sys.modules))\n"
        "import scipy.linalg, cffi\n"
        "print('imported')\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "SOUNDSEEK_NO_JIT"}
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=600, env=env
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["[]", "imported"], r.stdout

"""Start-up (issue 14.5, 14.6): the kernels are compiled once for every process of a run, and the
run says so while it compiles; the node processes a run starts import the installed soundseek,
never a ``soundseek`` directory in the working directory."""

import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numba
import pytest
from support import run_soundseek as _cli  # (helper module beside this file)

from soundseek.runtime.processes import kernel_cache


@pytest.mark.slow
def test_a_cold_cache_compiles_once_and_says_so(tmp_path):
    """A process with an empty numba cache (``NUMBA_CACHE_DIR``, read when numba is imported, so
    a fresh interpreter): the kernels are compiled into it, the stamp says so, and a second call
    finds the cache warm and says nothing."""
    code = (
        "import json\n"
        "from soundseek.core import params\n"
        "from soundseek.runtime.processes import kernel_cache\n"
        "s = params.paper_multi()\n"
        "cold = not kernel_cache.is_warm('multi')\n"
        "first, second = [], []\n"
        "took = kernel_cache.ensure_compiled(s, first.append)\n"
        "again = kernel_cache.ensure_compiled(s, second.append)\n"
        "warm = [kernel_cache.is_warm(k) for k in ('multi', 'single')]\n"
        "print(json.dumps([cold, took, first, again, second, warm]))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "SOUNDSEEK_NO_JIT"}
    env["NUMBA_CACHE_DIR"] = str(tmp_path)
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=900, env=env
    )
    assert r.returncode == 0, r.stderr
    cold, took, first, again, second, warm = json.loads(r.stdout)
    assert cold and warm == [True, False]
    assert first[0].startswith("compiling the multi-source kernels (first use of this install;")
    assert first[-1] == f"compiled in {took:.0f} s"
    # what it compiled is in the empty cache now: numba's index and code files of the kernels
    assert len(list(tmp_path.rglob("*.nbi"))) >= 5 and list(tmp_path.rglob("*.nbc"))
    assert json.loads((tmp_path / "soundseek-kernels-multi.json").read_text())["seconds"] == took
    assert again is None and second == []


def test_a_stamp_of_other_sources_is_cold(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    stamp = tmp_path / "soundseek-kernels-single.json"
    stamp.write_text(json.dumps({"fingerprint": kernel_cache.fingerprint("multi")}))
    assert not kernel_cache.is_warm("single")
    stamp.write_text(json.dumps({"fingerprint": kernel_cache.fingerprint("single")}))
    assert kernel_cache.is_warm("single")
    stamp.write_text("not json")
    assert not kernel_cache.is_warm("single")


#: an index as numba writes it (its version, then the pickled source stamp and overloads) whose
#: overloads name a type of a module that is gone: what a cache of the layout before the
#: relayout holds (``soundseek.runtime.batch.World``)
GONE = pickle.dumps(numba.__version__) + b"csoundseek.runtime.batch\nWorld\n."


def _index_dir(cache, module: str) -> tuple:
    import importlib.util

    from numba.core.caching import _CacheLocator

    source = Path(importlib.util.find_spec(module).origin)
    return cache / _CacheLocator.get_suitable_cache_subpath(str(source)), source.stem


def test_an_index_naming_a_gone_module_is_dropped_and_a_readable_one_kept(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    d, stem = _index_dir(tmp_path, "soundseek.model.exploration")
    d.mkdir(parents=True)
    gone, kept = d / f"{stem}.explorer_step-1.py311.nbi", d / f"{stem}.other-2.py311.nbi"
    gone.write_bytes(GONE)
    kept.write_bytes(pickle.dumps(numba.__version__) + pickle.dumps(((0.0, 1), {})))
    assert gone in kernel_cache.drop_unreadable_indexes()
    assert not gone.exists() and kept.exists()


def test_a_moved_module_is_a_cold_cache(tmp_path, monkeypatch):
    """The stamp records the packages' module names: numba's indexes name the modules of the
    types they were compiled for, so a module that moved makes the cache cold (and the cold
    path drops the indexes that name it)."""
    import importlib.util

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    (tmp_path / "soundseek-kernels-multi.json").write_text(
        json.dumps({"fingerprint": kernel_cache.fingerprint("multi")})
    )
    assert kernel_cache.is_warm("multi")
    root = Path(importlib.util.find_spec("ground_station").origin).parent
    moved = root / "zz_moved_for_a_test.py"
    moved.write_text("")
    try:
        assert not kernel_cache.is_warm("multi")
    finally:
        moved.unlink()
    assert kernel_cache.is_warm("multi")


@pytest.mark.slow
def test_a_cache_of_another_layout_recompiles_instead_of_failing(tmp_path):
    """A warm cache whose indexes of the explorer's kernels name a module that is gone (as after an
    upgrade over an install of the old layout), the stamp cold: a fresh process compiles again
    and runs (numba alone fails with ModuleNotFoundError while loading the index)."""
    env = {k: v for k, v in os.environ.items() if k != "SOUNDSEEK_NO_JIT"}
    env["NUMBA_CACHE_DIR"] = str(tmp_path)
    code = (
        "from soundseek.core import params\n"
        "from soundseek.runtime.processes import kernel_cache\n"
        "from soundseek.runtime.engines.memory import run_memory\n"
        "s = params.paper_multi().replace(multi__duration=3.0)\n"
        "kernel_cache.ensure_compiled(s, print)\n"
        "print(run_memory(s)['digest'])\n"
    )
    first = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert first.returncode == 0, first.stderr
    d, stem = _index_dir(tmp_path, "soundseek.model.exploration")
    indexes = sorted(d.glob(f"{stem}.*.nbi"))  # the explorer's kernels, every one of them
    assert indexes, sorted(tmp_path.rglob("*.nbi"))
    for index in indexes:
        index.write_bytes(GONE)
    (tmp_path / "soundseek-kernels-multi.json").unlink()
    again = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert again.returncode == 0, again.stderr
    assert again.stdout.splitlines()[-1] == first.stdout.splitlines()[-1]  # the same digest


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
        [*kernel_cache.child_command(), "--version"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("soundseek ")


@pytest.mark.slow
def test_run_from_a_checkout_directory_runs_the_installed_package(tmp_path):
    """``soundseek run --bus zenoh`` launched where a ``soundseek`` directory is, by the console
    script of the environment running these tests: every node process still runs (the decoy
    would exit at import)."""
    script = Path(sys.executable).parent / "soundseek"
    assert script.is_file(), f"the console script of this environment is missing: {script}"
    _decoy(tmp_path)
    out = tmp_path / "out"
    r = subprocess.run(
        [str(script), "run", "--bus", "zenoh", "--agents", "2", "--duration", "0.5"]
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
        "from soundseek.runtime.engines.memory import warm_up\n"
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


def test_the_kernel_modules_are_every_module_that_defines_a_kernel():
    """The stamp hashes these modules' sources and the refresh drops their indexes: a module
    with a kernel left out would keep its machine code through an edit."""
    import importlib.util
    import re

    found = set()
    for package in kernel_cache.PACKAGES:
        root = Path(importlib.util.find_spec(package).origin).parent
        for path in root.rglob("*.py"):
            if re.search(r"^@kernel\b", path.read_text(), re.M):
                rel = path.relative_to(root.parent).with_suffix("")
                found.add(".".join(rel.parts))
    assert found == set(kernel_cache.KERNEL_MODULES)


def test_changed_kernel_sources_drop_every_index_and_stamp(tmp_path, monkeypatch):
    """numba checks a cached kernel against its own file only: the batch engine's loop, whose
    file did not change, would keep the machine code of callees that did. A change of any
    kernel module's source drops every index (each kernel compiles again) and every kind's
    stamp; unchanged sources drop nothing."""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    d, stem = _index_dir(tmp_path, "soundseek.runtime.engines.batch")
    d.mkdir(parents=True)
    index = d / f"{stem}._multi_loop-231.py311.nbi"
    stamp = tmp_path / "soundseek-kernels-multi.json"
    note = tmp_path / "soundseek-kernels-sources.json"

    def cache_of_other_sources():
        index.write_bytes(b"an index")
        stamp.write_text(json.dumps({"fingerprint": kernel_cache.fingerprint("multi")}))

    cache_of_other_sources()  # no note yet: of unknown sources
    assert kernel_cache.drop_stale_kernels() == [index]
    assert not index.exists() and not stamp.exists() and note.exists()

    cache_of_other_sources()  # compiled from the sources noted: kept
    assert kernel_cache.drop_stale_kernels() == []
    assert index.exists() and kernel_cache.is_warm("multi")

    note.write_text(json.dumps({"fingerprint": "of the sources before an edit"}))
    assert kernel_cache.drop_stale_kernels() == [index]
    assert not index.exists() and not kernel_cache.is_warm("multi")
    assert json.loads(note.read_text()) == {"fingerprint": kernel_cache.sources_fingerprint()}

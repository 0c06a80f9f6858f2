"""Compile the kernels once, for every process of a run, and say so while it happens.

numba caches each compiled kernel on disk (``NUMBA_CACHE_DIR``, else ``__pycache__`` beside the
source). A fresh install has an empty cache: the first run compiles, which takes seconds on idle
cores and minutes on a loaded machine (benchmarks/HISTORY.md#kernel-compilation-cold). Left to
themselves, the processes of ``soundseek run --bus zenoh`` would each compile the same kernels at
the same time: five times the work on the same cores.

Now the launcher calls :func:`ensure_compiled` before it starts any node: if this install's
cache is not known to be warm for the scenario's kind, it says that it is compiling and how long
that usually takes, compiles in its own process (a short in-memory run, which calls every kernel
a node of that kind calls), and writes a stamp; the nodes then load the kernels from the cache.
A hand-started node does the same before its warm-up, under a file lock, so that nodes started
together on one host compile once. The stamp records what the cache was compiled from (the
kernel modules' sources, the packages' module names, numba's and Python's versions): a change
of any of them, or another cache directory, is a cold cache again.

numba checks a cached kernel against its own source file only, not against the kernels it calls:
after an edit of ``exploration.py`` the batch engine's loop (``batch.py``, unchanged) would load
its old machine code, with the old callees compiled in. So a cold cache first drops every kernel
index when the kernel modules' sources changed since the cache was last refreshed
(:func:`drop_stale_kernels`, also called before a sweep or a table), and otherwise the indexes
that no longer unpickle (one of another layout names a module that is gone, and numba fails on
it instead of compiling again).
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import importlib.util
import json
import os
import pickle
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

#: the modules that define kernels (``soundseek.core.jit.kernel``; a test keeps it complete)
KERNEL_MODULES = (
    "soundseek.core.content",
    "soundseek.model.acoustics",
    "soundseek.model.audio",
    "soundseek.model.audio_listening",
    "soundseek.model.control",
    "soundseek.model.dynamics",
    "soundseek.model.estimation",
    "soundseek.model.exploration",
    "soundseek.model.formation",
    "soundseek.model.measurement",
    "soundseek.model.metrics",
    "soundseek.runtime.engines.batch",
    "world.node",
)

#: what a cold compile of one scenario kind takes on the 2-core machine of benchmarks/README.md
#: (``bench_startup.py``; the numbers: benchmarks/HISTORY.md#kernel-compilation-cold); said to
#: the user while it compiles
USUAL = "about 10 to 20 s on 2 idle cores, minutes on a busy machine"


def cache_dir() -> Path:
    """Where the stamp goes: numba's cache directory when it is set, else the package's
    ``__pycache__`` (numba's default is beside each source file)."""
    env = os.environ.get("NUMBA_CACHE_DIR")
    if env:
        return Path(env)
    return Path(importlib.util.find_spec("soundseek").origin).parent / "__pycache__"


#: the packages whose layout the stamp records: numba's index of a kernel pickles the argument
#: types it was compiled for, and a type names the module that defines it
PACKAGES = ("soundseek", "world", "agent", "ground_station")


def fingerprint(kind: str) -> str:
    """What a warm cache for ``kind`` was compiled from, as one hash: the kernel modules'
    sources, the packages' module names (a moved module is a cold cache: an index may name it),
    numba's and Python's versions."""
    h = hashlib.sha256(kind.encode() + b"\0" + sources_fingerprint().encode())
    return h.hexdigest()


def sources_fingerprint() -> str:
    """The part of :func:`fingerprint` that every kind shares: what the kernels are compiled
    from, whatever the scenario."""
    h = hashlib.sha256()
    for part in (sys.version, platform.machine(), importlib.metadata.version("numba")):
        h.update(part.encode() + b"\0")
    for name in KERNEL_MODULES:
        spec = importlib.util.find_spec(name)
        h.update(name.encode() + b"\0" + Path(spec.origin).read_bytes() + b"\0")
    for package in PACKAGES:
        root = Path(importlib.util.find_spec(package).origin).parent
        for path in sorted(root.rglob("*.py")):
            h.update(path.relative_to(root.parent).as_posix().encode() + b"\0")
    return h.hexdigest()


def _index_files(in_use_only: bool = False) -> list:
    """numba's index files of the kernel modules: beside each source (``__pycache__``) and under
    ``NUMBA_CACHE_DIR`` when it is set (numba's own subpath for the source's directory); with
    ``in_use_only`` just those of the cache numba uses now (the second when it is set)."""
    from numba.core.caching import _CacheLocator

    env = os.environ.get("NUMBA_CACHE_DIR")
    found = []
    for name in KERNEL_MODULES:
        source = Path(importlib.util.find_spec(name).origin)
        dirs = [] if env and in_use_only else [source.parent / "__pycache__"]
        if env:
            dirs.append(Path(env) / _CacheLocator.get_suitable_cache_subpath(str(source)))
        for d in dirs:
            found += sorted(d.glob(f"{source.stem}.*.nbi"))
    return found


def drop_unreadable_indexes() -> list:
    """Remove every kernel index that does not unpickle; the paths removed. An index written
    by another layout of soundseek can name a module that is gone, and numba then fails while
    loading it (ModuleNotFoundError) instead of compiling again; without it, numba compiles."""
    dropped = []
    for path in _index_files():
        try:
            with open(path, "rb") as f:
                pickle.load(f)  # numba's version
                pickle.loads(f.read())  # (source stamp, overloads)
        except (ImportError, AttributeError, EOFError, ValueError, TypeError, pickle.PickleError):
            try:
                path.unlink()
                dropped.append(path)
            except OSError:
                pass
        except OSError:
            pass
    return dropped


def drop_stale_kernels() -> list:
    """If the kernel modules' sources (or the layout, numba, Python) differ from those of the
    cache's last refresh, drop every kernel index and every kind's stamp, so that each kernel
    compiles again with its callees as they are now, and note the new sources; the indexes
    dropped. A cache refreshed for these sources is left alone (the usual case: one hash of a
    dozen files)."""
    now = sources_fingerprint()
    note = cache_dir() / "soundseek-kernels-sources.json"
    try:
        if json.loads(note.read_text()).get("fingerprint") == now:
            return []
    except (OSError, ValueError, AttributeError):
        pass
    dropped = []
    for path in _index_files(in_use_only=True) + sorted(
        cache_dir().glob("soundseek-kernels-*.json")
    ):
        try:
            path.unlink()
            if path.suffix == ".nbi":
                dropped.append(path)
        except OSError:
            pass
    _write_json(note, {"fingerprint": now})
    return dropped


def _write_json(path: Path, doc: dict) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps(doc))
        tmp.replace(path)
    except OSError:
        pass  # a read-only install: compiled (numba caches elsewhere), not stamped


def _stamp(kind: str) -> Path:
    return cache_dir() / f"soundseek-kernels-{kind}.json"


def is_warm(kind: str) -> bool:
    """Whether the kernels of a ``kind`` run are known to be in the cache."""
    if os.environ.get("SOUNDSEEK_NO_JIT", "") not in ("", "0"):  # as soundseek.core.jit reads
        return True  # it (not imported here: that would import numba, a second of start-up)
    try:
        doc = json.loads(_stamp(kind).read_text())
    except (OSError, ValueError):
        return False
    return isinstance(doc, dict) and doc.get("fingerprint") == fingerprint(kind)


def ensure_compiled(scenario, say: Callable[[str], None]) -> float | None:
    """Compile the kernels of ``scenario``'s kind unless the cache is warm; the seconds it took
    (None: it was warm). ``say`` gets the lines a user reads while waiting."""
    kind = scenario.kind
    if is_warm(kind):
        return None
    lock = _lock(kind)
    try:
        if is_warm(kind):  # another process compiled while this one waited for the lock
            return None
        say(
            f"compiling the {kind}-source kernels (first use of this install; {USUAL}, once for "
            "every process)"
        )
        from soundseek.runtime.engines.memory import warm_up

        drop_stale_kernels()
        drop_unreadable_indexes()
        t0 = time.monotonic()
        warm_up(scenario)
        took = time.monotonic() - t0
        _write_json(_stamp(kind), {"fingerprint": fingerprint(kind), "seconds": took})
        say(f"compiled in {took:.0f} s")
        return took
    finally:
        if lock is not None:
            lock.close()


def _lock(kind: str):
    """An exclusive lock on the stamp's directory for ``kind`` (an open file; None where none
    can be had): nodes started together on one host compile once."""
    try:
        import fcntl

        d = cache_dir()
        d.mkdir(parents=True, exist_ok=True)
        f = open(d / f"soundseek-kernels-{kind}.lock", "a")
    except (ImportError, OSError):
        return None
    try:
        fcntl.flock(f, fcntl.LOCK_EX)
    except OSError:
        f.close()
        return None
    return f


def child_command() -> list:
    """The start of a node process's command line: this interpreter running the soundseek it
    imports itself, not one in the working directory (``python -m`` would put the working
    directory first on ``sys.path``: launched from a checkout, the children would run the
    checkout's code). ``-P`` (Python 3.11+) leaves it out; on 3.10 a one-line start drops it."""
    if sys.version_info >= (3, 11):
        return [sys.executable, "-P", "-m", "soundseek"]
    return [
        sys.executable,
        "-c",
        "import sys; del sys.path[0]; from soundseek.app.cli import main; sys.exit(main())",
    ]

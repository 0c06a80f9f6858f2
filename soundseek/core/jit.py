"""Compilation of the core's hot functions.

The core's per-step functions are plain Python on floats and small numpy arrays, written in the
subset numba compiles. :func:`kernel` compiles them once (cached on disk), so the in-memory
engine, the distributed nodes and the batch engine all run the same machine code. Setting
``SOUNDSEEK_NO_JIT=1`` runs them as plain Python (slow; for debugging only).

numba loads its whole library of numpy implementations at the first kernel call of a process,
and two optional probes in it import large packages no kernel here needs: ``scipy.linalg`` (to
learn whether BLAS exists, for ``np.dot``, ``np.linalg`` and the like) and ``cffi`` (to type cffi
functions). Together they were about half of what a node spent starting warm
(benchmarks/HISTORY.md#warm-start-up-numbas-optional-probes; the whole start-up in
docs/performance.md#start-up). :func:`_import_numba` loads that library at import instead, with
the two probes answered "not installed", and puts the packages back at once: a kernel that used
BLAS would say "scipy 0.16+ is required for linear algebra" (import scipy.linalg before this
module, and it is found), and the rest of the process imports scipy as usual.
"""

from __future__ import annotations

import os
import sys

_DISABLED = os.environ.get("SOUNDSEEK_NO_JIT", "") not in ("", "0")

#: what numba's optional probes import and no kernel here uses (see the module's text)
_NOT_PROBED = ("scipy.linalg.cython_blas", "cffi")


def _import_numba():
    hidden = [name for name in _NOT_PROBED if name not in sys.modules]
    for name in hidden:
        sys.modules[name] = None  # an import of it raises ImportError
    try:
        import numba
        from numba.core.registry import cpu_target

        cpu_target.target_context.refresh()  # numba's numpy library (its BLAS probe)
        cpu_target.typing_context.refresh()  # and its typing (its cffi probe)
    finally:
        for name in hidden:
            if sys.modules.get(name, 0) is None:
                del sys.modules[name]
    return numba


if not _DISABLED:
    numba = _import_numba()

    def kernel(fn=None, *, inline=False, nogil=True):
        """Compile ``fn``; ``inline=True`` inlines it into compiled callers (hot small kernels);
        ``nogil=False`` keeps the GIL (for calls of a microsecond, where giving it away costs
        more than it frees)."""
        opts = dict(cache=True, nogil=nogil, error_model="numpy")
        if inline:
            opts["inline"] = "always"
        if fn is None:
            return lambda f: numba.njit(**opts)(f)
        return numba.njit(**opts)(fn)

    def bound(fn, *args):
        """``fn`` for calls whose arguments have the types of ``args`` (the same bundles and
        scalar kinds at every call): its machine code's entry point, compiled or loaded for
        those types now. A kernel's own call first finds the types of its arguments, which for
        bundles of arrays costs several times the kernel (docs/performance.md, "A node's
        tick"); the entry point skips that, so a caller binds once and calls every tick. An
        argument of another type must never reach it: bind again when a bundle is rebuilt."""
        return fn.compile(tuple(numba.typeof(a) for a in args))
else:  # pragma: no cover - debugging path

    def kernel(fn=None, *, inline=False, nogil=True):
        return fn if fn is not None else (lambda f: f)

    def bound(fn, *args):
        return fn


JIT_ENABLED = not _DISABLED

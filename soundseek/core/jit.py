"""Compilation of the core's hot functions.

The core's per-step functions are plain Python on floats and small numpy arrays, written in the
subset numba compiles. :func:`kernel` compiles them once (cached on disk), so the in-memory
engine, the distributed nodes and the batch engine all run the same machine code. Setting
``SOUNDSEEK_NO_JIT=1`` runs them as plain Python (slow; for debugging only).
"""

from __future__ import annotations

import os

_DISABLED = os.environ.get("SOUNDSEEK_NO_JIT", "") not in ("", "0")

if not _DISABLED:
    import numba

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
else:  # pragma: no cover - debugging path

    def kernel(fn=None, *, inline=False, nogil=True):
        return fn if fn is not None else (lambda f: f)


JIT_ENABLED = not _DISABLED

"""Small helpers shared by the tests (a module beside them, imported by name)."""
from __future__ import annotations

import numpy as np


def plain(v):
    """A decoded value with its numpy arrays and tuples as lists (nested), for comparisons."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, dict):
        return {k: plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    return v

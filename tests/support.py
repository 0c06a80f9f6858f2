"""Small helpers shared by the tests (a module beside them, imported by name)."""
from __future__ import annotations

import numpy as np


def plain(v):
    """A decoded message with its numpy arrays as lists (nested), for comparisons."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, dict):
        return {k: plain(x) for k, x in v.items()}
    return v

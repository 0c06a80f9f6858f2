"""What the benchmark scripts share (this folder is on ``sys.path`` when one of them runs)."""
from __future__ import annotations

from pathlib import Path


def loadavg() -> str:
    """The 1, 5 and 15 minute load averages (printed with measurements: the machine is shared)."""
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"

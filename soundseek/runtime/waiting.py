"""A process that waits for others says whom it waits for, every few wall seconds (on stderr,
so that a hand-started node is never silent while it waits)."""

from __future__ import annotations

import sys
import time

#: wall seconds between two "waiting for" lines
EVERY = 5.0


class Waiting:
    """``say(whom)`` at most every ``every`` seconds, the first time ``every`` seconds after
    the wait began; ``done()`` ends it."""

    def __init__(self, name: str, every: float = EVERY, clock=time.monotonic) -> None:
        self.name = name
        self.every = every
        self.clock = clock
        self.start = self.last = clock()
        self.over = False

    def say(self, whom: str) -> bool:
        """Print the line if it is due; whether it was printed."""
        now = self.clock()
        if self.over or now - self.last < self.every:
            return False
        self.last = now
        print(
            f"soundseek {self.name}: waiting for {whom} ({now - self.start:.0f} s so far)",
            file=sys.stderr,
            flush=True,
        )
        return True

    def done(self) -> None:
        self.over = True

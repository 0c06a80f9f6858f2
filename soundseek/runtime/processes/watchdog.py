"""No silent hang: a node process whose loop stops coming back says so and ends.

A node's loop comes back to its bus many times a second (every ``recv`` of the loops has a
timeout of a fraction of a second, so it returns whether or not anything came), and the bus
counts those calls (``ZenohBus.beats``). :class:`Watchdog` looks at the count once a second from
a daemon thread. When it has not moved for :data:`STALL_S` seconds, the watchdog prints one line
naming the process and how long it has been stuck, then the stack of every thread
(:mod:`faulthandler`), and ends the process with :data:`~soundseek.runtime.processes.exits.EXIT_FAILED`.
Its supervisor then sees a failed process with a reason (and applies the restart policy to an
agent), instead of a process that waits for ever while the others wait for it.

A hang that holds the GIL also stops the watchdog's thread. For that case faulthandler's own
timer runs, re-armed by the thread on every look: if the thread cannot re-arm it, the timer
dumps the stacks and exits with status 1 after ``STALL_S + backstop_s``.

The watchdog is armed around the node's loop only: compiling the kernels and fetching the
scenario come before it, and have their own bounds.
"""

from __future__ import annotations

import faulthandler
import os
import sys
import threading
import time
from collections.abc import Callable

from soundseek.runtime.processes import exits, run_description

#: the environment variable that sets :data:`STALL_S` (seconds, a positive number)
STALL_ENV = "SOUNDSEEK_STALL_S"
#: wall seconds without a return of the loop to its bus after which a node process ends
STALL_S = run_description.seconds_from_env(STALL_ENV, 60.0, "ending a stuck process after")
#: the watchdog's look interval [s]
LOOK_S = 1.0
#: how much later than :data:`STALL_S` faulthandler's timer ends a process whose GIL is held
BACKSTOP_S = 30.0


class Watchdog:
    """``with Watchdog("agent 2", lambda: bus.beats): loop()``: the process ends with a reason
    when ``beats()`` stays the same for ``stall_s`` seconds while the block runs."""

    def __init__(
        self,
        who: str,
        beats: Callable[[], int],
        stall_s: float | None = None,
        backstop_s: float = BACKSTOP_S,
    ) -> None:
        self.who = who
        self.beats = beats
        self.stall_s = STALL_S if stall_s is None else stall_s
        self.backstop_s = backstop_s
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="soundseek-watchdog", daemon=True)

    def __enter__(self) -> Watchdog:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._done.set()
        self._thread.join(timeout=2 * LOOK_S)
        faulthandler.cancel_dump_traceback_later()

    def _watch(self) -> None:
        seen, since = self.beats(), time.monotonic()
        while not self._done.wait(LOOK_S):
            faulthandler.dump_traceback_later(self.stall_s + self.backstop_s, exit=True)
            now, count = time.monotonic(), self.beats()
            if count != seen:
                seen, since = count, now
            elif now - since >= self.stall_s:
                self._end(now - since)

    def _end(self, stuck: float) -> None:
        sys.stderr.write(
            f"soundseek {self.who}: no progress for {stuck:.0f} s (its loop has not come back "
            f"to its bus): ending with status {exits.EXIT_FAILED}; every thread's stack "
            "follows\n"
        )
        sys.stderr.flush()
        faulthandler.dump_traceback(all_threads=True)
        os._exit(exits.EXIT_FAILED)

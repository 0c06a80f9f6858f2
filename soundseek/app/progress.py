"""Progress lines for long commands: runs done, sim time, ETA on a terminal; elsewhere silent,
or (``lines_every`` > 0) one plain line every that many seconds, for logs of long batch jobs."""

from __future__ import annotations

import sys
import time


class Progress:
    def __init__(
        self,
        total: int,
        label: str,
        stream=None,
        enabled=None,
        sim_total: float = 0.0,
        lines_every: float = 0.0,
    ) -> None:
        self.total = total
        self.sim_total = sim_total  #: for a single run: ETA from the sim-time fraction
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.lines_every = 0.0 if self.enabled else lines_every
        self.start = time.monotonic()
        self.done = 0
        self.sim_time = 0.0
        self._last = 0.0
        self._sim_start = None  # (wall, sim) when sim time first moved

    def update(self, done: int = None, sim_time: float = None, force: bool = False) -> None:
        if done is not None:
            self.done = done
        if sim_time is not None:
            self.sim_time = sim_time
        if not self.enabled:
            if self.lines_every > 0:
                self._line(force)
            return
        now = time.monotonic()
        if not force and now - self._last < 0.25:
            return
        self._last = now
        elapsed = now - self.start
        if self.sim_time > 0 and self._sim_start is None:
            self._sim_start = (now, self.sim_time)
        eta = ""
        if self.sim_total > 0:
            if self._sim_start is not None and self.sim_time > self._sim_start[1]:
                rate = (self.sim_time - self._sim_start[1]) / max(now - self._sim_start[0], 1e-9)
                eta = f", ETA {(self.sim_total - self.sim_time) / rate:.0f} s"
            self.stream.write(
                f"\r{self.label}: sim {self.sim_time:.0f}/{self.sim_total:.0f} s, "
                f"{elapsed:.0f} s elapsed{eta}   "
            )
        else:
            if 0 < self.done < self.total:
                eta = f", ETA {elapsed / self.done * (self.total - self.done):.0f} s"
            self.stream.write(
                f"\r{self.label}: {self.done}/{self.total} runs, "
                f"sim {self.sim_time:.0f} s, {elapsed:.0f} s elapsed{eta}   "
            )
        self.stream.flush()

    def _line(self, force: bool) -> None:
        now = time.monotonic()
        if not force and now - self._last < self.lines_every:
            return
        self._last = now
        elapsed = now - self.start
        eta = ""
        if 0 < self.done < self.total:
            eta = f", ETA {elapsed / self.done * (self.total - self.done):.0f} s"
        self.stream.write(
            f"{self.label}: {self.done}/{self.total} runs, {elapsed:.0f} s elapsed{eta}\n"
        )
        self.stream.flush()

    def close(self) -> None:
        if self.lines_every > 0:
            self._line(force=True)
        if self.enabled:
            self.update(force=True)
            self.stream.write("\n")
            self.stream.flush()

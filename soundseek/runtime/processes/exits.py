"""How a process of a run ends: the exit statuses the run's processes share, and the stop of a
run whose log cannot be written any more.

A full disk (or any failure to write the log) stops the run: it says so in one line naming the
file and the space left, and still writes ``summary.json`` when that fits; the log's valid prefix
stays readable (``soundseek inspect RUN.mcap --recover FIXED.mcap``)."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from soundseek.core.summary import complete

#: Exit statuses of ``soundseek run``, ``soundseek up`` and the node processes (the table is in
#: deploy/README.md, "Exit statuses")
#: the run ended and every agent is in its end
EXIT_OK = 0
#: a process the run cannot do without failed (the world, the ground station, every agent)
EXIT_FAILED = 1
#: nothing was started: a bad plan, scenario, faults file or argument, or the router's
#: endpoint is taken or the router cannot start
EXIT_USAGE = 2
#: the run ended but an agent is missing from it (refused, lost, never joined)
EXIT_INCOMPLETE = 3
#: the world gave up or went away for good: the run did not happen (or did not end)
EXIT_ABANDONED = 4
#: stopped by Ctrl-C or SIGTERM (128 + SIGINT, as a shell reports it)
EXIT_INTERRUPTED = 130

#: the exit status of a node process (the ground station) whose log failed
LOG_FAILED = 4


def stop_on_log_failure(exc, recorder, out_dir, who: str) -> int:
    """Say why the run stops, close the log as far as it goes, write the summary it has (the
    run's, if it had ended; else a partial one) with ``log_error``; :data:`LOG_FAILED`."""
    if recorder is None:  # the log failed as it was made: there is nothing to summarise
        print(f"soundseek {who}: {exc.line()}: the run stops", file=sys.stderr, flush=True)
        return LOG_FAILED
    try:
        recorder.close()
    except OSError:
        pass  # the same failure again: the prefix is what it is
    valid = exc.measure()
    if valid is not None:  # drop the torn tail: the log is its valid prefix, and space is freed
        try:
            os.truncate(exc.path, valid)
        except OSError:
            pass
    print(f"soundseek {who}: {exc.line()}: the run stops", file=sys.stderr, flush=True)
    doc = complete(
        recorder.final_summary or recorder.partial_summary(), incomplete=True, log_error=exc.line()
    )
    if out_dir is not None:
        path = Path(out_dir) / "summary.json"
        tmp = path.with_suffix(f".json.{os.getpid()}.tmp")
        try:
            tmp.write_text(json.dumps(doc, indent=1))
            tmp.replace(path)
        except OSError as err:
            try:
                tmp.unlink()
            except OSError:
                pass
            print(
                f"soundseek {who}: {path} does not fit either ({err.strerror or err})",
                file=sys.stderr,
            )
    return LOG_FAILED

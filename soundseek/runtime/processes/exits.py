"""A run whose log cannot be written any more (a full disk): it stops, says so in one line
naming the file and the space left, and still writes ``summary.json`` when that fits; the log's
valid prefix stays readable (``soundseek inspect RUN.mcap --recover FIXED.mcap``)."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from soundseek.core.summary import complete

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

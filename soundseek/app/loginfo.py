"""``soundseek inspect RUN.mcap``: what a run's log holds, as ``mcap info`` shows a file.

The channels with their message counts, the sim-time span (log time is sim time), whether the
file is complete (closed by the ground station) or truncated (a crash, a full disk, a copy cut
short: only its valid prefix is read), the run's metadata and its summary when the log has one.
A truncated log can be rewritten into a complete one (``--recover OUT.mcap``); without it,
``inspect`` of a truncated log exits with status 3 (``--truncated-ok``: 0).
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path


def inspect_log(path) -> dict:
    """What :func:`format_info` prints, as data. Raises ``mcap.exceptions.McapError`` (or
    ``ValueError``) for a file that is not an MCAP log."""
    from mcap.records import Attachment, Channel, Message, Metadata, Schema

    from ground_station.mcap_log import TolerantReadResult, iter_records_tolerant

    res = TolerantReadResult()
    topics: dict = {}  # channel id -> topic
    encodings: dict = {}  # topic -> message encoding
    schema_names: dict = {}  # schema id -> name; topic -> its schema's name
    counts: Counter = Counter()
    first = last = None
    metadata: dict = {}
    attachments: list = []
    summary = None
    for rec in iter_records_tolerant(path, result=res):
        if isinstance(rec, Schema):
            schema_names[rec.id] = rec.name or None
        elif isinstance(rec, Channel):
            topics[rec.id] = rec.topic
            encodings[rec.topic] = rec.message_encoding
            schema_names[rec.topic] = schema_names.get(rec.schema_id)
        elif isinstance(rec, Message):
            topic = topics.get(rec.channel_id, f"<channel {rec.channel_id}>")
            counts[topic] += 1
            first = rec.log_time if first is None else min(first, rec.log_time)
            last = rec.log_time if last is None else max(last, rec.log_time)
            if topic == "/summary":
                try:
                    summary = json.loads(rec.data)
                except ValueError:
                    summary = None
        elif isinstance(rec, Metadata):
            metadata[rec.name] = dict(rec.metadata)
        elif isinstance(rec, Attachment):
            attachments.append(rec.name)
    return {
        "path": str(path),
        "file_bytes": res.file_bytes,
        "valid_bytes": res.valid_bytes,
        "complete": res.complete and res.error is None,
        "error": res.error,
        "channels": {
            t: {"messages": counts[t], "encoding": encodings.get(t), "schema": schema_names.get(t)}
            for t in sorted(counts)
        },
        "messages": sum(counts.values()),
        "sim_time": None if first is None else [first / 1e9, last / 1e9],
        "metadata": metadata,
        "attachments": attachments,
        "summary": summary,
    }


#: the exit status of ``inspect`` on a truncated log (without ``--recover`` or ``--truncated-ok``)
TRUNCATED_STATUS = 3

MCAP_MAGIC = b"\x89MCAP0\r\n"


def not_mcap(path) -> str | None:
    """Why ``path`` is not an MCAP file, from its first bytes (None: it starts as one)."""
    with open(path, "rb") as f:
        head = f.read(16)
    if head[: len(MCAP_MAGIC)] == MCAP_MAGIC:
        return None
    if not head:
        return "not an MCAP file: it is empty"
    return f"not an MCAP file: starts with {head!r}"


def truncation_warning(
    path, messages: int, sim_time: float | None, error: str | None = None, prefix: str = "warning"
) -> str:
    """The one line that says a log is cut short, where, and how to get a complete copy."""
    why = f" ({error})" if error else ""
    fixed = Path(path).with_name(Path(path).stem + "-recovered.mcap")
    at = "before any sim time" if sim_time is None else f"at sim time {sim_time:.3f} s"
    return (
        f"{prefix}: {path} is truncated after {messages} messages {at}{why}; "
        f"`soundseek inspect {path} --recover {fixed}` writes a complete copy"
    )


_SUMMARY_KEYS = (
    "scenario",
    "reason",
    "sim_time",
    "t_s",
    "converged",
    "located",
    "digest",
    "incomplete",
    "interrupted",
    "messages_total",
)


def format_info(info: dict) -> str:
    """``info`` as ``mcap info``-like text."""
    meta = info["metadata"].get("soundseek", {})
    lines = [f"log:      {info['path']}"]
    lines.append(f"size:     {info['file_bytes']} bytes")
    if info["complete"]:
        lines.append("state:    complete")
    else:
        lines.append(
            f"state:    TRUNCATED ({info['valid_bytes']} bytes of complete records"
            + (f"; {info['error']}" if info["error"] else "")
            + ")"
        )
    if meta:
        lines.append(
            "run:      "
            + ", ".join(
                f"{k} {meta[k]}"
                for k in ("run", "scenario", "seed", "agents", "log_level", "version")
                if k in meta
            )
        )
    span = info["sim_time"]
    if span is None:
        lines.append("sim time: no messages")
    else:
        lines.append(
            f"sim time: {span[0]:.3f} s .. {span[1]:.3f} s ({span[1] - span[0]:.3f} s), "
            f"{info['messages']} messages"
        )
    lines.append(f"channels: {len(info['channels'])}")
    width = max((len(t) for t in info["channels"]), default=0)
    for topic, ch in info["channels"].items():
        what = ch["encoding"] + (f", {ch['schema']}" if ch.get("schema") else ", no schema")
        lines.append(f"  {topic:<{width}}  {ch['messages']:>9} msgs  ({what})")
    if info["attachments"]:
        lines.append(f"attachments: {', '.join(info['attachments'])}")
    others = sorted(n for n in info["metadata"] if n != "soundseek")
    if others:
        lines.append(f"metadata: soundseek, {', '.join(others)}")
    summary = info["summary"]
    if summary is None:
        lines.append("summary:  none (the log ends before the run's /summary)")
    else:
        lines.append("summary:")
        for k in _SUMMARY_KEYS:
            if k in summary:
                lines.append(f"  {k}: {json.dumps(summary[k])}")
    return "\n".join(lines)


# ------------------------------------------------------------------ the command
def add_parser(sub) -> None:
    """``soundseek inspect``."""
    p = sub.add_parser(
        "inspect",
        help="what a run's log holds: channels, counts, sim-time span, complete or truncated",
    )
    p.add_argument("log", help="RUN.mcap or a run directory")
    p.add_argument("--json", action="store_true", help="print it as JSON")
    p.add_argument(
        "--recover",
        metavar="OUT.mcap",
        help="also rewrite the log's valid prefix into OUT.mcap, a complete log",
    )
    p.add_argument(
        "--truncated-ok",
        action="store_true",
        help=f"exit 0 on a truncated log (else {TRUNCATED_STATUS}; a warning either way)",
    )
    p.set_defaults(func=command)


def _fail(message: str) -> SystemExit:
    import sys

    print(message, file=sys.stderr)
    return SystemExit(2)


def log_path(text: str, command: str) -> Path:
    """The log named on the command line (a run directory means its run.mcap); a missing one
    is a one-line error."""
    src = Path(text)
    if src.is_dir():
        src = src / "run.mcap"
    if not src.is_file():
        raise _fail(f"soundseek {command}: no such log: {src}")
    return src


def command(args) -> int:
    import sys

    from mcap.exceptions import McapError

    src = log_path(args.log, "inspect")
    try:
        why = not_mcap(src)
        if why is not None:
            raise _fail(f"soundseek inspect: {src} is not a readable MCAP log ({why})")
        info = inspect_log(src)
    except (McapError, ValueError) as exc:
        raise _fail(f"soundseek inspect: {src} is not a readable MCAP log ({exc})")
    except OSError as exc:
        raise _fail(f"soundseek inspect: cannot read {src}: {exc.strerror or exc}")
    try:
        print(json.dumps(info, indent=1) if args.json else format_info(info), flush=True)
    except BrokenPipeError:  # e.g. `soundseek inspect RUN.mcap | head`: the reader has enough
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    truncated = not info["complete"]
    if truncated and not args.recover:
        end = info["sim_time"][1] if info["sim_time"] else None
        fatal = not args.truncated_ok
        line = truncation_warning(
            src, info["messages"], end, info["error"], "soundseek inspect" if fatal else "warning"
        )
        print(line, file=sys.stderr)
        if fatal:
            return TRUNCATED_STATUS
    if args.recover:
        from ground_station.mcap_log import recover

        dst = Path(args.recover)
        if dst.resolve() == src.resolve():
            raise _fail("soundseek inspect: --recover needs another file than the log itself")
        try:
            res = recover(src, dst)
        except OSError as exc:
            raise _fail(f"soundseek inspect: cannot write {dst}: {exc.strerror or exc}")
        print(f"recovered {res.valid_bytes} of {res.file_bytes} bytes of {src} into {dst}")
    return 0

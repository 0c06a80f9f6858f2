"""``soundseek run``: one scenario end to end (all nodes in this process, or one OS process
each over Zenoh), its summary printed and written to ``summary.json``.

An option that cannot apply to the chosen bus is refused with the reason, never silently
ignored (:func:`not_for_memory_bus`); the scenario options are checked where the scenario is
built (:func:`soundseek.app.commands.options.build_scenario`)."""

from __future__ import annotations

from pathlib import Path

from soundseek.app.commands.options import (
    add_clock_args,
    add_log_args,
    add_run_args,
    bad_input,
    build_scenario,
    check_live,
    count,
    directory,
    fault_plan,
    keep_audio,
    out_dir,
    seconds,
    start_live,
)
from soundseek.core import params
from soundseek.runtime.processes.exits import EXIT_INCOMPLETE
from soundseek.runtime.processes.priority import PRIORITIES


def add_parser(sub) -> None:
    p = sub.add_parser("run", help="run one scenario end to end and write summary.json")
    add_run_args(p)
    p.add_argument("--out", required=True, type=directory, help="output directory")
    add_log_args(p)
    p.add_argument(
        "--bus",
        choices=["memory", "zenoh"],
        default="memory",
        help="memory: all nodes in this process; zenoh: one OS process each",
    )
    p.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="(zenoh) also make the run reachable on this endpoint",
    )
    add_clock_args(p, zenoh_only=True)
    p.add_argument(
        "--gs-priority",
        choices=PRIORITIES,
        default=None,
        help="(zenoh) CPU priority of the ground-station process (default: low, nice 19, "
        "with the lockstep clock, so that on a shared machine the log takes the CPU time "
        "the lockstep leaves, and faster than real time; normal in realtime at --speed 1 "
        "or below; see `soundseek ground-station --help`)",
    )
    p.add_argument(
        "--agent-priority",
        choices=PRIORITIES,
        default=None,
        help="(zenoh) CPU priority of the agent processes (default: normal; idle with the "
        "realtime clock above --speed 1, so that the world, which is the clock, never "
        "waits for a core behind agents that cannot keep up)",
    )
    p.add_argument(
        "--secure",
        action="store_true",
        help="(zenoh) mutual TLS and the router's access control, each process "
        "with its own certificate (see deploy/secure/README.md)",
    )
    p.add_argument(
        "--certs",
        metavar="DIR",
        help="(implies --secure) existing certificates from `soundseek certs` "
        "(default: new ones in OUT/secure/)",
    )
    _add_restart_args(p)
    p.set_defaults(func=run)


def _add_restart_args(p) -> None:
    """What ``run --bus zenoh`` does with an agent process that dies (see README, "Distributed
    runs")."""
    from soundseek.runtime.orchestration.supervision import NEVER, RESTART_POLICIES

    p.add_argument(
        "--restart",
        choices=RESTART_POLICIES,
        default=NEVER,
        help="(zenoh) an agent process that dies (a non-zero exit or a signal): "
        "never (default) leaves it braked where it stopped and the run goes on "
        "without it; on-failure starts it again, and it rejoins with the "
        "team's map. Either way the summary names it",
    )
    p.add_argument(
        "--restart-delay",
        type=seconds,
        default=1.0,
        metavar="SECONDS",
        help="(zenoh, on-failure) wall seconds before a restart (default 1)",
    )
    p.add_argument(
        "--max-restarts",
        type=count,
        default=3,
        metavar="N",
        help="(zenoh, on-failure) restarts per agent; then the run goes on without it (default 3)",
    )


def run_options(args):
    """The :class:`~soundseek.runtime.orchestration.launcher.RunOptions` of ``run --bus zenoh``."""
    from soundseek.runtime.orchestration.launcher import RunOptions
    from soundseek.runtime.orchestration.supervision import RestartPolicy

    return RunOptions(
        run=args.run,
        clock=args.clock,
        speed=args.speed,
        deadline=args.deadline,
        listen=tuple(args.listen or ()),
        gs_priority=args.gs_priority,
        agent_priority=args.agent_priority,
        secure=args.secure,
        certs=args.certs,
        log=args.log,
        keep_audio=tuple(sorted(getattr(args, "keep_audio_ids", ()))),
        live=getattr(args, "live_address", None),
        restart=RestartPolicy(args.restart, args.restart_delay, args.max_restarts),
    )


def _print_summary(summary: dict, out: Path) -> None:
    for m in summary.get("agents_missing", ()):
        print(f"agent {m['agent']} missing from the run: {m['detail']}")
    if summary.get("abandoned") or "digest" not in summary:
        if summary.get("abandoned"):
            print(f"run abandoned: {summary['abandoned']}")
        else:  # the run stopped before its end (its log failed)
            print(f"run stopped at sim time {summary.get('sim_time', 0.0):.3f} s")
        print(f"summary: {out / 'summary.json'}")
        return
    if summary["scenario"] == params.SINGLE:
        ts = summary.get("t_s")
        res = f"t_s = {ts:.3f} s" if ts is not None else "not converged"
        print(
            f"single source: {res}, {summary.get('switches')} switches, final distance "
            f"{summary.get('final_distance'):.4f} m, sim time {summary['sim_time']:.1f} s"
        )
    else:
        print(
            f"multi source: located {summary['located']} of {len(summary['targets'])} targets, "
            f"{len(summary['detections'])} detections, {len(summary['areas'])} explored areas, "
            f"sim time {summary['sim_time']:.1f} s"
        )
    print(f"digest {summary['digest']}")
    for line in fault_lines(summary.get("faults")):
        print(line)
    for lost in summary.get("agents_lost", ()):
        fate = "came back" if lost["finished"] else "did not come back"
        print(
            f"agent {lost['agent']} lost ({lost['how']}), restarted {lost['restarts']} "
            f"times, {fate}"
        )
    if summary.get("incomplete"):
        print(
            f"incomplete: agents reporting {summary['agents_reporting']} (exit status {EXIT_INCOMPLETE})"
        )
    print(f"summary: {out / 'summary.json'}")
    if (out / "run.mcap").exists():
        print(
            f"log: {out / 'run.mcap'}  (open it in Foxglove: File > Open local file; "
            f"figures: soundseek plot {out / 'run.mcap'} --out {out})"
        )


def run(args) -> int:
    from soundseek.app.progress import Progress

    s = build_scenario(args)
    plan = fault_plan(args, s)
    args.keep_audio_ids = keep_audio(args, s, "run")
    if (args.secure or args.certs) and args.bus != "zenoh":
        raise SystemExit("soundseek run: --secure and --certs need --bus zenoh")
    if args.restart != "never" and args.bus != "zenoh":
        raise SystemExit(
            "soundseek run: --restart needs --bus zenoh (in one process nothing can die alone)"
        )
    why = not_for_memory_bus(args)
    if why is not None:
        raise bad_input(f"soundseek run: {why}")
    out = out_dir(args.out, "run")
    live = start_live(args, "run") if args.bus == "memory" else check_live(args)
    prog = Progress(1, f"run {s.kind}", sim_total=s.end_time)
    if args.bus == "memory":
        from ground_station.mcap_log import LogWriteError
        from ground_station.node import MessageCounts
        from ground_station.recorder import Recorder, RecorderOptions
        from soundseek.runtime.engines.memory import run_memory, warm_up
        from soundseek.runtime.processes.exits import stop_on_log_failure
        from soundseek.runtime.processes.heap import freeze_start_up

        warm_up(s)  # the kernels loaded, then the start-up heap out of the collector's way
        freeze_start_up()
        counts = MessageCounts()
        rec = None
        try:
            rec = Recorder(
                out / "run.mcap",
                s,
                args.run,
                RecorderOptions(level=args.log, keep_audio=args.keep_audio_ids),
                counts=counts,
                live=live,
            )
            summary = run_memory(
                s,
                run=args.run,
                out_dir=out,
                recorder=rec,
                counts=counts,
                progress=lambda t: prog.update(0, t),
                faults=plan,
            )
        except LogWriteError as exc:  # a full disk: the run stops, what fits is kept
            prog.close()
            return stop_on_log_failure(exc, rec, out, "run")
        finally:
            if live is not None:
                live.close()
    else:
        from soundseek.runtime.orchestration.launcher import run_distributed

        outcome = run_distributed(
            s, run_options(args), out, progress=lambda t: prog.update(0, t), faults=plan
        )
        prog.close()
        if outcome.summary is not None:
            _print_summary(outcome.summary, out)
        return outcome.status
    prog.close()
    if summary is None:
        return 1
    _print_summary(summary, out)
    if summary.get("log_error"):  # the ground station's log failed (a full disk)
        from soundseek.runtime.processes.exits import LOG_FAILED

        return LOG_FAILED
    return EXIT_INCOMPLETE if summary.get("incomplete") else 0


def fault_lines(faults: dict | None) -> list:
    """Readable lines of a summary's ``faults`` section (none without one), printed beside the
    run's results: what was lost out of what was sent, per link class, and when each fault
    window acted."""
    from ground_station.fault_events import describe

    if not faults:
        return []
    lost, sent = faults.get("lost", {}), faults.get("sent", {})
    parts = []
    for cls in sorted(set(sent) | (set(lost) - {"partition"})):
        n, of = lost.get(cls, 0), sent.get(cls, 0)
        share = f" ({n / of:.1%})" if of else ""
        parts.append(f"{cls} {n} of {of}{share}")
    if "partition" in lost:
        parts.append(f"{lost['partition']} across the partition")
    lines = [
        f"faults: lost {', '.join(parts) if parts else 'nothing'} (peer messages, per receiver)"
    ]
    for e in faults.get("events", ()):
        lines.append(f"  {describe(e).removeprefix('fault: ')}")
    if faults.get("last_fault_end") is not None:
        conv = faults.get("map_converged_at")
        tail = ""
        if "map_converged_at" in faults:
            tail = (
                "; the maps never became equal again"
                if conv is None
                else f"; every map equal again at t = {conv:.3f} s"
            )
        lines.append(f"  last fault ended at t = {faults['last_fault_end']:.3f} s{tail}")
    if faults.get("replicas_equal") is False:
        lines.append("  the agents' maps differ at the end")
    return lines


#: the options of ``run`` that only a distributed run (``--bus zenoh``) uses: (attribute, flag,
#: the value that means "not given")
ZENOH_ONLY = (
    ("listen", "--listen", None),
    ("clock", "--clock", "lockstep"),
    ("speed", "--speed", 1.0),
    ("deadline", "--deadline", 5.0),
    ("gs_priority", "--gs-priority", None),
    ("agent_priority", "--agent-priority", None),
    ("secure", "--secure", False),
    ("certs", "--certs", None),
    ("restart", "--restart", "never"),
    ("restart_delay", "--restart-delay", 1.0),
    ("max_restarts", "--max-restarts", 3),
)


def not_for_memory_bus(args) -> str | None:
    """Why ``args`` cannot run on ``--bus memory`` (None if they can): the zenoh-only options
    given, named."""
    if getattr(args, "bus", "memory") != "memory":
        return None
    given = [flag for attr, flag, unset in ZENOH_ONLY if getattr(args, attr, unset) != unset]
    if not given:
        return None
    which = ", ".join(given)
    return (
        f"{which} {'applies' if len(given) == 1 else 'apply'} to --bus zenoh only (with "
        "--bus memory every node runs in this process, on no clock but the sim's)"
    )

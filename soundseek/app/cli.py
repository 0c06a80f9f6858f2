"""The ``soundseek`` command line: runs, the paper's tables, plots, and the distributed processes."""
from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from soundseek.core import params
from soundseek.runtime import zconfig
from soundseek.runtime.priority import PRIORITIES


def _load_scenario_file(path: str) -> dict:
    p = Path(path)
    if not p.is_file():
        raise SystemExit(f"soundseek: scenario file not found: {path}")
    text = p.read_text()
    try:
        if p.suffix == ".json":
            doc = json.loads(text)
        else:
            doc = params.toml_loads(text)
    except Exception as exc:
        raise SystemExit(f"soundseek: cannot parse {path}: {exc}")
    if not isinstance(doc, dict):
        raise SystemExit(f"soundseek: {path}: a scenario file holds a table of settings, not "
                         f"{type(doc).__name__}")
    return doc


def build_scenario(args) -> params.Scenario:
    """The scenario from --scenario-file (if any), then the command-line overrides."""
    base = {}
    if getattr(args, "scenario_file", None):
        base = _load_scenario_file(args.scenario_file)
    kind = args.scenario or base.get("kind") or params.MULTI
    base["kind"] = kind
    try:
        s = params.Scenario.from_dict(base)
        changes = {}
        if args.seed is not None:
            changes["seed"] = args.seed
        if args.control_period is not None:
            changes["physics__control_period_ms"] = args.control_period
        if args.doa_noise is not None:
            changes["estimation__doa_noise"] = args.doa_noise
        if kind == params.MULTI:
            if args.targets is not None:
                changes["multi__n_targets"] = args.targets
                changes["multi__targets"] = None
            if args.agents is not None:
                changes["multi__n_agents"] = args.agents
            if args.duration is not None:
                changes["multi__duration"] = args.duration
        else:
            if args.targets not in (None, 1):
                raise ValueError("the single-source scenario has exactly one target")
            if args.agents not in (None, 4):
                raise ValueError("the single-source scenario is a formation of exactly 4 agents")
            if args.duration is not None:
                changes["single__time_limit"] = args.duration
            if args.sigma_d2 is not None:
                changes["estimation__sigma_d2"] = args.sigma_d2
            if args.k_theta is not None:
                changes["estimation__k_theta"] = args.k_theta
        return s.replace(**changes) if changes else s
    except (ValueError, TypeError) as exc:
        raise SystemExit(f"soundseek: bad scenario: {exc}")


def _faults(args, s):
    """The fault plan of ``--faults FILE`` (None without), checked before anything starts."""
    if not getattr(args, "faults", None):
        return None
    from soundseek.core.faults import FaultsError, load_faults
    try:
        return load_faults(args.faults, s.n_agents, s.end_time)
    except FaultsError as exc:
        raise SystemExit(f"soundseek: bad faults file: {exc}")


def cmd_run(args) -> int:
    from soundseek.app.progress import Progress
    s = build_scenario(args)
    plan = _faults(args, s)
    if (args.secure or args.certs) and args.bus != "zenoh":
        raise SystemExit("soundseek run: --secure and --certs need --bus zenoh")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    prog = Progress(1, f"run {s.kind}", sim_total=s.end_time)
    if args.bus == "memory":
        from ground_station.node import MessageCounts
        from ground_station.recorder import Recorder
        from soundseek.runtime.engine import run_memory
        counts = MessageCounts()
        rec = Recorder(out / "run.mcap", s, args.run, counts=counts)
        summary = run_memory(s, run=args.run, out_dir=out, recorder=rec, counts=counts,
                             progress=lambda t: prog.update(0, t), faults=plan)
    else:
        from soundseek.runtime.launcher import run_distributed
        summary = run_distributed(s, args, out, progress=lambda t: prog.update(0, t), faults=plan)
    prog.close()
    if summary is None:
        return 1
    _print_summary(summary, out)
    return 0


def _print_summary(summary: dict, out: Path) -> None:
    if summary["scenario"] == params.SINGLE:
        ts = summary.get("t_s")
        res = f"t_s = {ts:.3f} s" if ts is not None else "not converged"
        print(f"single source: {res}, {summary.get('switches')} switches, final distance "
              f"{summary.get('final_distance'):.4f} m, sim time {summary['sim_time']:.1f} s")
    else:
        print(f"multi source: located {summary['located']} of {len(summary['targets'])} targets, "
              f"{len(summary['detections'])} detections, {len(summary['areas'])} explored areas, "
              f"sim time {summary['sim_time']:.1f} s")
    print(f"digest {summary['digest']}")
    print(f"summary: {out / 'summary.json'}")
    if (out / "run.mcap").exists():
        print(f"log: {out / 'run.mcap'}  (open it in Foxglove: File > Open local file; "
              f"figures: soundseek plot {out / 'run.mcap'} --out {out})")


def cmd_table1(args) -> int:
    from soundseek.app import tables
    try:
        cells = tables.parse_cells(args.cells) if args.cells else None
    except ValueError as exc:
        raise SystemExit(f"soundseek table1: {exc}")
    if args.seeds < 1:
        raise SystemExit("soundseek table1: --seeds must be at least 1")
    rows = tables.table1(args.out, seeds=args.seeds, cells=cells, sampler=args.doa_noise,
                         jobs=args.jobs, time_limit=args.time_limit)
    print(tables.format_table1(rows))
    print(f"wrote {Path(args.out) / 'table1.csv'}")
    return 0


def cmd_table2(args) -> int:
    from soundseek.app import tables
    try:
        targets = tables.parse_targets(args.targets)
    except ValueError as exc:
        raise SystemExit(f"soundseek table2: {exc}")
    if args.runs < 1:
        raise SystemExit("soundseek table2: --runs must be at least 1")
    rows = tables.table2(args.out, runs=args.runs, targets=targets, seed=args.seed,
                         jobs=args.jobs)
    print(tables.format_table2(rows))
    print(f"wrote {Path(args.out) / 'table2.csv'}")
    return 0


def cmd_robustness(args) -> int:
    from soundseek.app import robustness
    if args.runs < 1 or args.targets < 1:
        raise SystemExit("soundseek robustness: --runs and --targets must be at least 1")
    rows = robustness.robustness(args.out, runs=args.runs, targets=args.targets, jobs=args.jobs,
                                 seed=args.seed)
    print(robustness.format_table(rows))
    print(f"wrote {Path(args.out) / 'robustness.csv'} and {Path(args.out) / 'robustness.png'}")
    return 0


def cmd_plot(args) -> int:
    from soundseek.app.plot import plot_run
    src = Path(args.log)
    if src.is_dir():
        src = src / "run.mcap"
    if not src.is_file():
        raise SystemExit(f"soundseek plot: no such log: {src}")
    try:
        paths = plot_run(src, args.out)
    except ValueError as exc:
        raise SystemExit(f"soundseek plot: {exc}")
    for p in paths:
        print(p)
    return 0


def cmd_process(args) -> int:
    """``soundseek world|agent|ground-station``: one node in this process over Zenoh."""
    from soundseek.runtime import processes as runtime
    from soundseek.runtime.zenoh_bus import ZenohBus
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s %(message)s")
    s = build_scenario(args)
    plan = _faults(args, s)
    identity = _default_identity(args)
    try:
        config = zconfig.config_from_args(args, identity=identity)
        tls = zconfig.tls_from_args(args, identity)
    except ValueError as exc:
        raise SystemExit(f"soundseek {args.process}: {exc}")
    if tls is not None:
        from soundseek.runtime.secure import identity_warning
        warning = identity_warning(tls, identity)
        if warning:
            print(f"soundseek {args.process}: warning: {warning}", file=sys.stderr)
    stop = runtime.Stop()
    if args.process in ("world", "agent"):
        from soundseek.runtime.engine import warm_up
        warm_up(s)
        # what start-up made (modules, compiled kernels, the scenario) lives as long as the
        # process: out of the collector's way, a full collection no longer walks it mid-run
        import gc
        gc.collect()
        gc.freeze()
    import zenoh
    # before the session opens, so that Zenoh's threads inherit the priority
    print(f"soundseek {args.process}: priority {runtime.set_priority(args.priority)}",
          file=sys.stderr, flush=True)
    try:
        # the ground station trades latency for CPU: it drains its subscriptions in batches
        if args.process == "ground-station":
            bus = ZenohBus(config, poll=0.005)
        else:   # the lockstep's critical path: the node's first subscription read directly
            # (a realtime world keeps the callback inbox: it needs precise recv timeouts)
            bus = ZenohBus(config, direct=getattr(args, "clock", "lockstep") == "lockstep")
    except zenoh.ZError as exc:
        where = ", ".join(args.connect or []) or "the configured endpoints"
        raise SystemExit(f"soundseek {args.process}: cannot open a Zenoh session ({exc}); is the "
                         f"router at {where} up? Start it first, or set connect/timeout_ms: -1 "
                         "in the config to keep retrying")
    with bus:
        if args.process == "world":
            from world.node import WorldNode
            node = WorldNode(s, args.run, realtime=args.clock == "realtime", faults=plan)
            if args.clock == "realtime":
                return runtime.world_loop_realtime(bus, node, args.run, speed=args.speed,
                                                   join_timeout=args.join_timeout, stop=stop,
                                                   wait_for_gs=not args.no_wait_gs)
            return runtime.world_loop(bus, node, args.run, join_timeout=args.join_timeout,
                                      deadline=args.deadline, stop=stop,
                                      wait_for_gs=not args.no_wait_gs)
        if args.process == "agent":
            from agent.node import ScenarioMismatch, agent_node
            from soundseek.runtime.engine import agent_faults
            try:
                node = agent_node(s, args.run, args.id,
                                  fault_model=agent_faults(plan, s.seed, args.id))
            except ValueError as exc:
                raise SystemExit(f"soundseek agent: {exc}")
            try:
                return runtime.agent_loop(bus, node, args.run, stop=stop)
            except ScenarioMismatch as exc:
                print(f"soundseek {exc}", file=sys.stderr)
                return 3
        from ground_station.node import GroundStation, MessageCounts
        from ground_station.recorder import Recorder
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        counts = MessageCounts()
        rec = Recorder(out / "run.mcap", s, args.run, counts=counts)
        gs = GroundStation(s, args.run, out_dir=out, recorder=rec, counts=counts, faults=plan,
                           bus_name="zenoh")
        rc = runtime.ground_station_loop(bus, gs, args.run, stop=stop)
        if gs.summary is not None:
            print(f"summary: {out / 'summary.json'}")
        return rc


def _default_identity(args) -> str:
    """The certificate a process presents with --certs DIR: world, ground-station, agent-<id>."""
    from soundseek.runtime.secure import process_identity
    return process_identity(args.process, getattr(args, "id", None))


def cmd_router(args) -> int:
    from soundseek.runtime.router import run_router
    args.mode = "router"
    acl = None
    try:
        tls = zconfig.tls_from_args(args, "router")
        if tls is not None:
            from soundseek.runtime.secure import access_control
            acl = access_control(args.acl_run or ["local"], args.acl_agents)
        elif args.acl_run or args.acl_agents != 4:
            raise ValueError("--run and --agents set the access control, which needs --certs")
        config = zconfig.config_from_args(args, identity="router", acl=acl)
    except ValueError as exc:
        raise SystemExit(f"soundseek router: {exc}")
    return run_router(config)


def cmd_certs(args) -> int:
    from soundseek.runtime import secure
    try:
        report = secure.make_certs(args.out, args.agents, ips=args.ip or (), dns=args.dns or (),
                                   days=args.days, force=args.force)
        configs = secure.write_configs(Path(args.out) / "zenoh", Path(args.out).resolve(),
                                       args.run, args.agents, router_host=args.router_host,
                                       port=args.port)
    except (secure.SecureError, ValueError) as exc:
        raise SystemExit(f"soundseek certs: {exc}")
    created = [n for n, what in report.items() if what == "created"]
    kept = [n for n, what in report.items() if what == "kept"]
    out = Path(args.out)
    if created:
        print(f"created in {out}: {', '.join(created)}")
    if kept:
        print(f"kept (still valid): {', '.join(kept)}")
    print(f"zenoh configs for run {args.run!r}: {configs[0].parent}/"
          "{router,world,ground-station,agent-I,tool}.json5")
    print(f"copy {out / 'ca.pem'} and a host's own <identity>.pem/.key to each host; "
          f"{out / 'ca.key'} stays here")
    return 0


def _add_scenario_args(p) -> None:
    p.add_argument("--scenario", choices=[params.SINGLE, params.MULTI], default=None,
                   help="which setup of the paper (default: multi, or the scenario file's)")
    p.add_argument("--scenario-file", help="TOML/JSON scenario (see deploy/scenarios/)")
    p.add_argument("--targets", type=int, help="number of sources (multi)")
    p.add_argument("--agents", type=int, help="number of explorers (multi; default 4)")
    p.add_argument("--seed", type=int, help="run seed (default 0)")
    p.add_argument("--duration", type=float,
                   help="sim seconds: run length (multi, default 1000) or time limit (single)")
    p.add_argument("--control-period", type=int, metavar="MS",
                   help="control period in ms, a whole number of 1 ms physics steps (default 10)")
    p.add_argument("--doa-noise", choices=params.SAMPLERS, help="DoA noise sampler")
    p.add_argument("--sigma-d2", type=float, help="step noise variance σ_d² (single)")
    p.add_argument("--k-theta", type=float, help="DoA concentration k_θ (single)")


def make_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="soundseek", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("run", help="run one scenario end to end and write summary.json")
    _add_scenario_args(p)
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--bus", choices=["memory", "zenoh"], default="memory",
                   help="memory: all nodes in this process; zenoh: one OS process each")
    p.add_argument("--run", default="local", help="run name (the key prefix)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="(zenoh) also make the run reachable on this endpoint")
    p.add_argument("--clock", choices=["lockstep", "realtime"], default="lockstep",
                   help="(zenoh) lockstep: deterministic; realtime: wall-clock paced")
    p.add_argument("--speed", type=float, default=1.0, help="(realtime) sim/wall ratio (default 1)")
    p.add_argument("--deadline", type=float, default=5.0,
                   help="(zenoh, lockstep) wall seconds before a silent agent is braked "
                        "(default 5)")
    p.add_argument("--faults", metavar="FILE.toml", help="communication faults to inject")
    p.add_argument("--gs-priority", choices=PRIORITIES, default="low",
                   help="(zenoh) CPU priority of the ground-station process (default low: "
                        "nice 19, so that on a shared machine the log takes the CPU time the "
                        "lockstep leaves; see `soundseek ground-station --help`)")
    p.add_argument("--agent-priority", choices=PRIORITIES, default=None,
                   help="(zenoh) CPU priority of the agent processes (default: normal with "
                        "the lockstep clock; low with the realtime clock, so that the world, "
                        "which is the clock, never waits for a core behind agents that cannot "
                        "keep up)")
    p.add_argument("--secure", action="store_true",
                   help="(zenoh) mutual TLS and the router's access control, each process "
                        "with its own certificate (see deploy/secure/README.md)")
    p.add_argument("--certs", metavar="DIR",
                   help="(implies --secure) existing certificates from `soundseek certs` "
                        "(default: new ones in OUT/secure/)")
    p.set_defaults(func=cmd_run)

    for name, helptext in (("world", "the world process (bodies, sources, acoustics, clock)"),
                           ("agent", "one agent process"),
                           ("ground-station", "the ground-station process (log, summary)")):
        p = sub.add_parser(name, help=helptext)
        _add_scenario_args(p)
        zconfig.add_zenoh_args(p)
        p.add_argument("--run", default="local", help="run name (the key prefix)")
        p.add_argument("--faults", metavar="FILE.toml", help="communication faults to inject")
        if name == "agent":
            p.add_argument("--id", type=int, required=True, help="agent id, 0-based")
        if name == "world":
            p.add_argument("--join-timeout", type=float, default=30.0,
                           help="wall seconds to wait at start for every expected agent (and "
                                "the ground station) before giving up, naming the missing ones "
                                "(default 30)")
            p.add_argument("--deadline", type=float, default=5.0,
                           help="(lockstep) wall seconds a tick waits for a live agent's "
                                "command before braking that agent (default 5)")
            p.add_argument("--no-wait-gs", action="store_true",
                           help="start without a ground station")
            p.add_argument("--clock", choices=["lockstep", "realtime"], default="lockstep",
                           help="lockstep (default): a period advances when every live agent's "
                                "command has come; realtime: wall-clock paced")
            p.add_argument("--speed", type=float, default=1.0,
                           help="(realtime) sim/wall ratio (default 1)")
        if name == "ground-station":
            p.add_argument("--out", required=True, help="directory for run.mcap and summary.json")
        p.add_argument("--priority", choices=PRIORITIES, default="normal",
                       help="CPU priority of this process: normal; low (nice 19); idle "
                            "(Linux SCHED_IDLE: only CPU time nothing else wants). On a shared "
                            "machine a ground station at low priority slows the lockstep down "
                            "less, and agents at low priority let a realtime world keep its "
                            "pace")
        p.set_defaults(func=cmd_process, process=name)

    p = sub.add_parser("router", help="a Zenoh router for deployments across machines")
    zconfig.add_zenoh_args(p)
    p.add_argument("--run", dest="acl_run", action="append", metavar="NAME",
                   help="(with --certs) run name the access control is written for "
                        "(repeatable; default local)")
    p.add_argument("--agents", dest="acl_agents", type=int, default=4, metavar="N",
                   help="(with --certs) agents 0..N-1 get an identity in the access control "
                        "(default 4)")
    p.set_defaults(func=cmd_router)

    p = sub.add_parser("certs", help="a development CA and one certificate per process "
                                     "(mutual TLS, see deploy/secure/README.md)")
    p.add_argument("--out", default="deploy/secure/certs",
                   help="directory for the CA, certificates and keys (default "
                        "deploy/secure/certs, git-ignored); kept ones are reused")
    p.add_argument("--agents", type=int, default=4, metavar="N",
                   help="identities agent-0 .. agent-(N-1) (default 4)")
    p.add_argument("--ip", action="append", metavar="IP",
                   help="another address of the router for its certificate (repeatable; "
                        "127.0.0.1 is always in)")
    p.add_argument("--dns", action="append", metavar="NAME",
                   help="another DNS name of the router for its certificate (repeatable; "
                        "localhost is always in)")
    p.add_argument("--days", type=int, default=365, help="validity (default 365)")
    p.add_argument("--force", action="store_true",
                   help="make a new CA and new certificates even if valid ones exist")
    p.add_argument("--run", default="local",
                   help="run name of the Zenoh configs written to OUT/zenoh/ (default local)")
    p.add_argument("--router-host", default="127.0.0.1",
                   help="router address in the client configs of OUT/zenoh/ (default 127.0.0.1)")
    p.add_argument("--port", type=int, default=7447, help="router port in OUT/zenoh/ configs")
    p.set_defaults(func=cmd_certs)

    p = sub.add_parser("table1", help="the paper's Table 1 (convergence time)")
    p.add_argument("--out", required=True, help="directory for table1.csv")
    p.add_argument("--seeds", type=int, default=1, help="seeds per cell (default 1)")
    p.add_argument("--cells", help="S2:K,... (default: all 15 cells of the paper)")
    p.add_argument("--doa-noise", choices=params.SAMPLERS, default="wrapped-normal")
    p.add_argument("--jobs", type=int, default=None, help="processes (default: all cores)")
    p.add_argument("--time-limit", type=float, default=2e4, help="sim seconds per run")
    p.set_defaults(func=cmd_table1)

    p = sub.add_parser("table2", help="the paper's Table 2 (located targets)")
    p.add_argument("--out", required=True, help="directory for table2.csv")
    p.add_argument("--runs", type=int, default=10, help="seeds per number of targets (default 10)")
    p.add_argument("--targets", default="3-8", help="N or A-B (default 3-8)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first run")
    p.add_argument("--jobs", type=int, default=None, help="processes (default: all cores)")
    p.set_defaults(func=cmd_table2)

    p = sub.add_parser("robustness", help="located targets under peer-link loss and partitions")
    p.add_argument("--out", required=True, help="directory for robustness.csv and .png")
    p.add_argument("--runs", type=int, default=10, help="seeds per configuration (default 10)")
    p.add_argument("--targets", type=int, default=5, help="sources per run (default 5)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first run")
    p.add_argument("--jobs", type=int, default=None, help="processes (default: all cores)")
    p.set_defaults(func=cmd_robustness)

    p = sub.add_parser("plot", help="draw the paper's figures from a run's log")
    p.add_argument("log", help="RUN.mcap or a run directory")
    p.add_argument("--out", required=True, help="directory for the figures (PNG)")
    p.set_defaults(func=cmd_plot)
    return ap


def main(argv=None) -> int:
    args = make_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())

"""Ground-station throughput: a real ``soundseek ground-station`` process fed over Zenoh (loopback).

The messages are a real run's: an in-memory multi-source run (``--agents`` explorers, 10 ms control
period) is captured once (every valid message in the order the ground station got it, cached in
the temp directory), then published again, as fast as Zenoh takes them or at ``--rate`` messages
per second, from ``--publishers`` processes (each owns a share of the keys, so every key keeps its
order; the world's end and the agents' final states go last, from this process). The ground station
is the CLI process (``python -m soundseek ground-station``, Zenoh peer listening on
``tcp/127.0.0.1:<free port>``, multicast scouting off) with its normal recorder: it validates,
counts and records everything (raw channels and the derived Foxglove channels) to ``run.mcap``.

The rate is (messages) / (time from the first publish to ``summary.json`` appearing), which
includes validation, the MCAP log with its periodic fsync, and closing it; also reported: how long
after the last publish the station was done (its backlog), and the station's CPU time per message
(all its threads: Zenoh's, the log's compressor, the Python loop), from ``/proc``. The run is a pass when
every key's counts match (received == sent, missed == 0, rejected == 0). The median of
``--repeats`` runs is reported; ``--min-rate`` (default 50000) sets the exit status.

    python benchmarks/bench_ground_station.py                 # flood, 3 repeats
    python benchmarks/bench_ground_station.py --rate 50000    # paced: does it keep up?
"""

from __future__ import annotations

import argparse
import collections
import hashlib
import json
import os
import pickle
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from common import LiveWatcher, free_port  # noqa: E402  (this folder is on sys.path)

from soundseek.core import wire  # noqa: E402
from soundseek.core.params import Scenario  # noqa: E402
from soundseek.runtime.engines.replay import capture_run, publish  # noqa: E402
from soundseek.runtime.transport.zconfig import free_tcp_endpoint, make_config  # noqa: E402
from soundseek.runtime.transport.zenoh_bus import ZenohBus  # noqa: E402

RUN = "bench"


def scenario_for(agents: int, messages: int, seed: int = 0) -> Scenario:
    per_sim_second = agents * (100 + 100 + 10) + 12  # sense + cmd + status per agent, world state
    duration = max(5.0, round(messages / per_sim_second + 1.0))
    return Scenario().replace(seed=seed, multi__n_agents=agents, multi__duration=float(duration))


def load_messages(s: Scenario) -> tuple:
    tag = hashlib.sha256(s.to_json().encode()).hexdigest()[:16]
    cache = Path(tempfile.gettempdir()) / f"soundseek-gs-bench-{tag}.pkl"
    if cache.exists():
        with open(cache, "rb") as fh:
            return pickle.load(fh)
    t0 = time.monotonic()
    msgs, summary = capture_run(s, RUN)
    print(
        f"captured {len(msgs)} messages of a {s.multi.n_agents}-agent run in "
        f"{time.monotonic() - t0:.1f} s",
        flush=True,
    )
    with open(cache, "wb") as fh:
        pickle.dump((msgs, summary["messages"]), fh)
    return msgs, summary["messages"]


_PUBLISHER = textwrap.dedent("""
    import pickle, sys, time
    sys.path.insert(0, sys.argv[1])
    from soundseek.runtime.engines.replay import publish
    from soundseek.runtime.transport.zconfig import make_config
    from soundseek.runtime.transport.zenoh_bus import ZenohBus
    endpoint, path, token = sys.argv[2], sys.argv[3], sys.argv[4]
    with open(path, "rb") as fh:
        msgs, rate = pickle.load(fh)
    with ZenohBus(make_config("peer", connect=[endpoint])) as bus:
        bus.watch_alive(token)
        while True:                       # the parent's go signal: its token
            d = bus.recv(30)
            if d is None:
                sys.exit("no go signal")
            if d.kind == "alive":
                break
        publish(bus, msgs, rate=rate)
        print("done", flush=True)
        sys.stdin.read()                  # keep the session up until the parent says so
""")


def cpu_seconds(pid: int, thread: bool = False):
    """User + system CPU seconds of a live process (or of its main thread), from Linux /proc."""
    path = f"/proc/{pid}/task/{pid}/stat" if thread else f"/proc/{pid}/stat"
    try:
        fields = Path(path).read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def one_run(
    msgs: list,
    sent: dict,
    s: Scenario,
    workdir: Path,
    *,
    rate=None,
    publishers: int = 1,
    live: bool = False,
) -> dict:
    out = workdir / "gs"
    out.mkdir(parents=True, exist_ok=True)
    for name in ("summary.json", "run.mcap"):
        if (out / name).exists():
            (out / name).unlink()
    scen = workdir / "scenario.json"
    scen.write_text(json.dumps(s.to_dict()))
    endpoint = free_tcp_endpoint()
    live_args, watcher = [], None
    if live:  # the live view on, with one real client subscribed to the scene, /tf and /log
        port = free_port()
        live_args = ["--live", f"127.0.0.1:{port}"]
    gs = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "soundseek",
            "ground-station",
            "--scenario-file",
            str(scen),
            "--run",
            RUN,
            "--mode",
            "peer",
            "--listen",
            endpoint,
            "--out",
            str(out),
            *live_args,
        ],
        cwd=str(REPO),
        stdout=subprocess.DEVNULL,
        stderr=open(workdir / "gs.log", "wb"),
    )
    procs = []
    try:
        bus = ZenohBus(make_config("peer", connect=[endpoint]))
        with bus:
            bus.watch_alive(wire.prefix(RUN) + "/alive/gs/**")
            deadline = time.monotonic() + 30
            while True:
                d = bus.recv(1.0)
                if d is not None and d.kind == "alive":
                    break
                if time.monotonic() > deadline or gs.poll() is not None:
                    raise RuntimeError(
                        f"the ground station did not come up; see {workdir / 'gs.log'}"
                    )
            if live:
                watcher = LiveWatcher(port)
                if not watcher.subscribed.wait(120) or watcher.error:
                    raise RuntimeError(f"the live client failed: {watcher.error}")
            cpu0, main0 = cpu_seconds(gs.pid), cpu_seconds(gs.pid, thread=True)
            end_kinds = ("world_end", "final")
            tail = [m for m in msgs if wire.kind_of_key(RUN, m[0])[0] in end_kinds]
            body = [m for m in msgs if wire.kind_of_key(RUN, m[0])[0] not in end_kinds]
            if publishers <= 1:
                t0 = publish(bus, body, rate=rate)
            else:
                shares = collections.defaultdict(list)
                for m in body:
                    shares[int(hashlib.md5(m[0].encode()).hexdigest(), 16) % publishers].append(m)
                token = f"bench/go/{os.getpid()}"
                for i in range(publishers):
                    path = workdir / f"pub{i}.pkl"
                    with open(path, "wb") as fh:
                        pickle.dump((shares[i], rate / publishers if rate else None), fh)
                    procs.append(
                        subprocess.Popen(
                            [
                                sys.executable,
                                "-c",
                                _PUBLISHER,
                                str(REPO),
                                endpoint,
                                str(path),
                                token,
                            ],
                            stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE,
                            text=True,
                        )
                    )
                time.sleep(2.0)  # let the publishers connect and watch the token
                t0 = time.monotonic()
                bus.declare_token(token)
                for p in procs:
                    if p.stdout.readline().strip() != "done":
                        raise RuntimeError("a publisher failed")
            publish(bus, tail)
            t_pub = time.monotonic()
            summary_path = out / "summary.json"
            deadline = time.monotonic() + 120
            while not summary_path.exists():
                if time.monotonic() > deadline or gs.poll() not in (None, 0):
                    raise RuntimeError(f"no summary; see {workdir / 'gs.log'}")
                time.sleep(0.002)
            t_end = time.monotonic()
            cpu1, main1 = cpu_seconds(gs.pid), cpu_seconds(gs.pid, thread=True)
            for p in procs:
                p.stdin.close()
        gs.wait(30)
    finally:
        if watcher is not None:
            watcher.stop()
        for p in procs:
            if p.poll() is None:
                p.kill()
        if gs.poll() is None:
            gs.kill()
            gs.wait()
    time.sleep(0.05)
    summary = json.loads((out / "summary.json").read_text())
    got = summary["messages"]
    ok = set(got) == set(sent) and all(
        got[k]["received"] == sent[k]["received"]
        and got[k]["missed"] == 0
        and got[k]["rejected"] == 0
        for k in sent
    )
    n = len(msgs)
    cpu = (cpu1 - cpu0) / n * 1e6 if cpu0 is not None and cpu1 is not None else float("nan")
    main = (main1 - main0) / n * 1e6 if main0 is not None and main1 is not None else float("nan")
    return {
        "messages": n,
        "seconds": t_end - t0,
        "rate": n / (t_end - t0),
        "lag": t_end - t_pub,
        "cpu_us": cpu,
        "main_us": main,
        "publish_rate": len(body) / max(t_pub - t0, 1e-9),
        "counts_ok": ok,
        "received": summary["messages_total"]["received"],
        "missed": summary["messages_total"]["missed"],
        "rejected": summary["messages_total"]["rejected"],
        "mcap_bytes": (out / "run.mcap").stat().st_size,
        "live": live,
        "live_frames": watcher.frames if watcher is not None else None,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=8, help="explorers in the captured run")
    ap.add_argument("--messages", type=int, default=300_000, help="about this many messages")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--rate", type=float, default=None, help="pace the publishers (msgs/s)")
    ap.add_argument("--publishers", type=int, default=1, help="publisher processes")
    ap.add_argument("--min-rate", type=float, default=50_000.0)
    ap.add_argument(
        "--live",
        choices=("off", "on", "pairs"),
        default="off",
        help="the station's live view (--live) with one real Foxglove client: off, on, or "
        "pairs (each repeat runs without, then with it, back to back)",
    )
    ap.add_argument("--json", help="also write the results here")
    args = ap.parse_args(argv)
    load_start = " ".join(f"{x:.2f}" for x in os.getloadavg())
    s = scenario_for(args.agents, args.messages)
    msgs, sent = load_messages(s)
    kinds = collections.Counter(wire.kind_of_key(RUN, k)[0] for k, _ in msgs)
    size = sum(len(p) for _, p in msgs) / len(msgs)
    print(
        f"{len(msgs)} messages ({dict(kinds)}), mean {size:.0f} bytes; "
        f"{'flood' if not args.rate else f'paced at {args.rate:.0f}/s'}, "
        f"{args.publishers} publisher(s); load average {os.getloadavg()[0]:.2f}",
        flush=True,
    )
    rows = []
    with tempfile.TemporaryDirectory(prefix="soundseek-gs-bench-") as tmp:
        plan = {"off": [False], "on": [True], "pairs": [False, True]}[args.live]
        for i in range(args.repeats):
            for live in plan:
                r = one_run(
                    msgs,
                    sent,
                    s,
                    Path(tmp) / f"r{i}{'-live' if live else ''}",
                    rate=args.rate,
                    publishers=args.publishers,
                    live=live,
                )
                rows.append(r)
                print(
                    f"run {i + 1}{' live' if live else ''}: {r['rate']:9.0f} msgs/s ({r['messages']} in {r['seconds']:.2f} s; "
                    f"published at {r['publish_rate']:.0f}/s; done {r['lag']:.2f} s after the last "
                    f"publish; GS CPU {r['cpu_us']:.1f} µs/msg, main thread {r['main_us']:.1f}), "
                    f"received {r['received']}, missed "
                    f"{r['missed']}, rejected {r['rejected']}, counts "
                    f"{'match' if r['counts_ok'] else 'DO NOT MATCH'}, "
                    f"log {r['mcap_bytes'] / 1e6:.1f} MB"
                    + (f", the live client got {r['live_frames']} frames" if live else ""),
                    flush=True,
                )
    ok = all(r["counts_ok"] for r in rows)
    groups = {}
    for live in (False, True):
        part = [r for r in rows if r["live"] is live]
        if not part:
            continue
        g = groups["live" if live else "off"] = {
            "median_rate": statistics.median(r["rate"] for r in part),
            "median_cpu_us": statistics.median(r["cpu_us"] for r in part),
            "median_main_us": statistics.median(r["main_us"] for r in part),
            "zero_loss": all(r["counts_ok"] for r in part),
        }
        print(
            f"{'with the live view and a client' if live else 'median'}: "
            f"{g['median_rate']:.0f} msgs/s over {len(part)} runs (GS CPU per message "
            f"{g['median_cpu_us']:.1f} µs in all its threads, {g['median_main_us']:.1f} µs in "
            f"its main thread); zero loss: {'yes' if g['zero_loss'] else 'NO'}; target "
            f"{args.min_rate:.0f}: "
            f"{'met' if g['median_rate'] >= args.min_rate and g['zero_loss'] else 'NOT met'}"
        )
    if len(groups) == 2:
        ratios = [b["rate"] / a["rate"] for a, b in zip(rows[::2], rows[1::2])]
        print(f"live/off rate per pair: {', '.join(f'{x:.2f}' for x in ratios)}")
    first = next(iter(groups.values()))
    med, med_cpu, med_main = first["median_rate"], first["median_cpu_us"], first["median_main_us"]
    met = ok and all(g["median_rate"] >= args.min_rate for g in groups.values())
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
                    "agents": args.agents,
                    "messages": len(msgs),
                    "mean_bytes": size,
                    "kinds": dict(kinds),
                    "rate": args.rate,
                    "publishers": args.publishers,
                    "min_rate": args.min_rate,
                    "runs": rows,
                    "median_rate": med,
                    "median_cpu_us": med_cpu,
                    "median_main_us": med_main,
                    "zero_loss": ok,
                    "met": bool(met),
                    "groups": groups,
                    "load_start": load_start,
                    "load_end": " ".join(f"{x:.2f}" for x in os.getloadavg()),
                },
                indent=1,
            )
        )
    return 0 if met else 1


if __name__ == "__main__":
    sys.exit(main())

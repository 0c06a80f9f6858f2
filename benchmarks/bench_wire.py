"""The wire contract's decode and encode on the lockstep's critical path: today's msgspec
declaration (``soundseek/core/wire.py``) against the hand-written codecs it replaced.

The old codecs are loaded from git (``--base``, default 8766a0a: ``wire.py``, ``fastwire.py``,
``msgscan.py``, ``msgwrite.py`` of that commit, imported from a temporary directory), so both
run in this one process on the same bytes. The messages are real: an in-memory run of the
multi-source scenario (4 explorers) and one of the formation, 10 ms period, captured with the
current code; each case takes a message from the middle of its run. Timed with ``timeit``, the
variants of a case interleaved in each of ``--repeats`` rounds; the median per call in µs.

* decode — ``old fast``: ``fastwire.decode_on_key`` (the compiled scanners; what the world and the
  agents used), ``old gs``: the same with ``full=False`` (the ground station's: a sense is
  validated, only its header built), ``new``: ``wire.decode_on_key``; for a sense also ``new +
  arrays``: with the conversions an agent makes (``np.asarray`` of mics and track, and rel);
* encode — the senses of one period to 4 agents from the world's arrays (``old``: one
  ``msgwrite.SenseWriter.sense`` per agent; ``new``: the period's rows packed at once by
  ``wire.packed_rows``, then ``wire.pack`` of each agent's ``Sense``, as ``world/node.py``
  does), a cmd (``old``: ``wire.encode`` with msgpack-python; ``new``: ``wire.encode``).

With ``--nodes R`` it also measures what decides: the CPU per tick of the world and of agent 0
(``bench_lockstep.inprocess_costs``: a captured in-memory run replayed through the nodes' receive
path, warm) and per message of the ground station (a captured run fed to ``handle_raw``, no log),
in-process, for the multi-source scenario with 4 and 32 explorers and the formation, 10 ms: R
rounds, alternating a checkout of ``--base`` (``git archive``) and this tree, medians.

    python benchmarks/bench_wire.py                 # 9 rounds
    python benchmarks/bench_wire.py --repeats 21 --nodes 3 --json out.json
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import timeit
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "benchmarks"))

import numpy as np  # noqa: E402
from common import loadavg  # noqa: E402

_OLD = ("wire", "msgscan", "fastwire", "msgwrite")


def old_codecs(base: str) -> dict:
    """The modules of ``_OLD`` at commit ``base``, importable side by side with today's."""
    d = Path(tempfile.mkdtemp(prefix="bench_wire_"))
    for name in _OLD:
        src = subprocess.run(
            ["git", "-C", str(REPO), "show", f"{base}:soundseek/core/{name}.py"],
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        for other in _OLD:
            src = src.replace(
                f"from soundseek.core import {other}\n", f"import _old_{other} as {other}\n"
            )
        (d / f"_old_{name}.py").write_text(src)
    sys.path.insert(0, str(d))
    import importlib

    return {name: importlib.import_module(f"_old_{name}") for name in _OLD}


def messages() -> dict:
    """kind -> (key, payload) from the middle of a real run (sense: multi and single)."""
    from bench_lockstep import lockstep_scenario

    from soundseek.core import wire
    from soundseek.runtime.engines.replay import capture_run

    out = {}
    for scen in ("multi", "single"):
        msgs, _ = capture_run(lockstep_scenario(4, 10, 200, scen), run="local")
        for key, payload in msgs[len(msgs) // 2 :]:
            kind = wire.kind_of_key("local", key)[0]
            name = f"sense ({scen})" if kind == "sense" else kind
            out.setdefault(name, (key, payload))
    return out


def time_cases(cases: dict, repeats: int, number: int) -> dict:
    """case -> variant -> median µs per call (variants interleaved in each round)."""
    out = {}
    for case, variants in cases.items():
        for fn in variants.values():
            fn()  # warm (and compile)
        runs = {v: [] for v in variants}
        for _ in range(repeats):
            for v, fn in variants.items():
                runs[v].append(timeit.timeit(fn, number=number) / number * 1e6)
        out[case] = {v: statistics.median(r) for v, r in runs.items()}
    return out


def decode_cases(old: dict, msgs: dict) -> dict:
    from soundseek.core import wire

    fast = old["fastwire"]
    cases = {}
    for name, (key, p) in msgs.items():
        if name.split()[0] not in ("sense", "cmd", "status", "reading"):
            continue
        assert fast.decode_on_key("local", key, p) and wire.decode_on_key("local", key, p)
        v = {
            "old fast": lambda k=key, p=p: fast.decode_on_key("local", k, p),
            "old gs": lambda k=key, p=p: fast.decode_on_key("local", k, p, full=False),
            "new": lambda k=key, p=p: wire.decode_on_key("local", k, p),
        }
        if name.startswith("sense"):

            def arrays(k=key, p=p):
                m = wire.decode_on_key("local", k, p)
                return np.asarray(m.mics), np.asarray(m.track), m.rel and np.asarray(m.rel)

            v["new + arrays"] = arrays
        cases[f"decode {name}"] = v
    return cases


def period_writers(old: dict, m, n: int = 4) -> dict:
    """The senses of one period to ``n`` agents from the world's arrays (each agent given the
    values of the sense ``m``), written as the world at ``--base`` did (one compiled call per
    sense) and as it does now (``wire.packed_rows`` of the period's arrays, then ``wire.pack``
    of each agent's ``Sense``)."""
    from soundseek.core import wire

    mics = np.repeat(np.array(m.mics)[:, None, :], n, axis=1)  # (steps, agents, 6)
    track = np.repeat(np.array(m.track)[:, None, :], n, axis=1)
    pos, vel = np.repeat([m.p], n, axis=0), np.repeat([m.vel], n, axis=0)
    live, live_arr = list(range(n)), np.arange(n, dtype=np.int64)
    rel = np.array(m.rel) if m.rel else None
    ms = np.array(m.map_seq or [], dtype=np.int64).reshape(-1, 2)
    w = old["msgwrite"].SenseWriter(len(mics), n, m.fp)
    assert w.compiled, "the old compiled sense writer is off"

    def period_old():
        return [
            w.sense(
                m.seq,
                m.t,
                m.tick,
                pos[a],
                vel[a],
                mics[:, a],
                track[:, a],
                live_arr,
                None if rel is not None else ms,
                rel,
            )
            for a in live
        ]

    def period_new():
        p, v = pos.tolist(), vel.tolist()
        mi, tr = wire.packed_rows(mics.swapaxes(0, 1)), wire.packed_rows(track.swapaxes(0, 1))
        rl = (
            wire.packed_rows(np.repeat(rel[None], n, axis=0))
            if rel is not None
            else [wire.UNSET] * n
        )
        map_seq = wire.UNSET if rel is not None else ms.tolist()
        return [
            wire.pack(
                wire.Sense(
                    v=wire.VERSION,
                    sender="world",
                    seq=m.seq,
                    t=m.t,
                    tick=m.tick,
                    fp=m.fp,
                    p=p[a],
                    vel=v[a],
                    mics=mi[a],
                    track=tr[a],
                    live=live,
                    rel=rl[a],
                    map_seq=map_seq,
                )
            )
            for a in live
        ]

    assert [wire.decode(b) for b in period_old()] == [wire.decode(b) for b in period_new()]
    return {"old": period_old, "new": period_new}


def encode_cases(old: dict, msgs: dict) -> dict:
    from soundseek.core import wire

    cases = {
        f"encode 4 senses {name[6:]}": period_writers(old, wire.decode_on_key("local", *msgs[name]))
        for name in ("sense (multi)", "sense (single)")
    }
    c = wire.decode_on_key("local", *msgs["cmd"])
    fields = dict(tick=c.tick, u=list(c.u), mode=c.mode, map_seq=c.map_seq)
    cases["encode cmd"] = {
        "old": lambda: old["wire"].encode("cmd", c.sender, c.seq, c.t, **fields),
        "new": lambda: wire.encode("cmd", c.sender, c.seq, c.t, **fields),
    }
    return cases


def node_costs() -> dict:
    """config -> {"world", "agent": CPU µs per tick, "gs": CPU µs per message}, this process's
    tree (``--costs-of`` puts another one first on ``sys.path``)."""
    import time

    from bench_lockstep import inprocess_costs, lockstep_scenario

    from ground_station.node import GroundStation
    from soundseek.runtime.engines.replay import capture_run

    out = {}
    for kind, n in (("multi", 4), ("multi", 32), ("single", 4)):
        res = inprocess_costs(n, 10, 300, kind)
        s = lockstep_scenario(n, 10, 300, kind)
        msgs, _ = capture_run(s, run="local")
        for _pass in range(2):  # (the first warms)
            gs = GroundStation(s, "local")
            t0 = time.thread_time()
            for key, payload in msgs:
                gs.handle_raw(key, payload)
            res["gs"] = (time.thread_time() - t0) / len(msgs) * 1e6
        assert gs.done and gs.summary["messages_total"]["rejected"] == 0
        out[f"{kind}-{n}"] = res
    return out


def compare_nodes(base: str, rounds: int) -> dict:
    """tree ("base", "new") -> config -> measure -> median over ``rounds`` alternating runs."""
    d = Path(tempfile.mkdtemp(prefix="bench_wire_base_"))
    subprocess.run(f"git -C {REPO} archive {base} | tar -x -C {d}", shell=True, check=True)
    runs: dict = {"base": [], "new": []}
    for _ in range(rounds):
        for tree, root in (("base", d), ("new", REPO)):
            res = subprocess.run(
                [sys.executable, __file__, "--costs-of", str(root)],
                cwd=root,
                check=True,
                capture_output=True,
                text=True,
            )
            runs[tree].append(json.loads(res.stdout.strip().splitlines()[-1]))
    return {
        tree: {
            cfg: {k: statistics.median(r[cfg][k] for r in rs) for k in rs[0][cfg]} for cfg in rs[0]
        }
        for tree, rs in runs.items()
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--base", default="8766a0a", help="the commit of the old codecs")
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--number", type=int, default=2000, help="calls per timing")
    ap.add_argument(
        "--nodes",
        type=int,
        default=0,
        metavar="R",
        help="also the nodes' CPU per tick, base against this tree, R rounds",
    )
    ap.add_argument("--costs-of", help=argparse.SUPPRESS)  # (one tree's node costs, as JSON)
    ap.add_argument("--json", help="also write the medians here")
    args = ap.parse_args(argv)
    if args.costs_of:
        sys.path[:0] = [args.costs_of, str(Path(args.costs_of) / "benchmarks")]
        print(json.dumps(node_costs()))
        return 0
    print(f"load average at the start: {loadavg()}")
    old = old_codecs(args.base)
    msgs = messages()
    cases = {**decode_cases(old, msgs), **encode_cases(old, msgs)}
    result = time_cases(cases, args.repeats, args.number)
    print(
        f"\n| case | bytes | {' | '.join(['old fast', 'old gs', 'old', 'new', 'new + arrays'])} |"
    )
    print("|---|---|---|---|---|---|---|")
    for case, res in result.items():
        name = case.split(" ", 1)[1]
        size = len(msgs[name][1]) if name in msgs else ""  # (bytes of one message)
        cols = [
            f"{res[v]:.2f}" if v in res else ""
            for v in ("old fast", "old gs", "old", "new", "new + arrays")
        ]
        print(f"| {case} | {size} | {' | '.join(cols)} |")
    print(
        f"\nmedians of {args.repeats} rounds of {args.number} calls, µs per call; "
        f"load average: {loadavg()}"
    )
    if args.nodes:
        nodes = result["nodes"] = compare_nodes(args.base, args.nodes)
        print("\n| config | world µs/tick (base → new) | agent 0 µs/tick | ground station µs/msg |")
        print("|---|---|---|---|")
        for cfg, b in nodes["base"].items():
            n = nodes["new"][cfg]
            print(
                f"| {cfg} | "
                + " | ".join(f"{b[k]:.1f} → {n[k]:.1f}" for k in ("world", "agent", "gs"))
                + " |"
            )
        print(f"\nmedians of {args.nodes} alternating rounds; load average at the end: {loadavg()}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Make ``tests/data/wire_corpus.msgpack.gz``: wire messages with today's accept/reject verdicts.

The corpus pins down what today's contract (:mod:`soundseek.wire`) accepts and rejects, so that a
rewrite of the contract can be proved to give the same verdicts (``tests/test_wire_corpus.py``):

* real messages, captured from two in-memory runs (``soundseek.engine.run_memory``) with the
  faults plan ``deploy/faults/bursty-partition-kill.toml`` (bursty loss, a partition, agent 2
  killed and restarted): a single-source run (the plan's times scaled to fit its 15 s) and a
  multi-source run (the plan as shipped). Every publication is captured (``MemoryBus.publish``),
  and the query replies: those of the rejoin (``MemoryBus.query``) and, every few thousand
  publications, what every queryable would answer then (map replicas, formation states).
  Large kinds are subsampled (at most :data:`REAL_PER_RUN` per kind and run).
* a few valid messages made with ``wire.encode`` where a run has too few (``log``,
  ``world_end``);
* seeded mutations of those (:data:`PER_GROUP` per kind, and per reply kind): fields dropped,
  added, renamed, repeated, retyped, set to NaN/±inf, huge, at and just beyond each bound;
  arrays ragged, empty, of the wrong row length, too long; header fields (version, kind, sender,
  seq, t) changed; other valid msgpack encodings of the same values (map16/32, str8, float32,
  wide ints); trailing bytes, truncations, byte flips, non-map payloads; and the keys changed
  (another kind's key, another agent's, odd agent ids, another run).

Each case records the decode call (``"on_key"``, or ``"reply"`` with its reply kind), the run
name, the key, the payload, today's verdict, the decoded document as plain Python (numpy arrays
as nested lists) when accepted, and today's error text when rejected (informational). A case
where today's code raises something other than :class:`soundseek.wire.WireError` has that
exception's class name in ``"raises"`` (and counts as rejected).

Run from the repository root: ``python tests/data/make_wire_corpus.py``. The output is a pure
function of the code (same seeds, same runs, same bytes).
"""
from __future__ import annotations

import collections
import gzip
import math
import random
import re
import struct
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import msgpack  # noqa: E402
import numpy as np  # noqa: E402

from soundseek import bus as busmod  # noqa: E402
from soundseek import engine, fastwire, wire  # noqa: E402
from soundseek.faults import parse_faults  # noqa: E402
from soundseek.params import Scenario, paper_single, toml_loads  # noqa: E402

OUT = ROOT / "tests" / "data" / "wire_corpus.msgpack.gz"
FAULTS = ROOT / "deploy" / "faults" / "bursty-partition-kill.toml"
SEED = 20240611
REAL_PER_RUN = 150          #: real messages kept per kind and run (and per reply kind)
PER_GROUP = 1250            #: mutated cases per kind (on_key) and per reply kind
SNAPSHOT_EVERY = 4000       #: publications between two samplings of every queryable
RUN_SINGLE, RUN_MULTI = "corpus-single", "corpus-multi"
C = wire.MAX_COORD
nxt = math.nextafter


# ---------------------------------------------------------------- capture
def capture(scenario, run: str, faults) -> list:
    """Every publication and query reply of one in-memory run: [(call, reply_kind, key, bytes)]."""
    out = []
    providers = []          # (bus, key, provider, kind)
    count = [0]
    orig_publish, orig_query, orig_serve = (busmod.MemoryBus.publish, busmod.MemoryBus.query,
                                            busmod.MemoryBus.serve)

    def publish(self, key, payload):
        out.append(("on_key", None, key, bytes(payload)))
        count[0] += 1
        if count[0] % SNAPSHOT_EVERY == 0:
            for b, k, provider, kind in providers:
                if not b.closed:
                    reply = provider(k)
                    if reply is not None:
                        out.append(("reply", kind, k, bytes(reply)))
        return orig_publish(self, key, payload)

    def reply_kind(keyexpr):
        return "map" if "/map/replica/" in keyexpr else "fstate"

    def query(self, keyexpr, timeout=1.0):
        replies = orig_query(self, keyexpr, timeout)
        for k, p in replies:
            out.append(("reply", reply_kind(keyexpr), k, bytes(p)))
        return replies

    def serve(self, keyexpr, provider):
        providers.append((self, keyexpr, provider, reply_kind(keyexpr)))
        return orig_serve(self, keyexpr, provider)

    busmod.MemoryBus.publish, busmod.MemoryBus.query, busmod.MemoryBus.serve = (
        publish, query, serve)
    try:
        summary = engine.run_memory(scenario, run=run, faults=faults)
    finally:
        busmod.MemoryBus.publish, busmod.MemoryBus.query, busmod.MemoryBus.serve = (
            orig_publish, orig_query, orig_serve)
    print(f"run {run}: {len(out)} messages, digest {summary['digest'][:16]}", flush=True)
    return out


def runs() -> list:
    """(run name, captured messages) of the two runs."""
    doc = toml_loads(FAULTS.read_text())
    single = paper_single(0.01, 100.0, seed=3, time_limit=15.0).replace(
        single__target=(1.5, 2.0), physics__control_period_ms=10)
    # the shipped plan on a 15 s run: its times scaled by 1/20 (partition 5-8 s, kill at 10 s)
    sdoc = dict(doc, partition=[dict(p, start=p["start"] / 20, end=p["end"] / 20)
                                for p in doc["partition"]],
                kill=[dict(k, at=k["at"] / 20, restart_after=k["restart_after"] / 20)
                      for k in doc["kill"]])
    multi = Scenario(seed=2).replace(multi__duration=220.0, multi__n_targets=2,
                                     multi__targets=((27.0, 26.0), (-20.0, 10.0)))
    return [(RUN_SINGLE, capture(single, RUN_SINGLE, parse_faults(sdoc, 4, 15.0))),
            (RUN_MULTI, capture(multi, RUN_MULTI, parse_faults(doc, 4, 220.0)))]


def msg_kind(call, reply_kind, run, key):
    if call == "reply":
        return reply_kind
    info = wire.kind_of_key(run, key)
    return info[0] if info else None


def sample_real(rng, run, captured) -> list:
    groups = collections.defaultdict(list)
    for call, rk, key, payload in captured:
        groups[(call, msg_kind(call, rk, run, key))].append((call, rk, key, payload))
    kept = []
    for g in sorted(groups, key=str):
        items = groups[g]
        if len(items) > REAL_PER_RUN:
            n = len(items)
            idx = set(range(5)) | set(range(n - 5, n))
            idx |= set(rng.sample(range(5, n - 5), REAL_PER_RUN - len(idx)))
            items = [items[i] for i in sorted(idx)]
        kept += [dict(call=c, reply_kind=rk, run=run, key=k, payload=p, origin="real",
                      mutation=None) for c, rk, k, p in items]
        print(f"  {run} {g}: {len(groups[g])} captured, {len(items)} kept")
    return kept


# ---------------------------------------------------------------- made-up valid messages
def synthesized(rng, real: list) -> list:
    """Valid messages of kinds a run has few of (log, world_end), as the world writes them."""
    out = []
    texts = ["kill agent 2", "restart agent 2", "agent 2 joined", "agent 1 left",
             "formation leader 0 took over", "scenario fingerprint 3f2a9c0d1e", "run started",
             "ground station lost", "", "x" * 4096, "température élevée ✓", "line1\nline2"]
    for i in range(40):
        run = RUN_SINGLE if i % 2 else RUN_MULTI
        t = round(rng.uniform(0, 220.0), 2)
        out.append(dict(call="on_key", reply_kind=None, run=run, key=wire.key_world_log(run),
                        payload=wire.encode("log", "world", i + 1, t, level=i % 6,
                                            text=texts[i % len(texts)]),
                        origin="synth", mutation=None))
    ends = [c for c in real if c["key"].endswith("/world/end")]
    for i in range(20):
        base = msgpack.unpackb(ends[i % len(ends)]["payload"], raw=False)
        run = ends[i % len(ends)]["run"]
        n = len(base["bodies"])
        metrics = dict(base["metrics"])
        for k in list(metrics)[: i % (len(metrics) + 1)]:
            x = metrics[k]
            if isinstance(x, float):
                metrics[k] = x * rng.uniform(0.5, 1.5)
            elif isinstance(x, bool):
                metrics[k] = not x
            elif isinstance(x, int):
                metrics[k] = x + rng.randrange(5)
            else:
                metrics[k] = rng.choice([None, 1.5, 3, True])
        fields = dict(tick=base["tick"] + i, bodies=[[round(rng.uniform(-40, 40), 6)
                                                      for _ in range(4)] for _ in range(n)],
                      metrics=metrics, reason=wire.END_REASONS[i % 3],
                      sources=base["sources"][: 1 + i % max(1, len(base["sources"]))])
        out.append(dict(call="on_key", reply_kind=None, run=run, key=wire.key_world_end(run),
                        payload=wire.encode("world_end", "world", 1, base["t"] + i, **fields),
                        origin="synth", mutation=None))
    return out


# ---------------------------------------------------------------- field specs (today's wire.py)
INT = ("int", 0, 2 ** 62)
VEC2 = ("vec2",)
SPECS = {
    "_header": {"v": ("version",), "kind": ("kind",), "sender": ("sender",), "seq": INT,
                "t": ("num", 0.0, 1e9)},
    "sense": {"tick": INT, "fp": ("str", 64), "p": VEC2, "vel": VEC2,
              "mics": ("rows", 6, 0.0, 1e300, 1000), "track": ("rows", 2, -C, C, 1000),
              "rel": ("rows", 5, -C, C, 1024), "live": ("agents",), "map_seq": ("id_counts",)},
    "cmd": {"tick": INT, "u": VEC2, "mode": ("num", 0.0, 1.0), "map_seq": ("int", 0, 2 ** 40),
            "fmode": ("optnum", 0.0, 1.0)},
    "reading": {"tick": INT, "intens": ("rows", 0, 0.0, 1e300, 1000),
                "track": ("rows", 2, -C, C, 1000)},
    "status": {"tick": INT, "mode": ("num", 0.0, 1.0), "mu_s": ("num", -1e9, 1e9),
               "P": ("num_inf", 0.0, math.inf), "K": ("num", 0.0, math.inf),
               "mu_theta": ("num", -4.0, 4.0), "switches": INT, "role": ("enum", wire.ROLES),
               "detections": INT, "p": VEC2, "map": ("str", 64)},
    "map": {"tick": INT, "map_seq": ("int", 0, 2 ** 40), "full": ("bool",),
            "areas": ("rows", 5, -C, C, 4096), "growths": ("rows", 6, -C, C, 4096)},
    "world_state": {"tick": INT, "fp": ("str", 64), "pos": ("rows", 2, -C, C, 1024),
                    "vel": ("rows", 2, -C, C, 1024), "modes": ("modes",),
                    "sources": ("rows", 2, -C, C, 10000), "silent": ("agents",)},
    "world_end": {"tick": INT, "bodies": ("rows", 4, -C, C, 1024), "metrics": ("metrics",),
                  "reason": ("enum", wire.END_REASONS), "sources": ("rows", 2, -C, C, 10000)},
    "final": {"tick": INT, "state": ("reals", 10000), "areas": ("rows", 5, -C, C, 4096),
              "growths": ("rows", 6, -C, C, 4096), "faults": ("counts",)},
    "log": {"level": ("int", 0, 5), "text": ("str", 4096)},
    "fstate": {"tick": ("int", -1, 2 ** 62), "f": ("reals", 64), "consumed": INT},
}
OPTIONAL = {k: sorted(v) for k, v in wire._OPTIONAL.items()}   # (sorted: runs repeat)
ODD = [None, True, False, "x", "", b"\x01", [], [1.0], {}, {"a": 1}, 0, 1, -1, 0.5, 2 ** 63,
       -2 ** 63, 2 ** 64 - 1, math.nan, math.inf, -math.inf, 1e308, -0.0, 5e-324, "1.0", "1",
       [[1.0, 2.0]], msgpack.ExtType(1, b"ab"), msgpack.Timestamp(1, 0)]


def edge_values(spec, cur):
    """Values at, just inside and just beyond the bounds of a field of this spec."""
    t = spec[0]
    if t == "int":
        lo, hi = spec[1], spec[2]
        return [lo, hi, lo - 1, hi + 1, lo + 1, hi - 1, float(lo), float(lo + 1), True, False,
                -2 ** 63, 2 ** 64 - 1, 2 ** 63, str(lo), None, [lo], 1e300]
    if t in ("num", "num_inf", "optnum"):
        lo, hi = spec[1], spec[2]
        vals = [lo, hi, nxt(lo, -math.inf), nxt(hi, math.inf), nxt(lo, math.inf),
                nxt(hi, -math.inf), math.nan, math.inf, -math.inf, -0.0, True, "0.5", None,
                [0.5], 1e300, -1e300]
        vals += [int(x) for x in (lo, hi) if math.isfinite(x) and abs(x) < 2 ** 63]
        vals += [int(lo) - 1 if math.isfinite(lo) else -2 ** 63,
                 int(hi) + 1 if math.isfinite(hi) and hi < 2 ** 63 else 2 ** 64 - 1]
        return vals
    if t == "vec2":
        return [[C, -C], [nxt(C, 2 * C), 0.0], [0.0, nxt(-C, -2 * C)], [0, 1], [1.0],
                [1.0, 2.0, 3.0], [], [math.nan, 0.0], [0.0, math.inf], [True, 0.0], ["1", 0.0],
                [None, 0.0], [[0.0], 0.0], 1.0, None, {"x": 0.0, "y": 0.0}, [2 ** 64 - 1, 0],
                [-0.0, 5e-324]]
    if t == "rows":
        return rows_edges(spec, cur)
    if t == "str":
        n = spec[1]
        return ["a" * n, "a" * (n + 1), "", "é" * n, "é" * (n + 1), b"abc", 1, None, ["a"],
                "\x00", "0123456789abcdef"]
    if t == "enum":
        opts = list(spec[1])
        return opts + [o.upper() for o in opts] + [o.encode() for o in opts] + [
            "", "x" * 64, "x" * 65, 0, None, [opts[0]], opts[0] + " "]
    if t == "bool":
        return [True, False, 0, 1, "true", None, 0.0, [True]]
    if t == "agents":
        return [[], [0], [1023], [1024], [-1], list(range(1024)), list(range(1025)), [0, 0, 0],
                [True], [1.0], ["1"], [None], [[0]], 0, None, [2 ** 64 - 1], [5, 3, 1]]
    if t == "id_counts":
        return [[], [[0, 0]], [[1023, 2 ** 40 - 1]], [[1023, 2 ** 40]], [[1024, 0]], [[-1, 0]],
                [[0, -1]], [[0]], [[0, 1, 2]], [[0.0, 1]], [[0, 1.0]], [[True, 1]], [(0, 1)],
                [[0, 1]] * 1024, [[0, 1]] * 1025, [0, 1], None, {"0": 1}, [[0, 1], [0, 2]]]
    if t == "modes":
        return [[], [None], [0.0, 1.0, None], [1], [0], [nxt(1.0, 2.0)], [-0.0],
                [nxt(0.0, -1.0)], [math.nan], [True], ["0"], [[0.0]], [None] * 1024,
                [None] * 1025, None, 0.0]
    if t == "reals":
        n = spec[1]
        return [[], [math.inf], [-math.inf], [math.nan], [0] * n, [0.0] * (n + 1), [1e308],
                [True], ["1"], [None], [[1.0]], [2 ** 64 - 1], [-2 ** 63], None, 1.0,
                [1.0] * n]
    if t == "metrics":
        base = dict(cur) if isinstance(cur, dict) else {}
        k = next(iter(base), "x")
        return [{}, dict(base, **{k: math.nan}), dict(base, **{k: math.inf}),
                dict(base, **{k: "s"}), dict(base, **{k: [1]}), dict(base, **{k: {"a": 1}}),
                dict(base, **{k: 2 ** 62}), dict(base, **{k: 2 ** 62 + 1}),
                dict(base, **{k: -2 ** 62}), dict(base, **{k: -2 ** 62 - 1}),
                dict(base, **{k: None}), dict(base, **{k: True}), dict(base, **{k: b"b"}),
                {f"m{i}": i for i in range(64)}, {f"m{i}": i for i in range(65)},
                {"a" * 64: 1}, {"a" * 65: 1}, dict(base, **{"": 0}), [], None, 1]
    if t == "counts":
        return [{}, {"map": 0}, {"map": 2 ** 62}, {"map": 2 ** 62 + 1}, {"map": -1},
                {"map": 1.0}, {"map": True}, {"map": None}, {"map": "1"},
                {f"c{i}": 1 for i in range(64)}, {f"c{i}": 1 for i in range(65)},
                {"a" * 65: 1}, [], None, {"partition": 3, "map": 1, "reading": 7}]
    if t in ("version", "kind", "sender"):
        return []
    raise AssertionError(spec)


def rows_edges(spec, cur):
    _, ncol, lo, hi, maxlen = spec
    row = (list(cur[0]) if isinstance(cur, list) and cur and isinstance(cur[0], list)
           else [0.0] * ncol) if ncol else None
    x = (cur[0] if isinstance(cur, list) and cur else 1.0) if not ncol else None
    if not ncol:                                   # a 1-D array
        return [[], [lo], [hi], [nxt(lo, -math.inf)], [nxt(hi, math.inf)], [math.nan],
                [math.inf], [-math.inf], [x] * maxlen, [x] * (maxlen + 1), [[x]], [True],
                ["1"], [None], [x, [x]], [2 ** 64 - 1], [0], None, x, {"0": x}, [b"x"]]
    out = [[], [row[:-1]], [row + [0.0]], [row, row[:-1]], [row] * maxlen,
           [row] * (maxlen + 1), row, [[row]], None, 1.0, {"0": row}, [[]], [tuple(row)],
           [row, 1.0]]
    for v in (lo, hi, nxt(lo, -math.inf), nxt(hi, math.inf), math.nan, math.inf, -math.inf,
              True, "1", None, [1.0], 2 ** 64 - 1, -2 ** 63, 0, -0.0, b"1"):
        r = list(row)
        r[len(r) // 2] = v
        out.append([r] + ([row] if isinstance(cur, list) and len(cur) > 1 else []))
    return out


def valid_change(spec, cur, rng):
    """Another value of the field within its bounds (or None when there is none to make)."""
    t = spec[0]
    if t == "int":
        lo, hi = spec[1], spec[2]
        if isinstance(cur, int) and not isinstance(cur, bool):
            return rng.choice([min(hi, cur + rng.randrange(1, 1000)), max(lo, cur - 1),
                               rng.randint(lo, min(hi, 10 ** 6)), rng.randint(lo, hi)])
        return rng.randint(lo, min(hi, 10 ** 6))
    if t in ("num", "num_inf", "optnum"):
        lo, hi = spec[1], spec[2]
        if t == "optnum" and rng.random() < 0.2:
            return None
        if t == "num_inf" and rng.random() < 0.2:
            return math.inf
        c = cur if isinstance(cur, float) and math.isfinite(cur) else 0.0
        y = c + rng.gauss(0, 1) * max(abs(c), 1.0)
        if math.isfinite(hi) and math.isfinite(lo) and hi - lo <= 10:
            y = rng.uniform(lo, hi)
        return min(hi, max(lo, y)) if rng.random() < 0.8 else int(min(hi, max(lo, round(y))))
    if t == "vec2":
        return [rng.uniform(-100, 100), rng.choice([rng.uniform(-C, C), 0, 7])]
    if t == "rows":
        _, ncol, lo, hi, maxlen = spec
        if not isinstance(cur, list):
            return None
        new = [list(r) if isinstance(r, list) else r for r in cur]
        op = rng.randrange(5)
        if op == 0 and new:                        # nudge one entry
            i = rng.randrange(len(new))
            if ncol:
                j = rng.randrange(ncol)
                new[i][j] = min(hi, max(lo, new[i][j] * rng.uniform(0.9, 1.1) + rng.gauss(0, 1)))
            else:
                new[i] = min(hi, max(lo, new[i] * rng.uniform(0.5, 2.0)))
        elif op == 1 and new:                      # drop rows
            del new[rng.randrange(len(new)):]
        elif op == 2 and new and len(new) < maxlen:  # repeat a row
            new.insert(rng.randrange(len(new) + 1), new[rng.randrange(len(new))])
        elif op == 3 and new:                      # integers where floats were
            i = rng.randrange(len(new))
            if ncol:
                new[i] = [int(max(lo, min(hi, round(v)))) for v in new[i]]
            else:
                new[i] = int(max(lo, min(hi, round(new[i]))))
        else:                                      # fresh random rows
            n = rng.randrange(1, 12)
            a, b = max(lo, -50.0), min(hi, 50.0)
            new = ([[rng.uniform(a, b) for _ in range(ncol)] for _ in range(n)] if ncol
                   else [rng.uniform(a, b) for _ in range(n)])
        return new
    if t == "str":
        n = rng.randrange(0, min(spec[1], 80) + 1)
        return "".join(rng.choice("0123456789abcdefXYZ -_é") for _ in range(n))
    if t == "enum":
        return rng.choice(spec[1])
    if t == "bool":
        return not cur if isinstance(cur, bool) else rng.random() < 0.5
    if t == "agents":
        return sorted(rng.sample(range(16), rng.randrange(0, 5))) + (
            [rng.randrange(1024)] if rng.random() < 0.3 else [])
    if t == "id_counts":
        return [[rng.randrange(1024), rng.randrange(2 ** 40)] for _ in range(rng.randrange(5))]
    if t == "modes":
        return [rng.choice([None, 0.0, 1.0, 0, 1, rng.random()]) for _ in
                range(len(cur) if isinstance(cur, list) else 4)]
    if t == "reals":
        n = len(cur) if isinstance(cur, list) and cur else 3
        return [rng.choice([math.inf, rng.gauss(0, 10), rng.randrange(-5, 5)])
                for _ in range(min(n, spec[1]))]
    if t == "metrics":
        d = dict(cur) if isinstance(cur, dict) else {}
        d[rng.choice(list(d) or ["m"])] = rng.choice([None, True, 3, -7, 2.5, 0.0])
        return d
    if t == "counts":
        return {rng.choice(["map", "reading", "partition", "status"]): rng.randrange(10 ** 6)
                for _ in range(rng.randrange(4))}
    return None


# ---------------------------------------------------------------- non-canonical msgpack
def pack_any(obj, rng) -> bytes:
    """``obj`` as valid msgpack, each value in a randomly chosen one of its legal encodings
    (map16/32 for a small map, str8/16/32, array16/32, wide or signed ints, float32 when exact)."""
    out = bytearray()

    def w(o):
        if o is None:
            out.append(0xC0)
        elif o is True or o is False:
            out.append(0xC3 if o else 0xC2)
        elif isinstance(o, int):
            forms = []
            if 0 <= o < 128:
                forms.append(struct.pack(">B", o))
            if -32 <= o < 0:
                forms.append(struct.pack(">b", o))
            for code, fmt, lo, hi in ((0xCC, ">B", 0, 255), (0xCD, ">H", 0, 65535),
                                      (0xCE, ">I", 0, 2 ** 32 - 1), (0xCF, ">Q", 0, 2 ** 64 - 1),
                                      (0xD0, ">b", -128, 127), (0xD1, ">h", -2 ** 15, 2 ** 15 - 1),
                                      (0xD2, ">i", -2 ** 31, 2 ** 31 - 1),
                                      (0xD3, ">q", -2 ** 63, 2 ** 63 - 1)):
                if lo <= o <= hi:
                    forms.append(bytes([code]) + struct.pack(fmt, o))
            out.extend(rng.choice(forms))
        elif isinstance(o, float):
            f32 = struct.pack(">f", o) if (not math.isfinite(o) or abs(o) < 3e38) else None
            if f32 is not None and (struct.unpack(">f", f32)[0] == o or o != o) and \
                    rng.random() < 0.5:
                out.extend(b"\xCA" + f32)
            else:
                out.extend(b"\xCB" + struct.pack(">d", o))
        elif isinstance(o, str):
            b = o.encode("utf-8")
            n = len(b)
            forms = [bytes([0xD9, n])] if n < 256 else []
            if n < 32:
                forms.append(bytes([0xA0 | n]))
            forms += [b"\xDA" + struct.pack(">H", n)] if n < 65536 else []
            forms += [b"\xDB" + struct.pack(">I", n)]
            out.extend(rng.choice(forms) + b)
        elif isinstance(o, (bytes, bytearray)):
            n = len(o)
            forms = ([bytes([0xC4, n])] if n < 256 else []) + [b"\xC5" + struct.pack(">H", n),
                                                               b"\xC6" + struct.pack(">I", n)]
            out.extend(rng.choice(forms) + bytes(o))
        elif isinstance(o, (list, tuple)):
            n = len(o)
            forms = ([bytes([0x90 | n])] if n < 16 else []) + [b"\xDC" + struct.pack(">H", n),
                                                               b"\xDD" + struct.pack(">I", n)]
            out.extend(rng.choice(forms))
            for x in o:
                w(x)
        elif isinstance(o, dict):
            n = len(o)
            forms = ([bytes([0x80 | n])] if n < 16 else []) + [b"\xDE" + struct.pack(">H", n),
                                                               b"\xDF" + struct.pack(">I", n)]
            out.extend(rng.choice(forms))
            for k, x in o.items():
                w(k)
                w(x)
        else:
            out.extend(msgpack.packb(o, use_bin_type=True))
    w(obj)
    return bytes(out)


def pack(doc) -> bytes:
    return msgpack.packb(doc, use_bin_type=True)


def map_header(n: int) -> bytes:
    return bytes([0x80 | n]) if n < 16 else b"\xDE" + struct.pack(">H", n)


def pack_pairs(pairs) -> bytes:
    """A msgpack map from (key, value) pairs, repeats kept (msgpack.packb cannot write those)."""
    return map_header(len(pairs)) + b"".join(pack(k) + pack(v) for k, v in pairs)


# ---------------------------------------------------------------- mutations
def field_spec(kind, name):
    return SPECS["_header"].get(name) or SPECS[kind].get(name)


def m_drop(rng, doc, kind):
    name = rng.choice(list(doc))
    d = dict(doc)
    del d[name]
    return f"drop {name}", pack(d)


def m_drop_optional(rng, doc, kind):
    names = [n for n in doc if n in OPTIONAL.get(kind, ())]
    if not names:
        return None
    d = dict(doc)
    for n in rng.sample(names, rng.randrange(1, len(names) + 1)):
        del d[n]
    return "drop optional", pack(d)


def m_add_optional(rng, doc, kind):
    missing = [n for n in OPTIONAL.get(kind, ()) if n not in doc]
    if not missing:
        return None
    name = rng.choice(missing)
    spec = SPECS[kind][name]
    value = valid_change(spec, [[0.0] * spec[1]] if spec[0] == "rows" else None, rng)
    if rng.random() < 0.3:
        value = rng.choice(edge_values(spec, value))
    return f"add optional {name}", pack(dict(doc, **{name: value}))


def m_unknown(rng, doc, kind):
    name = rng.choice(["extra", "V", "Kind", "", "tick ", "x" * 64, "p2", "fmode", "rel", "map",
                       "fp", "areas", "level", "f", "state", "silent", "sources", "\u00e9"])
    if name in doc or name in SPECS[kind]:
        name = name + "_"
    return f"unknown field {name!r}", pack(dict(doc, **{name: rng.choice(ODD)}))


def m_unknown_bytes_key(rng, doc, kind):
    d = dict(doc)
    d[rng.choice([b"v", b"extra", b"kind"])] = 1
    if rng.random() < 0.5:
        d["extra"] = 2                    # a str and a bytes unknown key together
    return "bytes field name", pack(d)


def m_rename(rng, doc, kind):
    name = rng.choice(list(doc))
    d = {(name.upper() if k == name else k): v for k, v in doc.items()}
    if name.upper() == name:
        d = {(k + "_" if k == name else k): v for k, v in doc.items()}
    return f"rename {name}", pack(d)


def m_bin_field_name(rng, doc, kind):
    name = rng.choice(list(doc))
    return f"field name {name} as bin", pack({(k.encode() if k == name else k): v
                                               for k, v in doc.items()})


def m_int_key(rng, doc, kind):
    d = dict(doc)
    d[rng.choice([0, 1, -1, 1.5, None, True])] = 1
    return "non-string field name", msgpack.packb(d, use_bin_type=True)


def m_edge(rng, doc, kind):
    names = [n for n in doc if field_spec(kind, n) and field_spec(kind, n)[0] not in
             ("version", "kind", "sender")]
    if not names:
        return None
    name = rng.choice(names)
    vals = edge_values(field_spec(kind, name), doc[name])
    value = rng.choice(vals)
    return f"edge {name}", pack(dict(doc, **{name: value}))


def m_missing_edge(rng, doc, kind):
    """An optional field absent from the base, set to an edge value."""
    missing = [n for n in SPECS[kind] if n not in doc]
    if not missing:
        return None
    name = rng.choice(missing)
    spec = SPECS[kind][name]
    cur = [[0.0] * spec[1]] if spec[0] == "rows" and spec[1] else None
    return f"edge {name}", pack(dict(doc, **{name: rng.choice(edge_values(spec, cur))}))


def m_retype(rng, doc, kind):
    name = rng.choice(list(doc))
    v = doc[name]
    cands = []
    if isinstance(v, bool):
        cands = [int(v), float(v), str(v).lower(), None]
    elif isinstance(v, int):
        cands = [float(v), bool(v % 2), str(v), None, [v], v + 0.5]
    elif isinstance(v, float):
        cands = ([int(v)] if math.isfinite(v) else []) + [bool(v), str(v), None, [v], {"x": v}]
    elif isinstance(v, str):
        cands = [v.encode(), None, 1, [v], {v: 1}, float(len(v))]
    elif isinstance(v, list):
        cands = [tuple(v), None, 0, "[]", {str(i): x for i, x in enumerate(v[:10])},
                 [v] if len(v) < 50 else [v[:3]]]
    elif isinstance(v, dict):
        cands = [list(v.items())[:5], list(v), None, "{}", 0]
    else:
        cands = [1, "x"]
    return f"retype {name}", pack(dict(doc, **{name: rng.choice(cands)}))


def m_element(rng, doc, kind):
    """One entry of an array field replaced (deep inside the message)."""
    arrays = [n for n in doc if isinstance(doc[n], list) and doc[n]]
    if not arrays:
        return None
    name = rng.choice(arrays)
    v = [list(r) if isinstance(r, list) else r for r in doc[name]]
    i = rng.randrange(len(v))
    bad = rng.choice([math.nan, math.inf, -math.inf, True, None, "1", b"1", 2 ** 64 - 1,
                      -2 ** 63, 1e300, nxt(1e300, math.inf), -1.0, -0.0, C, nxt(C, 2 * C), -C,
                      nxt(-C, -2 * C), 0, [1.0], {}, 1e-320, 1023, 1024, 2 ** 40, 4.0])
    if isinstance(v[i], list) and v[i]:
        v[i][rng.randrange(len(v[i]))] = bad
    else:
        v[i] = bad
    return f"element of {name}", pack(dict(doc, **{name: v}))


def m_shape(rng, doc, kind):
    arrays = [n for n in doc if isinstance(doc[n], list)]
    if not arrays:
        return None
    name = rng.choice(arrays)
    v = doc[name]
    rows = [r for r in v if isinstance(r, list)]
    op = rng.choice(["empty", "ragged", "short row", "long row", "flat", "nested", "dup",
                     "empty row"])
    if op == "empty":
        new = []
    elif op == "ragged" and rows:
        new = list(v) + [rows[0][:-1] or [0.0]]
    elif op == "short row" and rows:
        new = [r[:-1] for r in rows]
    elif op == "long row" and rows:
        new = [r + [0.0] for r in rows]
    elif op == "flat":
        new = [x for r in v for x in (r if isinstance(r, list) else [r])]
    elif op == "nested":
        new = [v]
    elif op == "dup" and v:
        new = v + v
    elif op == "empty row":
        new = list(v) + [[]]
    else:
        return None
    return f"shape {op} {name}", pack(dict(doc, **{name: new}))


def m_too_long(rng, doc, kind):
    specs = [(n, SPECS[kind][n]) for n in SPECS[kind]
             if SPECS[kind][n][0] in ("rows", "agents", "reals", "modes", "id_counts")]
    if not specs:
        return None
    name, spec = rng.choice(specs)
    cap = {"rows": lambda s: s[4], "reals": lambda s: s[1]}.get(spec[0], lambda s: 1024)(spec)
    cur = doc.get(name)
    item = {"agents": 7, "id_counts": [1, 2], "modes": None, "reals": 0.5}.get(spec[0])
    if spec[0] == "rows":
        item = (cur[0] if isinstance(cur, list) and cur else
                ([0.0] * spec[1] if spec[1] else 0.0))
    n = cap + rng.choice([0, 1, -1, 1, 50])
    return f"length {n - cap:+d} of {name}", pack(dict(doc, **{name: [item] * n}))


def m_valid(rng, doc, kind):
    """A field changed within its bounds (mostly accepted)."""
    names = [n for n in doc if n in SPECS[kind]]
    if not names:
        return None
    d = dict(doc)
    for name in rng.sample(names, min(len(names), rng.choice([1, 1, 2, 3]))):
        value = valid_change(SPECS[kind][name], d[name], rng)
        if value is not None or SPECS[kind][name][0] == "optnum":
            d[name] = value
    return "valid change", pack(d)


def m_header_valid(rng, doc, kind):
    d = dict(doc)
    name = rng.choice(["seq", "t", "t", "seq"])
    if name == "seq":
        d["seq"] = rng.choice([0, 1, 2 ** 62, rng.randrange(2 ** 31), 2 ** 32])
    else:
        d["t"] = rng.choice([0.0, 0, 1e9, 10 ** 9, rng.uniform(0, 1e9), 5e-324, -0.0, 12])
    return f"header {name} in range", pack(d)


def m_header(rng, doc, kind):
    name = rng.choice(["v", "kind", "sender", "seq", "t", "v", "kind", "sender"])
    d = dict(doc)
    if name == "v":
        d["v"] = rng.choice([0, 2, -1, 1.0, True, "1", None, b"\x01", [1], 2 ** 64 - 1, 255])
    elif name == "kind":
        d["kind"] = rng.choice([k for k in wire.SCHEMAS if k != kind] + [
            kind.upper(), kind + " ", "", None, 1, kind.encode(), [kind], "query", "alive"])
    elif name == "sender":
        s = doc["sender"]
        d["sender"] = rng.choice(["world", "gs", "GS", "World", "", b"world", None, True,
                                  False, -1, 1023, 1024, 0, 1, 3, 2 ** 64 - 1, 2.0, "2", [2]]
                                 + ([s + 1, s - 1, float(s), str(s), bool(s)]
                                    if isinstance(s, int) else []))
    else:
        d[name] = rng.choice(edge_values(SPECS["_header"][name], d.get(name)))
    return f"header {name}", pack(d)


def m_repeat(rng, doc, kind):
    pairs = list(doc.items())
    name, value = rng.choice(pairs)
    other = value if rng.random() < 0.5 else valid_change(
        field_spec(kind, name) or ("int", 0, 9), value, rng)
    pairs.insert(rng.randrange(len(pairs) + 1), (name, other))
    return f"repeat {name}", pack_pairs(pairs)


def m_repeat_nested(rng, doc, kind):
    """A name repeated inside a map-valued field (metrics, faults): only top-level repeats are
    refused today, inside a field the last one wins."""
    names = [n for n in doc if isinstance(doc[n], dict)]
    if not names:
        return None
    name = rng.choice(names)
    inner = list(doc[name].items()) or [("map", 1)]
    k, v = rng.choice(inner)
    inner.append((k, rng.choice([v, 0, 5, None, True, 2.5, "x", math.nan])))
    if rng.random() < 0.5:
        rng.shuffle(inner)
    raw = b"".join(pack(a) + (pack_pairs(inner) if a == name else pack(b))
                   for a, b in doc.items())
    return f"repeat inside {name}", map_header(len(doc)) + raw


def m_reorder(rng, doc, kind):
    pairs = list(doc.items())
    rng.shuffle(pairs)
    return "reorder fields", pack(dict(pairs))


def m_encoding(rng, doc, kind):
    return "other msgpack encoding", pack_any(doc, rng)


def m_trailing(rng, doc, kind):
    good = pack(doc)
    tail = rng.choice([b"\x00", b"\xc0", b"\x90", bytes([rng.randrange(256)]), good,
                       bytes(rng.randrange(256) for _ in range(rng.randrange(1, 8)))])
    return "trailing bytes", good + tail


def m_truncate(rng, doc, kind):
    good = pack(doc)
    return "truncated", good[:rng.randrange(len(good))]


def m_flip(rng, doc, kind):
    b = bytearray(pack(doc))
    for _ in range(rng.choice([1, 1, 1, 2, 3])):
        i = rng.randrange(len(b))
        if rng.random() < 0.5:
            b[i] ^= 1 << rng.randrange(8)
        else:
            b[i] = rng.randrange(256)
    return "byte flip", bytes(b)


def m_not_map(rng, doc, kind):
    return "not a map", rng.choice([
        pack(list(doc.values())), pack([doc]), pack(None), pack(1), pack("x"), pack(b""),
        b"", b"\x80", b"\xc1", pack(list(doc.items())), pack(doc)[1:], b"\xde\x00",
        b"\xdf\x00\x00\x00\x05", pack(msgpack.ExtType(5, pack(doc)))])


def m_oversize(rng, doc, kind):
    n = wire.MAX_PAYLOAD + rng.choice([1, 10, 1000])
    head = pack(dict(doc, pad=b""))
    return "oversized", head + b"\x00" * (n - len(head))


def m_big_map(rng, doc, kind):
    d = dict(doc)
    for i in range(rng.choice([64, 65, 70]) - len(d)):
        d[f"x{i}"] = i
    return f"{len(d)}-field map", pack(d)


def m_deep(rng, doc, kind):
    name = rng.choice([n for n in doc if n in SPECS[kind]] or list(doc))
    depth = rng.choice([10, 100, 600])
    v = 0.0
    for _ in range(depth):
        v = [v]
    return f"nested {depth} deep", pack(dict(doc, **{name: v}))


def m_ext(rng, doc, kind):
    name = rng.choice(list(doc))
    return f"ext value {name}", pack(dict(doc, **{name: rng.choice(
        [msgpack.ExtType(1, b"\x00" * 8), msgpack.ExtType(127, b"\x00" * 4),
         msgpack.Timestamp(0, 0)])}))


STRUCTURAL = [  # (weight, function)
    (6, m_drop), (3, m_drop_optional), (3, m_add_optional), (5, m_unknown),
    (1, m_unknown_bytes_key), (2, m_rename), (2, m_bin_field_name), (1, m_int_key),
    (16, m_edge), (3, m_missing_edge), (7, m_retype), (8, m_element), (5, m_shape),
    (3, m_too_long), (24, m_valid), (6, m_header_valid), (9, m_header), (4, m_repeat),
    (3, m_repeat_nested), (3, m_reorder), (9, m_encoding), (3, m_trailing), (3, m_truncate),
    (6, m_flip), (2, m_not_map), (0.2, m_oversize), (1, m_big_map), (1, m_deep), (1, m_ext),
]


# keys ------------------------------------------------------------------
KEY_FNS = {"sense": wire.key_sense, "cmd": wire.key_cmd, "status": wire.key_status,
           "final": wire.key_final, "reading": wire.key_reading, "map": wire.key_map}
WORLD_KEY_FNS = {"world_state": wire.key_world_state, "world_end": wire.key_world_end,
                 "log": wire.key_world_log}
DIGITS = {"fullwidth": 0xFF10, "arabic-indic": 0x0660, "devanagari": 0x0966}
SUPERSCRIPT = "\u2070\u00b9\u00b2\u00b3\u2074\u2075\u2076\u2077\u2078\u2079"


def odd_ids(a: int) -> list:
    """Other spellings of agent id ``a`` in a key, and ids that are no agent's."""
    out = [f"0{a}", f"{a:04d}", f"{a:05d}", f"+{a}", f" {a}", f"{a} ", f"-{a}", f"{a}.0",
           hex(a), "", "x", "1023", "1024", "9999", "-1", "0",
           "".join(SUPERSCRIPT[int(c)] for c in str(a))]
    out += ["".join(chr(base + int(c)) for c in str(a)) for base in DIGITS.values()]
    return out


def data_key(run, kind, agent):
    if kind in WORLD_KEY_FNS:
        return WORLD_KEY_FNS[kind](run)
    return KEY_FNS[kind](run, agent)


def m_key(rng, case, kind, doc):
    run, key = case["run"], case["key"]
    agent = doc.get("sender") if isinstance(doc.get("sender"), int) else rng.randrange(4)
    op = rng.choice(["other kind", "other kind", "other agent", "odd id", "odd id",
                     "other run", "bad path", "reply key"])
    if op == "other kind":
        other = rng.choice([k for k in list(KEY_FNS) + list(WORLD_KEY_FNS) if k != kind])
        return f"key of {other}", data_key(run, other, agent)
    if op == "other agent":
        if kind in WORLD_KEY_FNS:
            return None
        return "key of another agent", KEY_FNS[kind](run, rng.choice(
            [a for a in (0, 1, 2, 3, 7, 1023) if a != agent]))
    if op == "odd id":
        odd = rng.choice(odd_ids(agent))
        k = (key_sense_like(run, kind, odd) if kind in KEY_FNS else
             data_key(run, kind, None) + "/" + odd)
        return f"agent id {odd!r} in key", k
    if op == "other run":
        other = rng.choice(["corpus-other", run + "x", run.upper(), "r1"])
        return "key of another run", key.replace(f"/{run}/", f"/{other}/", 1)
    if op == "bad path":
        return "bad key path", rng.choice([
            key + "/", key + "/x", key.rsplit("/", 1)[0], "/" + key, key.replace("soundseek",
                                                                                "Soundseek", 1),
            key.replace("/", "//", 1), wire.prefix(run), wire.key_alive(run, "agent", "2"),
            key.upper(), ""])
    return "reply key on a data call", rng.choice([wire.key_map_query, wire.key_formation_state])(
        run, agent)


def key_sense_like(run, kind, ident):
    return KEY_FNS[kind](run, 0).rsplit("/", 1)[0] + "/" + ident if kind in (
        "sense", "reading", "map") else f"{wire.prefix(run)}/agent/{ident}/{kind}"


def m_key_reply(rng, case, kind, doc):
    run, rk = case["run"], case["reply_kind"]
    agent = doc.get("sender") if isinstance(doc.get("sender"), int) else 0
    fn = wire._REPLY_KEYS[rk]
    op = rng.choice(["other agent", "odd id", "odd id", "other reply", "not reply kind",
                     "data key", "other run", "on_key call"])
    if op == "other agent":
        return "reply key of another agent", fn(run, rng.choice(
            [a for a in (0, 1, 2, 3, 1023) if a != agent])), rk, "reply"
    if op == "odd id":
        odd = rng.choice(odd_ids(agent) + [f"{agent}/x", "*"])
        return f"agent id {odd!r} in reply key", fn(run, 0)[:-1] + odd, rk, "reply"
    if op == "other reply":
        other = "fstate" if rk == "map" else "map"
        return rng.choice([(f"{rk} reply as {other}", case["key"], other, "reply"),
                           (f"{rk} reply on a {other} key", wire._REPLY_KEYS[other](run, agent),
                            rk, "reply")])
    if op == "not reply kind":
        return "not a reply kind", case["key"], rng.choice(["cmd", "status", "", "Map"]), "reply"
    if op == "data key":
        return "reply on a data key", wire.key_map(run, agent), rk, "reply"
    if op == "other run":
        return "reply key of another run", case["key"].replace(f"/{run}/", "/other/", 1), rk, \
            "reply"
    key = wire.key_map(run, agent) if rk == "map" else wire.key_status(run, agent)
    return "reply decoded on its data key", key, None, "on_key"


def mutate_group(rng, bases, kind, call, n, seen, extra_bases):
    """``n`` distinct mutated cases of messages of one kind and call."""
    out = []
    weights = [w for w, _ in STRUCTURAL]
    fns = [f for _, f in STRUCTURAL]
    tries = 0
    while len(out) < n:
        tries += 1
        assert tries < 50 * n, (kind, call, len(out))
        case = rng.choice(bases)
        doc = msgpack.unpackb(case["payload"], raw=False)
        key, rk, c = case["key"], case["reply_kind"], call
        r = rng.random()
        if r < 0.10:                                        # the key (or reply kind) changed
            if call == "reply":
                got = m_key_reply(rng, case, kind, doc)
                if got is None:
                    continue
                name, key, rk, c = got
            else:
                got = m_key(rng, case, kind, doc)
                if got is None:
                    continue
                name, key = got
            payload = case["payload"]
            if rng.random() < 0.3:                          # with a valid change, too
                payload = m_valid(rng, doc, kind)[1]
        elif r < 0.14:                                      # another kind's message on this key
            other = rng.choice(extra_bases)
            if other["run"] != case["run"] or other is case:
                continue
            name, payload = f"payload of a {other['kind']} message", other["payload"]
        elif call == "reply" and r < 0.27:                  # a reply must be numbered 0
            d = dict(doc, seq=rng.choice([1, 2, 2 ** 62, 0]))
            name, payload = f"reply seq {d['seq']}", pack(d)
        else:
            got = rng.choices(fns, weights)[0](rng, doc, kind)
            if got is None:
                continue
            name, payload = got
        ident = (c, rk, case["run"], key, payload)
        if ident in seen:
            continue
        seen.add(ident)
        out.append(dict(call=c, reply_kind=rk, run=case["run"], key=key, payload=payload,
                        origin="mutated", mutation=name, kind=kind, group=case["group"]))
    return out


# ---------------------------------------------------------------- verdicts
def plain(v):
    """A decoded document as plain Python (numpy arrays and scalars as lists and numbers)."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, dict):
        return {k: plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def today(case):
    """(accepted, value, error text, class name of an exception that is not a WireError)."""
    try:
        if case["call"] == "on_key":
            doc = wire.decode_on_key(case["run"], case["key"], case["payload"])
        else:
            doc = wire.decode_reply(case["run"], case["key"], case["payload"],
                                    case["reply_kind"])
    except wire.WireError as exc:
        return False, None, str(exc), None
    except Exception as exc:  # noqa: BLE001  (recorded: today's code raises it)
        # (the operand order of "'<' not supported between ..." follows set order: sorted here)
        text = re.sub(r"instances of '(\w+)' and '(\w+)'", lambda m: "instances of '{}' and '{}'"
                      .format(*sorted(m.groups())), str(exc))
        return False, None, f"{type(exc).__name__}: {text}", type(exc).__name__
    return True, plain(doc), None, None


def fast(case, full):
    try:
        doc = fastwire.decode_on_key(case["run"], case["key"], case["payload"], full=full)
    except wire.WireError:
        return False, None
    except Exception as exc:  # noqa: BLE001
        return False, type(exc).__name__
    return True, plain(doc)


def same(a, b) -> bool:
    if type(a) is not type(b):
        return False
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, float):
        return (a == b and math.copysign(1, a) == math.copysign(1, b)) or (a != a and b != b)
    return a == b


def reason(text: str) -> str:
    """An error text with its particulars (numbers, names, reprs) blanked, for the histogram."""
    text = re.sub(r"'[^']*'|\"[^\"]*\"|b'[^']*'", "'…'", text)
    text = re.sub(r"(fields |outside )\[[^\]]*\]", r"\1[…]", text)
    text = re.sub(r"-?\b\d[\d.e+\-]*|\binf\b|\bnan\b", "#", text)
    text = re.sub(r"(not a data key of run '…': ).*", r"\1…", text)
    text = re.sub(r"(reply key of run '…': ).*", r"\1…", text)
    return text


def main() -> None:
    rng = random.Random(SEED)
    sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout.strip()
    real = []
    for run, captured in runs():
        real += sample_real(rng, run, captured)
    bases = real + synthesized(rng, real)
    for b in bases:
        b["kind"] = msg_kind(b["call"], b["reply_kind"], b["run"], b["key"])
        b["group"] = b["kind"] + (" reply" if b["call"] == "reply" else "")
        ok, _, err, _ = today(b)
        assert ok, (b["kind"], b["key"], err)           # the runs' messages are all valid
    groups = collections.defaultdict(list)
    for b in bases:
        groups[(b["kind"], b["call"])].append(b)
    want = [(k, "on_key") for k in wire.SCHEMAS if k != "fstate"] + [("map", "reply"),
                                                                      ("fstate", "reply")]
    missing = [g for g in want if not groups.get(g)]
    assert not missing, f"no valid messages of {missing}"
    seen = set()
    mutated = []
    for g in want:
        mutated += mutate_group(rng, groups[g], g[0], g[1], PER_GROUP, seen, bases)
    cases = []
    for c in bases + mutated:
        ok, value, err, raises = today(c)
        rec = dict(call=c["call"], reply_kind=c["reply_kind"], run=c["run"], key=c["key"],
                   payload=c["payload"], kind=c["kind"], group=c["group"], origin=c["origin"],
                   mutation=c["mutation"], accepted=ok, value=value, error=err)
        if raises:
            rec["raises"] = raises
        cases.append(rec)

    # ---- report
    stats = collections.defaultdict(collections.Counter)
    hist = collections.defaultdict(collections.Counter)
    raising = collections.Counter()
    for c in cases:
        g = c["group"]
        stats[g][(c["origin"], c["accepted"])] += 1
        if not c["accepted"]:
            hist[g][reason(c["error"])] += 1
        if "raises" in c:
            raising[(c["raises"], c["mutation"])] += 1
    print("\ncases per kind (origin: accepted/rejected)")
    for g in sorted(stats):
        s = stats[g]
        print(f"  {g:14s} " + "  ".join(f"{o}: {s[(o, True)]}/{s[(o, False)]}"
                                         for o in ("real", "synth", "mutated")))
    mut = [c for c in cases if c["origin"] == "mutated"]
    acc = sum(c["accepted"] for c in mut)
    print(f"mutated: {len(mut)}, accepted {acc} ({100 * acc / len(mut):.1f} %), "
          f"rejected {len(mut) - acc}")
    print("\nrejection reasons per kind (WireError texts, or the exception raised; particulars "
          "blanked)")
    for g in sorted(hist):
        print(f"  {g}: {len(hist[g])} distinct")
        for text, n in hist[g].most_common():
            print(f"    {n:5d}  {text}")
    if raising:
        print("\ncases where today's code raises something other than WireError")
        for (exc, m), n in sorted(raising.items()):
            print(f"  {n:4d}  {exc}  ({m})")
    disagree = collections.Counter()
    examples = {}
    for c in cases:
        if c["call"] != "on_key":
            continue
        for full in (True, False):
            ok, value = fast(c, full)
            if ok != c["accepted"] or (ok and full and not same(value, c["value"])):
                what = (c["kind"], c["mutation"], full, "verdict" if ok != c["accepted"]
                        else "value")
                disagree[what] += 1
                examples.setdefault(what, (c["key"], c["payload"][:80], c["error"]))
    print("\nfastwire vs wire:", "agree on every on_key case" if not disagree else "")
    for what, n in sorted(disagree.items(), key=str):
        print(f"  {n:4d}  {what}  e.g. {examples[what]}")

    blob = msgpack.packb({"made_at": sha, "cases": cases}, use_bin_type=True)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    with open(OUT, "wb") as f:
        with gzip.GzipFile(fileobj=f, mode="wb", mtime=0, compresslevel=9) as gz:
            gz.write(blob)
    print(f"\nwrote {OUT.relative_to(ROOT)}: {len(cases)} cases, {OUT.stat().st_size} bytes "
          f"({len(blob)} unpacked), made at {sha[:12]}")


if __name__ == "__main__":
    main()

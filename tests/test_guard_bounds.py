"""An agent decodes its senses with its run's bounds (``wire.bounded_sense``, checked by msgspec
in C) and its guard then checks only what relates their fields; a sense decoded with the plain
contract gets the same bounds from :meth:`Content.sense`. Both paths give the same verdict on
real senses and on senses mutated across every bound, in both scenarios."""

from __future__ import annotations

import functools
import math

import msgpack
import pytest

from soundseek.core import guard as guards
from soundseek.core import wire
from soundseek.core.params import Scenario, paper_single

RUN = "local"
MULTI = Scenario(seed=2).replace(
    multi__n_targets=2, multi__targets=((29.0, 29.0), (-20.0, 10.0)), multi__duration=2.0
)
SINGLE = paper_single(0.01, 100.0, seed=0, time_limit=0.5).replace(physics__control_period_ms=10)


class _Capture:
    def __init__(self) -> None:
        self.msgs: list = []

    def record(self, key, payload, msg):
        self.msgs.append((key, payload))

    def rejected(self, key, reason):
        raise AssertionError(f"a clean run refused {key}: {reason}")

    def fault_event(self, t, text):
        pass

    def finish(self, summary):
        pass


@functools.cache
def senses(kind: str) -> tuple:
    """Agent 1's senses of a short clean run: (scenario, [payload, ...])."""
    from soundseek.runtime.engines.memory import run_memory

    s = MULTI if kind == "multi" else SINGLE
    rec = _Capture()
    run_memory(s, run=RUN, recorder=rec)
    key = wire.key_sense(RUN, 1)
    return s, [p for k, p in rec.msgs if k == key]


def mutations(s, doc: dict):
    """(name, document) of a real sense pushed across each bound, and just inside it."""
    g = guards.AgentGuard(s, RUN, 1).content
    b, imax, spp, n = g.bound, g.i_max, g.spp, s.n_agents
    row = list(doc["mics"][0])
    yield "real", doc
    for v in (b, -b, math.nextafter(b, math.inf), -b - 1.0, 2 * b):
        yield f"p={v}", dict(doc, p=[v, doc["p"][1]])
        yield f"track={v}", dict(doc, track=[[doc["track"][0][0], v]] + doc["track"][1:])
    for v in (imax, math.nextafter(imax, math.inf), 2 * imax, -0.0, -1e-300):
        yield f"mic={v}", dict(doc, mics=[[v] + row[1:]] + doc["mics"][1:])
    for m in (0, 1, spp, spp + 1):
        yield f"{m} readings", dict(doc, mics=[row] * m, track=[doc["track"][0]] * m)
    yield "short track", dict(doc, track=doc["track"][:-1])
    for live in ([], [1], [0, 1, 1], list(range(n)), list(range(n + 1)), [1, n], [1, -1]):
        yield f"live={live}", dict(doc, live=live)
    for ms in ([], [[0, 1]], [[n - 1, 1]], [[n, 1]], [[0, 1], [0, 2]], [[0, 10**6]]):
        yield f"map_seq={ms}", dict(doc, map_seq=ms)
    for rel in ([], [[0, 1.0, 1.0, 0.0, 0.0]], [[0, 3 * b, 0.0, 0.0, 0.0]]):
        yield f"rel={rel}", dict(doc, rel=rel)
    yield "no rel", {k: v for k, v in doc.items() if k != "rel"}


def verdict(s, payload, decode_own: bool):
    g = guards.AgentGuard(s, RUN, 1)
    key = wire.key_sense(RUN, 1)
    try:
        msg = g.decode(key, payload) if decode_own else wire.decode_on_key(RUN, key, payload)
        return g.admit(key, msg)
    except wire.WireError:
        return "rejected"


@pytest.mark.parametrize("kind", ["multi", "single"])
def test_both_decode_paths_give_the_same_verdicts(kind):
    s, payloads = senses(kind)
    seen = {True: 0, "rejected": 0}
    for payload in payloads[:: max(1, len(payloads) // 8)]:
        doc = msgpack.unpackb(payload, raw=False)
        for name, mutated in mutations(s, doc):
            p = msgpack.packb(mutated, use_bin_type=True)
            own, plain = verdict(s, p, True), verdict(s, p, False)
            assert own == plain, (kind, name, own, plain)
            if name == "real":
                assert own is True
            seen[own] += 1
    assert seen[True] > 20 and seen["rejected"] > 100, seen


def test_the_agent_decodes_its_senses_with_the_run_bounds():
    s, payloads = senses("multi")
    g = guards.AgentGuard(s, RUN, 1)
    msg = g.decode(wire.key_sense(RUN, 1), payloads[0])
    assert type(msg) is g.content.sense_type and isinstance(msg, wire.Sense)
    far = dict(msgpack.unpackb(payloads[0], raw=False), p=[g.content.bound + 1.0, 0.0])
    with pytest.raises(wire.WireError, match="a position more than"):
        g.admit(
            wire.key_sense(RUN, 1),
            wire.decode_on_key(RUN, wire.key_sense(RUN, 1), msgpack.packb(far)),
        )

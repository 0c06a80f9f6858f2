"""The compiled sense scanner checks floats on their bits: same verdicts as comparing the values."""
from __future__ import annotations

import math
import random
import struct

import msgpack
import pytest

from soundseek.core import msgscan


def _bits(x: float) -> int:
    return struct.unpack("<Q", struct.pack("<d", x))[0]


@pytest.mark.parametrize("x", [0.0, 5e-324, 1e-310, 2.2250738585072014e-308, 1e-300, 0.5, 1.0,
                               1.5, 1e6, math.nextafter(1e6, 0), 1e300, 1.7976931348623157e308])
def test_bits_of_a_double(x):
    assert int(msgscan._bits(x)) == _bits(x)


def _values(rng):
    nxt = math.nextafter
    edge = [0.0, -0.0, 5e-324, -5e-324, 1e6, -1e6, nxt(1e6, 2e6), nxt(-1e6, -2e6),
            nxt(1e6, 0), nxt(-1e6, 0), 1e300, nxt(1e300, 1e301), nxt(1e300, 0), -1e300,
            math.inf, -math.inf, math.nan, -math.nan, 1e308, -1e308, 1e-300, -1e-300]
    out = edge + [rng.uniform(-2e6, 2e6) for _ in range(200)]
    out += [math.ldexp(rng.random(), rng.randrange(-1074, 1024)) * rng.choice((1, -1))
            for _ in range(400)]
    return out


@pytest.mark.parametrize("lo, hi", [(0.0, 1e300), (-1e6, 1e6), (0.5, 2.0), (-3.0, -1.0)])
def test_rows_verdicts_equal_the_value_comparisons(lo, hi):
    rng = random.Random(7)
    for x in _values(rng):
        for row in ([x, 1.0], [1.0, x], [x, x]):
            b = msgpack.packb([row, [0.0, 0.0]], use_bin_type=True)
            got = msgscan._rows(b, 0, len(b), 2, lo, hi, 1000)
            want = all(lo <= v <= hi for v in row) and lo <= 0.0 <= hi
            assert (got == len(b)) == want, (x, row, lo, hi, got)
    for c in range(0, 128):                     # positive fixints
        b = msgpack.packb([[c, 0]], use_bin_type=True)
        got = msgscan._rows(b, 0, len(b), 2, lo, hi, 1000)
        assert (got == len(b)) == (lo <= c <= hi and lo <= 0 <= hi), (c, lo, hi)


@pytest.mark.parametrize("lo, hi", [(0.0, 1e300), (-1e6, 1e6), (0.5, 2.0), (-3.0, -1.0)])
def test_decoding_rows_gives_the_scan_verdict_and_the_exact_values(lo, hi):
    rng = random.Random(11)
    for x in _values(rng):
        for rows in ([[x, 1.0], [0.0, 0.0]], [[1.0, x]], [[x, x], [x, 2.0], [1.0, 1.0]]):
            b = msgpack.packb(rows, use_bin_type=True)
            nxt, arr = msgscan._fill_rows(b, 0, len(b), 2, lo, hi, 1000)
            assert nxt == msgscan._rows(b, 0, len(b), 2, lo, hi, 1000), (x, rows, lo, hi)
            if nxt >= 0:
                assert arr.shape == (len(rows), 2) and arr.dtype == "float64"
                assert [[_bits(v) for v in r] for r in arr.tolist()] == \
                    [[_bits(float(v)) for v in r] for r in rows]
    huge = b"\xdd\xff\xff\xff\xff"          # an array32 header claiming 4 billion rows
    nxt, arr = msgscan._fill_rows(huge, 0, len(huge), 2, lo, hi, 1000)
    assert nxt == -1 and arr.shape == (0, 2)


def test_a_real_sense_is_decoded_by_the_compiled_path(monkeypatch):
    """The agents' full decode of a plain sense never falls back to the Python decoders (the
    fast one, which unpacks, or the contract's): they would still be right, only slower, so the
    equality tests could not tell."""
    from soundseek.runtime.replay import capture_run
    from soundseek.core import fastwire
    from soundseek.core import wire
    from soundseek.core.params import SINGLE, Scenario
    run = "local"
    senses = []
    for s in (Scenario().replace(multi__duration=0.5),
              Scenario(kind=SINGLE).replace(single__time_limit=0.5)):
        msgs, _ = capture_run(s, run)
        senses += [(k, p) for k, p in msgs if wire.kind_of_key(run, k)[0] == "sense"]
    want = [wire.decode_on_key(run, k, p) for k, p in senses]

    def refuse(*_a, **_k):
        raise AssertionError("fell back to a Python decoder")
    monkeypatch.setattr(wire, "decode_on_key", refuse)
    monkeypatch.setattr(fastwire, "_unpack", refuse)
    got = [fastwire.decode_on_key(run, k, p) for k, p in senses]
    assert any("rel" in g for g in got) and any("map_seq" in g for g in got)
    for w, g in zip(want, got):
        assert w.keys() == g.keys() and all(fastwire._same(w[k], g[k]) for k in w)

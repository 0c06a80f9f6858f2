"""A compiled writer of the world's ``sense`` message: byte for byte what :func:`wire.encode` writes.

Each control period the world sends every live agent a sense (its position and velocity, the
mic readings and positions of every physics step of the period, the live agents and the map
changes, or, in the formation, the other members' relative states). Building that as a Python
dict of lists and packing it costs the world most of its tick, N times per period.
:func:`encode_sense` writes the same msgpack bytes straight from the world's arrays in compiled
code, choosing every encoding as msgpack's packer does for the Python values the dict would hold
(floats as float64, each integer in its smallest form, fixmap / fixarray / fixstr where they
fit, else their 16- and 32-bit forms).

At import a set of probe senses (both scenarios, integers and array lengths at each encoding's
boundaries, signed zeros, extreme floats) is written both ways; should any differ, :data:`ENABLED`
is False and the world packs its senses with :func:`wire.encode` (with a warning).
``tests/test_msgwrite.py`` also compares every sense of real runs.
"""
from __future__ import annotations

import logging

import msgpack
import numpy as np

from soundseek.core import jit
from soundseek.core import wire

log = logging.getLogger("soundseek")

kernel = jit.kernel(nogil=False)
_inlined = jit.kernel(nogil=False, inline=True)


def _packed(value) -> np.ndarray:
    return np.frombuffer(msgpack.packb(value, use_bin_type=True), dtype=np.uint8).copy()


#: the sense's first bytes: a 13-field map, v, kind and sender (the fields of every sense)
HEAD = np.concatenate([np.array([0x8d], np.uint8), _packed("v"), _packed(wire.VERSION),
                       _packed("kind"), _packed("sense"), _packed("sender"), _packed("world")])
_NAMES = ["seq", "t", "tick", "fp", "p", "vel", "mics", "track", "live", "map_seq", "rel"]
(K_SEQ, K_T, K_TICK, K_FP, K_P, K_VEL, K_MICS, K_TRACK, K_LIVE, K_MAPSEQ, K_REL) = range(
    len(_NAMES))
KEYS = np.concatenate([_packed(n) for n in _NAMES])
KOFF = np.cumsum([0] + [len(_packed(n)) for n in _NAMES]).astype(np.int64)


@_inlined
def _bytes(buf, i, src, a, b):
    for j in range(a, b):
        buf[i] = src[j]
        i += 1
    return i


@_inlined
def _be(buf, i, v, k):
    """``v`` as k big-endian bytes at i."""
    for j in range(k):
        buf[i + j] = (v >> (8 * (k - 1 - j))) & 0xff
    return i + k


@_inlined
def _key(buf, i, name):
    return _bytes(buf, i, KEYS, KOFF[name], KOFF[name + 1])


@kernel
def _int(buf, i, v):
    """An integer as msgpack's packer writes a Python int: its smallest form (positive and
    negative fixints, else uint 8/16/32/64 for positive values, int 8/16/32/64 for negative)."""
    if -32 <= v <= 0x7f:
        buf[i] = v & 0xff
        return i + 1
    if v > 0:
        k = 1 if v <= 0xff else 2 if v <= 0xffff else 4 if v <= 0xffffffff else 8
        code = 0xcc
    else:
        k = 1 if v >= -0x80 else 2 if v >= -0x8000 else 4 if v >= -0x80000000 else 8
        code = 0xd0
    buf[i] = code + (0 if k == 1 else 1 if k == 2 else 2 if k == 4 else 3)
    return _be(buf, i + 1, v, k)


@_inlined
def _float(buf, i, x, sf, su):
    """A float64 (0xcb and its 8 bytes, big-endian); ``sf``/``su``: a 1-element float64 array
    and its uint64 view, to read the bits."""
    sf[0] = x
    bits = su[0]
    buf[i] = 0xcb
    for j in range(8):
        buf[i + 1 + j] = np.uint8((bits >> np.uint64(8 * (7 - j))) & np.uint64(0xff))
    return i + 9


@kernel
def _arr(buf, i, n):
    """An array header of n elements."""
    if n <= 15:
        buf[i] = 0x90 | n
        return i + 1
    if n <= 0xffff:
        buf[i] = 0xdc
        return _be(buf, i + 1, n, 2)
    buf[i] = 0xdd
    return _be(buf, i + 1, n, 4)


@kernel
def _rows(buf, i, a, sf, su):
    """A 2-D float array as a list of lists of floats."""
    i = _arr(buf, i, a.shape[0])
    for r in range(a.shape[0]):
        i = _arr(buf, i, a.shape[1])
        for c in range(a.shape[1]):
            i = _float(buf, i, a[r, c], sf, su)
    return i


@kernel
def encode_sense(buf, seq, t, tick, fp, p, vel, mics, track, live, tail, ms, rel, sf, su):
    """Write a sense into ``buf`` (large enough: see :func:`buffer_size`); returns its length.

    ``fp``: the fingerprint's ASCII bytes (uint8); ``p``, ``vel``: 2 floats; ``mics`` (m, 6) and
    ``track`` (m, 2): float64 rows; ``live``: int64; ``tail`` 0: the ``map_seq`` rows ``ms``
    (int64, [agent, seq]) end the message, 1: the ``rel`` rows (float64, 5 columns)."""
    i = _bytes(buf, 0, HEAD, 0, HEAD.shape[0])
    i = _key(buf, i, K_SEQ)
    i = _int(buf, i, seq)
    i = _key(buf, i, K_T)
    i = _float(buf, i, t, sf, su)
    i = _key(buf, i, K_TICK)
    i = _int(buf, i, tick)
    i = _key(buf, i, K_FP)
    m = fp.shape[0]
    if m <= 31:
        buf[i] = 0xa0 | m
        i += 1
    elif m <= 0xff:
        buf[i] = 0xd9
        i = _be(buf, i + 1, m, 1)
    else:
        buf[i] = 0xda
        i = _be(buf, i + 1, m, 2)
    i = _bytes(buf, i, fp, 0, m)
    i = _key(buf, i, K_P)
    i = _arr(buf, i, 2)
    i = _float(buf, i, p[0], sf, su)
    i = _float(buf, i, p[1], sf, su)
    i = _key(buf, i, K_VEL)
    i = _arr(buf, i, 2)
    i = _float(buf, i, vel[0], sf, su)
    i = _float(buf, i, vel[1], sf, su)
    i = _key(buf, i, K_MICS)
    i = _rows(buf, i, mics, sf, su)
    i = _key(buf, i, K_TRACK)
    i = _rows(buf, i, track, sf, su)
    i = _key(buf, i, K_LIVE)
    i = _arr(buf, i, live.shape[0])
    for j in range(live.shape[0]):
        i = _int(buf, i, live[j])
    if tail == 0:
        i = _key(buf, i, K_MAPSEQ)
        i = _arr(buf, i, ms.shape[0])
        for j in range(ms.shape[0]):
            i = _arr(buf, i, 2)
            i = _int(buf, i, ms[j, 0])
            i = _int(buf, i, ms[j, 1])
    else:
        i = _key(buf, i, K_REL)
        i = _rows(buf, i, rel, sf, su)
    return i


def buffer_size(readings: int, agents: int, fp_len: int) -> int:
    """Bytes a sense of at most ``readings`` rows of mics/track, ``agents`` live agents (and as
    many map_seq or rel rows) and a fingerprint of ``fp_len`` characters can take."""
    return (len(HEAD) + len(KEYS) + 9 * 2 + 9 + 3 + fp_len + 2 * 19 + 2 * 5
            + readings * (3 + 6 * 9) + readings * (3 + 2 * 9)
            + agents * 9 + agents * (1 + 2 * 9) + agents * (3 + 5 * 9))


class SenseWriter:
    """The world's sense writer: :func:`encode_sense` and its reusable buffers (one per world
    node), or, when :data:`ENABLED` is False at construction (or ``compiled=False``),
    :func:`plain_sense`."""

    def __init__(self, readings: int, agents: int, fp: str, compiled=None) -> None:
        self.compiled = ENABLED if compiled is None else compiled
        self.readings, self.agents = readings, agents
        self.fp_text = fp
        self.fp = np.frombuffer(fp.encode("ascii"), dtype=np.uint8).copy()
        self.buf = np.empty(buffer_size(readings, agents, len(self.fp)), dtype=np.uint8)
        self.sf = np.zeros(1, dtype=np.float64)
        self.su = self.sf.view(np.uint64)
        self.no_rel = np.zeros((0, 5))
        self.no_ms = np.zeros((0, 2), dtype=np.int64)

    def sense(self, seq: int, t: float, tick: int, p, vel, mics, track, live, ms=None,
              rel=None) -> bytes:
        """The bytes of ``wire.encode("sense", "world", seq, t, tick=, fp=, p=, vel=, mics=,
        track=, live=, map_seq=ms | rel=rel)`` (arrays as the lists they hold)."""
        if not self.compiled:
            return plain_sense(seq, t, tick, self.fp_text, p, vel, mics, track, live, ms, rel)
        if (len(mics) > self.readings or len(track) > self.readings or len(live) > self.agents
                or (ms is not None and len(ms) > self.agents)
                or (rel is not None and len(rel) > self.agents)):
            raise ValueError("a sense larger than this writer's buffer was sized for")
        tail = 0 if rel is None else 1
        n = encode_sense(self.buf, seq, t, tick, self.fp, p, vel, mics, track, live, tail,
                         self.no_ms if ms is None else ms, self.no_rel if rel is None else rel,
                         self.sf, self.su)
        return self.buf[:n].tobytes()


def plain_sense(seq, t, tick, fp, p, vel, mics, track, live, ms=None, rel=None) -> bytes:
    """The same sense through :func:`wire.encode` (the reference; the fallback)."""
    fields = dict(tick=tick, fp=fp, p=p.tolist(), vel=vel.tolist(), mics=mics.tolist(),
                  track=track.tolist(), live=live.tolist())
    if rel is None:
        fields["map_seq"] = ms.tolist()
    else:
        fields["rel"] = rel.tolist()
    return wire.encode("sense", "world", seq, t, **fields)


def probes() -> list:
    """Argument tuples of :meth:`SenseWriter.sense` for the import check and the tests."""
    nxt = np.nextafter
    ints = [0, 1, 31, 32, 127, 128, 255, 256, 65535, 65536, 2 ** 32 - 1, 2 ** 32, 2 ** 62]
    floats = [0.0, -0.0, 1.5, -2.25, 1e-300, 5e-324, -1e300, 1.7976931348623157e308,
              nxt(1.0, 2.0), np.inf, -np.inf]
    out = []
    for k, v in enumerate(ints):
        m = 1 + k % 12
        mics = np.array([[floats[(r + c) % len(floats)] for c in range(6)] for r in range(m)])
        track = np.array([[floats[(r + 3) % len(floats)], float(r)] for r in range(m)])
        live = np.arange(min(k * 2, 40), dtype=np.int64)
        ms = np.array([[j, v if j == 0 else j] for j in range(k % 18)], dtype=np.int64
                      ).reshape(-1, 2)
        p = np.array([floats[k % len(floats)], -1.0])
        vel = np.array([0.5, floats[(k + 5) % len(floats)]])
        out.append((1 + v, floats[k % 4] + 0.01, v, p, vel, mics, track, live, ms, None))
        rel = np.array([[float(j), 1.0, -2.0, floats[j % len(floats)], 0.0]
                        for j in range(1 + k % 3)])
        out.append((1 + v, 0.02, v, p, vel, mics, track, live, None, rel))
    for m in (15, 16, 1000):     # array headers at their boundaries
        rows = np.linspace(0.0, 1.0, m * 6).reshape(m, 6)
        out.append((3, 0.5, 7, np.zeros(2), np.zeros(2), rows, rows[:, :2].copy(),
                    np.arange(m % 17, dtype=np.int64), np.zeros((0, 2), np.int64), None))
    return out


def self_check(fp: str = "0123456789abcdef") -> list:
    """The probes whose compiled bytes differ from :func:`wire.encode`'s ([] when none do)."""
    w = SenseWriter(1000, 64, fp, compiled=True)
    bad = []
    for seq, t, tick, p, vel, mics, track, live, ms, rel in probes():
        want = plain_sense(seq, t, tick, fp, p, vel, mics, track, live, ms, rel)
        got = w.sense(seq, t, tick, p, vel, mics, track, live, ms, rel)
        if got != want:
            bad.append((seq, tick, len(mics), rel is not None))
    return bad


def _check() -> bool:
    try:
        bad = self_check()
    except Exception as exc:  # a compile or runtime failure: keep the plain path
        log.warning("soundseek: the compiled sense writer failed its check (%s); using "
                    "wire.encode", exc)
        return False
    if bad:
        log.warning("soundseek: the compiled sense writer differs from wire.encode on %d "
                    "probes (e.g. %r); using wire.encode", len(bad), bad[0])
        return False
    return True


ENABLED = _check()

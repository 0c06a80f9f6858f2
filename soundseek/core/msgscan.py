"""Compiled scanners that validate the two most frequent messages straight from their msgpack bytes.

A run's traffic is mostly ``sense`` (the world's readings, hundreds of floats each) and ``cmd``
messages. Unpacking them into Python objects and then checking every field costs the ground
station far more than the rest of its work, and the world a good part of its tick.
:func:`scan_sense` and :func:`scan_cmd` walk the msgpack bytes once, in compiled code, and accept
a message only if it is in the plain form the nodes write *and* the wire contract
(:func:`soundseek.core.wire.decode`) accepts it (:func:`decode_sense` is the same walk that also
returns the sense's values, for the agents, which use them):

* a map (fixmap) of known field names (fixstr) without repeats, every required field present;
* header ``v`` = 1, ``kind`` and ``sender`` as expected, ``fp`` (sense) ASCII of ≤ 64
  characters, ``seq`` and ``tick`` integers in [0, 2^62], ``t`` in [0, 1e9];
* numbers as float64 (or small non-negative integers), finite and within the field's bounds;
  arrays (fixarray / array16 / array32) of the exact row length; integer lists in range;
* nothing after the map.

Anything else — another encoding of the same values, an empty array, a bound hit, a truncated
payload — returns 0 ("not sure") and the caller falls back to the full decoder, which decides and
gives the reason. So a scanner never accepts what the contract rejects; it only makes the common
valid case cheap.
"""
from __future__ import annotations

import math

import numpy as np

from soundseek.core import jit

#: compiled, cached, and holding the GIL: a scan takes about a microsecond, and giving the GIL
#: away for it would only make the receiving threads fight for it
kernel = jit.kernel(nogil=False)
_inlined = jit.kernel(nogil=False, inline=True)     # small steps shared by both scanners

# field ids; KEYS[i] holds the name bytes of field i (padded), KLEN[i] its length
_NAMES = ["v", "kind", "sender", "seq", "t", "tick", "p", "vel", "mics", "track", "rel", "live",
          "map_seq", "u", "mode", "fmode", "fp"]
(F_V, F_KIND, F_SENDER, F_SEQ, F_T, F_TICK, F_P, F_VEL, F_MICS, F_TRACK, F_REL, F_LIVE,
 F_MAPSEQ, F_U, F_MODE, F_FMODE, F_FP) = range(len(_NAMES))
KEYS = np.zeros((len(_NAMES), 8), dtype=np.uint8)
KLEN = np.zeros(len(_NAMES), dtype=np.int64)
for _i, _n in enumerate(_NAMES):
    KEYS[_i, :len(_n)] = np.frombuffer(_n.encode(), dtype=np.uint8)
    KLEN[_i] = len(_n)

SENSE = np.frombuffer(b"sense", dtype=np.uint8).copy()
WORLD = np.frombuffer(b"world", dtype=np.uint8).copy()
CMD = np.frombuffer(b"cmd", dtype=np.uint8).copy()

_SENSE_REQUIRED = sum(1 << f for f in (F_V, F_KIND, F_SENDER, F_SEQ, F_T, F_TICK, F_P, F_VEL,
                                       F_MICS, F_TRACK, F_LIVE))
_SENSE_ALLOWED = _SENSE_REQUIRED | (1 << F_REL) | (1 << F_MAPSEQ) | (1 << F_FP)
_CMD_REQUIRED = sum(1 << f for f in (F_V, F_KIND, F_SENDER, F_SEQ, F_T, F_TICK, F_U, F_MODE,
                                     F_MAPSEQ))
_CMD_ALLOWED = _CMD_REQUIRED | (1 << F_FMODE)

_MAX_INT = 2 ** 62
_COORD = 1e6          # wire.MAX_COORD
_INTENS = 1e300
_MAX_READINGS = 1000  # wire.MAX_READINGS
_MAX_AGENTS = 1024    # wire.MAX_AGENTS
_MAP_SEQ = 2 ** 40


@kernel
def _be(b, i, k):
    """The big-endian unsigned integer of bytes b[i:i+k]."""
    v = np.uint64(0)
    for j in range(k):
        v = (v << np.uint64(8)) | np.uint64(b[i + j])
    return v


@kernel
def _f64(bits):
    """The IEEE 754 double with these bits (NaN for every NaN, ±inf)."""
    neg = (bits >> np.uint64(63)) != np.uint64(0)
    e = np.int64((bits >> np.uint64(52)) & np.uint64(0x7ff))
    m = bits & np.uint64(0xFFFFFFFFFFFFF)
    if e == 0x7ff:
        x = np.inf if m == np.uint64(0) else np.nan
    elif e == 0:
        x = math.ldexp(float(m), -1074)
    else:
        x = math.ldexp(float(m | np.uint64(1 << 52)), int(e) - 1075)
    return -x if neg else x


@kernel
def _uint(b, i, n):
    """(ok, value, next) of a non-negative msgpack integer at i (value ≤ 2^62)."""
    if i >= n:
        return False, 0, i
    c = b[i]
    if c <= 0x7f:
        return True, np.int64(c), i + 1
    if 0xcc <= c <= 0xcf:
        k = 1 << (c - 0xcc)
        if i + 1 + k > n:
            return False, 0, i
        v = _be(b, i + 1, k)
        if v > np.uint64(_MAX_INT):
            return False, 0, i
        return True, np.int64(v), i + 1 + k
    return False, 0, i


@kernel
def _number(b, i, n):
    """(ok, value, next) of a float64 or small non-negative integer at i."""
    if i >= n:
        return False, 0.0, i
    c = b[i]
    if c == 0xcb:
        if i + 9 > n:
            return False, 0.0, i
        return True, _f64(_be(b, i + 1, 8)), i + 9
    if c <= 0x7f:
        return True, float(c), i + 1
    return False, 0.0, i


@kernel
def _arr(b, i, n):
    """(length, next) of an array header at i, or (-1, i)."""
    if i >= n:
        return -1, i
    c = b[i]
    if 0x90 <= c <= 0x9f:
        return np.int64(c - 0x90), i + 1
    if c == 0xdc:
        if i + 3 > n:
            return -1, i
        return np.int64(_be(b, i + 1, 2)), i + 3
    if c == 0xdd:
        if i + 5 > n:
            return -1, i
        return np.int64(_be(b, i + 1, 4)), i + 5
    return -1, i


@kernel
def _str_is(b, i, n, want):
    """(equal, next) for a fixstr at i compared with the bytes ``want``."""
    if i >= n:
        return False, i
    c = b[i]
    if not (0xa0 <= c <= 0xbf):
        return False, i
    m = c - 0xa0
    if m != want.shape[0] or i + 1 + m > n:
        return False, i
    for j in range(m):
        if b[i + 1 + j] != want[j]:
            return False, i
    return True, i + 1 + m


@kernel
def _ascii(b, i, n, maxlen):
    """next index after a str (fixstr or str8) of at most ``maxlen`` ASCII characters, or -1."""
    if i >= n:
        return -1
    c = b[i]
    if 0xa0 <= c <= 0xbf:
        m = np.int64(c - 0xa0)
        i += 1
    elif c == 0xd9 and i + 1 < n:
        m = np.int64(b[i + 1])
        i += 2
    else:
        return -1
    if m > maxlen or i + m > n:
        return -1
    for j in range(m):
        if b[i + j] >= 0x80:
            return -1
    return i + m


@kernel
def _key(b, i, n, keys, klen):
    """(field id, next) of a fixstr field name at i, or (-1, i) for an unknown name."""
    if i >= n:
        return -1, i
    c = b[i]
    if not (0xa0 <= c <= 0xbf):
        return -1, i
    m = c - 0xa0
    if i + 1 + m > n:
        return -1, i
    for k in range(keys.shape[0]):
        if klen[k] != m:
            continue
        same = True
        for j in range(m):
            if b[i + 1 + j] != keys[k, j]:
                same = False
                break
        if same:
            return k, i + 1 + m
    return -1, i


@kernel
def _rows(b, i, n, ncols, lo, hi, maxlen):
    """next index after an array of 1..maxlen rows of ncols numbers in [lo, hi], or -1.

    With lo <= 0 <= hi a float64 is checked on its bits: for a double of sign s and magnitude
    bits m (exponent and mantissa as an unsigned integer), the order of m is the order of
    |x| (NaN and ±inf above every finite number), so x >= lo is m <= bits(-lo) for s = 1 and
    x <= hi is m <= bits(hi) for s = 0 — exactly the comparisons of the decoded value."""
    rows, i = _arr(b, i, n)
    if rows < 1 or rows > maxlen:
        return -1
    if not (lo <= 0.0 <= hi):
        for _r in range(rows):
            m, i = _arr(b, i, n)
            if m != ncols:
                return -1
            for _c in range(ncols):
                ok, x, i = _number(b, i, n)
                if not ok or not (lo <= x <= hi):
                    return -1
        return i
    neg_max = _bits(-lo)
    pos_max = _bits(hi)
    sign = np.uint64(1) << np.uint64(63)
    for _r in range(rows):
        m, i = _arr(b, i, n)
        if m != ncols:
            return -1
        for _c in range(ncols):
            if i >= n:
                return -1
            c = b[i]
            if c == 0xcb:
                if i + 9 > n:
                    return -1
                v = _be(b, i + 1, 8)
                if v & sign:
                    if (v & ~sign) > neg_max:
                        return -1
                elif v > pos_max:
                    return -1
                i += 9
            elif c <= 0x7f:
                if not (float(c) <= hi):
                    return -1
                i += 1
            else:
                return -1
    return i


@kernel
def _bits(x):
    """The IEEE 754 bits of a finite double x >= 0 (inverse of _f64 there)."""
    if x == 0.0:
        return np.uint64(0)
    m, e = math.frexp(x)            # x = m * 2**e, 0.5 <= m < 1
    if e - 1 + 1023 <= 0:           # subnormal
        return np.uint64(int(math.ldexp(x, 1074)))
    return (np.uint64(e - 1 + 1023) << np.uint64(52)) | (
        np.uint64(int(math.ldexp(m, 53))) & np.uint64(0xFFFFFFFFFFFFF))


@kernel
def _vec2(b, i, n):
    """(ok, x, y, next) of a list of two coordinates."""
    m, i = _arr(b, i, n)
    if m != 2:
        return False, 0.0, 0.0, i
    ok, x, i = _number(b, i, n)
    if not ok or not (-_COORD <= x <= _COORD):
        return False, 0.0, 0.0, i
    ok, y, i = _number(b, i, n)
    if not ok or not (-_COORD <= y <= _COORD):
        return False, 0.0, 0.0, i
    return True, x, y, i


@_inlined
def _map_start(b):
    """(number of fields, payload length) if ``b`` opens with a fixmap, else (-1, length)."""
    n = len(b)
    if n < 1 or n > (1 << 20) or not (0x80 <= b[0] <= 0x8f):
        return -1, n
    return np.int64(b[0] - 0x80), n


@_inlined
def _field(b, i, n, seen, allowed):
    """(field id, ``seen`` with it, next) of the key at i: a known name, in ``allowed`` (a bit
    set) and not in ``seen``; (-1, seen, i) otherwise."""
    fid, i = _key(b, i, n, KEYS, KLEN)
    if fid < 0:
        return -1, seen, i
    bit = 1 << fid
    if (seen & bit) or not (allowed & bit):
        return -1, seen, i
    return fid, seen | bit, i


@_inlined
def _header(b, i, n, fid, seq, tick, t):
    """(next or -1, seq, tick, t) after a header field (v, seq, t or tick) at i: the value read
    replaces its own of ``seq``, ``tick`` and ``t``."""
    if fid == F_T:
        ok, x, i = _number(b, i, n)
        if not ok or not (0.0 <= x <= 1e9):
            return -1, seq, tick, t
        return i, seq, tick, x
    ok, v, i = _uint(b, i, n)
    if not ok or (fid == F_V and v != 1) or not (fid == F_V or fid == F_SEQ or fid == F_TICK):
        return -1, seq, tick, t
    if fid == F_SEQ:
        return i, v, tick, t
    if fid == F_TICK:
        return i, seq, v, t
    return i, seq, tick, t


@kernel
def _fill_rows(b, i, n, ncols, lo, hi, maxlen):
    """(next index or -1, the rows) of an array of 1..maxlen rows of ncols numbers in [lo, hi]:
    :func:`_rows` that also decodes (the comparisons on the decoded values, which the bit
    comparisons of :func:`_rows` equal)."""
    rows, i = _arr(b, i, n)
    if rows < 1 or rows > maxlen:
        return -1, np.empty((0, ncols))
    out = np.empty((rows, ncols))
    for r in range(rows):
        m, i = _arr(b, i, n)
        if m != ncols:
            return -1, out
        for c in range(ncols):
            ok, x, i = _number(b, i, n)
            if not ok or not (lo <= x <= hi):
                return -1, out
            out[r, c] = x
    return i, out


@kernel
def _sense_walk(b, fill):
    """The walk of :func:`scan_sense`; with ``fill`` it also decodes the fields (else the arrays
    come back empty): ``(ok, seq, tick, t, fp start, fp end, p_x, p_y, v_x, v_y, mics, track,
    rel, live, map_seq, has rel, has map_seq)``."""
    mics = np.empty((0, 6))
    track = np.empty((0, 2))
    rel = np.empty((0, 5))
    live = np.empty(0, np.int64)
    ms = np.empty((0, 2), np.int64)
    fields, n = _map_start(b)
    if fields < 0:
        return (0, 0, 0, 0.0, -1, -1, 0.0, 0.0, 0.0, 0.0, mics, track, rel, live, ms, False,
                False)
    i = 1
    seen = 0
    seq = 0
    tick = 0
    t = 0.0
    fps = -1
    fpe = -1
    px = py = vx = vy = 0.0
    for _k in range(fields):
        fid, seen, i = _field(b, i, n, seen, _SENSE_ALLOWED)
        if fid < 0:
            break
        if fid == F_KIND:
            ok, i = _str_is(b, i, n, SENSE)
            if not ok:
                i = -1
        elif fid == F_SENDER:
            ok, i = _str_is(b, i, n, WORLD)
            if not ok:
                i = -1
        elif fid == F_P:
            ok, px, py, i = _vec2(b, i, n)
            if not ok:
                i = -1
        elif fid == F_VEL:
            ok, vx, vy, i = _vec2(b, i, n)
            if not ok:
                i = -1
        elif fid == F_FP:
            fps = i + 1 if (i < n and 0xa0 <= b[i] <= 0xbf) else i + 2
            i = _ascii(b, i, n, 64)
            fpe = i
        elif fid == F_MICS:
            if fill:
                i, mics = _fill_rows(b, i, n, 6, 0.0, _INTENS, _MAX_READINGS)
            else:
                i = _rows(b, i, n, 6, 0.0, _INTENS, _MAX_READINGS)
        elif fid == F_TRACK:
            if fill:
                i, track = _fill_rows(b, i, n, 2, -_COORD, _COORD, _MAX_READINGS)
            else:
                i = _rows(b, i, n, 2, -_COORD, _COORD, _MAX_READINGS)
        elif fid == F_REL:
            if fill:
                i, rel = _fill_rows(b, i, n, 5, -_COORD, _COORD, _MAX_AGENTS)
            else:
                i = _rows(b, i, n, 5, -_COORD, _COORD, _MAX_AGENTS)
        elif fid == F_LIVE:
            m, i = _arr(b, i, n)
            if m < 0 or m > _MAX_AGENTS:
                break
            if fill:
                live = np.empty(m, np.int64)
            for j in range(m):
                ok, v, i = _uint(b, i, n)
                if not ok or v >= _MAX_AGENTS:
                    i = -1
                    break
                if fill:
                    live[j] = v
        elif fid == F_MAPSEQ:
            m, i = _arr(b, i, n)
            if m < 0 or m > _MAX_AGENTS:
                break
            if fill:
                ms = np.empty((m, 2), np.int64)
            for j in range(m):
                two, i = _arr(b, i, n)
                if two != 2:
                    i = -1
                    break
                ok, v, i = _uint(b, i, n)
                if not ok or v >= _MAX_AGENTS:
                    i = -1
                    break
                ok, w, i = _uint(b, i, n)
                if not ok or w >= _MAP_SEQ:
                    i = -1
                    break
                if fill:
                    ms[j, 0] = v
                    ms[j, 1] = w
        else:
            i, seq, tick, t = _header(b, i, n, fid, seq, tick, t)
        if i < 0:
            break
    else:
        if (seen & _SENSE_REQUIRED) == _SENSE_REQUIRED and i == n:
            return (1, seq, tick, t, fps, fpe, px, py, vx, vy, mics, track, rel, live, ms,
                    (seen & (1 << F_REL)) != 0, (seen & (1 << F_MAPSEQ)) != 0)
    return (0, 0, 0, 0.0, -1, -1, 0.0, 0.0, 0.0, 0.0, mics, track, rel, live, ms, False, False)


@kernel
def scan_sense(b):
    """``(1, seq, tick, t, fp start, fp end)`` if ``b`` is a plain, valid sense message (the
    fingerprint ``fp`` is ``b[start:end]`` as ASCII, start −1 when there is none), else
    ``(0, 0, 0, 0.0, -1, -1)``."""
    r = _sense_walk(b, False)
    return r[0], r[1], r[2], r[3], r[4], r[5]


@kernel
def decode_sense(b):
    """:func:`scan_sense` that also decodes: ``(ok, seq, tick, t, fp start, fp end, p_x, p_y,
    v_x, v_y, mics, track, rel, live, map_seq, has rel, has map_seq)``; the arrays are float64
    rows (mics 6 columns, track 2, rel 5) and int64 (live, map_seq as [agent, seq] rows)."""
    return _sense_walk(b, True)


@kernel
def scan_cmd(b, agent):
    """``(1, seq, tick, map_seq, fmode state, t, u_x, u_y, mode, fmode)`` if ``b`` is a plain,
    valid cmd message of ``agent`` (fmode state: 0 absent, 1 nil, 2 a number), else (0, ...)."""
    bad = (0, 0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0)
    fields, n = _map_start(b)
    if fields < 0:
        return bad
    i = 1
    seen = 0
    seq = 0
    tick = 0
    map_seq = 0
    fstate = 0
    t = 0.0
    ux = 0.0
    uy = 0.0
    mode = 0.0
    fmode = 0.0
    for _k in range(fields):
        fid, seen, i = _field(b, i, n, seen, _CMD_ALLOWED)
        if fid < 0:
            return bad
        if fid == F_KIND:
            ok, i = _str_is(b, i, n, CMD)
            if not ok:
                return bad
        elif fid == F_SENDER:
            ok, v, i = _uint(b, i, n)
            if not ok or v != agent:
                return bad
        elif fid == F_U:
            ok, ux, uy, i = _vec2(b, i, n)
            if not ok:
                return bad
        elif fid == F_MODE:
            ok, mode, i = _number(b, i, n)
            if not ok or not (0.0 <= mode <= 1.0):
                return bad
        elif fid == F_MAPSEQ:
            ok, map_seq, i = _uint(b, i, n)
            if not ok or map_seq > _MAP_SEQ:
                return bad
        elif fid == F_FMODE:
            if i < n and b[i] == 0xc0:
                fstate = 1
                i += 1
            else:
                ok, fmode, i = _number(b, i, n)
                if not ok or not (0.0 <= fmode <= 1.0):
                    return bad
                fstate = 2
        else:
            i, seq, tick, t = _header(b, i, n, fid, seq, tick, t)
        if i < 0:
            return bad
    if (seen & _CMD_REQUIRED) != _CMD_REQUIRED or i != n:
        return bad
    return 1, seq, tick, map_seq, fstate, t, ux, uy, mode, fmode

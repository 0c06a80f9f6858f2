"""A faster :func:`soundseek.core.wire.decode_on_key` for the high-rate keys.

Every node validates what it receives: the ground station every message of a run (sense, cmd,
status and reading messages come by thousands per second), an agent its senses and the world the
agents' commands, on the lockstep's critical path. :func:`decode_on_key` accepts exactly the
messages :func:`soundseek.core.wire.decode_on_key` accepts, with the same decoded values, and for
everything else raises the contract's own :class:`~soundseek.core.wire.WireError` — only faster:

* sense and cmd messages are first checked (and a sense decoded) straight from their bytes by
  compiled scanners (:mod:`soundseek.core.msgscan`);
* otherwise the checks of a kind run inlined in one function (instead of a loop over per-field
  closures), and a numeric array is converted with the contract's own ``np.array(v, float64)``
  and then checked in one compiled pass ("finite and within [lo, hi]");
* anything unusual (an unexpected type or encoding, an empty array, a bound hit, any exception,
  a kind without a fast path) goes to :func:`soundseek.core.wire.decode_on_key`, which decides.

So a fast path only ever *accepts* messages the contract accepts; what it is unsure of, the contract
decides, with its reason. Should ``soundseek/core/wire.py`` change under it, two guards keep it honest:
a kind whose field names (required and optional) or whose limits differ from those written here
loses its fast path, and at import a set of probe messages — valid ones, and each field at and
beyond its bounds, missing, repeated, of the wrong type — must get the same verdict from both;
any disagreement switches the fast paths off (with a warning). ``tests/test_recorder.py`` runs the
probes and mutated real messages too.

With ``full=False`` (what the ground station uses) a valid sense message comes back as its header
fields, ``tick`` and ``fp`` (if it has one) only: its readings are validated, not built, since the
station never looks at them.
"""
from __future__ import annotations

import itertools
import logging
import math

import msgpack
import numpy as np

from soundseek.core import msgscan
from soundseek.core import wire
from soundseek.core.jit import JIT_ENABLED, kernel

log = logging.getLogger("soundseek")

_HEADER = frozenset(("v", "kind", "sender", "seq", "t"))
_ROLES = frozenset(("explorer", "leader", "follower"))     # wire.ROLES
_INT_MAX = 2 ** 62
_MAP_SEQ_MAX = 2 ** 40
_C = 1e6            # wire.MAX_COORD
_I_MAX = 1e300      # bound of intensities

#: what the fast paths were written for: kind -> (required fields, optional fields)
FIELDS = {
    "sense": ({"tick", "p", "vel", "mics", "track", "live"}, {"rel", "map_seq", "fp"}),
    "cmd": ({"tick", "u", "mode", "map_seq"}, {"fmode"}),
    "status": ({"tick", "mode", "mu_s", "P", "K", "mu_theta", "switches", "role", "detections",
                "p"}, {"map"}),
    "reading": ({"tick", "intens", "track"}, set()),
}
#: the contract's limits the fast paths hard-code
LIMITS = {"VERSION": 1, "MAX_PAYLOAD": 1 << 20, "MAX_AGENTS": 1024, "MAX_READINGS": 1000,
          "MAX_COORD": 1e6}


class _Slow(Exception):
    """The fast path declines: the wire contract decides."""


@kernel
def _within(a, lo, hi):
    """Every entry of the 1-D array ``a`` is a number in [lo, hi] (NaN and ±inf are not)."""
    for i in range(a.shape[0]):
        x = a[i]
        if not (lo <= x <= hi):
            return False
    return True


def _num(v, lo, hi):
    t = type(v)
    if t is float:
        f = v
    elif t is int:
        f = float(v)
    else:
        raise _Slow
    if f - f == 0.0 and lo <= f <= hi:
        return f
    raise _Slow


def _int(v, lo=0, hi=_INT_MAX):
    if type(v) is int and lo <= v <= hi:
        return v
    raise _Slow


def _vec2(v):
    if type(v) is list and len(v) == 2:
        return [_num(v[0], -_C, _C), _num(v[1], -_C, _C)]
    raise _Slow


def _str(v, maxlen):
    if type(v) is str and len(v) <= maxlen:
        return v
    raise _Slow


_NUMBERS = frozenset((int, float))
_LISTS = frozenset((list,))


def _rows(v, ncols, lo, hi, maxlen):
    """Same result as ``wire._array(v, (ncols,), lo, hi, maxlen)`` (ncols 0: 1-D) or _Slow."""
    if type(v) is not list or not v or len(v) > maxlen:
        raise _Slow
    if ncols:       # numbers only (numpy would take booleans and numeric strings as floats)
        if not _LISTS.issuperset(map(type, v)) or not _NUMBERS.issuperset(
                map(type, itertools.chain.from_iterable(v))):
            raise _Slow
    elif not _NUMBERS.issuperset(map(type, v)):
        raise _Slow
    arr = np.array(v, dtype=np.float64)
    if ncols:
        if arr.ndim != 2 or arr.shape[1] != ncols:
            raise _Slow
        flat = arr.reshape(-1)
    else:
        if arr.ndim != 1:
            raise _Slow
        flat = arr
    if not _within(flat, lo, hi):
        raise _Slow
    return arr


def _agents(v):
    if type(v) is list and len(v) <= 1024:
        for x in v:
            if type(x) is not int or not 0 <= x < 1024:
                raise _Slow
        return v
    raise _Slow


def _id_counts(v):
    if type(v) is list and len(v) <= 1024:
        for x in v:
            if (type(x) is not list or len(x) != 2 or type(x[0]) is not int
                    or type(x[1]) is not int or not 0 <= x[0] < 1024 or not 0 <= x[1] < 2 ** 40):
                raise _Slow
        return v
    raise _Slow


def _unpack(payload):
    if type(payload) is not bytes or len(payload) > (1 << 20):
        raise _Slow
    doc = msgpack.unpackb(payload, raw=False, strict_map_key=True, max_array_len=100000,
                          max_map_len=64, max_str_len=65536, max_bin_len=65536)
    if type(doc) is not dict or type(doc.get("v")) is not int or doc["v"] != 1:
        raise _Slow
    if wire.map_size(payload) != len(doc):        # a field repeated
        raise _Slow
    doc["seq"] = _int(doc.get("seq"), 0, _INT_MAX)
    doc["t"] = _num(doc.get("t"), 0.0, 1e9)
    return doc


def _fields(kind):
    req, opt = FIELDS[kind]
    return frozenset(req), frozenset(_HEADER | req | opt)


_SENSE_REQ, _SENSE_ALL = _fields("sense")
_CMD_REQ, _CMD_ALL = _fields("cmd")
_STATUS_REQ, _STATUS_ALL = _fields("status")
_READING_REQ, _READING_ALL = _fields("reading")


def _sense(doc):
    if doc.get("kind") != "sense" or doc.get("sender") != "world" or type(doc["sender"]) is not str:
        raise _Slow
    if not (_SENSE_REQ <= doc.keys() <= _SENSE_ALL):
        raise _Slow
    doc["tick"] = _int(doc["tick"])
    if "fp" in doc:
        _str(doc["fp"], 64)
    doc["p"] = _vec2(doc["p"])
    doc["vel"] = _vec2(doc["vel"])
    doc["mics"] = _rows(doc["mics"], 6, 0.0, _I_MAX, 1000)
    doc["track"] = _rows(doc["track"], 2, -_C, _C, 1000)
    if "rel" in doc:
        doc["rel"] = _rows(doc["rel"], 5, -_C, _C, 1024)
    doc["live"] = _agents(doc["live"])
    if "map_seq" in doc:
        doc["map_seq"] = _id_counts(doc["map_seq"])
    return doc


def _cmd(doc):
    if not (_CMD_REQ <= doc.keys() <= _CMD_ALL):
        raise _Slow
    doc["tick"] = _int(doc["tick"])
    doc["u"] = _vec2(doc["u"])
    doc["mode"] = _num(doc["mode"], 0.0, 1.0)
    doc["map_seq"] = _int(doc["map_seq"], 0, _MAP_SEQ_MAX)
    if "fmode" in doc and doc["fmode"] is not None:
        doc["fmode"] = _num(doc["fmode"], 0.0, 1.0)
    return doc


def _status(doc):
    if not (_STATUS_REQ <= doc.keys() <= _STATUS_ALL):
        raise _Slow
    doc["tick"] = _int(doc["tick"])
    doc["mode"] = _num(doc["mode"], 0.0, 1.0)
    doc["mu_s"] = _num(doc["mu_s"], -1e9, 1e9)
    P = doc["P"]
    if not (type(P) is float and P == math.inf):
        doc["P"] = _num(P, 0.0, math.inf)
    doc["K"] = _num(doc["K"], 0.0, math.inf)
    doc["mu_theta"] = _num(doc["mu_theta"], -4.0, 4.0)
    doc["switches"] = _int(doc["switches"])
    if type(doc["role"]) is not str or doc["role"] not in _ROLES:
        raise _Slow
    doc["detections"] = _int(doc["detections"])
    doc["p"] = _vec2(doc["p"])
    if "map" in doc:
        _str(doc["map"], 64)
    return doc


def _reading(doc):
    if doc.keys() != _READING_ALL:
        raise _Slow
    doc["tick"] = _int(doc["tick"])
    doc["intens"] = _rows(doc["intens"], 0, 0.0, _I_MAX, 1000)
    doc["track"] = _rows(doc["track"], 2, -_C, _C, 1000)
    return doc


_AGENT_KINDS = {"cmd": _cmd, "status": _status, "reading": _reading}


_enabled: set = set()      # kinds with a fast path (see _guard)
_scan_ok = False           # the compiled scanners are in use


def decode_on_key(run: str, key: str, payload, full: bool = True) -> dict:
    """:func:`soundseek.core.wire.decode_on_key`, faster for sense, cmd, status and reading.

    With ``full=False`` a valid sense message may come back as its header fields (``v``,
    ``kind``, ``sender``, ``seq``, ``t``), ``tick`` and ``fp`` only — validated all the same.
    """
    return decode_known(run, key, payload, wire.kind_of_key(run, key), full)


def decode_known(run: str, key: str, payload, info, full: bool = True) -> dict:
    """:func:`decode_on_key` with the key's ``wire.kind_of_key(run, key)`` given as ``info``
    (a caller that sees the same keys again and again looks it up once per key)."""
    if info is not None and info[0] in _enabled:
        kind, agent = info
        try:
            if _scan_ok and type(payload) is bytes:
                if kind == "sense":
                    if not full:
                        ok, seq, tick, t, fps, fpe = _scan_sense(payload)
                        if ok:
                            return _sense_head(payload, seq, t, tick, fps, fpe)
                    else:
                        (ok, seq, tick, t, fps, fpe, px, py, vx, vy, mics, track, rel, live, ms,
                         has_rel, has_ms) = _decode_sense(payload)
                        if ok:
                            doc = _sense_head(payload, seq, t, tick, fps, fpe)
                            doc["p"] = [px, py]
                            doc["vel"] = [vx, vy]
                            doc["mics"] = mics
                            doc["track"] = track
                            if has_rel:
                                doc["rel"] = rel
                            doc["live"] = live.tolist()
                            if has_ms:
                                doc["map_seq"] = ms.tolist()
                            return doc
                elif kind == "cmd":
                    ok, seq, tick, map_seq, fstate, t, ux, uy, mode, fmode = \
                        _scan_cmd(payload, agent)
                    if ok:
                        doc = {"v": 1, "kind": "cmd", "sender": agent, "seq": seq, "t": t,
                               "tick": tick, "u": [ux, uy], "mode": mode, "map_seq": map_seq}
                        if fstate:
                            doc["fmode"] = fmode if fstate == 2 else None
                        return doc
            if kind == "sense":
                return _sense(_unpack(payload))
            doc = _unpack(payload)
            sender = doc.get("sender")
            if doc.get("kind") == kind and type(sender) is int and sender == agent:
                return _AGENT_KINDS[kind](doc)
        except Exception:  # _Slow, or anything the fast checks tripped over
            pass
    return wire.decode_on_key(run, key, payload)


def _sense_head(payload, seq, t, tick, fps, fpe) -> dict:
    """A scanned sense's header fields, ``tick`` and ``fp`` (at ``payload[fps:fpe]``, if any)."""
    doc = {"v": 1, "kind": "sense", "sender": "world", "seq": seq, "t": t, "tick": tick}
    if fps >= 0:
        doc["fp"] = payload[fps:fpe].decode("ascii")
    return doc


_scan_sense = msgscan.scan_sense
_decode_sense = msgscan.decode_sense
_scan_cmd = msgscan.scan_cmd


def _with_int_results(fn):
    """``fn`` with its numpy integer results made ``int``: compiled scanners box integers as
    ``int``, their plain-Python run (``SOUNDSEEK_NO_JIT=1``) returns numpy integers."""
    def call(*args):
        return tuple(int(x) if isinstance(x, np.integer) else x for x in fn(*args))
    return call


if not JIT_ENABLED:
    _scan_sense, _decode_sense, _scan_cmd = map(_with_int_results,
                                                (_scan_sense, _decode_sense, _scan_cmd))


# ---------------------------------------------------------------- guards against contract drift
def _contract_matches() -> set:
    """The kinds whose fields and limits in soundseek.core.wire are the ones written here."""
    if any(getattr(wire, name, None) != value for name, value in LIMITS.items()):
        return set()
    ok = set()
    for kind, (req, opt) in FIELDS.items():
        schema = getattr(wire, "SCHEMAS", {}).get(kind)
        optional = set(getattr(wire, "_OPTIONAL", {}).get(kind, set()))
        if schema is not None and set(schema) == req | opt and optional == opt:
            ok.add(kind)
    return ok


def probes() -> list:
    """(kind, key, payload) probe messages: valid ones and each field at/beyond its limits."""
    run = "probe"
    nxt = math.nextafter
    base = {
        "sense": dict(tick=5, fp="0123456789abcdef", p=[1.0, -2.0], vel=[0.0, 0.5],
                      mics=[[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]] * 3, track=[[0.0, 1.0]] * 3,
                      live=[0, 1, 3], map_seq=[[0, 1], [1, 0]]),
        "cmd": dict(tick=5, u=[0.1, -0.2], mode=1.0, map_seq=3, fmode=0.0),
        "status": dict(tick=5, mode=0.0, mu_s=0.5, P=math.inf, K=3.0, mu_theta=1.0, switches=2,
                       role="explorer", detections=0, p=[3.0, 4.0], map="0123456789abcdef"),
        "reading": dict(tick=5, intens=[1.0, 2.0], track=[[0.0, 1.0], [1.0, 2.0]]),
    }
    bad_values = [None, True, "x", [], [1.0], {"a": 1}, math.nan, math.inf, -math.inf, -1, 0,
                  1, 2 ** 62, 2 ** 62 + 1, 2 ** 40, 2 ** 40 - 1, 1023, 1024, 1e9, nxt(1e9, 2e9),
                  1e6, nxt(1e6, 2e6), -1e6, nxt(-1e6, -2e6), 1e300, nxt(1e300, 1e301), 4.0,
                  nxt(4.0, 5.0), -4.0, 1.0, nxt(1.0, 2.0), -0.0, 1e-300, 0.5, "a" * 64, "a" * 65,
                  [[1.0, 2.0]], [[0.0] * 6], [[0.0] * 5], [[1e300] * 6], [[nxt(1e300, 1e301)] * 6],
                  [[1e6, -1e6]], [[nxt(1e6, 2e6), 0.0]],
                  [1.0, 2.0], [[0, 1]], [[0, 2 ** 40]], [[1024, 0]], [True], [[True, 1]],
                  [[0.0] * 5] * 2, [1024], list(range(1025)), [0.0, 0.0], [1e6, -1e6],
                  [nxt(1e6, 2e6), 0.0], [[math.nan] * 6], [[math.inf, 0.0]],
                  [["1.0"] * 6], [[1.0] * 5 + [True]], ["1.0", 2.0], [1.0, False],
                  [[0.0, "0"]], [b"abcdef"], [[b"1", 0.0]], "follower", "leader", "Explorer",
                  [[0.0] * 6, 1.0], [[1.0, 2.0], [3.0]], 2 ** 63, -2 ** 63]
    out = []
    senders = {"sense": "world", "cmd": 2, "status": 2, "reading": 2}
    keys = {"sense": wire.key_sense(run, 2), "cmd": wire.key_cmd(run, 2),
            "status": wire.key_status(run, 2), "reading": wire.key_reading(run, 2)}

    def enc(kind, fields, sender=None, seq=7, t=1.5, v=1, kind_field=None):
        doc = {"v": v, "kind": kind_field or kind, "sender": senders[kind] if sender is None
               else sender, "seq": seq, "t": t}
        doc.update(fields)
        return msgpack.packb(doc, use_bin_type=True)

    for kind, fields in base.items():
        key = keys[kind]
        out.append((kind, key, enc(kind, fields)))
        if kind == "sense":
            out.append((kind, key, enc(kind, dict(fields, rel=[[1.0, 0.0, 1.0, 0.0, 0.0]]))))
            out.append((kind, key, enc(kind, {k: v for k, v in fields.items()
                                              if k not in ("fp", "map_seq")})))
            out.append((kind, key, enc(kind, dict(fields, mics=[[0.0] * 6] * 1000,
                                                  track=[[0.0, 0.0]] * 1000))))
            out.append((kind, key, enc(kind, dict(fields, mics=[[0.0] * 6] * 1001,
                                                  track=[[0.0, 0.0]] * 1001))))
            out.append((kind, key, enc(kind, dict(fields, rel=[[0.0] * 5] * 1025))))
            out.append((kind, key, enc(kind, dict(fields, live=list(range(1024)),
                                                  map_seq=[[0, 0]] * 1025))))
        if kind == "reading":
            out.append((kind, key, enc(kind, dict(intens=[0.0] * 1001, track=[[0.0, 0.0]] * 1001,
                                                  tick=1))))
        if kind == "status":
            out.append((kind, key, enc(kind, {k: v for k, v in fields.items() if k != "map"})))
        if kind == "cmd":
            out.append((kind, key, enc(kind, dict(fields, fmode=None))))
            out.append((kind, key, enc(kind, {k: v for k, v in fields.items() if k != "fmode"})))
        for name in fields:
            out.append((kind, key, enc(kind, {k: v for k, v in fields.items() if k != name})))
            for bad in bad_values:
                out.append((kind, key, enc(kind, dict(fields, **{name: bad}))))
        out.append((kind, key, enc(kind, dict(fields, extra=1))))
        for sender in ("world", "gs", 0, 3, True, None, 1024):
            out.append((kind, key, enc(kind, fields, sender=sender)))
        for seq in (0, 1, 2 ** 62, 2 ** 62 + 1, -1, 1.0, True, None):
            out.append((kind, key, enc(kind, fields, seq=seq)))
        for t in (0.0, 0, 1e9, nxt(1e9, 2e9), -1e-9, math.nan, math.inf, True, "1"):
            out.append((kind, key, enc(kind, fields, t=t)))
        for v in (0, 2, 1.0, True, None):
            out.append((kind, key, enc(kind, fields, v=v)))
        for other in ("cmd", "sense", "status", "log"):
            out.append((kind, key, enc(kind, fields, kind_field=other)))
        good = enc(kind, fields)
        out += [(kind, key, good[:-1]), (kind, key, good + b"\x00"), (kind, key, b""),
                (kind, key, b"\x90"), (kind, key, bytearray(good))]
        # the same map with a repeated field, and as a map16
        raw = msgpack.packb({"v": 1}, use_bin_type=True)
        out.append((kind, key, bytes([good[0] + 1]) + good[1:] + raw[1:]))
        out.append((kind, key, b"\xde\x00" + bytes([good[0] - 0x80]) + good[1:]))
    return out


def _verdict(fn, run, key, payload, **kw):
    try:
        return True, fn(run, key, payload, **kw)
    except wire.WireError as exc:
        return False, str(exc)


def self_check() -> list:
    """Probes on which the fast paths and the contract disagree ([] when they all agree)."""
    bad = []
    for kind, key, payload in probes():
        want = _verdict(wire.decode_on_key, "probe", key, payload)
        for full in (True, False):
            got = _verdict(decode_on_key, "probe", key, payload, full=full)
            if got[0] != want[0] or (not got[0] and got[1] != want[1]):
                bad.append((kind, payload, full, want, got))
            elif got[0]:
                w, g = want[1], got[1]
                if not all(_same(w[k], g[k]) for k in g) or (full and set(w) != set(g)):
                    bad.append((kind, payload, full, want, got))
    return bad


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (isinstance(a, np.ndarray) and isinstance(b, np.ndarray) and a.shape == b.shape
                and a.dtype == b.dtype and bool(np.array_equal(a, b)))
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return type(a) is type(b) and (a == b or (a != a and b != b))


def _guard() -> None:
    global _scan_ok
    _enabled.clear()
    _enabled.update(_contract_matches())
    _scan_ok = True
    disagreements = self_check()
    if disagreements:
        _enabled.clear()
        _scan_ok = False
        log.warning("soundseek: the fast message checks disagree with soundseek.core.wire on "
                    "%d probes (e.g. %r); using soundseek.core.wire only", len(disagreements),
                    disagreements[0][:3])


_guard()

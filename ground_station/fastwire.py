"""A faster :func:`soundseek.wire.decode_on_key` for the ground station's high-rate keys.

The ground station validates every message of a run (sense, cmd, status, reading: thousands per
second per team). :func:`decode_on_key` gives exactly the answer of
:func:`soundseek.wire.decode_on_key` — the same accepted messages with the same decoded values, the
same rejections with the same reasons — in about a third of the time for those kinds:

* the checks of a kind are inlined in one function instead of a loop over per-field closures;
* a numeric array is converted with the same ``np.array(v, dtype=float64)`` call as the wire
  contract, then one compiled pass checks "finite and within [lo, hi]" (instead of isfinite, all,
  min and max: four numpy calls);
* anything unusual (an unexpected type, an empty array, a tuple, a bound hit, an exception, a kind
  without a fast path) is handed to :func:`soundseek.wire.decode_on_key`, which decides.

So the fast path only ever *accepts* messages the wire contract accepts, and everything it does not
accept goes through the contract itself: validation is not weakened, and the reason of a rejection
is the contract's. ``tests/test_recorder.py`` checks the equivalence on real and mutated messages.
"""
from __future__ import annotations

import math

import msgpack
import numpy as np

from soundseek import wire
from soundseek.jit import kernel

_HEADER = frozenset(("v", "kind", "sender", "seq", "t"))
_SEQ_MAX = 2 ** 62
_INT_MAX = 2 ** 62
_MAP_SEQ_MAX = 2 ** 40
_C = wire.MAX_COORD
_I_MAX = 1e300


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


def _rows(v, ncols, lo, hi, maxlen):
    """Same result as ``wire._array(v, (ncols,), lo, hi, maxlen)`` (ncols 0: 1-D) or _Slow."""
    if type(v) is not list or not v or len(v) > maxlen:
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
    if type(v) is list and len(v) <= wire.MAX_AGENTS:
        for x in v:
            if type(x) is not int or not 0 <= x < wire.MAX_AGENTS:
                raise _Slow
        return v
    raise _Slow


def _id_counts(v):
    if type(v) is list and len(v) <= wire.MAX_AGENTS:
        for x in v:
            if (type(x) is not list or len(x) != 2 or type(x[0]) is not int
                    or type(x[1]) is not int or not 0 <= x[0] < wire.MAX_AGENTS
                    or not 0 <= x[1] < 2 ** 40):
                raise _Slow
        return v
    raise _Slow


def _unpack(payload):
    if type(payload) is not bytes or len(payload) > wire.MAX_PAYLOAD:
        raise _Slow
    doc = msgpack.unpackb(payload, raw=False, strict_map_key=True, max_array_len=100000,
                          max_map_len=64, max_str_len=65536, max_bin_len=65536)
    if type(doc) is not dict or doc.get("v") != wire.VERSION:
        raise _Slow
    doc["seq"] = _int(doc.get("seq"), 0, _SEQ_MAX)
    doc["t"] = _num(doc.get("t"), 0.0, 1e9)
    return doc


_SENSE_REQ = frozenset(("tick", "p", "vel", "mics", "track", "live"))
_SENSE_ALL = _HEADER | _SENSE_REQ | {"rel", "map_seq"}


def _sense(doc):
    if doc.get("kind") != "sense" or doc.get("sender") != "world" or type(doc["sender"]) is not str:
        raise _Slow
    keys = doc.keys()
    if not (_SENSE_REQ <= keys <= _SENSE_ALL):
        raise _Slow
    doc["tick"] = _int(doc["tick"])
    doc["p"] = _vec2(doc["p"])
    doc["vel"] = _vec2(doc["vel"])
    doc["mics"] = _rows(doc["mics"], 6, 0.0, _I_MAX, wire.MAX_READINGS)
    doc["track"] = _rows(doc["track"], 2, -_C, _C, wire.MAX_READINGS)
    if "rel" in doc:
        doc["rel"] = _rows(doc["rel"], 5, -_C, _C, wire.MAX_AGENTS)
    doc["live"] = _agents(doc["live"])
    if "map_seq" in doc:
        doc["map_seq"] = _id_counts(doc["map_seq"])
    return doc


_CMD_REQ = frozenset(("tick", "u", "mode", "map_seq"))
_CMD_ALL = _HEADER | _CMD_REQ | {"fmode"}


def _cmd(doc):
    keys = doc.keys()
    if not (_CMD_REQ <= keys <= _CMD_ALL):
        raise _Slow
    doc["tick"] = _int(doc["tick"])
    doc["u"] = _vec2(doc["u"])
    doc["mode"] = _num(doc["mode"], 0.0, 1.0)
    doc["map_seq"] = _int(doc["map_seq"], 0, _MAP_SEQ_MAX)
    if "fmode" in doc and doc["fmode"] is not None:
        doc["fmode"] = _num(doc["fmode"], 0.0, 1.0)
    return doc


_STATUS_ALL = _HEADER | {"tick", "mode", "mu_s", "P", "K", "mu_theta", "switches", "role",
                         "detections", "p"}


def _status(doc):
    if doc.keys() != _STATUS_ALL:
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
    role = doc["role"]
    if type(role) is not str or len(role) > 4096:
        raise _Slow
    doc["detections"] = _int(doc["detections"])
    doc["p"] = _vec2(doc["p"])
    return doc


_READING_ALL = _HEADER | {"tick", "intens", "track"}


def _reading(doc):
    if doc.keys() != _READING_ALL:
        raise _Slow
    doc["tick"] = _int(doc["tick"])
    doc["intens"] = _rows(doc["intens"], 0, 0.0, _I_MAX, wire.MAX_READINGS)
    doc["track"] = _rows(doc["track"], 2, -_C, _C, wire.MAX_READINGS)
    return doc


_AGENT_KINDS = {"cmd": _cmd, "status": _status, "reading": _reading}


def decode_on_key(run: str, key: str, payload) -> dict:
    """:func:`soundseek.wire.decode_on_key`, faster for sense, cmd, status and reading."""
    info = wire.kind_of_key(run, key)
    if info is not None:
        kind, agent = info
        try:
            if kind == "sense":
                return _sense(_unpack(payload))
            fast = _AGENT_KINDS.get(kind)
            if fast is not None:
                doc = _unpack(payload)
                sender = doc.get("sender")
                if doc.get("kind") == kind and type(sender) is int and sender == agent:
                    return fast(doc)
        except Exception:  # _Slow, or anything the fast checks tripped over
            pass
    return wire.decode_on_key(run, key, payload)

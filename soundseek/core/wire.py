"""The wire contract: every key expression and every message of a run, and their msgpack encoding.

Keys live under one prefix per run, ``soundseek/<run>/...``. A message is a msgpack map with the
protocol version ``v``, the message ``kind``, the ``sender`` (``"world"``, ``"gs"`` or an agent
id), a per-sender sequence number ``seq`` and the sim time ``t`` [s]. :func:`decode` validates
everything a message can be checked for on its own, before a node sees it, and raises
:class:`WireError` with the reason otherwise:

* the payload: bytes, at most :data:`MAX_PAYLOAD` of them (checked before unpacking), one msgpack
  map and nothing after it, each field once (a repeated field is refused, not "last one wins");
* the header: ``v`` the integer :data:`VERSION`, a known ``kind``, a valid ``sender``, ``seq`` and
  ``t`` of the right type and range;
* the fields: exactly the kind's fields (required ones present, no unknown ones), each of its
  type (a number is an int or a float, never a bool or a numeric string), finite, within its
  bounds; arrays rectangular, of the right row length and at most their length cap.

:func:`decode_on_key` also checks that a message belongs on its key (kind, and the sender an
agent key or a world key names); :func:`decode_reply` does the same for query replies. What needs
the scenario or the receiver's state (agent ids against the team size, the sim time against the
receiver's clock, replays) is checked by :class:`soundseek.core.guard.Guard`.
"""
from __future__ import annotations

import functools
import itertools
import math
from typing import Any, Callable, Optional

import msgpack
import numpy as np

from soundseek.core.jit import kernel

VERSION = 1
PREFIX = "soundseek"
MAX_PAYLOAD = 1 << 20          #: bytes; larger payloads are rejected unread
MAX_AGENTS = 1024
MAX_READINGS = 1000            #: readings per control period (period ≤ 1 s at 1 ms)
MAX_COORD = 1e6                #: |position| bound [m]
MAX_AREAS = 4096
ROLES = ("explorer", "leader", "follower")            #: an agent's role in a status message
END_REASONS = ("duration", "time limit", "converged")  #: why the world ended the run


class WireError(ValueError):
    """A message that must not reach a node (the text says why)."""


# ---------------------------------------------------------------- keys
@functools.lru_cache(maxsize=256)
def prefix(run: str) -> str:
    if not run or any(c in run for c in "/*$?#") or run.strip() != run:
        raise ValueError(f"bad run name {run!r}: use letters, digits, '-' or '_'")
    return f"{PREFIX}/{run}"


def key_sense(run: str, agent: int) -> str:
    return f"{prefix(run)}/world/sense/{agent}"


def key_world_state(run: str) -> str:
    return f"{prefix(run)}/world/state"


def key_world_end(run: str) -> str:
    return f"{prefix(run)}/world/end"


def key_world_log(run: str) -> str:
    return f"{prefix(run)}/world/log"


def key_cmd(run: str, agent: int) -> str:
    return f"{prefix(run)}/agent/{agent}/cmd"


def key_status(run: str, agent: int) -> str:
    return f"{prefix(run)}/agent/{agent}/status"


def key_final(run: str, agent: int) -> str:
    return f"{prefix(run)}/agent/{agent}/final"


def key_reading(run: str, agent: int) -> str:
    return f"{prefix(run)}/formation/reading/{agent}"


def key_map(run: str, agent: int) -> str:
    """Map changes (and periodic whole replicas) published by ``agent``."""
    return f"{prefix(run)}/map/areas/{agent}"


def key_map_query(run: str, agent: int) -> str:
    """Where ``agent`` answers queries for its whole replica."""
    return f"{prefix(run)}/map/replica/{agent}"


def key_formation_state(run: str, agent: int) -> str:
    """Where a formation leader answers queries for the formation's estimate and mode."""
    return f"{prefix(run)}/formation/state/{agent}"


def key_alive(run: str, role: str, ident: str = "") -> str:
    return f"{prefix(run)}/alive/{role}" + (f"/{ident}" if ident else "")


@functools.lru_cache(maxsize=4096)
def kind_of_key(run: str, key: str) -> Optional[tuple]:
    """(kind, agent id or None) for a data key of this run, None if it is not one."""
    p = prefix(run) + "/"
    if not key.startswith(p):
        return None
    parts = key[len(p):].split("/")
    try:
        if parts[:2] == ["world", "sense"] and len(parts) == 3:
            return "sense", _agent_id(parts[2])
        if parts[0] == "world" and len(parts) == 2 and parts[1] in ("state", "end", "log"):
            return {"state": "world_state", "end": "world_end", "log": "log"}[parts[1]], None
        if parts[0] == "agent" and len(parts) == 3 and parts[2] in ("cmd", "status", "final"):
            return parts[2], _agent_id(parts[1])
        if parts[:2] == ["formation", "reading"] and len(parts) == 3:
            return "reading", _agent_id(parts[2])
        if parts[:2] == ["map", "areas"] and len(parts) == 3:
            return "map", _agent_id(parts[2])
    except WireError:
        return None
    return None


def _agent_id(text: str) -> int:
    if not text.isdigit() or len(text) > 4:
        raise WireError(f"bad agent id {text!r}")
    value = int(text)
    if value >= MAX_AGENTS:
        raise WireError(f"agent id {value} out of range")
    return value


# ---------------------------------------------------------------- field validators
def _num(v, lo=-math.inf, hi=math.inf) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise WireError(f"expected a number, got {type(v).__name__}")
    f = float(v)
    if not math.isfinite(f):
        raise WireError("non-finite number")
    if not lo <= f <= hi:
        raise WireError(f"number {f} outside [{lo}, {hi}]")
    return f


def _num_or_inf(v) -> float:
    """A variance that may be +∞ right after a reset."""
    if isinstance(v, float) and v == math.inf:
        return v
    return _num(v, 0.0)


def _int(v, lo=0, hi=2 ** 62) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise WireError(f"expected an integer, got {type(v).__name__}")
    if not lo <= v <= hi:
        raise WireError(f"integer {v} outside [{lo}, {hi}]")
    return v


def _bool(v) -> bool:
    if not isinstance(v, bool):
        raise WireError(f"expected a boolean, got {type(v).__name__}")
    return v


def _str(v, maxlen=4096) -> str:
    if not isinstance(v, str) or len(v) > maxlen:
        raise WireError("expected a short string")
    return v


def _list(v, item: Callable, maxlen: int, exact: Optional[int] = None) -> list:
    if not isinstance(v, (list, tuple)):
        raise WireError(f"expected a list, got {type(v).__name__}")
    if exact is not None and len(v) != exact:
        raise WireError(f"expected {exact} items, got {len(v)}")
    if len(v) > maxlen:
        raise WireError(f"list too long ({len(v)} > {maxlen})")
    return [item(x) for x in v]


@kernel
def _all_within(a, lo, hi) -> bool:
    """Every entry of the 1-D float array ``a`` is finite and in [lo, hi] (one compiled pass)."""
    for i in range(a.shape[0]):
        x = a[i]
        if not (math.isfinite(x) and lo <= x <= hi):
            return False
    return True


_NUMBER_TYPES = frozenset((int, float))
_ROW_TYPES = frozenset((list, tuple))


def _array(v, tail: tuple, lo: float, hi: float, maxlen: int) -> "np.ndarray":
    """A (n, *tail) float array from nested lists, every entry finite and within [lo, hi]."""
    if not isinstance(v, (list, tuple)):
        raise WireError(f"expected a list, got {type(v).__name__}")
    if len(v) > maxlen:
        raise WireError(f"list too long ({len(v)} > {maxlen})")
    if len(v) == 0:
        return np.zeros((0,) + tail)
    # numbers only: numpy would also take bools, numeric strings and bytes as floats
    if tail:
        if not _ROW_TYPES.issuperset(map(type, v)):
            raise WireError("expected a rectangular array of numbers")
        items = itertools.chain.from_iterable(v)
    else:
        items = v
    if not _NUMBER_TYPES.issuperset(map(type, items)):
        raise WireError("expected numbers (not booleans, strings or other values)")
    try:
        arr = np.array(v, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise WireError("expected a rectangular array of numbers") from None
    if arr.shape[1:] != tail:
        raise WireError(f"expected rows of shape {tail}, got {arr.shape[1:]}")
    if not _all_within(arr.reshape(-1), float(lo), float(hi)):
        if not np.all(np.isfinite(arr)):
            raise WireError("non-finite number")
        raise WireError(f"number outside [{lo}, {hi}]")
    return arr


def _rows(tail: tuple, lo: float = -MAX_COORD, hi: float = MAX_COORD, maxlen: int = MAX_AGENTS):
    return lambda v: _array(v, tail, lo, hi, maxlen)


def _coord(v) -> float:
    return _num(v, -MAX_COORD, MAX_COORD)


def _vec2(v) -> list:
    return _list(v, _coord, 2, exact=2)


def _opt(check: Callable) -> Callable:
    return lambda v: None if v is None else check(v)


def _agent(v) -> int:
    return _int(v, 0, MAX_AGENTS - 1)


def _agents(v) -> list:
    """A list of agent ids (fast path for the common, valid case)."""
    if isinstance(v, list) and len(v) <= MAX_AGENTS and all(
            type(x) is int and 0 <= x < MAX_AGENTS for x in v):
        return v
    return _list(v, _agent, MAX_AGENTS)


def _id_counts(v) -> list:
    """[[agent, count], ...] pairs."""
    if isinstance(v, list) and len(v) <= MAX_AGENTS and all(
            type(x) is list and len(x) == 2 and type(x[0]) is int and type(x[1]) is int
            and 0 <= x[0] < MAX_AGENTS and 0 <= x[1] < 2 ** 40 for x in v):
        return v
    raise WireError("expected [[agent id, count], ...]")


_MODE = lambda v: _num(v, 0.0, 1.0)  # noqa: E731  (LISTENING = 0, MOVEMENT = 1)

#: field checkers per message kind (every field required unless listed in _OPTIONAL)
SCHEMAS: dict = {
    "sense": {
        "tick": _int, "fp": lambda v: _str(v, 64), "p": _vec2, "vel": _vec2,
        "mics": _rows((6,), 0.0, 1e300, MAX_READINGS),
        "track": _rows((2,), maxlen=MAX_READINGS),
        "rel": _rows((5,)),
        "live": _agents,
        "map_seq": _id_counts,
    },
    "cmd": {"tick": _int, "u": _vec2, "mode": _MODE, "map_seq": lambda v: _int(v, 0, 2 ** 40),
            "fmode": _opt(_MODE)},
    "reading": {"tick": _int, "intens": _rows((), 0.0, 1e300, MAX_READINGS),
                "track": _rows((2,), maxlen=MAX_READINGS)},
    "status": {"tick": _int, "mode": _MODE, "mu_s": lambda v: _num(v, -1e9, 1e9),
               "P": _num_or_inf, "K": lambda v: _num(v, 0.0), "mu_theta":
               lambda v: _num(v, -4.0, 4.0), "switches": _int, "role": lambda v: _role(v),
               "detections": _int, "p": _vec2, "map": lambda v: _str(v, 64)},
    "map": {"tick": _int, "map_seq": lambda v: _int(v, 0, 2 ** 40), "full": _bool,
            "areas": _rows((5,), maxlen=MAX_AREAS),
            "growths": _rows((6,), maxlen=MAX_AREAS)},
    "world_state": {"tick": _int, "fp": lambda v: _str(v, 64), "pos": _rows((2,)), "vel": _rows((2,)),
                    "modes": lambda v: _list(v, _opt(_MODE), MAX_AGENTS),
                    "sources": _rows((2,), maxlen=10000),
                    "silent": _agents},
    "world_end": {"tick": _int, "bodies": _rows((4,)),
                  "metrics": lambda v: _dict(v), "reason": lambda v: _reason(v),
                  "sources": _rows((2,), maxlen=10000)},
    "final": {"tick": _int, "state": lambda v: _list(v, _real, 10000),
              "areas": _rows((5,), maxlen=MAX_AREAS),
              "growths": _rows((6,), maxlen=MAX_AREAS),
              "faults": lambda v: _counts(v)},
    "log": {"level": lambda v: _int(v, 0, 5), "text": _str},
    "fstate": {"tick": lambda v: _int(v, -1),
               "f": lambda v: _list(v, _real, 64), "consumed": _int},
}
_OPTIONAL: dict = {"sense": {"rel", "map_seq", "fp"}, "world_state": {"fp"}, "cmd": {"fmode"},
                   "final": {"areas", "growths", "faults"}, "status": {"map"}}


def _real(v) -> float:
    """A finite number, or +inf (a variance right after a reset)."""
    if isinstance(v, float) and v == math.inf:
        return v
    return _num(v)


def _small_map(v) -> dict:
    """A map of at most 64 entries with short string keys (its values are checked by the caller)."""
    if not isinstance(v, dict) or len(v) > 64:
        raise WireError("expected a small map")
    for k in v:
        if not isinstance(k, str) or len(k) > 64:
            raise WireError("map keys must be short strings")
    return v


def _dict(v) -> dict:
    """A small map of named scalars (the world's metrics): None, booleans and finite numbers."""
    for k, x in _small_map(v).items():
        if x is not None and not isinstance(x, (bool, int, float)):
            raise WireError(f"bad value type for {k}")
        if isinstance(x, float) and not math.isfinite(x):
            raise WireError(f"non-finite value for {k}")
        if isinstance(x, int) and not isinstance(x, bool) and not -2 ** 62 <= x <= 2 ** 62:
            raise WireError(f"integer out of range for {k}")
    return v


def _counts(v) -> dict:
    """{name: count} (an agent's lost messages per link class)."""
    for x in _small_map(v).values():
        _int(x, 0, 2 ** 62)
    return v


def _role(v) -> str:
    if type(v) is not str or v not in ROLES:
        raise WireError(f"unknown role {v!r}" if type(v) is str and len(v) <= 64
                        else "expected a role name")
    return v


def _reason(v) -> str:
    if type(v) is not str or v not in END_REASONS:
        raise WireError("unknown end reason")
    return v


# ---------------------------------------------------------------- encode / decode
def encode(kind: str, sender, seq: int, t: float, **fields: Any) -> bytes:
    """A message as msgpack bytes (header fields first)."""
    doc = {"v": VERSION, "kind": kind, "sender": sender, "seq": seq, "t": t}
    doc.update(fields)
    return msgpack.packb(doc, use_bin_type=True)


def decode(payload: bytes, expect_kind: Optional[str] = None,
           expect_sender: Any = None) -> dict:
    """Parse and validate one message; raises :class:`WireError` with the reason."""
    if not isinstance(payload, (bytes, bytearray, memoryview)):
        raise WireError("payload is not bytes")
    if len(payload) > MAX_PAYLOAD:
        raise WireError(f"payload too large ({len(payload)} bytes)")
    payload = bytes(payload)
    try:
        doc = msgpack.unpackb(payload, raw=False, strict_map_key=True,
                              max_array_len=100000, max_map_len=64, max_str_len=65536,
                              max_bin_len=65536)
    except Exception as exc:  # msgpack raises several types
        raise WireError(f"undecodable: {type(exc).__name__}") from None
    if not isinstance(doc, dict):
        raise WireError("message is not a map")
    if map_size(payload) != len(doc):
        raise WireError("a field is repeated")
    v = doc.get("v")
    if type(v) is not int or v != VERSION:
        raise WireError(f"unsupported version {v!r}" if not isinstance(v, (str, bytes, list, dict))
                        else "unsupported version")
    kind = doc.get("kind")
    if not isinstance(kind, str) or kind not in SCHEMAS:
        raise WireError(f"unknown kind {kind!r}")
    if expect_kind is not None and kind != expect_kind:
        raise WireError(f"kind {kind!r} on a key for {expect_kind!r}")
    sender = doc.get("sender")
    if not (sender in ("world", "gs") or (isinstance(sender, int) and not isinstance(sender, bool)
                                         and 0 <= sender < MAX_AGENTS)):
        raise WireError(f"bad sender {sender!r}")
    if expect_sender is not None and sender != expect_sender:
        raise WireError(f"sender {sender!r} on a key of {expect_sender!r}")
    doc["seq"] = _int(doc.get("seq"), 0, 2 ** 62)
    doc["t"] = _num(doc.get("t"), 0.0, 1e9)
    schema = SCHEMAS[kind]
    optional = _OPTIONAL.get(kind, set())
    extra = set(doc) - set(schema) - {"v", "kind", "sender", "seq", "t"}
    if extra:
        raise WireError(f"unknown fields {sorted(extra)}")
    for name, check in schema.items():
        if name not in doc:
            if name in optional:
                continue
            raise WireError(f"missing field {name!r}")
        try:
            doc[name] = check(doc[name])
        except WireError as exc:
            raise WireError(f"field {name!r}: {exc}") from None
    return doc


def decode_on_key(run: str, key: str, payload: bytes) -> dict:
    """Decode a message and check it belongs on ``key`` (its kind and, for agent keys, sender)."""
    info = kind_of_key(run, key)
    if info is None:
        raise WireError(f"not a data key of run {run!r}: {key}")
    kind, agent = info
    if kind == "sense":
        return decode(payload, "sense", "world")
    if kind in ("world_state", "world_end"):
        return decode(payload, kind, "world")
    if kind == "log":
        return decode(payload, "log", "world")      # only the world writes the run's log
    return decode(payload, kind, agent)


def map_size(payload: bytes) -> int:
    """The entry count in the header of the msgpack map at the start of ``payload`` (-1 if the
    payload does not start with a map header)."""
    if not payload:
        return -1
    c = payload[0]
    if 0x80 <= c <= 0x8F:
        return c - 0x80
    if c == 0xDE and len(payload) >= 3:
        return int.from_bytes(payload[1:3], "big")
    if c == 0xDF and len(payload) >= 5:
        return int.from_bytes(payload[1:5], "big")
    return -1


#: query reply keys: kind -> key function (a reply must come from the agent its key names)
_REPLY_KEYS = {"map": key_map_query, "fstate": key_formation_state}


def decode_reply(run: str, key: str, payload: bytes, kind: str) -> dict:
    """Decode a query reply of ``kind`` ("map" or "fstate") that came on ``key``.

    A reply is not a publication: it is numbered 0 and leaves the key's sequence alone; it must
    come from the agent whose queryable key it answers on (``.../map/replica/<id>``,
    ``.../formation/state/<id>``).
    """
    if kind not in _REPLY_KEYS:
        raise WireError(f"no query replies of kind {kind!r}")
    p = _REPLY_KEYS[kind](run, 0)[:-1]
    if not isinstance(key, str) or not key.startswith(p):
        raise WireError(f"not a {kind} reply key of run {run!r}: {key}")
    agent = _agent_id(key[len(p):])
    msg = decode(payload, kind, agent)
    if msg["seq"] != 0:
        raise WireError("a query reply is numbered 0")
    return msg

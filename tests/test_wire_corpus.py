"""The wire contract gives the verdicts saved in ``tests/data/wire_corpus.msgpack.gz``.

The corpus (made by ``tests/data/make_wire_corpus.py``, in the history at commit 08d53e5, from
the code of its ``made_at`` commit) holds real messages of two runs and seeded mutations of them, each with the decode call, run,
key, payload, that code's verdict and, when accepted, the decoded document as plain Python.
Every case must get the same verdict today and the same value when accepted (every node decodes
with :func:`soundseek.core.wire.decode_on_key`: there is no other decode path to compare).
"""

from __future__ import annotations

import collections
import functools
import gzip
import math
from pathlib import Path

import msgpack
import msgspec
import numpy as np

from soundseek.core import wire


def verdict(case: dict) -> tuple:
    """(accepted, decoded document as plain Python or None) of the wire contract on one case.

    The only place that knows how the contract is called and what it returns. After the wire
    rewrite only this function changes (call the new decoder; turn what it returns into the same
    plain dict of str keys, lists, ints, floats, bools, None and str); the corpus and the checks
    below stay as they are. A rejection is a :class:`soundseek.core.wire.WireError`; anything else
    raised propagates (see :func:`_matches` for the few cases where today's code does that).
    """
    try:
        if case["call"] == "on_key":
            msg = wire.decode_on_key(case["run"], case["key"], case["payload"])
        else:
            msg = wire.decode_reply(case["run"], case["key"], case["payload"], case["reply_kind"])
    except wire.WireError:
        return False, None
    return True, plain(msgspec.to_builtins(msg))  # (the kind tag in, UNSET fields out)


CORPUS = Path(__file__).resolve().parent / "data" / "wire_corpus.msgpack.gz"
#: every group of cases the corpus must hold: the kinds on their keys, and the two reply kinds
GROUPS = [
    "sense",
    "cmd",
    "reading",
    "status",
    "map",
    "world_state",
    "world_end",
    "final",
    "log",
    "map reply",
    "fstate reply",
]


def plain(v):
    """A decoded document with numpy arrays (and scalars) as nested lists (and numbers)."""
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, dict):
        return {k: plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def same(a, b) -> bool:
    """Equal values of equal types (1 is not 1.0 nor True; -0.0 is not 0.0)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, float):
        return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)
    return a == b


@functools.lru_cache(maxsize=1)
def corpus() -> dict:
    with gzip.open(CORPUS, "rb") as f:
        return msgpack.unpackb(f.read(), raw=False, strict_map_key=False)


def _matches(case: dict, fn) -> bool:
    """``fn(case)`` gives the case's saved verdict (and, if accepted, its saved value).

    A case with ``"raises"`` is one where the code the corpus was made from raised that exception
    instead of a WireError (a bug kept on record, not a contract): it matches when ``fn`` raises
    the same, or rejects the message.
    """
    try:
        ok, value = fn(case)
    except (TypeError, ValueError) as exc:  # the only two on record
        if case.get("raises") == type(exc).__name__:
            return True
        raise
    if ok != case["accepted"]:
        return False
    return not ok or same(value, case["value"])


def _check(cases, fn) -> None:
    bad = collections.Counter()
    first = {}
    for case in cases:
        if not _matches(case, fn):
            what = (case["group"], case["mutation"] or case["origin"], case["accepted"])
            bad[what] += 1
            first.setdefault(what, (case["key"], case["payload"][:60], case["error"]))
    assert not bad, "\n".join(f"{n} x {what}: e.g. {first[what]}" for what, n in bad.most_common())


def test_the_corpus_is_not_vacuous():
    data = corpus()
    cases = data["cases"]
    assert len(data["made_at"]) == 40
    mutated = [c for c in cases if c["origin"] == "mutated"]
    assert len(mutated) >= 10000
    per = collections.Counter((c["group"], c["origin"], c["accepted"]) for c in cases)
    for g in GROUPS:
        assert per[(g, "real", True)] + per[(g, "synth", True)] >= 3, g
        assert per[(g, "mutated", True)] >= 100 and per[(g, "mutated", False)] >= 300, g
    kinds = {c["kind"] for c in cases}
    # (control and lost came after the corpus: tests/test_supervisor.py checks control's
    # decoding and guard, tests/test_wire.py lost's)
    assert kinds == set(wire.SCHEMAS) - {"control", "lost"}
    assert sum(c["accepted"] for c in mutated) >= 0.25 * len(mutated)
    assert len({c["error"] for c in cases if not c["accepted"]}) >= 200


def test_wire_gives_the_saved_verdicts_and_values():
    _check(corpus()["cases"], verdict)

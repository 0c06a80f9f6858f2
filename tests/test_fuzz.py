"""Fuzzing every decoder and validator: no exception escapes but the documented one, and what is
accepted is valid.

The decoders and validators: the wire contract (``wire.decode``, ``wire.decode_on_key``,
``wire.decode_reply``, which must agree with unpacking the map and converting it to the declared
Struct), the stateful :class:`soundseek.core.guard.Guard` of every receiver, the faults-file
parser and the scenario loading. Inputs are random bytes, and mutations of *real* messages captured from short runs of
both scenarios (wrong types, NaN and infinities, huge arrays, missing and extra fields, other
kinds and senders, repeated fields, truncations, byte flips). Every test is derandomized and
modest in size (the file runs in well under a minute).
"""

import dataclasses
import functools
import json
import math
import string
from collections import Counter

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support import UNPACK_ERRORS, unpacked_verdict
from support import as_doc as _doc  # noqa: E402  (beside this file)

from soundseek.core import faults, params, wire
from soundseek.core import guard as guards
from soundseek.core.bus import PUT, Delivery, key_matches
from soundseek.core.node import Rejections, dispatch
from soundseek.core.params import Scenario, paper_single
from soundseek.model.metrics import state_lengths

RUN = "local"
FUZZ = settings(
    max_examples=300,
    derandomize=True,
    database=None,
    deadline=None,
    suppress_health_check=list(HealthCheck),
)

# ---------------------------------------------------------------- real messages
MULTI = Scenario(seed=2).replace(
    multi__n_targets=2, multi__targets=((29.0, 29.0), (-20.0, 10.0)), multi__duration=7.0
)
SINGLE = paper_single(0.01, 100.0, seed=0, time_limit=1.0).replace(physics__control_period_ms=10)


class _Capture:
    """A ground-station recorder that keeps (key, payload) of every accepted message."""

    def __init__(self) -> None:
        self.msgs: list = []
        self.rejected_msgs: list = []

    def record(self, key, payload, msg):
        self.msgs.append((key, payload))

    def rejected(self, key, reason, payload=None):
        self.rejected_msgs.append((key, reason))

    def fault_event(self, t, text):
        pass

    def finish(self, summary):
        pass


@functools.cache
def capture(kind: str):
    """The messages of a short clean in-memory run, in the order the ground station got them."""
    from soundseek.runtime.engines.memory import run_memory

    s = MULTI if kind == "multi" else SINGLE
    rec = _Capture()
    run_memory(s, run=RUN, recorder=rec)
    assert not rec.rejected_msgs
    return s, tuple(rec.msgs)


@functools.cache
def decoded(kind: str) -> tuple:
    """The captured messages, decoded once (the guard never changes a message)."""
    _s, msgs = capture(kind)
    return tuple(wire.decode_on_key(RUN, k, p) for k, p in msgs)


def samples():
    """A few real messages of every kind (key, payload), both scenarios."""
    out = {}
    for kind in ("multi", "single"):
        _s, msgs = capture(kind)
        for key, payload in msgs:
            k = wire.kind_of_key(RUN, key)[0]
            out.setdefault(k, [])
            if len(out[k]) < 6:
                out[k].append((key, payload))
    return out


def assert_valid(msg: wire.Message, expect_kind=None) -> None:
    """An accepted message is valid: it re-encodes, decodes again to the same values, and every
    number in it is finite (but the +inf a variance may carry right after a reset)."""
    doc = _doc(msg)
    fields = {k: v for k, v in doc.items() if k not in ("v", "kind", "sender", "seq", "t")}
    again = wire.decode(wire.encode(doc["kind"], doc["sender"], doc["seq"], doc["t"], **fields))
    assert _doc(again) == doc
    assert expect_kind is None or doc["kind"] == expect_kind
    assert doc["kind"] in wire.SCHEMAS and doc["v"] == wire.VERSION and type(doc["v"]) is int

    def walk(name, v):
        if isinstance(v, bool) or v is None or isinstance(v, str):
            return
        if isinstance(v, float):
            assert math.isfinite(v) or (v == math.inf and name in ("P", "state", "f")), name
        elif isinstance(v, int):
            assert abs(v) < 2**64
        elif isinstance(v, list):
            for x in v:
                walk(name, x)
        elif isinstance(v, dict):
            for k, x in v.items():
                walk(name, x)
        else:
            raise AssertionError(f"{name}: a {type(v).__name__} in an accepted message")

    for name, value in doc.items():
        walk(name, value)


# ---------------------------------------------------------------- mutations
_SCALARS = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**64) + 1, 2**64 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.binary(max_size=8),
    st.sampled_from(
        [
            0,
            1,
            -1,
            2**62,
            2**62 + 1,
            1024,
            1e6,
            1.0000001e6,
            1e300,
            1e308,
            -0.0,
            math.nan,
            math.inf,
            -math.inf,
            "1.5",
            "explorer",
            "world",
            "nan",
        ]
    ),
)
_VALUES = st.one_of(
    _SCALARS,
    st.lists(_SCALARS, max_size=8),
    st.lists(st.lists(_SCALARS, max_size=7), max_size=4),
    st.integers(0, 1500).map(lambda n: [[1.0] * 6] * n),  # long arrays
    st.integers(0, 1200).map(lambda n: list(range(n))),
    st.integers(1, 7).map(lambda w: [[0.5] * w] * 3),  # wrong row length
    st.dictionaries(st.text(max_size=4), _SCALARS, max_size=3),
)


@st.composite
def mutated(draw, kinds=None):
    """(key, payload): a real message with one to three mutations (or none)."""
    pool = samples()
    kind = draw(st.sampled_from(sorted(kinds or pool)))
    key, payload = draw(st.sampled_from(pool[kind]))
    doc = msgpack.unpackb(payload, raw=False)
    for _ in range(draw(st.integers(0, 3))):
        op = draw(
            st.sampled_from(["set", "set", "set", "del", "add", "header", "array", "key", "repeat"])
        )
        names = sorted(doc)
        if op == "set" and names:
            doc[draw(st.sampled_from(names))] = draw(_VALUES)
        elif op == "del" and names:
            doc.pop(draw(st.sampled_from(names)))
        elif op == "add":
            doc[draw(st.text(string.ascii_lowercase, min_size=1, max_size=6))] = draw(_VALUES)
        elif op == "header":
            name = draw(st.sampled_from(["v", "kind", "sender", "seq", "t"]))
            doc[name] = draw(
                st.one_of(
                    _SCALARS,
                    st.sampled_from(
                        sorted(wire.SCHEMAS) + ["world", "gs", 0, 1, 2, 3, 4, 1023, 1024, True]
                    ),
                )
            )
        elif op == "array":  # one entry of an array field made bad
            arrays = [n for n in names if isinstance(doc[n], list) and doc[n]]
            if arrays:
                name = draw(st.sampled_from(arrays))
                arr = doc[name]
                bad = draw(
                    st.sampled_from(
                        [
                            math.nan,
                            math.inf,
                            -math.inf,
                            True,
                            "1.0",
                            None,
                            b"\x01",
                            1e301,
                            -1,
                            2**63,
                            [1.0],
                        ]
                    )
                )
                i = draw(st.integers(0, len(arr) - 1))
                if isinstance(arr[i], list) and arr[i]:
                    row = list(arr[i])
                    row[draw(st.integers(0, len(row) - 1))] = bad
                    arr = arr[:i] + [row] + arr[i + 1 :]
                else:
                    arr = arr[:i] + [bad] + arr[i + 1 :]
                doc[name] = arr
        elif op == "key":  # the same message on another key of the run
            key = draw(
                st.sampled_from(
                    [k for ks in pool.values() for k, _ in ks]
                    + [
                        wire.key_cmd(RUN, 9),
                        wire.key_sense(RUN, 1023),
                        wire.prefix(RUN) + "/alive/agent/0/1",
                        wire.prefix(RUN) + "/agent/x/cmd",
                    ]
                )
            )
    try:
        out = msgpack.packb(doc, use_bin_type=True)
    except (OverflowError, TypeError, ValueError):  # (not packable: the real message)
        out, doc = payload, msgpack.unpackb(payload, raw=False)
    if draw(st.integers(0, 9)) == 0 and doc:  # a field repeated (a map header one longer)
        name = draw(st.sampled_from(sorted(doc)))
        extra = msgpack.packb({name: doc[name]}, use_bin_type=True)
        if 0x80 <= out[0] < 0x8F and 0x81 <= extra[0] <= 0x8F:
            out = bytes([out[0] + 1]) + out[1:] + extra[1:]
    cut = draw(st.integers(0, 15))
    if cut == 0:
        out = out[: draw(st.integers(0, len(out)))]
    elif cut == 1:
        i = draw(st.integers(0, len(out) - 1))
        out = out[:i] + bytes([draw(st.integers(0, 255))]) + out[i + 1 :]
    return key, out


def _verdict(fn, *args, **kw):
    try:
        return True, fn(*args, **kw)
    except wire.WireError as exc:
        return False, str(exc)


# ---------------------------------------------------------------- the wire contract
def _counted(strategies, body) -> Counter:
    """Run ``body(seen, *example)`` on FUZZ's examples of ``strategies``; the outcome counts,
    for the caller to assert that every guarded branch was taken."""
    seen = Counter()

    @FUZZ
    @given(st.tuples(*strategies))
    def check(example):
        body(seen, *example)

    check()
    return seen


def test_decode_random_bytes():
    def body(seen, data):
        ok, msg = _verdict(wire.decode, data)
        seen[f"decode {ok}"] += 1
        if ok:
            assert_valid(msg)
        for key in (wire.key_sense(RUN, 0), wire.key_cmd(RUN, 1), wire.key_world_log(RUN)):
            ok, msg = _verdict(wire.decode_on_key, RUN, key, data)
            seen[f"on key {ok}"] += 1
            if ok:
                assert_valid(msg)

    # random bytes are next to never a message: real payloads are mixed in, so the checks on
    # accepted messages run
    real = [p for _, p in capture("multi")[1][:400]]
    seen = _counted([st.one_of(st.binary(max_size=1024), st.sampled_from(real))], body)
    assert min(seen[f"{w} {ok}"] for w in ("decode", "on key") for ok in (True, False)) >= 5, seen


def test_decode_on_key_mutated_real_messages():
    def body(seen, item):
        key, payload = item
        ok, msg = _verdict(wire.decode_on_key, RUN, key, payload)
        seen[f"on key {ok}"] += 1
        if ok:
            kind, agent = wire.kind_of_key(RUN, key)
            assert_valid(msg, kind)
            assert msg.sender == (agent if agent is not None and kind != "sense" else "world")
        ok, msg = _verdict(wire.decode, payload)
        seen[f"decode {ok}"] += 1
        if ok:
            assert_valid(msg)

    seen = _counted([mutated()], body)
    assert min(seen[f"{w} {ok}"] for w in ("decode", "on key") for ok in (True, False)) >= 10, seen


def test_decode_reply():
    def body(seen, item, agent, kind):
        _key, payload = item
        try:
            doc = msgpack.unpackb(payload, raw=False)
        except UNPACK_ERRORS:
            doc = None
        if isinstance(doc, dict) and doc.get("kind") == "map":
            doc["seq"] = 0  # (a reply is numbered 0)
            payload = msgpack.packb(doc, use_bin_type=True)
        key = (wire.key_map_query if kind == "map" else wire.key_formation_state)(RUN, agent)
        ok, msg = _verdict(wire.decode_reply, RUN, key, payload, kind)
        seen[f"reply {ok}"] += 1
        if ok:
            assert_valid(msg, kind)
            assert msg.sender == agent and msg.seq == 0
            s = MULTI if kind == "map" else SINGLE
            ok, out = _verdict(guards.AgentGuard(s, RUN, 0).check_reply, key, msg)
            seen[f"guard {ok}"] += 1
            assert not ok or out is msg

    strategies = [mutated(kinds=["map"]), st.integers(0, 5), st.sampled_from(["map", "fstate"])]
    seen = _counted(strategies, body)
    assert seen["reply True"] >= 10 and seen["reply False"] >= 10, seen
    assert seen["guard True"] >= 1, seen


# ---------------------------------------------------------------- the declaration, two ways
def _agree(key, payload):
    want = unpacked_verdict(RUN, key, payload)
    got = _verdict(wire.decode_on_key, RUN, key, payload)
    assert got[0] == want[0], (key, payload[:80], want, got)
    assert not got[0] or _doc(got[1]) == want[1]


def _agreeing(seen, key, payload):
    _agree(key, payload)
    seen[unpacked_verdict(RUN, key, payload)[0]] += 1


def test_the_decoder_agrees_with_unpacking_and_converting():
    """Mutated real messages, and (so that values are compared in a good share of the
    examples) real ones as they are."""
    real = [kp for kps in samples().values() for kp in kps]
    items = st.one_of(mutated(), st.sampled_from(real))
    seen = _counted([items], lambda seen, item: _agreeing(seen, *item))
    assert seen[True] >= 45 and seen[False] >= 45, seen  # both verdicts, 15 % of the examples


def test_the_decoder_agrees_on_random_bytes():
    """Random bytes are next to never a message: real messages of these kinds, on their own
    keys, are mixed in, so that the decoded values are compared too (each distinct example runs
    once: the real ones are many)."""
    keys = [wire.key_sense(RUN, 1), wire.key_cmd(RUN, 1), wire.key_status(RUN, 1)]
    keys.append(wire.key_reading(RUN, 1))
    kinds = ("sense", "cmd", "status", "reading")
    real = [
        (key, payload)
        for scenario in ("multi", "single")
        for key, payload in capture(scenario)[1]
        if wire.kind_of_key(RUN, key)[0] in kinds
    ]
    items = st.one_of(
        st.tuples(st.sampled_from(keys), st.binary(max_size=600)), st.sampled_from(real)
    )
    seen = _counted([items], lambda seen, item: _agreeing(seen, *item))
    assert seen[True] >= 45 and seen[False] >= 45, seen  # both verdicts, 15 % of the examples


# ---------------------------------------------------------------- the guard
def _receivers(s):
    """(name, guard, subscription patterns) of every receiver of a run, and a clock cell."""
    clock = [0]
    out = [
        (
            "world",
            guards.WorldGuard(s, RUN, clock=lambda: clock[0]),
            [wire.prefix(RUN) + "/agent/*/cmd"],
        ),
        ("gs", guards.StationGuard(s, RUN, state_len=state_lengths()), [wire.prefix(RUN) + "/**"]),
    ]
    for a in range(s.n_agents):
        subs = [wire.key_sense(RUN, a), wire.key_world_end(RUN)]
        if s.kind == params.SINGLE and a in s.single.leaders:
            subs.append(wire.prefix(RUN) + "/formation/reading/*")
        if s.kind == params.MULTI:
            subs.append(wire.prefix(RUN) + "/map/areas/*")
        out.append((f"agent{a}", guards.AgentGuard(s, RUN, a), subs))
    return out, clock


def _feed(guard, key, payload, msg=None):
    """'accept', 'hold' or 'reject'; only WireError may come out of the decoder or the guard."""
    try:
        if msg is None:
            msg = wire.decode_on_key(RUN, key, payload)
        now = guard.admit(key, msg)
    except wire.WireError:
        return "reject", None
    assert_valid(msg)
    return ("accept" if now else "hold"), msg


def _shifted(payload, dtick, dseq, s):
    """The same message with its tick (and time) and seq moved."""
    doc = msgpack.unpackb(payload, raw=False)
    dt = s.physics.steps_per_period * s.physics.ts
    tick = doc.get("tick", int(round(doc["t"] / dt)))
    tick = max(0, tick + dtick)
    if "tick" in doc:
        doc["tick"] = tick
    doc["t"] = tick * s.physics.steps_per_period * s.physics.ts
    doc["seq"] = max(1, doc["seq"] + dseq)
    return msgpack.packb(doc, use_bin_type=True)


_ATTACKS = [
    "replay",
    "stale",
    "future",
    "far",
    "huge-seq",
    "garbage",
    "truncated",
    "sender",
    "seq0",
    "tick-time",
]


@pytest.mark.slow
@settings(
    max_examples=20,
    derandomize=True,
    database=None,
    deadline=None,
    suppress_health_check=list(HealthCheck),
)
@given(
    st.sampled_from(["multi", "single"]),
    st.lists(
        st.tuples(st.integers(0, 10**6), st.sampled_from(_ATTACKS)), min_size=20, max_size=150
    ),
    st.booleans(),
)
def test_guard_takes_the_real_stream_and_refuses_the_attacks(kind, attacks, start_late):
    """A real run's messages, with replays, stale and future copies, garbage, misaddressed and
    misnumbered copies slipped in between them: every receiver takes every real message (held
    ones when their time comes) and none of the attacks, whatever came before."""
    s, msgs = capture(kind)
    real = decoded(kind)
    first = len(msgs) // 3 if start_late else 0  # (receivers started late)
    receivers, clock = _receivers(s)
    clock[0] = max([m.tick for m in real[:first] if m.kind == "sense"], default=0)
    msgs, real = msgs[first:], real[first:]
    at = sorted((i % len(msgs), n, what) for i, (n, what) in enumerate(attacks))
    held_real, held_attack = set(), set()
    j = 0
    for i, (key, payload) in enumerate(msgs):
        info = wire.kind_of_key(RUN, key)
        if info[0] == "sense":
            clock[0] = max(clock[0], real[i].tick)
        for name, guard, subs in receivers:
            if any(key_matches(p, key) for p in subs):
                before = getattr(guard, "world_tick", 0)  # (the station's clock)
                verdict, msg = _feed(guard, key, payload, real[i])
                # (a station started late takes agents' messages once it knows the world's clock)
                assert verdict != "reject" or (name == "gs" and before < 0), (name, key, i)
                if verdict == "hold":
                    held_real.add(id(msg))
                    _keep.append(msg)
                if verdict == "accept" and msg.kind == "sense":
                    released, _refused = guard.release()
                    assert not any(id(m) in held_attack for _k, m in released)
                    held_real.difference_update(id(m) for _k, m in released)
        while j < len(at) and at[j][0] == i:
            _i, n, what = at[j]
            j += 1
            k2, p2 = key, payload
            if what == "stale":
                p2 = _shifted(payload, -1 - n % 50, 1, s)
            elif what == "future":  # beyond every window, with the seq already used
                p2 = _shifted(payload, 20 + n % 300, 0, s)
            elif what == "far":
                p2 = _shifted(payload, 10**7, 1, s)
            elif what == "huge-seq":
                p2 = _shifted(payload, 1, 10**9, s)
            elif what == "garbage":
                p2 = bytes((n * 7 + m) % 256 for m in range(n % 200))
            elif what == "truncated":
                p2 = payload[: n % len(payload)]
            elif what == "seq0":
                doc = msgpack.unpackb(payload, raw=False)
                doc["seq"] = 0
                p2 = msgpack.packb(doc, use_bin_type=True)
            elif what == "tick-time":  # t not the time of its tick
                doc = msgpack.unpackb(payload, raw=False)
                doc["t"] = doc["t"] + 0.5 * s.physics.ts
                p2 = msgpack.packb(doc, use_bin_type=True)
            elif what == "sender":  # an agent's message on another agent's key
                if info[1] is None or info[0] == "sense":
                    continue
                other = (info[1] + 1 + n % (s.n_agents - 1)) % s.n_agents
                k2 = key.replace(f"/{info[1]}", f"/{other}", 1)
            for name, guard, subs in receivers:
                if any(key_matches(p, k2) for p in subs):
                    verdict, msg = _feed(guard, k2, p2)
                    assert verdict != "accept", (name, what, k2, i)
                    if verdict == "hold":
                        held_attack.add(id(msg))
                        _keep.append(msg)
    # real messages still held are those whose time never came (the run ended first)
    for name, guard, subs in receivers:
        if isinstance(guard, guards.AgentGuard):
            for q in guard._held.values():
                for m in q:
                    assert m.tick > guard.sense_tau


_keep: list = []  # (keeps held messages alive, so that their ids stay theirs)


def test_a_sense_meant_for_another_agent_is_refused():
    s, msgs = capture("multi")
    senses = [(k, p) for k, p in msgs if "/world/sense/" in k]
    g = guards.AgentGuard(s, RUN, 0)
    mine = [(k, p) for k, p in senses if k.endswith("/0")]
    other = [(k, p) for k, p in senses if k.endswith("/1")]
    for k, p in mine[:50]:
        assert g.admit(k, wire.decode_on_key(RUN, k, p))
    # agent 1's next sense, delivered on agent 0's key: same seq and tick as agent 0's next
    k1, p1 = other[50]
    with pytest.raises(wire.WireError, match="cannot have moved"):
        g.admit(mine[50][0], wire.decode_on_key(RUN, mine[50][0], p1))
    assert g.admit(mine[50][0], wire.decode_on_key(RUN, *mine[50]))  # the real one: taken


def test_the_end_is_taken_even_after_a_body_ran_away():
    """A body beyond the guard's position bound (agents far behind a realtime clock can drive it
    there) is refused in a sense, but the world's end still ends the run."""
    s, msgs = capture("multi")
    g = guards.AgentGuard(s, RUN, 0)
    sense_key, end_key = wire.key_sense(RUN, 0), wire.key_world_end(RUN)
    senses = [p for k, p in msgs if k == sense_key]
    for p in senses[:-1]:
        assert g.admit(sense_key, wire.decode_on_key(RUN, sense_key, p))
    far = g.content.bound + 50.0
    last = msgpack.unpackb(senses[-1], raw=False)
    with pytest.raises(wire.WireError, match="more than"):
        g.admit(
            sense_key, wire.decode_on_key(RUN, sense_key, msgpack.packb(dict(last, p=[far, 0.0])))
        )
    assert g.admit(sense_key, wire.decode_on_key(RUN, sense_key, senses[-1]))
    end = msgpack.unpackb(next(p for k, p in msgs if k == end_key), raw=False)
    end["bodies"][1] = [far, -far, 3.0, 0.0]
    assert g.admit(end_key, wire.decode_on_key(RUN, end_key, msgpack.packb(end)))


def test_an_end_ahead_of_the_senses_waits_for_them():
    """An agent behind a realtime clock hears the world's end (its own subscription) before the
    senses still queued for it: the end is held and taken right after the sense that brings the
    agent within F_END ticks of it, so the agent reads all its senses and then ends."""
    from agent.node import agent_node

    s, msgs = capture("multi")
    node, rej = agent_node(s, RUN, 0), Rejections("agent 0")
    sense_key, end_key = wire.key_sense(RUN, 0), wire.key_world_end(RUN)
    mine = [
        (k, p)
        for k, p in msgs
        if any(key_matches(pat, k) for pat in node.subscriptions()) and k != end_key
    ]
    end = next(p for k, p in msgs if k == end_key)
    end_tick = wire.decode_on_key(RUN, end_key, end).tick
    first_late = next(
        i
        for i, (k, p) in enumerate(mine)
        if k == sense_key and wire.decode_on_key(RUN, k, p).tick == end_tick - 40
    )
    for k, p in mine[:first_late]:
        dispatch(node, RUN, Delivery(PUT, k, p), rej)
    assert dispatch(node, RUN, Delivery(PUT, end_key, end), rej) == []
    assert not node.done and rej.total == 0
    cmds = 0
    for k, p in mine[first_late:]:
        msg = wire.decode_on_key(RUN, k, p)
        out = dispatch(node, RUN, Delivery(PUT, k, p), rej)
        kinds = [wire.decode_on_key(RUN, ok, q).kind for ok, q in out]
        cmds += kinds.count("cmd")
        if node.done:
            # the sense first, then the end; the senses up to there all answered
            assert k == sense_key and msg.tick == end_tick - guards.F_END
            assert kinds[0] == "cmd" and kinds[-1] == "final"
            break
    assert node.done and rej.total == 0 and cmds == 40 - guards.F_END + 1


def test_an_end_the_senses_jumped_past_is_refused():
    """A held end that the agent's senses then jump past (no such end is real: the world sends
    no sense after its end) is refused."""
    s, msgs = capture("single")
    sense_key, end_key = wire.key_sense(RUN, 0), wire.key_world_end(RUN)
    senses = [p for k, p in msgs if k == sense_key]
    g = guards.AgentGuard(s, RUN, 0)
    for p in senses[:20]:
        assert g.admit(sense_key, wire.decode_on_key(RUN, sense_key, p))
    tick = g.sense_tau + 10
    end = msgpack.unpackb(next(p for k, p in msgs if k == end_key), raw=False)
    end = dict(
        end, tick=tick, t=tick * s.physics.steps_per_period * s.physics.ts, reason="converged"
    )
    assert g.admit(end_key, wire.decode_on_key(RUN, end_key, msgpack.packb(end))) is False
    assert len(g.held_ends) == 1
    assert g.release_ends() == ([], [])  # still ahead: kept
    assert g.admit(sense_key, wire.decode_on_key(RUN, sense_key, senses[40]))  # a jump past it
    released, refused = g.release_ends()
    assert released == [] and len(refused) == 1
    assert f"the run's end at tick {tick}, this agent is at tick {g.sense_tau}" in refused[0][1]
    assert len(g.held_ends) == 0


def test_clean_runs_reject_nothing(monkeypatch):
    """In clean runs (with faults: loss, delay, a partition, a kill and restart) no node and not
    the ground station refuses anything."""
    from soundseek.runtime.engines.memory import run_memory

    seen = []
    orig = Rejections.add
    monkeypatch.setattr(
        Rejections,
        "add",
        lambda self, key, reason: (seen.append((self.name, key, reason)), orig(self, key, reason)),
    )
    plan = faults.parse_faults(
        {
            "link": [{"keys": ["map/**"], "loss": 0.3, "burst": 2.0}, {"delay_ms": 30}],
            "partition": [{"groups": [[0, 1], [2, 3]], "start": 1.0, "end": 2.0}],
            "kill": [{"agent": 2, "at": 2.5, "restart_after": 1.0}],
        },
        4,
        7.0,
    )
    for s, plan_ in ((MULTI, plan), (SINGLE, None)):
        rec = _Capture()
        summary = run_memory(s, run=RUN, recorder=rec, faults=plan_)
        assert not rec.rejected_msgs and summary["messages_total"]["rejected"] == 0
    assert seen == []


# ---------------------------------------------------------------- faults files
_ANY = st.recursive(
    st.none() | st.booleans() | st.integers(-(10**20), 10**20) | st.floats() | st.text(max_size=6),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=10,
)
_NEAR = st.one_of(
    _ANY,
    st.integers(-2, 5),
    st.floats(-1.0, 2.0),
    st.lists(st.integers(-1, 5), max_size=4),
    st.lists(st.lists(st.integers(-1, 5), max_size=3), max_size=3),
    st.lists(st.sampled_from(["map/**", "formation/**", "", "*"]), max_size=3),
)


def _table(names):
    return st.dictionaries(st.sampled_from(names), _NEAR, max_size=len(names))


_FAULTS_ANY = st.fixed_dictionaries(
    {},
    optional={
        "seed": _NEAR,
        "link": st.lists(
            _table(["keys", "from", "to", "loss", "burst", "delay_ms", "x"]), max_size=3
        )
        | st.dictionaries(st.text(max_size=3), _ANY, max_size=2),
        "partition": st.lists(_table(["groups", "start", "end", "x"]), max_size=3),
        "kill": st.lists(_table(["agent", "at", "restart_after", "x"]), max_size=3),
        "other": _ANY,
    },
)
#: documents of the right shape with values in and next to their bounds: most are accepted,
#: so that the checks on an accepted plan run
_FAULTS_NEAR_VALID = st.fixed_dictionaries(
    {},
    optional={
        "seed": st.integers(-1, 10),
        "link": st.lists(
            st.fixed_dictionaries(
                {},
                optional={
                    "keys": st.lists(
                        st.sampled_from(["map/**", "formation/**", "map/areas/*"]),
                        min_size=1,
                        max_size=2,
                    ),
                    "from": st.lists(st.integers(0, 4), max_size=3),
                    "to": st.lists(st.integers(0, 3), max_size=3),
                    "loss": st.floats(-0.1, 1.0),
                    "burst": st.floats(1.0, 8.0),
                    "delay_ms": st.floats(0.0, 200.0),
                },
            ),
            max_size=3,
        ),
        "partition": st.lists(
            st.tuples(st.floats(0.0, 90.0), st.floats(0.5, 20.0)).map(
                lambda w: {"groups": [[0, 1], [2, 3]], "start": w[0], "end": w[0] + w[1]}
            ),
            max_size=2,
        ),
        "kill": st.lists(
            st.fixed_dictionaries(
                {"agent": st.integers(0, 3), "at": st.floats(0.0, 99.0)},
                optional={"restart_after": st.floats(0.0, 50.0)},
            ),
            max_size=1,
        ),
    },
)
_FAULTS = st.one_of(_FAULTS_ANY, _FAULTS_NEAR_VALID)


def test_faults_parser_raises_only_faults_errors():
    def body(seen, doc):
        try:
            plan = faults.parse_faults(doc, 4, 100.0)
        except faults.FaultsError:
            seen["refused"] += 1
            return
        seen["accepted"] += 1
        seen["with links"] += bool(plan.links)
        for rule in plan.links:  # accepted: usable by the model
            assert 0.0 <= rule.loss <= 1.0 and rule.burst >= 1.0 and rule.delay_ms >= 0.0
        model = faults.FaultModel(plan, 0, 1)
        for seq in range(1, 4):
            model.decide("map/areas/0", "map", 0, seq, 1.0)

    seen = _counted([_FAULTS], body)
    assert seen["accepted"] >= 45 and seen["refused"] >= 45 and seen["with links"] >= 20, seen


_FAULTS_TEXT = st.one_of(
    st.text(max_size=300),
    st.sampled_from(
        [
            "[[link]]\nloss = 0.5\n",
            "[[kill]]\nagent = 9\nat = 1.0\n",
            "[[partition]]\ngroups = [[0], [0]]\nstart = 1\nend = 2\n",
            "seed = -1\n",
            "= = =",
            "[[link]]\nloss = nan\n",
            "[[link]]\ndelay_ms = inf\n",
            "[link]\nloss = 1\n",
        ]
    ),
    _FAULTS_NEAR_VALID.map(lambda doc: _toml(doc)),  # (most of these load)
)


def test_faults_file_loading_raises_only_faults_errors(tmp_path):
    def body(seen, text):
        path = tmp_path / "f.toml"
        path.write_text(text)
        try:
            faults.load_faults(path, 4, 100.0)
        except faults.FaultsError:
            seen["refused"] += 1
        else:
            seen["loaded"] += 1

    seen = _counted([_FAULTS_TEXT], body)
    assert seen["loaded"] >= 45 and seen["refused"] >= 45, seen


@pytest.mark.parametrize("doc", [{"link": 5}, {"partition": None}, {"kill": 1.5}])
def test_faults_sections_that_are_not_lists(doc):
    (section,) = doc
    with pytest.raises(faults.FaultsError, match=rf"{section} must be a list of tables"):
        faults.parse_faults(doc, 4, 100.0)


# ---------------------------------------------------------------- scenarios
_FIELDS = {
    name: [f.name for f in dataclasses.fields(cls)] for name, cls in params._SECTIONS.items()
}
_SECTION = st.sampled_from(sorted(_FIELDS)).flatmap(
    lambda n: st.tuples(st.just(n), _table(_FIELDS[n]) | _ANY)
)
_DEFAULT_DOC = Scenario().to_dict()


@st.composite
def _near_default(draw):
    """The default scenario's document with one or two values changed: a number scaled (most
    often by 0.9 or 1.1, at times by a factor that leaves its bounds), or any value in its
    place."""
    doc = json.loads(json.dumps(_DEFAULT_DOC))
    numbers = [
        (sec, f)
        for sec, v in doc.items()
        if isinstance(v, dict)
        for f, x in v.items()
        if isinstance(x, (int, float)) and not isinstance(x, bool)
    ]
    for sec, f in draw(st.lists(st.sampled_from(numbers), min_size=1, max_size=2, unique=True)):
        old = doc[sec][f]
        if draw(st.integers(0, 3)) < 3:
            new = old * draw(st.sampled_from([0.9, 1.1, 0.5, 2.0, 0.0, -0.5, 3.0]))
            doc[sec][f] = int(new) if isinstance(old, int) else new
        else:
            doc[sec][f] = draw(_NEAR)
    return doc


_SCENARIO = st.one_of(
    _near_default(),
    st.lists(_SECTION, max_size=4).map(dict),
    st.dictionaries(
        st.sampled_from(["kind", "seed", "physics", "multi", "single", "nope"]),
        _NEAR | st.sampled_from(["single", "multi"]),
        max_size=3,
    ),
)


def test_scenario_from_dict_raises_only_value_or_type_errors():
    """Nothing but ValueError comes out of a scenario document; what is accepted is a usable
    scenario."""
    from soundseek.core import initial

    def body(seen, doc):
        try:
            s = Scenario.from_dict(doc)
        except ValueError:
            seen["refused"] += 1
            return
        seen["accepted"] += 1
        seen["not the default"] += s != Scenario()
        assert initial.initial_positions(s).shape == (s.n_agents, 2)
        assert np.all(np.isfinite(initial.sources(s)))
        assert s.physics.steps_per_period >= 1 and s.fingerprint()
        assert Scenario.from_dict(s.to_dict()) == s

    seen = _counted([_SCENARIO], body)
    assert seen["refused"] >= 45 and seen["not the default"] >= 30, seen


@pytest.mark.parametrize(
    "doc, reason",
    [
        (None, "a scenario must be a table"),
        ([], "a scenario must be a table"),
        ({"single": {"target": 0.0}}, r"^single.target must be a list of 2 .*, got 0.0$"),
        ({"single": {"leaders": None}}, r"^single.leaders must be a list of 2 .*, got None$"),
        ({"multi": {"kv": [4, 4]}}, r"^multi.kv must be a number in \(0, 1\), got \[4, 4\]$"),
    ],
)
def test_scenario_documents_of_the_wrong_type(doc, reason):
    with pytest.raises(ValueError, match=reason):
        Scenario.from_dict(doc)


@pytest.mark.slow
def test_scenario_file_loading_exits_cleanly(tmp_path, capsys):
    """``--scenario-file FILE``: a bad file is one line on stderr and exit status 2 (bad input),
    never a traceback."""
    from soundseek.app import cli
    from soundseek.app.commands import options

    def body(seen, fmt, content):
        path = tmp_path / ("s.json" if fmt == "json" else "s.toml")
        if fmt == "raw":
            path.write_text(content)
        elif fmt == "toml":
            path.write_text(_toml(content))
        else:
            path.write_text(json.dumps(content, allow_nan=True))
        args = cli.make_parser().parse_args(["run", "--scenario-file", str(path), "--out", "x"])
        try:
            s = options.build_scenario(args)
        except SystemExit as exc:
            err = capsys.readouterr().err
            assert exc.code == 2 and err.startswith("soundseek:") and err.count("\n") == 1, err
            seen["refused"] += 1
            return
        assert isinstance(s, Scenario)
        seen["loaded"] += 1

    items = st.one_of(
        st.text(max_size=300).map(lambda t: ("raw", t)),
        _SCENARIO.map(lambda d: ("toml", d)),
        _SCENARIO.map(lambda d: ("json", d)),
    )
    seen = _counted([items], lambda seen, item: body(seen, *item))
    assert seen["loaded"] >= 30 and seen["refused"] >= 45, seen


@pytest.mark.parametrize("text", ["null", "[1, 2]", "5"])
def test_scenario_json_file_that_is_not_an_object(tmp_path, text):
    from soundseek.app import cli
    from soundseek.app.commands import options

    path = tmp_path / "s.json"
    path.write_text(text)
    args = cli.make_parser().parse_args(["run", "--scenario-file", str(path), "--out", "x"])
    with pytest.raises(SystemExit):
        options.build_scenario(args)


def _toml(d) -> str:
    """A TOML rendering of a fuzzed document (what the scanner cannot express is skipped)."""
    lines, tables = [], []
    if not isinstance(d, dict):
        return str(d)
    for k, v in d.items():
        if isinstance(v, dict):
            tables.append((k, v))
        else:
            lines.append(f"{_tkey(k)} = {_tval(v)}")
    for k, v in tables:
        lines.append(f"[{_tkey(k)}]")
        for k2, v2 in v.items():
            lines.append(f"{_tkey(k2)} = {_tval(v2)}")
    return "\n".join(lines) + "\n"


def _tkey(k) -> str:
    return '"' + str(k).replace("\\", "\\\\").replace('"', '\\"') + '"'


def _tval(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return (
            "nan"
            if v != v
            else ("inf" if v == math.inf else ("-inf" if v == -math.inf else repr(v)))
        )
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_tval(x) for x in v if x is not None) + "]"
    if isinstance(v, dict):
        return (
            "{" + ", ".join(f"{_tkey(k)} = {_tval(x)}" for k, x in v.items() if x is not None) + "}"
        )
    if v is None:
        return '""'
    return _tkey(v)

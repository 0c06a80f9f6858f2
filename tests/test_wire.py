"""The wire contract: keys, versioned msgpack messages, validation, the generated reference."""

import math
import struct
from collections import Counter
from pathlib import Path

import msgpack
import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from support import plain as _plain  # noqa: E402  (helper module beside this file)

from soundseek.core import wire
from soundseek.core.params import SINGLE, Scenario
from soundseek.model.metrics import state_lengths

RUN = "r1"

GOOD = {
    "sense": dict(
        tick=3,
        fp="abc",
        p=[1.0, 2.0],
        vel=[0.0, 0.1],
        mics=[[1.0] * 6] * 10,
        track=[[1.0, 2.0]] * 10,
        live=[0, 1, 2, 3],
        map_seq=[[0, 1], [1, 0]],
    ),
    "cmd": dict(tick=3, u=[0.5, -0.5], mode=1.0, map_seq=2),
    "reading": dict(tick=3, intens=[5.0] * 10, track=[[0.0, 0.0]] * 10),
    "status": dict(
        tick=3,
        mode=0.0,
        mu_s=1.5,
        P=math.inf,
        K=0.0,
        mu_theta=0.3,
        switches=4,
        role="explorer",
        detections=1,
        p=[3.0, 4.0],
    ),
    "map": dict(tick=3, map_seq=1, full=False, areas=[[0, 0, 1.0, 2.0, 3.1]], growths=[]),
    "world_state": dict(
        tick=3,
        fp="abc",
        pos=[[0.0, 0.0]],
        vel=[[0.0, 0.0]],
        modes=[None],
        sources=[[1.0, 1.0]],
        silent=[],
    ),
    "world_end": dict(
        tick=3,
        bodies=[[0.0, 0.0, 0.0, 0.0]],
        metrics={"t_s": None},
        reason="duration",
        sources=[[1.0, 1.0]],
    ),
    "final": dict(tick=3, state=[1.0, math.inf, 0.0], areas=[], growths=[]),
    "log": dict(level=2, text="hello"),
    "fstate": dict(tick=-1, f=[0.0] * 11, consumed=0),
}
SENDERS = {"sense": "world", "world_state": "world", "world_end": "world", "log": "world"}
#: a declared message of each kind, encoded
_GOOD_PAYLOADS = [wire.encode(k, SENDERS.get(k, 2), 1, 0.0, **GOOD[k]) for k in sorted(GOOD)]


def _raw(kind, sender, seq, t, **fields) -> bytes:
    """A message packed as given (wire.encode only builds declared messages)."""
    return msgpack.packb(
        dict(v=wire.VERSION, kind=kind, sender=sender, seq=seq, t=t, **fields), use_bin_type=True
    )


@pytest.mark.parametrize("kind", sorted(GOOD))
def test_round_trip(kind):
    sender = SENDERS.get(kind, 2)
    payload = wire.encode(kind, sender, 7, 1.25, **GOOD[kind])
    msg = wire.decode(payload)
    assert type(msg) is wire.SCHEMAS[kind] and msg.v == wire.VERSION and msg.kind == kind
    assert msg.sender == sender and msg.seq == 7 and msg.t == 1.25
    for name, value in GOOD[kind].items():
        assert _plain(getattr(msg, name)) == value
    assert _plain(msgspec.to_builtins(msg)) == dict(
        v=1, kind=kind, sender=sender, seq=7, t=1.25, **GOOD[kind]
    )


def test_keys_and_their_kinds():
    assert wire.key_sense(RUN, 3) == "soundseek/r1/world/sense/3"
    assert wire.key_cmd(RUN, 2) == "soundseek/r1/agent/2/cmd"
    assert wire.kind_of_key(RUN, wire.key_sense(RUN, 3)) == ("sense", 3)
    assert wire.kind_of_key(RUN, wire.key_status(RUN, 1)) == ("status", 1)
    assert wire.kind_of_key(RUN, wire.key_map(RUN, 0)) == ("map", 0)
    assert wire.kind_of_key(RUN, wire.key_world_end(RUN)) == ("world_end", None)
    assert wire.kind_of_key(RUN, "soundseek/other/world/sense/3") is None
    assert wire.kind_of_key(RUN, "soundseek/r1/agent/x/cmd") is None
    with pytest.raises(ValueError):
        wire.prefix("bad/run")
    # (the answers are cached): asked for another run, the same key is that run's answer
    key = wire.key_cmd(RUN, 2)
    assert wire.kind_of_key(RUN, key) == ("cmd", 2)
    assert wire.kind_of_key("r2", key) is None
    assert wire.kind_of_key(RUN, key) == ("cmd", 2)
    assert wire.kind_of_key("r2", wire.key_cmd("r2", 2)) == ("cmd", 2)


def test_decode_on_key_checks_kind_and_sender():
    cmd = wire.encode("cmd", 2, 1, 0.0, **GOOD["cmd"])
    assert wire.decode_on_key(RUN, wire.key_cmd(RUN, 2), cmd).sender == 2
    with pytest.raises(wire.WireError, match="sender"):
        wire.decode_on_key(RUN, wire.key_cmd(RUN, 1), cmd)  # forged: agent 2 as agent 1
    with pytest.raises(wire.WireError, match="kind"):
        wire.decode_on_key(RUN, wire.key_status(RUN, 2), cmd)  # a cmd on a status key
    with pytest.raises(wire.WireError, match="sender"):
        wire.decode_on_key(
            RUN, wire.key_sense(RUN, 2), wire.encode("sense", 2, 1, 0.0, **GOOD["sense"])
        )


@pytest.mark.parametrize(
    "kind,field,value,reason",
    [
        ("cmd", "u", [float("nan"), 0.0], r"`float` >= -1000000.0 - at `\$.u\[0\]`"),
        ("cmd", "u", [1.0], r"length 2, got 1 - at `\$.u`"),
        ("cmd", "u", ["a", 0.0], r"Expected `float`, got `str` - at `\$.u\[0\]`"),
        ("cmd", "mode", 2.0, r"<= 1.0 - at `\$.mode`"),
        ("cmd", "tick", -1, r">= 0 - at `\$.tick`"),
        ("cmd", "tick", True, r"Expected `int`, got `bool`"),
        ("sense", "mics", [[1.0] * 5], r"length 6, got 5 - at `\$.mics\[0\]`"),
        ("sense", "mics", [[-1.0] * 6], r">= 0.0 - at `\$.mics\[0\]\[0\]`"),
        ("sense", "p", [1e9, 0.0], r"<= 1000000.0 - at `\$.p\[0\]`"),
        ("sense", "live", [5000], r"<= 1023 - at `\$.live\[0\]`"),
        (
            "map",
            "areas",
            [[0, 0, 1.0, float("inf"), 3.1]],
            r"<= 1000000.0 - at `\$.areas\[0\]\[3\]`",
        ),
        ("map", "full", 1, r"Expected `bool`, got `int`"),
    ],
)
def test_bad_fields_are_rejected_with_the_reason(kind, field, value, reason):
    fields = dict(GOOD[kind], **{field: value})
    payload = wire.encode(kind, SENDERS.get(kind, 1), 1, 0.0, **fields)
    with pytest.raises(wire.WireError, match=reason):
        wire.decode(payload)


def test_structural_rejections():
    with pytest.raises(wire.WireError, match="undecodable"):
        wire.decode(b"\xc1\xc1\xc1")
    with pytest.raises(wire.WireError, match="Expected `object`, got `array`"):
        wire.decode(msgpack.packb([1, 2, 3]))
    with pytest.raises(wire.WireError, match=r"Invalid enum value 99 - at `\$.v`"):
        wire.decode(msgpack.packb({"v": 99, "kind": "cmd"}))
    with pytest.raises(wire.WireError, match=r"Invalid value 'nope' - at `\$.kind`"):
        wire.decode(msgpack.packb({"v": 1, "kind": "nope"}))
    with pytest.raises(wire.WireError, match="missing required field `kind`"):
        wire.decode(msgpack.packb({"v": 1}))
    fields = dict(GOOD["cmd"])
    del fields["u"]
    with pytest.raises(wire.WireError, match="missing required field `u`"):
        wire.decode(_raw("cmd", 1, 1, 0.0, **fields))
    with pytest.raises(wire.WireError, match="unknown field `extra`"):
        wire.decode(_raw("cmd", 1, 1, 0.0, extra=1, **GOOD["cmd"]))
    with pytest.raises(wire.WireError, match="trailing"):
        wire.decode(wire.encode("cmd", 1, 1, 0.0, **GOOD["cmd"]) + b"\xc0")
    with pytest.raises(wire.WireError, match="too large"):
        wire.decode(b"\x00" * (wire.MAX_PAYLOAD + 1))


EXAMPLES = settings(
    max_examples=300, derandomize=True, database=None, suppress_health_check=[HealthCheck.too_slow]
)


def test_random_bytes_never_escape_as_other_errors():
    """Any bytes decode to a declared message or raise WireError with a reason; both outcomes
    are counted and each must occur (random bytes are rarely a message: a few seeded ones are)."""
    seen = Counter()

    @EXAMPLES
    @given(st.one_of(st.binary(max_size=512), st.sampled_from(_GOOD_PAYLOADS)))
    def check(data):
        try:
            msg = wire.decode(data)
        except wire.WireError as exc:
            assert str(exc), "a rejection names its reason"
            seen["rejected"] += 1
            return
        assert type(msg) is wire.SCHEMAS[msg.kind] and msg.v == wire.VERSION
        seen["accepted"] += 1

    check()
    assert seen["rejected"] >= 100 and seen["accepted"] >= 1, seen


def test_mutated_messages_are_valid_or_rejected():
    """A good message with up to three fields replaced: not encodable, rejected, or accepted with
    every replaced number finite (or the +inf a reset variance may carry). Each of the three
    outcomes is counted and must occur, so the check on accepted messages is really made."""
    seen = Counter()

    @EXAMPLES
    @given(
        st.sampled_from(sorted(GOOD)),
        st.dictionaries(
            st.sampled_from(["tick", "u", "mode", "p", "mics", "areas", "state", "live", "f"]),
            st.one_of(
                st.none(),
                st.booleans(),
                st.integers(-(2**70), 2**70),
                st.floats(),
                st.text(max_size=5),
                st.lists(st.floats(), max_size=7),
                st.lists(st.lists(st.floats(), max_size=7), max_size=3),
            ),
            max_size=3,
        ),
    )
    def check(kind, changes):
        fields = dict(GOOD[kind], **changes)
        try:
            payload = _raw(kind, SENDERS.get(kind, 1), 1, 0.0, **fields)
        except (OverflowError, TypeError, ValueError):
            seen["unencodable"] += 1  # cannot be on the wire
            return
        try:
            msg = wire.decode(payload)
        except wire.WireError:
            seen["rejected"] += 1
            return
        seen["accepted"] += 1
        for name in changes:
            value = getattr(msg, name)
            arr = np.asarray(value if not isinstance(value, str) else 0.0, dtype=object).ravel()
            for x in arr:
                if isinstance(x, float):
                    assert math.isfinite(x) or (x == math.inf and name in ("P", "state", "f"))

    check()
    assert min(seen[k] for k in ("unencodable", "rejected", "accepted")) >= 1, seen
    assert seen["accepted"] >= 5, seen  # (10 of the 300 derandomized examples)


# ---------------------------------------------------------------- stricter types and structure
def test_arrays_hold_numbers_only():
    for bad in ([["1.0"] * 6], [[1.0] * 5 + [True]], [[b"\x01" * 6]]):
        payload = wire.encode(
            "sense", "world", 1, 0.0, **dict(GOOD["sense"], mics=bad, track=[[0.0, 0.0]])
        )
        with pytest.raises(wire.WireError):
            wire.decode(payload)
    for bad in (["5.0"] * 10, [5.0] * 9 + [False]):
        with pytest.raises(wire.WireError, match=r"Expected `float`, got `(str|bool)`"):
            wire.decode(wire.encode("reading", 1, 1, 0.0, **dict(GOOD["reading"], intens=bad)))


def test_version_is_the_integer_one():
    good = msgpack.unpackb(wire.encode("cmd", 1, 1, 0.0, **GOOD["cmd"]), raw=False)
    for v in (1.0, True, "1"):
        with pytest.raises(wire.WireError, match=r"at `\$.v`"):
            wire.decode(msgpack.packb(dict(good, v=v)))


def test_a_repeated_field_is_rejected():
    payload = wire.encode("cmd", 1, 1, 0.0, **GOOD["cmd"])
    extra = msgpack.packb({"mode": 0.0})
    twice = bytes([payload[0] + 1]) + payload[1:] + extra[1:]  # fixmap, one entry more
    assert msgpack.unpackb(twice)["mode"] == 0.0  # (msgpack: the last wins)
    with pytest.raises(wire.WireError, match="repeated"):
        wire.decode(twice)
    status = wire.encode("status", 1, 1, 0.0, **GOOD["status"])  # a map16
    assert status[0] == 0xDE and wire.map_size(status) == 15
    twice16 = b"\xde\x00\x10" + status[3:] + msgpack.packb({"K": 1.0})[1:]
    with pytest.raises(wire.WireError, match="repeated"):
        wire.decode(twice16)


@pytest.mark.parametrize(
    "kind,field,value",
    [
        ("status", "role", "boss"),
        ("status", "role", 3),
        ("world_end", "reason", "bored"),
        ("world_end", "metrics", {"t_s": "soon"}),
        ("world_end", "metrics", {"x": [1, 2]}),
        ("final", "faults", {"map": "3"}),
        ("final", "faults", {"map": -1}),
    ],
)
def test_enumerations_and_typed_maps(kind, field, value):
    payload = _raw(kind, SENDERS.get(kind, 2), 1, 0.0, **dict(GOOD[kind], **{field: value}))
    with pytest.raises(wire.WireError):
        wire.decode(payload)


def test_only_the_world_writes_the_log():
    key = wire.key_world_log(RUN)
    assert wire.decode_on_key(RUN, key, wire.encode("log", "world", 1, 0.0, **GOOD["log"]))
    for sender in (2, "gs"):
        with pytest.raises(wire.WireError, match="sender"):
            wire.decode_on_key(RUN, key, wire.encode("log", sender, 1, 0.0, **GOOD["log"]))


def test_query_replies():
    reply = wire.encode("map", 2, 0, 0.5, **dict(GOOD["map"], full=True))
    msg = wire.decode_reply(RUN, wire.key_map_query(RUN, 2), reply, "map")
    assert msg.sender == 2 and msg.seq == 0
    with pytest.raises(wire.WireError, match="sender"):  # agent 2's replica as agent 1's
        wire.decode_reply(RUN, wire.key_map_query(RUN, 1), reply, "map")
    with pytest.raises(wire.WireError, match="numbered 0"):
        wire.decode_reply(
            RUN, wire.key_map_query(RUN, 2), wire.encode("map", 2, 5, 0.5, **GOOD["map"]), "map"
        )
    with pytest.raises(wire.WireError, match="reply key"):
        wire.decode_reply(RUN, wire.key_map(RUN, 2), reply, "map")
    fst = wire.encode("fstate", 0, 0, 0.0, **GOOD["fstate"])
    assert wire.decode_reply(RUN, wire.key_formation_state(RUN, 0), fst, "fstate").tick == -1


def test_the_reference_is_the_declaration():
    """docs/wire.md is what ``python -m soundseek.core.wire`` renders from the Structs."""
    doc = (Path(__file__).resolve().parents[1] / "docs" / "wire.md").read_text()
    assert doc == wire.reference()
    for kind, cls in wire.SCHEMAS.items():
        assert f"## {kind}\n" in doc
        assert all(f"| {f} |" in doc for f in cls.__struct_fields__)
    assert "| mics | list (≤ 1000) of [6 × float in [0, 1e300] (W/m²)] | yes |" in doc
    assert "| P | float ≥ 0 or +inf | yes |" in doc


def _bits(x: float) -> int:
    return struct.unpack("<Q", struct.pack("<d", x))[0]


def _edge_values():
    import random

    rng = random.Random(7)
    nxt = math.nextafter
    out = [
        0.0,
        -0.0,
        5e-324,
        -5e-324,
        1e6,
        -1e6,
        nxt(1e6, 2e6),
        nxt(-1e6, -2e6),
        nxt(1e6, 0),
        nxt(-1e6, 0),
        1e300,
        nxt(1e300, 1e301),
        nxt(1e300, 0),
        -1e300,
        math.inf,
        -math.inf,
        math.nan,
        1e308,
        -1e308,
        1e-300,
        -1e-300,
    ]
    out += [rng.uniform(-2e6, 2e6) for _ in range(100)]
    return out + [
        math.ldexp(rng.random(), rng.randrange(-1074, 1024)) * rng.choice((1, -1))
        for _ in range(200)
    ]


def test_number_bounds_are_the_value_comparisons_and_values_are_exact():
    """A reading's intensities are in [0, 1e300], its track in [-1e6, 1e6]: a number is taken
    exactly when it compares so (NaN and ±inf never), and decodes to the very same double."""
    for x in _edge_values():
        for field, lo, hi, rows in (
            ("intens", 0.0, 1e300, [x, 1.0]),
            ("track", -1e6, 1e6, [[x, 1.0], [0.0, x]]),
        ):
            fields = dict(GOOD["reading"], **{field: rows})
            if field == "intens":
                fields["track"] = [[0.0, 0.0]] * 2
            payload = _raw("reading", 1, 1, 0.0, **fields)
            try:
                msg = wire.decode(payload)
            except wire.WireError:
                assert not lo <= x <= hi, (field, x)
                continue
            assert lo <= x <= hi, (field, x)
            got = getattr(msg, field)
            assert [_bits(v) for v in np.ravel(got)] == [_bits(v) for v in np.ravel(rows)]


# ---------------------------------------------------------------- the contract on real runs
S_MULTI = Scenario().replace(multi__duration=10.0)


@pytest.mark.parametrize(
    "scenario",
    [
        S_MULTI,
        Scenario().replace(multi__n_agents=16, multi__duration=2.0),
        Scenario(kind=SINGLE).replace(single__time_limit=5.0),
    ],
    ids=["multi", "multi-16", "single"],
)
def test_every_message_of_a_run_is_the_declared_form(scenario, captured):
    """Every message a run sends decodes on its key, and encoding the decoded Struct gives the
    same bytes: the nodes write nothing but the declaration."""
    msgs, summary = captured(scenario, "local")
    kinds = set()
    for key, payload in msgs:
        msg = wire.decode_on_key("local", key, payload)
        kinds.add(msg.kind)
        assert msgspec.msgpack.encode(msg) == payload, (key, msg)
    assert {"sense", "cmd", "status", "world_state", "world_end", "final"} <= kinds
    assert sum(wire.kind_of_key("local", k)[0] == "sense" for k, _ in msgs) > 100
    assert summary["messages_total"]["rejected"] == 0


@pytest.mark.parametrize(
    "n,m,k",
    [(4, 10, 6), (32, 10, 2), (3, 1, 5), (2, 15, 6), (2, 16, 6), (1, 1000, 6), (1, 65536, 2)],
)
def test_packed_rows_are_the_encoders_bytes(n, m, k):
    """The world's senses carry their rows packed in one numpy pass: the very bytes the encoder
    writes for the rows as lists (array headers of every size, -0.0, ±inf, NaN, subnormals)."""
    rng = np.random.default_rng(n * m * k)
    a = rng.normal(size=(m, n, k)) * 10.0 ** rng.integers(-300, 300, size=(m, n, k))
    a.flat[:6] = [0.0, -0.0, math.inf, -math.inf, math.nan, 5e-324]
    for _ in range(2):  # (the buffer is reused: only its values change)
        packed = wire.packed_rows(a.swapaxes(0, 1))
        assert [bytes(r) for r in packed] == [
            msgspec.msgpack.encode(a[:, i].tolist()) for i in range(n)
        ]
        a = a[::-1].copy()


def test_the_worlds_first_senses():
    from world.node import WorldNode

    node = WorldNode(S_MULTI, "local")
    sense = [(k, p) for k, p in node.start() if wire.kind_of_key("local", k)[0] == "sense"]
    assert len(sense) == node.n
    for a, (key, payload) in enumerate(sense):
        msg = wire.decode_on_key("local", key, payload)
        assert key == wire.key_sense("local", a)
        assert msg.tick == 0 and msg.live == list(range(node.n)) and msg.map_seq == []
        assert msg.p == tuple(node.pos[a]) and msg.mics == [tuple(node.mics[0, a])]
        assert msg.rel is wire.UNSET and msg.fp == S_MULTI.fingerprint()


# ---------------------------------------------------------------- the guard (soundseek.core.guard)
from soundseek.core.guard import AgentGuard, StationGuard, WorldGuard  # noqa: E402
from soundseek.core.params import Scenario, paper_single  # noqa: E402

S4 = Scenario(seed=1).replace(multi__duration=100.0)  # 4 explorers, 10 ms periods
DT = 0.01


def _t(tick):
    return tick * 10 * 1e-3


def _sense(seq, tick, p=(30.0, 30.0), v=(0.0, 0.0), **kw):
    fields = dict(
        tick=tick,
        fp=S4.fingerprint(),
        p=list(p),
        vel=list(v),
        mics=[[1.0] * 6] * (1 if tick == 0 else 10),
        track=[list(p)] * (1 if tick == 0 else 10),
        live=[0, 1, 2, 3],
        map_seq=[],
    )
    fields.update(kw)
    return wire.encode("sense", "world", seq, _t(tick), **fields)


def _cmd(agent, seq, tick, **kw):
    fields = dict(tick=tick, u=[0.0, 0.0], mode=0.0, map_seq=0)
    fields.update(kw)
    return wire.encode("cmd", agent, seq, _t(tick), **fields)


def _admit(guard, key, payload):
    return guard.admit(key, wire.decode_on_key(RUN, key, payload))


def _refused(guard, key, payload, match=None):
    with pytest.raises(wire.WireError, match=match):
        _admit(guard, key, payload)


def test_guard_agent_sense_stream():
    g = AgentGuard(S4, RUN, 0)
    key = wire.key_sense(RUN, 0)
    assert _admit(g, key, _sense(1, 10))  # (an agent that joins a run under way)
    assert _admit(g, key, _sense(2, 11))
    _refused(g, key, _sense(2, 11), "replayed")  # a replay
    _refused(g, key, _sense(3, 11), "replayed")  # the same tick again
    _refused(g, key, _sense(3, 10), "replayed")  # stale
    _refused(g, key, _sense(10, 15), "continue")  # seq ahead of the tick
    _refused(g, key, _sense(2, 19), "continue")  # the seq already used
    _refused(g, key, _sense(3, 12, fp="0" * 16), "fingerprint")  # another scenario
    _refused(g, key, _sense(3, 12, p=(25.0, 30.0)), "moved")  # another agent's sense
    _refused(g, key, _sense(3, 12, live=[1, 2, 3]), "live")
    _refused(g, key, _sense(3, 12, live=[0, 7]), "team")
    _refused(g, key, _sense(3, 12, map_seq=[[9, 1]]), "team")
    _refused(g, key, _sense(3, 12, mics=[[1.0] * 6] * 11, track=[[30.0, 30.0]] * 11), "readings")
    _refused(g, key, _sense(3, 12, mics=[[1e12] * 6] * 10), "intensity")
    _refused(g, key, _sense(0, 12), "query replies")
    _refused(g, key, _sense(3, 10**6), "last tick")
    doc = msgpack.unpackb(_sense(3, 12), raw=False)
    doc["t"] = 0.1205
    _refused(g, key, msgpack.packb(doc), "not the time")
    assert _admit(g, key, _sense(3, 12))  # the real one, after all that
    assert _admit(g, key, _sense(4, 60))  # readmitted: the tick jumps
    assert _admit(g, key, _sense(7, 63))  # two senses lost on the way


def test_guard_world_takes_commands_for_sensed_periods_only():
    clock = [20]
    g = WorldGuard(S4, RUN, clock=lambda: clock[0])
    key = wire.key_cmd(RUN, 1)
    assert _admit(g, key, _cmd(1, 5, 19))
    _refused(g, key, _cmd(1, 7, 21), "not sensed")  # from the future
    assert _admit(g, key, _cmd(1, 6, 20))
    _refused(g, key, _cmd(1, 6, 20), "replayed")
    _refused(g, key, _cmd(1, 7, 18), "replayed")  # stale
    _refused(g, key, _cmd(1, 10**6, 20), "more messages")  # a huge seq
    clock[0] = 21
    _refused(g, key, _cmd(1, 7, 21, mode=0.5), "neither")
    _refused(g, key, _cmd(1, 7, 21, map_seq=100), "map changes")
    clock[0] = 60
    assert _admit(g, key, _cmd(1, 7, 21))  # a braked agent's late command: a sign of life
    assert _admit(g, key, _cmd(1, 1, 60))  # a restarted agent numbers from 1 again
    _refused(g, wire.key_cmd(RUN, 7), _cmd(7, 1, 60), "team")


def test_guard_a_forged_message_does_not_lock_the_sender_out():
    g = StationGuard(S4, RUN, state_len=state_lengths())
    for tick in range(0, 20):
        for a in range(4):
            assert _admit(g, wire.key_sense(RUN, a), _sense(tick + 1, tick, p=(30.0 + a, 30.0)))
        assert _admit(g, wire.key_cmd(RUN, 2), _cmd(2, tick + 1, tick))
        if tick == 10:
            key = wire.key_cmd(RUN, 2)
            _refused(g, key, _cmd(2, 10**9, tick + 1), "more messages")
            _refused(g, key, _cmd(2, tick + 1, tick + 500), "ahead")  # future, seq used
            _refused(g, key, _cmd(2, tick + 2, 10**8), "last tick")
            _refused(g, wire.key_sense(RUN, 2), _sense(tick + 1, tick + 500), "continue")
            _refused(
                g,
                wire.key_world_end(RUN),
                wire.encode(
                    "world_end",
                    "world",
                    1,
                    _t(10000),
                    tick=10000,
                    bodies=[[0.0] * 4] * 4,
                    metrics={},
                    reason="duration",
                    sources=[[0.0, 0.0]] * 5,
                ),
                "ahead|end",
            )
    _refused(
        g,
        wire.key_final(RUN, 2),
        wire.encode("final", 2, 1, _t(19), tick=19, state=[0.0] * 25),
        "ended",
    )


def test_guard_holds_a_peer_change_from_ahead_until_the_clock_jumps():
    g = AgentGuard(S4, RUN, 0)
    sense, peer = wire.key_sense(RUN, 0), wire.key_map(RUN, 1)

    def change(seq, tick):
        return wire.encode(
            "map",
            1,
            seq,
            _t(tick),
            tick=tick,
            map_seq=seq,
            full=False,
            areas=[[1, seq - 1, 5.0, 5.0, S4.multi.r0]],
            growths=[],
        )

    assert _admit(g, sense, _sense(1, 0))
    assert _admit(g, peer, change(1, 2))  # within F_PEER ticks: taken
    assert not _admit(g, peer, change(2, 9))  # ahead of the agent: held back
    assert g.held_count == 1
    assert _admit(g, sense, _sense(2, 1))  # stepping: not there yet
    assert g.release() == ([], [])
    for tick in range(2, 8):
        assert _admit(g, sense, _sense(tick + 1, tick))
        released, refused = g.release()
        assert not released
    assert refused and "ahead of any live peer" in refused[0][1]  # stepped there: refused
    assert not _admit(g, peer, change(3, 40))  # held again ...
    assert _admit(g, sense, _sense(9, 39))  # ... and the agent is readmitted
    released, refused = g.release()
    assert [m.seq for _k, m in released] == [3] and not refused
    bad = wire.encode(
        "map",
        1,
        4,
        _t(40),
        tick=40,
        map_seq=4,
        full=False,
        areas=[[2, 0, 5.0, 5.0, S4.multi.r0]],
        growths=[],
    )
    _refused(g, peer, bad, "made by agent 2")
    bad = wire.encode(
        "map",
        1,
        4,
        _t(40),
        tick=40,
        map_seq=4,
        full=False,
        areas=[[1, 3, 5.0, 5.0, 99.0]],
        growths=[],
    )
    _refused(g, peer, bad, "r0")


def test_guard_ground_station_rules():
    s = paper_single(0.01, 100.0, seed=0, time_limit=50.0).replace(physics__control_period_ms=10)
    g = StationGuard(s, RUN, state_len=state_lengths())
    st = wire.key_status(RUN, 1)

    def status(seq, tick, role="follower"):
        return wire.encode(
            "status", 1, seq, _t(tick), **dict(GOOD["status"], tick=tick, role=role, detections=0)
        )

    assert _admit(g, st, status(1, 0))
    _refused(g, st, status(2, 1, role="leader"), "follower, not a leader")
    _refused(
        g,
        wire.key_map(RUN, 1),
        wire.encode("map", 1, 1, 0.0, **dict(GOOD["map"], tick=0)),
        "single-source",
    )
    end = wire.encode(
        "world_end",
        "world",
        1,
        0.0,
        tick=0,
        bodies=[[0.0] * 4] * 4,
        metrics={},
        reason="duration",
        sources=[[30.0, 40.0]],
    )
    _refused(g, wire.key_world_end(RUN), end, "does not end")


def test_real_query_replies_pass_the_guard():
    from agent.node import agent_node

    explorer = agent_node(S4, RUN, 1)
    reply = explorer.replica_snapshot()
    msg = wire.decode_reply(RUN, wire.key_map_query(RUN, 1), reply, "map")
    assert AgentGuard(S4, RUN, 0).check_reply(wire.key_map_query(RUN, 1), msg)
    s1 = paper_single(0.01, 100.0, seed=0, time_limit=50.0).replace(physics__control_period_ms=10)
    leader = agent_node(s1, RUN, 2)
    msg = wire.decode_reply(
        RUN, wire.key_formation_state(RUN, 2), leader.formation_snapshot(), "fstate"
    )
    assert AgentGuard(s1, RUN, 0).check_reply(wire.key_formation_state(RUN, 2), msg)
    with pytest.raises(wire.WireError, match="sender"):
        wire.decode_reply(RUN, wire.key_map_query(RUN, 3), reply, "map")


def test_liveliness_tokens_are_built_and_parsed_in_one_place():
    """Every token key the runtime declares parses back to what made it; a key of another run,
    an unknown role, an agent id that is no number or a key of the wrong depth is no token."""
    key = wire.key_token("r1", "agent", 3, 4711)
    assert key == "soundseek/r1/alive/agent/3/4711"
    assert wire.parse_token(key) == wire.Token("r1", "agent", 3, "4711")
    assert wire.parse_token(key, "r1").ident == 3 and wire.parse_token(key, "r2") is None
    world = wire.parse_token(wire.key_token("r1", "world", "0", 5), "r1")
    assert (world.role, world.ident) == ("world", "0")  # a name, not a number
    abort = wire.parse_token(wire.key_token("r1", "abort", "world", 6), "r1")
    assert (abort.role, abort.ident) == ("abort", "world")
    for bad in (
        "soundseek/r1/alive/pilot/3/4711",  # no such role
        "soundseek/r1/alive/agent/x/4711",  # an agent's id is its number
        "soundseek/r1/alive/agent/3",  # no pid
        "soundseek/r1/alive/agent/3/4711/9",
        "other/r1/alive/agent/3/4711",
        "soundseek/r1/world/agent/3/4711",
    ):
        assert wire.parse_token(bad) is None, bad
    assert wire.key_tokens("r1") == "soundseek/r1/alive/**"
    assert wire.key_tokens(None, "agent") == "soundseek/*/alive/agent/**"


def test_a_supervisors_word_of_a_lost_agent_is_declared_and_bounded():
    """``AgentLost`` on ``agent/<id>/lost``: its agent is its sender; its fields are bounded."""
    key = wire.key_lost("r", 2)
    assert wire.kind_of_key("r", key) == ("lost", 2)
    ok = wire.encode("lost", 2, 1, 1.5, how="SIGKILL", at_wall_time=3.0, restarts=0)
    msg = wire.decode_on_key("r", key, ok)
    assert (msg.how, msg.restarts, msg.at_sim_time) == ("SIGKILL", 0, wire.UNSET)
    with pytest.raises(wire.WireError, match="sender 2 on a key of 3"):
        wire.decode_on_key("r", wire.key_lost("r", 3), ok)
    for bad, why in (
        (dict(how="x" * 65, at_wall_time=3.0, restarts=0), "how"),
        (dict(how="SIGKILL", at_wall_time=-1.0, restarts=0), "at_wall_time"),
        (dict(how="SIGKILL", at_wall_time=3.0, restarts=-1), "restarts"),
        (dict(how="SIGKILL", at_wall_time=3.0, restarts=0, at_sim_time=-0.1), "at_sim_time"),
    ):
        payload = msgspec.msgpack.encode(
            {"kind": "lost", "v": 1, "sender": 2, "seq": 1, "t": 1.5, **bad}
        )
        with pytest.raises(wire.WireError, match=why):
            wire.decode_on_key("r", key, payload)

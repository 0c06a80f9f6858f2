"""The wire contract: keys, versioned msgpack messages, validation."""
import math

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from soundseek import wire

RUN = "r1"

GOOD = {
    "sense": dict(tick=3, fp="abc", p=[1.0, 2.0], vel=[0.0, 0.1], mics=[[1.0] * 6] * 10,
                  track=[[1.0, 2.0]] * 10, live=[0, 1, 2, 3], map_seq=[[0, 1], [1, 0]]),
    "cmd": dict(tick=3, u=[0.5, -0.5], mode=1.0, map_seq=2),
    "reading": dict(tick=3, intens=[5.0] * 10, track=[[0.0, 0.0]] * 10),
    "status": dict(tick=3, mode=0.0, mu_s=1.5, P=math.inf, K=0.0, mu_theta=0.3, switches=4,
                   role="explorer", detections=1, p=[3.0, 4.0]),
    "map": dict(tick=3, map_seq=1, full=False, areas=[[0, 0, 1.0, 2.0, 3.1]], growths=[]),
    "world_state": dict(tick=3, fp="abc", pos=[[0.0, 0.0]], vel=[[0.0, 0.0]], modes=[None],
                        sources=[[1.0, 1.0]], silent=[]),
    "world_end": dict(tick=3, bodies=[[0.0, 0.0, 0.0, 0.0]], metrics={"t_s": None},
                      reason="duration", sources=[[1.0, 1.0]]),
    "final": dict(tick=3, state=[1.0, math.inf, 0.0], areas=[], growths=[]),
    "log": dict(level=2, text="hello"),
    "fstate": dict(tick=-1, f=[0.0] * 11, consumed=0),
}
SENDERS = {"sense": "world", "world_state": "world", "world_end": "world", "log": "world"}


def _plain(v):
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v


@pytest.mark.parametrize("kind", sorted(GOOD))
def test_round_trip(kind):
    sender = SENDERS.get(kind, 2)
    payload = wire.encode(kind, sender, 7, 1.25, **GOOD[kind])
    msg = wire.decode(payload)
    assert msg["v"] == wire.VERSION and msg["kind"] == kind
    assert msg["sender"] == sender and msg["seq"] == 7 and msg["t"] == 1.25
    for name, value in GOOD[kind].items():
        assert _plain(msg[name]) == value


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


def test_decode_on_key_checks_kind_and_sender():
    cmd = wire.encode("cmd", 2, 1, 0.0, **GOOD["cmd"])
    assert wire.decode_on_key(RUN, wire.key_cmd(RUN, 2), cmd)["sender"] == 2
    with pytest.raises(wire.WireError, match="sender"):
        wire.decode_on_key(RUN, wire.key_cmd(RUN, 1), cmd)        # forged: agent 2 as agent 1
    with pytest.raises(wire.WireError, match="kind"):
        wire.decode_on_key(RUN, wire.key_status(RUN, 2), cmd)     # a cmd on a status key
    with pytest.raises(wire.WireError, match="sender"):
        wire.decode_on_key(RUN, wire.key_sense(RUN, 2),
                           wire.encode("sense", 2, 1, 0.0, **GOOD["sense"]))


@pytest.mark.parametrize("kind,field,value,reason", [
    ("cmd", "u", [float("nan"), 0.0], "non-finite"),
    ("cmd", "u", [1.0], "2 items"),
    ("cmd", "u", ["a", 0.0], "number"),
    ("cmd", "mode", 2.0, "outside"),
    ("cmd", "tick", -1, "outside"),
    ("cmd", "tick", True, "integer"),
    ("sense", "mics", [[1.0] * 5], "shape"),
    ("sense", "mics", [[-1.0] * 6], "outside"),
    ("sense", "p", [1e9, 0.0], "outside"),
    ("sense", "live", [5000], "outside"),
    ("map", "areas", [[0, 0, 1.0, float("inf"), 3.1]], "non-finite"),
    ("map", "full", 1, "boolean"),
])
def test_bad_fields_are_rejected_with_the_reason(kind, field, value, reason):
    fields = dict(GOOD[kind], **{field: value})
    payload = wire.encode(kind, SENDERS.get(kind, 1), 1, 0.0, **fields)
    with pytest.raises(wire.WireError, match=reason):
        wire.decode(payload)


def test_structural_rejections():
    with pytest.raises(wire.WireError, match="undecodable"):
        wire.decode(b"\xc1\xc1\xc1")
    with pytest.raises(wire.WireError, match="not a map"):
        wire.decode(msgpack.packb([1, 2, 3]))
    with pytest.raises(wire.WireError, match="version"):
        wire.decode(msgpack.packb({"v": 99, "kind": "cmd"}))
    with pytest.raises(wire.WireError, match="unknown kind"):
        wire.decode(msgpack.packb({"v": 1, "kind": "nope"}))
    fields = dict(GOOD["cmd"])
    del fields["u"]
    with pytest.raises(wire.WireError, match="missing field"):
        wire.decode(wire.encode("cmd", 1, 1, 0.0, **fields))
    with pytest.raises(wire.WireError, match="unknown fields"):
        wire.decode(wire.encode("cmd", 1, 1, 0.0, extra=1, **GOOD["cmd"]))
    with pytest.raises(wire.WireError, match="too large"):
        wire.decode(b"\x00" * (wire.MAX_PAYLOAD + 1))


@settings(max_examples=300, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=512))
def test_random_bytes_never_escape_as_other_errors(data):
    try:
        wire.decode(data)
    except wire.WireError:
        pass


@settings(max_examples=300, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.sampled_from(sorted(GOOD)), st.dictionaries(
    st.sampled_from(["tick", "u", "mode", "p", "mics", "areas", "state", "live", "f"]),
    st.one_of(st.none(), st.booleans(), st.integers(-2 ** 70, 2 ** 70), st.floats(),
              st.text(max_size=5), st.lists(st.floats(), max_size=7),
              st.lists(st.lists(st.floats(), max_size=7), max_size=3)), max_size=3))
def test_mutated_messages_are_valid_or_rejected(kind, changes):
    fields = dict(GOOD[kind], **changes)
    try:
        payload = wire.encode(kind, SENDERS.get(kind, 1), 1, 0.0, **fields)
    except (OverflowError, TypeError, ValueError):
        return                      # not encodable: cannot be on the wire
    try:
        msg = wire.decode(payload)
    except wire.WireError:
        return
    # accepted: every number in it is finite (or the +inf a reset variance may carry)
    for name in changes:
        value = msg[name]
        arr = np.asarray(value if not isinstance(value, str) else 0.0, dtype=object).ravel()
        for x in arr:
            if isinstance(x, float):
                assert math.isfinite(x) or (x == math.inf and name in ("P", "state", "f"))

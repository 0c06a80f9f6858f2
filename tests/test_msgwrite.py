"""The world's compiled sense writer: the same bytes as wire.encode, on probes and on real runs."""
from __future__ import annotations

import msgpack
import numpy as np
import pytest

import world.node as world_node
from soundseek.runtime.replay import capture_run
from soundseek.core import msgwrite
from soundseek.core import wire
from soundseek.core.params import SINGLE, Scenario


def test_the_writer_is_on_and_agrees_on_the_probes():
    assert msgwrite.ENABLED
    assert len(msgwrite.probes()) > 20
    assert msgwrite.self_check() == []


@pytest.mark.parametrize("v", [0, 1, 127, 128, 255, 256, 65535, 65536, 2 ** 32 - 1, 2 ** 32,
                               2 ** 62, -1, -32, -33, -128, -129, -32768, -32769, -2 ** 31,
                               -2 ** 31 - 1, -2 ** 62])
def test_integers_take_msgpacks_smallest_form(v):
    buf = np.zeros(16, dtype=np.uint8)
    n = msgwrite._int(buf, 0, v)
    assert buf[:n].tobytes() == msgpack.packb(v)


@pytest.mark.parametrize("n", [0, 1, 15, 16, 65535, 65536])
def test_array_headers(n):
    buf = np.zeros(8, dtype=np.uint8)
    k = msgwrite._arr(buf, 0, n)
    assert buf[:k].tobytes() == msgpack.packb([None] * n)[:k]


def test_a_wrong_writer_is_caught_by_the_check(monkeypatch):
    """The import check compares bytes: a writer that gets one byte wrong is switched off."""
    real = msgwrite.SenseWriter.sense

    def off_by_one(self, *args, **kw):
        out = bytearray(real(self, *args, **kw))
        out[-1] ^= 1
        return bytes(out)
    monkeypatch.setattr(msgwrite.SenseWriter, "sense", off_by_one)
    assert len(msgwrite.self_check()) == len(msgwrite.probes())
    assert msgwrite._check() is False


@pytest.mark.parametrize("scenario", [
    Scenario().replace(multi__duration=10.0),
    Scenario().replace(multi__n_agents=16, multi__duration=2.0),
    Scenario(kind=SINGLE).replace(single__time_limit=5.0),
], ids=["multi", "multi-16", "single"])
def test_every_message_of_a_run_is_the_same_with_either_writer(scenario, monkeypatch):
    compiled, summary_c = capture_run(scenario, "local")
    monkeypatch.setattr(world_node.msgwrite, "ENABLED", False)
    assert not world_node.WorldNode(scenario, "local").writer.compiled
    plain, summary_p = capture_run(scenario, "local")
    senses = [p for k, p in compiled if wire.kind_of_key("local", k)[0] == "sense"]
    assert len(senses) > 100
    assert compiled == plain
    assert summary_c["digest"] == summary_p["digest"]


def test_the_world_uses_the_writer():
    node = world_node.WorldNode(Scenario().replace(multi__duration=1.0), "local")
    assert node.writer.compiled
    out = node.start()
    sense = [p for k, p in out if wire.kind_of_key("local", k)[0] == "sense"]
    assert len(sense) == node.n
    msg = wire.decode_on_key("local", wire.key_sense("local", 0), sense[0])
    assert msg["tick"] == 0 and msg["live"] == list(range(node.n)) and msg["map_seq"] == []


def test_a_sense_beyond_the_buffer_is_refused_not_written():
    w = msgwrite.SenseWriter(readings=2, agents=4, fp="0123456789abcdef", compiled=True)
    rows = np.zeros((3, 6))
    with pytest.raises(ValueError):
        w.sense(1, 0.0, 0, np.zeros(2), np.zeros(2), rows, rows[:, :2], np.arange(4), None,
                np.zeros((0, 5)))
    with pytest.raises(ValueError):
        w.sense(1, 0.0, 0, np.zeros(2), np.zeros(2), rows[:2], rows[:2, :2], np.arange(5),
                np.zeros((0, 2), dtype=np.int64))

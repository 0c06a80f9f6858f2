"""Audio sensing over Zenoh (issue 27): both scenarios, lockstep, give the in-memory digest and
the same DoA channels, and every audio sense passes the receivers' checks (nothing missed or
rejected)."""

import json

import pytest
from support import run_soundseek as _cli


def _doa(path) -> dict:
    """topic -> the JSON of its messages, of every /plot/doa<i> channel of a log."""
    from mcap.reader import make_reader

    out: dict = {}
    with open(path, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages():
            if ch.topic.startswith("/plot/doa"):
                out.setdefault(ch.topic, []).append(json.loads(m.data))
    return out


def _senses_with_frames(path) -> dict:
    """agent -> (its logged senses that kept their frames, its logged senses)."""
    from mcap.reader import make_reader

    out: dict = {}
    with open(path, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages():
            if ch.topic.startswith("/world/sense/"):
                a = int(ch.topic.rsplit("/", 1)[1])
                n = out.get(a, (0, 0))
                out[a] = (n[0] + ("audio" in json.loads(m.data)), n[1] + 1)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["multi", "single"])
def test_audio_zenoh_lockstep_equals_memory(tmp_path, kind):
    def args(seed):
        return ["--scenario", kind, "--duration", "4", "--seed", str(seed), "--sensing", "audio",
                "--control-period", "64"]  # fmt: skip

    # (the Zenoh run at full keeps agent 1's frames only: --keep-audio through the launcher)
    keep = ["--log", "full", "--keep-audio", "1"]
    z = _cli("run", *args(4), "--bus", "zenoh", *keep, "--out", str(tmp_path / "z"))
    assert z.returncode == 0, z.stderr
    m = _cli("run", *args(4), "--bus", "memory", "--out", str(tmp_path / "m"))
    assert m.returncode == 0, m.stderr
    sz = json.loads((tmp_path / "z" / "summary.json").read_text())
    sm = json.loads((tmp_path / "m" / "summary.json").read_text())
    assert sz["digest"] == sm["digest"]
    assert sz["messages_total"]["missed"] == 0 and sz["messages_total"]["rejected"] == 0
    assert sm["messages_total"]["rejected"] == 0
    # the explorers' DoA channels: the same estimates beside the same truth over Zenoh, where
    # each sense and command reach the station from two processes
    doa_z, doa_m = _doa(tmp_path / "z" / "run.mcap"), _doa(tmp_path / "m" / "run.mcap")
    assert doa_z == doa_m and (len(doa_m) == 4 if kind == "multi" else not doa_m)
    assert all(len(rows) > 10 for rows in doa_m.values())
    framed = _senses_with_frames(tmp_path / "z" / "run.mcap")
    assert framed[1][0] == framed[1][1] > 0 and all(f[0] == 0 for a, f in framed.items() if a != 1)
    # the same run with another seed hears other signals: another digest
    o = _cli("run", *args(5), "--bus", "memory", "--out", str(tmp_path / "o"))
    assert o.returncode == 0, o.stderr
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["digest"] != sm["digest"]


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["multi", "single"])
def test_audio_zenoh_realtime_runs(tmp_path, kind):
    """With the world on the wall clock (real time), audio senses go out every period, every
    agent answers them, every message passes the station's checks and the explorers' DoA
    estimates reach the log. (How many commands make their own period is the machine's speed,
    not a property of the run: benchmarks/audio.md measures the lockstep's.)"""
    periods = 125  # 8 sim s of 64 ms periods
    r = _cli(
        "run", "--scenario", kind, "--duration", "8", "--sensing", "audio", "--control-period",
        "64", "--bus", "zenoh", "--clock", "realtime", "--out", str(tmp_path),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["messages_total"]["missed"] == 0 and s["messages_total"]["rejected"] == 0
    counts = s["messages"]
    for a in range(4):
        assert counts[f"world/sense/{a}"]["received"] == periods
        assert counts[f"agent/{a}/cmd"]["received"] > 0
    doa = _doa(tmp_path / "run.mcap")
    assert (len(doa) == 4 and all(doa.values())) if kind == "multi" else not doa

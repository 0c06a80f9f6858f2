"""Audio sensing over Zenoh (issue 27): both scenarios, lockstep, give the in-memory digest, and
every audio sense passes the receivers' checks (nothing missed or rejected)."""

import json

import pytest
from support import run_soundseek as _cli


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["multi", "single"])
def test_audio_zenoh_lockstep_equals_memory(tmp_path, kind):
    def args(seed):
        return ["--scenario", kind, "--duration", "4", "--seed", str(seed), "--sensing", "audio",
                "--control-period", "64"]  # fmt: skip

    z = _cli("run", *args(4), "--bus", "zenoh", "--out", str(tmp_path / "z"))
    assert z.returncode == 0, z.stderr
    m = _cli("run", *args(4), "--bus", "memory", "--out", str(tmp_path / "m"))
    assert m.returncode == 0, m.stderr
    sz = json.loads((tmp_path / "z" / "summary.json").read_text())
    sm = json.loads((tmp_path / "m" / "summary.json").read_text())
    assert sz["digest"] == sm["digest"]
    assert sz["messages_total"]["missed"] == 0 and sz["messages_total"]["rejected"] == 0
    assert sm["messages_total"]["rejected"] == 0
    # the same run with another seed hears other signals: another digest
    o = _cli("run", *args(5), "--bus", "memory", "--out", str(tmp_path / "o"))
    assert o.returncode == 0, o.stderr
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["digest"] != sm["digest"]

"""What the log keeps of an audio run (issue 27, item 5): each explorer's front-end DoA estimate
on ``/plot/doa<i>`` beside the true bearing, the frames left out of the senses of ``--log full``
but for the agents ``--keep-audio`` names, and the DoA figure of ``soundseek plot``.

Real runs through the in-memory engine: two explorers, each starting 5 m from a source, 64 ms
periods (one frame each), 20 s of sim time; the truth checked against the bearing computed here
from the senses' positions and the scenario's sources.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from foxglove_jsonschema import datatypes
from mcap.reader import make_reader

from ground_station.doa import SCHEMA, SCHEMA_NAME, wrap_deg
from ground_station.recorder import Recorder, RecorderOptions
from ground_station.wire_json import to_struct
from soundseek.app import cli
from soundseek.app.plot import plot_run
from soundseek.core import initial, wire
from soundseek.core.params import paper_multi
from soundseek.model.modes import LISTENING
from soundseek.runtime.engines import memory

RUN = "local"
SOURCES = ((26.0, 27.0), (-27.0, -26.0))  # 5 m from agent 0 at (30, 30), agent 1 at (-30, -30)


def audio_scenario(duration: float = 20.0):
    return paper_multi(2, seed=3).replace(
        multi__n_agents=2,
        multi__targets=SOURCES,
        multi__duration=duration,
        physics__control_period_ms=64,
        sensing__mode="audio",
    )


def read(path) -> dict:
    """topic -> its messages' JSON, the channels' schemas by topic."""
    with open(path, "rb") as f:
        r = make_reader(f, validate_crcs=True)
        out: dict = {}
        schemas = {}
        for schema, ch, m in r.iter_messages():
            out.setdefault(ch.topic, []).append(json.loads(m.data))
            schemas[ch.topic] = schema
    return {"messages": out, "schemas": schemas}


def _run(s, path, level, keep=frozenset()) -> dict:
    rec = Recorder(path, s, RUN, RecorderOptions(level=level, keep_audio=keep))
    summary = memory.run_memory(s, run=RUN, recorder=rec)
    return {"summary": summary, "path": path, **read(path)}


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    s = audio_scenario()
    d = tmp_path_factory.mktemp("audio-log")
    return s, {
        "full": _run(s, d / "full.mcap", "full", frozenset({1})),
        "standard": _run(s, d / "standard.mcap", "standard"),
        "light": _run(s, d / "light.mcap", "light"),
    }


def test_one_estimate_per_frame(logs):
    s, out = logs
    msgs = out["standard"]["messages"]
    for a in range(s.n_agents):
        cmds = msgs[f"/agent/{a}/cmd"]
        rows = msgs[f"/plot/doa{a}"]
        # every period's frame is measured: one estimate a command, one row for each, in order,
        # at its command's time, marked by whether the estimator took it
        assert cmds and all("doa" in c for c in cmds)
        assert [r["tick"] for r in rows] == [c["tick"] for c in cmds]
        took = [c["tick"] for c in cmds if c["listening"]]
        # the estimator took it on the ticks the explorer listened on (began, went on, ended:
        # listening before or after the tick) and on no other
        mode_before = {c["tick"] + 1: c["mode"] for c in cmds}
        for c in cmds:
            if c["mode"] == LISTENING or mode_before.get(c["tick"]) == LISTENING:
                assert c["listening"], c["tick"]
            else:
                assert not c["listening"], c["tick"]
        assert 0 < len(took) < len(cmds)
        for r, c in zip(rows, cmds):
            assert r["t"] == c["t"] and r["estimate"] == pytest.approx(
                wrap_deg(math.degrees(c["doa"])), abs=1e-9
            )
            assert r["listening"] == c["listening"]
            assert r["step"] == c["step"] and r["step"] >= 0.0
            assert -180.0 < r["estimate"] <= 180.0 and -180.0 < r["truth"] <= 180.0
            assert -180.0 < r["error"] <= 180.0
        schema = out["standard"]["schemas"][f"/plot/doa{a}"]
        assert schema.name == SCHEMA_NAME and schema.encoding == "jsonschema"
        assert json.loads(schema.data) == SCHEMA
        validator = jsonschema.Draft202012Validator(SCHEMA)
        assert all(validator.is_valid(r) for r in rows)
    # every field is one Foxglove's schema reader types, so each is a Plot panel path
    fields = {f[0] for f in datatypes(SCHEMA, SCHEMA_NAME)[SCHEMA_NAME]}
    assert fields == set(SCHEMA["properties"])
    assert out["standard"]["summary"]["messages_total"]["rejected"] == 0


def test_the_truth_is_the_bearing_from_the_senses_position_to_the_nearest_source(logs):
    s, out = logs
    msgs = out["full"]["messages"]
    sources = np.asarray(initial.sources(s))
    for a in range(s.n_agents):
        where = {m["tick"]: m["p"] for m in msgs[f"/world/sense/{a}"]}
        rows = msgs[f"/plot/doa{a}"]
        assert len(rows) > 50
        for r in rows[:: max(1, len(rows) // 25)]:
            p = where[r["tick"]]
            d = [math.dist(p, q) for q in sources]
            j = int(np.argmin(d))
            dx, dy = sources[j] - p
            truth = math.degrees(math.atan2(dy, dx))
            assert r["source"] == j and r["distance"] == pytest.approx(d[j], rel=1e-12)
            assert r["truth"] == pytest.approx(truth, abs=1e-9)
            err = (r["estimate"] - truth + 180.0) % 360.0 - 180.0
            assert r["error"] == pytest.approx(err, abs=1e-9)
        # near a source (a few metres, 40 dB) the error is the calibrated one: under a degree RMS
        near = np.array([r["error"] for r in rows if r["distance"] < 8.0])
        assert len(near) > 20
        assert float(np.sqrt(np.mean(near**2))) < 1.0 and float(np.max(np.abs(near))) < 3.0


def test_levels_and_frames(logs):
    s, out = logs
    full, standard, light = (out[k]["messages"] for k in ("full", "standard", "light"))
    assert not any(t.startswith("/world/sense/") for t in standard)
    # a derived channel, kept at every level (the station sees every command)
    assert light["/plot/doa0"] == standard["/plot/doa0"] == full["/plot/doa0"]
    assert not any(t.endswith("/cmd") for t in light)
    summary = out["full"]["summary"]
    for a in range(s.n_agents):
        senses = full[f"/world/sense/{a}"]
        assert len(senses) == summary["messages"][f"world/sense/{a}"]["received"]
        kept = [m for m in senses if "audio" in m]
        if a == 1:  # chosen: every frame, which reads back into the message that came
            assert len(kept) == len(senses)
            msg = to_struct("sense", json.dumps(senses[3]).encode())
            assert len(msg.audio.pcm) == 6 * s.sensing.frame_len * 4
            assert wire.decode(wire.pack(msg), "sense").audio == msg.audio
        else:  # the rest of the sense is there, without its frames
            assert kept == [] and all(m["p"] and m["track"] for m in senses)
    # the summary (digest, counts) does not depend on what the log keeps
    assert out["full"]["summary"]["digest"] == out["standard"]["summary"]["digest"]


def test_an_ideal_run_has_no_doa_channel(tmp_path):
    s = audio_scenario(3.0).replace(sensing__mode="ideal", physics__control_period_ms=10)
    log = _run(s, tmp_path / "ideal.mcap", "full")
    assert not any(t.startswith("/plot/doa") for t in log["messages"])
    cmds = log["messages"]["/agent/0/cmd"]
    assert cmds and not any("doa" in c or "step" in c for c in cmds)


def test_plot_draws_the_doa_figure(logs, tmp_path):
    _s, out = logs
    paths = [Path(p).name for p in plot_run(out["standard"]["path"], tmp_path / "fig")]
    assert paths == ["fig1_trajectories.png", "fig3_targets.png", "fig4_doa.png"]
    assert (tmp_path / "fig" / "fig4_doa.png").stat().st_size > 10_000


def _cli_error(capsys, *argv) -> str:
    with pytest.raises(SystemExit) as exc:
        cli.main(list(argv))
    assert exc.value.code == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    return line


AUDIO = ["run", "--scenario", "multi", "--duration", "1", "--sensing", "audio",
         "--control-period", "64", "--bus", "memory"]  # fmt: skip


@pytest.mark.parametrize(
    "extra,message",
    [
        (["--keep-audio", "x", "--log", "full"], "bad agent range 'x'"),
        (["--keep-audio", "0,9", "--log", "full"], "agent 9 is not in this team of 4 (0..3)"),
        (["--keep-audio", "2-1", "--log", "full"], "empty agent range '2-1'"),
        (["--keep-audio", "0"], "only --log full keeps (this is --log standard)"),
    ],
)
def test_bad_keep_audio_is_one_line_before_the_run(tmp_path, capsys, extra, message):
    out = tmp_path / "out"
    line = _cli_error(capsys, *AUDIO, "--out", str(out), *extra)
    assert line.startswith("soundseek run: --keep-audio ") and message in line, line
    assert not (out / "summary.json").exists()


def test_keep_audio_needs_audio_sensing(tmp_path, capsys):
    argv = ["run", "--scenario", "multi", "--duration", "1", "--out", str(tmp_path)]
    line = _cli_error(capsys, *argv, "--log", "full", "--keep-audio", "0")
    assert "this run has no microphone frames" in line


def test_a_plan_passes_keep_audio_to_the_ground_station(tmp_path):
    from soundseek.runtime.orchestration.plan import PlanError, commands, load_plan

    def plan(extra: str, mode: str = "audio") -> Path:
        p = tmp_path / "plan.toml"
        p.write_text(
            f"""router = ["tcp/127.0.0.1:7447"]
{extra}
[scenario]
kind = "multi"
[scenario.physics]
control_period_ms = 64
[scenario.sensing]
mode = "{mode}"
[hosts.here]
router = true
world = true
ground_station = true
agents = "0-3"
"""
        )
        return p

    p = load_plan(plan('log = "full"\nkeep_audio = "1,3"'))
    argv = commands(p, p.host("here"))["ground_station"]
    assert argv[argv.index("--keep-audio") + 1] == "1,3"
    p = load_plan(plan('log = "full"'))
    assert "--keep-audio" not in commands(p, p.host("here"))["ground_station"]
    for extra, mode, needle in [
        ('log = "full"\nkeep_audio = [5]', "audio", "keep_audio: agent 5 outside 0..3"),
        ('keep_audio = "0"', "audio", "only log = 'full' keeps"),
        ('log = "full"\nkeep_audio = "0"', "ideal", "no microphone frames"),
    ]:
        with pytest.raises(PlanError, match=needle):
            load_plan(plan(extra, mode))


def test_the_guards_take_a_measurement_only_from_an_audio_explorer():
    from soundseek.core.guard import WorldGuard
    from soundseek.core.params import paper_single

    def admit(s, agent: int, **measured) -> None:
        key = wire.key_cmd(RUN, agent)
        payload = wire.encode(
            "cmd", agent, 1, 0.0, tick=0, u=[0.0, 0.0], mode=0.0, map_seq=0, **measured
        )
        WorldGuard(s, RUN, clock=lambda: 0).admit(key, wire.decode_on_key(RUN, key, payload))

    audio = audio_scenario()
    admit(audio, 1, doa=-math.pi, step=0.5, listening=True)
    admit(audio, 1, doa=3.0, listening=False)  # (a step beyond its bound is left out)
    single = paper_single(0.01, 100.0, seed=0, time_limit=1.0).replace(
        physics__control_period_ms=64, sensing__mode="audio"
    )
    for s, measured, reason in [
        (audio.replace(sensing__mode="ideal"), {"doa": 0.1}, "without audio sensing"),
        (single, {"doa": 0.1, "step": 1.0}, "from a leader"),
        (audio, {"step": 1.0}, "step without doa"),
        (audio, {"listening": True}, "listening without doa"),
        (audio.replace(sensing__mode="ideal"), {"listening": False}, "without audio sensing"),
    ]:
        with pytest.raises(wire.WireError, match=reason):
            admit(s, 0, **measured)
    for field, value, bound in [("doa", 3.2, "<= 3.14159"), ("step", -1.0, ">= 0.0")]:
        with pytest.raises(wire.WireError, match=rf"{bound}\d* - at `\$.{field}`"):
            admit(audio, 0, **{field: value})
    with pytest.raises(wire.WireError, match=r"Expected `bool`, got `int` - at `\$.listening`"):
        admit(audio, 0, doa=0.1, listening=1)

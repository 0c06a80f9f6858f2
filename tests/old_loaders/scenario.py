"""The scenario loader (``soundseek/core/params.py``, ``soundseek/app/cli.py``), as it was before the file became a msgspec Struct: frozen verbatim from
commit b936fc2 for ``tests/test_declared_files.py``, which compares it with today's loader. Only the
lines marked "glue" are new."""

import dataclasses
import json
import math
from pathlib import Path

from soundseek.core import params
from soundseek.core.params import (
    DOA_ALGORITHMS,
    MULTI,
    SAMPLERS,
    SENSINGS,
    SIGNALS,
    SINGLE,
    Actuator,
    Control,
    Estimation,
    MultiSource,
    Physics,
    Scenario,
    Sensing,
    SingleSource,
)


# ---------------------------------------------------------------- glue: the old Scenario(...)
def _build_scenario(**kwargs):
    """What the old ``Scenario(**kwargs)`` did: fill the defaults, then the old validate."""
    s = object.__new__(Scenario)
    for f in dataclasses.fields(Scenario):
        if f.name in kwargs:
            value = kwargs.pop(f.name)
        elif f.default is not dataclasses.MISSING:
            value = f.default
        else:
            value = f.default_factory()
        object.__setattr__(s, f.name, value)
    if kwargs:
        raise TypeError(f"unexpected keyword arguments {sorted(kwargs)}")
    validate(s)
    return s


class OldScenario:
    """glue: the old ``Scenario``'s two classmethods (verbatim); ``cls(**kwargs)`` is the old
    constructor (:func:`_build_scenario`)."""

    __dataclass_fields__ = Scenario.__dataclass_fields__

    def __new__(cls, **kwargs):
        return _build_scenario(**kwargs)

    @classmethod
    def from_dict(cls, data: dict) -> Scenario:
        """A scenario from a parsed document; any problem with it is a ValueError."""
        if not isinstance(data, dict):
            raise ValueError(f"a scenario must be a table, not {type(data).__name__}")
        try:
            return cls._from_dict(data)
        except TypeError as exc:  # a wrongly typed value deep inside a section
            raise ValueError(f"bad scenario value: {exc}") from None

    @classmethod
    def _from_dict(cls, data: dict) -> Scenario:
        known = {f.name: f for f in dataclasses.fields(cls)}
        unknown = set(data) - set(known)
        if unknown:
            raise ValueError(f"unknown scenario keys: {sorted(unknown)}")
        kwargs = {}
        for name, value in data.items():
            sub = _SECTIONS.get(name)
            if sub is None:
                kwargs[name] = value
                continue
            if not isinstance(value, dict):
                raise ValueError(f"scenario section [{name}] must be a table")
            sub_fields = {f.name for f in dataclasses.fields(sub)}
            bad = set(value) - sub_fields
            if bad:
                raise ValueError(f"unknown keys in [{name}]: {sorted(bad)}")
            kwargs[name] = sub(**{k: _tuplify(v) for k, v in value.items()})
        return cls(**kwargs)


# ---------------------------------------------------------------- soundseek/core/params.py


_SECTIONS = {
    "physics": Physics,
    "estimation": Estimation,
    "control": Control,
    "single": SingleSource,
    "multi": MultiSource,
    "actuator": Actuator,
    "sensing": Sensing,
}


def _tuplify(value):
    if isinstance(value, list):
        return tuple(_tuplify(v) for v in value)
    return value


def _positive(name: str, value) -> None:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value)
        or value <= 0
    ):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")


def validate(s: Scenario) -> None:
    """Raise ValueError with a clear message for a scenario no run can use."""
    if s.kind not in (SINGLE, MULTI):
        raise ValueError(f"scenario kind must be 'single' or 'multi', got {s.kind!r}")
    if isinstance(s.seed, bool) or not isinstance(s.seed, int) or s.seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {s.seed!r}")
    p, e = s.physics, s.estimation
    for name in ("ts", "w0", "mic_radius"):
        _positive(f"physics.{name}", getattr(p, name))
    if (
        isinstance(p.control_period_ms, bool)
        or not isinstance(p.control_period_ms, int)
        or p.control_period_ms < 1
    ):
        raise ValueError("physics.control_period_ms must be a positive integer")
    if abs(p.steps_per_period * p.ts - p.control_period_ms * 1e-3) > 1e-12:
        raise ValueError("the control period must be a whole number of physics steps")
    for name in ("sigma_d2", "k_theta", "p_thresh", "k_thresh"):
        _positive(f"estimation.{name}", getattr(e, name))
    if e.doa_noise not in SAMPLERS:
        raise ValueError(f"estimation.doa_noise must be one of {SAMPLERS}, got {e.doa_noise!r}")
    for name in ("c", "kp", "kd", "kp_f", "kd_f", "brake_gain"):
        _positive(f"control.{name}", getattr(s.control, name))
    validate_actuator(s.actuator)
    m = s.multi
    if isinstance(m.max_areas, bool) or not isinstance(m.max_areas, int) or m.max_areas < 16:
        raise ValueError("multi.max_areas must be an integer of at least 16")
    if (
        isinstance(m.n_agents, bool)
        or not isinstance(m.n_agents, int)
        or not 1 <= m.n_agents <= 1024
    ):
        raise ValueError("multi.n_agents must be an integer in 1..1024")
    if (
        isinstance(m.n_targets, bool)
        or not isinstance(m.n_targets, int)
        or not 1 <= m.n_targets <= 1000
    ):
        raise ValueError(
            "multi.n_targets must be an integer in 1..1000 (with no source every microphone "
            "hears silence, and the step length 1/I is undefined)"
        )
    for name in (
        "beta",
        "kr",
        "kr_prime",
        "r0",
        "mu_s_thresh",
        "gamma",
        "r_tt",
        "duration",
        "start_half_side",
        "target_half_side",
    ):
        _positive(f"multi.{name}", getattr(m, name))
    if not 0 < m.kv < 1:
        raise ValueError("multi.kv must lie in (0, 1)")
    if m.targets is not None and len(m.targets) != m.n_targets:
        raise ValueError("multi.targets must list exactly multi.n_targets positions")
    g = s.single
    for name in ("alpha", "ball", "dwell", "time_limit"):
        _positive(f"single.{name}", getattr(g, name))
    if len(g.starts) != 4 or len(g.target) != 2:
        raise ValueError("single.starts must hold 4 positions and single.target one")
    if sorted(g.leaders) != [0, 2]:
        raise ValueError("single.leaders must be (0, 2): agents 0 and 2 lead the square")
    if not isinstance(s.seed, int) or isinstance(s.seed, bool):
        raise ValueError("seed must be an integer")
    validate_sensing(s)


def _int_in(name: str, value, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
        raise ValueError(f"{name} must be an integer in {lo}..{hi}, got {value!r}")


def _num_in(name: str, value, lo: float, hi: float) -> None:
    if (
        isinstance(value, bool)
        or not isinstance(value, (int, float))
        or not math.isfinite(value)
        or not lo <= value <= hi
    ):
        raise ValueError(f"{name} must be a number in [{lo}, {hi}], got {value!r}")


def validate_sensing(s: Scenario) -> None:
    """The [sensing] section: its values, and what audio asks of the rest of the scenario (a
    control period that holds a frame, a room that holds the search area)."""
    a = s.sensing
    if a.mode not in SENSINGS:
        raise ValueError(f"sensing.mode must be one of {SENSINGS}, got {a.mode!r}")
    _int_in("sensing.sample_rate", a.sample_rate, 4000, 192000)
    _int_in("sensing.frame_len", a.frame_len, 64, 16384)
    _int_in("sensing.nfft", a.nfft, 16, 16384)
    if a.frame_len < a.nfft:
        raise ValueError("sensing.frame_len must hold at least one STFT of sensing.nfft samples")
    if a.signal not in SIGNALS:
        raise ValueError(f"sensing.signal must be one of {SIGNALS}, got {a.signal!r}")
    if a.doa not in DOA_ALGORITHMS:
        raise ValueError(f"sensing.doa must be one of {DOA_ALGORITHMS}, got {a.doa!r}")
    _num_in("sensing.snr_db", a.snr_db, -20.0, 120.0)
    _num_in("sensing.snr_ref_m", a.snr_ref_m, 0.01, 1000.0)
    _num_in("sensing.speed_of_sound", a.speed_of_sound, 100.0, 2000.0)
    _num_in("sensing.grid_deg", a.grid_deg, 0.05, 30.0)
    _num_in("sensing.fmin", a.fmin, 1.0, a.sample_rate / 2.0)
    _num_in("sensing.fmax", a.fmax, a.fmin, a.sample_rate / 2.0)
    _num_in("sensing.rt60", a.rt60, 0.05, 10.0)
    if not isinstance(a.wav, tuple) or not all(isinstance(w, str) and w for w in a.wav):
        raise ValueError("sensing.wav must be a list of WAV file paths")
    n_sources = 1 if s.kind == SINGLE else s.multi.n_targets
    if a.wav and len(a.wav) != n_sources:
        raise ValueError(
            f"sensing.wav lists {len(a.wav)} files for {n_sources} sources: give one per source"
        )
    if a.room:
        _check_room(s, a.room)
    if not a.audio:
        return
    frame_s = a.frame_len / a.sample_rate
    period_s = s.physics.steps_per_period * s.physics.ts
    if period_s + 1e-12 < frame_s:
        need = math.ceil(frame_s * 1e3)
        raise ValueError(
            f"audio sensing: the control period ({period_s * 1e3:g} ms) is shorter than a frame "
            f"({a.frame_len} samples at {a.sample_rate} Hz = {frame_s * 1e3:g} ms): set "
            f"physics.control_period_ms (--control-period) to at least {need}"
        )


def _check_room(s: Scenario, room) -> None:
    if (
        not isinstance(room, tuple)
        or len(room) != 4
        or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            for v in room
        )
    ):
        raise ValueError("sensing.room must be [x_min, y_min, x_max, y_max] in metres")
    x0, y0, x1, y1 = room
    if s.kind == SINGLE:
        pts = list(s.single.starts) + [s.single.target]
    else:
        h = max(s.multi.start_half_side, s.multi.target_half_side)
        pts = [(-h, -h), (h, h)]
        pts += list(s.multi.targets or ())
    margin = s.physics.mic_radius
    lo_x = min(p[0] for p in pts) - margin
    lo_y = min(p[1] for p in pts) - margin
    hi_x = max(p[0] for p in pts) + margin
    hi_y = max(p[1] for p in pts) + margin
    if not (x0 < lo_x and y0 < lo_y and x1 > hi_x and y1 > hi_y):
        raise ValueError(
            f"sensing.room {list(room)} is smaller than the search area "
            f"[{lo_x:g}, {lo_y:g}, {hi_x:g}, {hi_y:g}]: the room must hold every start, "
            "source and microphone"
        )


def validate_actuator(a: Actuator) -> None:
    """The actuator's limits: positive, finite."""
    for name in ("max_speed", "max_accel", "max_command_age_ms"):
        _positive(f"actuator.{name}", getattr(a, name))


# ---------------------------------------------------------------- soundseek/app/cli.py
def _load_scenario_file(path: str) -> dict:
    p = Path(path)
    if not p.is_file():
        raise SystemExit(f"soundseek: scenario file not found: {path}")
    try:
        text = p.read_text()
        if p.suffix == ".json":
            doc = json.loads(text)
        else:
            doc = params.toml_loads(text)
    except Exception as exc:
        raise SystemExit(f"soundseek: cannot parse {path}: {exc}")
    if not isinstance(doc, dict):
        raise SystemExit(
            f"soundseek: {path}: a scenario file holds a table of settings, not "
            f"{type(doc).__name__}"
        )
    return doc
